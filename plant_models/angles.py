"""The one angle wrap of the project, for floats, numpy arrays and torch tensors alike.

It lives in the lowest package (plant_models imports none of the others) so that the plants, the
controller and the engine share it.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(a: Any) -> Any:
    """``a`` wrapped to (-pi, pi]: +pi stays +pi, -pi maps to +pi.

    A torch tensor stays a tensor (its dtype and device kept, no torch import here); anything else
    becomes a float64 numpy array (a 0-d array for a scalar)."""
    if type(a).__module__.startswith("torch"):
        return math.pi - (math.pi - a).remainder(TWO_PI)
    return math.pi - np.mod(math.pi - np.asarray(a, dtype=np.float64), TWO_PI)
