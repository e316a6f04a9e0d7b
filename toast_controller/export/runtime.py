"""Inside the controller FMU: build the controller unit from the FMU's parameters.

Kept apart from slave.py so it is ordinary, importable and testable code; the slave only moves
values between FMI and this function.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from toast_controller.export.interface import config_kwargs_from_parameters, plant_interface


def build_unit(spec: dict[str, Any], parameters: dict[str, Any], model_path: Path):
    """The ControllerUnit the FMU runs: its ControllerConfig from ``parameters`` (the FMU's), built
    by the same ``toast_controller.unit.build_<plant>_controller`` the in-process engine uses, on
    the model file in the FMU's resources, with the ``target`` parameter's running cost."""
    import torch

    from toast_controller import unit
    from toast_controller.smppi import SMPPIConfig

    iface = plant_interface(spec["plant"])
    fixed = dict(spec["fixed"])
    if fixed.get("angle_states") is not None:
        fixed["angle_states"] = tuple(fixed["angle_states"])
    ctrl, smppi = config_kwargs_from_parameters(iface, parameters, fixed)
    threads = int(parameters.get("torch_threads", 0))
    if threads < 0:
        raise ValueError(f"parameter torch_threads = {threads}, expected >= 0")
    if threads:
        torch.set_num_threads(threads)
    config = unit.ControllerConfig(smppi=SMPPIConfig(**smppi), **ctrl)
    builder = getattr(unit, f"build_{iface.plant}_controller", None)
    if builder is None:
        raise ValueError(f"toast_controller.unit has no build_{iface.plant}_controller")
    return builder(model_path, config, target=parameters["target"])
