"""Command line of the vehicle data generator (the library: plant_models/vehicle_data.py, whose
docstring describes the two protocols):

  python tools/gen_vehicle_data.py --seed 0 --out build/data/vehicle_drives.npz
  python tools/gen_vehicle_data.py --protocol paper --seed 0 --out build/data/vehicle_protocol.npz \
      --validation-out build/data/vehicle_protocol_validation.npz
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from plant_models import vehicle_data
from plant_models.vehicle_data import (CRUISE_OFFSET, DT1, SENSOR_NOISE_PRESETS, ZIGZAG_OFFSET,
                                       DataSpecError, Maneuver, generate, generate_protocol, paper_maneuvers,
                                       parse_sensor_noise, validation_maneuvers)

UsageError = DataSpecError


# ---- command line ------------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=(vehicle_data.__doc__ or "").split("\n\n")[0])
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
