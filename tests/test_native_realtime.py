"""The native controller's MPC instant in phases, and the real-time wrapper the CAN node uses.

What is protected: ``step`` equals ``plan_start + plan_compute + plan_commit + feedback`` bit for
bit (the engine's and the FMU's schedule did not change); the wrapper's only deviation from the
synchronous controller is the step at an MPC instant, which runs the feedback on the previous
plan while the new one computes (the first instant: the nominal first action, as no plan exists
yet); a plan computing on the worker never blocks ``step``, not even the first, and an instant
that falls meanwhile starts late, counted; misuse of the phases is refused with a message.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from toast_controller.config import ControllerConfig, SMPPIConfig
from toast_controller.dynamics.analytic import PendulumDynamics
from toast_controller.native import NativeError, build_native_controller
from toast_controller.realtime import RealTimeController

MODEL = "scenarios/library/models/pendulum_mlp.pt"


def _native(seed: int = 2, **smppi: object):
    cfg = ControllerConfig(feedback="toast", seed=seed,
                           smppi=SMPPIConfig(**smppi) if smppi else None)  # type: ignore[arg-type]
    return build_native_controller("pendulum", MODEL, cfg, target="up")


def _plant_step(x: np.ndarray, u: np.ndarray, sim=PendulumDynamics(dt=0.01, substeps=1)) -> np.ndarray:
    with torch.no_grad():
        return sim(torch.tensor(x[None]), torch.tensor(u[None]))[0].numpy()


def test_step_equals_its_phases_bit_for_bit() -> None:
    a, b = _native(), _native()
    x = np.array([math.pi, 0.0])
    a.reset(0.0, x)
    b.reset(0.0, x)
    for k in range(60):
        t = k * 0.01
        ua = a.step(t, x)
        if b.plan_due(t):
            b.plan_start(t, x)
            b.plan_compute()
            b.plan_commit()
        ub = b.feedback(t, x)
        assert ua.tolist() == ub.tolist(), k
        assert a.internals() == b.internals(), k
        x = _plant_step(x, ua)


def test_the_wrapper_differs_only_at_mpc_instants_where_it_tracks_the_previous_plan() -> None:
    sync, rt = _native(), RealTimeController(_native())
    x = np.array([math.pi, 0.0])
    sync.reset(0.0, x)
    rt.reset(0.0, x)
    differing = []
    for k in range(200):
        t = k * 0.01
        us = sync.step(t, x)
        ur = rt.step(t, x)
        if rt._worker is not None:  # noqa: SLF001 - let the plan finish before the next step
            rt._worker.join()
        if k == 0:  # no plan yet: the nominal sequence's first action (zero torque)
            assert ur.tolist() == [0.0] and rt.plans == 0
            assert rt.internals()["t_mpc"] is None and rt.internals()["u"] == [0.0]
        elif ur.tolist() != us.tolist():
            differing.append(k)
            assert k % 10 == 0, k  # an instant's step
            assert rt.internals()["t_mpc"] == pytest.approx(t - 0.1)  # still on the previous plan
        x = _plant_step(x, us)  # both see the synchronous loop's states
    assert len(differing) >= 10
    assert rt.plans == 20 and rt.late_starts == 0
    timing = rt.timing()
    assert timing["plans"] == 20 and timing["latency_ms_median"] > 0


def test_a_slow_plan_does_not_block_steps_and_a_due_instant_starts_late() -> None:
    rt = RealTimeController(_native(num_samples=100000))  # a plan of about a second on this CPU
    x = np.array([math.pi, 0.0])
    rt.reset(0.0, x)
    for k in range(11):  # no sleeping: the first plan, started at k = 0, still computes at k = 10
        assert rt.step(k * 0.01, x).tolist() == [0.0]  # the nominal first action meanwhile
    worker = rt._worker  # noqa: SLF001
    assert worker is not None and worker.is_alive() and rt.plans == 0
    worker.join()
    rt.step(0.11, x)  # commits the plan of t = 0, then starts the instant of 0.1, late
    assert rt.plans == 1 and rt.late_starts == 1 and rt.internals()["t_mpc"] == pytest.approx(0.0)
    assert rt._worker is not None  # noqa: SLF001 - computing the late plan
    rt._worker.join()  # noqa: SLF001
    rt.step(0.12, x)
    assert rt.plans == 2 and rt.internals()["t_mpc"] == pytest.approx(0.11)  # the late plan's own instant
    rt.close()


def test_misuse_of_the_phases_is_refused_with_a_message() -> None:
    c = _native()
    x = np.array([0.1, 0.0])
    with pytest.raises(NativeError, match="not reset"):
        c.plan_due(0.0)
    c.reset(0.0, x)
    with pytest.raises(NativeError, match="no plan committed yet"):
        c.feedback(0.0, x)
    with pytest.raises(NativeError, match="no plan was started"):
        c.plan_commit()
    with pytest.raises(NativeError, match="no plan started"):
        c.plan_compute()
    c.plan_start(0.0, x)
    with pytest.raises(NativeError, match="not committed yet"):
        c.plan_start(0.0, x)
    with pytest.raises(NativeError, match="not computed yet"):
        c.plan_commit()
    with pytest.raises(NativeError, match="do not mix"):
        c.step(0.0, x)
    c.plan_compute()
    c.plan_commit()
    assert not c.plan_due(0.05) and c.plan_due(0.1)
    with pytest.raises(NativeError, match="not finite"):
        c.feedback(0.01, [math.nan, 0.0])
    assert np.isfinite(c.feedback(0.01, x)).all()
