"""Wind profiles: seeded and reproducible, the random one band-limited with the requested spread,
the sinusoid exact, the Dryden option driven by JSBSim's turbulence model."""
from __future__ import annotations

import math

import numpy as np
import pytest

from plant_models.wind import WindConfig, WindProfile


def test_random_wind_is_seeded_band_limited_with_the_requested_std():
    cfg = WindConfig(profile="random", mean=1.0, std=3.0, band=(0.05, 1.0), components=32)
    a = WindProfile(cfg, seed=5, duration=400.0)
    b = WindProfile(cfg, seed=5, duration=400.0)
    c = WindProfile(cfg, seed=6, duration=400.0)
    t = np.arange(40000) * 0.01
    wa = a.sample(t)
    assert np.array_equal(wa, b.sample(t)) and not np.array_equal(wa, c.sample(t))
    assert wa.mean() == pytest.approx(1.0, abs=0.3)
    assert wa.std() == pytest.approx(3.0, rel=0.15)
    spectrum = np.abs(np.fft.rfft(wa - wa.mean())) ** 2
    freqs = np.fft.rfftfreq(len(wa), 0.01)
    inside = spectrum[(freqs >= 0.04) & (freqs <= 1.01)].sum()
    assert inside / spectrum.sum() > 0.97  # power inside the band
    # off-grid times evaluate the same process
    assert a.speed(0.005) == pytest.approx(1.0 + a._amp * np.sin(2 * math.pi * a._freq * 0.005 + a._phase).sum())


def test_sinusoidal_wind_is_exact():
    w = WindProfile(WindConfig(profile="sinusoidal", mean=0.5, amplitude=4.0, frequency=0.2, phase=0.3), 0, 10.0)
    for t in (0.0, 1.23, 7.5):
        assert w.speed(t) == pytest.approx(0.5 + 4.0 * math.sin(2 * math.pi * 0.2 * t + 0.3))


def test_dryden_turbulence_from_jsbsim_is_seeded_and_turbulent():
    cfg = WindConfig(profile="dryden", windspeed_20ft=10.0, severity=4)
    a = WindProfile(cfg, seed=3, duration=20.0).sample(np.arange(2000) * 0.01)
    b = WindProfile(cfg, seed=3, duration=20.0).sample(np.arange(2000) * 0.01)
    c = WindProfile(cfg, seed=4, duration=20.0).sample(np.arange(2000) * 0.01)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert 0.2 < a.std() < 10.0  # turbulence of a few m/s
    assert np.abs(np.diff(a)).max() < 2.0  # a continuous process at 10 ms, no jumps


def test_bad_wind_parameters_are_named():
    with pytest.raises(ValueError, match="unknown wind profile 'gale'"):
        WindProfile(WindConfig(profile="gale"), 0, 1.0)
    with pytest.raises(ValueError, match="band"):
        WindProfile(WindConfig(profile="random", band=(2.0, 1.0)), 0, 1.0)
