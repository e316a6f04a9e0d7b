"""Analytic pendulum and cart-pole models as batched discrete-time maps ``x_{t+1} = F(x_t, a_t)``.

These are the same continuous-time equations as the plant FMUs (Gymnasium's classic-control
physics, ``notes/smppi_toast.md``), integrated over one model step ``dt`` with ``substeps`` fixed
RK4 steps of ``dt / substeps`` each, the action held constant (zero-order hold) and saturated as
the actuator does. With ``dt / substeps`` equal to the FMU's fixed solver step the model reproduces
the FMU physics at that step size. They serve as ground-truth dynamics for SMPPI tests, for the
benchmark, and as the reference the neural models are compared with.

States: pendulum ``[theta, theta_dot]`` (theta = 0 upright, counter-clockwise positive);
cart-pole ``[x, x_dot, theta, theta_dot]`` (theta = 0 upright, Gymnasium's sign convention).
Angles are not wrapped: the state is continuous, costs wrap the angle.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import torch

Components = tuple[torch.Tensor, ...]


def _rk4(f: Callable[[Components], Components], x: Components, h: float) -> Components:
    """One classical RK4 step on a state split into column tensors (few, fused-friendly ops)."""
    k1 = f(x)
    k2 = f(tuple(torch.add(xi, ki, alpha=h / 2) for xi, ki in zip(x, k1)))
    k3 = f(tuple(torch.add(xi, ki, alpha=h / 2) for xi, ki in zip(x, k2)))
    k4 = f(tuple(torch.add(xi, ki, alpha=h) for xi, ki in zip(x, k3)))
    out = []
    for xi, a, b, c, d in zip(x, k1, k2, k3, k4):
        s = torch.add(a, b, alpha=2.0).add_(c, alpha=2.0).add_(d)
        out.append(torch.add(xi, s, alpha=h / 6))
    return tuple(out)


def _require_positive(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return value


def _require_nonnegative(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be a finite non-negative number, got {value!r}")
    return value


class _AnalyticModel:
    """Shared plumbing: argument checks, column split, substep loop."""

    state_dim: int
    action_dim: int = 1
    state_names: Sequence[str]

    def __init__(self, dt: float, substeps: int) -> None:
        self.dt = _require_positive("dt", dt)
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = substeps
        self.h = self.dt / substeps

    def _check(self, x: torch.Tensor, a: torch.Tensor) -> None:
        if x.dim() != 2 or x.shape[1] != self.state_dim:
            raise ValueError(
                f"{type(self).__name__}: state must have shape [K, {self.state_dim}] "
                f"({', '.join(self.state_names)}), got {tuple(x.shape)}"
            )
        if a.dim() != 2 or a.shape != (x.shape[0], self.action_dim):
            raise ValueError(
                f"{type(self).__name__}: action must have shape [{x.shape[0]}, {self.action_dim}], "
                f"got {tuple(a.shape)}"
            )

    def _derivative(self, u: torch.Tensor) -> Callable[[Components], Components]:
        raise NotImplementedError

    def _saturate(self, a: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def __call__(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Advance every row of ``x`` by ``dt`` under the (saturated) action row of ``a``."""
        self._check(x, a)
        f = self._derivative(self._saturate(a[:, 0]))
        cols = x.unbind(1)
        for _ in range(self.substeps):
            cols = _rk4(f, cols, self.h)
        return torch.stack(cols, dim=1)

    def derivative(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Continuous-time right-hand side ``dx/dt`` (for tests against an independent integrator)."""
        self._check(x, a)
        return torch.stack(self._derivative(self._saturate(a[:, 0]))(x.unbind(1)), dim=1)


class PendulumDynamics(_AnalyticModel):
    """Gymnasium Pendulum-v1 physics: ``th_ddot = 3g/(2l) sin th + 3/(m l^2) (u - damping th_dot)``.

    ``u`` is the torque request, saturated to ``[-max_torque, max_torque]``; ``damping`` is an
    optional viscous pivot friction (N m s/rad, 0 in Gymnasium). No speed clip (Gymnasium clips
    theta_dot to +-8 after each Euler step; the FMU integrates the plain ODE).
    Default substeps: 2 (h = 50 ms, Gymnasium's dt) for dt = 0.1 s.
    """

    state_dim = 2
    state_names = ("theta", "theta_dot")

    def __init__(
        self,
        dt: float = 0.1,
        substeps: int = 2,
        m: float = 1.0,
        l: float = 1.0,
        g: float = 10.0,
        max_torque: float = 2.0,
        damping: float = 0.0,
    ) -> None:
        super().__init__(dt, substeps)
        self.m = _require_positive("m", m)
        self.l = _require_positive("l", l)
        self.g = _require_nonnegative("g", g)
        self.max_torque = _require_positive("max_torque", max_torque)
        self.damping = _require_nonnegative("damping", damping)
        self._c_gravity = 3.0 * self.g / (2.0 * self.l)
        self._c_torque = 3.0 / (self.m * self.l**2)

    def _saturate(self, a: torch.Tensor) -> torch.Tensor:
        return a.clamp(-self.max_torque, self.max_torque)

    def _derivative(self, u: torch.Tensor) -> Callable[[Components], Components]:
        torque_term = u * self._c_torque
        cg, cd = self._c_gravity, self._c_torque * self.damping

        def f(s: Components) -> Components:
            th, w = s
            w_dot = torch.add(torque_term, torch.sin(th), alpha=cg)
            if cd != 0.0:
                w_dot = w_dot.sub_(w, alpha=cd)
            return w, w_dot

        return f


class CartpoleDynamics(_AnalyticModel):
    """Gymnasium CartPole physics with a continuous force saturated to ``[-max_force, max_force]``.

    ``temp = (F + m_p l th_dot^2 sin th) / (m_c + m_p)``,
    ``th_ddot = (g sin th - cos th temp) / (l (4/3 - m_p cos^2 th / (m_c + m_p)))``,
    ``x_ddot = temp - m_p l th_ddot cos th / (m_c + m_p)``, with ``l`` the pole's half-length.
    Default substeps: 5 (h = 20 ms, Gymnasium's tau) for dt = 0.1 s.
    """

    state_dim = 4
    state_names = ("x", "x_dot", "theta", "theta_dot")

    def __init__(
        self,
        dt: float = 0.1,
        substeps: int = 5,
        g: float = 9.8,
        m_cart: float = 1.0,
        m_pole: float = 0.1,
        half_length: float = 0.5,
        max_force: float = 10.0,
    ) -> None:
        super().__init__(dt, substeps)
        self.g = _require_nonnegative("g", g)
        self.m_cart = _require_positive("m_cart", m_cart)
        self.m_pole = _require_positive("m_pole", m_pole)
        self.half_length = _require_positive("half_length", half_length)
        self.max_force = _require_positive("max_force", max_force)

    def _saturate(self, a: torch.Tensor) -> torch.Tensor:
        return a.clamp(-self.max_force, self.max_force)

    def _derivative(self, u: torch.Tensor) -> Callable[[Components], Components]:
        total = self.m_cart + self.m_pole
        pml = self.m_pole * self.half_length
        force_term = u / total
        g, l, mp_over_total = self.g, self.half_length, self.m_pole / total

        def f(s: Components) -> Components:
            _, x_dot, th, th_dot = s
            sin, cos = torch.sin(th), torch.cos(th)
            temp = torch.addcmul(force_term, th_dot * th_dot, sin, value=pml / total)
            num = (sin * g).sub_(cos * temp)
            den = (cos * cos).mul_(-mp_over_total).add_(4.0 / 3.0).mul_(l)
            th_ddot = num.div_(den)
            x_ddot = torch.addcmul(temp, th_ddot, cos, value=-pml / total)
            return x_dot, x_ddot, th_dot, th_ddot

        return f
