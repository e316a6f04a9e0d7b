"""Build the controller FMU: pythonfmu3 around slave.py, the model file and the controller package.

Checks before writing: the model file loads and fits the plant (state and action names, dt = the
MPC period), the configuration maps onto the FMU's parameters, and the written FMU passes fmpy's
``validate_fmu`` with no problem.
"""
from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from importlib.resources import files
from pathlib import Path
from typing import Any

from toast_controller.export.interface import (fixed_fields, parameter_names, parameters_from_config,
                                               plant_interface)

PACKAGE_DIR = Path(str(files("toast_controller")))  # the package, copied into the FMU's resources
SLAVE_SCRIPT = Path(str(files("toast_controller.export").joinpath("slave.py")))
CONFIG_FILE = "toast_controller_fmu.json"
MODEL_IDENTIFIER = "ToastController"


class ExportError(ValueError):
    """The controller cannot be exported as asked (model file, plant, configuration)."""


def default_config(plant: str) -> Any:
    """The controller configuration an exported FMU starts with: the unit's defaults with the
    plant's Q, R and SMPPI settings (its description), what ``build_controller`` uses in process."""
    from toast_controller.unit import with_plant_defaults

    try:
        return with_plant_defaults(None, plant_interface(plant))
    except ValueError as exc:
        raise ExportError(str(exc)) from None


COST_MAP_FILE = "vehicle_cost_map.npz"


def _write_cost_map(track: Any | None, path: Path) -> None:
    """The vehicle's track cost map as arrays in the FMU's resources (the FMU does not ship the
    plant packages); ``None``: the 1016 m race track of plant_models.track."""
    import numpy as np

    if track is None:
        from plant_models.track import build_cost_map, build_race_track

        track = build_cost_map(build_race_track())
    missing = [a for a in ("cost", "x_min", "y_min", "pixels_per_meter") if not hasattr(track, a)]
    if missing:
        raise ExportError(f"vehicle cost map: {type(track).__name__} lacks {', '.join(missing)}")
    np.savez(path, cost=np.asarray(track.cost, dtype=np.float32), x_min=float(track.x_min),
             y_min=float(track.y_min), pixels_per_meter=float(track.pixels_per_meter))


def _outputs(iface) -> list[tuple[str, str]]:
    out = [(a, f"action {a} for [t, t + h) (the command sent to the plant)") for a in iface.actions]
    out += [(f"feedback_term_{a}", f"feedback term -K (x - x_ref) of {a}") for a in iface.actions]
    out += [(f"u0_star_{a}", f"SMPPI feed-forward action u0* of {a}") for a in iface.actions]
    out += [(f"reference_{s}", f"interpolated reference x~*(t) of {s}") for s in iface.states]
    out += [("gain_norm", "Frobenius norm of the feedback gain K of this MPC period"),
            ("mpc_updated", "1 when SMPPI ran in this step, else 0"),
            ("mpc_cost_min", "lowest SMPPI sample cost of the last MPC update"),
            ("mpc_cost_mean", "mean SMPPI sample cost of the last MPC update"),
            ("riccati_fallback_count", "MPC periods whose Riccati gain fell back (no stabilising solution)")]
    return out


def fmu_spec(plant: str, model_name: str, config: Any, target: str = "up") -> dict[str, Any]:
    """The content of the FMU's ``toast_controller_fmu.json``."""
    iface = plant_interface(plant)
    try:
        params = parameters_from_config(iface, config, target)
    except ValueError as exc:
        raise ExportError(str(exc)) from exc
    outputs = _outputs(iface)
    from toast_controller.unit import ControlledPlant

    try:
        description = ControlledPlant.of(iface).to_json()
    except ValueError as exc:
        raise ExportError(str(exc)) from exc
    return {
        "format": "toast-controller-fmu", "version": 2, "plant": plant, "model_file": model_name,
        "plant_description": description,
        "inputs": list(iface.states), "outputs": list(iface.actions),
        "output_names": [n for n, _ in outputs], "output_descriptions": [d for _, d in outputs],
        "fixed": fixed_fields(config), "parameters": params,
        "parameter_table": [list(p) for p in parameter_names(iface)],
    }


def _check_model(model: Path, plant: str, config: Any) -> None:
    from toast_controller.model_file import ModelExpectation, ModelFileError, load_model

    iface = plant_interface(plant)
    try:
        load_model(model, ModelExpectation(state_names=iface.model_states, action_names=iface.model_actions,
                                           dt=config.dt_mpc, history=iface.model_history))
    except ModelFileError as exc:
        raise ExportError(str(exc)) from exc


def _module_name(spec: dict[str, Any], model: Path) -> str:
    """A module name unique to this build (pythonfmu3 FMUs in one process share sys.modules)."""
    h = hashlib.sha256(json.dumps(spec, sort_keys=True).encode())
    h.update(model.read_bytes())
    h.update(SLAVE_SCRIPT.read_bytes())
    return f"toast_controller_fmu_{spec['plant']}_{h.hexdigest()[:12]}"


def build_controller_fmu(model: str | Path, plant: str, out: str | Path, config: Any | None = None,
                         target: str = "up", track: Any | None = None) -> Path:
    """Write the controller FMU for ``plant`` with ``model`` inside to ``out``; returns ``out``.
    Vehicle: ``track`` is the cost map shipped in the FMU (see :func:`_write_cost_map`); ``target``
    does not apply to it."""
    from pythonfmu3.builder import FmuBuilder

    model, out = Path(model), Path(out)
    try:
        iface = plant_interface(plant)
    except ValueError as exc:
        raise ExportError(str(exc)) from exc
    if out.suffix != ".fmu":
        raise ExportError(f"--out {out}: the FMU file name must end in .fmu")
    from toast_controller.unit import with_plant_defaults

    config = with_plant_defaults(config, iface)
    _check_model(model, plant, config)
    spec = fmu_spec(plant, model.name, config, target)
    uses_track = "race" in iface.tasks  # a race plant: the track's cost map travels in the resources
    if uses_track:
        spec["cost_map_file"] = COST_MAP_FILE
    with tempfile.TemporaryDirectory(prefix="toast_fmu_") as tmp:
        tmp_dir = Path(tmp)
        src = tmp_dir / "src"
        src.mkdir()
        script = src / f"{_module_name(spec, model)}.py"
        shutil.copy2(SLAVE_SCRIPT, script)
        (src / CONFIG_FILE).write_text(json.dumps(spec, indent=1, sort_keys=True) + "\n")
        shutil.copy2(model, src / model.name)
        extra = []
        if uses_track:
            _write_cost_map(track, src / COST_MAP_FILE)
            extra.append(src / COST_MAP_FILE)
        pkg = src / "toast_controller"
        shutil.copytree(PACKAGE_DIR, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        built = FmuBuilder.build_FMU(script, dest=tmp_dir / "dist",
                                     project_files=[src / CONFIG_FILE, src / model.name, *extra, pkg])
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(built), out)
    from fmpy.validation import validate_fmu

    problems = validate_fmu(str(out))
    if problems:
        raise ExportError(f"{out}: the built FMU fails validation: {problems}")
    return out
