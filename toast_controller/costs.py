"""Batched state costs of the paper's tasks (TOAST, section III), for SMPPI's running/terminal cost.

Each cost is a small callable object ``cost(x[K, n], a[K, m] | None = None) -> [K]``: it reads the
physical state from the leading columns of ``x`` (so augmented states with history columns after
them work too) and ignores the action (the paper's costs are state costs; action smoothness is
SMPPI's own term). Angles are wrapped to (-pi, pi] before squaring, so the cost measures the
shortest angular distance to the target posture.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

TARGETS = ("up", "down")


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    """Wrap angles to (-pi, pi] (pi stays pi, -pi maps to pi)."""
    return math.pi - torch.remainder(math.pi - theta, 2.0 * math.pi)


def _check_target(target: str) -> float:
    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
    return 0.0 if target == "up" else math.pi


def _check_weight(name: str, w: float) -> float:
    w = float(w)
    if not math.isfinite(w) or w < 0.0:
        raise ValueError(f"{name} must be a finite non-negative weight, got {w!r}")
    return w


def _check_state(name: str, x: torch.Tensor, n: int) -> None:
    if x.dim() != 2 or x.shape[1] < n:
        raise ValueError(f"{name}: state must have shape [K, >={n}], got {tuple(x.shape)}")


@dataclass(frozen=True)
class PendulumCost:
    """Pendulum: swing-up ``th^2 + 0.1 th_dot^2``; swing-down ``(th - pi)^2 + 0.1 th_dot^2``.

    The paper writes the swing-down cost as ``(th + pi)^2``; with the angle wrapped to (-pi, pi]
    that is the squared angular distance to hanging down, which is what ``wrap(th - pi)^2`` computes.
    """

    target: str = "up"
    theta_weight: float = 1.0
    theta_dot_weight: float = 0.1

    def __post_init__(self) -> None:
        _check_target(self.target)
        _check_weight("theta_weight", self.theta_weight)
        _check_weight("theta_dot_weight", self.theta_dot_weight)

    def __call__(self, x: torch.Tensor, a: torch.Tensor | None = None) -> torch.Tensor:
        _check_state("PendulumCost", x, 2)
        err = wrap_angle(x[:, 0] - _check_target(self.target))
        w = x[:, 1]
        return torch.addcmul(err.square_().mul_(self.theta_weight), w, w, value=self.theta_dot_weight)


@dataclass(frozen=True)
class CartpoleCost:
    """Cart-pole: swing-up ``50 x^2 + 10 x_dot^2 + 10 th^2 + th_dot^2`` (paper); swing-down uses
    the angular distance to hanging down in place of ``th``, as for the pendulum."""

    target: str = "up"
    x_weight: float = 50.0
    x_dot_weight: float = 10.0
    theta_weight: float = 10.0
    theta_dot_weight: float = 1.0

    def __post_init__(self) -> None:
        _check_target(self.target)
        for name in ("x_weight", "x_dot_weight", "theta_weight", "theta_dot_weight"):
            _check_weight(name, getattr(self, name))

    def __call__(self, x: torch.Tensor, a: torch.Tensor | None = None) -> torch.Tensor:
        _check_state("CartpoleCost", x, 4)
        err = wrap_angle(x[:, 2] - _check_target(self.target))
        pos, vel, rate = x[:, 0], x[:, 1], x[:, 3]
        c = err.square_().mul_(self.theta_weight)
        c.addcmul_(pos, pos, value=self.x_weight)
        c.addcmul_(vel, vel, value=self.x_dot_weight)
        return c.addcmul_(rate, rate, value=self.theta_dot_weight)
