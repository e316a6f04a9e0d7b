"""What the engine knows about each plant: its FMU, controller state/action order, default CAN
wiring, task targets and state costs (the paper's, section III).

The FMU variables themselves come from the FMU's modelDescription.xml; this table only names
which of them form the controller's state vector (toast_controller's order) and action.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from toast_controller.angles import wrap_angle  # noqa: F401  (re-exported: scenarios.metrics, tests)

TASKS = ("swing_up", "swing_down", "race")


@dataclass(frozen=True)
class PlantProfile:
    name: str
    fmu_model: str  # plant_models.ensure_fmu identifier
    states: tuple[str, ...]  # controller state vector, FMU output names
    actions: tuple[str, ...]  # controller action vector, FMU input names
    angle_states: tuple[int, ...]  # indices of angles (wrapped for costs and errors)
    cost_weights: tuple[float, ...]  # diagonal state cost, per state
    default_signals: dict[str, str]  # "<unit>.<variable>" -> "<Message>.<signal>"
    action_bounds: tuple[tuple[float, float], ...]
    default_tolerance: dict[str, float]  # pass criterion: |state - target| in the final window
    scene_length: float = 1.0  # m, pole length drawn
    tasks: tuple[str, ...] = ("swing_up", "swing_down")
    wind_input: str | None = "wind_speed"  # FMU input the wind profile drives (None: no wind)
    monitor_outputs: tuple[str, ...] = ()  # further FMU outputs the engine reads (not sent on CAN)

    def target(self, task: str) -> np.ndarray:
        x = np.zeros(len(self.states))
        if task == "swing_down":
            for i in self.angle_states:
                x[i] = math.pi
        return x

    def state_error(self, x: np.ndarray, task: str) -> np.ndarray:
        """x - target with angles wrapped, for arrays of states [..., n]."""
        e = np.asarray(x, dtype=float) - self.target(task)
        for i in self.angle_states:
            e[..., i] = wrap_angle(e[..., i])
        return e

    def state_cost(self, x: np.ndarray, task: str) -> np.ndarray:
        """The paper's state cost (pendulum th^2 + 0.1 th_dot^2, cart-pole 50x^2+10xd^2+10th^2+thd^2),
        measured from the task's target posture."""
        e = self.state_error(x, task)
        return (e * e) @ np.asarray(self.cost_weights)


PROFILES: dict[str, PlantProfile] = {
    "pendulum": PlantProfile(
        name="pendulum", fmu_model="Pendulum", states=("theta", "theta_dot"), actions=("u",),
        angle_states=(0,), cost_weights=(1.0, 0.1),
        default_signals={
            "plant.theta": "PendulumState.theta", "plant.theta_dot": "PendulumState.theta_dot",
            "controller.theta": "PendulumState.theta", "controller.theta_dot": "PendulumState.theta_dot",
            "controller.u": "PendulumCmd.u", "plant.u": "PendulumCmd.u",
        },
        action_bounds=((-2.0, 2.0),),
        default_tolerance={"theta": 0.3, "theta_dot": 1.5},
    ),
    # The paper's vehicle (Sec. III-C): controller state (vx, vy, r, px, py, yaw) = these FMU outputs,
    # actions (steer, v_des) = the FMU's steer_cmd, speed_cmd. No wind input; the race bookkeeping
    # (scenarios/race.py) reads the FMU's own track projection s_track, d_track. Its state cost is
    # the cost map's M = |d| / half width (0 on the centreline, 1 at the edge), set by the engine.
    "vehicle": PlantProfile(
        name="vehicle", fmu_model="Vehicle", states=("vx", "vy", "yaw_rate", "x", "y", "yaw"),
        actions=("steer_cmd", "speed_cmd"), angle_states=(5,), cost_weights=(0.0,) * 6,
        default_signals={
            "plant.vx": "VehicleMotion.vx", "plant.vy": "VehicleMotion.vy", "plant.yaw_rate": "VehicleMotion.yaw_rate",
            "plant.x": "VehiclePosition.x", "plant.y": "VehiclePosition.y", "plant.yaw": "VehicleHeading.yaw",
            "controller.vx": "VehicleMotion.vx", "controller.vy": "VehicleMotion.vy",
            "controller.yaw_rate": "VehicleMotion.yaw_rate", "controller.x": "VehiclePosition.x",
            "controller.y": "VehiclePosition.y", "controller.yaw": "VehicleHeading.yaw",
            "controller.steer_cmd": "VehicleCmd.steer_cmd", "controller.speed_cmd": "VehicleCmd.speed_cmd",
            "plant.steer_cmd": "VehicleCmd.steer_cmd", "plant.speed_cmd": "VehicleCmd.speed_cmd",
        },
        action_bounds=((-0.53, 0.53), (0.0, 14.0)),
        default_tolerance={},
        tasks=("race",), wind_input=None, monitor_outputs=("s_track", "d_track"),
    ),
    "cartpole": PlantProfile(
        name="cartpole", fmu_model="Cartpole", states=("x", "x_dot", "theta", "theta_dot"), actions=("force",),
        angle_states=(2,), cost_weights=(50.0, 10.0, 10.0, 1.0),
        default_signals={
            "plant.x": "CartpoleCart.x", "plant.x_dot": "CartpoleCart.x_dot",
            "plant.theta": "CartpolePole.theta", "plant.theta_dot": "CartpolePole.theta_dot",
            "controller.x": "CartpoleCart.x", "controller.x_dot": "CartpoleCart.x_dot",
            "controller.theta": "CartpolePole.theta", "controller.theta_dot": "CartpolePole.theta_dot",
            "controller.force": "CartpoleCmd.force", "plant.force": "CartpoleCmd.force",
        },
        action_bounds=((-10.0, 10.0),),
        default_tolerance={"x": 1.0, "x_dot": 2.0, "theta": 0.3, "theta_dot": 2.0},
    ),
}
