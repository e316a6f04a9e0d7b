"""The vehicle running cost (toast_controller.costs.VehicleCost, paper Eq. 17).

Protects: the bilinear cost-map lookup (against scipy's RegularGridInterpolator on the cell
centres and against the exact |d| / half width from the track projection), and each term of the
cost: speed tracking to 40 km/h, the slip soft/hard terms, the crash penalty at M >= 1, the
0.9^t discount of the track term over SMPPI's time-major rows, and bad-input errors.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.interpolate import RegularGridInterpolator

from plant_models.track import build_cost_map, build_race_track
from toast_controller.costs import VehicleCost

V_REF = 40.0 / 3.6


@pytest.fixture(scope="module")
def setup():
    track = build_race_track()
    cm = build_cost_map(track)
    return track, cm, VehicleCost(cm.cost, cm.x_min, cm.y_min, cm.pixels_per_meter)


def _state(vx, vy, px, py) -> torch.Tensor:
    n = len(px)
    return torch.stack([torch.as_tensor(vx, dtype=torch.float64).expand(n), torch.as_tensor(vy, dtype=torch.float64).expand(n),
                        torch.zeros(n, dtype=torch.float64), torch.as_tensor(px), torch.as_tensor(py),
                        torch.zeros(n, dtype=torch.float64)], dim=1)


def test_track_lookup_is_bilinear_and_matches_the_track(setup) -> None:
    track, cm, cost = setup
    rows, cols = cm.cost.shape
    xs = cm.x_min + (np.arange(cols) + 0.5) / cm.pixels_per_meter
    ys = cm.y_min + (np.arange(rows) + 0.5) / cm.pixels_per_meter
    ref = RegularGridInterpolator((ys, xs), cm.cost.astype(np.float64), method="linear")
    rng = np.random.default_rng(0)
    px = rng.uniform(xs[0], xs[-1], 2000)
    py = rng.uniform(ys[0], ys[-1], 2000)
    got = cost.track_value(torch.as_tensor(px), torch.as_tensor(py)).numpy()
    np.testing.assert_allclose(got, ref(np.stack([py, px], axis=1)), rtol=1e-6, atol=1e-6)
    # near the track the map is |d| / half width (0.5 m cells: within a few hundredths)
    s = rng.uniform(0, track.length, 500)
    d = rng.uniform(-0.9, 0.9, 500) * track.half_width
    x, y, psi, _ = track.pose_at(s)
    qx, qy = x - d * np.sin(psi), y + d * np.cos(psi)
    m = cost.track_value(torch.as_tensor(qx), torch.as_tensor(qy)).numpy()
    assert np.max(np.abs(m - np.abs(d) / track.half_width)) < 0.08
    # beyond the grid: the 'outside' value
    far = cost.track_value(torch.tensor([cm.x_min - 50.0]), torch.tensor([cm.y_min - 50.0]))
    assert float(far) == cost.outside


def test_cost_terms(setup) -> None:
    track, cm, cost = setup
    x, y, _, _ = track.pose_at(np.array([10.0, 300.0]))
    on_line = cost(_state(V_REF, 0.0, x, y))
    assert torch.all(on_line < 0.08 * cost.track_scale)  # only the map value of 0.5 m cells on the centreline
    slow = cost(_state(V_REF - 3.0, 0.0, x, y))
    torch.testing.assert_close(slow - on_line, torch.full_like(on_line, 9.0))
    sigma = math.atan(0.1 / V_REF)  # small slip: soft term only
    soft = cost(_state(V_REF, -0.1, x, y))
    torch.testing.assert_close(soft - on_line, torch.full_like(on_line, sigma ** 2))
    hard = cost(_state(V_REF, -0.25 * V_REF, x, y))  # |sigma| = atan(0.25) = 0.245 > 0.2
    assert torch.all(hard - on_line > cost.slip_penalty)
    # off the track (M >= 1): crash penalty on top of 10000 M
    _, _, psi, _ = track.pose_at(np.array([10.0]))
    ox, oy = x[:1] - 7.0 * np.sin(psi), y[:1] + 7.0 * np.cos(psi)
    off = cost(_state(V_REF, 0.0, ox, oy))
    m = float(cost.track_value(torch.as_tensor(ox), torch.as_tensor(oy)))
    assert m >= 1.0
    assert float(off) == pytest.approx(cost.track_scale * m + cost.crash_penalty, rel=1e-9)


def test_track_term_discounted_over_the_horizon(setup) -> None:
    track, cm, _ = setup
    x, y, psi, _ = track.pose_at(np.array([10.0]))
    T, K = 5, 3
    px = np.full(T * K, float(x[0] - 2.0 * np.sin(psi[0])))
    py = np.full(T * K, float(y[0] + 2.0 * np.cos(psi[0])))
    c = VehicleCost(cm.cost, cm.x_min, cm.y_min, cm.pixels_per_meter, horizon=T, speed_weight=0.0, slip_weight=0.0)
    q = c(_state(V_REF, 0.0, px, py)).view(T, K)
    torch.testing.assert_close(q / q[0], (0.9 ** torch.arange(T, dtype=q.dtype))[:, None].expand(T, K))
    with pytest.raises(ValueError, match="horizon"):
        c(_state(V_REF, 0.0, px[:7], py[:7]))


def test_bad_input_named(setup) -> None:
    _, cm, cost = setup
    with pytest.raises(ValueError, match="cost_map"):
        VehicleCost(np.zeros(5), cm.x_min, cm.y_min, 2.0)
    with pytest.raises(ValueError, match="pixels_per_meter"):
        VehicleCost(cm.cost, cm.x_min, cm.y_min, 0.0)
    with pytest.raises(ValueError, match="discount"):
        VehicleCost(cm.cost, cm.x_min, cm.y_min, 2.0, discount=1.5)
    with pytest.raises(ValueError, match="crash_threshold must be a finite non-negative"):
        VehicleCost(cm.cost, cm.x_min, cm.y_min, 2.0, crash_threshold=float("nan"))  # NaN: never a crash
    with pytest.raises(ValueError, match=r"shape \[K, >=6\]"):
        cost(torch.zeros(4, 3))
