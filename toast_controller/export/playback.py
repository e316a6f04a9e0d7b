"""The controller's light form: a recorded feed-forward plus a fixed-gain feedback, without torch.

Why: on an emulated machine (the vcan VM without KVM: ``import torch`` about 70 s, small matmuls
about 1000x slower than the host) the full TOAST controller cannot run in real time at 10 ms. The
light form replays what TOAST computed in a real run -- the feed-forward ``u0*`` and the
interpolated reference ``x~*(t)`` per feedback step -- and closes the loop with a fixed gain:

    u(t) = clip(u_ff[k] - K (x - x_ref[k]), action_min, action_max),  k = round((t - t0) / dt)

(angles wrapped in ``x - x_ref``; after the recording ends its last sample is held). It has the
controller unit's interface (``reset``, ``step``, ``internals``), so it drops into the same CAN
node, supervision and recorder. What it covers and what it does not: docs/integration.md.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from toast_controller.angles import wrap_angle

FORMAT = "toast-playback"
VERSION = 1


class PlaybackError(ValueError):
    """A playback file that is missing, malformed or does not fit its use."""


@dataclass(frozen=True)
class Playback:
    dt: float
    t0: float
    states: tuple[str, ...]
    actions: tuple[str, ...]
    u_ff: np.ndarray  # (steps, m)
    x_ref: np.ndarray  # (steps, n)
    K: np.ndarray  # (m, n)
    action_min: np.ndarray
    action_max: np.ndarray
    angle_states: tuple[int, ...]
    source: str = ""

    def to_json(self) -> str:
        return json.dumps({
            "format": FORMAT, "version": VERSION, "dt": self.dt, "t0": self.t0, "states": list(self.states),
            "actions": list(self.actions), "u_ff": self.u_ff.tolist(), "x_ref": self.x_ref.tolist(),
            "K": self.K.tolist(), "action_min": self.action_min.tolist(), "action_max": self.action_max.tolist(),
            "angle_states": list(self.angle_states), "source": self.source}, separators=(",", ":")) + "\n"


def save_playback(path: str | Path, playback: Playback) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(playback.to_json())
    return path


def load_playback(path: str | Path, states: Sequence[str] | None = None,
                  actions: Sequence[str] | None = None) -> Playback:
    """Read and check a playback file (and, if given, that it is for these state / action names)."""
    path = Path(path)
    if not path.is_file():
        raise PlaybackError(f"{path}: playback file not found")
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PlaybackError(f"{path}: not JSON: {exc}") from exc
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise PlaybackError(f"{path}: format is {d.get('format') if isinstance(d, dict) else None!r}, expected {FORMAT!r}")
    if d.get("version") != VERSION:
        raise PlaybackError(f"{path}: version {d.get('version')!r} not supported (expected {VERSION})")
    try:
        pb = Playback(dt=float(d["dt"]), t0=float(d["t0"]), states=tuple(d["states"]), actions=tuple(d["actions"]),
                      u_ff=np.asarray(d["u_ff"], dtype=float), x_ref=np.asarray(d["x_ref"], dtype=float),
                      K=np.asarray(d["K"], dtype=float), action_min=np.asarray(d["action_min"], dtype=float),
                      action_max=np.asarray(d["action_max"], dtype=float),
                      angle_states=tuple(int(i) for i in d["angle_states"]), source=str(d.get("source", "")))
    except KeyError as exc:
        raise PlaybackError(f"{path}: missing key {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise PlaybackError(f"{path}: bad value: {exc}") from None
    n, m = len(pb.states), len(pb.actions)
    checks = [
        (pb.dt > 0 and math.isfinite(pb.dt), f"dt must be > 0, got {pb.dt}"),
        (pb.u_ff.ndim == 2 and pb.u_ff.shape[1] == m and len(pb.u_ff) >= 1, f"u_ff must be steps x {m}, got {pb.u_ff.shape}"),
        (pb.x_ref.shape == (len(pb.u_ff), n), f"x_ref must be {len(pb.u_ff)} x {n}, got {pb.x_ref.shape}"),
        (pb.K.shape == (m, n), f"K must be {m} x {n}, got {pb.K.shape}"),
        (pb.action_min.shape == (m,) and pb.action_max.shape == (m,), "action_min / action_max need one bound per action"),
        (all(0 <= i < n for i in pb.angle_states), f"angle_states {pb.angle_states} outside the {n} states"),
    ]
    for ok, problem in checks:
        if not ok:
            raise PlaybackError(f"{path}: {problem}")
    for name in ("u_ff", "x_ref", "K", "action_min", "action_max"):
        if not np.all(np.isfinite(getattr(pb, name))):
            raise PlaybackError(f"{path}: {name} has non-finite entries")
    if states is not None and tuple(states) != pb.states:
        raise PlaybackError(f"{path}: recorded for states {list(pb.states)}, expected {list(states)}")
    if actions is not None and tuple(actions) != pb.actions:
        raise PlaybackError(f"{path}: recorded for actions {list(pb.actions)}, expected {list(actions)}")
    return pb


def playback_from_internals(times: Sequence[float], internals: Sequence[dict[str, Any]], K: np.ndarray,
                            states: Sequence[str], actions: Sequence[str], action_min: Sequence[float],
                            action_max: Sequence[float], angle_states: Sequence[int], source: str) -> Playback:
    """A playback from a run's per-step controller internals (``u0_star``, ``reference``), e.g. the
    ``/controller/internals`` topic of a recording or ``ControllerUnit.internals()`` per step."""
    times = list(times)
    if len(times) < 1 or len(times) != len(internals):
        raise PlaybackError(f"need one internals record per time, got {len(times)} times, {len(internals)} records")
    dt = (times[-1] - times[0]) / (len(times) - 1) if len(times) > 1 else 0.01
    u_ff = np.array([r["u0_star"] for r in internals], dtype=float)
    x_ref = np.array([r["reference"] for r in internals], dtype=float)
    return Playback(dt=float(dt), t0=float(times[0]), states=tuple(states), actions=tuple(actions), u_ff=u_ff,
                    x_ref=x_ref, K=np.asarray(K, dtype=float).reshape(len(actions), len(states)),
                    action_min=np.asarray(action_min, dtype=float), action_max=np.asarray(action_max, dtype=float),
                    angle_states=tuple(angle_states), source=source)


class PlaybackController:
    """The light controller (module docstring) with the ControllerUnit interface."""

    def __init__(self, playback: Playback):
        self.pb = playback
        # plain Python lists: on an emulated CPU each small numpy call costs more than this loop
        self._u_ff = playback.u_ff.tolist()
        self._x_ref = playback.x_ref.tolist()
        self._K = playback.K.tolist()
        self._lo, self._hi = playback.action_min.tolist(), playback.action_max.tolist()
        self._angles = set(playback.angle_states)
        self._n = len(playback.states)
        self._k = 0
        self._e = [0.0] * self._n
        self._fb = [0.0] * len(playback.actions)
        self._u = [0.0] * len(playback.actions)

    def reset(self, t0: float, x0: np.ndarray) -> None:
        self._k = 0

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        pb = self.pb
        xs = [float(v) for v in np.asarray(x).reshape(-1)]
        if len(xs) != self._n or not all(math.isfinite(v) for v in xs):
            raise ValueError(f"PlaybackController.step: state must be {self._n} finite numbers, got {xs}")
        k = min(max(int(round((t - pb.t0) / pb.dt)), 0), len(self._u_ff) - 1)
        ref = self._x_ref[k]
        e = [xi - ri for xi, ri in zip(xs, ref)]
        for i in self._angles:
            e[i] = wrap_angle(e[i])
        fb = [-sum(kij * ej for kij, ej in zip(row, e)) for row in self._K]
        u = [min(max(ff + f, lo), hi) for ff, f, lo, hi in zip(self._u_ff[k], fb, self._lo, self._hi)]
        self._k, self._e, self._fb, self._u = k, e, fb, u
        return np.array(u)

    def internals(self) -> dict[str, float | list[float]]:
        return {"playback_index": float(self._k), "u0_star": list(self._u_ff[self._k]),
                "reference": list(self._x_ref[self._k]), "error": list(self._e),
                "feedback_term": list(self._fb), "K": [v for row in self._K for v in row], "u": list(self._u)}
