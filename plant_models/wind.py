"""Crosswind profiles that drive the plants' `wind_speed` input (m/s, positive along +x).

The paper applies "random" winds to the first half of its tests and "sinusoidal" winds to the
second; it gives no formulas, so these are ours (docs/engine.md):
- constant: `mean`;
- sinusoidal: `mean + amplitude * sin(2 pi frequency t + phase)`;
- random: a seeded band-limited process, `mean` plus a sum of `components` sinusoids with
  frequencies drawn uniformly in [f_low, f_high] Hz and uniform random phases, scaled to the
  standard deviation `std` (so its spectrum is zero outside the band, and it can be evaluated at
  any time without state);
- dryden: MIL-F-8785C (Dryden) turbulence from JSBSim's atmosphere model: a trimmed JSBSim
  aircraft (c172x, 2000 ft, 100 kt, heading north) flies through the turbulence field and its
  east wind component, times `scale`, plus `mean`, is the crosswind. `windspeed_20ft` (m/s) and
  `severity` (1..7, JSBSim's probability-of-exceedance table) set the intensity; JSBSim's random
  seed is the profile's seed.
Every profile is a pure function of its parameters and seed: same seed, same wind.
"""
from __future__ import annotations

import contextlib
import math
import os
import sys
from dataclasses import dataclass

import numpy as np

FT = 0.3048
PROFILES = ("none", "constant", "sinusoidal", "random", "dryden")


@dataclass(frozen=True)
class WindConfig:
    profile: str = "none"
    mean: float = 0.0
    amplitude: float = 0.0  # sinusoidal, m/s
    frequency: float = 0.2  # sinusoidal, Hz
    phase: float = 0.0  # sinusoidal, rad
    std: float = 0.0  # random, m/s
    band: tuple[float, float] = (0.05, 1.0)  # random, Hz
    components: int = 32  # random
    windspeed_20ft: float = 7.5  # dryden, m/s
    severity: int = 3  # dryden
    scale: float = 1.0  # dryden


class WindProfile:
    """A crosswind time series: `speed(t)` in m/s."""

    def __init__(self, config: WindConfig, seed: int, duration: float, dt: float = 0.01):
        if config.profile not in PROFILES:
            raise ValueError(f"unknown wind profile {config.profile!r} (expected one of {', '.join(PROFILES)})")
        self.config = config
        self.seed = seed
        self.dt = dt
        self._series: np.ndarray | None = None
        self._grid: list[float] | None = None  # random: the series as Python floats (speed's step-grid lookup)
        c = config
        if c.profile == "random":
            lo, hi = c.band
            if not 0 <= lo < hi:
                raise ValueError(f"random wind band must satisfy 0 <= low < high, got {c.band}")
            if c.components < 1:
                raise ValueError(f"random wind needs at least one component, got {c.components}")
            rng = np.random.default_rng(seed)
            self._freq = rng.uniform(lo, hi, c.components)
            self._phase = rng.uniform(0.0, 2 * math.pi, c.components)
            self._amp = c.std * math.sqrt(2.0 / c.components)  # each sinusoid has variance amp^2 / 2
            steps = int(math.ceil(duration / dt)) + 2
            self._series = np.empty(steps)
            rows = max(1, (1 << 21) // c.components)  # vectorised on the step grid, in blocks of <= 16 MiB
            for a in range(0, steps, rows):
                t = np.arange(a, min(steps, a + rows))[:, None] * dt
                self._series[a:a + rows] = c.mean + self._amp * np.sin(
                    2 * math.pi * self._freq[None, :] * t + self._phase[None, :]).sum(axis=1)
            self._grid = self._series.tolist()  # the same floats as float(series[r]), without numpy per call
        elif c.profile == "dryden":
            self._series = dryden_series(seed, int(math.ceil(duration / dt)) + 2, dt, c.windspeed_20ft, c.severity)
            self._series = c.mean + c.scale * self._series

    def speed(self, t: float) -> float:
        grid = self._grid
        if grid is not None:  # random, first: the engine asks on the step grid every step
            k = t / self.dt
            r = round(k)  # an int
            if abs(k - r) < 1e-9 and 0 <= r < len(grid):
                return grid[r]
        c = self.config
        p = c.profile
        if p == "none":
            return 0.0
        if p == "constant":
            return c.mean
        if p == "sinusoidal":
            return c.mean + c.amplitude * math.sin(2 * math.pi * c.frequency * t + c.phase)
        series = self._series
        if p == "random":
            k = t / self.dt
            r = round(k)  # an int
            if abs(k - r) < 1e-9 and 0 <= r < len(series):
                return float(series[r])
            return c.mean + self._amp * float(np.sin(2 * math.pi * self._freq * t + self._phase).sum())
        assert series is not None
        k = min(int(round(t / self.dt)), len(series) - 1)
        return float(series[k])

    def sample(self, times: np.ndarray) -> np.ndarray:
        return np.array([self.speed(float(t)) for t in times])


@contextlib.contextmanager
def _quiet_stdout():
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def dryden_series(seed: int, steps: int, dt: float, windspeed_20ft: float, severity: int) -> np.ndarray:
    """East wind (m/s) seen by a trimmed JSBSim aircraft in Milspec/Dryden turbulence, every dt."""
    import jsbsim

    if not 1 <= severity <= 7:
        raise ValueError(f"dryden severity must be 1..7, got {severity}")
    with _quiet_stdout():  # JSBSim's C++ start-up banner would garble a progress bar
        fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir())
        fdm.set_debug_level(0)
    fdm["simulation/randomseed"] = int(seed) % (2**31)
    if not fdm.load_model("c172x"):
        raise RuntimeError("JSBSim could not load its c172x model")
    fdm.set_dt(dt)
    fdm["ic/h-agl-ft"] = 2000.0
    fdm["ic/vc-kts"] = 100.0
    fdm["ic/psi-true-deg"] = 0.0
    fdm.run_ic()
    fdm["propulsion/set-running"] = -1
    fdm["fcs/throttle-cmd-norm"] = 0.8
    fdm["fcs/mixture-cmd-norm"] = 0.9
    fdm["simulation/do_simple_trim"] = 1
    fdm["atmosphere/turb-type"] = 3
    fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = windspeed_20ft / FT
    fdm["atmosphere/turbulence/milspec/severity"] = severity
    out = np.empty(steps)
    for k in range(steps):
        out[k] = fdm["atmosphere/total-wind-east-fps"] * FT
        fdm.run()
    return out
