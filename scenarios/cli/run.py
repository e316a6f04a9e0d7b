"""Run a SIL scenario: plant FMU + controller unit over CAN, recorded to DIR.

Writes DIR/run.mcap (open it in Foxglove), DIR/can.log (candump), DIR/summary.json and
DIR/plot.png. SCENARIO is a library name (see --list), a path to a TOML file, or an SSP package
(toast ssp export; docs/integration.md section 5).
Exit status: 0 when the scenario's pass criteria hold, 1 when they do not or a unit failed,
2 for a bad scenario file or argument, 130 / 143 for a run that SIGINT / SIGTERM stopped (after a
whole step: run.mcap finished, an `interrupted` event, summary.json's `interrupted`; a second
signal ends the process at once).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from scenarios.ssp.rig_run import PreparedRig

CONTROLLER_CHOICES = ("none", "low_gain", "high_gain", "toast", "constant", "pd")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?",
                   help="library scenario name, path to a .toml file, or an SSP package RIG.ssp (toast ssp export)")
    p.add_argument("--controller", choices=CONTROLLER_CHOICES,
                   help="override the scenario's controller (feedback kind, or the constant / pd units)")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--out", type=Path, help="output folder (default runs/<scenario>)")
    p.add_argument("--duration", type=float, help="override the scenario's duration (s)")
    p.add_argument("--interface",
                   help="override the scenario's CAN interface: a python-can interface name (virtual, socketcan "
                        "for a kernel bus such as vcan0, pcan, kvaser, ...)")
    p.add_argument("--channel", help="override the scenario's CAN channel (e.g. vcan0)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the loop to wall-clock time (for kernel buses with nodes in other processes)")
    p.add_argument("--controller-fmu", type=Path, dest="controller_fmu",
                   help="drive this controller FMU (toast fmus export-controller) through fmpy instead of the "
                        "in-process controller")
    p.add_argument("--native", action="store_true",
                   help="the SMPPI controller kinds in C (the default wherever the plant has a native cost; "
                        "toast_controller/native.py, no torch once the model's record file is cached; the "
                        "rollouts on one thread per 500 samples, at most one per core: [controller.native] "
                        "threads, TOAST_NATIVE_THREADS): the same as --set 'controller.implementation=\"native\"'")
    p.add_argument("--python", action="store_true",
                   help="the SMPPI controller kinds as the torch reference unit (toast_controller/unit.py) "
                        "instead of C: the same as --set 'controller.implementation=\"python\"'")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set",
                   help="override any scenario key, dotted path and a TOML value, repeatable; e.g. "
                        "--set controller.parameters.smppi.num_samples=1000 --set race.laps=3")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the library scenarios and exit")


def main(args: argparse.Namespace) -> int:
    from scenarios.math_threads import limit_math_threads

    limit_math_threads()  # before numpy / torch load
    import json
    import math

    from scenarios import scenario_file
    from scenarios.errors import UsageError

    if args.list:
        for name in scenario_file.library():
            print(name)
        return 0
    if not args.scenario:
        raise UsageError("missing SCENARIO (a library name or a .toml path; --list shows the library)")
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed: must be >= 0, got {args.seed}")
    if args.seed is not None and args.seed > scenario_file.MAX_SEED:
        raise UsageError(f"--seed: must be <= 2**63-1, got {args.seed}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration: must be a finite number > 0, got {args.duration:g}")
    from scenarios.engine import EngineError, RunInterrupted, run_scenario
    from scenarios.recording.run_folder import RunFolderError

    name = Path(args.scenario).stem
    out = args.out or Path("runs") / name
    overrides: dict = {}
    if args.duration is not None:
        overrides["duration"] = args.duration
    for item in args.set:
        _set(overrides, item)
    if args.native and args.python:
        raise UsageError("--native and --python: choose one")
    if args.native or args.python:
        if args.controller_fmu is not None:
            raise UsageError(f"--{'native' if args.native else 'python'} and --controller-fmu: choose one "
                             "(the FMU carries its own implementation)")
        overrides.setdefault("controller", {})["implementation"] = "native" if args.native else "python"
    can = {k: v for k, v in (("interface", args.interface), ("channel", args.channel)) if v is not None}
    if args.realtime:
        can["realtime"] = True
    if can:
        overrides.setdefault("can", {}).update(can)
    factory = None
    if args.controller_fmu is not None:
        from scenarios.controller_fmu import controller_fmu_factory

        factory = controller_fmu_factory(args.controller_fmu)
    kwargs = dict(controller=args.controller, seed=args.seed, out_dir=out, progress=not args.quiet,
                  overrides=overrides or None, controller_factory=factory)
    rig = _ssp_rig(args, overrides)  # SCENARIO an .ssp package: its scenario, FMUs and bound values
    if rig is not None:
        kwargs.update(rig.run_kwargs())
    try:
        result = run_scenario(rig.scenario if rig else args.scenario, **kwargs)
    except RunFolderError as exc:
        raise UsageError(f"--out {exc}") from None
    except RunInterrupted as exc:  # SIGINT / SIGTERM: the run ended cleanly after a whole step
        print(f"toast run: {exc}" + (f" (recording and summary in {out})" if exc.started else ""), file=sys.stderr)
        return 128 + exc.signum  # 130 / 143, what a shell reports for a command the signal ended
    except EngineError as exc:
        print(f"toast run: run failed: {exc} (recording and summary in {out})", file=sys.stderr)
        return 1
    finally:
        if rig is not None:
            rig.close()
    s = result.summary
    print(json.dumps({k: s[k] for k in ("scenario", "controller", "seed", "sim_time_s", "real_time_factor",
                                         "state_cost_mean", "derivative_action_mean", "tracking_error_rms",
                                         "success")}))
    print(f"can: {s['can']['frames']} frames, {s['can']['counter_errors']} counter errors, "
          f"{s['can']['crc_errors']} CRC errors, {s['can']['timeouts']} timeouts; events: "
          f"{', '.join(f'{k} {v}' for k, v in s['events'].items()) or 'none'}")
    race = s.get("race")
    if race is not None:
        corners = ", ".join(f"{k}: {c['time_mean_s']:.2f} s" if c["time_mean_s"] is not None else f"{k}: -"
                            for k, c in race["corners"].items())
        print(f"race: {race['laps_completed']}/{race['laps_planned']} laps completed, {race['laps_failed']} failed; "
              f"lap times {', '.join(f'{v:.2f}' for v in race['lap_times_s']) or '-'} s; mean corner times {corners}")
    print(f"wrote {out}/run.mcap, can.log, summary.json, plot.png")
    return 0 if s["success"] else 1


def _ssp_rig(args: argparse.Namespace, overrides: dict) -> "PreparedRig | None":
    """An .ssp SCENARIO prepared for the run (scenarios/ssp/rig_run.py), or None for a scenario file."""
    if not str(args.scenario).lower().endswith(".ssp"):
        return None
    from scenarios.errors import UsageError
    from scenarios.ssp.rig_run import prepare

    for flag, value in (("--controller", args.controller), ("--controller-fmu", args.controller_fmu),
                        ("--native", args.native or None)):
        if value is not None:
            raise UsageError(f"{flag}: an SSP package brings its own controller FMU and its parameters")
    return prepare(args.scenario, seed=args.seed, overrides=overrides)


def _set(overrides: dict, item: str) -> None:
    """``a.b.c=VALUE`` into ``overrides`` as nested tables; VALUE is read as a TOML value (a bare word
    that is not one is taken as a string)."""
    import tomllib

    from scenarios import scenario_file
    from scenarios.errors import UsageError

    key, sep, raw = item.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(p.strip() for p in parts):
        raise UsageError(f"--set {item!r}: expected KEY=VALUE with a dotted KEY, e.g. race.laps=3")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    except ValueError:  # Python's int-string limit: not a word to take as a string, a number too long
        raise UsageError(f"--set {key.strip()}: an integer of more than {scenario_file.MAX_INT_DIGITS} digits "
                         f"(integers are 64-bit: {scenario_file.MIN_INT} .. {scenario_file.MAX_INT})") from None
    except RecursionError:
        raise UsageError(f"--set {key.strip()}: the value nests arrays or tables too deeply") from None
    table = overrides
    for p in parts[:-1]:
        nxt = table.setdefault(p.strip(), {})
        if not isinstance(nxt, dict):
            raise UsageError(f"--set {item!r}: {p.strip()} is set to a value and a table")
        table = nxt
    table[parts[-1].strip()] = value
