"""Batched discrete-time dynamics models ``x_{t+1} = F(x_t, a_t)`` used by SMPPI and the feedback.

The contract (``BatchedDynamics``) is deliberately small, so that SMPPI, the TOAST feedback and the
tests can treat an analytic model and a neural network the same way:

- ``__call__(x, a) -> x_next`` with ``x`` of shape ``[K, state_dim]`` and ``a`` of shape
  ``[K, action_dim]`` (same dtype and device), returning a new tensor ``[K, state_dim]``. One call
  advances every row by one model step ``dt`` seconds; rows are independent samples. The action is
  the value requested by the controller; any actuator saturation is the model's business.
  ``a`` may be a non-contiguous view (use ``reshape``, not ``view``). The model must not modify its inputs; it may return a buffer of its own that it overwrites at
  its next call (SMPPI copies each result out at once), so fast models can preallocate.
- attributes ``state_dim``, ``action_dim`` (ints) and ``dt`` (float, seconds).
- It must not synchronise with the host (no ``.item()``, no data-dependent Python branches), so that
  SMPPI's horizon loop stays asynchronous on CUDA, and it must be deterministic.

History (a model whose prediction depends on the last H states and actions, like the paper's
vehicle network) is handled by *state augmentation*, not by SMPPI: such a model defines its rollout
state as ``[x_t, x_{t-1}, a_{t-1}, ..., x_{t-H+1}, a_{t-H+1}]`` (the current physical state in the
LEADING columns, history after it), sets ``state_dim`` to the augmented width and, when called,
returns the shifted window ``[x_{t+1}, x_t, a_t, x_{t-1}, a_{t-1}, ...]``. SMPPI stays Markov and
generic; running costs read the physical state from the leading columns and ignore the rest, and
the caller (the controller unit) builds the augmented ``x0`` from its recorded past. A model may
expose ``physical_state_dim`` to say how many leading columns are the physical state.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

from toast_controller.dynamics.analytic import CartpoleDynamics, PendulumDynamics


@runtime_checkable
class BatchedDynamics(Protocol):
    """A batched discrete-time model: ``x_next[K, n] = F(x[K, n], a[K, m])`` over ``dt`` seconds."""

    state_dim: int
    action_dim: int
    dt: float

    def __call__(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor: ...


__all__ = ["BatchedDynamics", "CartpoleDynamics", "PendulumDynamics"]
