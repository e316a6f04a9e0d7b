"""Generate the offline training set of the vehicle network by driving the Vehicle FMU.

The paper (Sec. III-C.1) trains on human driving at 10 Hz: zig-zag laps at 20-25 km/h and laps
trying to hold 40 km/h, both directions, at several friction levels. Here the reference driver
(plant_models.driver) plays the human: each maneuver is one direction, one cruise speed, one
uniform friction, with a seeded random-walk steering disturbance (the driver's ``steer_noise``),
a zig-zag target offset on the slow maneuvers and a seeded piecewise-constant offset on the speed
command, so the data cover steer and speed inputs the pure-pursuit driver alone would not give.

The driver decides once per MPC period dt1 = 0.1 s and its command is held over the ten 10 ms
FMU steps -- exactly the action model of the controller. At every period the state
(vx, vy, r, px, py, yaw) and the held action (steer, v_des) are sampled. The file holds the
transitions x -> x_next under u with the H-1 previous (state, action) pairs (most recent first),
in the format `toast train vehicle --data FILE` reads:

  python tools/gen_vehicle_data.py --seed 0 --out build/data/vehicle_drives.npz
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


@dataclass(frozen=True)
class Maneuver:
    direction: int  # +1 counter-clockwise, -1 clockwise
    v_ref: float  # cruise speed [m/s]
    mu: float  # uniform road friction
    weave: float  # zig-zag amplitude [m]
    duration: float  # [s]


def default_maneuvers(duration: float) -> list[Maneuver]:
    """Slow zig-zag and fast laps in both directions on a spread of friction values."""
    out = []
    for mu, slow, fast in ((1.0, 25.0, 40.0), (0.7, 22.0, 40.0), (0.5, 20.0, 40.0)):
        for direction in (1, -1):
            out.append(Maneuver(direction, slow / 3.6, mu, 1.5, duration))
            out.append(Maneuver(direction, fast / 3.6, mu, 0.0, duration))
    return out


def drive_maneuver(fmu_path: Path, m: Maneuver, rng: np.random.Generator, steer_noise: float,
                   speed_offset: float, s0: float) -> dict[str, np.ndarray]:
    """One maneuver: arrays of the sampled states (K+1, 6) and held actions (K, 2)."""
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
    offset, hold = 0.0, 0
    try:
        for _ in range(n):
            out = dict(zip(names, sim.get(names)))
            xs.append([out[k] for k in STATE_OUTPUTS])
            steer, speed = driver.command(DT1, out["x"], out["y"], out["yaw"], out["vx"], out["s_track"])
            if hold <= 0:  # a new speed offset every 1-3 s
                offset = float(rng.uniform(-speed_offset, speed_offset))
                hold = int(rng.integers(10, 31))
            hold -= 1
            speed = max(0.0, speed + offset)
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
    """Transitions with the H-1 previous pairs (most recent first) from one maneuver's samples."""
    K = len(u)
    pairs = np.concatenate([x[:K], u], axis=1)
    ks = np.arange(history - 1, K)
    past = np.stack([pairs[ks - j] for j in range(1, history)], axis=1) if history > 1 else np.zeros((len(ks), 0, 8))
    return {"x": x[ks], "u": u[ks], "x_next": x[ks + 1], "past": past}


def generate(seed: int, duration: float, history: int, steer_noise: float, speed_offset: float,
             fmu_path: Path | None = None, maneuvers: list[Maneuver] | None = None) -> dict[str, np.ndarray]:
    """All maneuvers; one numpy Generator seeded ``seed`` drives every random draw, in order."""
    from plant_models import ensure_fmu

    fmu_path = fmu_path or ensure_fmu("Vehicle", 3)
    rng = np.random.default_rng(seed)
    maneuvers = maneuvers if maneuvers is not None else default_maneuvers(duration)
    parts: dict[str, list[np.ndarray]] = {"x": [], "u": [], "x_next": [], "past": [], "maneuver": []}
    for i, m in enumerate(maneuvers):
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help=".npz file to write")
    p.add_argument("--duration", type=float, default=120.0, help="seconds per maneuver (default 120 = the paper's 2 min; 12 maneuvers)")
    p.add_argument("--history", type=int, default=4, help="history length H (default 4)")
    p.add_argument("--steer-noise", type=float, default=0.004, help="std of the driver's steering random walk [rad]")
    p.add_argument("--speed-offset", type=float, default=2.0, help="max |offset| on the speed command [m/s]")
    a = p.parse_args(argv)
    if (a.seed < 0 or a.history < 1 or not (math.isfinite(a.duration) and a.duration > DT1 * (a.history + 1))
            or not (math.isfinite(a.steer_noise) and a.steer_noise >= 0)
            or not (math.isfinite(a.speed_offset) and a.speed_offset >= 0)):
        print(f"gen_vehicle_data: bad arguments: seed {a.seed} (>= 0), history {a.history} (>= 1), duration "
              f"{a.duration} (> {DT1 * (a.history + 1)} s), steer-noise {a.steer_noise} and speed-offset "
              f"{a.speed_offset} (finite, >= 0)", file=sys.stderr)
        return 2
    if a.out.suffix != ".npz":
        print(f"gen_vehicle_data: --out {a.out}: must end in .npz", file=sys.stderr)
        return 2
    data = generate(a.seed, a.duration, a.history, a.steer_noise, a.speed_offset)
    data["generator_command"] = np.asarray(
        f"python tools/gen_vehicle_data.py --seed {a.seed} --out {a.out} --duration {a.duration!r} "
        f"--history {a.history} --steer-noise {a.steer_noise!r} --speed-offset {a.speed_offset!r}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(a.out, **data)
    x = data["x"]
    print(f"wrote {a.out}: {len(x)} transitions, vx {x[:, 0].min():.1f}..{x[:, 0].max():.1f} m/s, "
          f"|vy| max {np.abs(x[:, 1]).max():.2f} m/s, |r| max {np.abs(x[:, 2]).max():.2f} rad/s, seed {a.seed}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
