"""Riccati gain against scipy, the stabilisability check and the documented fallback.

Protects: TOAST's gain equals the textbook infinite-horizon LQR gain (scipy's DARE solver as the
independent reference, K recomputed from P by the paper's Eq. 9); a pair without a stabilising
solution never yields a gain silently -- the controller keeps the previous gain (or K = 0), logs a
warning and raises a flag that the unit exposes in internals().
"""
from __future__ import annotations

import logging

import numpy as np
import pytest
import scipy.linalg
import torch

from toast_controller.feedback import make_feedback, rate_convert
from toast_controller.riccati import lqr_gain, uncontrollable_unstable_modes
from toast_controller.smppi import SMPPIConfig
from toast_controller.unit import ControllerConfig, ControllerUnit

torch.set_num_threads(1)


def _random_stabilisable(rng: np.random.Generator, n: int, m: int) -> tuple[np.ndarray, ...]:
    while True:
        A = rng.normal(size=(n, n)) * 0.7
        B = rng.normal(size=(n, m))
        if not uncontrollable_unstable_modes(A, B):
            break
    L = rng.normal(size=(n, n))
    Q = L @ L.T + 1e-3 * np.eye(n)
    M = rng.normal(size=(m, m))
    R = M @ M.T + 0.1 * np.eye(m)
    return A, B, Q, R


@pytest.mark.parametrize("seed", range(8))
def test_gain_equals_scipy_on_random_stabilisable_pairs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 7)), int(rng.integers(1, 3))
    A, B, Q, R = _random_stabilisable(rng, n, m)
    res = lqr_gain(A, B, Q, R)
    assert res.ok, res.reason
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K_ref = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(res.K, K_ref, rtol=1e-8, atol=1e-10)
    assert res.closed_loop_radius < 1.0
    assert np.max(np.abs(np.linalg.eigvals(A - B @ res.K))) < 1.0


def test_rate_converted_pendulum_pair_matches_scipy() -> None:
    # A linearised upright pendulum at dt1 = 0.1 s, converted to dt2 = 0.01 s (Eq. 7).
    A = np.array([[1.075, 0.1025], [1.5, 1.075]])
    B = np.array([[0.015], [0.3]])
    A2, B2 = rate_convert(A, B, 0.01, 0.1)
    np.testing.assert_allclose(A2, 0.1 * A + 0.9 * np.eye(2))
    np.testing.assert_allclose(B2, 0.1 * B)
    Q, R = np.diag([1.0, 0.1]), np.diag([0.001])
    res = lqr_gain(A2, B2, Q, R)
    P = scipy.linalg.solve_discrete_are(A2, B2, Q, R)
    np.testing.assert_allclose(res.K, np.linalg.solve(R + B2.T @ P @ B2, B2.T @ P @ A2), rtol=1e-9)


def test_not_stabilisable_pair_is_reported() -> None:
    A = np.diag([1.2, 0.5])  # the unstable mode 1.2 ...
    B = np.array([[0.0], [1.0]])  # ... is not reachable
    res = lqr_gain(A, B, np.eye(2), np.eye(1))
    assert not res.ok and res.K is None
    assert "not stabilisable" in res.reason and "1.2" in res.reason


def test_uncontrollable_but_stable_mode_is_fine() -> None:
    A = np.diag([1.2, 0.5])
    B = np.array([[1.0], [0.0]])  # 0.5 is unreachable but stable: stabilisable
    res = lqr_gain(A, B, np.eye(2), np.eye(1))
    assert res.ok, res.reason
    closed = np.linalg.eigvals(A - B @ res.K)
    assert np.max(np.abs(closed)) < 1.0, closed  # the gain stabilises the reachable unstable mode
    assert np.min(np.abs(closed - 0.5)) < 1e-12, closed  # and leaves the unreachable one where it was


def test_bad_weights_are_rejected_with_a_clear_message() -> None:
    A, B = np.eye(2), np.ones((2, 1))
    with pytest.raises(ValueError, match="R must be positive definite"):
        lqr_gain(A, B, np.eye(2), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="Q must be"):
        lqr_gain(A, B, np.eye(3), np.eye(1))
    with pytest.raises(ValueError, match="NaN"):
        lqr_gain(np.array([[np.nan, 0], [0, 1]]), B, np.eye(2), np.eye(1))


class _DriftingPlantModel:
    """A torch model ``x+ = 1.5 x + b(x) u`` whose input gain vanishes for x[0] > 1: there the
    unstable mode is unreachable (not stabilisable), below it the pair is fine."""

    state_dim, action_dim, dt = 2, 1, 0.1

    def __call__(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        b = torch.clamp(1.0 - x[:, :1], min=0.0)
        return torch.cat([1.5 * x[:, :1] + b * a, 0.5 * x[:, 1:]], dim=1)


def test_toast_feedback_falls_back_to_previous_gain_and_logs(caplog: pytest.LogCaptureFixture) -> None:
    fb = make_feedback("toast", _DriftingPlantModel(), action_low=[-1.0], action_high=[1.0], dt_mpc=0.1,
                       dt_feedback=0.01, Q=np.eye(2), R=np.eye(1))
    with caplog.at_level(logging.WARNING, logger="toast_controller.feedback"):
        first = fb.plan(0.0, np.array([2.0, 0.0]), np.array([0.0]))  # no gain yet -> K = 0
        good = fb.plan(0.1, np.array([0.0, 0.0]), np.array([0.0]))
        again = fb.plan(0.2, np.array([2.0, 0.0]), np.array([0.0]))
    assert first.fallback and np.all(first.K == 0.0) and "K = 0" in first.fallback_reason
    assert not good.fallback and np.any(good.K != 0.0)
    assert again.fallback and "previous gain" in again.fallback_reason
    np.testing.assert_array_equal(again.K, good.K)
    warnings = [r for r in caplog.records if "Riccati fallback" in r.getMessage()]
    assert len(warnings) == 2 and "not stabilisable" in warnings[0].getMessage()
    fb.reset()  # a new episode: no gain from the previous one to fall back to
    after_reset = fb.plan(0.0, np.array([2.0, 0.0]), np.array([0.0]))
    assert after_reset.fallback and np.all(after_reset.K == 0.0) and "K = 0" in after_reset.fallback_reason


def test_fallback_is_flagged_in_unit_internals(caplog: pytest.LogCaptureFixture) -> None:
    cfg = ControllerConfig(feedback="toast", Q=(1.0, 1.0), R=(1.0,), angle_states=(),
                           smppi=SMPPIConfig(num_samples=32, horizon=5, action_min=(-1.0,), action_max=(1.0,),
                                             control_min=(-1.0,), control_max=(1.0,)))
    unit = ControllerUnit(cfg, _DriftingPlantModel(), lambda x, a: x[:, 0] ** 2)
    unit.reset(0.0, np.array([2.0, 0.0]))
    with caplog.at_level(logging.WARNING, logger="toast_controller.feedback"):
        unit.step(0.0, np.array([2.0, 0.0]))
    it = unit.internals()
    assert it["riccati_fallback"] == 1.0 and it["riccati_fallback_count"] == 1.0
    assert it["K"] == [0.0, 0.0]
    assert any("Riccati fallback" in r.getMessage() for r in caplog.records)
    unit.step(0.01, np.array([2.0, 0.0]))  # not an MPC step: the flag describes the current period
    assert unit.internals()["riccati_fallback"] == 1.0

