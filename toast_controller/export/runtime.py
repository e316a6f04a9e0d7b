"""Inside the controller FMU: build the controller unit from the FMU's parameters.

Kept apart from slave.py so it is ordinary, importable and testable code; the slave only moves
values between FMI and this function.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from toast_controller.export.interface import config_kwargs_from_parameters, plant_interface


def build_unit(spec: dict[str, Any], parameters: dict[str, Any], model_path: Path):
    """The ControllerUnit the FMU runs: its ControllerConfig from ``parameters`` (the FMU's), the
    model file from the FMU's resources, the plant's running cost with the ``target`` parameter."""
    import torch

    from toast_controller import costs
    from toast_controller.model_file import ModelExpectation, load_model
    from toast_controller.smppi import SMPPIConfig
    from toast_controller.unit import ControllerConfig, ControllerUnit

    iface = plant_interface(spec["plant"])
    fixed = dict(spec["fixed"])
    fixed["angle_states"] = tuple(fixed["angle_states"])
    ctrl, smppi = config_kwargs_from_parameters(iface, parameters, fixed)
    threads = int(parameters.get("torch_threads", 0))
    if threads < 0:
        raise ValueError(f"parameter torch_threads = {threads}, expected >= 0")
    if threads:
        torch.set_num_threads(threads)
    config = ControllerConfig(smppi=SMPPIConfig(**smppi), **ctrl)
    model = load_model(model_path, ModelExpectation(state_names=iface.model_states, action_names=iface.model_actions,
                                                    dt=config.dt_mpc), dtype=config.torch_dtype)
    cost_cls = getattr(costs, iface.cost, None)
    if cost_cls is None:
        raise ValueError(f"toast_controller.costs has no {iface.cost} for the {iface.plant}")
    return ControllerUnit(config, model, cost_cls(parameters["target"]))
