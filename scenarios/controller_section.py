"""The scenario's ``[controller]`` table checked whole at load time, and turned into the
controller's configuration.

Why at load: a run must never start and then stop at its first step (or, worse, at its first MPC
update) because of a typo or a weight the Riccati solver cannot use. ``check`` runs when a
scenario is parsed and again when ``--controller`` picks another kind; it builds the very
ControllerConfig the engine will build, loads the model file against the plant's expectation
(state and action names, dt, history), and checks the fixed gains and the TOAST weights.
"""
from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from scenarios.errors import UsageError

if TYPE_CHECKING:
    from scenarios.scenario_file import Scenario

SMPPI_CONTROLLERS = ("none", "low_gain", "high_gain", "toast")
PYTHON_CONTROLLERS = ("constant", "pd")
CONTROLLERS = SMPPI_CONTROLLERS + PYTHON_CONTROLLERS
# [controller] implementation: the SMPPI kinds in Python (toast_controller.unit) or in C
# (toast_controller.native, the library under the native controller FMU)
IMPLEMENTATIONS = ("python", "native")
ENGINE_OWNED = ("feedback", "seed", "smppi", "dt_feedback")  # set by the engine, not the table
# SMPPI's sizes (docs/engine.md "Limits"): K and T as SMPPIConfig and the controller FMU take them
# (toast_controller.config MAX_NUM_SAMPLES, MAX_HORIZON), and the memory they cost at most
MAX_SMPPI_BYTES = 2 << 30  # smppi_bytes: the rollout buffers and one model call's activations, 2 GiB


def smppi_bytes(num_samples: int, horizon: int, n: int, m: int, history: int, widths: int) -> int:
    """What SMPPI allocates for K samples over T steps, float64 (the larger precision) throughout:
    per sample and horizon step the noise, the actions (two layouts) and their differences (4 m)
    and the rolled-out state window ((n + m) x history, an upper bound of the model's input), plus
    per sample one model call's activations (``widths``: the features, the hidden layers and the
    predicted outputs, summed). toast_controller/smppi.py and the C library's buffers are these."""
    return 8 * num_samples * (horizon * (4 * m + (n + m) * history) + widths)


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def controller_config(sc: "Scenario", kind: str, seed: int) -> Any:
    """The ControllerConfig of an SMPPI-family ``kind``: the table's fields over the plant's
    SMPPI settings (single fields override, so a partial table never inherits another plant's
    bounds); the feedback period is the scenario's step. UsageError naming the key otherwise."""
    from toast_controller.config import MAX_HORIZON, MAX_NUM_SAMPLES, ControllerConfig, SMPPIConfig, plant_smppi

    params = dict(sc.controller.parameters)
    where = f"{sc.path}: controller.parameters"
    known = {f.name for f in dataclasses.fields(ControllerConfig)}
    smppi_raw = params.pop("smppi", {})
    if not isinstance(smppi_raw, dict):
        raise UsageError(f"{where}.smppi: must be a table")
    smppi_known = {f.name for f in dataclasses.fields(SMPPIConfig)}
    for k in smppi_raw:
        if k not in smppi_known:
            raise UsageError(f"{where}.smppi.{k}: unknown key (known: {', '.join(sorted(smppi_known))})")
    for k in params:
        if k not in known or k in ENGINE_OWNED:
            raise UsageError(f"{where}.{k}: unknown or engine-owned key (known: "
                             f"{', '.join(sorted(known - set(ENGINE_OWNED)))})")
    for key, limit in (("num_samples", MAX_NUM_SAMPLES), ("horizon", MAX_HORIZON)):  # named by their key
        value = smppi_raw.get(key)
        if isinstance(value, int) and not isinstance(value, bool) and not 1 <= value <= limit:
            raise UsageError(f"{where}.smppi.{key}: must be 1..{limit}, got {value}")
    try:
        smppi = plant_smppi(sc.plant_spec, **{k: _tuples(v) for k, v in smppi_raw.items()})
        config = ControllerConfig(feedback=kind, seed=seed % (2**31), dt_feedback=sc.step, smppi=smppi,
                                  **{k: _tuples(v) for k, v in params.items()})
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{where}: {exc}") from None
    return config


def check(sc: "Scenario", kind: str) -> None:
    """Everything about running ``sc`` with controller ``kind`` that can be known before the run."""
    spec, ct = sc.plant_spec, sc.controller
    where = f"{sc.path}: controller"
    if kind not in CONTROLLERS:
        raise UsageError(f"{where}.kind: unknown controller {kind!r} (known: {', '.join(CONTROLLERS)})")
    if kind == "constant":
        if ct.value and len(ct.value) != spec.m:
            raise UsageError(f"{where}.value: needs {spec.m} number(s) ({', '.join(spec.actions)}), got {len(ct.value)}")
        return
    if kind == "pd":
        if len(ct.kp) != spec.n:
            raise UsageError(f"{where}.kp: needs {spec.n} gains ({', '.join(spec.states)}), got {len(ct.kp)}"
                             + ("" if ct.kp else ": controller 'pd' needs gains"))
        return
    if ct.model is None:
        raise UsageError(f"{where}.model: missing: controller {kind!r} needs a trained model file")
    from toast_controller.config import with_plant_defaults

    config = with_plant_defaults(controller_config(sc, kind, 0), spec)
    for name in ("low_gain", "high_gain"):
        gain = getattr(config, name)
        if gain is None:
            continue
        K = _numbers(f"{where}.parameters.{name}", gain)
        if K.shape != (spec.m, spec.n) or not np.all(np.isfinite(K)):
            raise UsageError(f"{where}.parameters.{name}: must be {spec.m} x {spec.n} finite numbers (actions "
                             f"{', '.join(spec.actions)} x states {', '.join(spec.states)}), got {np.asarray(gain).tolist()}")
    if kind == "toast":
        _check_weights(where, config.Q, config.R, spec.n, spec.m)
    widths, history = _check_model(sc, config)
    need = smppi_bytes(config.smppi.num_samples, config.smppi.horizon, len(spec.model_states), spec.m, history,
                       widths)
    if need > MAX_SMPPI_BYTES:
        raise UsageError(f"{where}.parameters.smppi: num_samples = {config.smppi.num_samples} over horizon = "
                         f"{config.smppi.horizon} needs about {need / 2**30:.1f} GiB, more than "
                         f"{MAX_SMPPI_BYTES / 2**30:g} GiB (num_samples x horizon too large)")
    if ct.implementation == "native":
        _check_native(where, config, spec, ct.native_kernel)


def _check_native(where: str, config: Any, spec: Any, kernel: str = "avx512") -> None:
    """What the C controller (toast_controller/native.py) cannot take of a configuration."""
    from toast_controller.native import INITIAL_ACTIONS, kernel_available

    needs = {"bf16": "AVX512_BF16", "int8": "AVX512_VNNI"}
    if kernel in needs and not kernel_available(kernel):
        raise UsageError(f"{where}.native.kernel: \"{kernel}\" needs a CPU with {needs[kernel]}, which this one lacks")
    # parameters.dtype: float32 or float64 (ControllerConfig checked it), both run natively
    if spec.initial_action not in INITIAL_ACTIONS:
        raise UsageError(f"{where}.implementation: the native controller has no initial action "
                         f"{spec.initial_action!r} (the {spec.name}'s)")


def _numbers(key: str, value: Any) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise UsageError(f"{key}: must be numbers (a list, or a list of rows), got {value!r}") from None


def _check_weights(where: str, Q: Any, R: Any, n: int, m: int) -> None:
    """TOAST's Riccati equation needs Q symmetric positive semi-definite and R positive definite."""
    for name, value, size, strict in (("Q", Q, n, False), ("R", R, m, True)):
        arr = _numbers(f"{where}.parameters.{name}", value)
        if arr.ndim == 1 and arr.size == size:
            arr = np.diag(arr)
        if arr.shape != (size, size) or not np.all(np.isfinite(arr)):
            raise UsageError(f"{where}.parameters.{name}: must be {size} diagonal entries or a {size}x{size} "
                             f"matrix of finite numbers, got {np.asarray(value).tolist()}")
        if not np.allclose(arr, arr.T, rtol=0, atol=1e-12 * max(1.0, float(np.abs(arr).max()))):
            raise UsageError(f"{where}.parameters.{name}: must be symmetric, got {arr.tolist()}")
        low = float(np.linalg.eigvalsh(arr).min())
        if (strict and low <= 0) or (not strict and low < -1e-12 * max(1.0, float(np.abs(arr).max()))):
            what = "positive definite" if strict else "positive semi-definite"
            raise UsageError(f"{where}.parameters.{name}: must be {what} (smallest eigenvalue {low:g})")


def _check_model(sc: "Scenario", config: Any) -> tuple[int, int]:
    """The model file loads and fits the plant (names, dt = the MPC period, history). The native
    implementation checks the record file its controller will load (cached: no torch then). The
    model's layer widths summed (features, hidden, predicted: one call's activations per sample) and
    its history."""
    import tempfile

    from toast_controller.model_expectation import ModelExpectation, ModelFileError, check_expectation

    spec = sc.plant_spec
    expect = ModelExpectation(state_names=spec.model_states, action_names=spec.model_actions, dt=config.dt_mpc,
                              history=spec.model_history)
    try:
        if sc.controller.implementation == "native":
            from toast_controller.export.native_weights import weights_spec
            from toast_controller.native import model_weights

            with tempfile.TemporaryDirectory(prefix="toast_check_") as tmp:
                wspec = weights_spec(model_weights(sc.controller.model, tmp))
            check_expectation(sc.controller.model, wspec, expect)
            return sum(wspec.widths), wspec.history
        from toast_controller.model_file import load_model

        mspec = load_model(sc.controller.model, expect, dtype=config.torch_dtype).spec
        return len(mspec.features) + sum(mspec.hidden) + len(mspec.predicted), mspec.history
    except (ModelFileError, OSError) as exc:
        raise UsageError(f"{sc.path}: controller.model: {exc}") from None
