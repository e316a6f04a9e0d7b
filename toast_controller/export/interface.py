"""The controller FMU's variables per plant, and the configuration <-> parameter mapping.

The FMU's inputs carry the plant FMU's output names (so an FMI tool can wire plant to controller by
name) in the model's state order: the plant's description (plant_models.registry: ``states``,
``actions`` beside ``model_states``, ``model_actions``) is the one place that maps the two. Parameters are flat scalars (``Q_theta``, ``smppi_num_samples``,
``low_gain_u_theta``...) because FMI tools show and set scalars, and every one maps to one field of
:class:`~toast_controller.unit.ControllerConfig` / :class:`~toast_controller.smppi.SMPPIConfig`.
"""
from __future__ import annotations

import dataclasses
import json
import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from plant_models.registry import PlantSpec

FEEDBACK_KINDS = ("none", "low_gain", "high_gain", "toast")
TARGETS = ("up", "down")
DTYPES = ("float32", "float64")


def plant_interface(plant: str) -> "PlantSpec":
    """The registered plant's description (plant_models.registry): its ``states`` are the FMU's
    inputs (the plant FMU's outputs), its ``actions`` the FMU's action outputs, in the model's order."""
    from plant_models.registry import plant as registered_plant

    return registered_plant(plant)


# -- parameters -------------------------------------------------------------------------------------
# (name, kind, description); kind: "float", "int", "bool", "string". Per-state / per-action entries
# are expanded with the FMU's variable names.
def parameter_names(iface: "PlantSpec") -> list[tuple[str, str, str]]:
    p: list[tuple[str, str, str]] = [
        ("feedback", "string", "feedback kind: none | low_gain | high_gain | toast"),
        ("target", "string", "task target posture: up | down"),
        ("seed", "int", "seed of SMPPI's noise generator (same seed, same actions)"),
        ("dtype", "string", "SMPPI / model precision: float32 | float64"),
        ("torch_threads", "int", "torch intra-op threads set at initialisation; 0 leaves the host's setting"),
    ]
    p += [(f"Q_{s}", "float", f"TOAST state weight (diagonal of Q) for {s}") for s in iface.states]
    p += [(f"R_{a}", "float", f"TOAST action weight (diagonal of R) for {a}") for a in iface.actions]
    for kind in ("low_gain", "high_gain"):
        p += [(f"{kind}_{a}_{s}", "float", f"fixed {kind} feedback gain K[{a}, {s}]")
              for a in iface.actions for s in iface.states]
    p += [("smppi_num_samples", "int", "SMPPI samples K"), ("smppi_horizon", "int", "SMPPI horizon T (model steps)"),
          ("smppi_temperature", "float", "SMPPI temperature lambda"),
          ("smppi_perturbation_weight", "float", "SMPPI perturbation weight gamma"),
          ("smppi_action_dt", "float", "SMPPI action-integration step dt_a"),
          ("smppi_pure_noise_fraction", "float", "share of SMPPI samples drawn around zero control"),
          ("smppi_shift_nominal", "bool", "shift the nominal sequence by one step between commands")]
    for field, what in (("action_min", "lower action bound"), ("action_max", "upper action bound"),
                        ("control_min", "lower bound of the lifted control"),
                        ("control_max", "upper bound of the lifted control"),
                        ("noise_sigma", "control noise variance (diagonal of Sigma)"),
                        ("smoothness_weight", "smoothness weight (diagonal of W)")):
        p += [(f"smppi_{field}_{a}", "float", f"SMPPI {what} for {a}") for a in iface.actions]
    return p


def _diagonal(name: str, value: Any, size: int) -> list[float]:
    arr = [list(r) if isinstance(r, (list, tuple)) else r for r in value]
    if len(arr) == size and all(isinstance(v, (int, float)) for v in arr):
        return [float(v) for v in arr]
    if len(arr) == size and all(isinstance(r, list) and len(r) == size for r in arr):
        off = [arr[i][j] for i in range(size) for j in range(size) if i != j]
        if all(v == 0 for v in off):
            return [float(arr[i][i]) for i in range(size)]
    raise ValueError(f"controller config: {name} must be diagonal with {size} entries for the FMU, got {value!r}")


def parameters_from_config(iface: "PlantSpec", config: Any, target: str,
                           fixed_gain_flip: bool = False) -> dict[str, Any]:
    """FMU parameter start values from a ControllerConfig (duck-typed: no torch import needed).
    ``fixed_gain_flip``: the FMU carries the cart-pole gain flip as an export-time field (the
    native FMU's controller.bin), so a config with one is accepted; it is no parameter either way."""
    if target not in TARGETS:
        raise ValueError(f"target must be one of {', '.join(TARGETS)}, got {target!r}")
    s = config.smppi
    values: dict[str, Any] = {"feedback": config.feedback, "target": target, "seed": int(config.seed),
                              "dtype": config.dtype, "torch_threads": 0}
    for name, q in zip(iface.states, _diagonal("Q", config.Q, iface.n)):
        values[f"Q_{name}"] = q
    for name, r in zip(iface.actions, _diagonal("R", config.R, iface.m)):
        values[f"R_{name}"] = r
    for kind in ("low_gain", "high_gain"):
        K = getattr(config, kind)
        for i, a in enumerate(iface.actions):
            for j, st in enumerate(iface.states):
                values[f"{kind}_{a}_{st}"] = 0.0 if K is None else float(K[i][j])
    if getattr(config, "gain_flip_angle", None) is not None and not fixed_gain_flip:
        raise ValueError("controller config: gain_flip_angle is not exposed by the controller FMU")
    if s.noise_mu is not None:
        raise ValueError("controller config: smppi.noise_mu is not exposed by the controller FMU (zero mean only)")
    for name in ("num_samples", "horizon"):  # Int32 variables: a larger value would be truncated by the importer
        if not 1 <= int(getattr(s, name)) <= 2**31 - 1:
            raise ValueError(f"controller config: smppi.{name} = {int(getattr(s, name))} does not fit the FMU's Int32")
    values.update(smppi_num_samples=int(s.num_samples), smppi_horizon=int(s.horizon),
                  smppi_temperature=float(s.temperature), smppi_perturbation_weight=float(s.perturbation_weight),
                  smppi_action_dt=float(s.action_dt), smppi_pure_noise_fraction=float(s.pure_noise_fraction),
                  smppi_shift_nominal=bool(s.shift_nominal))
    sigma = _diagonal("smppi.noise_sigma", s.noise_sigma, iface.m)
    for i, a in enumerate(iface.actions):
        values[f"smppi_action_min_{a}"] = float(s.action_min[i])
        values[f"smppi_action_max_{a}"] = float(s.action_max[i])
        values[f"smppi_control_min_{a}"] = float(s.control_min[i])
        values[f"smppi_control_max_{a}"] = float(s.control_max[i])
        values[f"smppi_noise_sigma_{a}"] = sigma[i]
        values[f"smppi_smoothness_weight_{a}"] = float(s.smoothness_weight[i])
    return values


def config_kwargs_from_parameters(iface: "PlantSpec", values: dict[str, Any],
                                  fixed: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(ControllerConfig keyword arguments without ``smppi``, SMPPIConfig keyword arguments).

    ``fixed`` holds the export-time fields that are not parameters (dt_mpc, dt_feedback, angle_states).
    Raises ValueError naming the parameter for a bad value.
    """
    for key in ("feedback", "target", "dtype"):
        allowed = {"feedback": FEEDBACK_KINDS, "target": TARGETS, "dtype": DTYPES}[key]
        if values[key] not in allowed:
            raise ValueError(f"parameter {key} = {values[key]!r}, expected one of {', '.join(allowed)}")
    for name, v in values.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"parameter {name} = {v!r} is not finite")
    A, S = iface.actions, iface.states
    gains = {kind: tuple(tuple(float(values[f"{kind}_{a}_{s}"]) for s in S) for a in A)
             for kind in ("low_gain", "high_gain")}
    ctrl = dict(fixed)
    ctrl.update(feedback=values["feedback"], seed=int(values["seed"]), dtype=values["dtype"],
                Q=tuple(float(values[f"Q_{s}"]) for s in S), R=tuple(float(values[f"R_{a}"]) for a in A),
                low_gain=gains["low_gain"], high_gain=gains["high_gain"])
    smppi = dict(num_samples=int(values["smppi_num_samples"]), horizon=int(values["smppi_horizon"]),
                 temperature=float(values["smppi_temperature"]),
                 perturbation_weight=float(values["smppi_perturbation_weight"]),
                 action_dt=float(values["smppi_action_dt"]),
                 pure_noise_fraction=float(values["smppi_pure_noise_fraction"]),
                 shift_nominal=bool(values["smppi_shift_nominal"]))
    for field in ("action_min", "action_max", "control_min", "control_max", "noise_sigma", "smoothness_weight"):
        smppi[field] = tuple(float(values[f"smppi_{field}_{a}"]) for a in A)
    return ctrl, smppi


def fixed_fields(config: Any) -> dict[str, Any]:
    """ControllerConfig fields baked into the FMU (not parameters): periods and angle indices."""
    angles = None if config.angle_states is None else [int(i) for i in config.angle_states]
    return {"dt_mpc": float(config.dt_mpc), "dt_feedback": float(config.dt_feedback),
            "angle_states": angles, "device": "cpu"}


def config_from_json(text: str, base: Any) -> Any:
    """A ControllerConfig from a JSON object of its fields (``smppi`` a nested object), over ``base``."""
    from toast_controller.smppi import SMPPIConfig

    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"controller config JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError("controller config JSON must be an object of ControllerConfig fields")
    names = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"controller config JSON: unknown keys {unknown} (known: {sorted(names)})")
    smppi = base.smppi
    if "smppi" in data:
        s_names = {f.name for f in dataclasses.fields(SMPPIConfig)}
        bad = sorted(set(data["smppi"]) - s_names)
        if bad:
            raise ValueError(f"controller config JSON: unknown smppi keys {bad}")
        smppi = dataclasses.replace(smppi, **{k: tuple(v) if isinstance(v, list) else v
                                             for k, v in data["smppi"].items()})
    fields = {k: tuple(map(tuple, v)) if isinstance(v, list) and v and isinstance(v[0], list)
              else tuple(v) if isinstance(v, list) else v for k, v in data.items() if k != "smppi"}
    return dataclasses.replace(base, smppi=smppi, **fields)
