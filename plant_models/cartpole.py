"""Cart-pole plant: its FMU, variables and defaults (from fmu_src/cartpole/model.toml), and the
reference equations the tests hold the FMU to (Gymnasium CartPole in continuous time, plus the
crosswind generalized forces in closed form). Model write-up: docs/plant_models.md.

Conventions: x positive to the right; theta = 0 upright, positive with the tip toward +x
(Gymnasium); wind_speed > 0 blows toward +x.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np

from plant_models import fmu_build
from plant_models.pendulum import drag_moments

MODEL = "Cartpole"
STATE = ("x", "x_dot", "theta", "theta_dot")
ACTION = ("force",)
INPUTS = fmu_build.variable_names(MODEL, "input")        # ("force", "wind_speed")
OUTPUTS = fmu_build.variable_names(MODEL, "output")      # x, x_dot, theta, theta_dot, wind_force, wind_torque, force_applied
PARAMETERS = fmu_build.variable_names(MODEL, "parameter")


def fmu(fmi_version: int = 3) -> Path:
    """The cart-pole FMU (built on demand)."""
    return fmu_build.ensure_fmu(MODEL, fmi_version)


def defaults() -> dict[str, object]:
    """Start values of all parameters and inputs (m_cart, m_pole, half_length, g, max_force,
    air_density, drag_coefficient, pole_diameter, cart_drag_area, still_air_drag, x0, x_dot0,
    theta0, theta_dot0, internal_step, force, wind_speed)."""
    return fmu_build.start_values(MODEL)


def _aero_raw(wind: float, x_dot: float, theta: float, theta_dot: float,
              p: Mapping[str, object]) -> tuple[float, float]:
    rho = float(p["air_density"])
    q = 0.5 * rho * float(p["drag_coefficient"]) * float(p["pole_diameter"])
    rel = wind - x_dot
    m0, m1 = drag_moments(rel * math.cos(theta), theta_dot, 2.0 * float(p["half_length"]))
    qx = math.cos(theta) * q * m0 + 0.5 * rho * float(p["cart_drag_area"]) * abs(rel) * rel
    return qx, q * m1


def wind_forces(x_dot: float, theta: float, theta_dot: float, wind_speed: float,
                p: Mapping[str, object]) -> tuple[float, float]:
    """(Qx, Qtheta): aerodynamic generalized forces on x (N) and theta (N m, about the pivot).

    Pole: v_rel(s) = (W - x_dot) cos(theta) - s theta_dot normal to the pole at distance s from
    the pivot; dF = 0.5 rho Cd d |v_rel| v_rel ds; Qx = cos(theta) integral dF,
    Qtheta = integral s dF. Cart: 0.5 rho (Cd A) |W - x_dot| (W - x_dot). Without still_air_drag
    the zero-wind values are subtracted (wind effect only).
    """
    qx, qt = _aero_raw(wind_speed, x_dot, theta, theta_dot, p)
    if not p["still_air_drag"]:
        sx, st = _aero_raw(0.0, x_dot, theta, theta_dot, p)
        qx, qt = qx - sx, qt - st
    return qx, qt


def derivatives(state: np.ndarray, force: float, wind_speed: float, p: Mapping[str, object]) -> np.ndarray:
    """d/dt [x, x_dot, theta, theta_dot] of the FMU's model: Gymnasium's ODE with wind forces."""
    _x, x_dot, theta, theta_dot = (float(s) for s in state)
    mc, mp, l, g = float(p["m_cart"]), float(p["m_pole"]), float(p["half_length"]), float(p["g"])
    f = min(max(force, -float(p["max_force"])), float(p["max_force"]))
    qx, qt = wind_forces(x_dot, theta, theta_dot, wind_speed, p)
    total = mc + mp
    s, c = math.sin(theta), math.cos(theta)
    temp = (f + qx + mp * l * theta_dot**2 * s) / total
    th_acc = (g * s - c * temp + qt / (mp * l)) / (l * (4.0 / 3.0 - mp * c * c / total))
    return np.array([x_dot, temp - mp * l * th_acc * c / total, theta_dot, th_acc])


def gymnasium_derivatives(state: np.ndarray, force: float, p: Mapping[str, object]) -> np.ndarray:
    """Gymnasium CartPole's equations in continuous time with a continuous force clipped to
    +-max_force (Gymnasium itself applies +-force_mag, 10 N, and steps with Euler at tau = 0.02)."""
    _x, x_dot, theta, theta_dot = state
    mc, mp, length, g = float(p["m_cart"]), float(p["m_pole"]), float(p["half_length"]), float(p["g"])
    f = float(np.clip(force, -float(p["max_force"]), float(p["max_force"])))
    total_mass = mc + mp
    polemass_length = mp * length
    costheta, sintheta = np.cos(theta), np.sin(theta)
    temp = (f + polemass_length * theta_dot**2 * sintheta) / total_mass
    thetaacc = (g * sintheta - costheta * temp) / (
        length * (4.0 / 3.0 - mp * costheta**2 / total_mass))
    xacc = temp - polemass_length * thetaacc * costheta / total_mass
    return np.array([x_dot, xacc, theta_dot, thetaacc])


# -- the plant's description (plant_models.registry) ---------------------------------------------
from plant_models.registry import PlantSpec, SceneSpec  # noqa: E402  (after the FMU facts it names)

PLANT = PlantSpec(
    name="cartpole", fmu_model=MODEL, states=STATE, actions=ACTION, model_states=STATE, model_actions=ACTION,
    angle_states=(2,), action_bounds=((-10.0, 10.0),),
    targets={"swing_up": (0.0, 0.0, 0.0, 0.0), "swing_down": (0.0, 0.0, math.pi, 0.0)},
    cost_weights=(50.0, 10.0, 10.0, 1.0),  # the paper's 50 x^2 + 10 x_dot^2 + 10 th^2 + th_dot^2
    paper_Q=(1.0, 1.0, 10.0, 10.0), paper_R=(0.001,),
    # the official SMPPI cart-pole example's values (force +-10 N, control +-1, Sigma 5, lambda 10) at
    # the paper's horizon of 15 steps, the rest SMPPIConfig's defaults (W = 0.03, gamma = 0.1, dt_a = 1);
    # swings the analytic cart-pole up in about 4.7 s at dt = 0.1 s
    smppi=dict(action_min=(-10.0,), action_max=(10.0,), control_min=(-1.0,), control_max=(1.0,),
               noise_sigma=(5.0,), temperature=10.0),
    running_cost="toast_controller.costs:cartpole_cost",
    model_spec="toast_controller.dynamics.neural:cartpole_spec",
    training_task="toast_controller.training:cartpole_task",
    default_signals={
        "plant.x": "CartpoleCart.x", "plant.x_dot": "CartpoleCart.x_dot",
        "plant.theta": "CartpolePole.theta", "plant.theta_dot": "CartpolePole.theta_dot",
        "controller.x": "CartpoleCart.x", "controller.x_dot": "CartpoleCart.x_dot",
        "controller.theta": "CartpolePole.theta", "controller.theta_dot": "CartpolePole.theta_dot",
        "controller.force": "CartpoleCmd.force", "plant.force": "CartpoleCmd.force",
    },
    default_tolerance={"x": 1.0, "x_dot": 2.0, "theta": 0.3, "theta_dot": 2.0},
    scene=SceneSpec("pole", angle_state="theta", cart_state="x", pole_length=1.0),
)
