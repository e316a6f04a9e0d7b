"""Grid search of the vehicle's fixed High Gain (the paper: control parameters grid-searched for the
best task performance): K = a * K_high for each scale a, one lap of a vehicle race per candidate,
score = 1000 x failed laps + lap time [s] (lower is better; toast_controller.gain_tuning.grid_search).

  python tools/race_gain_grid.py --scales 0.1,0.3,1,3 --samples 1000 --out build/race_gain_grid
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from scenarios.math_threads import limit_math_threads

    limit_math_threads()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="vehicle_race_evaluation")
    p.add_argument("--scales", default="0.1,0.3,1,3", help="comma-separated factors on the scenario's high_gain")
    p.add_argument("--samples", type=int, default=1000, help="SMPPI samples K (the scenario's 10000 is slow)")
    p.add_argument("--out", type=Path, required=True, help="folder for the runs and grid.json")
    a = p.parse_args(argv)
    try:
        scales = [float(v) for v in a.scales.split(",")]
    except ValueError:
        print(f"race_gain_grid: --scales {a.scales!r}: expected comma-separated numbers", file=sys.stderr)
        return 2
    if not scales or any(v < 0 for v in scales) or a.samples < 1:
        print("race_gain_grid: --scales must be >= 0 and --samples >= 1", file=sys.stderr)
        return 2
    import numpy as np

    from scenarios import scenario_file
    from scenarios.engine import run_scenario
    from toast_controller.gain_tuning import grid_search

    K_high = np.asarray(scenario_file.load(a.scenario).controller.parameters["high_gain"], dtype=float)
    table: list[dict] = []

    def evaluate(K: np.ndarray) -> float:
        scale = scales[len(table)]
        ov = {"controller": {"parameters": {"smppi": {"num_samples": a.samples}, "high_gain": K.tolist()}},
              "race": {"laps": 1}}
        s = run_scenario(a.scenario, controller="high_gain", out_dir=a.out / f"scale_{scale:g}", overrides=ov).summary
        r = s["race"]
        score = 1000.0 * r["laps_failed"] + (r["lap_times_s"][0] if r["lap_times_s"] else 0.0)
        table.append({"scale": scale, "score": score, "laps_completed": r["laps_completed"], "lap_times_s": r["lap_times_s"],
                      "tracking_error_rms": s["tracking_error_rms"], "derivative_action_straights": r["derivative_action_straights"]})
        print(json.dumps(table[-1]), flush=True)
        return score

    res = grid_search(evaluate, [v * K_high for v in scales], progress=True)
    best = scales[min(range(len(table)), key=lambda i: table[i]["score"])]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "grid.json").write_text(json.dumps({"scenario": a.scenario, "samples": a.samples, "best_scale": best,
                                                 "best_score": res.best_score, "table": table}, indent=1) + "\n")
    print(f"best scale {best:g} (score {res.best_score:.2f}); wrote {a.out / 'grid.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
