"""Inside the controller FMU: build the controller unit from the FMU's parameters.

Kept apart from slave.py so it is ordinary, importable and testable code; the slave only moves
values between FMI and this function.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from toast_controller.export.interface import config_kwargs_from_parameters


def build_unit(spec: dict[str, Any], parameters: dict[str, Any], model_path: Path):
    """The ControllerUnit the FMU runs: its ControllerConfig from ``parameters`` (the FMU's), built
    by the same ``toast_controller.unit.build_controller`` the in-process engine uses, for the plant
    described in the FMU's JSON, on the model file in the FMU's resources, with the ``target``
    parameter's running cost (the vehicle's: the track cost map in the resources)."""
    import torch

    from toast_controller import unit
    from toast_controller.smppi import SMPPIConfig

    plant = unit.ControlledPlant.from_json(spec["plant_description"])
    fixed = dict(spec["fixed"])
    if fixed.get("angle_states") is not None:
        fixed["angle_states"] = tuple(fixed["angle_states"])
    ctrl, smppi = config_kwargs_from_parameters(plant, parameters, fixed)
    threads = int(parameters.get("torch_threads", 0))
    if threads < 0:
        raise ValueError(f"parameter torch_threads = {threads}, expected >= 0")
    if threads:
        torch.set_num_threads(threads)
    config = unit.ControllerConfig(smppi=SMPPIConfig(**smppi), **ctrl)
    cost_map = None
    if spec.get("cost_map_file"):
        cost_map = load_cost_map(model_path.parent / spec["cost_map_file"])
    return unit.build_controller(plant, model_path, config, target=parameters["target"], cost_map=cost_map)


@dataclass(frozen=True)
class CostMapArrays:
    """A race track's cost map as the FMU ships it (the fields toast_controller.costs.vehicle_cost reads)."""

    cost: Any
    x_min: float
    y_min: float
    pixels_per_meter: float


def load_cost_map(path: Path) -> CostMapArrays:
    import numpy as np

    if not path.is_file():
        raise ValueError(f"controller FMU: cost map {path.name} missing from the resources")
    with np.load(path, allow_pickle=False) as npz:
        return CostMapArrays(npz["cost"], float(npz["x_min"]), float(npz["y_min"]), float(npz["pixels_per_meter"]))
