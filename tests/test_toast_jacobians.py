"""Jacobians of the dynamics (TOAST's A, B) against central finite differences, in float64.

Protects: the linearisation TOAST builds its gain from -- for the plain MLP, for a history model
(only the current state/action columns, past held fixed), and for the kinematically augmented
vehicle state (derivatives through the network AND the explicit kinematics of Eq. 16).
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from toast_controller.dynamics.analytic import PendulumDynamics
from toast_controller.dynamics.neural import NeuralDynamics, cartpole_spec, pendulum_spec, vehicle_spec
from toast_controller.jacobians import linearise

torch.set_num_threads(1)


def _random_model(spec, seed: int) -> NeuralDynamics:
    torch.manual_seed(seed)
    model = NeuralDynamics(spec).double()
    # Non-trivial normalisation so the test covers it too.
    g = torch.Generator().manual_seed(seed + 7)
    with torch.no_grad():
        model.input_mean.copy_(torch.randn(spec.input_dim, generator=g, dtype=torch.float64) * 0.3)
        model.input_std.copy_(torch.rand(spec.input_dim, generator=g, dtype=torch.float64) + 0.5)
        model.output_mean.copy_(torch.randn(len(spec.predicted), generator=g, dtype=torch.float64) * 0.1)
        model.output_std.copy_(torch.rand(len(spec.predicted), generator=g, dtype=torch.float64) * 0.5 + 0.1)
    return model.eval()


def _central_differences(f, x: np.ndarray, u: np.ndarray, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    def col(v: np.ndarray, i: int, which: str) -> np.ndarray:
        e = np.zeros_like(v)
        e[i] = h
        if which == "x":
            return (f(x + e, u) - f(x - e, u)) / (2 * h)
        return (f(x, u + e) - f(x, u - e)) / (2 * h)

    A = np.stack([col(x, i, "x") for i in range(x.size)], axis=1)
    B = np.stack([col(u, i, "u") for i in range(u.size)], axis=1)
    return A, B


def _assert_close(J: np.ndarray, J_fd: np.ndarray) -> None:
    scale = max(np.abs(J_fd).max(), 1e-12)
    np.testing.assert_allclose(J, J_fd, rtol=1e-4, atol=1e-4 * scale)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mlp_jacobian_matches_finite_differences(seed: int) -> None:
    model = _random_model(pendulum_spec(), seed)
    rng = np.random.default_rng(seed)
    x, u = rng.uniform([-3, -6], [3, 6]), rng.uniform([-2], [2])
    lin = linearise(model, x, u)

    def f(xx, uu):
        with torch.no_grad():
            return model.predict(torch.tensor(xx), torch.tensor(uu)).numpy()

    A_fd, B_fd = _central_differences(f, x, u)
    _assert_close(lin.A, A_fd)
    _assert_close(lin.B, B_fd)
    np.testing.assert_allclose(lin.x1, f(x, u), rtol=0, atol=1e-15)  # x1* from the same forward pass


def test_cartpole_euler_kinematics_jacobian() -> None:
    model = _random_model(cartpole_spec(), 3)
    x, u = np.array([0.3, -0.4, 2.5, 1.2]), np.array([4.0])
    lin = linearise(model, x, u)

    def f(xx, uu):
        with torch.no_grad():
            return model.predict(torch.tensor(xx), torch.tensor(uu)).numpy()

    A_fd, B_fd = _central_differences(f, x, u)
    _assert_close(lin.A, A_fd)
    _assert_close(lin.B, B_fd)
    # x_{t+1} = x_t + x_dot_t dt exactly: row of x is [1, dt, 0, 0], no action dependence.
    np.testing.assert_allclose(lin.A[0], [1.0, 0.1, 0.0, 0.0], atol=1e-15)
    assert lin.B[0, 0] == 0.0


@pytest.mark.parametrize("history", [2, 4])
def test_history_model_jacobian_uses_current_columns_only(history: int) -> None:
    spec = pendulum_spec()
    spec = type(spec)(**{**spec.__dict__, "history": history})
    model = _random_model(spec, 4)
    rng = np.random.default_rng(4)
    x, u = np.array([0.4, -1.0]), np.array([0.7])
    past = torch.tensor(rng.normal(size=(history - 1, 3)))
    lin = linearise(model, x, u, past)

    def f(xx, uu):  # past fixed: the causality argument (past deviations are zero)
        with torch.no_grad():
            return model.predict(torch.tensor(xx), torch.tensor(uu), past).numpy()

    A_fd, B_fd = _central_differences(f, x, u)
    assert lin.A.shape == (2, 2) and lin.B.shape == (2, 1)
    _assert_close(lin.A, A_fd)
    _assert_close(lin.B, B_fd)
    # The past does influence the prediction (so dropping its columns is a real choice, not a no-op).
    with torch.no_grad():
        moved = model.predict(torch.tensor(x), torch.tensor(u), past + 0.5).numpy()
    assert np.max(np.abs(moved - lin.x1)) > 1e-6


def test_vehicle_augmented_state_jacobian_through_kinematics() -> None:
    model = _random_model(vehicle_spec(hidden=(16, 16, 16, 16)), 5)
    rng = np.random.default_rng(5)
    x = np.array([10.0, 0.4, 0.2, 12.0, -3.0, 0.8])  # vx, vy, r, px, py, yaw
    u = np.array([0.05, 11.0])
    past = torch.tensor(rng.normal(size=(3, 8)))
    lin = linearise(model, x, u, past)

    def f(xx, uu):
        with torch.no_grad():
            return model.predict(torch.tensor(xx), torch.tensor(uu), past).numpy()

    A_fd, B_fd = _central_differences(f, x, u)
    assert lin.A.shape == (6, 6) and lin.B.shape == (6, 2)
    _assert_close(lin.A, A_fd)
    _assert_close(lin.B, B_fd)
    # Eq. 16 rows in closed form: d px+/d yaw = (-sin(yaw) vx - cos(yaw) vy) dt, d yaw+/d r = dt.
    vx, vy, yaw, dt = x[0], x[1], x[5], 0.1
    assert lin.A[3, 5] == pytest.approx((-np.sin(yaw) * vx - np.cos(yaw) * vy) * dt, rel=1e-12)
    assert lin.A[4, 5] == pytest.approx((np.cos(yaw) * vx - np.sin(yaw) * vy) * dt, rel=1e-12)
    assert lin.A[5, 2] == pytest.approx(dt, rel=1e-12)
    np.testing.assert_array_equal(lin.B[3:], 0.0)


def test_analytic_model_linearisation_matches_finite_differences() -> None:
    plant = PendulumDynamics(dt=0.1, substeps=2)
    x, u = np.array([0.5, 0.3]), np.array([0.4])
    lin = linearise(plant, x, u)

    def f(xx, uu):
        return plant(torch.tensor(xx)[None], torch.tensor(uu)[None])[0].numpy()

    A_fd, B_fd = _central_differences(f, x, u)
    _assert_close(lin.A, A_fd)
    _assert_close(lin.B, B_fd)


def test_history_model_without_past_is_refused() -> None:
    spec = pendulum_spec()
    model = _random_model(type(spec)(**{**spec.__dict__, "history": 3}), 6)
    with pytest.raises(ValueError, match="history of H=3"):
        linearise(model, np.zeros(2), np.zeros(1))
