"""`toast fmus export-controller`: the C controller as an FMI 3.0 and/or FMI 2.0 co-simulation FMU
that needs no Python (toast_controller/export/native_fmu.py; the default), or with `--python` the
torch reference unit as an FMI 3.0 co-simulation FMU (pythonfmu3).

Called by scenarios/cli/fmus.py, which owns the `fmus` sub-command; this module only adds the
`export-controller` action.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from plant_models.registry import plant_names
from scenarios.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, type=Path, help="trained model file (toast train output)")
    parser.add_argument("--plant", required=True, choices=plant_names(),
                        help="which plant the controller drives (plant_models.registry)")
    parser.add_argument("--out", type=Path, default=Path("build/fmus/ToastController.fmu"),
                        help="FMU file to write (default: %(default)s)")
    parser.add_argument("--target", choices=("up", "down"), default="up", help="task target posture")
    parser.add_argument("--config", type=Path, default=None,
                        help="JSON object of ControllerConfig fields (smppi: nested object) that set the "
                             "FMU's parameter start values")
    parser.add_argument("--native", action="store_true",
                        help="the native C controller (fmu_src/toast_controller), the default: no Python, numpy "
                             "or torch on the importing machine; same variables as the pythonfmu3 FMU")
    parser.add_argument("--python", action="store_true",
                        help="the torch reference unit as a pythonfmu3 FMU (FMI 3.0 only; the importing machine "
                             "needs CPython 3.11 with numpy, scipy and torch)")
    parser.add_argument("--fmi-version", choices=("3", "2", "both"), default="3",
                        help="FMI version of the native FMU written to --out; 'both' writes FMI 3 to "
                             "--out and FMI 2 beside it as <stem>_fmi2.fmu (default: %(default)s)")


def main(args: argparse.Namespace) -> int:
    from toast_controller.export.builder import ExportError, build_controller_fmu, default_config
    from toast_controller.export.interface import config_from_json

    config = None
    if args.config is not None:
        if not args.config.is_file():
            raise UsageError(f"{args.config}: controller config file not found")
        try:
            config = config_from_json(args.config.read_text(), default_config(args.plant))
        except (ValueError, TypeError) as exc:
            raise UsageError(f"{args.config}: {exc}") from None
    if args.native and args.python:
        raise UsageError("--native and --python: choose one")
    if not args.python:
        return _native(args, config)
    if args.fmi_version != "3":
        raise UsageError("--fmi-version 2 / both: the pythonfmu3 FMU (--python) is FMI 3.0 only")
    try:
        out = build_controller_fmu(args.model, args.plant, args.out, config=config, target=args.target)
    except ExportError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {out} (FMI 3.0 co-simulation, validated by fmpy; needs Python with numpy, scipy and torch)")
    return 0


def _native(args: argparse.Namespace, config) -> int:
    from toast_controller.export.builder import ExportError
    from toast_controller.export.native_fmu import build_native_controller_fmus
    from toast_controller.native import NativeError

    outs = {"3": {3: args.out}, "2": {2: args.out},
            "both": {3: args.out, 2: args.out.with_name(f"{args.out.stem}_fmi2.fmu")}}[args.fmi_version]
    try:
        written = build_native_controller_fmus(args.model, args.plant, outs, config=config, target=args.target)
    except (ExportError, NativeError) as exc:
        raise UsageError(str(exc)) from None
    for version, out in written.items():
        print(f"wrote {out} (FMI {version}.0 co-simulation, native C controller, validated by fmpy; "
              "needs no Python)")
    return 0
