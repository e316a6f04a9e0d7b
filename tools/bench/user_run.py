"""`toast run` as a user runs it: the default (the C controller) against `--python` (the torch unit).

Issue #26 asks for the pendulum and one vehicle lap "as a user runs them (process start to exit,
plot included)": so each row is a fresh `toast run` process (imports, the scenario check, FMU
unpacking, the run, the plot), the two implementations alternating. The pendulum runs ``repeats``
times each; the vehicle lap once each (the torch unit needs about 12 minutes for it), or cut to
10 simulated seconds with ``--quick``. Columns: the process's wall clock (the user's wait), the
summary's ``real_time_factor`` (simulated s / wall s of the run loop) and simulated s / the
process's CPU time over the loop (``cpu_time_s``: the honest figure on a shared machine). Medians
over the repeats; the ratio rows are of the same run of this benchmark.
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

REPO = Path(__file__).resolve().parents[2]
IMPLEMENTATIONS = (("native", []), ("python", ["--python"]))  # the default path first: no flag


def _one(scenario: str, flags: list[str], out: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", scenario, *flags, "--quiet", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):  # 1: ran, but the pass criteria said no (a cut lap)
        raise RuntimeError(f"toast run {scenario} {' '.join(flags)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    s = json.loads((out / "summary.json").read_text())
    if s.get("implementation") != (flags[0].lstrip("-") if flags else "native"):
        raise RuntimeError(f"toast run {scenario} {' '.join(flags)} ran {s.get('implementation')!r}")
    return {"process_wall_s": wall, "sim_time_s": s["sim_time_s"], "rtf_wall": s["real_time_factor"],
            "rtf_cpu": s["sim_time_s"] / s["cpu_time_s"]}


def _native_threads(num_samples: int) -> int:
    """What ``threads = "auto"`` resolves to for a scenario's K in this environment."""
    from toast_controller.native import auto_threads

    return auto_threads(num_samples)


def run(quick: bool) -> dict:
    cases = [("pendulum_swingup_random_wind", [], 1 if quick else 3),
             ("vehicle_lap_uniform", ["--duration", "10", "--set", "pass.final_window=1"] if quick else [], 1)]
    rows, medians, runs = [], {}, {}
    with tempfile.TemporaryDirectory(prefix="toast_bench_user_run_") as tmp:
        for scenario, extra, repeats in cases:
            results: dict[str, list[dict[str, float]]] = {name: [] for name, _ in IMPLEMENTATIONS}
            for rep in range(repeats):
                for name, flags in IMPLEMENTATIONS:  # alternating: the machine's load touches both alike
                    results[name].append(_one(scenario, flags + extra, Path(tmp) / f"{scenario}_{name}_{rep}"))
            med = {name: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for name, rs in results.items()}
            for name, m in med.items():
                rows.append([scenario, name, repeats, round(m["sim_time_s"], 1), round(m["process_wall_s"], 2),
                             round(m["rtf_wall"], 2), round(m["rtf_cpu"], 2)])
            rows.append([scenario, "python / native (wait), native / python (factors)", repeats, "",
                         round(med["python"]["process_wall_s"] / med["native"]["process_wall_s"], 2),
                         round(med["native"]["rtf_wall"] / med["python"]["rtf_wall"], 2),
                         round(med["native"]["rtf_cpu"] / med["python"]["rtf_cpu"], 2)])
            medians[scenario], runs[scenario] = med, results
    return {"title": "toast run as a user runs it: the default (C) against --python (fresh process each, "
                     "alternating, medians)",
            "columns": ["scenario", "implementation", "runs", "simulated [s]", "process wall [s]",
                        "real-time factor (wall)", "real-time factor (CPU)"],
            "rows": rows,
            "notes": ["process wall: the whole command (imports, check, run, plot); real-time factor: the run loop",
                      "the ratio rows: process wall python / native (how much shorter the wait is), the factors "
                      "native / python",
                      f"native rollout threads ([controller.native] threads = \"auto\", the default; the CPU factor "
                      f"sums every thread's time): pendulum {_native_threads(1000)}, vehicle {_native_threads(10000)}"],
            "medians": medians, "runs": runs, "load_average": os.getloadavg()}
