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
        from fmpy import extract

        self.path = Path(fmu_path)
        self.md = read_description(self.path)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        outputs = {v.name for v in self.md.modelVariables if v.causality == "output"}
        if "gain_norm" not in outputs:
            raise UsageError(f"--controller-fmu: {self.path.name} is not a TOAST controller FMU (no gain_norm output)")
        self.actions = [n for n in (v.name for v in self.md.modelVariables if v.causality == "output")
                        if not n.startswith(("feedback_term_", "u0_star_", "reference_")) and n not in
                        ("gain_norm", "mpc_updated", "mpc_cost_min", "mpc_cost_mean", "riccati_fallback_count")]
        self._fmu: Any = None
        self._dir: str | None = extract(str(self.path))
        try:  # a refused FMU leaves nothing unpacked behind
            self.spec = self.export_spec()
            if plant is not None and self.spec.get("plant") != plant:
                raise UsageError(f"--controller-fmu: {self.path.name} controls the {self.spec.get('plant')}, the "
                                 f"scenario's plant is the {plant}")
            unknown = sorted(set(parameters) - set(self.vars))
            if unknown:
                raise UsageError(f"--controller-fmu: {self.path.name} has no parameters {unknown}")
        except BaseException:
            self.close()
            raise
        self.parameters = parameters
        self.h = float(step)
        self.name = name

    def export_spec(self) -> dict[str, Any]:
        """The FMU's own description of itself (resources/toast_controller_fmu.json)."""
        import json

        assert self._dir is not None
        path = Path(self._dir) / "resources" / "toast_controller_fmu.json"
        if not path.is_file():
            raise UsageError(f"--controller-fmu: {self.path.name} is not a TOAST controller FMU (no {path.name})")
        try:
            spec = json.loads(path.read_text())
        except (UnicodeDecodeError, ValueError) as exc:
            raise UsageError(f"--controller-fmu: {self.path.name} is not a TOAST controller FMU ({path.name} is "
                             f"not JSON: {exc})") from None
        if not isinstance(spec, dict) or not isinstance(spec.get("fixed"), dict):
            raise UsageError(f"--controller-fmu: {self.path.name} is not a TOAST controller FMU ({path.name} has no "
                             "'fixed' table)")
        return spec

    def _vr(self, names: list[str]) -> list[int]:
        return [self.vars[n].valueReference for n in names]

    def _set_parameters(self) -> None:
        fmu = self._fmu
        for name, value in self.parameters.items():
            kind, vr = self.vars[name].type, [self.vars[name].valueReference]
            if kind == "String":
                fmu.setString(vr, [str(value)])
            elif kind in ("Int32", "Integer"):  # FMI 3 / FMI 2
                fmu.setInt32(vr, [int(value)])
            elif kind == "Boolean":
                fmu.setBoolean(vr, [bool(value)])
            else:
                fmu.setFloat64(vr, [float(value)])

    def reset(self, t0: float, x0: np.ndarray) -> None:
        self._free()
        md = self.md
        if md.fmiVersion.startswith("2"):  # the native controller FMU's FMI 2.0 build
            self._fmu = _Fmi2Adapter(md, self._dir, self.name)
        else:
            from fmpy.fmi3 import FMU3Slave

            self._fmu = FMU3Slave(guid=md.guid, unzipDirectory=self._dir,
                                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.name)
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

    def _free(self) -> None:
        if self._fmu is not None:
            fmu, self._fmu = self._fmu, None
            try:
                fmu.terminate()
            except Exception:  # an instance whose initialisation failed refuses terminate; free it anyway
                pass
            fmu.freeInstance()

    def close(self) -> None:
        """The instance freed and the unpacked FMU removed (the end of the run)."""
        import shutil

        try:
            self._free()
        finally:
            if self._dir is not None:
                shutil.rmtree(self._dir, ignore_errors=True)
                self._dir = None


class _Fmi2Adapter:
    """An FMI 2.0 co-simulation instance behind the FMI 3 calls ControllerFmu makes (the native
    controller FMU comes in both versions; the pythonfmu3 one is FMI 3 only)."""

    def __init__(self, md: Any, folder: str | None, name: str):
        from fmpy.fmi2 import FMU2Slave

        self._f = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                            instanceName=name)
        self._f.instantiate()

    def setString(self, vr: list[int], values: list[str]) -> None:
        self._f.setString(vr, values)

    def setInt32(self, vr: list[int], values: list[int]) -> None:
        self._f.setInteger(vr, values)

    def setBoolean(self, vr: list[int], values: list[bool]) -> None:
        self._f.setBoolean(vr, values)

    def setFloat64(self, vr: list[int], values: list[float]) -> None:
        self._f.setReal(vr, values)

    def getFloat64(self, vr: list[int]) -> list[float]:
        return self._f.getReal(vr)

    def enterInitializationMode(self, startTime: float = 0.0) -> None:
        self._f.setupExperiment(startTime=startTime)
        self._f.enterInitializationMode()

    def exitInitializationMode(self) -> None:
        self._f.exitInitializationMode()

    def doStep(self, t: float, h: float) -> None:
        self._f.doStep(t, h)

    def terminate(self) -> None:
        self._f.terminate()

    def freeInstance(self) -> None:
        self._f.freeInstance()


def read_description(path: Path) -> Any:
    """The FMU's modelDescription.xml, read without unpacking; anything that is not an FMU file is
    one ``--controller-fmu: ...`` line."""
    from fmpy import read_model_description

    if path.is_dir():
        raise UsageError(f"--controller-fmu: {path}: is a folder; give the .fmu file (toast fmus export-controller)")
    if not path.is_file():
        raise UsageError(f"--controller-fmu: {path}: no such FMU file")
    try:
        return read_model_description(str(path))
    except Exception as exc:  # fmpy lets zipfile's, lxml's and its own validation errors out
        problem = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsageError(f"--controller-fmu: {path.name}: not an FMU (a zip archive with a modelDescription.xml): "
                         f"{problem}") from None


def controller_fmu_factory(fmu_path: Path) -> Callable[[Any, str, int], ControllerFmu]:
    """A controller factory for the engine: the FMU with the scenario's controller configuration.
    The file is checked here, before the run starts (the FMU is unpacked by the run)."""
    read_description(Path(fmu_path))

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
            have = spec["fixed"].get(key)
            if not isinstance(have, (int, float)) or not math.isclose(have, want, rel_tol=1e-9):
                fmu.close()
                raise UsageError(f"--controller-fmu: {Path(fmu_path).name} was exported with {key} = "
                                 f"{have} s, the scenario needs {want} s")
        return fmu

    build.implementation = "fmu"  # type: ignore[attr-defined]  # summary.json's "implementation"
    return build
