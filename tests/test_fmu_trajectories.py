"""With zero wind the pendulum and cart-pole FMUs follow Gymnasium's ODEs in continuous time.

The FMUs run under fmpy at 10 ms communication steps for 5 s; the reference integrates the
Gymnasium equations (written out in plant_models.pendulum/cartpole.gymnasium_derivatives) with
scipy's solve_ivp (DOP853, tight tolerances) over the same 10 ms intervals, the input held over
each interval exactly as the master holds it. Agreement to 1e-6 on every state.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_models import cartpole, pendulum
from plant_models.fmu_sim import FmuRunner

H = 0.01
N_STEPS = 500  # 5 s
TOL = 1e-6


def reference(rhs: Callable[[np.ndarray, float], np.ndarray], x0: list[float],
              inputs: Callable[[int], float]) -> np.ndarray:
    x = np.array(x0, dtype=float)
    out = [x.copy()]
    for k in range(N_STEPS):
        u = inputs(k)
        sol = solve_ivp(lambda t, s: rhs(s, u), (k * H, (k + 1) * H), x, method="DOP853",
                        rtol=1e-12, atol=1e-13)
        x = sol.y[:, -1]
        out.append(x.copy())
    return np.array(out)


PENDULUM_INPUTS = {
    "constant": lambda k: 1.3,
    # beyond max_torque = 2 at times: the saturation is part of the ODE
    "time_varying": lambda k: 2.6 * math.sin(0.9 * k * H) + 0.4 * math.cos(7.0 * k * H),
}
CARTPOLE_INPUTS = {
    "constant": lambda k: 0.8,
    "time_varying": lambda k: 12.0 * math.sin(1.3 * k * H) * math.cos(0.4 * k * H),
}


@pytest.mark.parametrize("kind", sorted(PENDULUM_INPUTS))
def test_pendulum_matches_gymnasium_ode(kind: str) -> None:
    p = pendulum.defaults()
    inputs = PENDULUM_INPUTS[kind]
    x0 = [2.5, -0.7]
    with FmuRunner("Pendulum", 3) as fmu:
        fmu.initialize({"theta0": x0[0], "theta_dot0": x0[1]})
        got = fmu.simulate(N_STEPS, H, ["theta", "theta_dot"], lambda k, t: {"u": inputs(k), "wind_speed": 0.0})
        assert fmu.errors() == []
    want = reference(lambda s, u: pendulum.gymnasium_derivatives(s, u, p), x0, inputs)
    assert np.abs(got - want).max() < TOL
    assert np.ptp(got[:, 0]) > 1.0  # it really swings


@pytest.mark.parametrize("kind", sorted(CARTPOLE_INPUTS))
def test_cartpole_matches_gymnasium_ode(kind: str) -> None:
    p = cartpole.defaults()
    inputs = CARTPOLE_INPUTS[kind]
    x0 = [0.1, -0.2, 0.3, 0.5]
    with FmuRunner("Cartpole", 3) as fmu:
        fmu.initialize(dict(zip(("x0", "x_dot0", "theta0", "theta_dot0"), x0)))
        got = fmu.simulate(N_STEPS, H, list(cartpole.STATE), lambda k, t: {"force": inputs(k)})
        assert fmu.errors() == []
    want = reference(lambda s, u: cartpole.gymnasium_derivatives(s, u, p), x0, inputs)
    assert np.abs(got - want).max() < TOL
    assert np.ptp(got[:, 2]) > 1.0  # the pole falls and swings


def test_pendulum_with_wind_and_damping_follows_documented_model() -> None:
    """Non-zero wind, damping and custom geometry: the FMU integrates the model written down in
    docs/plant_models.md (plant_models.pendulum.derivatives)."""
    params = {"m": 0.8, "l": 1.3, "damping": 0.05, "pole_diameter": 0.08, "theta0": 0.4, "theta_dot0": 1.0}
    p = pendulum.defaults() | params
    wind = lambda k: 6.0 + 4.0 * math.sin(0.5 * k * H)  # noqa: E731
    u = lambda k: 0.5 * math.sin(2.0 * k * H)  # noqa: E731
    with FmuRunner("Pendulum", 3) as fmu:
        fmu.initialize(params)
        got = fmu.simulate(N_STEPS, H, ["theta", "theta_dot"], lambda k, t: {"u": u(k), "wind_speed": wind(k)})
    want = reference(lambda s, k: pendulum.derivatives(s, u(k), wind(k), p), [0.4, 1.0], lambda k: k)
    assert np.abs(got - want).max() < TOL
    calm = reference(lambda s, k: pendulum.derivatives(s, u(k), 0.0, p), [0.4, 1.0], lambda k: k)
    assert np.abs(got - calm).max() > 0.1  # the wind matters


@pytest.mark.parametrize("still_air_drag", [False, True])
def test_cartpole_with_wind_and_cart_drag_follows_documented_model(still_air_drag: bool) -> None:
    params = {"cart_drag_area": 0.1, "pole_diameter": 0.03, "theta0": -0.2, "still_air_drag": still_air_drag}
    p = cartpole.defaults() | params
    wind = lambda k: -8.0 + 3.0 * math.cos(0.8 * k * H)  # noqa: E731
    force = lambda k: 3.0 * math.sin(1.5 * k * H)  # noqa: E731
    with FmuRunner("Cartpole", 3) as fmu:
        fmu.initialize(params)
        got = fmu.simulate(N_STEPS, H, list(cartpole.STATE), lambda k, t: {"force": force(k), "wind_speed": wind(k)})
    want = reference(lambda s, k: cartpole.derivatives(s, force(k), wind(k), p), [0, 0, -0.2, 0], lambda k: k)
    assert np.abs(got - want).max() < TOL


@pytest.mark.parametrize("model", ["Pendulum", "Cartpole"])
def test_fmi2_build_equals_fmi3_build(model: str) -> None:
    """One source, two FMI versions: the same trajectory to the last bits that matter."""
    names = list(pendulum.STATE if model == "Pendulum" else cartpole.STATE)
    first_input = "u" if model == "Pendulum" else "force"
    runs = []
    for version in (3, 2):
        with FmuRunner(model, version) as fmu:
            fmu.initialize({"theta0": 0.3})
            runs.append(fmu.simulate(200, H, names, lambda k, t: {first_input: math.sin(t), "wind_speed": 3.0}))
    assert np.abs(runs[0] - runs[1]).max() < 1e-12


def test_internal_step_is_configurable() -> None:
    """internal_step sets the RK4 sub-step: 10 ms / 4 ms -> 3 sub-steps (logged with debug
    logging on); a coarse step changes the result only slightly, and the default 1 ms is within
    1e-6 of the reference where one 10 ms RK4 step is not."""
    p = pendulum.defaults()
    x0 = [2.5, 0.0]
    want = reference(lambda s, u: pendulum.gymnasium_derivatives(s, u, p), x0, lambda k: 1.0)
    errs = {}
    for step in (1e-3, 4e-3, 1e-2):
        with FmuRunner("Pendulum", 3, logging_on=True) as fmu:
            fmu.initialize({"theta0": x0[0], "internal_step": step})
            got = fmu.simulate(N_STEPS, H, ["theta", "theta_dot"], lambda k, t: {"u": 1.0})
            subs = {m.split(" in ")[1] for _s, _c, m in fmu.messages if "RK4 sub-steps" in m}
        errs[step] = np.abs(got - want).max()
        assert subs == {f"{math.ceil(H / step - 1e-9)} RK4 sub-steps"}
    assert errs[1e-3] < TOL
    assert errs[1e-3] < errs[4e-3] < errs[1e-2]
    assert errs[1e-2] > 100 * errs[1e-3]  # RK4 error ~ step^4: the sub-step is really used


def test_fmu_state_restore_replays_identically() -> None:
    """getFMUState / setFMUState (and the serialized form) restore everything: replaying the
    same inputs from a snapshot reproduces the trajectory bit for bit."""
    with FmuRunner("Cartpole", 3) as fmu:
        fmu.initialize({"theta0": 0.2})
        fmu.simulate(50, H, ["x"], lambda k, t: {"force": 1.0})
        state = fmu.fmu.getFMUState()
        blob = fmu.fmu.serializeFMUState(state)
        first = fmu.simulate(50, H, list(cartpole.STATE), lambda k, t: {"force": -2.0}, start_time=50 * H)
        fmu.fmu.setFMUState(state)
        second = fmu.simulate(50, H, list(cartpole.STATE), lambda k, t: {"force": -2.0}, start_time=50 * H)
        restored = fmu.fmu.deserializeFMUState(blob)
        fmu.fmu.setFMUState(restored)
        third = fmu.simulate(50, H, list(cartpole.STATE), lambda k, t: {"force": -2.0}, start_time=50 * H)
        fmu.fmu.freeFMUState(state)
        fmu.fmu.freeFMUState(restored)
    assert np.array_equal(first, second) and np.array_equal(first, third)
