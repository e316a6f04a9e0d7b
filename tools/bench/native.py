"""Native (C) TOAST controller against the torch one: ms per MPC step on the shipped models.

One MPC step = SMPPI's command, x1*, the Jacobians and the Riccati gain (``ControllerUnit.step``
at an MPC instant; the C unit's ``tc_controller_step``), plus torch's SMPPI command alone. Torch
runs single-threaded (``torch.set_num_threads(1)``), in one process, on the same state. Rows: the
pendulum (K 1000, T 15) and the vehicle network (H 4, 4 x 64, K 10000, T 35, the race track's
cost). The native controller runs in several configurations on the same machine in the same
run, their steps interleaved (one step of each in turn, so load changes hit all alike):
"before" is its first forward path (rows one by one, libm's tanhf: ``set_forward(0)``),
"blocked" (blocks of 32 rows, each layer a small GEMM, libm's tanhf: ``set_forward(1)``;
bit-identical to before), "fast tanh" blocked with tc_tanh_f32 (``set_forward(2)``) with the
AVX2 kernel and with the AVX-512 one (the same bits; the two together the default), the latter
with 2 threads (the same bits), and the opt-in bf16 kernel (hidden-to-hidden matmuls on
bfloat16, float32 tanh) and int8 kernel (the first layer on int16, the hidden ones on int8, int32
sums) on 1 and 2 threads: precision trade-offs (tests/test_native_controller.py bounds them).
Ratios are between columns of the same run. ``TOAST_BENCH_NATIVE_THREADS=N`` sets the thread
count of the threaded columns (default 2). After the rounds the threaded columns run once more
each alone, paced as the scenarios call them (``paced_wall_ms``, PACED_GAP_S).
"""
from __future__ import annotations

import math
import os
import statistics
import time

import numpy as np
import torch

from toast_controller.native import NativeController, build_native_controller, kernel_available
from toast_controller.unit import ControllerConfig, build_controller

CASES = (("pendulum", np.array([math.pi, 0.0]), "up"),
         ("vehicle", np.array([11.1, 0.0, 0.0, 0.0, 0.0, 0.0]), None))
# column key, heading, set_forward mode, kernel, threads (0: the threaded count)
NATIVE = (("before", "native before (rows)", 0, "avx2", 1),
          ("blocked", "native blocked, libm tanhf", 1, "avx512", 1),
          ("fast", "native fast tanh, AVX2 kernel", 2, "avx2", 1),
          ("fast512", "fast tanh, AVX-512 (default)", 2, "avx512", 1),
          ("fast_mt", "fast, AVX-512, threads", 2, "avx512", 0),
          ("bf16", "fast, bf16 kernel", 2, "bf16", 1),
          ("bf16_mt", "fast, bf16, threads", 2, "bf16", 0),
          ("int8", "fast, int8 kernel", 2, "int8", 1),
          ("int8_mt", "fast, int8, threads", 2, "int8", 0))
REDUCED = {"bf16": "AVX512_BF16", "int8": "AVX512_VNNI"}  # the opt-in precisions, and what they need
# Paced commands: the threaded columns once more, each alone, commands back to back with a busy gap
# between them, as the scenarios call them (the engine's work between two MPC instants: about
# 10 ms of wall time in the vehicle race at twice real time, about 1 ms in the pendulum SIL). In
# the interleaved rounds a threaded unit's workers have slept through the other columns' steps,
# and on a contended host waking them costs milliseconds (docs/benchmarks.md).
PACED_GAP_S = {"pendulum": 0.001, "vehicle": 0.010}
PACED_COMMANDS = {"pendulum": 40, "vehicle": 10}


def _macs_per_command(model_path: str, K: int, T: int) -> float:
    """The network's multiply-accumulates per SMPPI command (every Linear layer, K rows, T steps)."""
    from toast_controller.model_file import load_model

    net = load_model(model_path)
    return float(sum(p.numel() for name, p in net.named_parameters() if name.endswith("weight")) * K * T)


def run(quick: bool) -> dict:
    torch.set_num_threads(1)
    threads = int(os.environ.get("TOAST_BENCH_NATIVE_THREADS", "2"))
    native = [v for v in NATIVE if v[3] not in REDUCED or kernel_available(v[3])]
    rows, notes = [], []
    cpu_figures: dict[str, dict[str, float]] = {}
    wall_figures: dict[str, dict[str, float]] = {}
    pytorch_mppi_ms: dict[str, float] = {}
    paced_figures: dict[str, dict[str, float]] = {}
    for plant, x, target in CASES:
        model = f"scenarios/library/models/{plant}_mlp.pt"
        cfg = ControllerConfig(feedback="toast", seed=1)
        py = build_controller(plant, model, cfg, target=target)
        units = {"py": py}
        for key, _, mode, kernel, n in native:
            unit = build_native_controller(plant, model, cfg, target=target)
            unit.set_forward(mode)
            unit.set_kernel(kernel)
            unit.set_threads(n or threads)
            units[key] = unit
        K, T = py.config.smppi.num_samples, py.config.smppi.horizon
        reps = (3 if quick else 10) if plant == "pendulum" else (2 if quick else 5)
        clock = {key: 0 for key in units}
        times: dict[str, list[float]] = {key: [] for key in units}
        cpu: dict[str, list[float]] = {key: [] for key in units}
        for unit in units.values():
            unit.reset(0.0, x)
        theirs = pytorch_mppi_command(py)
        # torch's SMPPI command alone and pytorch_mppi's, timed in the same rounds as the units (on
        # the torch unit's augmented start state, there once it has stepped), so the machine's load
        # and speed state (it moves between a fast and a slow one) touch all alike
        commands = {"torch_command": lambda x0: py.smppi.command(x0), "pytorch_mppi": lambda x0: theirs(x0.float())}
        command_ms: dict[str, list[float]] = {key: [] for key in commands}
        for rep in range(reps + 1):  # the first round: a warm-up (first-call costs)
            for key, unit in units.items():
                t0, c0 = time.perf_counter(), time.process_time()
                unit.step(clock[key] * 0.1, x)  # every call is an MPC instant
                clock[key] += 1
                if rep:
                    times[key].append((time.perf_counter() - t0) * 1e3)
                    cpu[key].append((time.process_time() - c0) * 1e3)
            x0 = torch.as_tensor(py._x0_rollout, dtype=torch.float64)
            for key, fn in commands.items():
                with torch.inference_mode():
                    t = _timed(lambda: fn(x0))
                if rep:
                    command_ms[key].append(t)
        ms = {key: statistics.median(v) for key, v in times.items()}
        paced = {key: paced_ms(units[key], x, clock[key], PACED_GAP_S[plant], 3 if quick else PACED_COMMANDS[plant])
                 for key, *_, n in native if n == 0}
        paced_figures[plant] = {key: round(v, 2) for key, v in paced.items()}
        notes.append(f"{plant}: wall ms per step, paced ({PACED_GAP_S[plant] * 1e3:g} ms busy gap, the threaded columns "
                     "alone, median): " + ", ".join(f"{key} {v:.2f}" for key, v in paced.items()))
        # the process's CPU time per step: on a shared machine it leaves out the time other jobs
        # held the core (meaningful for the one-thread columns only: it sums all threads, and a
        # worker's time may be credited a step late, so quick runs can show CPU above wall)
        cpu_ms = {key: round(statistics.median(v), 2) for key, v in cpu.items()}
        one_thread = ["py"] + [key for key, _, _, _, n in native if n == 1]
        notes.append(f"{plant}: CPU ms per step (median; one-thread columns): " +
                     ", ".join(f"{key} {cpu_ms[key]}" for key in one_thread))
        cpu_figures[plant] = cpu_ms
        wall_figures[plant] = {key: round(v, 2) for key, v in ms.items()}
        t_cmd, t_theirs = (statistics.median(command_ms[key]) for key in ("torch_command", "pytorch_mppi"))
        row = [f"{plant} K={K} T={T}", round(t_cmd, 2), round(t_theirs, 2), round(ms["py"], 2)]
        row += [round(ms[key], 2) for key, *_ in native]
        best = min((key for key, *_ in native), key=lambda k: ms[k])
        row += [round(ms["py"] / ms["blocked"], 2), round(ms["py"] / ms["fast512"], 2), round(ms["py"] / ms[best], 2),
                best, round(ms["before"] / ms["fast"], 2), round(ms["fast"] / ms["fast512"], 2),
                round(ms["fast512"] / ms["fast_mt"], 2)]
        for reduced in REDUCED:
            if reduced in ms:
                row += [round(ms["fast512"] / ms[reduced], 2), round(ms[reduced] / ms[f"{reduced}_mt"], 2)]
        row += [round(t_theirs / ms["fast512"], 2), round(t_theirs / ms[best], 2)]
        rows.append(row)
        pytorch_mppi_ms[plant] = round(t_theirs, 2)
        macs = _macs_per_command(model, K, T)
        notes.append(f"{plant}: {macs / 1e9:.3g} GMAC per command; " + ", ".join(
            f"{key} {macs / ms[key] / 1e6:.1f} GMAC/s" for key, *_ in native if key not in ("before", "blocked")))
    columns = ["case", "torch SMPPI command", "pytorch_mppi command", "torch MPC step"] + [head for _, head, *_ in native]
    columns += ["torch / native blocked", "torch / native default", "torch / native best", "best",
                "before / fast", "AVX2 / AVX-512", f"default / {threads} threads"]
    for reduced, needs in REDUCED.items():
        if kernel_available(reduced):
            columns += [f"default / {reduced}", f"{reduced} / {reduced} {threads} threads"]
        else:
            notes.append(f"{reduced} columns left out: this CPU has no {needs}")
    columns += ["pytorch_mppi command / native default MPC step", "pytorch_mppi command / native best MPC step"]
    return {"title": "ms per MPC step, native C vs torch (torch 1 thread; native as each column says)",
            "columns": columns, "rows": rows, "notes": notes + _fmu_notes(quick),
            "wall_ms": wall_figures, "cpu_ms": cpu_figures, "paced_wall_ms": paced_figures, "pytorch_mppi_command_ms": pytorch_mppi_ms, "threads": threads, "load_average": os.getloadavg()}


def pytorch_mppi_command(py) -> object:
    """pytorch_mppi's SMPPI on the torch unit's own model, cost, K, T and noise: its ``command`` on
    the same augmented start state. Its cost is called per step on K rows, so the race cost's
    per-horizon-step discount (which needs all T*K rows at once) is left out: the same arithmetic
    but for one multiply per row."""
    import dataclasses

    from pytorch_mppi import SMPPI as TheirSMPPI  # benchmark-only dependency

    from toast_controller.costs import VehicleCost

    cfg, dyn, cost = py.config.smppi, py.smppi.dynamics, py.smppi.running_cost
    if isinstance(cost, VehicleCost):
        cost = dataclasses.replace(cost, horizon=None)
    ctl = TheirSMPPI(
        lambda x, a: dyn(x, a), lambda x, a: cost(x, a), dyn.state_dim, torch.tensor(cfg.noise_covariance(), dtype=torch.float32),
        num_samples=cfg.num_samples, horizon=cfg.horizon, lambda_=cfg.temperature,
        u_min=torch.tensor(cfg.control_min), u_max=torch.tensor(cfg.control_max),
        action_min=torch.tensor(cfg.action_min), action_max=torch.tensor(cfg.action_max),
        w_action_seq_cost=cfg.smoothness_weight[0], delta_t=cfg.action_dt)
    return ctl.command


def paced_ms(unit: NativeController, x: np.ndarray, clock: int, gap_s: float, commands: int) -> float:
    """Median wall ms of ``commands`` MPC steps of one unit, each after ``gap_s`` of busy waiting
    (the caller's own work between two MPC instants; sleeping instead would leave the core idle,
    which the engine never does)."""
    ms = []
    for i in range(commands + 1):  # the first: the workers wake from the interleaved rounds
        end = time.perf_counter() + gap_s
        while time.perf_counter() < end:
            pass
        t0 = time.perf_counter()
        unit.step((clock + i) * 0.1, x)
        if i:
            ms.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ms)


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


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
