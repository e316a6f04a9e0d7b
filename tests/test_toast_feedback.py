"""The feedback law shared by none / low_gain / high_gain / toast (paper Eq. 7, 13, 14).

Protects: the reference interpolation, the angle wrapping of the error, the clipping to the action
bounds, the fixed-gain kinds (incl. the cart-pole half-plane sign switch), and clear errors for
misconfiguration.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from toast_controller.dynamics.analytic import CartpoleDynamics, PendulumDynamics
from toast_controller.feedback import (FEEDBACK_KINDS, interpolate_reference, make_feedback, rate_convert,
                                       state_error, wrap_angle)
from toast_controller.gain_tuning import gain_grid, grid_search, observed_gain_range
from toast_controller.jacobians import linearise
from toast_controller.riccati import lqr_gain

torch.set_num_threads(1)
PLANT = PendulumDynamics(dt=0.1, substeps=2)


def test_wrap_angle_interval_is_half_open_at_minus_pi() -> None:
    np.testing.assert_allclose(wrap_angle([math.pi, -math.pi, 3 * math.pi, 0.0, 2 * math.pi + 0.1, -0.1]),
                               [math.pi, math.pi, math.pi, 0.0, 0.1, -0.1], atol=1e-12)
    e = state_error(np.array([math.pi - 0.05, 1.0]), np.array([-math.pi + 0.05, 3.0]), (0,))
    np.testing.assert_allclose(e, [-0.1, -2.0], atol=1e-12)  # shortest way round, rates not wrapped


def test_interpolation_endpoints_and_clipping() -> None:
    x0, x1 = np.array([0.0, 1.0]), np.array([1.0, 3.0])
    np.testing.assert_allclose(interpolate_reference(x0, x1, 5.0, 5.0, 0.1), x0)
    np.testing.assert_allclose(interpolate_reference(x0, x1, 5.03, 5.0, 0.1), [0.3, 1.6])
    np.testing.assert_allclose(interpolate_reference(x0, x1, 5.1, 5.0, 0.1), x1)
    np.testing.assert_allclose(interpolate_reference(x0, x1, 5.2, 5.0, 0.1), x1)  # no extrapolation


def test_rate_conversion_and_bad_periods() -> None:
    A, B = np.array([[2.0, 1.0], [0.0, 3.0]]), np.array([[1.0], [2.0]])
    A2, B2 = rate_convert(A, B, 0.01, 0.1)
    np.testing.assert_allclose(A2, [[1.1, 0.1], [0.0, 1.2]])
    np.testing.assert_allclose(B2, [[0.1], [0.2]])
    A3, B3 = rate_convert(A, B, 0.1, 0.1)  # equal periods: the model itself
    np.testing.assert_allclose(A3, A)
    np.testing.assert_allclose(B3, B)
    with pytest.raises(ValueError, match="must not exceed"):
        rate_convert(A, B, 0.2, 0.1)


def test_toast_law_matches_hand_computation_and_clips() -> None:
    fb = make_feedback("toast", PLANT, action_low=[-2.0], action_high=[2.0], dt_mpc=0.1, dt_feedback=0.01,
                       angle_indices=(0,), Q=np.diag([1.0, 0.1]), R=np.diag([0.001]))
    x0, u0 = np.array([0.2, -0.5]), np.array([0.3])
    plan = fb.plan(1.0, x0, u0)
    lin = linearise(PLANT, x0, u0)
    A2, B2 = rate_convert(lin.A, lin.B, 0.01, 0.1)
    K = lqr_gain(A2, B2, np.diag([1.0, 0.1]), np.diag([0.001])).K
    np.testing.assert_allclose(plan.K, K)
    np.testing.assert_allclose(plan.x1_star, lin.x1)
    x = np.array([0.21, -0.45])
    out = fb.command(plan, 1.04, x)
    ref = 0.6 * x0 + 0.4 * lin.x1
    np.testing.assert_allclose(out.reference, ref)
    np.testing.assert_allclose(out.feedback_term, -K @ (x - ref))
    np.testing.assert_allclose(out.u, np.clip(u0 - K @ (x - ref), -2, 2))
    big = fb.command(plan, 1.04, np.array([1.0, 5.0]))
    assert big.u[0] == -2.0 and big.feedback_term[0] < -2.3  # clipped, the raw term kept for logging


def test_none_is_pure_feedforward_and_fixed_gain_is_constant() -> None:
    common = dict(action_low=[-2.0], action_high=[2.0], dt_mpc=0.1, dt_feedback=0.01, angle_indices=(0,))
    none = make_feedback("none", PLANT, **common)
    plan = none.plan(0.0, np.array([0.1, 0.0]), np.array([0.7]))
    assert none.command(plan, 0.05, np.array([0.5, 2.0])).u[0] == 0.7
    high = make_feedback("high_gain", PLANT, high_gain=np.array([[30.0, 8.0]]), **common)
    p1 = high.plan(0.0, np.array([0.1, 0.0]), np.array([0.0]))
    p2 = high.plan(0.1, np.array([2.5, 1.0]), np.array([0.0]))
    np.testing.assert_array_equal(p1.K, [[30.0, 8.0]])
    np.testing.assert_array_equal(p2.K, p1.K)


def test_cartpole_fixed_gain_switches_sign_in_lower_half_plane() -> None:
    plant = CartpoleDynamics(dt=0.1)
    K = np.array([[1.0, 2.0, 30.0, 5.0]])
    fb = make_feedback("low_gain", plant, action_low=[-10.0], action_high=[10.0], dt_mpc=0.1, dt_feedback=0.01,
                       angle_indices=(2,), low_gain=K, flip_angle=2, flip_columns=(2, 3))
    up = fb.plan(0.0, np.array([0.0, 0.0, 0.3, 0.0]), np.array([0.0]))
    down = fb.plan(0.0, np.array([0.0, 0.0, 3.0, 0.0]), np.array([0.0]))
    np.testing.assert_array_equal(up.K, K)
    np.testing.assert_array_equal(down.K, [[1.0, 2.0, -30.0, -5.0]])


def test_misconfiguration_messages() -> None:
    common = dict(action_low=[-2.0], action_high=[2.0], dt_mpc=0.1, dt_feedback=0.01)
    with pytest.raises(ValueError, match="unknown feedback kind 'lqr'"):
        make_feedback("lqr", PLANT, **common)
    with pytest.raises(ValueError, match="needs the gain matrix high_gain"):
        make_feedback("high_gain", PLANT, **common)
    with pytest.raises(ValueError, match=r"\(1 x 2\)"):
        make_feedback("low_gain", PLANT, low_gain=np.ones((2, 2)), **common)
    with pytest.raises(ValueError, match="flip_angle index 2 is outside the 2 states"):
        make_feedback("low_gain", PLANT, low_gain=np.ones((1, 2)), flip_angle=2, **common)
    with pytest.raises(ValueError, match="flip_columns index -1 is outside the 2 states"):
        make_feedback("low_gain", PLANT, low_gain=np.ones((1, 2)), flip_angle=0, flip_columns=(-1,), **common)
    with pytest.raises(ValueError, match="Q must be 2 x 2"):
        make_feedback("toast", PLANT, Q=np.eye(3), R=np.eye(1), **common)
    with pytest.raises(ValueError, match="low < high"):
        make_feedback("none", PLANT, action_low=[1.0], action_high=[-1.0], dt_mpc=0.1, dt_feedback=0.01)
    assert FEEDBACK_KINDS == ("none", "low_gain", "high_gain", "toast")


def test_observed_gain_range_and_grid_search() -> None:
    log = [[20.0, 8.0], [31.0, 8.5], [25.0, 8.2], [float("nan"), float("nan")]]
    low, high = observed_gain_range(log, (1, 2))
    np.testing.assert_array_equal(low, [[20.0, 8.0]])
    np.testing.assert_array_equal(high, [[31.0, 8.5]])
    grid = gain_grid([[1.0, 2.0, 3.0], [0.5, 1.5]], (1, 2))
    assert len(grid) == 6
    target = np.array([[2.0, 1.5]])
    res = grid_search(lambda K: float(np.sum((K - target) ** 2)) if K[0, 0] != 3.0 else float("nan"), grid)
    np.testing.assert_array_equal(res.best, target)
    assert res.best_score == 0.0 and math.isinf(res.table[-1][1])
