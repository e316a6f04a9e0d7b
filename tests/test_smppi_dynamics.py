"""Analytic pendulum / cart-pole models: they must follow Gymnasium's equations (written out again
here, independently, in numpy) integrated by scipy's adaptive solver, saturate like the actuator,
and reject malformed input."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from toast_controller.dynamics import BatchedDynamics, CartpoleDynamics, PendulumDynamics


def pendulum_rhs(x, u, g=10.0, m=1.0, l=1.0, max_torque=2.0):
    u = np.clip(u, -max_torque, max_torque)
    return np.array([x[1], 3 * g / (2 * l) * math.sin(x[0]) + 3.0 / (m * l * l) * u])


def cartpole_rhs(x, f, g=9.8, mc=1.0, mp=0.1, l=0.5, max_force=10.0):
    f = np.clip(f, -max_force, max_force)
    _, xd, th, thd = x
    temp = (f + mp * l * thd**2 * math.sin(th)) / (mc + mp)
    thacc = (g * math.sin(th) - math.cos(th) * temp) / (l * (4.0 / 3.0 - mp * math.cos(th) ** 2 / (mc + mp)))
    xacc = temp - mp * l * thacc * math.cos(th) / (mc + mp)
    return np.array([xd, xacc, thd, thacc])


def integrate(rhs, x0, u, dt):
    sol = solve_ivp(lambda t, x: rhs(x, u), (0.0, dt), x0, method="DOP853", rtol=1e-12, atol=1e-12)
    return sol.y[:, -1]


@pytest.mark.parametrize(
    "model, rhs",
    [(PendulumDynamics(dt=0.1, substeps=10), pendulum_rhs), (CartpoleDynamics(dt=0.1, substeps=10), cartpole_rhs)],
)
def test_step_matches_independent_ode_solution(model, rhs):
    rng = np.random.default_rng(3)
    n = model.state_dim
    x0 = rng.uniform(-3.0, 3.0, size=(16, n))
    u = rng.uniform(-15.0, 15.0, size=(16, 1))  # beyond the saturation limits too
    got = model(torch.tensor(x0), torch.tensor(u)).numpy()
    want = np.stack([integrate(rhs, x0[i], u[i, 0], model.dt) for i in range(16)])
    # RK4 at h = 10 ms: global error far below 1e-6 for these dynamics
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-6)


@pytest.mark.parametrize(
    "model, rhs", [(PendulumDynamics(), pendulum_rhs), (CartpoleDynamics(), cartpole_rhs)]
)
def test_derivative_is_the_gymnasium_equation(model, rhs):
    rng = np.random.default_rng(5)
    x = rng.uniform(-4.0, 4.0, size=(32, model.state_dim))
    u = rng.uniform(-12.0, 12.0, size=(32, 1))
    got = model.derivative(torch.tensor(x), torch.tensor(u)).numpy()
    want = np.stack([rhs(x[i], u[i, 0]) for i in range(32)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_torque_and_force_saturate():
    p = PendulumDynamics()
    x = torch.zeros(2, 2, dtype=torch.float64)
    a = torch.tensor([[2.0], [50.0]], dtype=torch.float64)
    out = p(x, a)
    assert torch.equal(out[0], out[1])
    assert out[0, 1] > 0  # positive torque speeds up counter-clockwise
    c = CartpoleDynamics()
    xc = torch.zeros(2, 4, dtype=torch.float64)
    outc = c(xc, torch.tensor([[-10.0], [-1e3]], dtype=torch.float64))
    assert torch.equal(outc[0], outc[1])


def test_upright_is_an_unstable_equilibrium_and_hanging_is_stable():
    p = PendulumDynamics()
    zero = torch.zeros(1, 1, dtype=torch.float64)
    up = torch.tensor([[0.0, 0.0]], dtype=torch.float64)
    assert torch.equal(p(up, zero), up)
    x = torch.tensor([[1e-3, 0.0]], dtype=torch.float64)
    for _ in range(10):
        x = p(x, zero)
    assert x[0, 0] > 1e-2  # diverges from upright
    x = torch.tensor([[math.pi - 0.1, 0.0]], dtype=torch.float64)
    for _ in range(20):
        x = p(x, zero)
    assert abs(x[0, 0] - math.pi) <= 0.1 + 1e-9  # swings about hanging down, energy kept


def test_pendulum_conserves_energy_without_torque():
    p = PendulumDynamics(dt=0.1, substeps=10)
    x = torch.tensor([[2.0, 1.0]], dtype=torch.float64)
    energy = lambda s: 0.5 * (1 / 3) * s[0, 1] ** 2 + 0.5 * 10.0 * math.cos(s[0, 0])  # per m l^2
    e0 = float(energy(x))
    for _ in range(100):
        x = p(x, torch.zeros(1, 1, dtype=torch.float64))
    assert abs(float(energy(x)) - e0) < 1e-5


def test_protocol_attributes_and_float32():
    for model in (PendulumDynamics(), CartpoleDynamics()):
        assert isinstance(model, BatchedDynamics)
        assert model.action_dim == 1 and model.dt == 0.1
        x = torch.zeros(7, model.state_dim)
        out = model(x, torch.ones(7, 1))
        assert out.dtype == torch.float32 and out.shape == (7, model.state_dim)


def test_bad_input_is_rejected_with_a_clear_message():
    p = PendulumDynamics()
    with pytest.raises(ValueError, match=r"state must have shape \[K, 2\]"):
        p(torch.zeros(3, 4), torch.zeros(3, 1))
    with pytest.raises(ValueError, match=r"action must have shape \[3, 1\]"):
        p(torch.zeros(3, 2), torch.zeros(2, 1))
    with pytest.raises(ValueError, match="dt must be a finite positive"):
        PendulumDynamics(dt=0.0)
    with pytest.raises(ValueError, match="substeps must be an integer"):
        CartpoleDynamics(substeps=0)
    with pytest.raises(ValueError, match="max_force"):
        CartpoleDynamics(max_force=float("nan"))


def test_default_substeps_are_close_to_the_fine_step_physics():
    """The SMPPI defaults (pendulum h = 50 ms, cart-pole h = 20 ms) stay within 1e-4 of the
    1 ms-step physics the FMUs integrate, over one 0.1 s model step from lively states."""
    rng = np.random.default_rng(9)
    for coarse, fine in ((PendulumDynamics(), PendulumDynamics(substeps=100)),
                         (CartpoleDynamics(), CartpoleDynamics(substeps=100))):
        x = torch.tensor(rng.uniform(-3.0, 3.0, size=(64, coarse.state_dim)))
        a = torch.tensor(rng.uniform(-12.0, 12.0, size=(64, 1)))
        err = (coarse(x, a) - fine(x, a)).abs().max()
        assert err < 1e-4, f"{type(coarse).__name__}: {float(err):.2e}"
