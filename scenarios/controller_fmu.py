"""The controller FMU (toast fmus export-controller) driven by the master through fmpy.

Why: the drop-in claim -- the exported FMU behaves as the in-process controller -- is best shown by
running the same scenario with the FMU in the controller's place: its CAN adapter, supervision and
fallback are the engine's, only the controller's computation happens inside the FMU. The FMU's
parameters are set from the same ControllerConfig the in-process run builds (engine
``controller_section.controller_config``: scenario [controller.parameters], kind and seed), so the same seed gives
the same actions.

:class:`ControllerFmu` has the controller-unit interface (``reset``, ``step``, ``internals``,
``close``) that ``scenarios.units.ControllerAdapter`` wraps.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from scenarios.errors import UsageError


class ControllerFmu:
    """One instance of the controller FMU, stepped with ``doStep(t, h)`` every feedback period."""

    def __init__(self, fmu_path: Path, parameters: dict[str, Any], step: float, name: str = "controller",
                 plant: str | None = None):
        from fmpy import extract, read_model_description

        self.path = Path(fmu_path)
        if not self.path.is_file():
            raise UsageError(f"--controller-fmu: {self.path}: no such FMU file")
        self.md = read_model_description(str(self.path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        outputs = {v.name for v in self.md.modelVariables if v.causality == "output"}
        if "gain_norm" not in outputs:
            raise UsageError(f"--controller-fmu: {self.path.name} is not a TOAST controller FMU (no gain_norm output)")
        self.actions = [n for n in (v.name for v in self.md.modelVariables if v.causality == "output")
                        if not n.startswith(("feedback_term_", "u0_star_", "reference_")) and n not in
                        ("gain_norm", "mpc_updated", "mpc_cost_min", "mpc_cost_mean", "riccati_fallback_count")]
        self._dir = extract(str(self.path))
        self.spec = self.export_spec()
        if plant is not None and self.spec.get("plant") != plant:
            raise UsageError(f"--controller-fmu: {self.path.name} controls the {self.spec.get('plant')}, the "
                             f"scenario's plant is the {plant}")
        unknown = sorted(set(parameters) - set(self.vars))
        if unknown:
            raise UsageError(f"--controller-fmu: {self.path.name} has no parameters {unknown}")
        self.parameters = parameters
        self.h = float(step)
        self.name = name
        self._fmu: Any = None

    def export_spec(self) -> dict[str, Any]:
        """The FMU's own description of itself (resources/toast_controller_fmu.json)."""
        import json

        path = Path(self._dir) / "resources" / "toast_controller_fmu.json"
        if not path.is_file():
            raise UsageError(f"--controller-fmu: {self.path.name} is not a TOAST controller FMU (no {path.name})")
        return json.loads(path.read_text())

    def _vr(self, names: list[str]) -> list[int]:
        return [self.vars[n].valueReference for n in names]

    def _set_parameters(self) -> None:
        fmu = self._fmu
        for name, value in self.parameters.items():
            kind, vr = self.vars[name].type, [self.vars[name].valueReference]
            if kind == "String":
                fmu.setString(vr, [str(value)])
            elif kind == "Int32":
                fmu.setInt32(vr, [int(value)])
            elif kind == "Boolean":
                fmu.setBoolean(vr, [bool(value)])
            else:
                fmu.setFloat64(vr, [float(value)])

    def reset(self, t0: float, x0: np.ndarray) -> None:
        from fmpy.fmi3 import FMU3Slave

        self.close()
        md = self.md
        self._fmu = FMU3Slave(guid=md.guid, unzipDirectory=self._dir, modelIdentifier=md.coSimulation.modelIdentifier,
                              instanceName=self.name)
        self._fmu.instantiate()
        self._set_parameters()
        self._fmu.enterInitializationMode(startTime=t0)
        self._fmu.exitInitializationMode()
        self._in = self._vr(self.inputs)
        self._act = self._vr(self.actions)
        names = [v.name for v in md.modelVariables if v.causality == "output"]
        self._internal_names = names
        self._internal_vr = self._vr(names)

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        self._fmu.setFloat64(self._in, [float(v) for v in x])
        self._fmu.doStep(t, self.h)
        return np.array(self._fmu.getFloat64(self._act))

    def internals(self) -> dict[str, float | list[float]]:
        values = dict(zip(self._internal_names, self._fmu.getFloat64(self._internal_vr)))
        out: dict[str, float | list[float]] = {
            "u0_star": [values[f"u0_star_{a}"] for a in self.actions],
            "feedback_term": [values[f"feedback_term_{a}"] for a in self.actions],
            "reference": [values[f"reference_{s}"] for s in self.inputs],
            "u": [values[a] for a in self.actions]}
        for key in ("gain_norm", "mpc_updated", "mpc_cost_min", "mpc_cost_mean", "riccati_fallback_count"):
            out[key] = values[key]
        return out

    def close(self) -> None:
        if self._fmu is not None:
            fmu, self._fmu = self._fmu, None
            fmu.terminate()
            fmu.freeInstance()


def controller_fmu_factory(fmu_path: Path) -> Callable[[Any, str, int], ControllerFmu]:
    """A controller factory for the engine: the FMU with the scenario's controller configuration."""

    def build(scenario: Any, kind: str, seed: int) -> ControllerFmu:
        from scenarios.controller_section import controller_config
        from toast_controller.export.interface import parameters_from_config
        from toast_controller.unit import with_plant_defaults

        profile = scenario.plant_spec
        config = with_plant_defaults(controller_config(scenario, kind, seed), profile)  # what build_controller does
        target = "up" if scenario.task == "swing_up" else "down"
        try:
            params = parameters_from_config(profile, config, target)
        except ValueError as exc:
            raise UsageError(f"{scenario.path}: controller.parameters: {exc}") from None
        fmu = ControllerFmu(fmu_path, params, scenario.step, plant=profile.name)
        spec = fmu.spec
        for key, want in (("dt_feedback", scenario.step), ("dt_mpc", config.dt_mpc)):
            if not math.isclose(spec["fixed"][key], want, rel_tol=1e-9):
                raise UsageError(f"--controller-fmu: {Path(fmu_path).name} was exported with {key} = "
                                 f"{spec['fixed'][key]} s, the scenario needs {want} s")
        return fmu

    return build
