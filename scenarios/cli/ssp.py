"""Export a scenario as an SSP 1.0 package (`toast ssp export SCENARIO --out RIG.ssp`) or check
one (`toast ssp check RIG.ssp`), or build one FMU from it with FMU Manipulation Toolbox
(`toast ssp container RIG.ssp --out RIG.fmu`).

The package holds SystemStructure.ssd (plant FMU + native controller FMU, their connections, the
experiment), the FMUs and .ssv parameter sets under resources/, and the scenario file and DBC
under extra/, so other FMI tools (libcosim, fmpy.ssp, FMU Manipulation Toolbox) run the closed
loop and `toast run RIG.ssp` rebuilds the SIL run. docs/integration.md, "SSP".
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from scenarios.errors import UsageError

ACTIONS = ("export", "container", "check")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="ssp_action", metavar="ACTION")
    sub.required = True
    p = sub.add_parser("export", help="write a scenario's rig as an SSP 1.0 package",
                       description="write a scenario's rig (plant FMU, native controller FMU, connections, "
                                   "parameters) as an SSP 1.0 package")
    p.add_argument("scenario", help="library scenario name or path to a .toml file")
    p.add_argument("--out", type=Path, required=True, help="the .ssp file to write")
    p.add_argument("--fmi-version", type=int, choices=(3, 2), default=3, dest="fmi_version",
                   help="FMI version of both FMUs (default: %(default)s; libcosim and fmpy.ssp need 2)")
    p.add_argument("--variant", choices=("standard", "toolbox"), default="standard",
                   help="toolbox: add system-level output connectors for the plant's states (FMU Manipulation "
                        "Toolbox exposes no outputs without them; libcosim rejects them) (default: %(default)s)")
    p.add_argument("--coupling", choices=("direct", "can"), default="direct",
                   help="how `toast run RIG.ssp` couples the units (default: %(default)s, as the SSD's signal "
                        "connections say)")
    p.add_argument("--seed", type=int, help="override the scenario's seed (the controller's seed parameter)")
    p.add_argument("--duration", type=float, help="override the scenario's duration (s): the stop time")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set",
                   help="override any scenario key as `toast run --set` does (e.g. wind.profile=\"none\")")
    p.add_argument("--controller-fmu", type=Path, dest="controller_fmu",
                   help="ship this native controller FMU (toast fmus export-controller --native) instead of "
                        "building one")
    p.set_defaults(_ssp_main=export_main)
    b = sub.add_parser("container", help="build one FMU from an SSP package with FMU Manipulation Toolbox",
                       description="build one co-simulation FMU (FMI 2.0) from an SSP package with FMU Manipulation "
                                   "Toolbox: bound values as start values, the plant's outputs exposed; plain "
                                   "fmpy.simulate_fmu runs it")
    b.add_argument("ssp", type=Path, help="the .ssp file")
    b.add_argument("--out", type=Path, required=True, help="the container .fmu to write")
    b.add_argument("--parallel", action="store_true",
                   help="step the FMUs in parallel (values one step late, as libcosim); default: sequential, "
                        "controller then plant, as our engine")
    b.set_defaults(_ssp_main=container_main)
    c = sub.add_parser("check", help="check an SSP package (archive, SSD, FMUs, connections, parameters)",
                       description="check an SSP package as `toast run` reads it: one line per component")
    c.add_argument("ssp", type=Path, help="the .ssp file")
    c.set_defaults(_ssp_main=check_main)


def main(args: argparse.Namespace) -> int:
    return int(args._ssp_main(args) or 0)


def export_main(args: argparse.Namespace) -> int:
    import math

    from scenarios.ssp.export import export

    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed: must be >= 0, got {args.seed}")
    overrides: dict = {}
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise UsageError(f"--duration: must be a finite number > 0, got {args.duration:g}")
        overrides["duration"] = args.duration
    from scenarios.cli.run import _set

    for item in args.set:
        _set(overrides, item)
    result = export(args.scenario, args.out, fmi_version=args.fmi_version, variant=args.variant,
                    controller_fmu=args.controller_fmu, overrides=overrides, coupling=args.coupling, seed=args.seed)
    comps = ", ".join(f"{c.name} ({Path(c.source).name})" for c in result.system.components)
    print(f"wrote {result.path} (SSP 1.0, FMI {args.fmi_version}.0, {args.variant}): {comps}; "
          f"{len(result.system.connections)} connections, "
          f"{sum(len(p.values) for p in result.parameter_sets.values())} parameters")
    return 0


def container_main(args: argparse.Namespace) -> int:
    from scenarios.ssp.archive import open_rig
    from scenarios.ssp.container import build_container

    with open_rig(args.ssp) as rig:
        out = build_container(rig, args.out, sequential=not args.parallel)
    mode = "parallel" if args.parallel else "sequential"
    print(f"wrote {out} (FMI 2.0 container, {mode}; fmpy.simulate_fmu runs it)")
    return 0


def check_main(args: argparse.Namespace) -> int:
    import posixpath

    from scenarios.ssp import schema
    from scenarios.ssp.archive import open_rig

    with open_rig(args.ssp) as rig:
        problems = schema.problems((rig.folder / "SystemStructure.ssd").read_bytes(), "ssd")
        for comp in rig.system.components:
            for b in comp.bindings:
                data = (rig.folder / posixpath.normpath(b)).read_bytes()
                problems += [f"{b}: {p}" for p in schema.problems(data, "ssv")]
        print("SSP 1.0 schema: " + (f"{len(problems)} problems (readable all the same), the first: {problems[0]}"
                                    if problems else "valid (SystemStructure.ssd and the bound .ssv files)"))
        for comp in rig.system.components:
            print(f"{comp.name}: {Path(comp.source).name} (FMI {rig.fmi_versions[comp.name]}), "
                  f"{len(rig.parameters.get(comp.name, {}))} bound parameters")
        print(f"{len(rig.system.connections)} connections, stop time {rig.system.stop_time} s, "
              f"step {rig.system.step_size} s; {'toast rig data' if rig.meta else 'no toast rig data'} in extra/")
    sys.stdout.flush()
    return 0
