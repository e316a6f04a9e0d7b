"""A scenario as an SSP 1.0 archive (``toast ssp export``): the rig other FMI tools run.

The archive (a ZIP, every path relative, forward slashes):

- ``SystemStructure.ssd``: components ``plant`` (the plant FMU) and ``controller`` (the native
  controller FMU, C, no Python on the importing machine), signal connections plant states ->
  controller inputs and controller actions -> plant inputs, start and stop time, the step size
  (OSP annotation); one ParameterBinding per component;
- ``resources/``: both FMUs (FMI 3 or FMI 2, ``--fmi-version``) and the parameter sets
  ``plant.ssv`` (plant parameters, the initial state as ``<state>0``, the wind input's start
  value), ``controller.ssv`` (feedback kind, target, seed, Q, R, fixed gains, SMPPI settings: the
  values the engine would set) and ``wind.ssv`` (the wind profile; bound to no component: only our
  engine has a wind source, foreign masters hold the plant's wind input at its start value);
- ``extra/org.toast-sil.rig/``: the scenario file, the DBC, the trained model under ``model/`` and
  ``rig.json`` (format, coupling, overrides: the model's new place among them), so ``toast run
  RIG.ssp`` rebuilds the SIL run.

``variant = "toolbox"`` adds system-level output connectors for the plant's states (FMU
Manipulation Toolbox 2.0 exposes no outputs without them; libcosim rejects them, hence a variant).
"""
from __future__ import annotations

import json
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scenarios.errors import UsageError
from scenarios.ssp import ssd, ssv

RIG_DIR = "extra/org.toast-sil.rig"
RIG_FILE = f"{RIG_DIR}/rig.json"
RIG_FORMAT = "toast-sil-ssp-rig"
VARIANTS = ("standard", "toolbox")
PLANT, CONTROLLER = "plant", "controller"
_ZIP_TIME = (2026, 1, 1, 0, 0, 0)  # a fixed date in every entry: the members the export writes are reproducible


@dataclass(frozen=True)
class ExportResult:
    path: Path
    system: ssd.SystemStructure
    parameter_sets: dict[str, ssv.ParameterSet]  # archive path -> set


def int32(value: int) -> int:
    """``value`` as the FMI Int32 (and ssv:Integer, xs:int) it becomes: two's complement wrap."""
    return (int(value) + 2**31) % 2**32 - 2**31


def _fmu_vars(path: Path) -> dict[str, Any]:
    from fmpy import read_model_description

    return {v.name: v for v in read_model_description(str(path)).modelVariables}


def _ssc_type(var: Any) -> str:
    return {"Float64": "Real", "Real": "Real", "Int32": "Integer", "Integer": "Integer", "Boolean": "Boolean",
            "String": "String"}.get(var.type, "Real")


def _typed(var: Any, value: Any) -> ssv.Value:
    """A value as the FMU variable's type takes it (an integer-valued float for a Real stays a float)."""
    t = _ssc_type(var)
    if t == "Real":
        return float(value)
    if t == "Integer":
        return int32(value)
    if t == "Boolean":
        return bool(value)
    return str(value)


def plant_values(sc: Any, plant_fmu: Path) -> dict[str, ssv.Value]:
    """The plant's parameter set: the scenario's plant parameters and initial state (``<state>0``),
    a race's track and start pose, and the wind input's start value (the profile's mean)."""
    values: dict[str, Any] = {}
    if sc.race is not None:
        from scenarios.race import Race

        values.update(Race(sc.race).start_parameters())
    values.update(sc.plant.parameters)
    values.update({f"{k}0": v for k, v in sc.initial.items()})
    variables = _fmu_vars(plant_fmu)
    out: dict[str, ssv.Value] = {}
    for name, value in values.items():
        if isinstance(value, (list, tuple)) or hasattr(value, "tolist") and not isinstance(value, (int, float)):
            items = list(value.tolist() if hasattr(value, "tolist") else value)
            if name in variables:  # FMI 3: one array variable; SSP 1.0 has no arrays
                raise UsageError(f"{sc.path}: plant parameter {name} is an array of {len(items)} values; SSP 1.0 "
                                 "parameter sets hold scalars only: export with --fmi-version 2 (FMI 2 flattens "
                                 "arrays into scalars)")
            for i, item in enumerate(items, start=1):
                key = f"{name}[{i}]"
                if key not in variables:
                    raise UsageError(f"{sc.path}: the plant FMU has no parameter {key}")
                out[key] = _typed(variables[key], item)
            continue
        if name not in variables:
            raise UsageError(f"{sc.path}: the plant FMU has no parameter {name}")
        out[name] = _typed(variables[name], value)
    wind_input = sc.plant_spec.wind_input
    if wind_input and wind_input in variables:
        out[wind_input] = float(sc.wind.mean) if sc.wind.profile != "none" else 0.0
    return out


def wind_values(sc: Any, seed: int) -> dict[str, ssv.Value]:
    """The wind profile (plant_models.wind.WindConfig) and the wind stream's seed, for our engine."""
    import dataclasses

    from scenarios.sides import RunSeeds

    out: dict[str, ssv.Value] = {}
    for f in dataclasses.fields(sc.wind):
        v = getattr(sc.wind, f.name)
        if isinstance(v, tuple):
            for i, item in enumerate(v):
                out[f"{f.name}[{i + 1}]"] = float(item)
        else:
            out[f.name] = v if isinstance(v, (str, bool, int)) else float(v)
    out["seed"] = str(RunSeeds.of(seed).wind)  # a uint32 drawn from the run seed: beyond xs:int, kept as text
    return out


def controller_values(sc: Any, kind: str, seed: int, controller_fmu: Path) -> dict[str, ssv.Value]:
    """The controller FMU's parameters as the engine sets them (scenarios.controller_fmu): the
    scenario's [controller.parameters] over the plant's defaults, the kind, the run's controller seed."""
    from scenarios.controller_section import controller_config
    from scenarios.sides import RunSeeds
    from toast_controller.export.interface import parameters_from_config
    from toast_controller.unit import with_plant_defaults

    config = with_plant_defaults(controller_config(sc, kind, RunSeeds.of(seed).controller), sc.plant_spec)
    target = "up" if sc.task == "swing_up" else "down"
    try:
        params = parameters_from_config(sc.plant_spec, config, target, fixed_gain_flip=True)  # native FMU
    except ValueError as exc:
        raise UsageError(f"{sc.path}: controller.parameters: {exc}") from None
    variables = _fmu_vars(controller_fmu)
    missing = sorted(set(params) - set(variables))
    if missing:
        raise UsageError(f"--controller-fmu: {controller_fmu.name} has no parameters {missing}")
    return {n: _typed(variables[n], v) for n, v in params.items()}


def build_controller_fmu(sc: Any, kind: str, seed: int, fmi_version: int, folder: Path) -> Path:
    """The native controller FMU for the scenario's model, plant and configuration (CMake, cached
    per configuration under build/native_fmu/)."""
    from scenarios.controller_section import controller_config
    from scenarios.sides import RunSeeds
    from toast_controller.export.builder import ExportError
    from toast_controller.export.native_fmu import build_native_controller_fmus

    config = controller_config(sc, kind, RunSeeds.of(seed).controller)
    out = folder / "ToastControllerNative.fmu"
    target = "up" if sc.task == "swing_up" else "down"
    try:
        build_native_controller_fmus(sc.controller.model, sc.plant_spec.name, {fmi_version: out}, config=config,
                                     target=target)
    except ExportError as exc:
        raise UsageError(f"{sc.path}: the native controller FMU: {str(exc).splitlines()[0]}") from None
    return out


def check_controller_fmu(sc: Any, kind: str, path: Path, fmi_version: int) -> None:
    """A given controller FMU fits: FMI version, the native TOAST controller for this plant, periods."""
    import math

    from scenarios.controller_fmu import ControllerFmu, read_description

    md = read_description(path)
    if not md.fmiVersion.startswith(str(fmi_version)):
        raise UsageError(f"--controller-fmu: {path.name} is FMI {md.fmiVersion}, the export is FMI {fmi_version}")
    fmu = ControllerFmu(path, {}, sc.step, plant=sc.plant_spec.name)
    try:
        spec = fmu.spec
    finally:
        fmu.close()
    if spec.get("implementation") != "native":
        raise UsageError(f"--controller-fmu: {path.name} is not the native controller FMU (toast fmus "
                         "export-controller --native): the pythonfmu3 one needs Python in the importing tool")
    have = spec["fixed"].get("dt_feedback")
    if not isinstance(have, (int, float)) or not math.isclose(have, sc.step, rel_tol=1e-9):
        raise UsageError(f"--controller-fmu: {path.name} was exported with dt_feedback = {have} s, the scenario "
                         f"needs {sc.step} s")
    from scenarios.controller_section import controller_config
    from scenarios.sides import RunSeeds
    from toast_controller.export.native_fmu import gain_flip_fields

    want = gain_flip_fields(controller_config(sc, kind, RunSeeds.of(0).controller))
    got = {k: spec["fixed"].get(k, [] if k == "gain_flip_columns" else None) for k in want}
    if got != want:
        raise UsageError(f"--controller-fmu: {path.name} was exported with gain flip {got}, the scenario has {want}")


def system_structure(sc: Any, plant_fmu: Path, controller_fmu: Path, plant_src: str, controller_src: str,
                     variant: str) -> ssd.SystemStructure:
    """The SSD: both components with their signal connectors, the connections, the experiment."""
    from scenarios.sides import plant_io

    pv, cv = _fmu_vars(plant_fmu), _fmu_vars(controller_fmu)
    spec = sc.plant_spec
    _, p_out = plant_io(spec)
    c_out = [n for n, v in cv.items() if v.causality == "output"]

    def conns(vars_: dict[str, Any], names: list[str], kind: str) -> list[ssd.Connector]:
        return [ssd.Connector(n, kind, _ssc_type(vars_[n])) for n in names]

    # inputs: the connected ones only (the actions). fmpy.ssp 0.3.32 wires an input connector that no
    # connection ends at to the previous input's source (ssd.get_connections keeps start_p from the
    # last match), so the wind input is left undeclared: foreign masters hold it at its bound value
    plant = ssd.Component(PLANT, plant_src, tuple(conns(pv, list(spec.actions), "input") +
                                                  conns(pv, list(p_out), "output")),
                          (f"resources/{PLANT}.ssv",))
    controller = ssd.Component(CONTROLLER, controller_src,
                               tuple(conns(cv, list(spec.states), "input") + conns(cv, c_out, "output")),
                               (f"resources/{CONTROLLER}.ssv",))
    links = [ssd.Connection(PLANT, s, CONTROLLER, s) for s in spec.states]
    links += [ssd.Connection(CONTROLLER, a, PLANT, a) for a in spec.actions]
    system_connectors: tuple[ssd.Connector, ...] = ()
    if variant == "toolbox":
        system_connectors = tuple(conns(pv, list(spec.states), "output"))
        links += [ssd.Connection(PLANT, s, None, s) for s in spec.states]
    return ssd.SystemStructure(name=sc.name, system="rig", components=(plant, controller),
                               connections=tuple(links), start_time=0.0, stop_time=sc.duration, step_size=sc.step,
                               system_connectors=system_connectors, description=sc.description[:200])


def export(scenario: str | Path, out: Path, *, fmi_version: int = 3, variant: str = "standard",
           controller_fmu: Path | None = None, overrides: dict | None = None, coupling: str = "direct",
           seed: int | None = None) -> ExportResult:
    """Write the scenario's rig to ``out`` (an .ssp); see the module docstring for what is in it."""
    from scenarios import scenario_file
    from scenarios.controller_section import SMPPI_CONTROLLERS

    if fmi_version not in (2, 3):
        raise UsageError(f"--fmi-version {fmi_version}: 2 or 3")
    if variant not in VARIANTS:
        raise UsageError(f"--variant {variant}: one of {', '.join(VARIANTS)}")
    if coupling not in ("direct", "can"):
        raise UsageError(f"--coupling {coupling}: direct or can")
    out = Path(out)
    if out.suffix != ".ssp":
        raise UsageError(f"--out {out}: the archive's name must end in .ssp")
    overrides = dict(overrides or {})
    overrides.setdefault("plant", {})["fmi_version"] = fmi_version
    sc = scenario_file.load(scenario, overrides=overrides)
    kind = sc.controller.kind
    if kind not in SMPPI_CONTROLLERS:
        raise UsageError(f"{sc.path}: controller.kind = {kind!r}: an SSP rig carries the native TOAST controller "
                         f"FMU, so the kind must be one of {', '.join(SMPPI_CONTROLLERS)}")
    run_seed = sc.seed if seed is None else seed
    plant_fmu = sc.plant_spec.fmu(fmi_version)
    with tempfile.TemporaryDirectory(prefix="toast_ssp_") as tmp:
        if controller_fmu is None:
            ctrl_fmu = build_controller_fmu(sc, kind, run_seed, fmi_version, Path(tmp))
        else:
            ctrl_fmu = Path(controller_fmu)
            check_controller_fmu(sc, kind, ctrl_fmu, fmi_version)
        plant_src = f"resources/{plant_fmu.name}"
        ctrl_src = "resources/ToastControllerNative.fmu"
        system = system_structure(sc, plant_fmu, ctrl_fmu, plant_src, ctrl_src, variant)
        sets = {f"resources/{PLANT}.ssv": ssv.ParameterSet(PLANT, plant_values(sc, plant_fmu)),
                f"resources/{CONTROLLER}.ssv": ssv.ParameterSet(CONTROLLER,
                                                                controller_values(sc, kind, run_seed, ctrl_fmu)),
                "resources/wind.ssv": ssv.ParameterSet("wind", wind_values(sc, run_seed))}
        from scenarios.ssp import schema

        documents = {"SystemStructure.ssd": (ssd.to_xml(system), "ssd")}
        documents.update({name: (ssv.to_xml(ps), "ssv") for name, ps in sets.items()})
        for name, (data, kind) in documents.items():  # what is written is valid SSP 1.0, or no archive
            problems = schema.problems(data, kind)
            if problems:
                raise UsageError(f"{sc.path}: the exported {name} fails the SSP 1.0 schema: {problems[0]}")
        db_path = Path(sc.db.path) if sc.db is not None else None
        if db_path is None:
            from scenarios.can import database as can_database

            db_path = Path(can_database.load().path)
        model = Path(sc.controller.model) if sc.controller.model is not None else None
        rig_overrides = json.loads(json.dumps(overrides))  # the run's overrides, the model moved into extra/
        if model is not None:
            rig_overrides.setdefault("controller", {})["model"] = f"model/{model.name}"
        rig = {"format": RIG_FORMAT, "version": 1, "scenario": f"{RIG_DIR}/{sc.path.name}",
               "dbc": f"{RIG_DIR}/{db_path.name}", "overrides": rig_overrides, "coupling": coupling,
               "seed": run_seed, "plant": sc.plant_spec.name, "controller_kind": kind, "variant": variant,
               "fmi_version": fmi_version, "plant_component": PLANT, "controller_component": CONTROLLER,
               "wind": "resources/wind.ssv"}
        out.parent.mkdir(parents=True, exist_ok=True)
        partial = out.with_name(out.name + ".partial")
        with zipfile.ZipFile(partial, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            def put(name: str, data: bytes) -> None:
                zf.writestr(zipfile.ZipInfo(name, _ZIP_TIME), data, compress_type=zipfile.ZIP_DEFLATED)

            put("SystemStructure.ssd", documents["SystemStructure.ssd"][0])
            put(plant_src, plant_fmu.read_bytes())
            put(ctrl_src, ctrl_fmu.read_bytes())
            for name in sets:
                put(name, documents[name][0])
            put(rig["scenario"], sc.text.encode())
            put(rig["dbc"], db_path.read_bytes())
            if model is not None:  # the trained model (and its record), for `toast run RIG.ssp`'s scenario
                for f in (model, model.with_name(model.name + ".json")):
                    if f.is_file():
                        put(f"{RIG_DIR}/model/{f.name}", f.read_bytes())
            put(RIG_FILE, (json.dumps(rig, indent=1, sort_keys=True) + "\n").encode())
        partial.replace(out)
    return ExportResult(out, system, sets)
