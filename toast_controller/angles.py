"""The one angle wrap of the project: ``wrap_angle(a)`` maps angles to (-pi, pi].

+pi stays +pi and -pi maps to +pi. Every caller (costs, the model's training target, the tracking
feedback, the engine's errors and metrics, the light-mode playback, the linearisation check) uses
this function, on whatever it holds:

- a torch tensor: the result is a tensor of the same dtype and device (``torch.remainder``);
- a Python float or int, or a numpy float scalar: the result is a scalar of the same kind
  (``%``, which for floats is the same fmod-based remainder as ``np.mod``: identical bits);
- anything else (numpy arrays, lists, tuples): a float64 numpy array (``np.mod``).

All three compute ``pi - remainder(pi - a, 2 pi)``. Importing this module does not import torch
(the light-mode controller runs without it); a tensor can only reach it once torch is imported.
"""
from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(a: Any) -> Any:
    """Wrap to (-pi, pi] (+pi stays +pi, -pi maps to +pi); see the module docstring for types."""
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(a, torch.Tensor):
        return math.pi - torch.remainder(math.pi - a, TWO_PI)
    if isinstance(a, (float, int)):  # np.float64 is a float too
        return math.pi - (math.pi - a) % TWO_PI
    return math.pi - np.mod(math.pi - np.asarray(a, dtype=np.float64), TWO_PI)


__all__ = ["wrap_angle"]
