"""Infinite-horizon discrete LQR gain, with a stabilisability check and a documented fallback.

TOAST solves one discrete algebraic Riccati equation (DARE) per MPC period (paper Eq. 9):
``K = (R + B^T P B)^-1 B^T P A`` with ``P`` the stabilising solution of
``P = A^T P A - A^T P B (R + B^T P B)^-1 B^T P A + Q``.

The stabilising solution exists only when (A, B) is stabilisable (every mode with |lambda| >= 1 is
controllable) and (Q, A) has no unobservable mode on the unit circle. A learned model can, at some
operating points, produce a pair that violates this (e.g. a zero input column where the network has
saturated). Rather than raising inside a 10 ms loop, :func:`lqr_gain` reports the failure in
:class:`RiccatiResult` (``ok = False`` and a ``reason``) and the caller decides the fallback; the
controller's fallback is documented in :mod:`toast_controller.feedback` and ``docs/controller.md``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

#: Relative tolerance of the DARE residual accepted as "converged".
RESIDUAL_TOL = 1e-8
#: Margin below 1 that the closed-loop spectral radius must keep, and above which an open-loop
#: eigenvalue counts as "not asymptotically stable" in the stabilisability (PBH) test.
STABILITY_MARGIN = 1e-9


@dataclass(frozen=True)
class RiccatiResult:
    """Outcome of one gain computation. ``K`` is None when ``ok`` is False."""

    ok: bool
    K: np.ndarray | None
    P: np.ndarray | None
    reason: str = ""
    residual: float = float("nan")
    closed_loop_radius: float = float("nan")


def _check_shapes(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> None:
    n = A.shape[0]
    if A.ndim != 2 or A.shape != (n, n):
        raise ValueError(f"A must be square (n, n), got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B must be ({n}, m), got shape {B.shape}")
    m = B.shape[1]
    if Q.shape != (n, n):
        raise ValueError(f"Q must be ({n}, {n}), got shape {Q.shape}")
    if R.shape != (m, m):
        raise ValueError(f"R must be ({m}, {m}), got shape {R.shape}")
    for name, M in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name} contains NaN or inf: {M.tolist()}")
    if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0.0:
        raise ValueError(f"R must be positive definite, eigenvalues {np.linalg.eigvalsh(R).tolist()}")
    if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12:
        raise ValueError(f"Q must be positive semi-definite, eigenvalues {np.linalg.eigvalsh(Q).tolist()}")


def uncontrollable_unstable_modes(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues of A with |lambda| >= 1 that B cannot reach (PBH rank test).

    (A, B) is stabilisable exactly when this list is empty.
    """
    n = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)))
    bad: list[complex] = []
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - STABILITY_MARGIN:
            continue
        pbh = np.hstack([A - lam * np.eye(n), B])
        sv = np.linalg.svd(pbh, compute_uv=False)
        if sv[-1] <= tol * scale * n:  # rank-deficient: this mode is not controllable
            bad.append(complex(lam))
    return bad


def dare_residual(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P: np.ndarray) -> float:
    """Relative residual of the DARE for a candidate P (0 for the exact solution)."""
    BtP = B.T @ P
    rhs = A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + BtP @ B, BtP @ A) + Q
    return float(np.linalg.norm(rhs - P) / max(1.0, np.linalg.norm(P)))


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> RiccatiResult:
    """Stabilising infinite-horizon LQR gain of ``x+ = A x + B u`` for cost ``x'Qx + u'Ru``.

    Uses scipy's :func:`scipy.linalg.solve_discrete_are` and accepts the answer only when it is
    converged (relative DARE residual below :data:`RESIDUAL_TOL`) and stabilising (spectral radius of
    ``A - B K`` below 1). Bad shapes or non-finite input raise ValueError (a programming error);
    a pair without a stabilising solution returns ``ok = False`` with the reason.
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    _check_shapes(A, B, Q, R)
    bad = uncontrollable_unstable_modes(A, B)
    if bad:
        modes = ", ".join(f"{z.real:.6g}{z.imag:+.6g}j" for z in bad)
        return RiccatiResult(False, None, None, reason=f"(A, B) is not stabilisable: uncontrollable modes {modes}")
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        return RiccatiResult(False, None, None, reason=f"solve_discrete_are failed: {exc}")
    if not np.all(np.isfinite(P)):
        return RiccatiResult(False, None, None, reason="solve_discrete_are returned non-finite P")
    P = 0.5 * (P + P.T)
    BtP = B.T @ P
    K = np.linalg.solve(R + BtP @ B, BtP @ A)
    residual = dare_residual(A, B, Q, R, P)
    radius = float(np.max(np.abs(np.linalg.eigvals(A - B @ K))))
    if residual > RESIDUAL_TOL:
        return RiccatiResult(False, None, P, reason=f"DARE not converged: relative residual {residual:.3g}",
                             residual=residual, closed_loop_radius=radius)
    if radius >= 1.0 - STABILITY_MARGIN:
        return RiccatiResult(False, None, P, reason=f"gain not stabilising: closed-loop spectral radius {radius:.6g}",
                             residual=residual, closed_loop_radius=radius)
    return RiccatiResult(True, K, P, residual=residual, closed_loop_radius=radius)

