"""A sweep's cases handed to a Dask distributed cluster, the rows collected into the table.

By default a ``LocalCluster`` of single-threaded worker processes, one per core (each case is one
single-threaded simulation; math libraries are limited to one thread in the workers); with
``scheduler`` the address of a running ``dask scheduler`` whose workers can import this project
(``PYTHONPATH`` at the checkout, or the package installed).
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scenarios.errors import UsageError, one_line
from scenarios.sweep.spec import Case, SweepSpec
from scenarios.sweep.table import ResultsTable


@dataclass
class SweepReport:
    table: Path  # results.csv
    cases: int  # cases of the spec (or of --limit)
    ran: int  # cases run now
    skipped: int  # cases the table already had
    statuses: dict[str, int]  # over all the table's cases of the spec


def run_sweep(spec: SweepSpec, out_dir: Path, *, scheduler: str | None = None, workers: int | None = None,
              limit: int | None = None, keep_runs: bool = False, progress: bool = True) -> SweepReport:
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out_dir}: cannot create it: {exc.strerror or exc}") from None
    cases = list(spec.cases[:limit] if limit is not None else spec.cases)
    _write_provenance(spec, out_dir, len(cases))
    table = ResultsTable(out_dir)
    todo = [c for c in cases if c.case_id not in table]
    runs_dir = str((out_dir / "runs").resolve()) if keep_runs else None
    try:
        if todo:
            _run_on_dask(todo, table, runs_dir, scheduler, workers, progress)
    finally:  # an interrupted sweep still writes the table of what it has
        path = table.write(cases)
    statuses: dict[str, int] = {}
    for c in cases:
        if c.case_id in table:
            s = table.rows[c.case_id]["status"]
            statuses[s] = statuses.get(s, 0) + 1
    return SweepReport(path, len(cases), len(todo), len(cases) - len(todo), statuses)


def _run_on_dask(todo: list[Case], table: ResultsTable, runs_dir: str | None, scheduler: str | None,
                 workers: int | None, progress: bool) -> None:
    from dask.distributed import Client, LocalCluster, as_completed

    from scenarios.sweep.runner import run_case

    cluster = None
    if scheduler is None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")  # inherited by the worker processes
        n = workers or os.cpu_count() or 1
        if n > 1:  # the workers share the cores: a native controller's "auto" threads takes one each
            os.environ.setdefault("TOAST_NATIVE_THREADS", "1")
        cluster = LocalCluster(n_workers=min(n, len(todo)), threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"--scheduler {scheduler}: cannot connect: {one_line(str(exc))}") from None
    pbar = None
    try:
        if progress:
            from tqdm import tqdm

            pbar = tqdm(total=len(todo), unit="case", desc="sweep")
        futures = {client.submit(run_case, c, runs_dir, key=f"toast-case-{c.case_id}", pure=False): c for c in todo}
        for fut in as_completed(futures):
            case = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # the worker died (KilledWorker) or the task could not run
                row = _failed_row(case, exc)
            table.append(row)
            if pbar is not None:
                pbar.update(1)
                pbar.set_postfix_str(f"{row['status']} {row['scenario']} [{row['controller'] or '-'}] seed {row['seed']}")
    finally:
        if pbar is not None:
            pbar.close()
        client.close()
        if cluster is not None:
            cluster.close()


def _failed_row(case: Case, exc: BaseException) -> dict[str, Any]:
    from scenarios.sweep.runner import case_row

    return {**case_row(case, "error", one_line(f"{type(exc).__name__}: {exc}")), "_timing": {"case_id": case.case_id}}


def _write_provenance(spec: SweepSpec, out_dir: Path, n_cases: int) -> None:
    """DIR/sweep.toml (the spec as run) and DIR/sweep.json (commit, machine, versions): what the
    report names beside its figures."""
    import json
    import platform

    from scenarios.engine import git_commit, versions

    (out_dir / "sweep.toml").write_bytes(spec.path.read_bytes())
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"name": spec.name, "description": spec.description, "spec_file": str(spec.path), "cases": n_cases,
            "cases_in_spec": len(spec.cases), "commit": git_commit(),
            "machine": {"cpu": cpu, "cores": os.cpu_count(), "system": platform.system(), "arch": platform.machine()},
            "versions": versions()}
    (out_dir / "sweep.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
