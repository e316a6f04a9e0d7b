"""The `toast` command line: a thin dispatcher over one module per sub-command (this package).

Each module defines ``add_arguments(parser)`` (argparse only, cheap to import) and
``main(args) -> int``; heavy imports (torch, fmpy) happen inside ``main`` so that
``toast --help`` stays fast. A UsageError from a command is one line on stderr and exit 2; a
stdout closed early (a pipe into ``head``) ends the command quietly with exit 141 (128 + SIGPIPE).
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
    ("sweep", "sweep", "run a scenario sweep on a Dask cluster and write one results table"),
    ("fmus", "fmus", "build the plant FMUs, or export the controller as an FMU"),
    ("ssp", "ssp", "export a scenario's rig as an SSP package for other FMI tools, or check one"),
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
        rc = int(args._main(args) or 0)
        sys.stdout.flush()  # here, not at exit: a closed pipe is then caught below
        return rc
    except BrokenPipeError:  # stdout closed early (`toast mcap check FILE | head`): quiet, as Unix tools are
        _stdout_to_devnull()
        return 141  # 128 + SIGPIPE, the status a shell reports for a tool killed by SIGPIPE
    except UsageError as exc:
        print(f"toast {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"toast {args.command}: interrupted", file=sys.stderr)
        return 130


def _stdout_to_devnull() -> None:
    """Point stdout at /dev/null so that the interpreter's flush at exit does not raise again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
