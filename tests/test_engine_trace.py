"""The engine's per-step trace, buffered and written in blocks, against row-by-row numpy writes."""
from __future__ import annotations

import random

import numpy as np

from plant_models.registry import plant
from scenarios.engine import _Trace


def test_trace_blocks_are_the_row_by_row_arrays():
    spec = plant("vehicle")  # states and monitored outputs
    rng = random.Random(4)
    steps = 3 * _Trace.BLOCK + 17
    fixed = np.arange(len(spec.states), dtype=float)
    ours = _Trace.empty(steps, 0.01, spec, fixed)
    ref = _Trace.empty(steps, 0.01, spec, fixed)
    n, n_out = len(spec.states), len(spec.states) + len(spec.monitor_outputs)
    for k in range(steps - 5):  # a run that ends early leaves the last rows NaN
        y = [rng.uniform(-1e3, 1e3) for _ in range(n_out)]
        actions = [rng.uniform(-1, 1) for _ in spec.actions]
        w, mode, plant_mode, is_fixed = rng.random(), rng.randrange(3), rng.randrange(3), rng.random() < 0.5
        ours.step(y, actions, w, mode, plant_mode, is_fixed)
        ref.states[k], ref.monitors[k], ref.actions[k] = y[:n], y[n:], actions
        ref.wind[k], ref.modes[k], ref.plant_modes[k] = w, mode, plant_mode
        if is_fixed:
            ref.references[k] = fixed
    ours.commit()
    for name in ("states", "monitors", "actions", "wind", "modes", "plant_modes", "references"):
        a, b = getattr(ours, name), getattr(ref, name)
        assert a.dtype == b.dtype and a.shape == b.shape
        assert np.array_equal(a, b, equal_nan=True), name
