"""`toast run pendulum_swingup_random_wind` as a user runs it: the torch unit against `--native`.

Issue #11 item 2 asks for the TOAST pendulum SIL at 20 x real time "as a user runs it, first run
of the process included": so each row is a fresh `toast run` process (imports, the scenario
check, FMU unpacking, the run, the plot), the two implementations alternating, ``repeats`` times
each. Columns: the process's wall clock (the user's wait), the summary's ``real_time_factor``
(simulated s / wall s of the run loop) and simulated s / the process's CPU time over the loop
(``cpu_time_s``: the honest figure on a shared machine). Medians over the repeats; the ratio
column is native / python of the same run of this benchmark.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENARIO = "pendulum_swingup_random_wind"
REPO = Path(__file__).resolve().parents[2]
IMPLEMENTATIONS = (("python", []), ("native", ["--native"]))


def _one(flags: list[str], out: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", SCENARIO, *flags, "--quiet", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"toast run {SCENARIO} {' '.join(flags)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    s = json.loads((out / "summary.json").read_text())
    return {"process_wall_s": wall, "rtf_wall": s["real_time_factor"], "rtf_cpu": s["sim_time_s"] / s["cpu_time_s"]}


def _native_threads() -> int:
    """What ``threads = "auto"`` resolves to for the scenario's K = 1000 in this environment."""
    from toast_controller.native import auto_threads

    return auto_threads(1000)


def run(quick: bool) -> dict:
    repeats = 1 if quick else 3
    results: dict[str, list[dict[str, float]]] = {name: [] for name, _ in IMPLEMENTATIONS}
    with tempfile.TemporaryDirectory(prefix="toast_bench_user_run_") as tmp:
        for rep in range(repeats):
            for name, flags in IMPLEMENTATIONS:  # alternating: the machine's load touches both alike
                results[name].append(_one(flags, Path(tmp) / f"{name}_{rep}"))
    med = {name: {k: statistics.median(r[k] for r in runs) for k in runs[0]} for name, runs in results.items()}
    rows = [[name, round(m["process_wall_s"], 2), round(m["rtf_wall"], 2), round(m["rtf_cpu"], 2)]
            for name, m in med.items()]
    ratio = {k: med["native"][k] / med["python"][k] for k in ("rtf_wall", "rtf_cpu")}
    ratio["process_wall_s"] = med["python"]["process_wall_s"] / med["native"]["process_wall_s"]
    return {"title": f"toast run {SCENARIO} as a user runs it (fresh process each, {repeats} alternating repeats, medians)",
            "columns": ["implementation", "process wall [s]", "real-time factor (wall)", "real-time factor (CPU)"],
            "rows": rows + [["native / python", round(ratio["process_wall_s"], 2), round(ratio["rtf_wall"], 2),
                             round(ratio["rtf_cpu"], 2)]],
            "notes": ["process wall: the whole command (imports, check, run, plot); real-time factor: the run loop",
                      "the ratio row's process-wall entry is python / native (how much shorter the wait is)",
                      f"native rollout threads: {_native_threads()} ([controller.native] threads = \"auto\", "
                      "the default; the CPU factor sums every thread's time)"],
            "medians": med, "runs": results, "load_average": os.getloadavg()}
