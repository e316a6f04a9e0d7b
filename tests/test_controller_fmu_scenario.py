"""Scenario mode with the controller FMU: the master drives the exported controller FMU through
fmpy in the controller's place, CAN adapters on both sides of the bus (scenarios/controller_fmu.py).

Protects: the pendulum swing-up with random wind runs FMU (controller) to FMU (plant) over CAN and
gives the same applied actions as the in-process controller for the same seed -- to 1e-9, in fact
bit for bit, because the FMU runs the same controller code and configuration in the same process
-- with the same CAN traffic; an FMU for another plant is rejected naming the mismatch.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scenarios.controller_fmu import controller_fmu_factory
from scenarios.engine import run_scenario
from scenarios.errors import UsageError
from toast_controller.export.builder import build_controller_fmu

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "scenarios" / "library" / "models" / "pendulum_mlp.pt"
SCENARIO = "pendulum_swingup_random_wind"


@pytest.fixture(scope="module")
def controller_fmu(tmp_path_factory) -> Path:
    return build_controller_fmu(MODEL, "pendulum", tmp_path_factory.mktemp("cfmu") / "ToastController.fmu")


def test_fmu_to_fmu_over_can_matches_in_process_controller(controller_fmu, tmp_path):
    # the pythonfmu3 FMU carries the torch unit: compared with the in-process torch unit
    over = {"duration": 2.0, "pass": {"final_window": 1.0}}
    ref = run_scenario(SCENARIO, seed=11, out_dir=tmp_path / "in_process",
                       overrides={**over, "controller": {"implementation": "python"}})
    fmu = run_scenario(SCENARIO, seed=11, out_dir=tmp_path / "fmu", overrides=over,
                       controller_factory=controller_fmu_factory(controller_fmu))
    assert fmu.summary["can"]["coupling"] == "can" and fmu.summary["can"]["frames"] == ref.summary["can"]["frames"] > 0
    assert len(fmu.actions) == len(ref.actions) == 200
    np.testing.assert_allclose(fmu.actions, ref.actions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fmu.states, ref.states, rtol=0, atol=1e-9)
    assert np.ptp(ref.actions) > 0.5, "the controller barely acted: the comparison would say little"
    assert (tmp_path / "fmu" / "can.log").read_bytes() == (tmp_path / "in_process" / "can.log").read_bytes()


def test_controller_fmu_of_another_plant_is_rejected(tmp_path):
    import torch

    from toast_controller.dynamics.neural import NeuralDynamics, cartpole_spec
    from toast_controller.model_file import save_model

    torch.manual_seed(0)
    model = save_model(tmp_path / "cartpole.pt", NeuralDynamics(cartpole_spec()), {"seed": 0})
    cartpole_fmu = build_controller_fmu(model, "cartpole", tmp_path / "Cartpole.fmu")
    with pytest.raises(UsageError, match="controls the cartpole"):
        run_scenario(SCENARIO, out_dir=tmp_path / "run", overrides={"duration": 1.0, "pass": {"final_window": 0.5}},
                     controller_factory=controller_fmu_factory(cartpole_fmu))
