"""The toy plant's module: what a newcomer writes for a new plant (the built-in ones are
plant_models/pendulum.py, cartpole.py and vehicle.py). With its FMU folder (fmu/), its DBC
(toy.dbc) and its scenario file (toy_sled_hold.toml) it is all a plant needs; registering
``PLANT`` (plant_models.registry.register) makes it known to `toast run` and `toast train`."""
from __future__ import annotations

from pathlib import Path

from plant_models.registry import PlantSpec, SceneSpec

HERE = Path(__file__).resolve().parent


def sled_cost(ctx):
    """SMPPI's running cost: squared distance from rest at the origin (batched torch)."""

    def cost(x, a=None):
        return x[:, 0] * x[:, 0] + 0.5 * x[:, 1] * x[:, 1]

    return cost


def sled_model_spec(dt: float = 0.1, hidden: tuple[int, ...] = (16, 16)):
    """The network: predicts the change of position and velocity from velocity and push."""
    from toast_controller.dynamics.neural import NeuralModelSpec

    return NeuralModelSpec(state_names=("pos", "vel"), action_names=("push",), features=("vel", "push"),
                           predicted=("pos", "vel"), dt=dt, hidden=tuple(hidden))


PLANT = PlantSpec(
    name="toy_sled", fmu_model="ToySled", states=("pos", "vel"), actions=("push",),
    model_states=("pos", "vel"), model_actions=("push",), angle_states=(), action_bounds=((-5.0, 5.0),),
    targets={"hold": (0.0, 0.0)}, cost_weights=(1.0, 0.1), paper_Q=(1.0, 0.1), paper_R=(0.01,),
    smppi=dict(num_samples=200, horizon=15, action_min=(-5.0,), action_max=(5.0,), control_min=(-2.0,),
               control_max=(2.0,), noise_sigma=(1.0,), temperature=1.0),
    running_cost=sled_cost, model_spec=sled_model_spec,
    default_signals={"plant.pos": "ToySledState.pos", "plant.vel": "ToySledState.vel",
                     "controller.pos": "ToySledState.pos", "controller.vel": "ToySledState.vel",
                     "controller.push": "ToySledCmd.push", "plant.push": "ToySledCmd.push"},
    default_tolerance={"pos": 0.1, "vel": 0.2}, wind_input=None,
    scene=SceneSpec("pole", angle_state="pos", cart_state="pos", pole_length=0.0),
    dbc=str(HERE / "toy.dbc"), fmu_folder=str(HERE / "fmu"),
)
