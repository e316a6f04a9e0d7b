"""Run metrics for summary.json: state cost, derivative action, tracking error, CAN cycle times,
and the scenario's pass criteria.

Definitions (docs/engine.md):
- state_cost_mean: mean over steps of the paper's state cost at the task's target (the plant's description);
- derivative_action_mean: mean L2 norm of the per-step change of the applied action (chattering);
- tracking_error_rms: RMS over steps of ||x - x_ref|| (angles wrapped), x_ref being the controller's
  interpolated reference x~*(t) when it reports one (SMPPI controllers), else the task's target;
- cycle_ms: per message, mean and max interval between consecutive frames on the bus;
- steady (the paper's measures, docs/engine.md "summary.json"): whether the pole stays within
  ``hold_band`` of the target from ``hold_from`` to the end, when it entered the band for good, the
  state cost over that steady part, and the derivative action in that stable condition as the L2
  norm over time of each action's per-step change (and its RMS, comparable across window lengths).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plant_models.registry import PlantSpec
from toast_controller.angles import wrap_angle


class _Cycle:
    """One id's frame count, last stamp, sum and count of intervals, and longest interval."""

    __slots__ = ("frames", "last", "total", "intervals", "maximum")

    def __init__(self, t: float):
        self.frames, self.last, self.total, self.intervals, self.maximum = 1, t, 0.0, 0, -1.0


@dataclass
class CycleStats:
    """Frame intervals per id as seen on the bus (the recorder's tap): one record per id, so a
    frame costs one dict lookup."""

    per_id: dict[int, _Cycle] = field(default_factory=dict)

    def on_frame(self, t: float, frame_id: int) -> None:
        c = self.per_id.get(frame_id)
        if c is None:  # the id's first frame: no interval yet
            self.per_id[frame_id] = _Cycle(t)
            return
        c.frames += 1
        dt = t - c.last
        c.last = t
        c.total += dt
        c.intervals += 1
        if dt > c.maximum:
            c.maximum = dt

    @property
    def frames(self) -> dict[int, int]:
        """Frames per id."""
        return {fid: c.frames for fid, c in self.per_id.items()}

    def cycle_ms(self, names: dict[int, str]) -> dict[str, dict[str, float]]:
        out = {}
        for fid in sorted(self.per_id):
            c = self.per_id[fid]
            n = c.intervals
            out[names.get(fid, f"0x{fid:X}")] = {
                "mean": round(1000 * c.total / n, 6) if n else math.nan,
                "max": round(1000 * c.maximum, 6) if n else math.nan,
                "frames": c.frames,
            }
        return out


def derivative_action_mean(actions: np.ndarray) -> float:
    if len(actions) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(actions, axis=0), axis=1).mean())


def state_error(plant: PlantSpec, x: np.ndarray, task: str) -> np.ndarray:
    """x - the task's target with angles wrapped, for arrays of states [..., n]."""
    e = np.asarray(x, dtype=float) - plant.target(task)
    for i in plant.angle_states:
        e[..., i] = wrap_angle(e[..., i])
    return e


def state_cost(plant: PlantSpec, x: np.ndarray, task: str) -> np.ndarray:
    """The paper's state cost (the plant's diagonal ``cost_weights``) from the task's target."""
    e = state_error(plant, x, task)
    return (e * e) @ np.asarray(plant.cost_weights)


def tracking_errors(profile: PlantSpec, states: np.ndarray, references: np.ndarray) -> np.ndarray:
    """||x - x_ref|| per step, angles wrapped (NaN where the reference is NaN)."""
    e = states - references
    for i in profile.angle_states:
        e[:, i] = wrap_angle(e[:, i])
    return np.linalg.norm(e, axis=1)


def rms(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values * values))) if len(values) else math.nan


@dataclass
class PassResult:
    success: bool
    checks: dict[str, dict]


def evaluate_pass(profile: PlantSpec, task: str, times: np.ndarray, states: np.ndarray, criteria,
                  state_cost_mean: float, can_errors: int, error: str | None) -> PassResult:
    """The scenario's pass criteria: final posture within tolerance over the final window,
    optional bounds on the mean state cost and on CAN errors, and no run error."""
    checks: dict[str, dict] = {}
    if error:
        checks["no_error"] = {"ok": False, "detail": error}
    if len(times):
        window = times >= times[-1] - criteria.final_window + 1e-9
        err = np.abs(state_error(profile, states[window], task))
        for i, name in enumerate(profile.states):
            tol = criteria.tolerance.get(name)
            if tol is None:
                continue
            worst = float(err[:, i].max()) if len(err) else math.inf
            checks[f"final_{name}"] = {"ok": worst <= tol, "max_abs_error": round(worst, 6), "tolerance": tol}
    else:
        checks["steps"] = {"ok": False, "detail": "no steps run"}
    if criteria.max_state_cost_mean is not None:
        checks["state_cost_mean"] = {"ok": state_cost_mean <= criteria.max_state_cost_mean,
                                     "value": state_cost_mean, "limit": criteria.max_state_cost_mean}
    if criteria.max_can_errors is not None:
        checks["can_errors"] = {"ok": can_errors <= criteria.max_can_errors, "value": can_errors,
                                "limit": criteria.max_can_errors}
    return PassResult(all(c["ok"] for c in checks.values()), checks)


def steady_metrics(profile: PlantSpec, task: str, times: np.ndarray, states: np.ndarray, actions: np.ndarray,
                   hold_from: float, hold_band: float) -> dict:
    """What the paper measures after the transient. ``held``: every angle state within ``hold_band``
    (rad, wrapped) of the task's target at every step from ``hold_from`` (s) to the end;
    ``settle_time_s``: the first step time after which the angles stay in the band to the end (None
    if the last step is outside it); over the steady part (t >= hold_from): ``state_cost_mean``,
    ``derivative_action_l2`` = sqrt(sum_k (u_j[k+1] - u_j[k])^2) per action j and
    ``derivative_action_rms`` = the same divided by sqrt(number of differences)."""
    steady = times >= hold_from - 1e-9
    out: dict = {"hold_from_s": hold_from, "hold_band_rad": hold_band, "steps": int(steady.sum())}
    if not len(times) or not profile.angle_states:
        return {**out, "held": False, "settle_time_s": None, "state_cost_mean": math.nan,
                "derivative_action_l2": [], "derivative_action_rms": []}
    err = np.abs(state_error(profile, states, task)[:, list(profile.angle_states)]).max(axis=1)
    inside = err <= hold_band
    outside = np.flatnonzero(~inside)
    if not len(outside):
        settle = float(times[0])
    elif outside[-1] == len(times) - 1:
        settle = None
    else:
        settle = float(times[outside[-1] + 1])
    held = bool(steady.any() and inside[steady].all())
    cost = state_cost(profile, states[steady], task) if steady.any() else np.array([])
    du = np.diff(actions[steady], axis=0) if steady.sum() > 1 else np.zeros((0, actions.shape[1]))
    l2 = np.sqrt((du * du).sum(axis=0))
    return {**out, "held": held, "settle_time_s": None if settle is None else round(settle, 9),
            "state_cost_mean": float(cost.mean()) if len(cost) else math.nan,
            "derivative_action_l2": [float(v) for v in l2],
            "derivative_action_rms": [float(v / math.sqrt(len(du))) if len(du) else math.nan for v in l2]}


def gain_range(gains: list) -> dict:
    """The feedback gains K (row-major, one per MPC period) a run used, per entry: ``min`` / ``max``
    (what the paper's Low / High Gain baselines take over all experiments) and the 5th / 95th
    percentiles of K and of |K| (the same without the outliers such as Riccati transients), with
    the range of the Frobenius norm."""
    K = np.asarray(gains, dtype=float)
    finite = K[np.all(np.isfinite(K), axis=1)] if K.ndim == 2 else np.zeros((0, 0))
    if not len(finite):
        return {"mpc_periods": int(len(K)), "min": [], "max": [], "abs_min": [], "abs_max": [], "p05": [], "p95": [],
                "abs_p05": [], "abs_p95": [], "norm_min": math.nan,
                "norm_max": math.nan}
    norms = np.linalg.norm(finite, axis=1)
    r = lambda a: [round(float(v), 9) for v in a]  # noqa: E731
    cols = np.arange(finite.shape[1])
    mag = np.abs(finite)
    return {"mpc_periods": int(len(K)), "min": r(finite.min(axis=0)), "max": r(finite.max(axis=0)),
            # signed entries of the smallest / largest magnitude: the baselines' recipe for gains of
            # either sign (the cart-pole's are negative)
            "abs_min": r(finite[mag.argmin(axis=0), cols]), "abs_max": r(finite[mag.argmax(axis=0), cols]),
            "p05": r(np.percentile(finite, 5, axis=0)), "p95": r(np.percentile(finite, 95, axis=0)),
            # the same of |K|: the baselines' recipe without outliers for gains that change sign
            # along a run (the cart-pole's, between the half-planes)
            "abs_p05": r(np.percentile(mag, 5, axis=0)), "abs_p95": r(np.percentile(mag, 95, axis=0)),
            "norm_min": round(float(norms.min()), 9), "norm_max": round(float(norms.max()), 9)}
