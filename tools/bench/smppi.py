"""SMPPI command latency: ours against pytorch_mppi's SMPPI on the same dynamics, in one process.

Rows: the pendulum (K=1000, T=15) with the analytic model and with a network of the paper's
shape ([sin th, cos th, th_dot, u] -> 32 tanh -> 32 tanh -> residual), and a vehicle-sized network
(K=10000, T=35, input a history of H=4 (vx, vy, r, steer, v_des) pairs -> 4 x 64 tanh -> residual
on (vx, vy, r)). Weights are fixed and seeded (this measures speed, not model quality).

Each network exists twice with the same weights: as the ``torch.nn.Sequential`` a user would hand
to pytorch_mppi, and as ``FusedMLP`` (preallocated buffers, ``torch.addmm`` + in-place tanh, the
history window kept in place). ``speedup_vs_pytorch_mppi`` = pytorch_mppi's ms with the plain
module / our ms with ours; the "same callable" column gives pytorch_mppi the fused model too, which
isolates the controller's own overhead. GMAC/s counts the network's multiply-accumulates per
command; the matmul peak runs the same addmm shapes without the rest (the practical ceiling).
The full run (not ``--quick``) adds the analytic pendulum with ``torch.compile`` on both sides
(ours: ``SMPPI(..., compile_rollout=True)``, the whole horizon loop; pytorch_mppi: its
``compile()``, the per-step dynamics and cost).
``TOAST_BENCH_THREADS=N`` sets torch's thread count (default: torch's, i.e. all cores).
"""
from __future__ import annotations

import math
import os
import statistics
import time

import numpy as np
import torch

from toast_controller.costs import PendulumCost
from toast_controller.dynamics import PendulumDynamics
from toast_controller.smppi import SMPPI, SMPPIConfig


def _weights(sizes: list[int], seed: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for n_in, n_out in zip(sizes[:-1], sizes[1:]):
        bound = 1.0 / math.sqrt(n_in)
        w = (torch.rand(n_out, n_in, generator=g) * 2 - 1) * bound
        b = (torch.rand(n_out, generator=g) * 2 - 1) * bound
        out.append((w, b))
    out[-1] = (out[-1][0] * 0.05, out[-1][1] * 0.0)  # small residuals keep rollouts bounded
    return out


def _sequential(weights) -> torch.nn.Sequential:
    layers: list[torch.nn.Module] = []
    for i, (w, b) in enumerate(weights):
        lin = torch.nn.Linear(w.shape[1], w.shape[0])
        with torch.no_grad():
            lin.weight.copy_(w)
            lin.bias.copy_(b)
        layers.append(lin)
        if i < len(weights) - 1:
            layers.append(torch.nn.Tanh())
    return torch.nn.Sequential(*layers).requires_grad_(False)


def _macs(weights) -> int:
    return sum(w.shape[0] * w.shape[1] for w, _ in weights)


class FusedMLP:
    """tanh MLP with preallocated activations: h = tanh(addmm(b, h, W^T)) in place per layer."""

    def __init__(self, weights) -> None:
        self.wt = [w.t().contiguous() for w, _ in weights]
        self.b = [b.clone() for _, b in weights]
        self._bufs: dict[int, list[torch.Tensor]] = {}

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        bufs = self._bufs.get(z.shape[0])
        if bufs is None:
            bufs = [torch.empty(z.shape[0], wt.shape[1]) for wt in self.wt]
            self._bufs = {z.shape[0]: bufs}
        h = z
        for i, (wt, b, out) in enumerate(zip(self.wt, self.b, bufs)):
            torch.addmm(b, h, wt, out=out)
            if i < len(self.wt) - 1:
                out.tanh_()
            h = out
        return h


class PendulumNet:
    """Residual pendulum network, state [theta, theta_dot], input [sin th, cos th, th_dot, u]."""

    state_dim, action_dim, dt = 2, 1, 0.1

    def __init__(self, mlp) -> None:
        self.mlp = mlp

    def __call__(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        th = x[:, :1]
        z = torch.cat((torch.sin(th), torch.cos(th), x[:, 1:2], a), dim=1)
        return x + self.mlp(z)


class VehicleHistoryNet:
    """Vehicle-sized residual network with an H-step history carried in an augmented state.

    State ``[x_t, x_{t-1}, a_{t-1}, ..., x_{t-H+1}, a_{t-H+1}]`` (x = (vx, vy, r), a = (steer,
    v_des)); input ``[x_t, a_t, x_{t-1}, a_{t-1}, ...]``; next state the shifted window with
    ``x_{t+1} = x_t + net(input)``.
    """

    action_dim, dt = 2, 0.1

    def __init__(self, mlp, history: int = 4, nx: int = 3) -> None:
        self.mlp, self.H, self.nx = mlp, history, nx
        self.state_dim = nx + (history - 1) * (nx + 2)

    def __call__(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        nx = self.nx
        z = torch.cat((x[:, :nx], a, x[:, nx:]), dim=1)  # [x_t, a_t, x_{t-1}, a_{t-1}, ...]
        dx = self.mlp(z)
        return torch.cat((x[:, :nx] + dx, z[:, : self.state_dim - nx]), dim=1)


class FusedVehicleHistoryNet:
    """``VehicleHistoryNet`` computed without concatenations: the first layer's weight is split
    into the columns that multiply the augmented state and those that multiply the action, and the
    shifted window is written into a preallocated output (returned; overwritten next call)."""

    action_dim, dt = 2, 0.1

    def __init__(self, weights, history: int = 4, nx: int = 3) -> None:
        self.H, self.nx = history, nx
        self.state_dim = nx + (history - 1) * (nx + 2)
        w1, b1 = weights[0]
        # input order [x_t, a_t, rest]; state order [x_t, rest]
        self.w1x = torch.cat((w1[:, :nx], w1[:, nx + 2 :]), dim=1).t().contiguous()
        self.w1a = w1[:, nx : nx + 2].t().contiguous()
        self.b1 = b1.clone()
        self.rest = FusedMLP(weights[1:])
        self._buf: tuple[torch.Tensor, torch.Tensor] | None = None

    def __call__(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        K, nx = x.shape[0], self.nx
        if self._buf is None or self._buf[0].shape[0] != K:
            self._buf = (torch.empty(K, self.w1x.shape[1]), torch.empty(K, self.state_dim))
        h, out = self._buf
        torch.addmm(self.b1, x, self.w1x, out=h)
        h.addmm_(a, self.w1a).tanh_()
        dx = self.rest(h)
        torch.add(x[:, :nx], dx, out=out[:, :nx])
        out[:, nx : 2 * nx].copy_(x[:, :nx])
        out[:, 2 * nx : 2 * nx + 2].copy_(a)
        out[:, 2 * nx + 2 :].copy_(x[:, nx : self.state_dim - nx - 2])
        return out


class HoldDynamics:
    """x_{t+1} = x_t: a model that costs nothing, so a row with it times the controller alone."""

    action_dim, dt = 2, 0.1

    def __init__(self, state_dim: int) -> None:
        self.state_dim = state_dim

    def __call__(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return x


def vehicle_cost(x: torch.Tensor, a: torch.Tensor | None = None) -> torch.Tensor:
    """Speed tracking at 11 m/s with small lateral motion (a representative running cost)."""
    c = (x[:, 0] - 11.0).square_()
    c.addcmul_(x[:, 1], x[:, 1], value=10.0)
    return c.addcmul_(x[:, 2], x[:, 2])


def _check_same_function(fast, plain) -> None:
    """Both implementations must be the same model, or the comparison means nothing."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, fast.state_dim, generator=g)
    a = torch.randn(64, fast.action_dim, generator=g)
    with torch.inference_mode():
        torch.testing.assert_close(fast(x, a).clone(), plain(x, a), rtol=1e-5, atol=1e-6)


def _matmul_peak(weights, rows: int, steps: int, reps: int) -> float:
    """GMAC/s of the network's addmm shapes alone (no tanh, no controller)."""
    wts = [w.t().contiguous() for w, _ in weights]
    bs = [b for _, b in weights]
    ins = [torch.randn(rows, wt.shape[0]) for wt in wts]
    outs = [torch.empty(rows, wt.shape[1]) for wt in wts]
    macs = rows * steps * _macs(weights)
    times = []
    for _ in range(reps + 1):
        t0 = time.perf_counter()
        for _ in range(steps):
            for h, wt, b, o in zip(ins, wts, bs, outs):
                torch.addmm(b, h, wt, out=o)
        times.append(time.perf_counter() - t0)
    return macs / statistics.median(times[1:]) / 1e9


def _time_commands(command, x0, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        command(x0)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def _compare(name, dyn_ours, dyn_plain, cost, cfg, x0, reps, macs_per_step=None, compiled=False):
    """One row: both controllers get K and T from ``cfg``, so they cannot be sized differently."""
    from pytorch_mppi import SMPPI as TheirSMPPI  # benchmark-only dependency

    K, T = cfg.num_samples, cfg.horizon

    if compiled:  # both sides use torch.compile: ours on the horizon loop, theirs its compile()
        import torch._dynamo as dynamo

        # both sides trace the same model code with different strides: room for all variants
        dynamo.config.cache_size_limit = max(dynamo.config.cache_size_limit, 64)
    ours = SMPPI(dyn_ours, cost, None, cfg, generator=torch.Generator().manual_seed(0), compile_rollout=compiled)

    def theirs_for(dyn):
        ctl = TheirSMPPI(
            dyn, lambda x, a: cost(x, a), dyn.state_dim, torch.diag(torch.tensor(cfg.noise_sigma)),
            num_samples=K, horizon=T, lambda_=cfg.temperature, u_min=torch.tensor(cfg.control_min),
            u_max=torch.tensor(cfg.control_max), action_min=torch.tensor(cfg.action_min),
            action_max=torch.tensor(cfg.action_max), w_action_seq_cost=cfg.smoothness_weight[0],
            delta_t=cfg.action_dt,
        )
        if compiled:
            ctl.compile(dynamic=False)
        return lambda x: ctl.command(x)

    theirs_plain = theirs_for(dyn_plain)
    theirs_same = theirs_for(dyn_ours) if dyn_plain is not dyn_ours and not compiled else theirs_plain
    timings = {"ours": [], "theirs": [], "theirs_same": []}
    fns = {"ours": ours.command, "theirs": theirs_plain, "theirs_same": theirs_same}
    with torch.inference_mode():
        for fn in fns.values():  # warm-up
            _time_commands(fn, x0, 2)
        block = max(1, reps // 4)
        for _ in range(4):  # interleaved blocks: shared-machine load affects all alike
            for key, fn in fns.items():
                if key == "theirs_same" and theirs_same is theirs_plain:
                    continue
                timings[key] += _time_commands(fn, x0, block)
    if theirs_same is theirs_plain:
        timings["theirs_same"] = timings["theirs"]
    med = {k: statistics.median(v) for k, v in timings.items()}
    row = {
        "case": name, "K": K, "T": T,
        "ours_ms": med["ours"], "pytorch_mppi_ms": med["theirs"],
        "speedup_vs_pytorch_mppi": med["theirs"] / med["ours"],
        "pytorch_mppi_same_callable_ms": med["theirs_same"],
        "speedup_same_callable": med["theirs_same"] / med["ours"],
    }
    if macs_per_step is not None:
        row["ours_gmacs"] = K * T * macs_per_step / (med["ours"] * 1e-3) / 1e9
    return row


def _native_row(reps: int) -> dict:
    """The shipped vehicle model with the race's cost (scenarios/library/models/vehicle_mlp.pt,
    K 10000, T 35): the native C controller's MPC step (SMPPI plus x1*, the Jacobians and the
    Riccati gain; float32, its default kernel, one thread) against pytorch_mppi's command alone on
    the torch unit's model and cost (tools/bench/native.py builds both), interleaved; and the opt-in
    int8 kernel on two threads, paced as the race calls it (``int8_2_threads_paced_ms``)."""
    from tools.bench.native import PACED_GAP_S, paced_ms, pytorch_mppi_command

    from toast_controller.native import build_native_controller, kernel_available
    from toast_controller.unit import ControllerConfig, build_controller

    model, cfg = "scenarios/library/models/vehicle_mlp.pt", ControllerConfig(feedback="toast", seed=1)
    x = np.array([11.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    py = build_controller("vehicle", model, cfg, target=None)
    ours = build_native_controller("vehicle", model, cfg, target=None)
    ours.set_threads(1)
    py.reset(0.0, x)
    ours.reset(0.0, x)
    py.step(0.0, x)  # the torch unit's augmented start state, which pytorch_mppi starts from
    theirs = pytorch_mppi_command(py)
    x0 = torch.as_tensor(py._x0_rollout, dtype=torch.float32)
    t_ours, t_theirs = [], []
    for rep in range(reps + 1):  # the first round: a warm-up
        t0 = time.perf_counter()
        ours.step(rep * 0.1, x)
        t1 = time.perf_counter()
        with torch.inference_mode():
            theirs(x0)
        t2 = time.perf_counter()
        if rep:
            t_ours.append((t1 - t0) * 1e3)
            t_theirs.append((t2 - t1) * 1e3)
    row = {"case": "vehicle, shipped model: native C MPC step (float32, 1 thread)", "K": 10000, "T": 35,
           "ours_ms": statistics.median(t_ours), "pytorch_mppi_ms": statistics.median(t_theirs)}
    row["speedup_vs_pytorch_mppi"] = row["pytorch_mppi_ms"] / row["ours_ms"]
    if kernel_available("int8"):
        fast = build_native_controller("vehicle", model, cfg, target=None)
        fast.set_kernel("int8")
        fast.set_threads(2)
        fast.reset(0.0, x)
        row["int8_2_threads_paced_ms"] = paced_ms(fast, x, 0, PACED_GAP_S["vehicle"], max(4, 2 * reps))
    return row


def run(quick: bool) -> dict:
    if os.environ.get("TOAST_BENCH_THREADS"):
        torch.set_num_threads(int(os.environ["TOAST_BENCH_THREADS"]))
    threads = torch.get_num_threads()
    reps = 8 if quick else 40
    rows = []
    pend_cfg = SMPPIConfig(num_samples=1000, horizon=15)
    x_pend = torch.tensor([math.pi, 0.0])

    analytic = PendulumDynamics(dt=0.1)
    rows.append(_compare("pendulum analytic (RK4, 2 substeps)", analytic, analytic,
                         PendulumCost(), pend_cfg, x_pend, reps))

    if not quick:  # compiling takes about a minute per controller on 2 cores
        rows.append(_compare("pendulum analytic, torch.compile both", analytic, analytic,
                             PendulumCost(), pend_cfg, x_pend, reps, compiled=True))

    pw = _weights([4, 32, 32, 2], seed=1)
    _check_same_function(PendulumNet(FusedMLP(pw)), PendulumNet(_sequential(pw)))
    pmacs = _macs(pw)
    rows.append(_compare("pendulum network 2x32", PendulumNet(FusedMLP(pw)),
                         PendulumNet(_sequential(pw)), PendulumCost(), pend_cfg, x_pend, reps, pmacs))
    rows[-1]["matmul_peak_gmacs"] = _matmul_peak(pw, 1000, 15, reps)

    vw = _weights([20, 64, 64, 64, 64, 3], seed=2)
    vmacs = _macs(vw)
    veh_cfg = SMPPIConfig(
        num_samples=10000, horizon=35, action_min=(-0.5, 0.0), action_max=(0.5, 20.0),
        control_min=(-0.5, -5.0), control_max=(0.5, 5.0), noise_sigma=(0.01, 1.0), temperature=1.0,
        smoothness_weight=(1.0, 1.0), pure_noise_fraction=0.0,
    )
    dyn_f, dyn_p = FusedVehicleHistoryNet(vw), VehicleHistoryNet(_sequential(vw))
    _check_same_function(dyn_f, dyn_p)
    x_veh = torch.zeros(dyn_f.state_dim)
    x_veh[0] = 10.0
    rows.append(_compare("vehicle network H=4, 4x64", dyn_f, dyn_p, vehicle_cost, veh_cfg, x_veh,
                         max(4, reps // 4), vmacs))
    rows[-1]["matmul_peak_gmacs"] = _matmul_peak(vw, 10000, 35, max(3, reps // 8))
    hold = HoldDynamics(dyn_f.state_dim)
    rows.append(_compare("K=10000, T=35, zero-cost model (controller only)", hold, hold,
                         vehicle_cost, veh_cfg, x_veh, max(4, reps // 4)))

    rows.append(_native_row(max(3, reps // 8)))

    for r in rows:
        if "ours_gmacs" in r:
            r["fraction_of_matmul_peak"] = r["ours_gmacs"] / r["matmul_peak_gmacs"]
    columns = ["case", "K", "T", "ours_ms", "pytorch_mppi_ms", "speedup_vs_pytorch_mppi",
               "pytorch_mppi_same_callable_ms", "speedup_same_callable", "ours_gmacs", "matmul_peak_gmacs",
               "fraction_of_matmul_peak"]
    table = [[r.get(c, "-") for c in columns] for r in rows]
    return {
        "title": f"SMPPI ms per command, float32 CPU, torch {torch.__version__}, {threads} threads",
        "columns": columns,
        "rows": table,
        "notes": [
            "speedup_vs_pytorch_mppi = pytorch_mppi (nn.Sequential model) ms / ours (FusedMLP) ms; "
            "speedup_same_callable gives pytorch_mppi our FusedMLP model too (controller overhead only)",
            "GMAC/s = network multiply-accumulates per command / time; matmul peak = the same addmm shapes alone",
            "medians of interleaved blocks; pytorch_mppi 0.9.1 SMPPI, same bounds, sigma, lambda, W, dt_a",
            "the last row: the native C controller (toast_controller.native) on the shipped vehicle model and the "
            "race's cost against pytorch_mppi on the same model and cost (tools/bench/native.py); its figures "
            "also give int8_2_threads_paced_ms (the opt-in int8 kernel, two threads, commands 10 ms apart)",
        ] + ([f"native int8 on two threads, paced: {rows[-1]['int8_2_threads_paced_ms']:.1f} ms per MPC step "
              f"(pytorch_mppi / it = {rows[-1]['pytorch_mppi_ms'] / rows[-1]['int8_2_threads_paced_ms']:.1f})"]
             if "int8_2_threads_paced_ms" in rows[-1] else []),
        "figures": rows,
    }
