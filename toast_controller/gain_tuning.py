"""Tuning the fixed-gain baselines (``low_gain``, ``high_gain``) as the paper does.

The paper (Sec. III) sets "Low Gain" and "High Gain" to the minimum and maximum feedback gains
that TOAST produced throughout the experiments, and grid-searches control parameters for the best
task performance. Two helpers:

- :func:`observed_gain_range`: element-wise smallest and largest gain magnitude over a log of
  TOAST gains ``K(t)`` (each entry keeps the sign it has most of the time);
- :func:`grid_search`: evaluates a closed-loop objective (lower is better; the caller runs the loop,
  e.g. a scenario, and returns a score) on every gain matrix of a grid and returns the ranking.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np


def observed_gain_range(gains: Iterable[Sequence[float]] | np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) gain matrices from a log of gains (each row a K flattened row-major, m x n).

    Entry-wise: ``high = sign * max |K_ij(t)|``, ``low = sign * min |K_ij(t)|`` where ``sign`` is the
    sign of the median of ``K_ij(t)``. Rows with NaN (periods before the first MPC) are ignored.
    """
    arr = np.asarray(list(gains) if not isinstance(gains, np.ndarray) else gains, dtype=np.float64)
    m, n = shape
    if arr.ndim != 2 or arr.shape[1] != m * n:
        raise ValueError(f"gain log must have rows of {m * n} entries (K is {m} x {n}), got shape {arr.shape}")
    arr = arr[np.all(np.isfinite(arr), axis=1)]
    if arr.shape[0] == 0:
        raise ValueError("gain log has no finite rows")
    sign = np.sign(np.median(arr, axis=0))
    sign[sign == 0] = 1.0
    mag = np.abs(arr)
    return (sign * mag.min(axis=0)).reshape(m, n), (sign * mag.max(axis=0)).reshape(m, n)


@dataclass(frozen=True)
class GridSearchResult:
    best: np.ndarray  # the gain with the lowest score
    best_score: float
    table: list[tuple[np.ndarray, float]]  # every candidate and its score, in grid order


def gain_grid(values: Sequence[Sequence[float]], shape: tuple[int, int]) -> list[np.ndarray]:
    """All gain matrices whose row-major entry i takes a value from ``values[i]``."""
    m, n = shape
    if len(values) != m * n:
        raise ValueError(f"need one list of candidate values per gain entry ({m * n}), got {len(values)}")
    return [np.asarray(c, dtype=np.float64).reshape(m, n) for c in itertools.product(*values)]


def grid_search(evaluate: Callable[[np.ndarray], float], candidates: Sequence[np.ndarray], *,
                progress: bool = False) -> GridSearchResult:
    """Score each candidate with ``evaluate`` (lower is better; NaN/inf = failed) and rank them."""
    if not candidates:
        raise ValueError("grid_search needs at least one candidate gain")
    it: Iterable[np.ndarray] = candidates
    if progress:
        from tqdm import tqdm

        it = tqdm(candidates, desc="gain grid", unit="gain")
    table = []
    for K in it:
        score = float(evaluate(np.asarray(K, dtype=np.float64)))
        table.append((np.asarray(K, dtype=np.float64), score if math.isfinite(score) else math.inf))
    best_K, best_score = min(table, key=lambda r: r[1])
    if not math.isfinite(best_score):
        raise RuntimeError("grid_search: every candidate failed (score NaN or inf)")
    return GridSearchResult(best=best_K, best_score=best_score, table=table)
