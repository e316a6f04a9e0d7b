"""Task costs: the paper's formulas with the angle wrapped to (-pi, pi], batched, reading only the
leading (physical) state columns, rejecting bad weights and shapes."""
from __future__ import annotations

import math

import pytest
import torch

from toast_controller.costs import CartpoleCost, PendulumCost, wrap_angle


def test_wrap_angle_range_and_edges():
    th = torch.tensor([0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 7.0, -7.0],
                      dtype=torch.float64)
    w = wrap_angle(th)
    assert torch.all(w > -math.pi) and torch.all(w <= math.pi)
    assert w[1] == pytest.approx(math.pi) and w[2] == pytest.approx(math.pi)  # -pi maps to pi
    assert w[5] == pytest.approx(0.0, abs=1e-12)
    torch.testing.assert_close(torch.cos(w), torch.cos(th))
    torch.testing.assert_close(torch.sin(w), torch.sin(th), atol=1e-12, rtol=0)


def test_pendulum_swing_up_and_down_costs():
    x = torch.tensor([[0.0, 0.0], [0.5, 2.0], [math.pi, 0.0], [2 * math.pi + 0.5, -2.0]], dtype=torch.float64)
    up = PendulumCost()(x)
    torch.testing.assert_close(up, torch.tensor([0.0, 0.25 + 0.4, math.pi**2, 0.25 + 0.4], dtype=torch.float64))
    down = PendulumCost(target="down")(x)
    # (th + pi)^2 of the paper with th wrapped: distance to hanging down
    torch.testing.assert_close(down, torch.tensor([math.pi**2, (math.pi - 0.5) ** 2 + 0.4, 0.0,
                                                   (math.pi - 0.5) ** 2 + 0.4], dtype=torch.float64))


def test_cartpole_cost_is_the_paper_formula_and_ignores_history_columns():
    x = torch.tensor([[0.2, -0.1, 0.3, 1.5, 99.0, 99.0]], dtype=torch.float64)  # 2 extra columns
    want = 50 * 0.04 + 10 * 0.01 + 10 * 0.09 + 2.25
    assert float(CartpoleCost()(x)[0]) == pytest.approx(want)
    down = CartpoleCost(target="down")(torch.tensor([[0.0, 0.0, math.pi, 0.0]]))
    assert float(down[0]) == pytest.approx(0.0, abs=1e-6)


def test_costs_do_not_modify_their_input():
    x = torch.randn(10, 4)
    before = x.clone()
    PendulumCost()(x)
    CartpoleCost()(x)
    assert torch.equal(x, before)


def test_bad_configuration_and_shapes_are_rejected():
    with pytest.raises(ValueError, match="target must be one of"):
        PendulumCost(target="sideways")
    with pytest.raises(ValueError, match="theta_dot_weight must be a finite non-negative weight"):
        PendulumCost(theta_dot_weight=-1.0)
    with pytest.raises(ValueError, match="x_weight"):
        CartpoleCost(x_weight=float("inf"))
    with pytest.raises(ValueError, match=r"CartpoleCost: state must have shape \[K, >=4\]"):
        CartpoleCost()(torch.zeros(3, 2))
