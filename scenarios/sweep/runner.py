"""One case of a sweep, run in a worker process: the scenario with the case's overrides, its
summary flattened into a table row.

Why in-process: a `toast run` process spends seconds starting (imports, torch, FMU unpacking) for
a run of one or two seconds; a worker imports once and runs case after case, so a case costs its
simulation. Runs are independent of what ran before in the process (every random draw comes from
the case's seed), which the sweep tests check by comparing tables from different worker counts.
"""
from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from scenarios.errors import one_line
from scenarios.sweep.spec import Case

#: summary.json fields measured on the wall clock: kept out of the results table (so the same spec
#: gives the same table) and written to timings.csv instead
WALL_CLOCK = ("real_time_factor", "wall_time_s", "cpu_time_s", "step_cost_us")
#: summary.json fields that name files of the run folder, not results
NOT_RESULTS = ("files", "scenario_file")
STATUSES = ("ok", "refused", "run_failed", "error")


def run_case(case: Case, runs_dir: str | None = None) -> dict[str, Any]:
    """The case's row: ``status`` ok (the run finished; ``success`` says whether it passed),
    refused (the case's scenario is invalid: a UsageError), run_failed (a unit failed during the
    run; the summary is still there), error (anything else, with its type). Never raises."""
    from scenarios.math_threads import limit_math_threads

    limit_math_threads()
    from scenarios.engine import EngineError, run_scenario
    from scenarios.errors import UsageError

    keep = runs_dir is not None
    out = Path(runs_dir) / case.case_id if keep else Path(tempfile.mkdtemp(prefix=f"toast_case_{case.case_id}_"))
    status, error, summary = "ok", "", None
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        summary = run_scenario(case.scenario, controller=case.controller, seed=case.seed, out_dir=out,
                               overrides=case.overrides or None, plot=keep).summary
    except UsageError as exc:
        status, error = "refused", str(exc)
    except EngineError as exc:
        status, error = "run_failed", one_line(str(exc))
        if (out / "summary.json").is_file():
            summary = json.loads((out / "summary.json").read_text())
    except Exception as exc:  # a bug or an environment failure: the sweep records it and goes on
        status, error = "error", one_line(f"{type(exc).__name__}: {exc}")
    finally:
        if not keep:
            shutil.rmtree(out, ignore_errors=True)
    row = case_row(case, status, error)
    timing = {"case_id": case.case_id, "case_wall_s": round(time.perf_counter() - t0, 3),
              "case_cpu_s": round(time.process_time() - c0, 3)}
    if summary is not None:
        for k in WALL_CLOCK:
            if k in summary:
                timing[k] = summary[k]
        row.update(flatten({k: v for k, v in summary.items() if k not in WALL_CLOCK + NOT_RESULTS}))
        if not case.controller:
            row["controller"] = summary.get("controller", "")
    row["_timing"] = timing
    return row


def case_row(case: Case, status: str, error: str) -> dict[str, Any]:
    """The columns every row starts with: what the case is, and how it ended."""
    return {"index": case.index, "case_id": case.case_id, "scenario": Path(case.scenario).stem,
            "controller": case.controller or "", "seed": case.seed, **case.labels, "status": status, "error": error}


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested summary tables as dotted columns (``can.frames``); arrays stay values."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
