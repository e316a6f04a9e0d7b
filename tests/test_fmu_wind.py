"""Crosswind drag as the FMUs compute it, against integrals worked out here independently.

A pole at rest in a steady wind: the normal air speed along the pole is the same everywhere,
v = W cos(theta) (with the sign of the model's normal direction), so the drag integral has a
closed form (force q v|v| L, torque about the pivot q v|v| L^2/2). A moving pole: the integral of
q |v_rel| v_rel r dr is computed with scipy.integrate.quad. q = 0.5 rho Cd d.
"""
from __future__ import annotations

import math

import pytest
from scipy.integrate import quad

from plant_models import cartpole, pendulum
from plant_models.fmu_sim import FmuRunner


def _q(p: dict) -> float:
    return 0.5 * p["air_density"] * p["drag_coefficient"] * p["pole_diameter"]


def _initial_outputs(model: str, params: dict, inputs: dict, names: list[str], version: int = 3) -> list[float]:
    with FmuRunner(model, version) as fmu:
        fmu.initialize(params | inputs)
        return fmu.get(names)


@pytest.mark.parametrize("theta", [0.0, 0.6, -1.1, 2.5, math.pi])
@pytest.mark.parametrize("wind", [4.0, -7.5])
def test_pendulum_at_rest_gets_closed_form_torque(theta: float, wind: float) -> None:
    params = {"l": 1.2, "pole_diameter": 0.04, "air_density": 1.1, "drag_coefficient": 1.1, "theta0": theta}
    p = pendulum.defaults() | params
    # rod point r: position r(-sin th, cos th); the wind (W, 0) pushes it along the normal
    # (-cos th, -sin th) with speed -W cos th; torque (counter-clockwise) = q v|v| l^2 / 2
    v = -wind * math.cos(theta)
    expected = _q(p) * v * abs(v) * p["l"] ** 2 / 2.0
    (torque,) = _initial_outputs("Pendulum", params, {"wind_speed": wind}, ["wind_torque"])
    assert torque == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_pendulum_wind_sign() -> None:
    """Upright rod, wind blowing toward +x: it pushes the tip toward +x, which is clockwise,
    i.e. negative theta; the next step shows theta decreasing."""
    with FmuRunner("Pendulum") as fmu:
        fmu.initialize({"wind_speed": 5.0, "theta0": 0.0})
        (torque,) = fmu.get(["wind_torque"])
        fmu.step(0.0, 0.01)
        (theta,) = fmu.get(["theta"])
    assert torque < 0 and theta < 0


@pytest.mark.parametrize("still_air_drag", [False, True])
@pytest.mark.parametrize("theta,theta_dot,wind", [(0.3, 2.0, 6.0), (-2.0, -5.0, 3.0), (1.0, 9.0, -2.0), (0.0, 0.7, 0.0)])
def test_pendulum_moving_rod_torque_matches_quadrature(theta, theta_dot, wind, still_air_drag) -> None:
    params = {"theta0": theta, "theta_dot0": theta_dot, "still_air_drag": still_air_drag}
    p = pendulum.defaults() | params
    q, L = _q(p), p["l"]

    def dtorque(r: float, w: float) -> float:
        v_rel = -w * math.cos(theta) - r * theta_dot  # wind normal component minus the rod's own
        return r * q * abs(v_rel) * v_rel

    def integral(w: float) -> float:
        return quad(dtorque, 0.0, L, args=(w,), epsabs=1e-14, epsrel=1e-13, limit=200)[0]

    expected = integral(wind) - (0.0 if still_air_drag else integral(0.0))
    (torque,) = _initial_outputs("Pendulum", params, {"wind_speed": wind}, ["wind_torque"])
    assert torque == pytest.approx(expected, rel=1e-9, abs=1e-13)
    assert pendulum.wind_torque(theta, theta_dot, wind, p) == pytest.approx(expected, rel=1e-9, abs=1e-13)
    if wind == 0.0:
        # still air: only the rod's own drag, opposing its motion (and none in the Gymnasium mode)
        assert (torque == 0.0) if not still_air_drag else (torque * theta_dot < 0)


@pytest.mark.parametrize("theta", [0.0, 0.4, -0.9, 2.0])
@pytest.mark.parametrize("wind", [5.0, -3.0])
def test_cartpole_at_rest_gets_closed_form_forces(theta: float, wind: float) -> None:
    params = {"theta0": theta, "half_length": 0.6, "pole_diameter": 0.03, "cart_drag_area": 0.2}
    p = cartpole.defaults() | params
    L = 2.0 * p["half_length"]
    v = wind * math.cos(theta)  # normal (increasing-theta) direction is (cos th, -sin th)
    torque = _q(p) * v * abs(v) * L**2 / 2.0
    force = math.cos(theta) * _q(p) * v * abs(v) * L + 0.5 * p["air_density"] * 0.2 * wind * abs(wind)
    got = _initial_outputs("Cartpole", params, {"wind_speed": wind}, ["wind_torque", "wind_force"])
    assert got[0] == pytest.approx(torque, rel=1e-12, abs=1e-15)
    assert got[1] == pytest.approx(force, rel=1e-12, abs=1e-15)
    if abs(math.cos(theta)) > 0.1:
        assert math.copysign(1, got[0]) == math.copysign(1, wind * math.cos(theta))  # tip pushed downwind


@pytest.mark.parametrize("still_air_drag", [False, True])
@pytest.mark.parametrize("x_dot,theta,theta_dot,wind", [(1.0, 0.2, 3.0, 4.0), (-2.0, -1.0, -6.0, 1.5), (0.5, 2.8, 1.0, -6.0)])
def test_cartpole_moving_pole_forces_match_quadrature(x_dot, theta, theta_dot, wind, still_air_drag) -> None:
    params = {"x_dot0": x_dot, "theta0": theta, "theta_dot0": theta_dot, "cart_drag_area": 0.15,
              "still_air_drag": still_air_drag}
    p = cartpole.defaults() | params
    q, L = _q(p), 2.0 * p["half_length"]

    def dforce(s: float, w: float) -> float:
        v_rel = (w - x_dot) * math.cos(theta) - s * theta_dot
        return q * abs(v_rel) * v_rel

    def forces(w: float) -> tuple[float, float]:
        f = quad(dforce, 0.0, L, args=(w,), epsabs=1e-14, epsrel=1e-13, limit=200)[0]
        m = quad(lambda s: s * dforce(s, w), 0.0, L, epsabs=1e-14, epsrel=1e-13, limit=200)[0]
        cart = 0.5 * p["air_density"] * 0.15 * abs(w - x_dot) * (w - x_dot)
        return math.cos(theta) * f + cart, m

    qx, qt = forces(wind)
    if not still_air_drag:
        sx, st = forces(0.0)
        qx, qt = qx - sx, qt - st
    got = _initial_outputs("Cartpole", params, {"wind_speed": wind}, ["wind_force", "wind_torque"])
    assert got[0] == pytest.approx(qx, rel=1e-9, abs=1e-13)
    assert got[1] == pytest.approx(qt, rel=1e-9, abs=1e-13)


def test_drag_scales_with_density_coefficient_and_diameter() -> None:
    """Halving each of rho, Cd, d halves the torque; zero diameter means no wind effect."""
    base = {"wind_speed": 6.0, "theta0": 0.3}
    (t0,) = _initial_outputs("Pendulum", {}, base, ["wind_torque"])
    for key in ("air_density", "drag_coefficient", "pole_diameter"):
        (t,) = _initial_outputs("Pendulum", {key: pendulum.defaults()[key] / 2}, base, ["wind_torque"])
        assert t == pytest.approx(t0 / 2, rel=1e-12)
    (t,) = _initial_outputs("Pendulum", {"pole_diameter": 0.0}, base, ["wind_torque"])
    assert t == 0.0
