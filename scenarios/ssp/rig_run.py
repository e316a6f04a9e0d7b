"""An SSP package as the engine's run (``toast run RIG.ssp``): the scenario from extra/, the FMUs
from resources/, the values of the SSD's parameter bindings.

Why this shape: the engine already runs a scenario with a given plant FMU and a controller FMU in
the controller's place (scenarios/controller_fmu.py), so a package becomes (scenario, overrides,
plant FMU, controller factory) and nothing else changes. The bound values win over the scenario:
a plant value in the plant's .ssv that differs from what the scenario would set becomes an
override (``initial.<state>`` for ``<state>0``, else ``plant.parameters.<name>``), a changed wind
value a ``wind`` override, and the controller FMU gets its .ssv values as they are (``--seed``
replaces only its ``seed``). The SSD's signal connections mean direct coupling unless the package's
rig.json says ``can``. A package without rig.json (another tool's) gets a scenario written from
its SSD (:func:`_prepare_foreign`).
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from scenarios.errors import UsageError
from scenarios.ssp.archive import Rig, SspError, open_rig


@dataclass
class PreparedRig:
    """What run_scenario needs for the package; ``close`` removes the unpacked files."""

    rig: Rig
    scenario: Path
    overrides: dict[str, Any]
    plant_fmu: Path
    controller_factory: Callable[[Any, str, int], Any]
    foreign: bool = False  # no toast rig data: the scenario was made from the SSD (no model file to check)

    def run_kwargs(self) -> dict[str, Any]:
        """run_scenario's keyword arguments for the package (the scenario path goes first)."""
        return {"overrides": self.overrides or None, "controller_factory": self.controller_factory,
                "fmu_path": self.plant_fmu, "check_controller": not self.foreign}

    def close(self) -> None:
        self.rig.close()


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _components(rig: Rig) -> tuple[str, str]:
    """(plant, controller) component names: rig.json's, or found by the controller FMU's outputs."""
    meta = rig.meta or {}
    plant, ctrl = meta.get("plant_component"), meta.get("controller_component")
    if plant is None or ctrl is None:
        ctrls = [c.name for c in rig.system.components if "gain_norm" in rig.variables[c.name]]
        if len(rig.system.components) != 2 or len(ctrls) != 1:
            raise SspError(f"{rig.path.name}: expected two components, one of them a TOAST controller FMU (an output "
                           f"gain_norm); found {', '.join(c.name for c in rig.system.components)}")
        ctrl = ctrls[0]
        plant = next(c.name for c in rig.system.components if c.name != ctrl)
    for name in (plant, ctrl):
        if rig.system.component(name) is None:
            raise SspError(f"{rig.path.name}: rig.json names component {name!r}, the SSD has none")
    return plant, ctrl


def prepare(path: str | Path, *, seed: int | None = None, overrides: dict | None = None) -> PreparedRig:
    """The package checked, unpacked and turned into the engine's inputs (module docstring)."""
    rig = open_rig(path)
    try:
        return _prepare(rig, seed, overrides or {})
    except BaseException:
        rig.close()
        raise


def _prepare(rig: Rig, seed: int | None, user: dict) -> PreparedRig:
    from scenarios import scenario_file
    from scenarios.ssp import export as ssp_export

    where = rig.path.name
    plant_c, ctrl_c = _components(rig)
    if rig.meta is None:
        return _prepare_foreign(rig, plant_c, ctrl_c, seed, user)
    scen = rig.meta.get("scenario")
    if not isinstance(scen, str) or not rig.member(scen).is_file():
        raise SspError(f"{where}: rig.json's scenario {scen!r} is not in the archive's extra/")
    _check_loop(rig, plant_c, ctrl_c)
    base = rig.meta.get("overrides") or {}
    coupling = rig.meta.get("coupling", "direct")
    if coupling not in ("direct", "can"):
        raise SspError(f"{where}: rig.json: coupling {coupling!r}: direct or can")
    overrides = _merge(_merge(base, {"can": {"coupling": coupling}}), user)
    scenario = rig.member(scen)
    sc = scenario_file.load(scenario, overrides=overrides)
    # the plant's bound values over the scenario's (those that differ become overrides)
    expected = ssp_export.plant_values(sc, rig.fmus[plant_c])
    bound = rig.parameters.get(plant_c, {})
    extra: dict[str, Any] = {}
    states = set(sc.plant_spec.states)
    for name, value in bound.items():
        if name == sc.plant_spec.wind_input:
            continue  # the wind comes from wind.ssv (foreign masters hold this start value)
        if name in expected and _same(expected[name], value):
            continue
        if name.endswith("0") and name[:-1] in states:
            extra.setdefault("initial", {})[name[:-1]] = value
        elif re.search(r"\[\d+\]$", name):
            raise SspError(f"{where}: {plant_c} parameter {name!r} differs from the scenario's; `toast run` takes "
                           "array elements from the scenario only")
        else:
            extra.setdefault("plant", {}).setdefault("parameters", {})[name] = value
    wind_file = rig.meta.get("wind")
    if isinstance(wind_file, str) and rig.member(wind_file).is_file():
        from scenarios.ssp import ssv

        try:
            wind = ssv.parse(rig.member(wind_file).read_bytes(), f"{where}: {wind_file}").values
        except ValueError as exc:
            raise SspError(str(exc)) from None
        want = ssp_export.wind_values(sc, sc.seed)
        for name, value in wind.items():
            if name == "seed" or name in want and _same(want[name], value):
                continue
            m = re.fullmatch(r"(\w+)\[(\d+)\]", name)
            if m:
                current = list(getattr(sc.wind, m.group(1)))
                current[int(m.group(2)) - 1] = value
                extra.setdefault("wind", {})[m.group(1)] = current
            else:
                extra.setdefault("wind", {})[name] = value
    if extra:
        overrides = _merge(overrides, extra)
    params = dict(rig.parameters.get(ctrl_c, {}))
    if seed is not None and "seed" in params:
        from scenarios.sides import RunSeeds

        params["seed"] = ssp_export.int32(RunSeeds.of(seed).controller)
    return PreparedRig(rig, scenario, overrides, rig.fmus[plant_c], _factory(rig.fmus[ctrl_c], params))


def _prepare_foreign(rig: Rig, plant_c: str, ctrl_c: str, seed: int | None, user: dict) -> PreparedRig:
    """A package without toast rig data (another tool's, or ours with extra/ removed): a scenario
    written from the SSD -- the plant known by its FMU's model identifier, the task from the
    controller's ``target``, the duration and step from the experiment, the initial state and
    parameters from the plant's bound values, direct coupling, no wind source (the wind input at
    its bound value, as in the foreign masters)."""
    from fmpy import read_model_description

    from plant_models import registry
    from scenarios.ssp import export as ssp_export

    where = rig.path.name
    _check_loop(rig, plant_c, ctrl_c)
    ident = read_model_description(str(rig.fmus[plant_c]), validate=False).coSimulation.modelIdentifier
    spec = next((registry.plant(n) for n in registry.plant_names() if registry.plant(n).fmu_model == ident), None)
    if spec is None:
        raise SspError(f"{where}: component {plant_c!r} is a {ident} FMU, not one of the testbed's plants "
                       f"({', '.join(registry.plant(n).fmu_model for n in registry.plant_names())})")
    ctrl = rig.parameters.get(ctrl_c, {})
    if "race" in spec.tasks and len(spec.tasks) == 1:
        raise SspError(f"{where}: a {spec.name} race needs the toast rig data (the track and laps in extra/)")
    target = ctrl.get("target", "up")
    task = {"up": "swing_up", "down": "swing_down"}.get(str(target))
    if task is None or task not in spec.tasks:
        raise SspError(f"{where}: {ctrl_c} parameter target = {target!r}: up or down")
    s = rig.system
    if s.stop_time is None or s.start_time != 0.0:
        raise SspError(f"{where}: the DefaultExperiment needs startTime 0 and a stopTime (got {s.start_time}, "
                       f"{s.stop_time})")
    bound = rig.parameters.get(plant_c, {})
    states = set(spec.states)
    initial = {n[:-1]: float(v) for n, v in bound.items() if n.endswith("0") and n[:-1] in states}
    params = {n: float(v) for n, v in bound.items() if n[:-1] not in states or not n.endswith("0")}
    wind = float(params.pop(spec.wind_input, 0.0)) if spec.wind_input else 0.0
    for n in params:
        if rig.variables[plant_c][n].causality != "parameter":
            raise SspError(f"{where}: {plant_c} bound value {n!r} is an {rig.variables[plant_c][n].causality}, "
                           "not a parameter")
    kind = str(ctrl.get("feedback", "toast"))
    version = int(rig.fmi_versions[plant_c].split(".")[0])

    def table(values: dict[str, float]) -> str:
        return "".join(f"{json.dumps(k)} = {float(v)!r}\n" for k, v in values.items())

    text = (f"# written by toast run from {where} (no toast rig data in extra/)\n"
            f"name = {json.dumps(s.name)}\ndescription = {json.dumps(f'SSP package {where}')}\n"
            f"task = {json.dumps(task)}\nduration = {float(s.stop_time)!r}\nstep = {float(s.step_size or 0.01)!r}\n"
            f"seed = 0\n\n[plant]\nmodel = {json.dumps(spec.name)}\nfmi_version = {version}\n\n"
            f"[plant.parameters]\n{table(params)}\n[initial]\n{table(initial)}\n"
            f"[controller]\nkind = {json.dumps(kind)}\n\n"
            f"[wind]\nprofile = {json.dumps('constant' if wind else 'none')}\nmean = {wind!r}\n\n"
            "[can]\ncoupling = \"direct\"\n")
    scenario = rig.folder / "scenario_from_ssd.toml"
    scenario.write_text(text)
    params_c = dict(ctrl)
    if seed is not None and "seed" in params_c:
        from scenarios.sides import RunSeeds

        params_c["seed"] = ssp_export.int32(RunSeeds.of(seed).controller)
    return PreparedRig(rig, scenario, dict(user), rig.fmus[plant_c], _factory(rig.fmus[ctrl_c], params_c),
                       foreign=True)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        try:
            return math.isclose(float(a), float(b), rel_tol=0.0, abs_tol=0.0) or float(a) == float(b)
        except (TypeError, ValueError):
            return False
    return a == b


def _check_loop(rig: Rig, plant: str, ctrl: str) -> None:
    """The SSD connects what the engine's direct coupling copies: every controller input from the
    plant's output of that name, every plant action from the controller's output of that name."""
    where = rig.path.name
    into = {(c.end_element, c.end_connector): (c.start_element, c.start_connector) for c in rig.system.connections}
    p_comp, c_comp = rig.system.component(plant), rig.system.component(ctrl)
    assert p_comp is not None and c_comp is not None
    for conn in c_comp.connectors:
        if conn.kind == "input" and into.get((ctrl, conn.name)) != (plant, conn.name):
            raise SspError(f"{where}: {ctrl}.{conn.name} is not connected from {plant}.{conn.name} (toast run "
                           "couples the plant's states into the controller's inputs of the same names)")
    for conn in c_comp.connectors:
        if conn.kind == "output" and p_comp.connector(conn.name) is not None and \
                into.get((plant, conn.name)) != (ctrl, conn.name):
            raise SspError(f"{where}: {plant}.{conn.name} is not connected from {ctrl}.{conn.name}")


def _factory(fmu: Path, params: dict[str, Any]) -> Callable[[Any, str, int], Any]:
    """The engine's controller factory: the package's controller FMU with its bound values."""

    def build(scenario: Any, kind: str, seed: int) -> Any:
        from scenarios.controller_fmu import ControllerFmu

        unit = ControllerFmu(fmu, params, scenario.step, plant=scenario.plant_spec.name)
        have = unit.spec["fixed"].get("dt_feedback")
        if not isinstance(have, (int, float)) or not math.isclose(have, scenario.step, rel_tol=1e-9):
            unit.close()
            raise UsageError(f"the package's controller FMU was exported with dt_feedback = {have} s, the "
                             f"scenario needs {scenario.step} s")
        return unit

    return build
