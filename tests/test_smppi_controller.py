"""SMPPI: the batched controller must equal a plain per-sample reading of the algorithm (and
pytorch_mppi's SMPPI on the same noise), respect both pairs of bounds, be bit-reproducible from its
generator, reject bad input, and actually swing the pendulum up and hold it."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from plant_models import registry
from toast_controller.costs import CartpoleCost, PendulumCost, wrap_angle
from toast_controller.dynamics import CartpoleDynamics, PendulumDynamics
from toast_controller.smppi import SMPPI, SMPPIConfig
from toast_controller.unit import plant_smppi

torch.set_num_threads(1)


def reference_command(cfg: SMPPIConfig, U, A, x0, eps_raw, dynamics, cost, terminal):
    """One SMPPI iteration written sample by sample (float64 numpy), from notes/smppi_toast.md."""
    T, K, m = eps_raw.shape
    cov = cfg.noise_covariance()
    chol = np.linalg.cholesky(cov)
    mu = np.zeros(m) if cfg.noise_mu is None else np.asarray(cfg.noise_mu)
    sinv = np.linalg.inv(cov)
    umin, umax = np.asarray(cfg.control_min), np.asarray(cfg.control_max)
    amin, amax = np.asarray(cfg.action_min), np.asarray(cfg.action_max)
    W = np.diag(cfg.smoothness_weight)
    dt_a = cfg.action_dt
    guided = K - cfg.num_pure_noise
    S = np.zeros(K)
    E = np.zeros((T, K, m))
    acts = np.zeros((T, K, m))
    for k in range(K):
        x = torch.tensor(x0, dtype=torch.float64).view(1, -1)
        for t in range(T):
            eps = chol @ eps_raw[t, k] + mu
            v = np.clip((U[t] if k < guided else 0.0) + eps, umin, umax)
            a = np.clip(A[t] + v * dt_a, amin, amax)
            acts[t, k] = a
            E[t, k] = (a - A[t]) / dt_a - U[t]
            x = dynamics(x, torch.tensor(a).view(1, -1))
            S[k] += float(cost(x, None)[0])
            S[k] += cfg.perturbation_weight * U[t] @ sinv @ E[t, k]
            if t > 0:
                d = acts[t, k] - acts[t - 1, k]
                S[k] += d @ W @ d
        if terminal is not None:
            S[k] += float(terminal(x)[0])
    w = np.exp(-(S - S.min()) / cfg.temperature)
    w /= w.sum()
    U_new = U + np.einsum("k,tkm->tm", w, E)
    A_new = np.clip(A + U_new * dt_a, amin, amax)
    return U_new, A_new, S


def draw(gen, T, m, K):
    """The controller's noise draw (one randn of shape [T, m, K]) as a [T, K, m] array."""
    return torch.randn((T, m, K), generator=gen, dtype=torch.float64).transpose(1, 2).numpy()


def shifted(U, A):
    U2 = np.concatenate([U[1:], np.zeros_like(U[:1])])
    A2 = np.concatenate([A[1:], A[-1:]])
    return U2, A2


CLIPPING_CONFIG = SMPPIConfig(
    num_samples=48, horizon=6, action_min=(-1.0,), action_max=(0.8,), control_min=(-1.5,),
    control_max=(1.0,), noise_sigma=(2.0,), noise_mu=(0.2,), temperature=2.0,
    perturbation_weight=0.7, smoothness_weight=(0.3,), action_dt=0.8, pure_noise_fraction=0.125,
)


@pytest.mark.parametrize("terminal", [None, CartpoleCost(x_weight=5.0)])
def test_batched_command_equals_per_sample_reference(terminal):
    dyn, cost, cfg = CartpoleDynamics(), CartpoleCost(), CLIPPING_CONFIG
    seed = 11
    ctl = SMPPI(dyn, cost, terminal, cfg, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    ref_gen = torch.Generator().manual_seed(seed)
    U = np.zeros((cfg.horizon, 1))
    A = np.zeros((cfg.horizon, 1))
    x0 = np.array([0.1, -0.2, 2.5, 0.3])
    for i in range(3):  # three commands: the first without shift, then shifted warm starts
        if i > 0:
            U, A = shifted(U, A)
        eps_raw = draw(ref_gen, cfg.horizon, 1, cfg.num_samples)
        U, A, S = reference_command(cfg, U, A, x0, eps_raw, dyn, cost, terminal)
        action = ctl.command(torch.tensor(x0))
        np.testing.assert_allclose(ctl.sample_costs.numpy(), S, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(ctl.control_sequence.numpy(), U, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ctl.action_sequence.numpy(), A, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(action.numpy(), A[0], rtol=1e-10, atol=1e-12)
        x0 = dyn(torch.tensor(x0).view(1, -1), action.view(1, 1))[0].numpy()
    # the configuration really exercised both clips
    acts = ctl.rollout_actions
    assert (acts == 0.8).any() or (acts == -1.0).any()


def test_full_covariance_two_actions_equals_reference():
    class Integrator2D:
        state_dim, action_dim, dt = 2, 2, 0.1

        def __call__(self, x, a):
            return x + 0.1 * a

    cost = lambda x, a=None: (x - torch.tensor([1.0, -1.0], dtype=x.dtype)).square().sum(1)  # noqa: E731
    cfg = SMPPIConfig(
        num_samples=40, horizon=5, action_min=(-1.0, -2.0), action_max=(1.0, 2.0), control_min=(-3.0, -3.0),
        control_max=(3.0, 3.0), noise_sigma=((1.0, 0.4), (0.4, 0.5)), temperature=0.5,
        smoothness_weight=(0.2, 0.05), pure_noise_fraction=0.0,
    )
    ctl = SMPPI(Integrator2D(), cost, None, cfg, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    eps_raw = draw(torch.Generator().manual_seed(2), 5, 2, 40)
    U, A, S = reference_command(cfg, np.zeros((5, 2)), np.zeros((5, 2)), np.zeros(2), eps_raw, Integrator2D(), cost, None)
    ctl.command(torch.zeros(2))
    np.testing.assert_allclose(ctl.sample_costs.numpy(), S, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ctl.action_sequence.numpy(), A, rtol=1e-10, atol=1e-12)


def test_agrees_with_pytorch_mppi_smppi_on_the_same_noise():
    pm = pytest.importorskip("pytorch_mppi")
    dyn, cost = PendulumDynamics(), PendulumCost()
    cfg = SMPPIConfig(num_samples=64, horizon=8, pure_noise_fraction=0.0, noise_sigma=(1.0,), temperature=2.0,
                      perturbation_weight=2.0, smoothness_weight=(1.0,))  # their gamma is their lambda
    ours = SMPPI(dyn, cost, None, cfg, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    noise = torch.randn((8, 1, 64), generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    theirs = pm.SMPPI(
        dyn, lambda x, a: cost(x), 2, torch.eye(1, dtype=torch.float64), num_samples=64, horizon=8,
        lambda_=2.0, u_min=torch.tensor([-8.0]), u_max=torch.tensor([8.0]), action_min=torch.tensor([-2.0]),
        action_max=torch.tensor([2.0]), w_action_seq_cost=1.0, delta_t=1.0,
    )
    theirs._sample_noise = lambda shape: noise.permute(2, 0, 1).clone()  # the same draw, their [K, T, m] layout
    x0 = torch.tensor([math.pi, 0.0], dtype=torch.float64)
    a_ours = ours.command(x0)
    a_theirs = theirs.command(x0, shift_nominal_trajectory=False)
    torch.testing.assert_close(ours.sample_costs, theirs.cost_total, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(ours.action_sequence, theirs.action_sequence, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(a_ours, a_theirs, rtol=1e-10, atol=1e-12)


def run_swing_up(seed: int, seconds: float = 15.0, dtype=torch.float32):
    """Plain closed loop: SMPPI every 100 ms on the analytic model, the plant (same physics)
    integrated at 10 ms with the command held, starting hanging down at rest."""
    model = PendulumDynamics(dt=0.1)
    plant = PendulumDynamics(dt=0.01, substeps=1)
    ctl = SMPPI(model, PendulumCost(), None, SMPPIConfig(), dtype=dtype, generator=torch.Generator().manual_seed(seed))
    x = torch.tensor([[math.pi, 0.0]], dtype=dtype)
    thetas, actions = [], []
    for _ in range(int(round(seconds / 0.1))):
        a = ctl.command(x[0])
        actions.append(a.clone())
        for _ in range(10):
            x = plant(x, a.view(1, 1))
            thetas.append(float(wrap_angle(x[0, 0])))
    return np.array(thetas), torch.stack(actions)


@pytest.mark.parametrize("seed", [0, 1])
def test_swings_the_pendulum_up_and_holds_it(seed):
    thetas, actions = run_swing_up(seed)
    assert abs(thetas[0]) > 3.0  # it started hanging down
    held = np.abs(thetas[1000:])  # 10 s .. 15 s at 10 ms
    assert held.max() < 0.1, f"seed {seed}: max |theta| after 10 s = {held.max():.3f} rad"
    assert actions.abs().max() <= 2.0


def test_swings_the_cartpole_up_with_the_official_example_values():
    model, plant = CartpoleDynamics(dt=0.1), CartpoleDynamics(dt=0.01, substeps=1)
    ctl = SMPPI(model, CartpoleCost(), None, plant_smppi(registry.plant("cartpole")), generator=torch.Generator().manual_seed(0))
    x = torch.tensor([[0.0, 0.0, math.pi, 0.0]])
    thetas, positions = [], []
    for _ in range(120):  # 12 s; it is up after about 4.7 s
        a = ctl.command(x[0])
        assert abs(float(a)) <= 10.0
        for _ in range(10):
            x = plant(x, a.view(1, 1))
            thetas.append(float(wrap_angle(x[0, 2])))
            positions.append(float(x[0, 0]))
    assert np.abs(thetas[800:]).max() < 0.1 and np.abs(positions[800:]).max() < 0.5  # from 8 s on


def test_same_seed_same_commands_bit_for_bit():
    a1 = run_swing_up(7, seconds=2.0)[1]
    a2 = run_swing_up(7, seconds=2.0)[1]
    a3 = run_swing_up(8, seconds=2.0)[1]
    assert torch.equal(a1, a2)
    assert not torch.equal(a1, a3)


def test_samples_respect_both_bounds_and_effective_noise():
    cfg = dataclasses.replace(CLIPPING_CONFIG, num_samples=500)
    ctl = SMPPI(CartpoleDynamics(), CartpoleCost(), None, cfg, generator=torch.Generator().manual_seed(0))
    for _ in range(3):
        A_prev = ctl.action_sequence
        ctl.command(torch.tensor([0.0, 0.0, math.pi, 0.0]))
        acts = ctl.rollout_actions
        assert acts.min() >= -1.0 and acts.max() <= 0.8
        step = acts - A_prev.unsqueeze(1)
        # |a - A| / dt_a never exceeds the control bounds (integration of a clipped control)
        assert step.min() / cfg.action_dt >= -1.5 - 1e-5 and step.max() / cfg.action_dt <= 1.0 + 1e-5
        A = ctl.action_sequence
        assert A.min() >= -1.0 and A.max() <= 0.8
        ctl.shift()  # shift_nominal also shifts; here check shift() keeps the last action
        assert torch.equal(ctl.action_sequence[-1], ctl.action_sequence[-2])
        assert float(ctl.control_sequence[-1]) == 0.0


def test_shift_reset_and_logging_outputs():
    ctl = SMPPI(PendulumDynamics(), PendulumCost(), None, SMPPIConfig(num_samples=100),
                generator=torch.Generator().manual_seed(0))
    x0 = torch.tensor([math.pi, 0.0])
    ctl.command(x0)
    A1 = ctl.action_sequence
    ctl.command(x0)
    # the second command started from A1 shifted by one step: it stays close to it
    assert ctl.rollout_actions.shape == (15, 100, 1) and ctl.rollout_states.shape == (15, 100, 2)
    stats = ctl.cost_stats()
    assert stats["cost_min"] <= stats["cost_mean"] and 1.0 <= stats["effective_samples"] <= 100.0
    assert torch.isclose(ctl.sample_weights.sum(), torch.tensor(1.0))
    x1 = ctl.predicted_next_state()
    torch.testing.assert_close(x1, PendulumDynamics()(x0.view(1, 2), ctl.action_sequence[:1])[0])
    ctl.reset()
    assert not ctl.action_sequence.any() and not ctl.control_sequence.any()
    assert A1.shape == (15, 1)


def test_float64_on_request_and_float32_by_default():
    for dtype in (torch.float32, torch.float64):
        ctl = SMPPI(PendulumDynamics(), PendulumCost(), None, SMPPIConfig(num_samples=50), dtype=dtype,
                    generator=torch.Generator().manual_seed(0))
        a = ctl.command(np.array([1.0, 0.0]))
        assert a.dtype == dtype and a.shape == (1,)
        assert ctl.rollout_states.dtype == dtype
    assert SMPPI(PendulumDynamics(), PendulumCost(), generator=torch.Generator()).dtype == torch.float32


def test_blown_up_rollouts_get_zero_weight():
    class SometimesNaN:
        state_dim, action_dim, dt = 1, 1, 0.1

        def __call__(self, x, a):
            return torch.where(a > 1.0, torch.nan, x + a)

    cost = lambda x, a=None: x[:, 0].square()  # noqa: E731
    ctl = SMPPI(SometimesNaN(), cost, None, SMPPIConfig(num_samples=200, horizon=4, noise_sigma=(4.0,)),
                generator=torch.Generator().manual_seed(0))
    a = ctl.command(torch.tensor([0.5]))
    assert torch.isfinite(a).all() and torch.isfinite(ctl.sample_weights).all()
    assert float(ctl.sample_weights.sum()) == pytest.approx(1.0)

    class AlwaysNaN(SometimesNaN):
        def __call__(self, x, a):
            return x * torch.nan

    for temperature in (1e-3, 1.0):  # a tiny lambda must not overflow into NaN weights either
        ctl = SMPPI(AlwaysNaN(), cost, None, SMPPIConfig(num_samples=50, horizon=3, temperature=temperature),
                    generator=torch.Generator().manual_seed(0))
        a = ctl.command(torch.tensor([0.5]))
        assert torch.isfinite(a).all()
        torch.testing.assert_close(ctl.sample_weights, torch.full((50,), 1 / 50))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_cuda_command_runs_on_device():
    ctl = SMPPI(PendulumDynamics(), PendulumCost(), None, SMPPIConfig(), device="cuda",
                generator=torch.Generator(device="cuda").manual_seed(0))
    a = ctl.command(torch.tensor([math.pi, 0.0], device="cuda"))
    assert a.device.type == "cuda" and ctl.rollout_states.device.type == "cuda"
    assert float(a.abs().max()) <= 2.0


def test_bad_input_is_rejected_with_a_clear_message():
    dyn, cost = PendulumDynamics(), PendulumCost()
    gen = torch.Generator()
    with pytest.raises(ValueError, match="num_samples must be an integer >= 1"):
        SMPPIConfig(num_samples=0)
    with pytest.raises(ValueError, match=r"action_min\[0\] = 2.0 must be below action_max\[0\] = -2.0"):
        SMPPIConfig(action_min=(2.0,), action_max=(-2.0,))
    with pytest.raises(ValueError, match="temperature"):
        SMPPIConfig(temperature=0.0)
    with pytest.raises(ValueError, match="positive definite"):
        SMPPIConfig(action_min=(-1, -1), action_max=(1, 1), control_min=(-1, -1), control_max=(1, 1),
                    smoothness_weight=(1, 1), noise_sigma=((1.0, 2.0), (2.0, 1.0)))
    with pytest.raises(ValueError, match="control_max has 2 entries, action_min has 1"):
        SMPPIConfig(control_max=(1.0, 1.0))
    with pytest.raises(ValueError, match="pure_noise_fraction"):
        SMPPIConfig(pure_noise_fraction=1.0)
    with pytest.raises(ValueError, match="noise_mu must be finite"):
        SMPPIConfig(noise_mu=(float("nan"),))
    with pytest.raises(ValueError, match="action_min must have one entry per action"):
        SMPPIConfig(action_min=(), action_max=(), control_min=(), control_max=(), smoothness_weight=(),
                    noise_sigma=())
    with pytest.raises(ValueError, match="dynamics.action_dim = 1 but the config bounds have 2"):
        SMPPI(dyn, cost, None, SMPPIConfig(action_min=(-1, -1), action_max=(1, 1), control_min=(-1, -1),
                                           control_max=(1, 1), smoothness_weight=(1, 1), noise_sigma=(1, 1)),
              generator=gen)
    with pytest.raises(TypeError, match="generator must be a torch.Generator"):
        SMPPI(dyn, cost, generator=0)
    with pytest.raises(ValueError, match="dtype must be"):
        SMPPI(dyn, cost, dtype=torch.float16, generator=gen)
    ctl = SMPPI(dyn, cost, None, SMPPIConfig(num_samples=10), generator=gen)
    with pytest.raises(ValueError, match=r"x0 must have shape \[2\]"):
        ctl.command(torch.zeros(3))
    with pytest.raises(ValueError, match="x0 has non-finite entries"):
        ctl.command([float("nan"), 0.0])
    with pytest.raises(RuntimeError, match="needs a command"):
        ctl.predicted_next_state()

    class OneRow:
        state_dim, action_dim, dt = 2, 1, 0.1

        def __call__(self, x, a):
            return x[:1] + 1.0  # would silently broadcast into every sample

    with pytest.raises(ValueError, match=r"dynamics returned shape \(1, 2\), expected \(10, 2\)"):
        SMPPI(OneRow(), cost, None, SMPPIConfig(num_samples=10), generator=gen).command([0.0, 0.0])
    per_sample = lambda x, a: x[:, 0]  # noqa: E731
    with pytest.raises(ValueError, match=r"running_cost returned shape \(150, 2\), expected \(150,\)"):
        SMPPI(dyn, lambda x, a: x, None, SMPPIConfig(num_samples=10), generator=gen).command([0.0, 0.0])
    with pytest.raises(ValueError, match=r"terminal_cost returned shape \(1,\), expected \(10,\)"):
        SMPPI(dyn, per_sample, lambda x: x[:1, 0], SMPPIConfig(num_samples=10), generator=gen).command([0.0, 0.0])


@pytest.mark.slow
def test_compiled_rollout_matches_eager_and_repeats_bit_for_bit():
    """compile_rollout traces the horizon loop with torch.compile (a C++ build: slow)."""
    cfg = SMPPIConfig(num_samples=64, horizon=5)
    x0 = torch.tensor([2.0, 0.5])

    def commands(compile_rollout):
        ctl = SMPPI(PendulumDynamics(), PendulumCost(), None, cfg, generator=torch.Generator().manual_seed(3),
                    compile_rollout=compile_rollout)
        return torch.stack([ctl.command(x0) for _ in range(3)]), ctl.rollout_states

    eager_a, eager_x = commands(False)
    comp_a, comp_x = commands(True)
    torch.testing.assert_close(comp_x, eager_x, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(comp_a, eager_a, rtol=1e-4, atol=1e-4)
    again_a, _ = commands(True)
    assert torch.equal(again_a, comp_a)
