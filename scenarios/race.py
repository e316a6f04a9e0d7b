"""The paper's driving experiment as engine bookkeeping: laps, the reset rule, per-corner metrics.

The paper (Sec. V-B): "when the vehicle left the track, it was placed at the starting point and
started a new lap". Here a lap ends in one of three ways:

- *completed*: the car crosses the start line going forwards (timed by the track's gates);
- *departure*: ``|d| > departure_offset`` (the track's half width by default), the reset rule;
- *plant_error*: the FMU failed a step (the Vehicle FMU's rollover error), handled the same way.

A failed lap puts the car back on the start line (the engine resets the FMU with ``fmi*Reset`` and
the controller with its own reset) and the next lap starts there; the run goes on until ``laps``
laps have ended, or the scenario's duration runs out (the open lap is then reported as unfinished).

The metrics the paper's Table II and figures use are computed from the run's arrays afterwards
(:meth:`Race.summary`): per-corner times between the corner's arc ends, minimum speed and maximum
body slip angle per corner, mean speed, success rate and the derivative action on the straights
(the paper's chattering measure: the RMS of the per-step change of each action where the car is on
a straight, steps across a reset left out).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plant_models.driver import start_parameters
from plant_models.track import GateTimer, Track, ZoneTable, build_race_track, preset_zones

DIRECTIONS = {"clockwise": -1, "counterclockwise": 1}


# [race] limits (docs/engine.md "Limits"): a run ends at its duration anyway, but a count or a speed of 1e308
# is a mistake, and a speed that large makes the vehicle's states and the MPC's cost overflow
MAX_LAPS = 1000
MAX_SPEED_KMH = 400.0  # v_ref_kmh, and start_speed in m/s
MAX_DEPARTURE_OFFSET = 100.0  # m from the centreline


@dataclass(frozen=True)
class RaceConfig:
    """The ``[race]`` table of a vehicle scenario."""

    preset: str = "uniform:1.0"  # friction set: evaluation | validation | uniform:<mu>
    laps: int = 1
    direction: str = "clockwise"
    v_ref_kmh: float = 40.0  # the speed the MPC's cost asks for
    start_speed: float | None = None  # m/s on the start line (None: v_ref)
    reset_on_departure: bool = True  # the paper's rule; False: a departure ends the run
    departure_offset: float | None = None  # m from the centreline (None: the track's half width)

    def __post_init__(self) -> None:
        if self.direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {self.direction!r}")
        if isinstance(self.laps, bool) or not isinstance(self.laps, int) or not 1 <= self.laps <= MAX_LAPS:
            raise ValueError(f"laps must be an integer 1..{MAX_LAPS}, got {self.laps!r}")
        if not (math.isfinite(self.v_ref_kmh) and 0 < self.v_ref_kmh <= MAX_SPEED_KMH):
            raise ValueError(f"v_ref_kmh must be a positive number, at most {MAX_SPEED_KMH:g} km/h, got {self.v_ref_kmh!r}")
        if self.start_speed is not None and not (math.isfinite(self.start_speed)
                                                 and 0 <= self.start_speed <= MAX_SPEED_KMH / 3.6):
            raise ValueError(f"start_speed must be >= 0 m/s, at most {MAX_SPEED_KMH / 3.6:.4g} m/s "
                             f"({MAX_SPEED_KMH:g} km/h), got {self.start_speed!r}")
        if self.departure_offset is not None and not (math.isfinite(self.departure_offset)
                                                      and 0 < self.departure_offset <= MAX_DEPARTURE_OFFSET):
            raise ValueError(f"departure_offset must be a positive number of metres, at most {MAX_DEPARTURE_OFFSET:g}, "
                             f"got {self.departure_offset!r}")
        preset_zones(self.preset)  # raises ValueError naming the preset

    @property
    def sign(self) -> int:
        """+1 towards increasing arc length (counter-clockwise), -1 clockwise (GateTimer's convention)."""
        return DIRECTIONS[self.direction]

    @property
    def v_ref(self) -> float:
        return self.v_ref_kmh / 3.6


@dataclass
class Lap:
    number: int
    t_start: float
    t_end: float = math.nan
    outcome: str = "unfinished"  # completed | departure | plant_error | unfinished
    detail: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"number": self.number, "t_start": round(self.t_start, 6), "t_end": round(self.t_end, 6),
                "time_s": round(self.t_end - self.t_start, 6) if math.isfinite(self.t_end) else None,
                "outcome": self.outcome, **({"detail": self.detail} if self.detail else {})}


@dataclass
class Race:
    """Lap state of one run: fed the plant's (t, s_track, d_track) after every step."""

    config: RaceConfig
    track: Track = field(default_factory=build_race_track)
    laps: list[Lap] = field(default_factory=list)
    resets: list[float] = field(default_factory=list)  # times the car was put back on the start line

    def __post_init__(self) -> None:
        self.zones: ZoneTable = preset_zones(self.config.preset, self.track)
        self.limit = self.config.departure_offset if self.config.departure_offset is not None else self.track.half_width
        self._corner_done: dict[int, list[float]] = {}
        self._timer = self._new_timer(0.0)
        self.laps.append(Lap(1, 0.0))

    def _new_timer(self, t: float) -> GateTimer:
        timer = GateTimer(self.track, self.config.sign)
        timer.start_lap(t)
        return timer

    # -- the plant's start ---------------------------------------------------------------------
    def start_parameters(self) -> dict[str, object]:
        """Vehicle FMU parameters: track, friction zones, start pose on the start line and speed."""
        speed = self.config.start_speed if self.config.start_speed is not None else self.config.v_ref
        return start_parameters(self.track, self.zones, self.config.sign, speed)

    # -- per step ------------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        return len([lap for lap in self.laps if lap.outcome != "unfinished"]) >= self.config.laps

    @property
    def current(self) -> Lap:
        return self.laps[-1]

    def update(self, t: float, s: float, d: float) -> str | None:
        """Feed the state after a step at time t; returns "departure" when the car left the track
        (the caller resets), "completed" when a lap was completed, else None."""
        n_before = len(self._timer.laps)
        self._timer.update(t, s)
        if abs(d) > self.limit:
            return "departure"
        if len(self._timer.laps) > n_before:
            lap = self.current
            lap.t_end, lap.outcome = t, "completed"
            if not self.finished:
                self.laps.append(Lap(lap.number + 1, t))
            return "completed"
        return None

    def fail_lap(self, t: float, outcome: str, detail: str = "") -> None:
        """End the current lap as failed at t; the next one starts at t from the start line."""
        lap = self.current
        lap.t_end, lap.outcome, lap.detail = t, outcome, detail
        self.resets.append(t)
        if not self.finished:
            self.laps.append(Lap(lap.number + 1, t))
        for k, v in self._timer.corner_times.items():
            self._corner_done.setdefault(k, []).extend(v)
        self._timer = self._new_timer(t)

    @property
    def corner_times(self) -> dict[int, list[float]]:
        """Corner times from the gates (entry to exit arc end, interpolated between steps) over the
        whole run; a corner that a reset cut short is not counted."""
        out = {k: list(v) for k, v in self._corner_done.items()}
        for k, v in self._timer.corner_times.items():
            out.setdefault(k, []).extend(v)
        return out

    # -- after the run -------------------------------------------------------------------------
    def summary(self, times: np.ndarray, states: np.ndarray, actions: np.ndarray, s_track: np.ndarray,
                action_names: tuple[str, ...]) -> dict[str, Any]:
        """Table II's figures from the run's arrays (states in the profile's order: vx, vy, yaw_rate, ...)."""
        ended = [lap for lap in self.laps if lap.outcome != "unfinished"]
        completed = [lap for lap in ended if lap.outcome == "completed"]
        vx, vy = states[:, 0], states[:, 1]
        beta = np.degrees(np.arctan2(vy, np.abs(vx))) if len(vx) else np.array([])
        corners: dict[str, dict[str, Any]] = {}
        gate_times = self.corner_times
        for c in self.track.corners:
            on = _in_range(s_track, c.s_start, c.s_end, self.track.length)
            times_c = gate_times.get(c.number, [])
            corners[str(c.number)] = {
                "kind": c.kind,
                "mu": float(self.zones.mu_at(np.array([(c.s_start + c.s_end) / 2]), self.track.length)[0]),
                "times_s": [round(v, 4) for v in times_c],
                "time_mean_s": round(float(np.mean(times_c)), 4) if times_c else None,
                "min_speed_mps": round(float(vx[on].min()), 4) if on.any() else None,
                "max_slip_deg": round(float(np.abs(beta[on]).max()), 4) if on.any() else None,
            }
        straight = self._on_straight(s_track)
        step_ok = straight[1:] & straight[:-1]
        if len(times) > 1 and self.resets:  # steps across a reset are jumps, not chattering
            jump = np.isin(np.round(times[1:], 9), np.round(np.asarray(self.resets), 9))
            step_ok &= ~jump
        du = np.diff(actions, axis=0) if len(actions) > 1 else np.zeros((0, actions.shape[1]))
        deriv = {name: (round(float(np.sqrt(np.mean(du[step_ok, j] ** 2))), 8) if step_ok.any() else None)
                 for j, name in enumerate(action_names)}
        return {
            "preset": self.config.preset, "direction": self.config.direction, "laps_planned": self.config.laps,
            "v_ref_mps": round(self.config.v_ref, 6),
            "laps_ended": len(ended), "laps_completed": len(completed),
            "laps_failed": len([lap for lap in ended if lap.outcome != "completed"]),
            "success_rate": round(len(completed) / self.config.laps, 6),
            "lap_times_s": [round(lap.t_end - lap.t_start, 4) for lap in completed],
            "laps": [lap.as_dict() for lap in self.laps],
            "mean_speed_mps": round(float(np.mean(vx)), 4) if len(vx) else None,
            "corners": corners,
            "derivative_action_straights": deriv,
            "departure_offset_m": self.limit,
        }

    def _on_straight(self, s: np.ndarray) -> np.ndarray:
        mask = np.zeros(len(s), dtype=bool)
        s0 = 0.0
        for seg in self.track.segments:
            if abs(seg.curvature) < 1e-12:
                mask |= (s >= s0) & (s < s0 + seg.length)
            s0 += seg.length
        return mask


def _in_range(s: np.ndarray, a: float, b: float, length: float) -> np.ndarray:
    s = np.asarray(s, dtype=float)
    if a <= b:
        return (s >= a) & (s <= b)
    return (s >= a) | (s <= b)  # the range wraps over the start line
