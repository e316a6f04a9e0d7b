"""The native float32 running cost (fmu_src/toast_controller/tc_cost.c). Protects: the vehicle
cost's AVX-512 loop gives its scalar loop's bits (rows inside and outside the map, on its border,
NaN and infinite states, every row count around the 16 lanes); the slip angle's own atan2 stays
within 3 float32 ulps of the exact one, with libm's special values; the whole cost equals the torch
cost (toast_controller.costs.VehicleCost, the Python unit's) up to that atan2."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from toast_controller.costs import VehicleCost
from toast_controller.native import NativeCost

GRID = np.random.default_rng(0).uniform(0.0, 2.0, (37, 53))  # M values, some above the crash threshold


def _cost(**kw) -> VehicleCost:
    return VehicleCost(cost_map=GRID, x_min=-3.0, y_min=-5.0, pixels_per_meter=2.0, horizon=35, **kw)


def _rows(K: int, seed: int) -> np.ndarray:
    """Vehicle rollout rows [K][S = 30]: speeds of both signs, small and large slip, positions
    inside, on the border of and outside the 26.5 m x 18.5 m map."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 1.0, (K, 30)).astype(np.float32)
    x[:, 0] = rng.uniform(-3.0, 14.0, K)
    x[:, 1] = rng.normal(0.0, 1.5, K) * rng.choice([0.01, 0.3, 3.0], K)
    x[:, 3] = rng.uniform(-6.0, 27.0, K)
    x[:, 4] = rng.uniform(-8.0, 17.0, K)
    return x


def _specials() -> np.ndarray:
    vals = np.float32([0.0, -0.0, 1.0, -1.0, 1e-30, -1e-30, 1e30, np.inf, -np.inf, np.nan])
    vx, vy = np.meshgrid(vals, vals)
    x = _rows(vx.size, 9)
    x[:, 0], x[:, 1] = vx.ravel(), vy.ravel()
    x[:5, 3] = [-3.0, 23.5, np.nan, np.inf, -0.25]  # the map's edges, NaN and infinite positions
    x[:5, 4] = [-5.0, 13.5, 0.0, 0.0, np.nan]
    return x


@pytest.mark.parametrize("K", [1, 15, 16, 17, 33, 1000])
def test_avx512_and_scalar_loops_give_the_same_bits(tmp_path, K: int) -> None:
    cost = NativeCost(_cost(), tmp_path)
    for t in (0, 7):
        x = _rows(K, K)
        assert np.array_equal(cost.rows(x, t, wide=True), cost.rows(x, t, wide=False), equal_nan=True)
    x = _specials()
    assert np.array_equal(cost.rows(x, 0, wide=True), cost.rows(x, 0, wide=False), equal_nan=True)


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a.astype(np.float64) - b) / np.spacing(np.abs(b).astype(np.float32)).astype(np.float64)


def test_slip_angle_within_three_ulps_of_atan2(tmp_path) -> None:
    """Only the slip term (weight 1, no penalty): q = fl(sigma^2). For each row the float32
    angle whose square gives q is searched among the floats around the exact |atan2(vy, |vx|)|
    (float64): it is at most 3 float32 ulps from the nearest float, and within one for all but a
    few in a thousand (measured on these 2 million angles: 75.7 % exact, 24.1 % 1 ulp, 0.15 % 2,
    107 at 3; the ulps near pi / 8 come from the reduction's + pi / 4). libm's special values:
    atan2(+-0, +-0) = 0, infinite vy -> pi / 2, both infinite -> pi / 4, NaN in -> NaN."""
    slip_only = _cost(track_weight=0.0, speed_weight=0.0, slip_penalty=0.0, crash_penalty=0.0)
    cost = NativeCost(slip_only, tmp_path)
    rng = np.random.default_rng(4)
    n = 2_000_000
    x = np.zeros((n, 30), np.float32)
    x[:, 0] = rng.uniform(-20.0, 20.0, n) * 10.0 ** rng.uniform(-6, 6, n)
    x[:, 1] = rng.uniform(-20.0, 20.0, n) * 10.0 ** rng.uniform(-6, 6, n)
    q = cost.rows(x)
    nearest = np.abs(np.arctan2(x[:, 1].astype(np.float64), np.abs(x[:, 0].astype(np.float64)))).astype(np.float32)
    ulps = np.full(n, 99)
    for k in sorted(range(-4, 5), key=abs, reverse=True):  # the smallest |k| whose square is q wins
        cand = nearest + np.float32(k) * np.spacing(nearest)
        ulps[cand * cand == q] = abs(k)
    assert ulps.max() <= 3
    assert np.mean(ulps <= 1) > 0.998
    x2 = _specials()
    x2 = x2[np.abs(x2[:, 0]) < 1e18]  # the speed term (weight 0) stays finite: 0 x inf would be NaN
    q2 = cost.rows(x2)
    with np.errstate(invalid="ignore"):
        ref = np.arctan2(x2[:, 1], np.abs(x2[:, 0])).astype(np.float32) ** 2
    assert np.array_equal(np.isnan(q2), np.isnan(ref))
    finite = ~np.isnan(ref)
    assert np.all(q2[finite][ref[finite] == 0] == 0)
    assert np.all(_ulps(q2[finite], ref[finite].astype(np.float64))[ref[finite] > 0] <= 7)


def test_vehicle_cost_equals_the_torch_cost(tmp_path) -> None:
    """The torch cost of the same rows at each horizon index: the same float32 operations but
    atan2 (torch's own): equal to float32 rounding of the slip term."""
    py = _cost()
    cost = NativeCost(py, tmp_path)
    K, T = 1000, 35
    x = np.concatenate([_rows(K, 100 + t) for t in range(T)])  # time-major, as SMPPI calls the cost
    ref = py(torch.from_numpy(x)).numpy()
    ours = np.concatenate([cost.rows(x[t * K:(t + 1) * K], t) for t in range(T)])
    np.testing.assert_allclose(ours, ref, rtol=2e-6, atol=1e-6)
