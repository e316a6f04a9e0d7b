"""The vehicle track: geometry, projection, friction zones and presets, cost map, gates, plot.

Protects: the 1016 m closed layout with two moderate and four sharp corners; projection against
a brute-force nearest-point search; the AutoRally cost-map convention; the paper's friction sets;
the FMU parameter layout; lap and corner timing."""
from __future__ import annotations

import math

import numpy as np
import pytest

from plant_models import track as T


@pytest.fixture(scope="module")
def track():
    return T.build_race_track()


def test_layout_closes_at_1016_m_with_two_moderate_and_four_sharp_corners(track):
    assert track.length == pytest.approx(1016.0, abs=1e-9)
    gap, dpsi = track.closure_gap()
    assert gap < 1e-9 and abs(dpsi) < 1e-12
    kinds = sorted(c.kind for c in track.corners)
    assert kinds == ["moderate"] * 2 + ["sharp"] * 4
    assert [c.number for c in track.corners] == [1, 2, 3, 4, 5, 6]
    for c in track.corners:
        _, _, _, k = track.pose_at(0.5 * (c.s_start + c.s_end))
        radius = 1.0 / abs(float(k))
        assert radius == pytest.approx(20.0 if c.kind == "sharp" else 60.0)
    assert sum(s.length * s.curvature for s in track.segments) == pytest.approx(2 * math.pi)
    assert min(s.length for s in track.segments) >= 30.0


def test_projection_matches_brute_force_nearest_point(track):
    rng = np.random.default_rng(3)
    dense = track.sample(0.02)
    s_true = rng.uniform(0, track.length, 400)
    d_true = rng.uniform(-track.half_width, track.half_width, 400)
    x, y, psi, _ = track.pose_at(s_true)
    px, py = x - d_true * np.sin(psi), y + d_true * np.cos(psi)
    s, d = track.project(px, py)
    ds = (s - s_true + track.length / 2) % track.length - track.length / 2
    assert np.abs(ds).max() < 1e-6 and np.abs(d - d_true).max() < 1e-9
    # brute force over a dense sampling, for points anywhere near the track (up to 15 m off)
    px = rng.uniform(dense["x"].min() - 15, dense["x"].max() + 15, 300)
    py = rng.uniform(dense["y"].min() - 15, dense["y"].max() + 15, 300)
    s, d = track.project(px, py)
    dist = np.hypot(px[:, None] - dense["x"][None, :], py[:, None] - dense["y"][None, :])
    assert np.abs(np.abs(d) - dist.min(axis=1)).max() < 0.02  # dense spacing 2 cm


def test_cost_map_follows_the_autorally_convention(track):
    zones = T.preset_zones("evaluation", track)
    cmap = T.build_cost_map(track, zones, pixels_per_meter=2.0)
    c = track.sample(5.0)
    on = cmap.value(c["x"], c["y"])
    assert on.max() < 0.5 / cmap.pixels_per_meter / track.half_width * 1.5  # one cell from 0
    nx, ny = -np.sin(c["psi"]), np.cos(c["psi"])
    for frac, lo, hi in ((1.0, 0.85, 1.15), (1.6, 1.45, 1.75)):
        m = cmap.value(c["x"] + frac * track.half_width * nx, c["y"] + frac * track.half_width * ny)
        assert lo < np.median(m) < hi
    exact = track.cost(c["x"] + 3.0 * nx, c["y"] + 3.0 * ny)
    np.testing.assert_allclose(exact, 3.0 / track.half_width, atol=1e-9)
    x0, x1, y0, y1 = cmap.bounds
    assert cmap.cost.shape == (round((y1 - y0) * 2), round((x1 - x0) * 2))
    assert cmap.value(x1 + 50.0, y0) == 10.0
    # friction channel = the zone function of the nearest centreline point
    corner2 = track.corner(2)
    xm, ym, _, _ = track.pose_at(0.5 * (corner2.s_start + corner2.s_end))
    assert cmap.mu(xm, ym) == pytest.approx(0.60)
    assert cmap.mu(*track.pose_at(500.0)[:2]) == pytest.approx(1.0)


def test_presets_are_the_papers_friction_sets(track):
    val = T.preset_zones("validation", track)
    ev = T.preset_zones("evaluation", track)
    assert val.mu_default == 0.8 and ev.mu_default == 1.0
    for table, expected in ((val, (0.95, 0.85, 0.75, 0.65, 0.55, 0.45)), (ev, (0.55, 0.60, 0.65, 0.70, 0.75, 0.80))):
        for c in track.corners:
            mid = 0.5 * (c.s_start + c.s_end)
            assert table.mu_at(np.array([mid]), track.length)[0] == pytest.approx(expected[c.number - 1])
        assert table.mu_at(np.array([500.0]), track.length)[0] == pytest.approx(table.mu_default)
    assert T.preset_zones("uniform:0.45", track).mu_default == 0.45
    with pytest.raises(ValueError, match="unknown preset 'icy'"):
        T.preset_zones("icy", track)


def test_zone_blend_is_linear_and_bounded(track):
    ev = T.preset_zones("evaluation", track)
    s = np.linspace(0, track.length, 200001)
    mu = ev.mu_at(s, track.length)
    slope = np.abs(np.diff(mu)) / np.diff(s)
    assert slope.max() <= 0.45 / ev.blend * 1.0001  # largest step 1.0 -> 0.55 over the blend
    z = ev.zones[0]
    assert ev.mu_at(np.array([z.s_start]), track.length)[0] == pytest.approx(0.5 * (z.mu + ev.mu_default))


def test_fmu_parameters_layout_and_checks(track):
    params = T.fmu_parameters(track, T.preset_zones("validation", track))
    assert params["track_segment_count"] == len(track.segments) == 13
    assert len(params["track_length"]) == T.MAX_SEGMENTS and params["track_length"][13] == 0.0
    assert params["zone_count"] == 6 and len(params["zone_mu"]) == T.MAX_ZONES
    assert params["zone_mu"][6:] == [0.0] * 18 and params["zone_s_start"][6:] == [-1.0] * 18
    overlapping = T.ZoneTable(1.0, (T.FrictionZone(10, 100, 0.5), T.FrictionZone(50, 150, 0.6)))
    with pytest.raises(ValueError, match="overlap"):
        T.fmu_parameters(track, overlapping)
    with pytest.raises(ValueError, match="at most 24"):
        T.ZoneTable(1.0, tuple(T.FrictionZone(10.0 * i, 10.0 * i + 5, 0.5) for i in range(25)))
    with pytest.raises(ValueError, match="must be sorted"):
        T.ZoneTable(1.0, (T.FrictionZone(50, 100, 0.5), T.FrictionZone(10, 20, 0.6)))


@pytest.mark.parametrize("direction", [1, -1])
def test_gate_timer_measures_laps_and_corners(track, direction):
    v, dt = 10.0, 0.01
    timer = T.GateTimer(track, direction)
    s0 = 5.0
    for k in range(int(2.5 * track.length / v / dt)):
        timer.update(k * dt, (s0 + direction * v * k * dt) % track.length)
    # the first crossing of the start line starts the clock (at 101 s forwards, 0.5 s backwards)
    assert len(timer.laps) == (1 if direction == 1 else 2)
    assert timer.laps == pytest.approx([track.length / v] * len(timer.laps), abs=1e-6)
    for c in track.corners:
        assert timer.corner_times[c.number][0] == pytest.approx((c.s_end - c.s_start) / v, abs=1e-6)


def test_plot_writes_an_image(track, tmp_path):
    path = tmp_path / "track.png"
    s = np.linspace(0, track.length, 500)
    x, y, _, _ = track.pose_at(s)
    T.plot_track(track, T.preset_zones("evaluation", track), path, trajectories=[(x, y, "centreline")])
    assert path.stat().st_size > 20_000
