"""Build the plant FMUs (`toast fmus build`) or export the controller as an FMU
(`toast fmus export-controller`).
"""
# Each action is a module with add_arguments(parser) and main(args) -> int, listed in ACTIONS;
# an action whose module is missing from this checkout is left out. `build` writes
# build/fmus/<Model>.fmu (FMI 3.0) and build/fmus/fmi2/<Model>.fmu (FMI 2.0) from fmu_src/.
from __future__ import annotations

import argparse
import importlib
import sys

from scenarios.errors import UsageError

# (action, module that implements it, one-line help). "" = this module's build_* functions.
ACTIONS: tuple[tuple[str, str, str], ...] = (
    ("build", "", "build the plant FMUs (FMI 3.0 and FMI 2.0) with CMake"),
    ("export-controller", "scenarios.cli.fmus_export",
     "export the controller as an FMU (the C controller, FMI 3.0 / 2.0; --python: the torch unit, FMI 3.0)"),
    ("prepare-native", "scenarios.cli.fmus_native",
     "build the C controller's library and the shipped models' record files (no torch at run time)"),
)


def build_add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", action="append", metavar="NAME",
                   help="model identifier to build (repeatable; default: all, e.g. Pendulum, Cartpole)")
    p.add_argument("--verbose", "-v", action="store_true", help="show CMake's output")
    p.add_argument("--jobs", "-j", type=int, default=2, help="parallel compile jobs (default: %(default)s)")


def build_main(args: argparse.Namespace) -> int:
    from plant_models.fmu_build import FmuBuildError, build_fmus, models

    known = models()
    for name in args.model or []:
        if name not in known:
            raise UsageError(f"--model {name}: unknown model; models in fmu_src/: {', '.join(known)}")
    if args.jobs < 1:
        raise UsageError(f"--jobs {args.jobs}: must be at least 1")
    try:
        paths = build_fmus(args.model, quiet=not args.verbose, jobs=args.jobs)
    except FmuBuildError as exc:
        print(f"toast fmus build: error: {exc}", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="fmus_action", metavar="ACTION")
    sub.required = True
    for name, module_name, help_text in ACTIONS:
        if module_name:
            try:
                module = importlib.import_module(module_name)
            except ModuleNotFoundError as exc:
                if exc.name != module_name:
                    raise
                continue
            add, run = module.add_arguments, module.main
        else:
            add, run = build_add_arguments, build_main
        p = sub.add_parser(name, help=help_text, description=help_text)
        add(p)
        p.set_defaults(_fmus_main=run)


def main(args: argparse.Namespace) -> int:
    return int(args._fmus_main(args) or 0)
