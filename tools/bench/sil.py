"""SIL engine throughput: simulated seconds per wall second, and where a step's time goes.

Rows (same process, same machine; best of `repeats` runs):
- engine alone: the pendulum scenario with the constant controller (no computation), full
  recording (MCAP + can.log), CAN with E2E and supervision: the testbed's own overhead;
- engine, direct coupling: the same without CAN (values copied), i.e. what CAN costs;
- TOAST pendulum: the library's pendulum_swingup_random_wind under TOAST (SMPPI on the trained
  network every 100 ms, TOAST feedback every 10 ms);
- TOAST pendulum, first run: the first of those repeats on its own. It is the process's first TOAST
  run, so it also pays whatever torch loads lazily on the first call inside the loop, as every
  `toast run` does (the best-of row hides that).
The per-step split (microseconds per 10 ms step) comes from the engine's own timers: FMU (set
inputs, doStep, get outputs), CAN (encode, E2E, send, receive, supervision, fallback), controller
(the unit's step), recorder (frames, signals, truth, internals, scene, can.log).
Math libraries run with one thread, as in `toast run` (scenarios/math_threads.py).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

SCENARIO = "pendulum_swingup_random_wind"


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


def _best(label: str, repeats: int, duration: float, **kw) -> dict:
    return _row(label, max(_runs(repeats, duration, **kw), key=lambda s: s["real_time_factor"]))


def run(quick: bool = False) -> dict:
    from scenarios.math_threads import limit_math_threads

    threads = limit_math_threads()  # as `toast run` does
    repeats = 1 if quick else 3
    engine_s = 5.0 if quick else 30.0
    toast_s = 4.0 if quick else 12.0
    const = {"controller": {"kind": "constant", "value": [0.0], "model": "models/pendulum_mlp.pt"}}
    rows = [
        _best("engine alone (constant controller, CAN + full recording)", repeats, engine_s, controller="constant",
              overrides=const),
        _best("engine, direct coupling (no CAN), full recording", repeats, engine_s, controller="constant",
              overrides={**const, "can": {"coupling": "direct"}}),
    ]
    toast_runs = _runs(1 if quick else 2, toast_s, controller="toast")
    rows += [_row("TOAST pendulum swing-up, random wind", max(toast_runs, key=lambda s: s["real_time_factor"])),
             _row("TOAST pendulum, first run of the process (as `toast run`)", toast_runs[0])]
    table = []
    for r in rows:
        sp = r["split"]
        table.append([r["label"], r["sim_s"], r["rtf"], r["rtf_cpu"], round(sum(sp.values()), 1), sp["fmu"], sp["can"],
                      sp["controller"], sp["recorder"], r["frames"]])
    return {
        "title": "SIL engine: simulated s per wall s, per-step cost split (us per 10 ms step)",
        "columns": ["run", "sim s", "x real time", "x real time (CPU)", "us/step", "FMU", "CAN", "controller", "recorder", "frames"],
        "rows": table,
        "notes": ["x real time = simulated seconds per wall second (best of the repeats); x real time (CPU) = per "
                  "second of this process's CPU time (robust to other jobs on the machine); goals: engine alone >= 200x, "
                  "TOAST pendulum >= 20x on two cores",
                  "split from the engine's timers; the remainder of a step (loop, wind, metrics arrays) is not listed",
                  f"math library threads: {threads}"],
        "engine_alone_rtf": rows[0]["rtf"],
        "engine_alone_rtf_cpu": rows[0]["rtf_cpu"],
        "toast_pendulum_rtf_cpu": rows[2]["rtf_cpu"],
        "toast_pendulum_first_run_rtf_cpu": rows[3]["rtf_cpu"],
        "engine_direct_rtf": rows[1]["rtf"],
        "toast_pendulum_rtf": rows[2]["rtf"],
        "toast_pendulum_success": rows[2]["success"],
        "split_us": {r["label"]: r["split"] for r in rows},
    }
