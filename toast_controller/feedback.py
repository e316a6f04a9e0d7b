"""Tracking feedback between MPC updates: one interface for none, low_gain, high_gain and toast.

Every kind works the same way (paper Algorithm 1, lines 3-11):

- at each MPC update (time ``t0``) :meth:`Feedback.plan` takes ``x0*`` (the state SMPPI planned from)
  and ``u0*`` (its first action), computes the reference ``x1* = F(x0*, u0*)`` with the same model
  (its weights evaluated in float64: :func:`~toast_controller.jacobians.float64_model`), and fixes
  the gain ``K`` for the coming period;
- every feedback period :meth:`Feedback.command` interpolates the reference (Eq. 14)
  ``x~* = (1 - s) x0* + s x1*``, ``s = (t - t0) / dt1`` (clipped to [0, 1]), and returns
  ``u = clip(u0* - K (x - x~*), a_min, a_max)`` (Eq. 13). Angle components of ``x - x~*`` are wrapped
  to (-pi, pi].

Kinds: ``none`` (K = 0, pure feed-forward), ``low_gain`` / ``high_gain`` (fixed K from configuration,
tuned with :mod:`toast_controller.gain_tuning`), ``toast`` (K from the model's Jacobians at
(x0*, u0*), the rate conversion of Eq. 7 and the infinite-horizon Riccati gain of Eq. 9).

Riccati fallback (toast): when the converted pair (A~, B~) has no stabilising DARE solution (not
stabilisable, solver failure, residual too large), the gain of the last period that had one is kept
(it was optimal for a nearby operating point, and the MPC replans within dt1); before any valid gain
exists the gain is zero, i.e. the period runs as ``none``. Each fallback is logged as a warning and
flagged in the plan (``fallback``, ``fallback_reason``) which the controller unit exposes.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch

from toast_controller.angles import wrap_angle
from toast_controller.config import FEEDBACK_KINDS
from toast_controller.jacobians import HISTORY_LINEARISATIONS, float64_model, linearise, model_dtype, one_step_function
from toast_controller.riccati import lqr_gain

log = logging.getLogger(__name__)


def state_error(x: np.ndarray, reference: np.ndarray, angle_indices: Sequence[int]) -> np.ndarray:
    """``x - reference`` with angle components wrapped to (-pi, pi]."""
    e = np.asarray(x, dtype=np.float64) - np.asarray(reference, dtype=np.float64)
    if len(angle_indices):
        idx = list(angle_indices)
        e[idx] = wrap_angle(e[idx])
    return e


def rate_convert(A: np.ndarray, B: np.ndarray, dt_fast: float, dt_slow: float) -> tuple[np.ndarray, np.ndarray]:
    """Paper Eq. 7: ``A~ = (dt2/dt1) A + (1 - dt2/dt1) I``, ``B~ = (dt2/dt1) B``.

    The dt1 model is linearly interpolated to the feedback period dt2 (dt2 <= dt1).
    """
    if not (dt_fast > 0.0 and dt_slow > 0.0):
        raise ValueError(f"periods must be positive, got dt_fast={dt_fast}, dt_slow={dt_slow}")
    if dt_fast > dt_slow * (1 + 1e-12):
        raise ValueError(f"feedback period {dt_fast} s must not exceed the MPC period {dt_slow} s")
    a = dt_fast / dt_slow
    A = np.asarray(A, dtype=np.float64)
    return a * A + (1.0 - a) * np.eye(A.shape[0]), a * np.asarray(B, dtype=np.float64)


def interpolate_reference(x0_star: np.ndarray, x1_star: np.ndarray, t: float, t0: float, dt_mpc: float) -> np.ndarray:
    """Paper Eq. 14, with ``s = (t - t0) / dt1`` clipped to [0, 1] (no extrapolation past x1*)."""
    s = min(max((t - t0) / dt_mpc, 0.0), 1.0)
    return (1.0 - s) * np.asarray(x0_star, dtype=np.float64) + s * np.asarray(x1_star, dtype=np.float64)


@dataclass
class FeedbackPlan:
    """What one MPC period fixes: the reference segment, u0* and the gain."""

    t0: float
    x0_star: np.ndarray
    u0_star: np.ndarray
    x1_star: np.ndarray
    K: np.ndarray
    fallback: bool = False
    fallback_reason: str = ""
    A: np.ndarray | None = None
    B: np.ndarray | None = None


@dataclass
class FeedbackOutput:
    u: np.ndarray
    reference: np.ndarray
    error: np.ndarray
    feedback_term: np.ndarray  # -K (x - x~*), before clipping


@dataclass
class Feedback:
    """Common part: reference, interpolation, control law, clipping. ``kind`` = "none" here."""

    dynamics: object
    action_low: np.ndarray
    action_high: np.ndarray
    dt_mpc: float
    dt_feedback: float
    angle_indices: tuple[int, ...] = ()
    kind: str = field(default="none", init=False)
    #: the model x1* and the Jacobians are taken of: float32 weights evaluated in float64
    #: (:func:`~toast_controller.jacobians.float64_model`)
    model64: object = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.model64 = float64_model(self.dynamics)
        self.action_low = np.asarray(self.action_low, dtype=np.float64).reshape(-1)
        self.action_high = np.asarray(self.action_high, dtype=np.float64).reshape(-1)
        if self.action_low.shape != self.action_high.shape or np.any(self.action_low >= self.action_high):
            raise ValueError(f"action bounds must satisfy low < high, got low={self.action_low.tolist()}, "
                             f"high={self.action_high.tolist()}")
        rate_convert(np.eye(1), np.eye(1), self.dt_feedback, self.dt_mpc)  # validates the periods

    def reset(self) -> None:
        """Forget what earlier episodes left (nothing for none / fixed gains; TOAST's last valid gain)."""

    @property
    def n(self) -> int:
        return int(getattr(self.dynamics, "physical_state_dim", getattr(self.dynamics, "state_dim")))

    @property
    def m(self) -> int:
        return int(self.action_low.size)

    def predict(self, x0: np.ndarray, u0: np.ndarray, past: np.ndarray | None) -> np.ndarray:
        """x1* = F(x0*, u0*): one forward pass of the model (no gradient) in float64
        (:attr:`model64`), through the same one-step map as the TOAST Jacobians
        (:func:`~toast_controller.jacobians.one_step_function`)."""
        dtype = model_dtype(self.model64)
        x = torch.as_tensor(np.asarray(x0, dtype=np.float64)).to(dtype)
        u = torch.as_tensor(np.asarray(u0, dtype=np.float64)).to(dtype)
        p = None if past is None else torch.as_tensor(np.asarray(past, dtype=np.float64)).to(dtype)
        with torch.no_grad():
            y = one_step_function(self.model64, p)(x, u)
        return y.to(torch.float64).numpy().copy()

    def gain(self, x0: np.ndarray, u0: np.ndarray, past: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, dict]:
        """Return (x1*, K, extras) for one period; the base class has K = 0."""
        return self.predict(x0, u0, past), np.zeros((self.m, self.n)), {}

    def plan(self, t0: float, x0_star: np.ndarray, u0_star: np.ndarray, past: np.ndarray | None = None) -> FeedbackPlan:
        x0 = np.asarray(x0_star, dtype=np.float64).reshape(-1)
        u0 = np.asarray(u0_star, dtype=np.float64).reshape(-1)
        if x0.size != self.n or u0.size != self.m:
            raise ValueError(f"{self.kind}: x0* must have {self.n} entries and u0* {self.m}, got {x0.size} and {u0.size}")
        x1, K, extra = self.gain(x0, u0, past)
        return FeedbackPlan(t0=float(t0), x0_star=x0, u0_star=u0, x1_star=x1, K=K, **extra)

    def command(self, plan: FeedbackPlan, t: float, x: np.ndarray) -> FeedbackOutput:
        ref = interpolate_reference(plan.x0_star, plan.x1_star, t, plan.t0, self.dt_mpc)
        err = state_error(np.asarray(x, dtype=np.float64).reshape(-1), ref, self.angle_indices)
        fb = -(plan.K @ err)
        u = np.clip(plan.u0_star + fb, self.action_low, self.action_high)
        return FeedbackOutput(u=u, reference=ref, error=err, feedback_term=fb)


@dataclass
class FixedGainFeedback(Feedback):
    """``low_gain`` / ``high_gain``: a constant K (m x n) from configuration.

    ``flip_angle`` / ``flip_columns``: the paper's cart-pole baselines switch the sign of the gains
    when the pole is in the lower half-plane; with ``flip_angle`` = index of theta, the columns in
    ``flip_columns`` change sign while ``cos(theta0*) < 0``.
    """

    K_fixed: np.ndarray = field(default_factory=lambda: np.zeros((1, 1)))
    name: str = "high_gain"
    flip_angle: int | None = None
    flip_columns: tuple[int, ...] = ()
    #: (px, py, yaw) indices: the gain's px, py columns act on the position error in the vehicle
    #: frame (longitudinal, lateral) rotated by yaw0* of the period, as the paper's vehicle baselines
    #: (a fixed gain on a world-frame position error would change its meaning with the heading)
    vehicle_frame: tuple[int, int, int] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.name not in ("low_gain", "high_gain"):
            raise ValueError(f"fixed-gain feedback name must be low_gain or high_gain, got {self.name!r}")
        self.kind = self.name
        self.K_fixed = np.asarray(self.K_fixed, dtype=np.float64)
        if self.K_fixed.shape != (self.m, self.n) or not np.all(np.isfinite(self.K_fixed)):
            raise ValueError(f"{self.name}: gain must be a finite ({self.m} x {self.n}) matrix "
                             f"(actions x states), got shape {self.K_fixed.shape}")
        self.flip_columns = tuple(int(i) for i in self.flip_columns)
        for what, idx in [("flip_angle", self.flip_angle)] + [("flip_columns", i) for i in self.flip_columns] + \
                [("vehicle_frame", i) for i in (self.vehicle_frame or ())]:
            if idx is not None and not 0 <= idx < self.n:
                raise ValueError(f"{self.name}: {what} index {idx} is outside the {self.n} states")
        if self.vehicle_frame is not None:
            self.vehicle_frame = tuple(int(i) for i in self.vehicle_frame)  # type: ignore[assignment]
            if len(self.vehicle_frame) != 3 or len(set(self.vehicle_frame)) != 3:
                raise ValueError(f"{self.name}: vehicle_frame must be three distinct indices (px, py, yaw), "
                                 f"got {self.vehicle_frame}")

    def gain(self, x0: np.ndarray, u0: np.ndarray, past: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, dict]:
        K = self.K_fixed.copy()
        if self.flip_angle is not None and math.cos(x0[self.flip_angle]) < 0.0:
            K[:, list(self.flip_columns)] *= -1.0
        if self.vehicle_frame is not None:
            K = world_frame_gain(K, x0, self.vehicle_frame)
        return self.predict(x0, u0, past), K, {}


def world_frame_gain(K_vehicle: np.ndarray, x0: np.ndarray, frame: tuple[int, int, int]) -> np.ndarray:
    """A gain whose (px, py) columns act on the vehicle-frame position error ``R(yaw)^T e``, written
    for the world-frame error: ``K_world[:, (px, py)] = K_vehicle[:, (px, py)] R(yaw)^T``."""
    ipx, ipy, iyaw = frame
    c, s = math.cos(x0[iyaw]), math.sin(x0[iyaw])
    K = np.array(K_vehicle, dtype=np.float64)
    kx, ky = K[:, ipx].copy(), K[:, ipy].copy()  # columns on (e_lon, e_lat)
    K[:, ipx] = c * kx - s * ky
    K[:, ipy] = s * kx + c * ky
    return K


def vehicle_frame_gain(K_world: np.ndarray, yaw: float | np.ndarray, frame: tuple[int, int, int]) -> np.ndarray:
    """The inverse of :func:`world_frame_gain`: a world-frame gain's position columns as gains on
    the (longitudinal, lateral) error at heading ``yaw`` (how the paper plots TOAST's gains).
    ``K_world`` may be a stack ``[..., m, n]`` with one heading per matrix in ``yaw`` ``[...]``."""
    ipx, ipy, _ = frame
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    K = np.array(K_world, dtype=np.float64)
    gx, gy = K[..., ipx].copy(), K[..., ipy].copy()
    K[..., ipx] = c * gx + s * gy
    K[..., ipy] = -s * gx + c * gy
    return K


@dataclass
class ToastFeedback(Feedback):
    """TOAST: LQR gain on the model linearised at (x0*, u0*), converted to the feedback period."""

    Q: np.ndarray = field(default_factory=lambda: np.eye(1))
    R: np.ndarray = field(default_factory=lambda: np.eye(1))
    history: str = "zero_past"  # how a history model's past enters A (toast_controller.jacobians)
    last_valid_K: np.ndarray | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.kind = "toast"
        self.Q = np.asarray(self.Q, dtype=np.float64)
        self.R = np.asarray(self.R, dtype=np.float64)
        if self.Q.shape != (self.n, self.n):
            raise ValueError(f"toast: Q must be {self.n} x {self.n} (states), got {self.Q.shape}")
        if self.R.shape != (self.m, self.m):
            raise ValueError(f"toast: R must be {self.m} x {self.m} (actions), got {self.R.shape}")
        if self.history not in HISTORY_LINEARISATIONS:
            raise ValueError(f"toast: history linearisation must be one of {', '.join(HISTORY_LINEARISATIONS)}, "
                             f"got {self.history!r}")

    def reset(self) -> None:
        """A new episode must not fall back to a gain from the previous one."""
        self.last_valid_K = None

    def gain(self, x0: np.ndarray, u0: np.ndarray, past: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, dict]:
        lin = linearise(self.model64, x0, u0, past, history=self.history)
        A_f, B_f = rate_convert(lin.A, lin.B, self.dt_feedback, self.dt_mpc)
        res = lqr_gain(A_f, B_f, self.Q, self.R)
        if res.ok:
            assert res.K is not None
            self.last_valid_K = res.K
            return lin.x1, res.K, {"A": lin.A, "B": lin.B}
        if self.last_valid_K is not None:
            K, action = self.last_valid_K.copy(), "keeping the previous gain"
        else:
            K, action = np.zeros((self.m, self.n)), "no previous gain, using K = 0 (feed-forward only)"
        log.warning("TOAST Riccati fallback at x0*=%s u0*=%s: %s; %s", np.round(x0, 6).tolist(),
                    np.round(u0, 6).tolist(), res.reason, action)
        return lin.x1, K, {"A": lin.A, "B": lin.B, "fallback": True, "fallback_reason": f"{res.reason}; {action}"}


def make_feedback(kind: str, dynamics: object, *, action_low: Sequence[float], action_high: Sequence[float],
                  dt_mpc: float, dt_feedback: float, angle_indices: Sequence[int] = (),
                  Q: np.ndarray | None = None, R: np.ndarray | None = None,
                  low_gain: np.ndarray | None = None, high_gain: np.ndarray | None = None,
                  flip_angle: int | None = None, flip_columns: Sequence[int] = (),
                  history: str = "zero_past", vehicle_frame: tuple[int, int, int] | None = None) -> Feedback:
    """Build the feedback of ``kind`` (one of :data:`FEEDBACK_KINDS`)."""
    common = dict(dynamics=dynamics, action_low=np.asarray(action_low), action_high=np.asarray(action_high),
                  dt_mpc=dt_mpc, dt_feedback=dt_feedback, angle_indices=tuple(angle_indices))
    if kind == "none":
        return Feedback(**common)
    if kind in ("low_gain", "high_gain"):
        K = low_gain if kind == "low_gain" else high_gain
        if K is None:
            raise ValueError(f"feedback {kind!r} needs the gain matrix {kind} (actions x states) in the configuration")
        return FixedGainFeedback(**common, K_fixed=np.asarray(K), name=kind, flip_angle=flip_angle,
                                 flip_columns=tuple(flip_columns), vehicle_frame=vehicle_frame)
    if kind == "toast":
        if Q is None or R is None:
            raise ValueError("feedback 'toast' needs Q and R")
        return ToastFeedback(**common, Q=np.asarray(Q), R=np.asarray(R), history=history)
    raise ValueError(f"unknown feedback kind {kind!r}; expected one of {', '.join(FEEDBACK_KINDS)}")
