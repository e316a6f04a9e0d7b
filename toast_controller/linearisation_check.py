"""How well does a history model's linearisation predict the model itself, along a closed loop?

TOAST's feedback rests on ``F(x + dx, u, past + dpast) - F(x, u, past) ~ A dx`` (plus ``B du``). For
a history network that only holds when the chosen A matches how deviations really enter the
history. The *validity figure* measures it on a recorded closed-loop trajectory, at the MPC
instants i (every dt1):

- the perturbations are the ones the closed loop produced: ``d_i = x_i - x1*_{i-1}``, how far the
  plant was from the model's prediction when the next MPC period began (the size TOAST corrects);
- the network's own response: ``D_i = F(x_i + d_i, u0*_i, {x_{i-j} + d_{i-j}, a_{i-j}}) - F(x_i, u0*_i, P_i)``
  with the recorded history ``P_i`` (states at the period starts, mean applied actions), each past
  state perturbed by its own recorded deviation;
- the linear predictions: ``zero_past`` ``A_0 d_i`` (the paper's scheme: past held), ``equal_lag``
  ``(A_0 + sum_j J_j) d_i``, ``augmented`` ``A_0 d_i + sum_j J_j d_{i-j}`` (the exact first-order
  term with the history in the state);
- the figure: ``|lin - D| / |D|`` over the network's predicted states (for the vehicle vx, vy, r),
  median and 95th percentile over the instants (instants with ``|D|`` at round-off level are left out).

Two perturbation models (``perturbation``): ``"recorded"`` perturbs each past state by the deviation
recorded at its own instant (the general case; the augmented linearisation is exact to first order
there), ``"persistent"`` perturbs every past state by the current deviation ``d_i`` (a deviation
that has lasted over the history window, e.g. a slow friction or model error; the equal-lag
linearisation is exact to first order there). Which one describes a closed loop is a property of
the loop: the lag-1 autocorrelation of the recorded deviations (:func:`deviation_autocorrelation`)
tells.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from toast_controller.angles import wrap_angle
from toast_controller.dynamics.neural import NeuralDynamics

SCHEMES = ("zero_past", "equal_lag", "augmented")
PERTURBATIONS = ("recorded", "persistent")


@dataclass(frozen=True)
class ValidityFigure:
    scheme: str
    median: float
    p95: float
    samples: int

    def as_dict(self) -> dict[str, float | int | str]:
        return {"scheme": self.scheme, "median": self.median, "p95": self.p95, "samples": self.samples}


def _jacobians(model: NeuralDynamics, x: torch.Tensor, u: torch.Tensor, past: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """F(x, u, past) and its Jacobians w.r.t. x [n, n] and the past states [n, H-1, n]."""
    x = x.detach().requires_grad_(True)
    p = past.detach().requires_grad_(True)
    with torch.enable_grad():
        y = model.predict(x, u, p)
    rows = torch.eye(y.shape[0], dtype=y.dtype)
    A, J = torch.autograd.grad(y, (x, p), grad_outputs=rows, is_grads_batched=True, allow_unused=True,
                               materialize_grads=True)
    return y.detach(), A, J[:, :, : x.shape[0]]


def validity_figures(model: NeuralDynamics, x: np.ndarray, a: np.ndarray, u0: np.ndarray, x1: np.ndarray,
                     angle_states: tuple[int, ...] = (), t: np.ndarray | None = None,
                     perturbation: str = "recorded") -> dict[str, ValidityFigure]:
    """The figures of :data:`SCHEMES` along one recorded trajectory at the MPC instants.

    ``x`` [N, n] states at the instants, ``a`` [N, m] mean applied action over each period,
    ``u0`` [N, m] the MPC's first action, ``x1`` [N, n] its prediction x1* made at each instant.
    Angle components of the deviations are wrapped to (-pi, pi]. With the instants' times ``t``,
    windows across a gap (a reset: a new episode) are left out.
    """
    if perturbation not in PERTURBATIONS:
        raise ValueError(f"validity_figures: perturbation must be one of {', '.join(PERTURBATIONS)}, got {perturbation!r}")
    if model.history < 2:
        raise ValueError("validity_figures: the model has no history (H = 1): every scheme is the same")
    H = model.history
    x, a, u0, x1 = (np.asarray(v, dtype=np.float64) for v in (x, a, u0, x1))
    N, n = x.shape
    if not (a.shape[0] == u0.shape[0] == x1.shape[0] == N) or x1.shape[1] != n:
        raise ValueError(f"validity_figures: x {x.shape}, a {a.shape}, u0 {u0.shape}, x1 {x1.shape} do not match")
    d = np.full_like(x, np.nan)
    d[1:] = x[1:] - x1[:-1]
    for i in angle_states:
        d[:, i] = wrap_angle(d[:, i])
    predicted = [model.spec.state_names.index(s) for s in model.spec.predicted]
    dtype = next(model.parameters()).dtype
    T = lambda v: torch.as_tensor(v, dtype=dtype)  # noqa: E731
    errors: dict[str, list[float]] = {s: [] for s in SCHEMES}
    gap = np.zeros(N, dtype=bool)  # gap[i]: instant i does not follow i-1 by one model step
    if t is not None:
        dt = np.diff(np.asarray(t, dtype=np.float64))
        gap[1:] = np.abs(dt - model.spec.dt) > 0.5 * model.spec.dt
        d[gap] = np.nan
    for i in range(H, N):
        if gap[i - H + 1:i + 1].any():
            continue
        past = np.concatenate([x[i - H + 1:i][::-1], a[i - H + 1:i][::-1]], axis=1)  # newest first
        dpast = d[i - H + 1:i][::-1]
        if perturbation == "persistent":
            dpast = np.tile(d[i], (H - 1, 1))
        if not (np.all(np.isfinite(d[i])) and np.all(np.isfinite(dpast))):
            continue
        y0, A0, J = _jacobians(model, T(x[i]), T(u0[i]), T(past))
        pert = past.copy()
        pert[:, :n] += dpast
        with torch.no_grad():
            y1 = model.predict(T(x[i] + d[i]), T(u0[i]), T(pert))
        D = (y1 - y0).double().numpy()[predicted]
        A0n, Jn = A0.double().numpy(), J.double().numpy()
        lin = {
            "zero_past": A0n @ d[i],
            "equal_lag": (A0n + Jn.sum(axis=1)) @ d[i],
            "augmented": A0n @ d[i] + np.einsum("rjn,jn->r", Jn, dpast),
        }
        norm = float(np.linalg.norm(D))
        if norm < 1e-9:
            continue
        for s in SCHEMES:
            errors[s].append(float(np.linalg.norm(lin[s][predicted] - D)) / norm)
    out = {}
    for s in SCHEMES:
        e = np.asarray(errors[s])
        out[s] = ValidityFigure(s, float(np.median(e)) if len(e) else float("nan"),
                                float(np.percentile(e, 95)) if len(e) else float("nan"), int(len(e)))
    return out


def deviation_autocorrelation(x: np.ndarray, x1: np.ndarray, lag: int = 1) -> np.ndarray:
    """Per state, the correlation of the recorded deviations ``d_i = x_i - x1*_{i-1}`` with
    ``d_{i-lag}``: near 0 for noise-like model errors, near 1 for deviations that persist."""
    d = np.asarray(x, dtype=np.float64)[1:] - np.asarray(x1, dtype=np.float64)[:-1]
    d = d - d.mean(axis=0)
    num = (d[lag:] * d[:-lag]).sum(axis=0)
    den = np.sqrt((d[lag:] ** 2).sum(axis=0) * (d[:-lag] ** 2).sum(axis=0))
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
