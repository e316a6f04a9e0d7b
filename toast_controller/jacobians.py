"""Linearisation of the dynamics at the MPC's operating point (paper Eq. 2, Algorithm 1 line 4).

``A = dF/dx`` and ``B = dF/du`` at ``(x0*, u0*)`` come from one forward pass and the reverse
passes for all output rows at once (``torch.autograd.grad`` with the identity as batched output
gradients, which is what ``torch.func.jacrev`` does, bit for bit, without the first-call import of
``torch._dynamo`` that jacrev triggers: about 2 s inside the first MPC period). The forward value is
``x1* = F(x0*, u0*)``, so the reference for the interpolation costs no second forward pass (as the
paper suggests).

History models (H > 1), two linearisations (``history``):

- ``"zero_past"`` (the paper's literal scheme, Eq. 15-16): the Jacobian is taken with respect to the
  *current* state and action only; the past pairs are held fixed at their recorded values, since by
  causality the deviations of past states and actions from their references are zero when the
  feedback acts. For a network trained on smooth, noise-free drives this is a direction the data
  never showed (the past held while the present moves) and its A can be far from the plant's
  (docs/controller.md, "Vehicle: which linearisation").
- ``"equal_lag"``: ``A = dF/dx_t + sum_j dF/dx_{t-j}``, the derivative along a deviation that has
  persisted over the whole history (the zero-past Jacobian of the same map written on differences
  ``x_{t-j} - x_t``); ``B`` is still ``dF/du_t``, the past actions were applied and stay fixed.
  A deviation of the state from the plan is slow against the 0.3 s history, so this is the
  direction that closed-loop deviations take.

For the kinematically augmented vehicle state the derivative runs through the network and the
explicit kinematics (Eq. 16), since both are torch ops.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
# The batched backward below (vmap over the output gradients) imports this module (and sympy) on its
# first call: about 0.3-0.5 s. Importing it with the controller keeps that stall out of the first
# MPC period of a run (a real-time run would miss its deadlines there).
import torch.fx.experimental.symbolic_shapes  # noqa: F401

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


def float64_model(dynamics: object) -> object:
    """The model the feedback linearises and predicts with: a float64 copy of a torch model that
    computes in float32 (the same float32 weights, evaluated in float64), else the model itself.

    Why: the reference ``x1* = x0* + residual`` and the Jacobians feed float64 arithmetic (the
    state error, the Riccati gain). In float32 the sum ``x0* + residual`` rounds to the ulp of the
    state (2.4e-7 at theta = pi), which the cart-pole's gain of about 200 on theta turns into
    5e-5 N of action; float64 keeps the network's own answer for its weights, once per MPC period
    for the cost of a forward and a backward pass through a small network (docs/controller.md)."""
    if isinstance(dynamics, torch.nn.Module) and model_dtype(dynamics) != torch.float64:
        return copy.deepcopy(dynamics).to(torch.float64)
    return dynamics


HISTORY_LINEARISATIONS = ("zero_past", "equal_lag")


def one_step_function(dynamics: object, past: torch.Tensor | None) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """F(x, u) for a single (unbatched) physical state and action: the one map both the Jacobians and
    the feedback's reference x1* are taken of, so the two cannot disagree."""
    if isinstance(dynamics, NeuralDynamics):
        if dynamics.history > 1 and past is None:
            raise ValueError(f"model uses a history of H={dynamics.history}: linearise with its past pairs")
        return lambda x, u: dynamics.predict(x, u, past)
    if past is not None:
        raise ValueError(f"{type(dynamics).__name__} has no history input, but past was given")
    return lambda x, u: dynamics(x[None, :], u[None, :])[0]  # type: ignore[operator]


def linearise(dynamics: object, x0: np.ndarray | torch.Tensor, u0: np.ndarray | torch.Tensor,
              past: np.ndarray | torch.Tensor | None = None, history: str = "zero_past") -> Linearisation:
    """Jacobians of one model step at ``(x0, u0)`` (physical state and action, unbatched).

    ``dynamics`` is a :class:`NeuralDynamics` (``past`` = its H-1 previous pairs when H > 1) or any
    batched model ``F(x[K, n], u[K, m])`` written in torch ops (e.g. the analytic models).
    ``history`` picks how the past enters A (module docstring); it matters only when ``past`` is given.
    """
    if history not in HISTORY_LINEARISATIONS:
        raise ValueError(f"history linearisation must be one of {', '.join(HISTORY_LINEARISATIONS)}, got {history!r}")
    dtype = model_dtype(dynamics)
    x = torch.as_tensor(np.asarray(x0, dtype=np.float64) if not isinstance(x0, torch.Tensor) else x0).to(dtype).reshape(-1)
    u = torch.as_tensor(np.asarray(u0, dtype=np.float64) if not isinstance(u0, torch.Tensor) else u0).to(dtype).reshape(-1)
    p = None if past is None else torch.as_tensor(np.asarray(past) if not isinstance(past, torch.Tensor) else past).to(dtype)
    if not (torch.all(torch.isfinite(x)) and torch.all(torch.isfinite(u))):
        raise ValueError(f"linearisation point must be finite, got x0={x.tolist()}, u0={u.tolist()}")
    equal_lag = history == "equal_lag" and p is not None
    if equal_lag:
        p = p.detach().requires_grad_(True)  # type: ignore[union-attr]
    f = one_step_function(dynamics, p)
    x = x.detach().requires_grad_(True)
    u = u.detach().requires_grad_(True)
    with torch.enable_grad():
        x1 = f(x, u)
    rows = torch.eye(x1.shape[0], dtype=x1.dtype, device=x1.device)  # one output gradient per row of A, B
    inputs = (x, u, p) if equal_lag else (x, u)
    grads = torch.autograd.grad(x1, inputs, grad_outputs=rows, is_grads_batched=True, allow_unused=True,
                                materialize_grads=True)
    A, B = grads[0], grads[1]
    if equal_lag:  # d/dx of F(x, u, past + 1 x): the past states' columns summed over the lags
        A = A + grads[2][:, :, : x.shape[0]].sum(dim=1)
    to_np = lambda t: t.detach().to("cpu", torch.float64).numpy().copy()  # noqa: E731
    return Linearisation(x1=to_np(x1), A=to_np(A), B=to_np(B))
