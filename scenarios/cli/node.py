"""Run the controller or the plant as a real-time CAN node (a separate process per node).

  toast node plant --scenario pendulum_swingup_random_wind --interface socketcan --channel vcan0
  toast node controller --scenario pendulum_swingup_random_wind --interface socketcan --channel vcan0
  toast node controller ... --light playback.json     # fixed gain + recorded feed-forward, no torch
  toast node record-light --scenario S --out playback.json   # make that file from an in-process run

Each node paces itself at the scenario's step (10 ms) on the wall clock, uses the scenario's DBC
wiring, counters, CRC and supervision, and writes run.mcap, can.log and summary.json to --out.
SIGINT or SIGTERM stop it cleanly (recording closed). Details: docs/integration.md.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from scenarios.errors import UsageError


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="scenario name (library) or TOML path")
    p.add_argument("--seed", type=int, default=None, help="run seed (default: the scenario's)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="role", metavar="ROLE")
    sub.required = True
    for role, help_text in (("plant", "the plant FMU with its CAN adapter"),
                            ("controller", "the controller with its CAN adapter")):
        p = sub.add_parser(role, help=help_text)
        _common(p)
        p.add_argument("--interface", default="socketcan",
                       help="python-can interface (default %(default)s; virtual, or any other python-can knows: pcan, kvaser, ...)")
        p.add_argument("--channel", default="vcan0")
        p.add_argument("--out", type=Path, default=Path(f"runs/node_{role}"), help="output folder")
        p.add_argument("--duration", type=float, default=None,
                       help="seconds to run (default: the scenario's duration; 0: until SIGINT/SIGTERM)")
        p.add_argument("--rx-wait", type=float, default=0.006, dest="rx_wait",
                       help="a step waits for its input frames until period start + this many seconds (default: %(default)s)")
        if role == "plant":
            p.add_argument("--fmu", type=Path, default=None,
                           help="plant FMU file (default: build/fmus/<Model>.fmu, built when missing or stale)")
        if role == "controller":
            p.add_argument("--controller", default=None, help="controller kind (default: the scenario's)")
            p.add_argument("--light", type=Path, default=None,
                           help="playback file: fixed-gain feedback on a recorded feed-forward (no torch)")
            p.add_argument("--native", action="store_true",
                           help="the native C controller (the default where the plant has a native cost; as the "
                                "scenario key controller.implementation = \"native\")")
            p.add_argument("--python", action="store_true",
                           help="the torch reference unit instead (as controller.implementation = \"python\")")
    p = sub.add_parser("record-light", help="record a light-mode playback file from an in-process run")
    _common(p)
    p.add_argument("--out", type=Path, required=True, help="playback JSON file to write")
    p.add_argument("--controller", default=None, help="controller kind to record (default: the scenario's)")
    p.add_argument("--duration", type=float, default=None, help="seconds to record (default: the scenario's)")
    p.add_argument("--gain", type=float, nargs="+", required=True,
                   help="the fixed feedback gain K, row-major (actions x states)")


def main(args: argparse.Namespace) -> int:
    if args.role == "record-light":
        from scenarios.node import record_light

        path = record_light(args.scenario, args.out, gain=args.gain, controller=args.controller, seed=args.seed,
                            duration=args.duration)
        print(f"wrote {path}")
        return 0
    from scenarios.node import NodeOptions, run_node

    if args.duration is not None and not math.isfinite(args.duration):
        raise UsageError(f"--duration: must be a number of seconds, got {args.duration}")
    options = NodeOptions(role=args.role, scenario=args.scenario, interface=args.interface, channel=args.channel,
                          out_dir=args.out, duration=args.duration, seed=args.seed,
                          controller=getattr(args, "controller", None), light=getattr(args, "light", None),
                          fmu=getattr(args, "fmu", None), native=getattr(args, "native", False),
                          python=getattr(args, "python", False),
                          rx_wait_s=args.rx_wait)
    summary = run_node(options)
    return 1 if summary["error"] else 0
