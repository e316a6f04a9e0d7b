"""summary.json's `steady` block (issue 12, item 3): success over the whole steady part (a pole that
falls over mid-run fails although its final window is fine), the settle time, the state cost over
the steady part and the derivative action in the stable condition as an L2 norm over time, checked
against sums written out by hand; and a real run reports them.
"""
from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import pytest

from plant_models.registry import plant
from scenarios.metrics import steady_metrics

PENDULUM = plant("pendulum")  # angle state theta (index 0), swing_up target theta = 0


def _run(theta: np.ndarray, u: np.ndarray, hold_from: float = 1.0, band: float = 0.3) -> dict:
    times = np.arange(len(theta)) * 0.1
    states = np.stack([theta, np.zeros_like(theta)], axis=1)
    return steady_metrics(PENDULUM, "swing_up", times, states, u[:, None], hold_from, band)


def test_a_pole_that_falls_over_mid_run_is_not_held_though_it_ends_upright():
    theta = np.zeros(30)
    theta[15:18] = 2.0  # falls over between 1.5 s and 1.7 s, back up after
    m = _run(theta, np.zeros(30))
    assert m["held"] is False and m["settle_time_s"] == pytest.approx(1.8)
    theta[15:18] = 0.0
    assert _run(theta, np.zeros(30))["held"] is True


def test_settle_time_and_an_end_outside_the_band():
    theta = np.concatenate([np.linspace(3.0, 0.35, 10), np.full(20, 0.05)])
    m = _run(theta, np.zeros(30))
    assert m["settle_time_s"] == pytest.approx(1.0) and m["held"]
    theta[-1] = 0.5
    m = _run(theta, np.zeros(30))
    assert m["settle_time_s"] is None and not m["held"]
    wrapped = np.full(30, 2 * math.pi - 0.1)  # 0.1 rad from upright after wrapping
    assert _run(wrapped, np.zeros(30))["held"]


def test_steady_cost_and_derivative_action_equal_the_sums_written_out():
    rng = np.random.default_rng(3)
    theta = rng.uniform(-0.2, 0.2, 40)
    u = rng.normal(size=40)
    m = _run(theta, u, hold_from=1.0)
    steady = slice(10, 40)  # t = 1.0 .. 3.9
    cost = np.mean([th * th + 0.1 * 0.0 for th in theta[steady]])
    l2 = math.sqrt(sum((u[k + 1] - u[k]) ** 2 for k in range(10, 39)))
    assert m["steps"] == 30 and m["state_cost_mean"] == pytest.approx(cost, rel=1e-12)
    assert m["derivative_action_l2"] == [pytest.approx(l2, rel=1e-12)]
    assert m["derivative_action_rms"] == [pytest.approx(l2 / math.sqrt(29), rel=1e-12)]


def test_a_run_reports_steady_with_the_scenario_hold_keys(tmp_path):
    from scenarios.engine import run_scenario

    text = textwrap.dedent("""
        name = "t"
        task = "swing_up"
        duration = 1.0
        [plant]
        model = "pendulum"
        [initial]
        theta = 0.2
        [controller]
        kind = "pd"
        kp = [20.0, 4.0]
        [pass]
        final_window = 0.2
        hold_from = 0.5
        hold_band = 0.25
        """)
    path = tmp_path / "s.toml"
    path.write_text(text)
    result = run_scenario(path, out_dir=tmp_path / "o", plot=False)
    s = json.loads((tmp_path / "o" / "summary.json").read_text())["steady"]
    assert s == result.summary["steady"]
    assert (s["hold_from_s"], s["hold_band_rad"], s["steps"]) == (0.5, 0.25, 50)
    th = result.states[result.times >= 0.5 - 1e-9, 0]
    assert s["held"] == bool(np.all(np.abs(th) <= 0.25))
    assert not (tmp_path / "o" / "plot.png").exists()  # plot=False (sweeps)


def test_gain_range_per_entry_with_signs_and_percentiles():
    from scenarios.metrics import gain_range

    K = [[-15.0, 2.0], [-30.0, -1.0], [-20.0, 4.0], [float("nan"), 0.0]]  # the NaN period is skipped
    g = gain_range(K)
    assert g["mpc_periods"] == 4
    assert g["min"] == [-30.0, -1.0] and g["max"] == [-15.0, 4.0]
    assert g["abs_min"] == [-15.0, -1.0] and g["abs_max"] == [-30.0, 4.0]
    good = np.array(K[:3])
    assert g["p05"] == pytest.approx(np.percentile(good, 5, axis=0).tolist())
    # |K|'s percentiles: the second entry changes sign, so they are not the signed ones' magnitudes
    assert g["abs_p05"] == pytest.approx(np.percentile(np.abs(good), 5, axis=0).tolist())
    assert g["abs_p95"][1] == pytest.approx(np.percentile([2.0, 1.0, 4.0], 95))
    assert g["norm_max"] == pytest.approx(math.hypot(30.0, 1.0))


def test_a_toast_run_reports_the_gains_it_used(tmp_path):
    from scenarios.engine import run_scenario

    result = run_scenario("pendulum_swingup_random_wind", out_dir=tmp_path / "o", plot=False,
                          overrides={"duration": 1.0, "pass": {"final_window": 0.5}})
    g = result.summary["gain"]
    assert g["mpc_periods"] == 10 and len(g["min"]) == 2
    assert all(lo <= hi for lo, hi in zip(g["min"], g["max"]))
