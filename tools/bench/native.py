"""Native (C) TOAST controller against the torch one: ms per MPC step on the shipped models.

One MPC step = SMPPI's command, x1*, the Jacobians and the Riccati gain (``ControllerUnit.step``
at an MPC instant; the C unit's ``tc_controller_step``), plus torch's SMPPI command alone. Both
run single-threaded (the C library has no threads; torch gets ``torch.set_num_threads(1)``), in
one process, on the same state. Rows: the pendulum (K 1000, T 15) and the vehicle network
(H 4, 4 x 64, K 10000, T 35, the race track's cost). The native controller runs twice on the
same machine in the same run three times: "before" is its first forward path (rows one by one,
libm's tanhf: ``set_forward(0)``), "blocked" (blocks of 32 rows, each layer a small GEMM, libm's
tanhf: ``set_forward(1)``; bit-identical to before), "fast tanh" blocked with tc_tanh_f32 (the
default, ``set_forward(2)``).
"""
from __future__ import annotations

import math
import statistics
import time

import numpy as np
import torch

from toast_controller.native import build_native_controller
from toast_controller.unit import ControllerConfig, build_controller

CASES = (("pendulum", np.array([math.pi, 0.0]), "up"),
         ("vehicle", np.array([11.1, 0.0, 0.0, 0.0, 0.0, 0.0]), None))


def _time(fn, reps: int) -> float:
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(out)


def run(quick: bool) -> dict:
    torch.set_num_threads(1)
    rows = []
    for plant, x, target in CASES:
        model = f"scenarios/library/models/{plant}_mlp.pt"
        cfg = ControllerConfig(feedback="toast", seed=1)
        py = build_controller(plant, model, cfg, target=target)
        nat = build_native_controller(plant, model, cfg, target=target)
        nat.set_forward(1)
        before = build_native_controller(plant, model, cfg, target=target)
        before.set_forward(0)
        fast = build_native_controller(plant, model, cfg, target=target)
        fast.set_forward(2)
        K, T = py.config.smppi.num_samples, py.config.smppi.horizon
        reps = (3 if quick else 10) if plant == "pendulum" else (2 if quick else 5)
        clock = {"py": 0, "nat": 0, "before": 0, "fast": 0}
        py.reset(0.0, x)
        nat.reset(0.0, x)
        before.reset(0.0, x)
        fast.reset(0.0, x)

        def mpc_step(unit, key):
            def go():
                unit.step(clock[key] * 0.1, x)  # every call is an MPC instant
                clock[key] += 1
            return go

        mpc_step(py, "py")()  # warm-up (first-call costs)
        mpc_step(nat, "nat")()
        mpc_step(before, "before")()
        mpc_step(fast, "fast")()
        t_py = _time(mpc_step(py, "py"), reps)
        t_before = _time(mpc_step(before, "before"), reps)
        t_nat = _time(mpc_step(nat, "nat"), reps)
        t_fast = _time(mpc_step(fast, "fast"), reps)
        x0 = torch.as_tensor(py._x0_rollout, dtype=torch.float64)
        t_cmd = _time(lambda: py.smppi.command(x0), reps)
        rows.append([f"{plant} K={K} T={T}", round(t_cmd, 2), round(t_py, 2), round(t_before, 2), round(t_nat, 2),
                     round(t_fast, 2), round(t_py / t_nat, 2), round(t_before / t_nat, 2), round(t_before / t_fast, 2)])
    return {"title": "ms per MPC step, native C vs torch (1 thread each)",
            "columns": ["case", "torch SMPPI command", "torch MPC step", "native before (rows)",
                        "native blocked (libm tanhf)", "native blocked + fast tanh (default)", "torch / native blocked",
                        "before / blocked", "before / fast tanh"],
            "rows": rows, "notes": _fmu_notes(quick)}


def _fmu_notes(quick: bool) -> list[str]:
    """The native controller FMU's doStep (FMI 3 through fmpy's ctypes calls, pendulum, default
    parameters): median ms at an MPC instant (SMPPI + gain) and at a feedback-only step."""
    import tempfile
    from pathlib import Path

    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    from toast_controller.export.native_fmu import build_native_controller_fmu

    with tempfile.TemporaryDirectory() as tmp:
        path = build_native_controller_fmu("scenarios/library/models/pendulum_mlp.pt", "pendulum",
                                           Path(tmp) / "c.fmu")
        md = read_model_description(str(path))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        f = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(path), unzipdir=str(Path(tmp) / "x")),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
        f.instantiate()
        f.enterInitializationMode()
        f.exitInitializationMode()
        f.setFloat64([vr["theta"], vr["theta_dot"]], [math.pi, 0.0])
        mpc, fb = [], []
        for k in range(100 if quick else 300):
            t0 = time.perf_counter()
            f.doStep(k * 0.01, 0.01)
            (mpc if k % 10 == 0 else fb).append((time.perf_counter() - t0) * 1e3)
        f.terminate()
        f.freeInstance()
    return [f"native controller FMU (FMI 3, pendulum K=1000 T=15, via fmpy): doStep {statistics.median(mpc):.2f} ms "
            f"at an MPC instant, {statistics.median(fb) * 1e3:.0f} us at a feedback-only step (medians)"]
