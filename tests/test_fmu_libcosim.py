"""The FMI 2.0 builds under a second, independent master: DNV's libcosim (libcosimpy) runs them
with time-varying inputs and wind, and the trajectories match fmpy's to 1e-9."""
from __future__ import annotations

import math

import numpy as np
import pytest

from plant_models import ensure_fmu
from plant_models.fmu_sim import FmuRunner

libcosim = pytest.importorskip("libcosimpy.CosimExecution")
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimManipulator import CosimManipulator  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy.CosimSlave import CosimLocalSlave  # noqa: E402

H_NS = 10_000_000  # libcosim counts time in nanoseconds: 10 ms
H = 0.01
N = 300

SETUPS = {
    "Pendulum": dict(
        params={"theta0": 2.0, "theta_dot0": -0.5, "damping": 0.02},
        inputs=lambda k: {"u": 2.5 * math.sin(1.1 * k * H), "wind_speed": 4.0 * math.cos(0.3 * k * H)},
        outputs=["theta", "theta_dot", "wind_torque"],
    ),
    "Cartpole": dict(
        params={"theta0": 0.4, "x_dot0": 0.3, "cart_drag_area": 0.05},
        inputs=lambda k: {"force": 8.0 * math.sin(0.9 * k * H), "wind_speed": -3.0 + math.sin(2.0 * k * H)},
        outputs=["x", "x_dot", "theta", "theta_dot", "wind_force"],
    ),
}


def run_libcosim(model: str) -> np.ndarray:
    setup = SETUPS[model]
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(H_NS)
    index = execution.add_local_slave(CosimLocalSlave(fmu_path=str(ensure_fmu(model, 2)), instance_name=model))
    vr = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
    for name, value in setup["params"].items():
        assert execution.real_initial_value(index, vr[name], float(value))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    override = CosimManipulator.create_override()
    execution.add_manipulator(override)
    out_vr = [vr[n] for n in setup["outputs"]]
    rows = []
    for k in range(N):
        inputs = setup["inputs"](k)
        assert override.slave_real_values(index, [vr[n] for n in inputs], list(inputs.values()))
        assert execution.step(), f"libcosim step {k} failed"
        rows.append(observer.last_real_values(index, out_vr))
    assert execution.status().current_time == N * H_NS
    return np.array(rows)


def run_fmpy(model: str) -> np.ndarray:
    setup = SETUPS[model]
    with FmuRunner(model, 2) as fmu:
        fmu.initialize(setup["params"])
        return fmu.simulate(N, H, setup["outputs"], lambda k, t: setup["inputs"](k))[1:]


@pytest.mark.parametrize("model", sorted(SETUPS))
def test_libcosim_matches_fmpy(model: str) -> None:
    cosim, fmpy_run = run_libcosim(model), run_fmpy(model)
    assert cosim.shape == fmpy_run.shape == (N, len(SETUPS[model]["outputs"]))
    assert np.abs(cosim - fmpy_run).max() < 1e-9
    assert np.ptp(cosim[:, 0]) > 0.1  # a real trajectory, not a constant
