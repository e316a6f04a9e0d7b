"""`toast fmus export-controller --python --plant vehicle`: the vehicle controller as a pythonfmu3 FMI 3.0 FMU.

Protects: the export that used to be refused now writes an FMU that passes fmpy's validate_fmu,
carries the vehicle model file and the track cost map, has the Vehicle FMU's output names as
inputs (vx, vy, yaw_rate, x, y, yaw) and its input names as outputs (steer_cmd, speed_cmd); run by
plain fmpy (small K) on a Vehicle FMU state path, it gives the same actions as the in-process
build_controller("vehicle", ...) for the same seed and parameters.
"""
from __future__ import annotations

import io
import zipfile
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
import torch
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from plant_models import ensure_fmu
from plant_models.driver import start_parameters
from plant_models.track import ZoneTable, build_race_track
from plant_models.vehicle import VehicleSimulation
from scenarios import cli
from tests.test_controller_fmu_export import Slave
from toast_controller.smppi import SMPPIConfig
from plant_models import registry
from toast_controller.unit import build_controller, ControllerConfig

MODEL = Path(__file__).resolve().parents[1] / "scenarios/library/models/vehicle_mlp.pt"
H = 0.01
K_TEST = 128


@pytest.fixture(scope="module")
def vehicle_fmu(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fmu") / "VehicleController.fmu"
    with redirect_stdout(io.StringIO()):
        rc = cli.main(["fmus", "export-controller", "--python", "--model", str(MODEL), "--plant", "vehicle", "--out", str(out)])
    assert rc == 0
    return out


def test_vehicle_fmu_validates_and_carries_model_and_cost_map(vehicle_fmu) -> None:
    assert validate_fmu(str(vehicle_fmu)) == []
    md = read_model_description(str(vehicle_fmu))
    by = {v.name: v for v in md.modelVariables}
    assert [n for n, v in by.items() if v.causality == "input"] == ["vx", "vy", "yaw_rate", "x", "y", "yaw"]
    assert {"steer_cmd", "speed_cmd", "feedback_term_steer_cmd", "reference_yaw", "gain_norm"} <= {
        n for n, v in by.items() if v.causality == "output"}
    assert by["smppi_num_samples"].start == "10000" and by["smppi_horizon"].start == "35"
    assert float(by["Q_vx"].start) == 5.0 and float(by["R_steer_cmd"].start) == 0.4
    with zipfile.ZipFile(vehicle_fmu) as zf:
        names = set(zf.namelist())
        assert zf.read(f"resources/{MODEL.name}") == MODEL.read_bytes()
    assert "resources/vehicle_cost_map.npz" in names


def test_vehicle_fmu_actions_equal_in_process_unit(vehicle_fmu) -> None:
    torch.set_num_threads(1)
    slave = Slave(vehicle_fmu, name="vehicle_controller")
    slave.set(smppi_num_samples=K_TEST, seed=7)
    slave.fmu.enterInitializationMode(startTime=0.0)
    slave.fmu.exitInitializationMode()
    unit = build_controller("vehicle", MODEL, ControllerConfig(
        seed=7, smppi=SMPPIConfig(**{**registry.plant("vehicle").smppi, "num_samples": K_TEST})))
    track = build_race_track()
    plant = VehicleSimulation(ensure_fmu("Vehicle", 3), instance_name="plant")
    plant.start(start_parameters(track, ZoneTable(1.0), 1, 10.0))
    names = ("vx", "vy", "yaw_rate", "x", "y", "yaw")
    actions = []
    try:
        for k in range(25):
            t = k * H
            x = np.array(plant.get(names))
            slave.set(**dict(zip(names, x)))
            slave.fmu.doStep(t, H)
            u_fmu = np.array(slave.get("steer_cmd", "speed_cmd"))
            if k == 0:
                unit.reset(t, x)
            np.testing.assert_allclose(u_fmu, unit.step(t, x), rtol=0, atol=1e-9)
            assert np.all(np.isfinite(u_fmu)) and abs(u_fmu[0]) <= 0.53 and 0.0 <= u_fmu[1] <= 14.0
            actions.append(u_fmu)
            plant.set("steer_cmd", float(u_fmu[0]))
            plant.set("speed_cmd", float(u_fmu[1]))
            plant.step(H)
    finally:
        plant.close()
        slave.close()
    assert np.ptp(np.array(actions)[:, 0]) > 0.0  # the controller acts (steer changes with the state)
