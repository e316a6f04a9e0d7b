"""Run a sweep: every case of SPEC (scenarios x controllers x seeds x start states x variants x
parameter grids) as a task on a Dask cluster, the results one table.

Writes DIR/results.csv (one row per case: the case's parameters, status, every summary.json field
but the wall-clock ones), DIR/timings.csv (those), DIR/results.jsonl (rows as they finish: a sweep
run again into DIR skips the cases it has, so an interrupted sweep resumes) and, with --keep-runs,
DIR/runs/<case_id>/ (each run's folder). SPEC is a shipped sweep name (scenarios/sweeps/, see
--list) or a path; the format is in docs/sweeps.md. A failing case is a row with its error, never
the end of the sweep. Exit status: 0 when every case ran (whatever its pass criteria said), 1 when
a case was refused or failed, 2 for a bad sweep file or argument.
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", nargs="?", help="shipped sweep name or path to a sweep .toml file")
    p.add_argument("--out", type=Path, help="output folder (default sweeps/<spec name>)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler (e.g. tcp://host:8786) instead of a LocalCluster")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--limit", type=int, metavar="N", help="run only the first N cases (a smoke run)")
    p.add_argument("--controllers", metavar="C,C", type=lambda s: [c.strip() for c in s.split(",") if c.strip()],
                   help="run only the cases of these controllers of the spec (e.g. `toast`: the first stage of "
                        "the baselines' recipe, TOAST's gain range); --limit counts the cases left")
    p.add_argument("--keep-runs", action="store_true", dest="keep_runs",
                   help="keep each run's folder (run.mcap, can.log, summary.json, plot.png) under DIR/runs/")
    p.add_argument("--dry-run", action="store_true", dest="dry_run", help="list the cases and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the shipped sweeps and exit")


def main(args: argparse.Namespace) -> int:
    from scenarios.math_threads import limit_math_threads

    limit_math_threads()
    import json

    from scenarios.errors import UsageError
    from scenarios.sweep import spec as sweep_spec

    if args.list:
        for p in sorted(sweep_spec.SWEEPS.glob("*.toml")):
            print(p.stem)
        return 0
    if not args.spec:
        raise UsageError("missing SPEC (a shipped sweep name or a .toml path; --list shows the shipped ones)")
    if args.limit is not None and args.limit < 1:
        raise UsageError(f"--limit: must be >= 1, got {args.limit}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers sets the LocalCluster's size; with --scheduler the cluster has its own workers")
    spec = sweep_spec.load(args.spec)
    if args.controllers is not None:
        spec = sweep_spec.only_controllers(spec, args.controllers)
    cases = spec.cases[:args.limit] if args.limit is not None else spec.cases
    if args.dry_run:
        for c in cases:
            print(json.dumps({"index": c.index, "case_id": c.case_id, "scenario": Path(c.scenario).stem,
                              "controller": c.controller, "seed": c.seed, "overrides": c.overrides}, sort_keys=True))
        print(f"{len(cases)} of {len(spec.cases)} cases")
        return 0
    from scenarios.sweep.cluster import run_sweep

    out = args.out or Path("sweeps") / spec.name
    report = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers, limit=args.limit,
                       keep_runs=args.keep_runs, progress=not args.quiet)
    counts = ", ".join(f"{k} {v}" for k, v in sorted(report.statuses.items()))
    print(f"sweep {spec.name}: {report.cases} cases, {report.ran} run now, {report.skipped} already in the table; "
          f"{counts}")
    print(f"wrote {report.table} ({report.table.parent / 'timings.csv'})")
    return 0 if set(report.statuses) <= {"ok"} else 1
