"""Check or recover a run recording (MCAP).

`toast mcap check FILE` reads every record back with CRC validation and compares the summary's
message counts and the per-step topics with what the file holds (exit 1 on any problem).
`toast mcap recover FILE [-o OUT]` rewrites a truncated or damaged file into a finished one with
every complete chunk (default OUT: FILE with `.recovered.mcap`).
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    c = sub.add_parser("check", help="validate a recording (CRCs, summary, counts)")
    c.add_argument("file", type=Path)
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    r = sub.add_parser("recover", help="rewrite a truncated recording into a readable one")
    r.add_argument("file", type=Path)
    r.add_argument("-o", "--output", type=Path, help="output file (default FILE.recovered.mcap)")


def main(args: argparse.Namespace) -> int:
    from scenarios import mcap_tools
    from scenarios.errors import UsageError

    if not args.file.is_file():
        raise UsageError(f"{args.file}: no such file")
    if args.action == "check":
        report = mcap_tools.check(args.file)
        print(mcap_tools.to_json(report) if args.json else mcap_tools.describe(report))
        return 0 if report.ok else 1
    out = args.output or args.file.with_suffix(".recovered.mcap")
    try:
        report = mcap_tools.recover(args.file, out)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(f"recovered {sum(report.counts.values())} messages in {report.chunks} chunks into {out}")
    print(mcap_tools.describe(report))
    return 0 if report.ok else 1
