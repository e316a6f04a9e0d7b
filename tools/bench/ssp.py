"""Real-time factor of one exported SSP rig (the pendulum swing-up, FMI 2.0, no wind) in four masters.

Rows: our engine (`toast run RIG.ssp`, direct coupling, recording included), `fmpy.ssp.simulate_ssp`,
libcosim (`CosimExecution.from_ssp_file`, stepped from Python with a last-value observer) and the
FMU Manipulation Toolbox container (sequential) under plain `fmpy.simulate_fmu`. Each figure is
the best of `repeats` runs of the same 12 s package, wall time of the simulation only (the
export, and the container's build, are outside the timer; each master's own loading and
instantiation inside it), so the rows compare on one machine. Columns also give the final angle
(all swung up) and the largest distance to our engine's trajectory (scenarios/ssp/masters.py
says which masters share our coupling).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

N = 1200


def run(quick: bool) -> dict:
    from scenarios.ssp import masters
    from scenarios.ssp.export import export

    repeats = 1 if quick else 5
    with tempfile.TemporaryDirectory(prefix="toast_bench_ssp_") as tmp:
        rig = Path(tmp) / "pendulum.ssp"
        export("pendulum_swingup_random_wind", rig, fmi_version=2, overrides={"wind": {"profile": "none"}})
        rows, engine = [], None
        for name in masters.MASTERS:
            best = None
            for _ in range(repeats):
                t = masters.run(name, rig, N)
                if best is None or t.wall_s < best.wall_s:
                    best = t
            assert best is not None
            if name == "engine":
                engine = best
            dist = float(np.abs(best.states - engine.states).max()) if engine is not None else 0.0
            rows.append([name, f"{best.wall_s * 1e3:.0f}", f"{best.real_time_factor:.0f}",
                         f"{best.states[-1, 0]:.4f}", f"{dist:.2g}"])
    return {"title": f"SSP rig (pendulum swing-up, 12 s, h = 10 ms) in four masters, best of {repeats}",
            "columns": ["master", "wall ms", "real-time factor", "final theta (rad)", "max |x - engine|"],
            "rows": rows}
