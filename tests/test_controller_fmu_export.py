"""The controller as an FMI 3.0 co-simulation FMU (toast_controller/export, pythonfmu3).

Protects: the FMU passes fmpy's validation (one independent `time` variable, outputs with exact
start values); loaded by plain fmpy it gives the same actions as the in-process ControllerUnit for
the same seed and parameters (bit for bit: same code, same torch, same process); its parameters
reach the controller; bad parameters fail initialisation with the parameter named; a host process
that simulates the FMU and then validates it exits cleanly (the pythonfmu3 "corrupted double-linked
list" report, see docs/integration.md).
"""
from __future__ import annotations

import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Slave
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from toast_controller.dynamics.neural import NeuralDynamics, cartpole_spec, pendulum_spec
from toast_controller.export.builder import ExportError, build_controller_fmu
from toast_controller.model_file import save_model
from plant_models.registry import plant
from toast_controller.unit import ControllerConfig, build_controller

H = 0.01


@pytest.fixture(scope="module")
def pendulum_model(tmp_path_factory) -> Path:
    """A pendulum model file in the real format (seeded, untrained weights: the FMU's job is to run
    whatever model it carries exactly as the in-process unit does)."""
    torch.manual_seed(1234)
    path = tmp_path_factory.mktemp("model") / "pendulum_test.pt"
    save_model(path, NeuralDynamics(pendulum_spec()), {"command": "tests/test_controller_fmu_export.py", "seed": 1234})
    return path


@pytest.fixture(scope="module")
def controller_fmu(pendulum_model, tmp_path_factory) -> Path:
    return build_controller_fmu(pendulum_model, "pendulum", tmp_path_factory.mktemp("fmu") / "ToastController.fmu")


class Slave:
    """The FMU through fmpy's FMI 3 API, with variables by name."""

    def __init__(self, fmu: Path, name: str = "controller", log=None):
        self.md = read_model_description(str(fmu))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.dir = extract(str(fmu))
        self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        if log is None:
            self.fmu.instantiate()
        else:
            self.fmu.instantiate(loggingOn=True, logMessage=log)

    def vr(self, name: str) -> int:
        return self.vars[name].valueReference

    def set(self, **values) -> None:
        for name, value in values.items():
            kind = self.vars[name].type
            if kind == "String":
                self.fmu.setString([self.vr(name)], [value])
            elif kind == "Int32":
                self.fmu.setInt32([self.vr(name)], [int(value)])
            elif kind == "Boolean":
                self.fmu.setBoolean([self.vr(name)], [bool(value)])
            else:
                self.fmu.setFloat64([self.vr(name)], [float(value)])

    def get(self, *names: str) -> list[float]:
        return self.fmu.getFloat64([self.vr(n) for n in names])

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def pendulum_step(x: np.ndarray, u: float) -> np.ndarray:
    """Gymnasium pendulum (m = l = 1, g = 9.81, theta 0 upright), semi-implicit Euler at H: only a
    source of a realistic state trajectory for the comparison."""
    th, thd = x
    thd = thd + (3 * 9.81 / 2 * np.sin(th) + 3.0 * u) * H
    return np.array([th + thd * H, thd])


def run_both(fmu: Path, model: Path, config: ControllerConfig, steps: int, params: dict | None = None):
    slave = Slave(fmu)
    slave.set(**(params or {}))
    slave.fmu.enterInitializationMode(startTime=0.0, stopTime=steps * H)
    slave.fmu.exitInitializationMode()
    unit = build_controller("pendulum", model, config)
    x = np.array([np.pi, 0.0])  # hanging down: the swing-up start
    u_fmu, u_unit, internals = [], [], []
    for k in range(steps):
        t = k * H
        slave.set(theta=x[0], theta_dot=x[1])
        slave.fmu.doStep(t, H)
        u_f, fb, gain = slave.get("u", "feedback_term_u", "gain_norm")
        if k == 0:
            unit.reset(t, x)
        u_i = unit.step(t, x)
        ref = unit.internals()
        u_fmu.append(u_f)
        u_unit.append(float(u_i[0]))
        internals.append((fb, ref["feedback_term"][0], gain, float(np.linalg.norm(ref["K"]))))
        x = pendulum_step(x, u_f)
    slave.close()
    return np.array(u_fmu), np.array(u_unit), np.array(internals)


def test_fmu_passes_fmpy_validation_and_carries_the_model(controller_fmu, pendulum_model):
    assert validate_fmu(str(controller_fmu)) == []
    md = read_model_description(str(controller_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    assert [v.name for v in md.modelVariables if v.causality == "independent"] == ["time"]
    assert {n for n, v in by_name.items() if v.causality == "input"} == {"theta", "theta_dot"}
    outputs = {n for n, v in by_name.items() if v.causality == "output"}
    assert {"u", "feedback_term_u", "gain_norm", "u0_star_u", "reference_theta"} <= outputs
    # no output depends directly on an input: doStep writes them (ModelStructure, issue 26)
    assert {o.variable.name for o in md.outputs} == outputs
    assert all(o.dependencies == [] for o in md.outputs)
    params = {n for n, v in by_name.items() if v.causality == "parameter"}
    assert {"Q_theta", "Q_theta_dot", "R_u", "feedback", "seed", "smppi_num_samples", "smppi_horizon",
            "smppi_temperature", "low_gain_u_theta"} <= params
    with zipfile.ZipFile(controller_fmu) as zf:
        names = set(zf.namelist())
        assert zf.read(f"resources/{pendulum_model.name}") == pendulum_model.read_bytes()
    assert "resources/toast_controller/unit.py" in names
    assert "binaries/x86_64-linux/ToastController.so" in names


def test_fmu_actions_equal_in_process_unit_for_the_same_seed(controller_fmu, pendulum_model):
    u_fmu, u_unit, internals = run_both(controller_fmu, pendulum_model, ControllerConfig(seed=0), steps=150)
    np.testing.assert_allclose(u_fmu, u_unit, rtol=0, atol=1e-9)
    np.testing.assert_allclose(internals[:, 0], internals[:, 1], rtol=0, atol=1e-9)  # feedback term
    np.testing.assert_allclose(internals[:, 2], internals[:, 3], rtol=1e-12, atol=1e-12)  # |K|
    assert np.ptp(u_fmu) > 0.1, "the controller did not act: the comparison would be vacuous"


def test_fmu_parameters_reach_the_controller(controller_fmu, pendulum_model):
    gain = ((3.0, 0.5),)
    config = ControllerConfig(feedback="low_gain", low_gain=gain, seed=7)
    params = {"feedback": "low_gain", "low_gain_u_theta": 3.0, "low_gain_u_theta_dot": 0.5, "seed": 7}
    u_fmu, u_unit, internals = run_both(controller_fmu, pendulum_model, config, steps=30, params=params)
    np.testing.assert_allclose(u_fmu, u_unit, rtol=0, atol=1e-9)
    np.testing.assert_allclose(internals[:, 2], np.hypot(3.0, 0.5), rtol=1e-12)
    # and a different seed gives different actions (the seed parameter is used)
    u_other, _, _ = run_both(controller_fmu, pendulum_model, config, steps=30, params={**params, "seed": 8})
    assert np.max(np.abs(u_other - u_fmu)) > 1e-6


def test_bad_parameter_is_an_fmi_error_naming_it(controller_fmu):
    """A bad parameter is logged at initialisation naming it, and the first doStep returns
    fmi3Error -- reported by status, never by an exception through pythonfmu3 (see below)."""
    messages = []
    slave = Slave(controller_fmu, log=lambda env, status, category, message: messages.append(message.decode()))
    slave.set(feedback="bogus")
    slave.fmu.enterInitializationMode(startTime=0.0, stopTime=1.0)
    slave.fmu.exitInitializationMode()
    assert any("parameter feedback = 'bogus'" in m for m in messages), messages
    with pytest.raises(FMICallException):
        slave.fmu.doStep(0.0, H)
    slave.fmu.freeInstance()


def test_failed_instances_do_not_corrupt_the_host(controller_fmu):
    """pythonfmu3 0.3.4 frees the slave's class, instance and log queue twice when an exception
    escapes a slave callback (once in its exception handler, once in fmi3FreeInstance); the host
    then crashes later, in the garbage collector or at exit. Our slave reports failures by status
    instead. Guard, in a fresh interpreter: failing instances (bad parameter, NaN input) freed and
    garbage-collected, new instances, a full simulation, validation, a clean exit."""
    script = textwrap.dedent(f"""
        import gc, math
        import fmpy
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave
        from fmpy.validation import validate_fmu
        path = {str(controller_fmu)!r}
        md = read_model_description(path)
        vr = {{v.name: v.valueReference for v in md.modelVariables}}
        d = extract(path)
        failures = 0
        for rep in range(4):
            s = FMU3Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=f"c{{rep}}")
            s.instantiate()
            if rep % 2 == 0:
                s.setString([vr["feedback"]], ["bogus"])
            s.setInt32([vr["smppi_num_samples"]], [32])
            s.enterInitializationMode(startTime=0.0)
            s.exitInitializationMode()
            s.setFloat64([vr["theta"]], [math.nan if rep % 2 else 0.0])
            try:
                s.doStep(0.0, 0.01)
            except Exception:
                failures += 1
            s.terminate()
            s.freeInstance()
            gc.collect()
        print("failures", failures)
        r = fmpy.simulate_fmu(path, stop_time=0.2, start_values={{"smppi_num_samples": 32}}, output=["u"])
        gc.collect()
        print("steps", len(r), "problems", validate_fmu(path))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "failures 4" in out and "problems []" in out, out
    assert "Fatal py exception" not in out, out


def test_export_rejects_a_model_of_another_plant(tmp_path):
    torch.manual_seed(0)
    model = save_model(tmp_path / "cartpole.pt", NeuralDynamics(cartpole_spec()), {"seed": 0})
    with pytest.raises(ExportError, match="state_names"):
        build_controller_fmu(model, "pendulum", tmp_path / "C.fmu")
    with pytest.raises(ExportError, match=r"\.fmu"):
        build_controller_fmu(model, "cartpole", tmp_path / "C.zip")
    with pytest.raises(ExportError, match="unknown plant"):
        build_controller_fmu(model, "boat", tmp_path / "C.fmu")


def test_plain_fmpy_simulate_then_validate_exits_cleanly(controller_fmu):
    """The host must survive the FMU: simulate with fmpy.simulate_fmu, validate, exit (in a fresh
    interpreter, where the torch import happens inside the FMU)."""
    script = textwrap.dedent(f"""
        import fmpy
        from fmpy.validation import validate_fmu
        path = {str(controller_fmu)!r}
        print("problems before", validate_fmu(path))
        result = fmpy.simulate_fmu(path, stop_time=0.3, step_size=0.01, output_interval=0.01,
                                   start_values={{"smppi_num_samples": 64}},
                                   output=["u", "gain_norm", "mpc_updated"])
        print("steps", len(result), "mpc updates", int(result["mpc_updated"].sum()))
        print("problems after", validate_fmu(path))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "corrupted" not in out and "double free" not in out, out
    assert "problems before []" in out and "problems after []" in out, out
    assert "mpc updates 3" in out or "mpc updates 4" in out, out


def test_cartpole_fmu_validates_and_matches_in_process(tmp_path):
    """The same export for the cart-pole (inputs x, x_dot, theta, theta_dot; output force)."""
    from toast_controller.unit import build_controller, plant_smppi

    torch.manual_seed(5)
    model = save_model(tmp_path / "cartpole.pt", NeuralDynamics(cartpole_spec()), {"seed": 5})
    fmu = build_controller_fmu(model, "cartpole", tmp_path / "Cartpole.fmu")
    assert validate_fmu(str(fmu)) == []
    slave = Slave(fmu)
    slave.set(smppi_num_samples=200)
    slave.fmu.enterInitializationMode(startTime=0.0)
    slave.fmu.exitInitializationMode()
    unit = build_controller("cartpole", model, ControllerConfig(smppi=plant_smppi(plant("cartpole"), num_samples=200)))
    x = np.array([0.1, 0.0, np.pi - 0.2, 0.0])
    forces = []
    for k in range(25):
        t = k * H
        slave.set(x=x[0], x_dot=x[1], theta=x[2], theta_dot=x[3])
        slave.fmu.doStep(t, H)
        if k == 0:
            unit.reset(t, x)
        forces.append(slave.get("force")[0])
        assert forces[-1] == pytest.approx(float(unit.step(t, x)[0]), abs=1e-9)
        x = x + H * np.array([x[1], 0.1, x[3], -0.5])  # any smooth state path: the controller is compared
    slave.close()
    assert np.ptp(forces) > 1e-3
