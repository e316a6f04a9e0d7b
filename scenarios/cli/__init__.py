"""The `toast` command line: a thin dispatcher over one module per sub-command (this package).

Each module defines ``add_arguments(parser)`` (argparse only, cheap to import) and
``main(args) -> int``; heavy imports (torch, fmpy) happen inside ``main`` so that
``toast --help`` stays fast. A UsageError from a command is one line on stderr and exit 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from scenarios.errors import UsageError

# (sub-command, module in scenarios.cli, one-line help). Order is the order of --help.
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("run", "run", "run a SIL scenario and write run.mcap, can.log, summary.json, plot.png"),
    ("fmus", "fmus", "build the plant FMUs, or export the controller as an FMU"),
    ("train", "train", "train a neural dynamics model (pendulum, cartpole, vehicle)"),
    ("bench", "bench", "run a benchmark and print a table"),
    ("mcap", "mcap", "check or recover an MCAP recording"),
    ("node", "node", "run the controller or a plant as a real-time CAN node"),
    ("report", "report", "write a report (Markdown + PNG figures) from recorded vehicle races"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="toast",
        description="TOAST SIL testbed: FMI plant models, a learned-model MPC controller, "
        "virtual CAN and MCAP recording.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, module_name, help_text in COMMANDS:
        try:
            module = importlib.import_module(f"scenarios.cli.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"scenarios.cli.{module_name}":
                raise
            continue  # sub-command not implemented in this checkout
        p = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip(),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_main=module.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._main(args) or 0)
    except UsageError as exc:
        print(f"toast {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"toast {args.command}: interrupted", file=sys.stderr)
        return 130
