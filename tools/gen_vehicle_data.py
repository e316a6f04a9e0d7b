"""Generate the offline training set of the vehicle network by driving the Vehicle FMU.

Two protocols (``--protocol``):

``paper`` (the paper's Sec. V-B protocol, docs/vehicle_data.md): five maneuvers -- zig-zag at
20-25 km/h counter-clockwise and clockwise, laps trying to hold 40 km/h counter-clockwise and
clockwise, and sliding at the friction limits on a flat pad (open-loop steering steps, ramps and
sines up to lock combined with full-throttle, full-brake and hold speed commands) -- each at the
seven uniform frictions 0.4, 0.5, ..., 1.0, two minutes each: 35 maneuvers, 70 minutes at 10 Hz.
``--validation-out`` writes the validation drives (the paper's validation friction set, default
0.8 and corners 0.95 ... 0.45, not in the training data; 40 km/h and zig-zag, both directions) as a
second file in the same format. ``--sensor-noise`` adds seeded Gaussian measurement noise to the
recorded states (default off).

``legacy`` (the default, kept bit for bit so that the shipped vehicle_mlp.pt stays reproducible):
12 maneuvers on the race track -- slow zig-zag and fast laps, both directions, uniform friction
1.0, 0.7 and 0.5.

On the track the reference driver (plant_models.driver) plays the human: pure pursuit on the
centreline with a seeded random-walk steering disturbance (the driver's ``steer_noise``), a
zig-zag target offset on the slow maneuvers and a seeded piecewise-constant offset on the speed
command, so the data cover steer and speed inputs the pure-pursuit driver alone would not give.

The driver decides once per MPC period dt1 = 0.1 s and its command is held over the ten 10 ms
FMU steps -- exactly the action model of the controller. At every period the state
(vx, vy, r, px, py, yaw) and the held action (steer, v_des) are sampled. The file holds the
transitions x -> x_next under u with the H-1 previous (state, action) pairs (most recent first),
in the format `toast train vehicle --data FILE` reads:

  python tools/gen_vehicle_data.py --seed 0 --out build/data/vehicle_drives.npz
  python tools/gen_vehicle_data.py --protocol paper --seed 0 --out build/data/vehicle_protocol.npz \
      --validation-out build/data/vehicle_protocol_validation.npz

Paper protocol, runs and segments: a maneuver is 2 min of driving; if the FMU stops it (the
rollover error beyond roll_limit = 0.35 rad, or any other step error) or the sliding car stops
or spins (vx < 2 m/s), the run is cut at the last completed period and the FMU restarts (a new
instance at a fresh start) until the maneuver has its 1200 periods. Transitions never cross a
cut: each run ("segment") gives its own transitions, its first H-1 samples only serve as history.

Determinism: one seed drives every draw. The paper protocol gives each maneuver its own numpy
Generator from ``SeedSequence(seed, spawn_key=(stream, index))`` (stream 0 training drives,
1 validation drives, 2 and 3 their sensor noise), so the same seed gives identical arrays, and the
noise option changes the recorded states only (the driving is the same with or without noise).
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DT1 = 0.1  # MPC period = sampling period [s]
H_FMU = 0.01  # FMU communication step [s]
STATE_OUTPUTS = ("vx", "vy", "yaw_rate", "x", "y", "yaw")  # -> controller state (vx, vy, r, px, py, yaw)
STATE_NAMES = ("vx", "vy", "r", "px", "py", "yaw")
AUX_OUTPUTS = ("ax", "ay", "roll", "slip_angle_lf", "slip_angle_lr")  # diagnostics (never noisy)
GRAVITY = 9.81
PAPER_FRICTIONS = (0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
CRUISE_SPEED = 40.0 / 3.6  # the paper's "trying to maintain 40 km/h"
ZIGZAG_WEAVE = 1.5  # zig-zag lateral target amplitude [m] (wavelength 60 m, the driver's default)
ZIGZAG_OFFSET = 0.7  # paper protocol: max |speed-command offset| on zig-zag [m/s] (keeps 20-25 km/h)
CRUISE_OFFSET = 1.0  # ... and on the 40 km/h laps [m/s]
V_STOP = 2.0  # a sliding run below this vx has stopped or spun: cut and restart [m/s]
# A run that rolls over loses its tip-up: the trailing samples with |roll| above this [rad]. Steady
# cornering at the limit rolls the car ~0.11 rad at 1 g; beyond ~0.15 rad at mu >= 0.9 the MB model
# runs away (|ay| grows past mu g: the tyre's camber term raises grip as the body rolls) to the
# FMU's roll_limit 0.35 rad within 0.2-0.3 s, a regime the controller never drives in.
ROLL_TRIM = 0.15
MAX_RESTARTS = 200  # per maneuver; more means something is wrong with the set-up

# Sensor-noise presets: absolute std per recorded state (vx, vy, r, px, py, yaw), SI units.
# "ins": a survey-grade GNSS-INS of the OxTS RT3000 class used for vehicle-dynamics logging
# (docs/vehicle_data.md "Measurement noise"): velocity 0.05 km/h RMS = 0.014 m/s for both body
# components of the velocity vector, yaw rate 0.1 deg/s = 0.0017 rad/s (automotive-grade gyro
# noise at 10 Hz), RTK position 0.01 m, heading 0.1 deg = 0.0017 rad.
SENSOR_NOISE_PRESETS: dict[str, tuple[float, ...]] = {
    "off": (0.0,) * 6,
    "ins": (0.014, 0.014, 0.0017, 0.01, 0.01, 0.0017),
}


class UsageError(ValueError):
    """A bad argument (the command line answers exit 2)."""


def parse_sensor_noise(text: str) -> tuple[float, ...]:
    """'off', a preset name ('ins') or 'name=std,...' with names from vx, vy, r, px, py, yaw
    (absolute std in m/s, rad/s, m, rad; unnamed states get 0)."""
    text = text.strip()
    if text in SENSOR_NOISE_PRESETS:
        return SENSOR_NOISE_PRESETS[text]
    std = [0.0] * 6
    for item in text.split(","):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in STATE_NAMES:
            raise UsageError(f"--sensor-noise {text!r}: expected 'off', one of the presets "
                             f"{sorted(SENSOR_NOISE_PRESETS)} or name=std,... with names from {', '.join(STATE_NAMES)}")
        try:
            v = float(value)
        except ValueError:
            raise UsageError(f"--sensor-noise {text!r}: {name}={value!r} is not a number") from None
        if not (math.isfinite(v) and v >= 0):
            raise UsageError(f"--sensor-noise {text!r}: {name} std must be finite and >= 0, got {v}")
        std[STATE_NAMES.index(name)] = v
    return tuple(std)


@dataclass(frozen=True)
class Maneuver:
    direction: int  # +1 counter-clockwise, -1 clockwise
    v_ref: float  # cruise speed [m/s] (sliding: unused)
    mu: float  # uniform road friction (friction "validation": the preset's default, for the table)
    weave: float  # zig-zag amplitude [m]
    duration: float  # [s]
    kind: str = "track"  # "track": the reference driver on the race track; "slide": the flat pad
    speed_offset: float | None = None  # max |offset| on the speed command; None: the generator's value
    friction: str = "uniform"  # "uniform": ZoneTable(mu); else a plant_models.track preset ("validation")

    @property
    def label(self) -> str:
        if self.kind == "slide":
            return f"slide mu {self.mu:.1f}"
        what = "zig-zag" if self.weave > 0 else f"{self.v_ref * 3.6:.0f} km/h"
        where = f"mu {self.mu:.1f}" if self.friction == "uniform" else self.friction
        return f"{what} {'ccw' if self.direction == 1 else 'cw'} {where}"


def default_maneuvers(duration: float) -> list[Maneuver]:
    """Legacy protocol: slow zig-zag and fast laps in both directions on a spread of friction values."""
    out = []
    for mu, slow, fast in ((1.0, 25.0, 40.0), (0.7, 22.0, 40.0), (0.5, 20.0, 40.0)):
        for direction in (1, -1):
            out.append(Maneuver(direction, slow / 3.6, mu, 1.5, duration))
            out.append(Maneuver(direction, fast / 3.6, mu, 0.0, duration))
    return out


def zigzag_speed(mu: float) -> float:
    """Zig-zag cruise speed: 20 km/h at mu 0.4 rising linearly to 25 km/h at mu 1.0 [m/s]."""
    return (20.0 + 5.0 * min(max((mu - 0.4) / 0.6, 0.0), 1.0)) / 3.6


def paper_maneuvers(duration: float = 120.0, frictions: tuple[float, ...] = PAPER_FRICTIONS) -> list[Maneuver]:
    """The paper's five maneuvers x the seven uniform frictions (35 x 2 min)."""
    out = []
    for mu in frictions:
        out.append(Maneuver(1, zigzag_speed(mu), mu, ZIGZAG_WEAVE, duration, speed_offset=ZIGZAG_OFFSET))
        out.append(Maneuver(-1, zigzag_speed(mu), mu, ZIGZAG_WEAVE, duration, speed_offset=ZIGZAG_OFFSET))
        out.append(Maneuver(1, CRUISE_SPEED, mu, 0.0, duration, speed_offset=CRUISE_OFFSET))
        out.append(Maneuver(-1, CRUISE_SPEED, mu, 0.0, duration, speed_offset=CRUISE_OFFSET))
        out.append(Maneuver(1, 0.0, mu, 0.0, duration, kind="slide"))
    return out


def validation_maneuvers(duration: float = 120.0) -> list[Maneuver]:
    """The paper's validation drives: the validation friction set, 40 km/h and zig-zag, both directions."""
    from plant_models.track import PRESETS

    mu = PRESETS["validation"][0]
    v_zz = 22.5 / 3.6
    return [Maneuver(1, CRUISE_SPEED, mu, 0.0, duration, speed_offset=CRUISE_OFFSET, friction="validation"),
            Maneuver(-1, CRUISE_SPEED, mu, 0.0, duration, speed_offset=CRUISE_OFFSET, friction="validation"),
            Maneuver(1, v_zz, mu, ZIGZAG_WEAVE, duration, speed_offset=ZIGZAG_OFFSET, friction="validation"),
            Maneuver(-1, v_zz, mu, ZIGZAG_WEAVE, duration, speed_offset=ZIGZAG_OFFSET, friction="validation")]


@dataclass
class _SpeedOffset:
    """The seeded piecewise-constant offset on the driver's speed command: a new one, uniform in
    [-limit, limit], every 1-3 s (10-30 periods)."""

    rng: np.random.Generator
    limit: float
    offset: float = 0.0
    hold: int = 0

    def apply(self, speed: float) -> float:
        if self.hold <= 0:
            self.offset = float(self.rng.uniform(-self.limit, self.limit))
            self.hold = int(self.rng.integers(10, 31))
        self.hold -= 1
        return max(0.0, speed + self.offset)


def drive_maneuver(fmu_path: Path, m: Maneuver, rng: np.random.Generator, steer_noise: float,
                   speed_offset: float, s0: float) -> dict[str, np.ndarray]:
    """Legacy protocol, one maneuver: arrays of the sampled states (K+1, 6) and held actions (K, 2)."""
    from plant_models.driver import DriverConfig, ReferenceDriver, start_parameters
    from plant_models.track import ZoneTable, build_race_track
    from plant_models.vehicle import VehicleSimulation

    track = build_race_track()
    zones = ZoneTable(m.mu)
    cfg = DriverConfig(v_ref=m.v_ref, direction=m.direction, weave_amplitude=m.weave, steer_noise=steer_noise)
    driver = ReferenceDriver(track, zones, cfg, rng=rng)
    sim = VehicleSimulation(fmu_path, 3, instance_name="datagen")
    sim.start(start_parameters(track, zones, m.direction, m.v_ref, s0=s0))
    sub = int(round(DT1 / H_FMU))
    n = int(round(m.duration / DT1))
    names = STATE_OUTPUTS + ("s_track",)
    xs, us = [], []
    offset = _SpeedOffset(rng, speed_offset)
    try:
        for _ in range(n):
            out = dict(zip(names, sim.get(names)))
            xs.append([out[k] for k in STATE_OUTPUTS])
            steer, speed = driver.command(DT1, out["x"], out["y"], out["yaw"], out["vx"], out["s_track"])
            speed = offset.apply(speed)
            us.append([steer, speed])
            sim.set("steer_cmd", steer)
            sim.set("speed_cmd", speed)
            for _ in range(sub):
                sim.step(H_FMU)
        out = dict(zip(names, sim.get(names)))
        xs.append([out[k] for k in STATE_OUTPUTS])
    finally:
        sim.close()
    x = np.asarray(xs, dtype=np.float64)
    if not np.all(np.isfinite(x)):
        raise RuntimeError(f"maneuver {m}: the FMU returned non-finite states")
    return {"x": x, "u": np.asarray(us, dtype=np.float64)}


def transitions(x: np.ndarray, u: np.ndarray, history: int) -> dict[str, np.ndarray]:
    """Transitions with the H-1 previous pairs (most recent first) from one run's samples."""
    K = len(u)
    pairs = np.concatenate([x[:K], u], axis=1)
    ks = np.arange(history - 1, K)
    past = np.stack([pairs[ks - j] for j in range(1, history)], axis=1) if history > 1 else np.zeros((len(ks), 0, 8))
    return {"x": x[ks], "u": u[ks], "x_next": x[ks + 1], "past": past}


def generate(seed: int, duration: float, history: int, steer_noise: float, speed_offset: float,
             fmu_path: Path | None = None, maneuvers: list[Maneuver] | None = None,
             progress: bool = False) -> dict[str, np.ndarray]:
    """Legacy protocol: all maneuvers; one numpy Generator seeded ``seed`` drives every random draw, in order."""
    from plant_models import ensure_fmu

    fmu_path = fmu_path or ensure_fmu("Vehicle", 3)
    rng = np.random.default_rng(seed)
    maneuvers = maneuvers if maneuvers is not None else default_maneuvers(duration)
    parts: dict[str, list[np.ndarray]] = {"x": [], "u": [], "x_next": [], "past": [], "maneuver": []}
    for i, m in enumerate(_progress(maneuvers, progress, "legacy maneuvers")):
        s0 = float(rng.uniform(0.0, 1016.0))
        raw = drive_maneuver(fmu_path, m, rng, steer_noise, speed_offset, s0)
        tr = transitions(raw["x"], raw["u"], history)
        for k, v in tr.items():
            parts[k].append(v)
        parts["maneuver"].append(np.full(len(tr["x"]), i, dtype=np.int32))
    data = {k: np.concatenate(v) for k, v in parts.items()}
    data["maneuvers"] = np.asarray([[m.direction, m.v_ref, m.mu, m.weave, m.duration] for m in maneuvers])
    data["seed"] = np.asarray(seed)
    data["dt"] = np.asarray(DT1)
    data["history"] = np.asarray(history)
    return data


def _progress(items, enabled: bool, desc: str):
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="maneuver")


# ---- paper protocol ----------------------------------------------------------------------------

@dataclass(frozen=True)
class SlideConfig:
    """The open-loop sliding driver on the flat pad (SI units).

    Phases of phase_min..phase_max s, each with a longitudinal mode -- full throttle (speed command
    v_throttle, far above vx, so the speed controller saturates at the drive limit), full brake
    (speed command 0: the brake limit, with the FMU's ABS) or hold (the speed at the phase start)
    -- and a steering shape towards a target angle |target| in steer_min..steer_max, random sign:
    a step, a linear ramp from the last command, or a sine of that amplitude. Below v_low the mode
    becomes throttle, above v_high brake (for the rest of the phase), so vx stays in the range the
    controller drives in."""

    v_low: float = 5.0
    v_high: float = 15.0
    v_throttle: float = 20.0
    v_start: tuple[float, float] = (6.0, 12.0)
    phase_min: float = 1.0
    phase_max: float = 3.0
    steer_min: float = 0.1
    steer_max: float = 0.53  # the FMU's road-wheel lock
    p_throttle: float = 0.4
    p_brake: float = 0.35  # hold: the rest
    p_step: float = 0.4
    p_ramp: float = 0.35  # sine: the rest
    sine_period: tuple[float, float] = (1.5, 4.0)


class SlidingDriver:
    """Open-loop steering and speed commands for the sliding maneuver (see SlideConfig)."""

    def __init__(self, rng: np.random.Generator, config: SlideConfig | None = None):
        self.rng, self.cfg = rng, config or SlideConfig()
        self.left, self.k = 0, 0
        self.steer = 0.0
        self.mode, self.shape = "hold", "step"
        self.start, self.target, self.period, self.n, self.hold_speed = 0.0, 0.0, 1.0, 1, 0.0

    def _new_phase(self, vx: float) -> None:
        c, r = self.cfg, self.rng
        self.n = self.left = max(1, int(round(r.uniform(c.phase_min, c.phase_max) / DT1)))
        self.k = 0
        p = r.random()
        self.mode = "throttle" if p < c.p_throttle else "brake" if p < c.p_throttle + c.p_brake else "hold"
        p = r.random()
        self.shape = "step" if p < c.p_step else "ramp" if p < c.p_step + c.p_ramp else "sine"
        self.target = float((1.0 if r.random() < 0.5 else -1.0) * r.uniform(c.steer_min, c.steer_max))
        self.period = float(r.uniform(*c.sine_period))
        self.start = self.steer
        self.hold_speed = vx

    def command(self, vx: float) -> tuple[float, float]:
        c = self.cfg
        if self.left <= 0:
            self._new_phase(vx)
        self.left -= 1
        self.k += 1
        if self.shape == "step":
            steer = self.target
        elif self.shape == "ramp":
            steer = self.start + (self.target - self.start) * self.k / self.n
        else:
            steer = self.target * math.sin(2 * math.pi * self.k * DT1 / self.period)
        if vx < c.v_low:
            self.mode = "throttle"
        elif vx > c.v_high:
            self.mode = "brake"
        speed = c.v_throttle if self.mode == "throttle" else 0.0 if self.mode == "brake" else self.hold_speed
        self.steer = min(max(steer, -c.steer_max), c.steer_max)
        return self.steer, speed


class _Run:
    """One FMU instance whose log is captured (a rollover is told from other errors by its message)."""

    def __init__(self, fmu_path: Path, params: dict[str, object]):
        from plant_models.vehicle import VehicleSimulation

        self.messages: list[str] = []
        self.sim = VehicleSimulation(fmu_path, 3, instance_name="datagen")
        instantiate = self.sim.fmu.instantiate
        self.sim.fmu.instantiate = lambda **kw: instantiate(logMessage=self._log, **kw)
        try:
            self.sim.start(params)
        except Exception:
            self.close()
            raise

    def _log(self, env, status, category, message) -> None:
        self.messages.append(message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message))

    def close(self) -> None:
        self.sim.close()


def _start(fmu_path: Path, m: Maneuver, rng: np.random.Generator, track, zones, slide: SlideConfig) -> _Run:
    from plant_models.driver import start_parameters

    s0 = float(rng.uniform(0.0, track.length))
    if m.kind == "slide":
        # the flat pad: uniform friction (no zones, so the FMU applies mu_default under every
        # wheel whatever the position), a random heading and speed; the car may leave the track
        x, y, psi, _ = track.pose_at(s0)
        params = start_parameters(track, zones, 1, 0.0, s0=s0)
        params.update({"yaw0": float(psi) + float(rng.uniform(-math.pi, math.pi)),
                       "vx0": float(rng.uniform(*slide.v_start))})
    else:
        params = start_parameters(track, zones, m.direction, m.v_ref, s0=s0)
    return _Run(fmu_path, params)


def drive_protocol_maneuver(fmu_path: Path, m: Maneuver, rng: np.random.Generator, steer_noise: float,
                            speed_offset: float, slide: SlideConfig | None = None) -> dict:
    """One paper-protocol maneuver of round(duration / dt1) periods, in runs cut at FMU errors
    (rollover) and, sliding, at a stop or spin (vx < V_STOP). Returns the runs' samples
    (states (K+1, 6), actions (K, 2), diagnostics (K+1, 5)), the count of each cut and of the
    periods trimmed off rollovers (ROLL_TRIM)."""
    from plant_models.driver import DriverConfig, ReferenceDriver
    from plant_models.track import ZoneTable, build_race_track, preset_zones

    slide = slide or SlideConfig()
    track = build_race_track()
    zones = ZoneTable(m.mu) if m.friction == "uniform" else preset_zones(m.friction, track)
    offset_max = m.speed_offset if m.speed_offset is not None else speed_offset
    sub = int(round(DT1 / H_FMU))
    remaining = int(round(m.duration / DT1))
    names = STATE_OUTPUTS + AUX_OUTPUTS + ("s_track",)
    runs: list[dict[str, np.ndarray]] = []
    cuts = {"rollover": 0, "fmu_error": 0, "stopped": 0}
    starts, trimmed = 0, 0
    while remaining > 0:
        starts += 1
        if starts > MAX_RESTARTS:
            raise RuntimeError(f"maneuver {m.label}: more than {MAX_RESTARTS} restarts ({cuts})")
        run = _start(fmu_path, m, rng, track, zones, slide)
        if m.kind == "slide":
            policy = SlidingDriver(rng, slide)
        else:
            cfg = DriverConfig(v_ref=m.v_ref, direction=m.direction, weave_amplitude=m.weave, steer_noise=steer_noise)
            driver = ReferenceDriver(track, zones, cfg, rng=rng)
            offset = _SpeedOffset(rng, offset_max)
        xs, aux, us = [], [], []
        reason = "complete"
        try:
            while True:
                out = dict(zip(names, run.sim.get(names)))
                xs.append([out[k] for k in STATE_OUTPUTS])
                aux.append([out[k] for k in AUX_OUTPUTS])
                if len(us) == remaining:
                    break
                if m.kind == "slide":
                    if out["vx"] < V_STOP:
                        reason = "stopped"
                        break
                    steer, speed = policy.command(out["vx"])
                else:
                    steer, speed = driver.command(DT1, out["x"], out["y"], out["yaw"], out["vx"], out["s_track"])
                    speed = offset.apply(speed)
                us.append([steer, speed])
                run.sim.set("steer_cmd", steer)
                run.sim.set("speed_cmd", speed)
                try:
                    for _ in range(sub):
                        run.sim.step(H_FMU)
                except Exception:  # fmpy raises on an error status: cut at the last completed period
                    us.pop()
                    reason = "rollover" if any("rolled over" in msg for msg in run.messages) else "fmu_error"
                    break
        finally:
            run.close()
        if reason != "complete":
            cuts[reason] += 1
        if reason == "rollover":
            keep = len(xs)
            while keep > 1 and abs(aux[keep - 1][2]) > ROLL_TRIM:
                keep -= 1
            trimmed += len(xs) - keep
            xs, aux, us = xs[:keep], aux[:keep], us[:keep - 1]
        x = np.asarray(xs, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"maneuver {m.label}: the FMU returned non-finite states")
        if us:
            runs.append({"x": x, "u": np.asarray(us, dtype=np.float64), "aux": np.asarray(aux, dtype=np.float64),
                         "reason": reason})
            remaining -= len(us)
    return {"runs": runs, "cuts": cuts, "trimmed": trimmed}


def add_sensor_noise(x: np.ndarray, std: tuple[float, ...], rng: np.random.Generator) -> np.ndarray:
    """Recorded states = true states + independent Gaussian noise N(0, std_i^2) per state and sample."""
    s = np.asarray(std, dtype=np.float64)
    if not np.any(s > 0):
        return x
    return x + rng.standard_normal(x.shape) * s


def generate_protocol(seed: int, maneuvers: list[Maneuver], history: int = 4, steer_noise: float = 0.004,
                      speed_offset: float = 2.0, sensor_noise: tuple[float, ...] = SENSOR_NOISE_PRESETS["off"],
                      fmu_path: Path | None = None, stream: int = 0, progress: bool = False,
                      desc: str = "paper protocol", slide: SlideConfig | None = None) -> dict[str, np.ndarray]:
    """Drive ``maneuvers`` (module docstring: runs, seeding); arrays in `toast train`'s format plus
    bookkeeping: ``maneuver`` and ``segment`` (run) index per transition, ``aux`` diagnostics at x
    (``aux_names``; true values), ``cuts`` [rollover, fmu_error, stopped] per maneuver and
    ``rollover_trimmed_periods`` per maneuver."""
    from plant_models import ensure_fmu

    if len(sensor_noise) != 6:
        raise ValueError(f"sensor_noise: 6 std values (vx, vy, r, px, py, yaw), got {len(sensor_noise)}")
    fmu_path = fmu_path or ensure_fmu("Vehicle", 3)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("x", "u", "x_next", "past", "maneuver", "segment", "aux")}
    cuts = np.zeros((len(maneuvers), 3), dtype=np.int32)
    trimmed = np.zeros(len(maneuvers), dtype=np.int32)
    segment = 0
    bar = _progress(range(len(maneuvers)), progress, desc)
    for i in bar:
        m = maneuvers[i]
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream, i)))
        noise_rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream + 2, i)))
        res = drive_protocol_maneuver(fmu_path, m, rng, steer_noise, speed_offset, slide)
        cuts[i] = [res["cuts"]["rollover"], res["cuts"]["fmu_error"], res["cuts"]["stopped"]]
        trimmed[i] = res["trimmed"]
        for run in res["runs"]:
            x = add_sensor_noise(run["x"], sensor_noise, noise_rng)
            tr = transitions(x, run["u"], history)
            n = len(tr["x"])
            for k, v in tr.items():
                parts[k].append(v)
            parts["aux"].append(run["aux"][history - 1:history - 1 + n])
            parts["maneuver"].append(np.full(n, i, dtype=np.int32))
            parts["segment"].append(np.full(n, segment, dtype=np.int32))
            segment += 1
        if progress:
            bar.set_postfix(maneuver=m.label, rollovers=int(cuts[:, 0].sum()), restarts=int(cuts.sum()))
    data = {k: np.concatenate(v) for k, v in parts.items()}
    data["maneuvers"] = np.asarray([[m.direction, m.v_ref, m.mu, m.weave, m.duration] for m in maneuvers])
    data["maneuver_kind"] = np.asarray([m.kind for m in maneuvers])
    data["maneuver_friction"] = np.asarray([m.friction for m in maneuvers])
    data["maneuver_label"] = np.asarray([m.label for m in maneuvers])
    data["aux_names"] = np.asarray(AUX_OUTPUTS)
    data["cuts"] = cuts
    data["rollover_trimmed_periods"] = trimmed
    data["sensor_noise_std"] = np.asarray(sensor_noise, dtype=np.float64)
    data["seed"] = np.asarray(seed)
    data["dt"] = np.asarray(DT1)
    data["history"] = np.asarray(history)
    return data


# ---- command line ------------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--protocol", choices=("legacy", "paper"), default="legacy",
                   help="legacy: the 12 maneuvers of the shipped vehicle_mlp.pt (default); paper: the paper's 35")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help=".npz file to write")
    p.add_argument("--duration", type=float, default=120.0, help="seconds per maneuver (default 120 = the paper's 2 min)")
    p.add_argument("--history", type=int, default=4, help="history length H (default 4)")
    p.add_argument("--steer-noise", type=float, default=0.004, help="std of the driver's steering random walk [rad]")
    p.add_argument("--speed-offset", type=float, default=None,
                   help=f"max |offset| on the speed command [m/s] (default: legacy 2.0; paper {ZIGZAG_OFFSET} "
                        f"zig-zag, {CRUISE_OFFSET} at 40 km/h)")
    p.add_argument("--sensor-noise", default="off",
                   help="paper protocol: Gaussian noise on the recorded states: off (default), a preset "
                        f"({', '.join(k for k in SENSOR_NOISE_PRESETS if k != 'off')}) or name=std,... "
                        "(absolute std; names vx, vy, r, px, py, yaw)")
    p.add_argument("--validation-out", type=Path, default=None,
                   help="paper protocol: also write the validation drives (validation friction set) to this .npz")
    p.add_argument("--validation-duration", type=float, default=None, help="seconds per validation drive (default --duration)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _check(a: argparse.Namespace) -> tuple[float, ...]:
    val_duration = a.duration if a.validation_duration is None else a.validation_duration
    if (a.seed < 0 or a.history < 1 or not (math.isfinite(a.duration) and a.duration > DT1 * (a.history + 1))
            or not (math.isfinite(val_duration) and val_duration > DT1 * (a.history + 1))
            or not (math.isfinite(a.steer_noise) and a.steer_noise >= 0)
            or not (a.speed_offset is None or (math.isfinite(a.speed_offset) and a.speed_offset >= 0))):
        raise UsageError(f"bad arguments: seed {a.seed} (>= 0), history {a.history} (>= 1), duration "
                         f"{a.duration} and validation duration {val_duration} (> {DT1 * (a.history + 1):.1f} s), "
                         f"steer-noise {a.steer_noise} and speed-offset {a.speed_offset} (finite, >= 0)")
    for name, path in (("--out", a.out), ("--validation-out", a.validation_out)):
        if path is not None and path.suffix != ".npz":
            raise UsageError(f"{name} {path}: must end in .npz")
    if a.validation_out is not None and a.validation_out.resolve() == a.out.resolve():
        raise UsageError(f"--validation-out {a.validation_out}: must differ from --out")
    noise = parse_sensor_noise(a.sensor_noise)
    if a.protocol == "legacy" and (any(noise) or a.validation_out is not None or a.validation_duration is not None):
        raise UsageError("--sensor-noise, --validation-out and --validation-duration belong to --protocol paper")
    return noise


def _command(a: argparse.Namespace, out: Path) -> str:
    cmd = f"python tools/gen_vehicle_data.py --seed {a.seed} --out {out} --duration {a.duration!r} --history {a.history} " \
          f"--steer-noise {a.steer_noise!r}"
    if a.protocol == "legacy":
        return cmd + f" --speed-offset {(2.0 if a.speed_offset is None else a.speed_offset)!r}"
    cmd = "python tools/gen_vehicle_data.py --protocol paper" + cmd[len("python tools/gen_vehicle_data.py"):]
    if a.speed_offset is not None:
        cmd += f" --speed-offset {a.speed_offset!r}"
    if a.sensor_noise != "off":
        cmd += f" --sensor-noise {a.sensor_noise}"
    if a.validation_out is not None:
        cmd += f" --validation-out {a.validation_out}"
    if a.validation_duration is not None:
        cmd += f" --validation-duration {a.validation_duration!r}"
    return cmd


def _summary(path: Path, data: dict[str, np.ndarray]) -> str:
    x = data["x"]
    s = (f"wrote {path}: {len(x)} transitions, vx {x[:, 0].min():.1f}..{x[:, 0].max():.1f} m/s, "
         f"|vy| max {np.abs(x[:, 1]).max():.2f} m/s, |r| max {np.abs(x[:, 2]).max():.2f} rad/s, seed {int(data['seed'])}")
    if "cuts" in data:
        c = data["cuts"].sum(axis=0)
        s += f"; runs cut: {c[0]} rollover, {c[1]} other FMU error, {c[2]} stopped/spun ({int(data['segment'].max()) + 1} runs)"
    return s


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        noise = _check(a)
    except UsageError as exc:
        print(f"gen_vehicle_data: {exc}", file=sys.stderr)
        return 2
    progress = not a.quiet
    if a.protocol == "legacy":
        data = generate(a.seed, a.duration, a.history, a.steer_noise, 2.0 if a.speed_offset is None else a.speed_offset,
                        progress=progress)
        data["generator_command"] = np.asarray(_command(a, a.out))
        outputs = [(a.out, data)]
    else:
        offset = 2.0 if a.speed_offset is None else a.speed_offset
        mans = paper_maneuvers(a.duration)
        if a.speed_offset is not None:
            mans = [Maneuver(m.direction, m.v_ref, m.mu, m.weave, m.duration, m.kind, None, m.friction) for m in mans]
        data = generate_protocol(a.seed, mans, a.history, a.steer_noise, offset, noise, progress=progress,
                                 desc="paper protocol (training)")
        data["generator_command"] = np.asarray(_command(a, a.out))
        data["validation"] = np.asarray(False)
        outputs = [(a.out, data)]
        if a.validation_out is not None:
            vdur = a.duration if a.validation_duration is None else a.validation_duration
            vmans = validation_maneuvers(vdur)
            if a.speed_offset is not None:
                vmans = [Maneuver(m.direction, m.v_ref, m.mu, m.weave, m.duration, m.kind, None, m.friction) for m in vmans]
            vdata = generate_protocol(a.seed, vmans, a.history, a.steer_noise, offset, noise, stream=1,
                                      progress=progress, desc="paper protocol (validation)")
            vdata["generator_command"] = np.asarray(_command(a, a.out))
            vdata["validation"] = np.asarray(True)
            outputs.append((a.validation_out, vdata))
    for path, d in outputs:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **d)
        print(_summary(path, d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
