"""The reference driver on the Vehicle FMU.

Protects: a lap at 30 km/h on mu = 1.0 without leaving the track (M < 1 throughout), the FMU's
own projection (s_track, d_track) agreeing with the Python track, a clockwise lap through the
paper's evaluation friction set, and determinism of the noisy data-generation mode."""
from __future__ import annotations

import numpy as np
import pytest

from plant_models import ensure_fmu
from plant_models import track as T
from plant_models.driver import DriverConfig, drive


@pytest.fixture(scope="module")
def track():
    return T.build_race_track()


@pytest.fixture(scope="module")
def lap_30(track):
    return drive(ensure_fmu("Vehicle"), track, T.preset_zones("uniform:1.0", track),
                 DriverConfig(v_ref=30 / 3.6), duration=140.0)


def test_lap_at_30_kmh_on_dry_road_stays_on_track(lap_30, track):
    assert len(lap_30["lap_times"]) == 1
    assert lap_30["lap_times"][0] == pytest.approx(track.length / (30 / 3.6), rel=0.02)
    assert lap_30["M"].max() < 1.0
    assert lap_30["M"].max() < 0.3  # and well inside it
    assert np.abs(lap_30["vx"] - 30 / 3.6).max() < 0.5
    assert sorted(lap_30["corner_times"]) == [1, 2, 3, 4, 5, 6]


def test_fmu_projection_agrees_with_python_track(lap_30, track):
    s, d = track.project(lap_30["x"], lap_30["y"])
    ds = (lap_30["s_track"] - s + track.length / 2) % track.length - track.length / 2
    assert np.abs(ds).max() < 1e-6
    assert np.abs(lap_30["d_track"] - d).max() < 1e-6
    # cost from the rasterised map agrees with the exact cost to within a cell
    cmap = T.build_cost_map(track)
    m_map = cmap.value(lap_30["x"], lap_30["y"])
    assert np.abs(m_map - lap_30["M"]).max() < 0.5 / cmap.pixels_per_meter / track.half_width * 1.5


def test_clockwise_lap_through_the_evaluation_friction_set(track):
    zones = T.preset_zones("evaluation", track)
    res = drive(ensure_fmu("Vehicle"), track, zones, DriverConfig(v_ref=40 / 3.6, direction=-1), duration=150.0)
    assert len(res["lap_times"]) == 1
    assert res["M"].max() < 1.0
    corner2 = track.corner(2)
    in_c2 = (res["s_track"] > corner2.s_start) & (res["s_track"] < corner2.s_end)
    assert np.all(res["mu_lf"][in_c2] == pytest.approx(0.60))
    # the profile slows to sqrt(0.75 mu g R) = 9.4 m/s for mu = 0.60 (from 11.1 m/s)
    assert res["vx"][in_c2].max() < 40 / 3.6 - 0.8


def test_noisy_driver_is_deterministic_per_seed(track):
    zones = T.preset_zones("validation", track)
    cfg = DriverConfig(v_ref=25 / 3.6, steer_noise=0.002, weave_amplitude=1.5)
    runs = [drive(ensure_fmu("Vehicle"), track, zones, cfg, duration=10.0, laps=None,
                  rng=np.random.default_rng(seed)) for seed in (5, 5, 6)]
    assert np.array_equal(runs[0]["steer_cmd"], runs[1]["steer_cmd"])
    assert np.array_equal(runs[0]["y"], runs[1]["y"])
    assert not np.array_equal(runs[0]["steer_cmd"], runs[2]["steer_cmd"])


def test_driver_config_is_checked(track):
    with pytest.raises(ValueError, match="direction"):
        DriverConfig(direction=0)
    with pytest.raises(ValueError, match="steer_noise needs an rng"):
        from plant_models.driver import ReferenceDriver
        ReferenceDriver(track, T.ZoneTable(1.0), DriverConfig(steer_noise=0.01))


def test_fmi2_and_fmi3_builds_drive_identically(track):
    zones = T.preset_zones("evaluation", track)
    runs = [drive(ensure_fmu("Vehicle", v), track, zones, DriverConfig(), duration=20.0, laps=None, fmi_version=v)
            for v in (3, 2)]
    for key in ("x", "y", "vx", "mu_lf", "steer_cmd"):
        assert np.array_equal(runs[0][key], runs[1][key]), key
    assert runs[0]["mu_lf"].min() == pytest.approx(0.75)  # drove through corners #6 and #5
