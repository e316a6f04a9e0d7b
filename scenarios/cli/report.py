"""Write a report (Markdown + PNG figures) from recorded runs.

`toast report sweep TABLE --out DIR` writes the sweep report (docs/sweeps.md) from `toast sweep`'s
results.csv. `toast report race RUN_DIR [RUN_DIR ...] --out DIR` reads the output folders of
`toast run <vehicle scenario> --controller KIND` and writes DIR/report.md, DIR/table2.md (the
paper's Table II on its own) and PNG figures next to them (linked relatively: the folder can be
moved or published as it is). Runs of the same controller (e.g. several seeds) are pooled.
The tables come from each summary.json alone; the trajectory and gain figures need run.mcap and
are skipped, with a note in the report, where it is missing. Output is deterministic: the same
runs give byte-identical files. See docs/race_report.md.
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    r = sub.add_parser("race", help="Table II and figures from vehicle race runs",
                       description="Table II (per-corner times by controller), speeds, slip angles, derivative "
                                   "action and figures from vehicle race runs (folders of `toast run`).")
    r.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR", help="output folder of `toast run` (summary.json)")
    r.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for report.md, table2.md and PNGs")
    r.add_argument("--corners", default="2,3", metavar="N,M",
                   help="corners of the trajectory panels; the gain figure covers the track from the first to "
                        "the last (default 2,3, the paper's)")


    w = sub.add_parser("sweep", help="Fig. 5 equivalents, success rates and paired tests from a sweep's table",
                       description="A Markdown report with PNG figures from `toast sweep`'s results.csv: per setting "
                                   "(plant, task, wind) and controller the success rates, state costs and derivative "
                                   "action; box plots (the paper's Fig. 5); TOAST against each controller on the same "
                                   "cases (Wilcoxon signed-rank); the paper's goal met or not. See docs/sweeps.md.")
    w.add_argument("table", type=Path, nargs="+", metavar="TABLE",
                   help="results.csv of `toast sweep` (or its folder); several tables (e.g. one per plant and "
                        "task) give one report over all of them")
    w.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for report.md and PNGs")


def main(args: argparse.Namespace) -> int:
    if args.action == "sweep":
        from scenarios.sweep import report as sweep_report

        tables = [sweep_report.load_table(t) for t in args.table]  # every table checked before writing
        files = sweep_report.write_report(sweep_report.merge_tables(tables), args.out)
        print(f"wrote {files[0]} and {len(files) - 1} figures")
        return 0
    from scenarios import race_report

    corners = race_report.parse_corners(args.corners)
    runs = race_report.load_runs(args.runs)  # every folder checked before anything is written
    result = race_report.write_report(runs, args.out, corners, log=race_report.stderr_log)
    print(f"wrote {result.report}, {result.table2.name} and {len(result.figures)} figures")
    for note in result.notes:
        print(f"note: {note}")
    return 0
