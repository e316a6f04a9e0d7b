"""The committed vehicle network (scenarios/library/models/vehicle_mlp.pt) predicts the Vehicle FMU.

Protects: the model file loads with the paper's architecture (H = 4 pairs of (vx, vy, r, steer,
v_des), four tanh layers, residual over (vx, vy, r), kinematics Eq. 16), and its one-step RMSE on
held-out drives -- fresh FMU data from another seed at friction values (0.8, 0.6) that are not in
the training set {1.0, 0.7, 0.5} -- stays within the paper's Table I test errors and far below the
persistence baseline (x_next = x for the velocity states).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from plant_models import vehicle_data
from toast_controller.model_file import ModelExpectation, load_model
from toast_controller.training import Transitions, one_step_rmse

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "scenarios/library/models/vehicle_mlp.pt"
PAPER_TEST_RMSE = (0.0273, 0.0178, 0.0147)  # Table I, test: vx [m/s], vy [m/s], r [rad/s]


@pytest.fixture(scope="module")
def heldout() -> Transitions:
    g = vehicle_data
    maneuvers = [g.Maneuver(1, 40 / 3.6, 0.8, 0.0, 30.0), g.Maneuver(-1, 22 / 3.6, 0.8, 1.5, 30.0),
                 g.Maneuver(1, 30 / 3.6, 0.6, 1.0, 30.0)]
    d = g.generate(seed=1, duration=30.0, history=4, steer_noise=0.004, speed_offset=2.0, maneuvers=maneuvers)
    return Transitions(*(torch.as_tensor(d[k]) for k in ("x", "u", "x_next", "past")))


def test_vehicle_model_has_the_paper_architecture() -> None:
    model = load_model(MODEL, ModelExpectation(state_names=("vx", "vy", "r", "px", "py", "yaw"),
                                               action_names=("steer", "v_des"), dt=0.1, history=4))
    spec = model.spec
    assert tuple(spec.features) == ("vx", "vy", "r", "steer", "v_des")
    assert tuple(spec.predicted) == ("vx", "vy", "r")
    assert tuple(spec.hidden) == (64, 64, 64, 64)
    assert sum(isinstance(m, torch.nn.Tanh) for m in model.net) == 4
    assert model.state_dim == 6 + 3 * 8  # physical state + 3 past (state, action) pairs
    assert "gen_vehicle_data.py --seed 0" in model.metadata["data_command"]
    assert model.metadata["command"].startswith("toast train vehicle --seed 0")


def test_vehicle_model_heldout_rmse_within_paper_table(heldout: Transitions) -> None:
    model = load_model(MODEL)
    rmse = one_step_rmse(model, heldout)
    persistence = torch.sqrt(torch.mean((heldout.x_next[:, :3] - heldout.x[:, :3]) ** 2, dim=0)).tolist()
    for name, e, bound, base in zip(("vx", "vy", "r"), rmse[:3], PAPER_TEST_RMSE, persistence):
        assert math.isfinite(e) and e < bound, f"{name}: held-out RMSE {e:.4f} >= paper test RMSE {bound}"
        assert e < base / 5, f"{name}: held-out RMSE {e:.4f} not 5x below persistence {base:.4f}"
    # kinematic augmentation (Eq. 16): position error over one step stays at centimetres
    assert max(rmse[3:5]) < 0.05 and rmse[5] < 0.01, rmse
    assert np.all(np.isfinite(rmse))
