"""Cart-pole: the committed model and TOAST in closed loop through the SIL engine.

Protects: (1) the one-step accuracy of the model the shipped cart-pole scenarios use
(scenarios/library/models/cartpole_mlp.pt) on held-out data from the analytic model, with the
pendulum's helpers (toast_controller.training); (2) that a shipped cart-pole scenario, run as a
user runs it (FMU + CAN + supervision + recorder), swings the pole up under TOAST and passes its
own criteria; (3) that the feedback is what holds the pole there: the same scenario without
feedback (SMPPI alone, "none") loses the pole and fails, at a higher state cost.
Figures: docs/controller.md "Cart-pole".
"""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from scenarios.scenario_file import LIBRARY
from toast_controller.model_file import ModelExpectation, load_model
from toast_controller.training import cartpole_task, heldout_transitions, one_step_rmse

torch.set_num_threads(1)
MODEL = LIBRARY / "models" / "cartpole_mlp.pt"
SCENARIO = "cartpole_swingup_random_wind"
pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason="trained cart-pole model not present")

#: Held-out one-step RMSE bounds (0.1 s step) of the network-predicted states x_dot [m/s] and
#: theta_dot [rad/s], on 2000 transitions uniform in |x| <= 2 m, |x_dot| <= 4 m/s, |theta| <= pi,
#: |theta_dot| <= 10 rad/s, |force| <= 10 N (seed 1000). Measured: 0.00479 m/s, 0.0104 rad/s.
RMSE_BOUND = {"x_dot": 0.008, "theta_dot": 0.016}


def test_committed_cartpole_model_one_step_rmse_on_heldout_data() -> None:
    model = load_model(MODEL, ModelExpectation(state_names=("x", "x_dot", "theta", "theta_dot"),
                                               action_names=("force",), dt=0.1))
    data = heldout_transitions(cartpole_task(), seed=0)
    rmse = dict(zip(model.spec.state_names, one_step_rmse(model, data)))
    assert rmse["x_dot"] < RMSE_BOUND["x_dot"] and rmse["theta_dot"] < RMSE_BOUND["theta_dot"], rmse
    # Far better than predicting "no change": the residual network has learned the accelerations.
    still = dict(zip(model.spec.state_names, torch.sqrt(torch.mean((data.x_next - data.x) ** 2, dim=0)).tolist()))
    assert rmse["x_dot"] < still["x_dot"] / 50 and rmse["theta_dot"] < still["theta_dot"] / 50
    # x and theta follow the paper's Euler kinematics (position += rate_t * dt): their error is exactly
    # that of the kinematics on the true data (0.0276 m, 0.0600 rad), independent of the network.
    euler_x = data.x[:, 0] + data.x[:, 1] * 0.1
    euler_th = data.x[:, 2] + data.x[:, 3] * 0.1
    floor_x = float(torch.sqrt(torch.mean((data.x_next[:, 0] - euler_x) ** 2)))
    floor_th = float(torch.sqrt(torch.mean((data.x_next[:, 2] - euler_th) ** 2)))
    assert rmse["x"] == pytest.approx(floor_x, rel=1e-4) and rmse["theta"] == pytest.approx(floor_th, rel=1e-4)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    from scenarios.engine import run_scenario

    return {controller: run_scenario(SCENARIO, controller=controller, out_dir=tmp_path_factory.mktemp(f"cp-{controller}"))
            for controller in ("toast", "none")}


def test_toast_swings_the_cartpole_up_in_the_shipped_scenario(runs) -> None:
    r = runs["toast"]
    s = r.summary
    assert s["error"] is None and s["sim_time_s"] == 12.0
    assert s["success"], s["pass"]  # |x| < 1 m, |x_dot| < 2, |theta| < 0.3, |theta_dot| < 2 over the last 2 s
    can = s["can"]
    assert can["counter_errors"] == can["crc_errors"] == can["timeouts"] == 0
    # Measured in the run itself: upright (|theta| < 0.3 rad) from well before the final window on.
    import numpy as np

    from toast_controller.angles import wrap_angle

    t = np.asarray(r.times)
    theta = np.abs(wrap_angle(np.asarray(r.states)[:, 2]))
    assert theta[t < 2.0].max() > 2.5  # it really started hanging and had to swing up
    assert theta[t >= 8.0].max() < 0.3


def test_without_feedback_the_same_scenario_loses_the_pole(runs) -> None:
    toast, none = runs["toast"].summary, runs["none"].summary
    assert none["error"] is None
    # SMPPI alone swings the pole over the top but does not catch it: it is far from upright (ends
    # spinning) in the final window, where TOAST holds it within 0.3 rad.
    assert not none["success"]
    assert none["pass"]["final_theta"]["max_abs_error"] > 1.0 > toast["pass"]["final_theta"]["max_abs_error"]
    assert none["state_cost_mean"] > 1.2 * toast["state_cost_mean"]


def test_model_file_is_committed_with_its_provenance() -> None:
    import json

    meta = json.loads(Path(f"{MODEL}.json").read_text())["metadata"]
    assert meta["command"] == "toast train cartpole --seed 0 --out scenarios/library/models/cartpole_mlp.pt"
    assert meta["seed"] == 0 and meta["balanced"] is True
