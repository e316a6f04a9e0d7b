"""`toast fmus export-controller`: the controller unit as an FMI 3.0 co-simulation FMU (pythonfmu3).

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
    try:
        out = build_controller_fmu(args.model, args.plant, args.out, config=config, target=args.target)
    except ExportError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {out} (FMI 3.0 co-simulation, validated by fmpy; needs Python with numpy, scipy and torch)")
    return 0
