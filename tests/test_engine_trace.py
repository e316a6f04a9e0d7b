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


def test_trace_blocks_are_bit_identical_for_every_reference_pattern():
    """The block write's fast cases (every row fixed, none fixed) and the special floats (-0.0,
    NaN, inf, ints from the modes): the arrays' bytes equal the row-by-row writes'."""
    spec = plant("pendulum")
    block = _Trace.BLOCK
    steps = 4 * block
    fixed = np.array([np.pi, 0.0])
    ours = _Trace.empty(steps, 0.01, spec, fixed)
    ref = _Trace.empty(steps, 0.01, spec, fixed)
    rng = random.Random(9)
    specials = [-0.0, 0.0, float("nan"), float("inf"), -float("inf"), 5e-324, 1e308]
    n = len(spec.states)
    for k in range(steps):
        pattern = k // block  # all fixed, none fixed, mixed, all fixed
        is_fixed = True if pattern in (0, 3) else False if pattern == 1 else rng.random() < 0.5
        y = [rng.choice(specials) if rng.random() < 0.2 else rng.uniform(-9, 9) for _ in range(n)]
        actions = [rng.choice(specials) if rng.random() < 0.2 else rng.gauss(0, 1) for _ in spec.actions]
        w, mode, plant_mode = rng.choice((-0.0, rng.random())), rng.randrange(3), rng.randrange(3)
        ours.step(y, actions, w, mode, plant_mode, is_fixed)
        ref.states[k], ref.actions[k] = y[:n], actions
        ref.wind[k], ref.modes[k], ref.plant_modes[k] = w, mode, plant_mode
        if is_fixed:
            ref.references[k] = fixed
    ours.commit()
    for name in ("states", "monitors", "actions", "wind", "modes", "plant_modes", "references"):
        a, b = getattr(ours, name), getattr(ref, name)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name
