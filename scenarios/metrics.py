"""Run metrics for summary.json: state cost, derivative action, tracking error, CAN cycle times,
and the scenario's pass criteria.

Definitions (docs/engine.md):
- state_cost_mean: mean over steps of the paper's state cost at the task's target (the plant's description);
- derivative_action_mean: mean L2 norm of the per-step change of the applied action (chattering);
- tracking_error_rms: RMS over steps of ||x - x_ref|| (angles wrapped), x_ref being the controller's
  interpolated reference x~*(t) when it reports one (SMPPI controllers), else the task's target;
- cycle_ms: per message, mean and max interval between consecutive frames on the bus.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plant_models.registry import PlantSpec
from toast_controller.angles import wrap_angle


@dataclass
class CycleStats:
    """Frame intervals per id as seen on the bus (the recorder's tap)."""

    last: dict[int, float] = field(default_factory=dict)
    total: dict[int, float] = field(default_factory=dict)
    maximum: dict[int, float] = field(default_factory=dict)
    intervals: dict[int, int] = field(default_factory=dict)
    frames: dict[int, int] = field(default_factory=dict)

    def on_frame(self, t: float, frame_id: int) -> None:
        self.frames[frame_id] = self.frames.get(frame_id, 0) + 1
        prev = self.last.get(frame_id)
        self.last[frame_id] = t
        if prev is not None:
            dt = t - prev
            self.total[frame_id] = self.total.get(frame_id, 0.0) + dt
            self.intervals[frame_id] = self.intervals.get(frame_id, 0) + 1
            if dt > self.maximum.get(frame_id, -1.0):
                self.maximum[frame_id] = dt

    def cycle_ms(self, names: dict[int, str]) -> dict[str, dict[str, float]]:
        out = {}
        for fid in sorted(self.frames):
            n = self.intervals.get(fid, 0)
            out[names.get(fid, f"0x{fid:X}")] = {
                "mean": round(1000 * self.total[fid] / n, 6) if n else math.nan,
                "max": round(1000 * self.maximum[fid], 6) if n else math.nan,
                "frames": self.frames[fid],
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
