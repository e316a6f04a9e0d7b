"""Acceptance: a TOAST pendulum swing-up in random wind through FMU + CAN + recorder succeeds, and
the same scenario without feedback ("none") has a higher state cost (and tracking error).
Uses the committed trained model (scenarios/library/models/pendulum_mlp.pt) and the `run`
fixture of scenarios/pytest_plugin.py, as a user's SIL test would."""
from __future__ import annotations

import pytest

from scenarios.recording import mcap_tools
from scenarios.can.checks import CanRecording, assert_cycle_times, assert_e2e_continuity, assert_no_timeouts

SCENARIO = "pendulum_swingup_random_wind"
# No skip when a trained model is missing: they are committed (docs/contracts.md), so a missing one fails.


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    import torch

    from scenarios.engine import run_scenario

    torch.set_num_threads(1)
    out = {}
    for controller in ("toast", "none"):
        out[controller] = run_scenario(SCENARIO, controller=controller,
                                       out_dir=tmp_path_factory.mktemp(f"pendulum-{controller}"))
    return out


def test_toast_swings_up_in_random_wind(runs):
    s = runs["toast"].summary
    assert s["controller"] == "toast" and s["sim_time_s"] == 12.0
    assert s["success"], s["pass"]  # upright within 0.3 rad, |theta_dot| < 1.5 rad/s over the last 2 s
    assert s["error"] is None


def test_no_feedback_has_higher_state_cost_and_tracking_error(runs):
    toast, none = runs["toast"].summary, runs["none"].summary
    assert none["state_cost_mean"] > toast["state_cost_mean"]
    assert none["tracking_error_rms"] > 1.3 * toast["tracking_error_rms"]


def test_can_level_checks_on_the_toast_recording(runs):
    r = runs["toast"]
    rec = CanRecording.load(r.mcap)
    assert_cycle_times(rec, tolerance=0.01)
    assert_e2e_continuity(rec)
    assert_no_timeouts(rec, until=r.summary["sim_time_s"])
    can = r.summary["can"]
    assert can["counter_errors"] == can["crc_errors"] == can["timeouts"] == 0
    report = mcap_tools.check(r.mcap)
    assert report.ok, report.problems
    assert report.counts["/controller/internals"] == 1200


def test_controller_internals_are_recorded(runs):
    import json

    from mcap.reader import make_reader

    with open(runs["toast"].mcap, "rb") as f:
        msgs = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/controller/internals"])]
    assert {"u0_star", "K", "reference", "x1_star", "mode", "command"} <= set(msgs[0])
    assert sum(m["mpc_updated"] for m in msgs) == 120  # SMPPI every 100 ms


def test_toast_run_is_reproducible_byte_for_byte(tmp_path):
    """The controller's random draws come from the scenario seed: two runs, identical files."""
    import torch

    from scenarios.engine import run_scenario

    torch.set_num_threads(1)
    a = run_scenario(SCENARIO, controller="toast", out_dir=tmp_path / "a", overrides={"duration": 2.0})
    b = run_scenario(SCENARIO, controller="toast", out_dir=tmp_path / "b", overrides={"duration": 2.0})
    assert a.mcap.read_bytes() == b.mcap.read_bytes()
    assert a.can_log.read_bytes() == b.can_log.read_bytes()


def test_can_quantisation_does_not_degrade_toast(runs, tmp_path):
    """The same TOAST run with the signals copied directly (no DBC quantisation) ends up with the
    same state cost to 1 % and a trajectory within a few milliradians."""
    import numpy as np

    from scenarios.engine import run_scenario

    direct = run_scenario(SCENARIO, controller="toast", out_dir=tmp_path / "direct", overrides={"can": {"coupling": "direct"}})
    can = runs["toast"]
    assert direct.success == can.success
    assert abs(direct.summary["state_cost_mean"] - can.summary["state_cost_mean"]) <= 0.01 * direct.summary["state_cost_mean"]
    assert np.abs(direct.states[:, 0] - can.states[:, 0]).max() < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["cartpole_swingup_random_wind", "cartpole_swingup_sine_wind"])
def test_toast_swings_up_the_cartpole_and_beats_no_feedback(scenario, tmp_path):
    from scenarios.engine import run_scenario
    from scenarios.math_threads import limit_math_threads

    limit_math_threads()
    toast = run_scenario(scenario, controller="toast", out_dir=tmp_path / "toast")
    none = run_scenario(scenario, controller="none", out_dir=tmp_path / "none")
    assert toast.success, toast.summary["pass"]
    assert none.summary["state_cost_mean"] > toast.summary["state_cost_mean"]
    assert_e2e_continuity(CanRecording.load(toast.mcap))
