"""A scripted reference driver for the Vehicle FMU: pure pursuit on the track centreline and a
speed loop on a friction-aware speed profile. It drives laps for data generation and tests.

Commands are the FMU's inputs (the paper's action): `steer_cmd` (road-wheel angle) and
`speed_cmd` (desired speed for the FMU's own low-level speed controller). The driver's speed loop
is a PI trim on top of a speed profile: the profile limits the speed to what the friction under
each corner allows, braking in time at a planned deceleration.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plant_models.track import Track, ZoneTable, fmu_parameters
from plant_models.vehicle import VehicleSimulation

GRAVITY = 9.81


@dataclass
class DriverConfig:
    """Tuning of the reference driver (SI units)."""

    v_ref: float = 30.0 / 3.6          # cruise speed [m/s]
    direction: int = 1                 # +1 counter-clockwise (increasing s), -1 clockwise
    wheelbase: float = 2.984           # [m]
    rear_axle_offset: float = 1.641    # CG to rear axle (the pure-pursuit reference point) [m]
    lookahead_min: float = 6.0         # [m]
    lookahead_time: float = 0.6        # lookahead grows with speed [s]
    steer_max: float = 0.53            # [rad]
    lateral_fraction: float = 0.75     # corner speed uses this fraction of mu g
    decel_plan: float = 2.5            # planned braking before corners [m/s^2]
    speed_kp: float = 0.3              # speed trim, proportional [-]
    speed_ki: float = 0.05             # speed trim, integral [1/s]
    speed_trim_max: float = 2.0        # |trim| limit [m/s]
    weave_amplitude: float = 0.0       # zig-zag: lateral target offset amplitude [m]
    weave_wavelength: float = 60.0     # zig-zag wavelength along the track [m]
    steer_noise: float = 0.0           # std of a random-walk steering disturbance [rad]

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ValueError(f"DriverConfig.direction = {self.direction}: must be +1 or -1")
        for name in ("v_ref", "wheelbase", "lookahead_min", "steer_max", "lateral_fraction", "decel_plan"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DriverConfig.{name} = {getattr(self, name)}: must be > 0")


@dataclass
class ReferenceDriver:
    """Pure pursuit + speed profile with PI trim. `rng` drives the optional steering noise."""

    track: Track
    zones: ZoneTable
    config: DriverConfig = field(default_factory=DriverConfig)
    rng: np.random.Generator | None = None
    _integral: float = 0.0
    _noise: float = 0.0
    _profile_s: np.ndarray = field(init=False, repr=False)
    _profile_v: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.config.steer_noise > 0 and self.rng is None:
            raise ValueError("ReferenceDriver: steer_noise needs an rng (numpy Generator) for determinism")
        self._profile_s, self._profile_v = self._speed_profile()

    def _speed_profile(self, ds: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Speed allowed at each arc length: corner limit sqrt(f mu g / |kappa|), then a braking
        envelope in the driving direction (two passes around the closed lap)."""
        cfg, L = self.config, self.track.length
        s = np.arange(0.0, L, ds)
        _, _, _, curv = self.track.pose_at(s)
        mu = self.zones.mu_at(s, L)
        with np.errstate(divide="ignore"):
            v = np.minimum(cfg.v_ref, np.sqrt(cfg.lateral_fraction * mu * GRAVITY / np.abs(curv)))
        n = len(s)
        step = cfg.direction  # the next sample in the driving direction
        for _ in range(2):
            for i in range(n - 1, -1, -1) if step == 1 else range(n):
                j = (i + step) % n
                v[i] = min(v[i], math.sqrt(v[j] ** 2 + 2 * cfg.decel_plan * ds))
        return s, v

    def target_speed(self, s: float) -> float:
        """The profile's speed at arc length s (linear between its 1 m samples)."""
        n = len(self._profile_v)
        u = (s % self.track.length) / (self._profile_s[1] - self._profile_s[0])
        i = int(u) % n
        f = u - int(u)
        return float((1 - f) * self._profile_v[i] + f * self._profile_v[(i + 1) % n])

    def reset(self) -> None:
        self._integral = 0.0
        self._noise = 0.0

    def command(self, dt: float, x: float, y: float, yaw: float, vx: float,
                s: float | None = None) -> tuple[float, float]:
        """(steer_cmd, speed_cmd) for the current pose and speed; s: the CG's arc length if
        known (the FMU outputs it), else projected here."""
        cfg, L = self.config, self.track.length
        if s is None:
            s = float(self.track.project(x, y)[0])
        lookahead = max(cfg.lookahead_min, cfg.lookahead_time * max(vx, 0.0))
        xr = x - cfg.rear_axle_offset * math.cos(yaw)
        yr = y - cfg.rear_axle_offset * math.sin(yaw)
        s_t = (s + cfg.direction * (lookahead - cfg.rear_axle_offset)) % L
        tx, ty, tpsi, _ = self.track.pose_scalar(s_t)
        if cfg.weave_amplitude > 0:
            off = cfg.weave_amplitude * math.sin(2 * math.pi * s_t / cfg.weave_wavelength)
            tx, ty = tx - off * math.sin(tpsi), ty + off * math.cos(tpsi)
        dx, dy = tx - xr, ty - yr
        alpha = math.atan2(dy, dx) - yaw
        ld = max(math.hypot(dx, dy), 1e-3)
        steer = math.atan2(2.0 * cfg.wheelbase * math.sin(alpha), ld)
        if cfg.steer_noise > 0:
            self._noise = 0.98 * self._noise + cfg.steer_noise * float(self.rng.standard_normal())
            steer += self._noise
        steer = min(max(steer, -cfg.steer_max), cfg.steer_max)

        v_t = self.target_speed(s + cfg.direction * 0.5 * lookahead)
        err = v_t - vx
        trim = cfg.speed_kp * err + cfg.speed_ki * self._integral
        if abs(trim) < cfg.speed_trim_max:
            self._integral += err * dt
        trim = min(max(trim, -cfg.speed_trim_max), cfg.speed_trim_max)
        return steer, max(0.0, v_t + trim)


# ---- running the FMU with the driver ---------------------------------------------------------

LOG_OUTPUTS = ("x", "y", "yaw", "vx", "vy", "yaw_rate", "ax", "ay", "steer", "s_track", "d_track",
               "mu_lf", "mu_rf", "mu_lr", "mu_rr", "slip_angle_lf", "slip_angle_lr", "roll")


def start_parameters(track: Track, zones: ZoneTable, direction: int, speed: float,
                     s0: float = 0.0) -> dict[str, object]:
    """FMU parameters for a start on the centreline at arc length s0, heading along `direction`."""
    x, y, psi, _ = track.pose_at(s0)
    yaw = float(psi) if direction == 1 else float(psi) + math.pi
    params = fmu_parameters(track, zones)
    params.update({"x0": float(x), "y0": float(y), "yaw0": yaw, "vx0": float(speed)})
    return params


def drive(fmu_path: str | Path, track: Track, zones: ZoneTable, config: DriverConfig | None = None,
          duration: float = 130.0, laps: int | None = 1, h: float = 0.01, fmi_version: int = 3,
          rng: np.random.Generator | None = None, extra_parameters: dict[str, object] | None = None
          ) -> dict[str, np.ndarray]:
    """Drive the FMU with the reference driver from the start line; stops after `laps` laps (or
    `duration`). Returns the logged outputs, commands, track cost M and lap times."""
    from plant_models.track import GateTimer

    config = config or DriverConfig()
    driver = ReferenceDriver(track, zones, config, rng=rng)
    sim = VehicleSimulation(fmu_path, fmi_version)
    params = start_parameters(track, zones, config.direction, config.v_ref)
    params.update(extra_parameters or {})
    sim.start(params)
    timer = GateTimer(track, config.direction)
    timer.start_lap(0.0)
    log: dict[str, list[float]] = {n: [] for n in ("t", *LOG_OUTPUTS, "steer_cmd", "speed_cmd", "M")}
    n_steps = int(round(duration / h))
    try:
        for _ in range(n_steps):
            out = dict(zip(LOG_OUTPUTS, sim.get(LOG_OUTPUTS)))
            steer, speed = driver.command(h, out["x"], out["y"], out["yaw"], out["vx"], out["s_track"])
            sim.set("steer_cmd", steer)
            sim.set("speed_cmd", speed)
            log["t"].append(sim.t)
            for n in LOG_OUTPUTS:
                log[n].append(out[n])
            log["steer_cmd"].append(steer)
            log["speed_cmd"].append(speed)
            log["M"].append(abs(out["d_track"]) / track.half_width)
            timer.update(sim.t, out["s_track"])
            if laps is not None and len(timer.laps) >= laps:
                break
            sim.step(h)
    finally:
        sim.close()
    result = {k: np.asarray(v) for k, v in log.items()}
    result["lap_times"] = np.asarray(timer.laps)
    result["corner_times"] = {k: np.asarray(v) for k, v in timer.corner_times.items()}  # type: ignore[assignment]
    return result
