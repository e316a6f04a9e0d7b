"""SIL engine throughput: simulated seconds per wall second, and where a step's time goes.

Rows (same process, same machine; best of `repeats` runs):
- engine alone: the pendulum scenario with the constant controller (no computation), full
  recording (MCAP + can.log), CAN with E2E and supervision: the testbed's own overhead;
- engine alone, baselines: the same run by earlier implementations, each checked out into a
  temporary git worktree and run in a child process by this command: BASELINE_REF (before the fast
  CAN path: python-can's stock virtual bus, cantools encode/decode, crccheck's CRC, the recorder's
  json.dumps and python-can's log writer) and FAST_PATH_REF (the first fast CAN path), so
  ``engine_alone_baselines`` compares implementations on the same machine at the same time
  (TOAST_BENCH_SIL_BASELINE=REF[,REF...] picks others, =none skips them; the first is the one of
  ``engine_alone_speedup_cpu``); ``machine`` says what ran it and the load average around it;
- engine, direct coupling: the same without CAN (values copied), i.e. what CAN costs;
- TOAST pendulum: the library's pendulum_swingup_random_wind under TOAST (SMPPI on the trained
  network every 100 ms, TOAST feedback every 10 ms);
- TOAST pendulum, first run: the first of those repeats on its own. It is the process's first TOAST
  run, so it also pays whatever torch loads lazily on the first call inside the loop, as every
  `toast run` does (the best-of row hides that);
- TOAST pendulum, native: the same scenario with the C unit (`toast run ... --native`, the
  library's default kernel and threads), best of the repeats and the first of them: the figure of
  issue #11's 20x goal, beside the torch unit's in the same command.
The per-step split (microseconds per 10 ms step) comes from the engine's own timers: FMU (set
inputs, doStep, get outputs), CAN (encode, E2E, send, receive, supervision, fallback), controller
(the unit's step), recorder (frames, signals, truth, internals, scene, can.log).
Math libraries run with one thread, as in `toast run` (scenarios/math_threads.py).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

SCENARIO = "pendulum_swingup_random_wind"
BASELINE_REF = "b02dcfb"  # main before the fast CAN path (issue #11)
FAST_PATH_REF = "b6bbc80"  # main with the first fast CAN path (issue #11, first pass), before the engine-speed pass
CONST = {"controller": {"kind": "constant", "value": [0.0], "model": "models/pendulum_mlp.pt"}}

# run in the baseline's checkout: a warm-up run (builds its FMU), then the timed runs' summaries
_BASELINE_SCRIPT = """
import json, sys, tempfile
from pathlib import Path
from scenarios.math_threads import limit_math_threads
limit_math_threads()
from scenarios.engine import run_scenario
repeats, duration, overrides = json.loads(sys.argv[1])
out = []
for i in range(repeats + 1):
    with tempfile.TemporaryDirectory() as d:
        r = run_scenario("%s", out_dir=Path(d) / "run", controller="constant",
                         overrides={**overrides, "duration": duration if i else 2.0})
    if i:
        out.append(r.summary)
print("SUMMARIES " + json.dumps(out))
""" % SCENARIO


def baseline_refs() -> list[str]:
    """The commits to compare with: TOAST_BENCH_SIL_BASELINE (comma-separated; ``none``: none),
    by default the implementation before the fast CAN path and the first fast path."""
    value = os.environ.get("TOAST_BENCH_SIL_BASELINE", f"{BASELINE_REF},{FAST_PATH_REF}")
    if value.strip().lower() == "none":
        return []
    return [ref.strip() for ref in value.split(",") if ref.strip()]


def machine() -> dict:
    """What the figures were measured on: CPU model and count, Python, and the load average."""
    import platform

    model = ""
    try:
        model = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                      if ln.startswith("model name")), "")
    except OSError:
        pass
    return {"cpu": model or platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "load_average": [round(x, 2) for x in os.getloadavg()]}


def _baseline_runs(repeats: int, duration: float, ref: str) -> tuple[str, list[dict] | str]:
    """The engine-alone summaries of a baseline commit (or why there are none)."""
    root = Path(__file__).resolve().parents[2]
    with tempfile.TemporaryDirectory(prefix="toast_bench_baseline_") as tmp:
        tree = Path(tmp) / "tree"
        added = subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", str(tree), ref],
                               capture_output=True, text=True)
        if added.returncode != 0:
            return ref, f"no baseline: git worktree add {ref} failed: {added.stderr.strip()[:200]}"
        try:
            env = {**os.environ, "PYTHONPATH": str(tree)}
            proc = subprocess.run([sys.executable, "-c", _BASELINE_SCRIPT, json.dumps([repeats, duration, CONST])],
                                  cwd=tree, env=env, capture_output=True, text=True, timeout=1800)
            lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("SUMMARIES ")]
            if proc.returncode != 0 or not lines:
                return ref, f"no baseline: its run failed: {proc.stderr.strip()[-300:]}"
            return ref, json.loads(lines[-1][len("SUMMARIES "):])
        finally:
            subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(tree)], capture_output=True)


def _row(label: str, s: dict) -> dict:
    return {"label": label, "rtf": s["real_time_factor"], "sim_s": s["sim_time_s"], "wall_s": s["wall_time_s"],
            "rtf_cpu": round(s["sim_time_s"] / s["cpu_time_s"], 3) if s["cpu_time_s"] > 0 else float("inf"),
            "split": s["step_cost_us"], "success": s["success"], "frames": s["can"]["frames"]}


def _runs(repeats: int, duration: float, **kw) -> list[dict]:
    """The summaries of `repeats` runs, in order."""
    from scenarios.engine import run_scenario

    out = []
    for i in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            r = run_scenario(SCENARIO, out_dir=Path(d) / "run", overrides={"duration": duration, **kw.get("overrides", {})},
                             controller=kw.get("controller"))
        out.append(r.summary)
    return out


def _cpu_factor(s: dict) -> float:
    return s["sim_time_s"] / s["cpu_time_s"] if s["cpu_time_s"] > 0 else float("inf")


def _best(label: str, repeats: int, duration: float, by_cpu: bool = False, **kw) -> dict:
    """The best of the repeats: by wall-clock factor, or by CPU factor (``by_cpu``)."""
    return _row(label, max(_runs(repeats, duration, **kw), key=_cpu_factor if by_cpu else lambda s: s["real_time_factor"]))


def _best_and_first(best: str, first: str, runs: list[dict]) -> list[dict]:
    """The best of the runs by wall-clock factor, and the first of them on its own (the process's
    first run of its kind, which pays the lazy loading the best-of row hides)."""
    return [_row(best, max(runs, key=lambda s: s["real_time_factor"])), _row(first, runs[0])]


def run(quick: bool = False) -> dict:
    from scenarios.math_threads import limit_math_threads

    threads = limit_math_threads()  # as `toast run` does
    repeats = 1 if quick else 3
    engine_s = 5.0 if quick else 30.0
    toast_s = 4.0 if quick else 12.0
    const = CONST
    at_start = machine()
    baselines = [_baseline_runs(repeats, engine_s, ref) for ref in baseline_refs()]
    engine = _best("engine alone (constant controller, CAN + full recording)", repeats, engine_s, by_cpu=True,
                   controller="constant", overrides=const)
    direct = _best("engine, direct coupling (no CAN), full recording", repeats, engine_s, controller="constant",
                   overrides={**const, "can": {"coupling": "direct"}})
    toast = _best_and_first("TOAST pendulum swing-up, random wind",
                            "TOAST pendulum, first run of the process (as `toast run`)",
                            _runs(1 if quick else 2, toast_s, controller="toast"))
    native = _best_and_first("TOAST pendulum, native C unit (as `toast run --native`)",
                             "TOAST pendulum, native, its first run",
                             _runs(1 if quick else 2, toast_s, controller="toast",
                                   overrides={"controller": {"implementation": "native"}}))
    # (ref, its row or why none)
    compared = [(ref, _row(f"engine alone, baseline {ref}", max(baseline, key=_cpu_factor))
                 if isinstance(baseline, list) else baseline) for ref, baseline in baselines]
    base_row = compared[0][1] if compared and isinstance(compared[0][1], dict) else None
    ref = compared[0][0] if compared else "none"
    rows = [engine, *(row for _, row in compared if isinstance(row, dict)), direct, *toast, *native]
    table = []
    for r in rows:
        sp = r["split"]
        table.append([r["label"], r["sim_s"], r["rtf"], r["rtf_cpu"], round(sum(sp.values()), 1), sp["fmu"], sp["can"],
                      sp["controller"], sp["recorder"], r["frames"]])
    return {
        "title": "SIL engine: simulated s per wall s, per-step cost split (us per 10 ms step)",
        "columns": ["run", "sim s", "x real time", "x real time (CPU)", "us/step", "FMU", "CAN", "controller", "recorder", "frames"],
        "rows": table,
        "notes": ["x real time = simulated seconds per wall second (best of the repeats; the engine-alone rows: "
                  "the repeat best by CPU); x real time (CPU) = per second of the running process's CPU time (robust "
                  "to other jobs on the machine); goals: engine alone >= 200x, TOAST pendulum >= 20x on two cores "
                  "(the native rows, as `toast run pendulum_swingup_random_wind --native`)",
                  f"TOAST pendulum, native / torch unit (same command): {native[0]['rtf'] / toast[0]['rtf']:.2f}x "
                  "real time (best runs)",
                  *[(f"engine alone vs baseline {r} (same command, same machine): "
                     f"{engine['rtf_cpu'] / b['rtf_cpu']:.2f}x by CPU time") if isinstance(b, dict) else
                    f"baseline {r}: {b}" for r, b in compared],
                  "baselines: TOAST_BENCH_SIL_BASELINE=REF[,REF...] (none: no baseline)",
                  "split from the engine's timers; the remainder of a step (loop, wind, metrics arrays) is not listed",
                  f"math library threads: {threads}"],
        "engine_alone_rtf": engine["rtf"],
        "engine_alone_rtf_cpu": engine["rtf_cpu"],
        "engine_alone_baseline": ref if base_row is not None else (compared[0][1] if compared else "none"),
        "engine_alone_baseline_rtf_cpu": base_row["rtf_cpu"] if base_row else None,
        "engine_alone_speedup_cpu": round(engine["rtf_cpu"] / base_row["rtf_cpu"], 2) if base_row else None,
        # every baseline of this run: its CPU-time factor and ours divided by it (same command, same machine)
        "engine_alone_baselines": [
            {"ref": r, "rtf_cpu": b["rtf_cpu"], "speedup_cpu": round(engine["rtf_cpu"] / b["rtf_cpu"], 2),
             "split_us": b["split"]} if isinstance(b, dict) else {"ref": r, "error": b} for r, b in compared],
        "engine_alone_us_per_step_cpu": round(1e6 / engine["rtf_cpu"] * 0.01, 1),
        "machine": {**at_start, "load_average_at_end": machine()["load_average"]},
        "toast_pendulum_rtf_cpu": toast[0]["rtf_cpu"],
        "toast_pendulum_first_run_rtf_cpu": toast[1]["rtf_cpu"],
        "engine_direct_rtf": direct["rtf"],
        "toast_pendulum_rtf": toast[0]["rtf"],
        "toast_pendulum_success": toast[0]["success"],
        "toast_pendulum_native_rtf": native[0]["rtf"],
        "toast_pendulum_native_rtf_cpu": native[0]["rtf_cpu"],
        "toast_pendulum_native_first_run_rtf": native[1]["rtf"],
        "toast_pendulum_native_success": native[0]["success"],
        "toast_pendulum_native_vs_torch": round(native[0]["rtf"] / toast[0]["rtf"], 2),
        "split_us": {r["label"]: r["split"] for r in rows},
    }
