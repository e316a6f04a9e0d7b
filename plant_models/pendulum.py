"""Pendulum plant: its FMU, variables and defaults (from fmu_src/pendulum/model.toml), and the
reference equations the tests hold the FMU to (Gymnasium Pendulum-v1 in continuous time, plus the
crosswind drag torque in closed form). Model write-up: docs/plant_models.md.

Conventions: theta = 0 upright, counter-clockwise positive; wind_speed > 0 blows toward +x.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np

from plant_models import fmu_build

MODEL = "Pendulum"
STATE = ("theta", "theta_dot")
ACTION = ("u",)
INPUTS = fmu_build.variable_names(MODEL, "input")        # ("u", "wind_speed")
OUTPUTS = fmu_build.variable_names(MODEL, "output")      # ("theta", "theta_dot", "wind_torque", "u_applied")
PARAMETERS = fmu_build.variable_names(MODEL, "parameter")


def fmu(fmi_version: int = 3) -> Path:
    """The pendulum FMU (built on demand)."""
    return fmu_build.ensure_fmu(MODEL, fmi_version)


def defaults() -> dict[str, object]:
    """Start values of all parameters and inputs (m, l, g, max_torque, damping, air_density,
    drag_coefficient, pole_diameter, still_air_drag, theta0, theta_dot0, internal_step, u, wind_speed)."""
    return fmu_build.start_values(MODEL)


def drag_moments(a: float, b: float, length: float) -> tuple[float, float]:
    """(integral_0^L f(a - b s) ds, integral_0^L s f(a - b s) ds) with f(v) = |v| v, in closed form.

    Where v = a - b s keeps its sign on [0, L] (|b L| <= |a|), f is one quadratic and its Taylor
    series in s is exact; otherwise substitute v = a - b s (b != 0) and use the antiderivatives
    of |v| v (|v|^3 / 3) and of |v| v^2 (|v| v^3 / 4).
    """
    L = length
    if abs(b * L) <= abs(a):
        sa = math.copysign(1.0, a) if a != 0 else 0.0
        m0 = a * abs(a) * L - abs(a) * b * L**2 + sa * b * b * L**3 / 3.0
        m1 = a * abs(a) * L**2 / 2.0 - 2.0 * abs(a) * b * L**3 / 3.0 + sa * b * b * L**4 / 4.0
        return m0, m1
    e = a - b * L

    def h(v: float) -> float:  # antiderivative of (a - v) |v| v
        return a * abs(v) ** 3 / 3.0 - abs(v) * v**3 / 4.0

    m0 = (abs(a) ** 3 - abs(e) ** 3) / (3.0 * b)
    m1 = (h(a) - h(e)) / (b * b)
    return m0, m1


def wind_torque(theta: float, theta_dot: float, wind_speed: float, p: Mapping[str, object]) -> float:
    """Aerodynamic torque about the pivot (counter-clockwise positive).

    dF = 0.5 rho Cd d |v_rel| v_rel per unit length, v_rel(r) = -W cos(theta) - r theta_dot (the
    wind's normal component minus the rod point's normal speed), torque = integral of r dF over
    the rod. Without still_air_drag the zero-wind drag is subtracted (wind effect only).
    """
    q = 0.5 * float(p["air_density"]) * float(p["drag_coefficient"]) * float(p["pole_diameter"])
    L = float(p["l"])
    tau = q * drag_moments(-wind_speed * math.cos(theta), theta_dot, L)[1]
    if not p["still_air_drag"]:
        tau -= q * drag_moments(0.0, theta_dot, L)[1]
    return tau


def derivatives(state: np.ndarray, u: float, wind_speed: float, p: Mapping[str, object]) -> np.ndarray:
    """d/dt [theta, theta_dot] of the FMU's model: Gymnasium's ODE plus damping and wind torque."""
    theta, theta_dot = float(state[0]), float(state[1])
    m, L, g = float(p["m"]), float(p["l"]), float(p["g"])
    u_sat = min(max(u, -float(p["max_torque"])), float(p["max_torque"]))
    torque = u_sat - float(p["damping"]) * theta_dot + wind_torque(theta, theta_dot, wind_speed, p)
    return np.array([theta_dot, 3.0 * g / (2.0 * L) * math.sin(theta) + 3.0 / (m * L * L) * torque])


def gymnasium_derivatives(state: np.ndarray, u: float, p: Mapping[str, object]) -> np.ndarray:
    """Gymnasium Pendulum-v1 in continuous time (no wind, no damping, no speed clip):
    theta_ddot = 3 g / (2 l) sin(theta) + 3 / (m l^2) clip(u, -max_torque, max_torque)."""
    m, L, g = float(p["m"]), float(p["l"]), float(p["g"])
    u = float(np.clip(u, -float(p["max_torque"]), float(p["max_torque"])))
    return np.array([state[1], 3.0 * g / (2.0 * L) * np.sin(state[0]) + 3.0 / (m * L**2) * u])


# -- the plant's description (plant_models.registry) ---------------------------------------------
from plant_models.registry import PlantSpec, SceneSpec  # noqa: E402  (after the FMU facts it names)

PLANT = PlantSpec(
    name="pendulum", fmu_model=MODEL, states=STATE, actions=ACTION, model_states=STATE, model_actions=ACTION,
    angle_states=(0,), action_bounds=((-2.0, 2.0),),
    targets={"swing_up": (0.0, 0.0), "swing_down": (math.pi, 0.0)},
    cost_weights=(1.0, 0.1),  # the paper's state cost th^2 + 0.1 th_dot^2 (Sec. III-A)
    paper_Q=(1.0, 0.1), paper_R=(0.001,),
    smppi={},  # SMPPIConfig's own defaults are the pendulum's (the SMPPI example's values)
    running_cost="toast_controller.costs:pendulum_cost",
    model_spec="toast_controller.dynamics.neural:pendulum_spec",
    training_task="toast_controller.training:pendulum_task",
    default_signals={
        "plant.theta": "PendulumState.theta", "plant.theta_dot": "PendulumState.theta_dot",
        "controller.theta": "PendulumState.theta", "controller.theta_dot": "PendulumState.theta_dot",
        "controller.u": "PendulumCmd.u", "plant.u": "PendulumCmd.u",
    },
    default_tolerance={"theta": 0.3, "theta_dot": 1.5},
    scene=SceneSpec("pole", angle_state="theta", pole_length=1.0),
)
