"""build_controller("vehicle", ...): the TOAST unit on the committed vehicle network.

Protects: the builder wires the paper's vehicle weights (Q, R in the state order (vx, vy, r, px,
py, yaw)), the SMPPI table (K = 10000, T = 35 by default; a small K here to keep the test fast),
the Eq. 17 cost on the race track's cost map, and the history of H = 4; stepping the unit on a
Vehicle FMU state over two MPC periods gives finite actions inside the steer / v_des bounds and a
TOAST gain K of shape (2, 6); bad track objects are refused with a clear message.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from plant_models import ensure_fmu
from plant_models.driver import start_parameters
from plant_models.track import ZoneTable, build_cost_map, build_race_track
from plant_models.vehicle import VehicleSimulation
from toast_controller.costs import VehicleCost
from toast_controller.smppi import SMPPIConfig
from plant_models.registry import plant
from toast_controller.unit import build_controller, ControllerConfig

MODEL = Path(__file__).resolve().parents[1] / "scenarios/library/models/vehicle_mlp.pt"


def test_builder_defaults_are_the_papers() -> None:
    torch.set_num_threads(1)
    unit = build_controller("vehicle", MODEL)
    assert unit.config.smppi.num_samples == 10000 and unit.config.smppi.horizon == 35
    assert unit.config.Q == (5.0, 5.0, 0.01, 0.05, 0.05, 0.025) == plant("vehicle").paper_Q
    assert unit.config.R == (0.4, 0.1)
    assert isinstance(unit.smppi.running_cost, VehicleCost) and unit.smppi.running_cost.horizon == 35
    assert unit.history == 4 and unit.n == 6 and unit.m == 2
    assert unit.angle_states == (5,)  # yaw wrapped in the tracking error


def test_unit_steps_on_a_vehicle_state() -> None:
    torch.set_num_threads(1)
    track = build_race_track()
    cfg = ControllerConfig(feedback="toast", smppi=SMPPIConfig(**{**plant("vehicle").smppi, "num_samples": 256}), seed=3)
    unit = build_controller("vehicle", MODEL, cfg, cost_map=build_cost_map(track))
    zones = ZoneTable(1.0)
    sim = VehicleSimulation(ensure_fmu("Vehicle", 3), instance_name="unit_test")
    sim.start(start_parameters(track, zones, 1, 10.0))
    names = ("vx", "vy", "yaw_rate", "x", "y", "yaw")
    lo, hi = np.array(plant("vehicle").smppi["action_min"]), np.array(plant("vehicle").smppi["action_max"])
    try:
        for k in range(20):  # two MPC periods at dt2 = 10 ms
            x = np.array(sim.get(names))
            if k == 0:
                unit.reset(0.0, x)
            u = unit.step(0.01 * k, x)
            assert u.shape == (2,) and np.all(np.isfinite(u)), u
            assert np.all(u >= lo) and np.all(u <= hi), u
            it = unit.internals()
            assert len(it["K"]) == 2 * 6, len(it["K"])  # the plan's K, row-major (actions x states)
            K = np.asarray(it["K"]).reshape(2, 6)
            assert np.all(np.isfinite(K)) and np.any(K != 0.0)
            sim.set("steer_cmd", float(u[0]))
            sim.set("speed_cmd", float(u[1]))
            sim.step(0.01)
    finally:
        sim.close()
    # starting straight at 10 m/s: the unit keeps rolling (initial nominal v_des = vx, not 0)
    assert float(it["u0_star"][1]) > 5.0


def test_bad_track_refused() -> None:
    with pytest.raises(ValueError, match="lacks cost"):
        build_controller("vehicle", MODEL, cost_map=object())
    with pytest.raises(ValueError, match="dt"):
        build_controller("vehicle", MODEL, replace(ControllerConfig(), dt_mpc=0.05))
