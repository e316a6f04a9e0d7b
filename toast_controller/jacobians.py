"""Linearisation of the dynamics at the MPC's operating point (paper Eq. 2, Algorithm 1 line 4).

``A = dF/dx`` and ``B = dF/du`` at ``(x0*, u0*)`` come from ``torch.func.jacrev`` in one reverse
pass per output row; the same call returns ``x1* = F(x0*, u0*)`` as an auxiliary output, so the
reference for the interpolation costs no second forward pass (as the paper suggests).

History models (H > 1): the Jacobian is taken with respect to the *current* state and action only;
the past pairs are held fixed at their recorded values. By causality the deviations of past states
and actions from their references are zero at the time the feedback acts (paper Eq. 15-16), so
their columns would multiply zero and are dropped. For the kinematically augmented vehicle state the
derivative runs through the network and the explicit kinematics (Eq. 16), since both are torch ops.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch.func import jacrev

from toast_controller.dynamics.neural import NeuralDynamics


@dataclass(frozen=True)
class Linearisation:
    """``x1 = F(x0, u0)`` and the Jacobians at that point, as float64 numpy arrays."""

    x1: np.ndarray
    A: np.ndarray
    B: np.ndarray


def model_dtype(dynamics: object) -> torch.dtype:
    """The precision a model computes in (its parameters'; float64 for parameter-free models)."""
    if isinstance(dynamics, torch.nn.Module):
        for p in dynamics.parameters():
            return p.dtype
        for b in dynamics.buffers():
            return b.dtype
    return torch.float64


def _one_step_function(dynamics: object, past: torch.Tensor | None) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """F(x, u) for a single (unbatched) physical state and action."""
    if isinstance(dynamics, NeuralDynamics):
        if dynamics.history > 1 and past is None:
            raise ValueError(f"model uses a history of H={dynamics.history}: linearise with its past pairs")
        return lambda x, u: dynamics.predict(x, u, past)
    if past is not None:
        raise ValueError(f"{type(dynamics).__name__} has no history input, but past was given")
    return lambda x, u: dynamics(x[None, :], u[None, :])[0]  # type: ignore[operator]


def linearise(dynamics: object, x0: np.ndarray | torch.Tensor, u0: np.ndarray | torch.Tensor,
              past: np.ndarray | torch.Tensor | None = None) -> Linearisation:
    """Jacobians of one model step at ``(x0, u0)`` (physical state and action, unbatched).

    ``dynamics`` is a :class:`NeuralDynamics` (``past`` = its H-1 previous pairs when H > 1) or any
    batched model ``F(x[K, n], u[K, m])`` written in torch ops (e.g. the analytic models).
    """
    dtype = model_dtype(dynamics)
    x = torch.as_tensor(np.asarray(x0, dtype=np.float64) if not isinstance(x0, torch.Tensor) else x0).to(dtype).reshape(-1)
    u = torch.as_tensor(np.asarray(u0, dtype=np.float64) if not isinstance(u0, torch.Tensor) else u0).to(dtype).reshape(-1)
    p = None if past is None else torch.as_tensor(np.asarray(past) if not isinstance(past, torch.Tensor) else past).to(dtype)
    if not (torch.all(torch.isfinite(x)) and torch.all(torch.isfinite(u))):
        raise ValueError(f"linearisation point must be finite, got x0={x.tolist()}, u0={u.tolist()}")
    f = _one_step_function(dynamics, p)

    def with_aux(xx: torch.Tensor, uu: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        y = f(xx, uu)
        return y, y

    (A, B), x1 = jacrev(with_aux, argnums=(0, 1), has_aux=True)(x, u)
    to_np = lambda t: t.detach().to("cpu", torch.float64).numpy().copy()  # noqa: E731
    return Linearisation(x1=to_np(x1), A=to_np(A), B=to_np(B))
