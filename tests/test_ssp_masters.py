"""The exported pendulum and cart-pole rigs (SSP 1.0, FMI 2.0) under three foreign masters (issue 29): libcosim
(`CosimExecution.from_ssp_file`), `fmpy.ssp.simulate_ssp` and a FMU Manipulation Toolbox container
under plain `fmpy.simulate_fmu`, checked against our engine's direct-coupling run.

Protects: in every master the parameters arrived (the pole starts hanging, theta0 = 3.14159, not
the FMU's start value) and the swing-up succeeds (upright at the end); each trajectory equals a
loop of the same coupling semantics (scenarios/ssp/masters.py): the sequential container and our
engine bit for bit, the parallel container and the parallel loop bit for bit, fmpy.ssp and its
loop (parallel, connectors from 0, accumulated time) bit for bit, libcosim and its loop (parallel)
to 1e-11 over the first 4 s and 1e-5 over the whole 12 s swing-up (rounding-level differences
from step 3 on, amplified by the unstable swing)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scenarios.ssp import masters
from scenarios.ssp.export import export

N = 1200  # 12 s of 10 ms steps
HANGING = 3.14159
# plant -> (scenario, index of the pole angle among the plant's states)
PLANTS = {"pendulum": ("pendulum_swingup_random_wind", 0), "cartpole": ("cartpole_swingup_random_wind", 2)}


@pytest.fixture(scope="module", params=sorted(PLANTS))
def rig(request, tmp_path_factory) -> tuple[Path, int]:
    scenario, angle = PLANTS[request.param]
    out = tmp_path_factory.mktemp("ssp") / f"{request.param}.ssp"
    export(scenario, out, fmi_version=2, overrides={"wind": {"profile": "none"}})
    return out, angle


@pytest.fixture(scope="module")
def engine(rig: tuple[Path, int]) -> masters.Trajectory:
    return masters.run_engine(rig[0], N)


def _swung_up(t: masters.Trajectory, angle: int) -> None:
    assert t.states.shape[0] == N, t.master
    assert abs(t.x0[angle] - HANGING) < 1e-12, t.master  # the bound initial state arrived
    assert abs(t.states[0, angle] - HANGING) < 1e-3  # still hanging after the first step
    final = t.states[-200:]  # the last 2 s: upright (the angle near 0 mod 2 pi), nearly still
    theta = np.angle(np.exp(1j * final[:, angle]))
    assert np.abs(theta).max() < 0.3 and np.abs(final[:, angle + 1]).max() < 1.5, (t.master, final[-1])


def test_engine_swings_up_the_package(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    _swung_up(engine, rig[1])


def test_container_sequential_equals_the_engine(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    pytest.importorskip("fmu_manipulation_toolbox")
    cont = masters.run_container(rig[0], N, sequential=True)
    _swung_up(cont, rig[1])
    assert np.abs(cont.states - engine.states).max() <= 1e-9


def test_reference_sequential_equals_the_engine(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    ref = masters.reference(rig[0], N, sequential=True)
    assert np.abs(ref.states - engine.states).max() <= 1e-9


def test_fmpy_ssp_equals_its_parallel_zero_start_loop(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    fs = masters.run_fmpy_ssp(rig[0], N)
    _swung_up(fs, rig[1])
    ref = masters.reference(rig[0], N, sequential=False, zero_start=True, clock="accumulated")
    assert np.abs(fs.states - ref.states).max() <= 1e-9
    # not the same semantics as ours: the first step sees x = 0 and the action comes a step late
    assert np.abs(fs.states - engine.states).max() > 1e-6


def test_libcosim_equals_its_parallel_loop(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    pytest.importorskip("libcosimpy")
    lc = masters.run_libcosim(rig[0], N)
    _swung_up(lc, rig[1])
    ref = masters.reference(rig[0], N, sequential=False)
    err = np.abs(lc.states - ref.states).max(axis=1)
    assert err[:400].max() <= 1e-11 and err.max() <= 1e-5, (err[:400].max(), err.max())
    assert np.abs(lc.states - engine.states).max() > 1e-6  # the one-step-late action shows


def test_container_parallel_equals_the_libcosim_semantics(rig: tuple[Path, int]) -> None:
    pytest.importorskip("fmu_manipulation_toolbox")
    cont = masters.run_container(rig[0], N, sequential=False)
    _swung_up(cont, rig[1])
    ref = masters.reference(rig[0], N, sequential=False)
    assert np.abs(cont.states - ref.states).max() <= 1e-9
