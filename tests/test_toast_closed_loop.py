"""TOAST in closed loop on the pendulum: swing-up, disturbance rejection, chattering, determinism.

The loop is plain Python: the plant is the analytic pendulum ODE (Gymnasium physics, RK4 at 10 ms)
plus a constant disturbance torque added after the actuator limit; the controller unit runs every
10 ms (feedback) with SMPPI every 100 ms (K = 1000 samples, T = 15) on the committed learned model
``scenarios/library/models/pendulum_mlp.pt``. The tracking error is the unit's own ``error``
(x - x~*, the interpolated reference of Eq. 14) at the feedback steps between MPC updates.

Protects: the acceptance points of issue #3 -- the learned model swings the pendulum up; under a
constant disturbance TOAST at least halves the RMS tracking error of "no feedback" while its mean
|delta u| stays below the high-gain baseline's (the paper's High Gain = TOAST's largest gains);
same seed, same result bit for bit. The numbers are printed with ``-s`` and recorded in
docs/controller.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import torch

from toast_controller.costs import PendulumCost
from toast_controller.dynamics.analytic import PendulumDynamics
from toast_controller.gain_tuning import observed_gain_range
from toast_controller.model_file import ModelExpectation, load_model
from toast_controller.smppi import SMPPIConfig
from toast_controller.training import PENDULUM_TRAINING_SMPPI
from toast_controller.unit import INTERNALS_KEYS, build_controller, ControllerConfig, ControllerUnit

torch.set_num_threads(1)
MODEL = Path(__file__).resolve().parents[1] / "scenarios" / "library" / "models" / "pendulum_mlp.pt"
MAX_TORQUE = 2.0
DT = 0.01
#: SMPPI as in the paper's pendulum (K = 1000, T = 15), every field written out so the numbers do
#: not move when SMPPIConfig's defaults are retuned.
SMPPI = SMPPIConfig(**PENDULUM_TRAINING_SMPPI)
# The plant saturates the controller's torque itself; the disturbance acts on top of it.
PLANT = PendulumDynamics(dt=DT, substeps=1, max_torque=1e9)


@dataclass
class LoopResult:
    theta: np.ndarray  # wrapped, per 10 ms step
    u: np.ndarray  # commanded action per step
    error: np.ndarray  # x - x~* per step (unit internals), rows where the MPC did not just update
    error_time: np.ndarray  # time of each error row
    gains: np.ndarray  # K per step (row-major)

    def tracking_rms(self, t_from: float = 0.0) -> float:
        """RMS of |x - x~*| (theta and theta_dot, SI units) over the steps between MPC updates."""
        e = self.error[self.error_time >= t_from - 1e-9]
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))

    @property
    def mean_abs_du(self) -> float:
        return float(np.mean(np.abs(np.diff(self.u))))


def run_loop(feedback: str, disturbance: float, duration: float = 10.0, seed: int = 0,
             high_gain: np.ndarray | None = None, target: str = "up", x0: tuple = (math.pi, 0.0),
             num_samples: int = 1000) -> LoopResult:
    cfg = ControllerConfig(feedback=feedback, seed=seed, smppi=replace(SMPPI, num_samples=num_samples),
                           high_gain=None if high_gain is None else tuple(map(tuple, high_gain)))
    unit = build_controller("pendulum", MODEL, cfg, target=target)
    x = np.array(x0, dtype=np.float64)
    unit.reset(0.0, x)
    th, us, errs, err_t, gains = [], [], [], [], []
    for k in range(int(round(duration / DT))):
        u = unit.step(k * DT, x)
        it = unit.internals()
        th.append(x[0])
        us.append(u[0])
        gains.append(it["K"])
        if not it["mpc_updated"]:
            errs.append(it["error"])
            err_t.append(k * DT)
        a = np.clip(u, -MAX_TORQUE, MAX_TORQUE) + disturbance
        x = PLANT(torch.from_numpy(x)[None], torch.from_numpy(a)[None])[0].numpy()
    wrapped = (np.asarray(th) + math.pi) % (2 * math.pi) - math.pi
    return LoopResult(wrapped, np.asarray(us), np.asarray(errs), np.asarray(err_t), np.asarray(gains))


def test_swing_up_with_the_learned_model() -> None:
    """From hanging down, no disturbance: SMPPI on the learned model alone (no feedback) and with
    TOAST both keep |theta| < 0.1 rad from 10 s on (measured: upright from about 4 s, max 0.02-0.03)."""
    toast = run_loop("toast", 0.0, duration=15.0)
    assert np.max(np.abs(toast.theta[1000:])) < 0.1
    mpc_only = run_loop("none", 0.0, duration=15.0)
    assert np.max(np.abs(mpc_only.theta[1000:])) < 0.1
    assert np.max(np.abs(mpc_only.theta[:100])) > 3.0  # it did start hanging down


#: The tracking error is compared after the swing-up (t >= 5 s): during the swing-up SMPPI commands
#: the actuator limit most of the time, so a feedback can act in one direction only. Whole-run
#: ratios (0.52) are in docs/controller.md.
BALANCING_FROM = 5.0


def test_toast_halves_tracking_error_with_less_chattering_than_high_gain() -> None:
    none = {d: run_loop("none", d) for d in (0.5, -0.5)}
    toast = {d: run_loop("toast", d) for d in (0.5, -0.5)}
    # The paper's High Gain: TOAST's largest gains observed in these experiments.
    _, high_K = observed_gain_range(np.vstack([r.gains for r in toast.values()]), (1, 2))
    high = {d: run_loop("high_gain", d, high_gain=high_K) for d in (0.5, -0.5)}
    for d in (0.5, -0.5):
        ratio = toast[d].tracking_rms(BALANCING_FROM) / none[d].tracking_rms(BALANCING_FROM)
        assert ratio <= 0.5, (d, ratio)
    du_toast = np.mean([r.mean_abs_du for r in toast.values()])
    du_high = np.mean([r.mean_abs_du for r in high.values()])
    print(f"\ntracking RMS t>=5 s (none, toast, high) d=+0.5: "
          f"{none[0.5].tracking_rms(5):.4f} {toast[0.5].tracking_rms(5):.4f} {high[0.5].tracking_rms(5):.4f}; "
          f"d=-0.5: {none[-0.5].tracking_rms(5):.4f} {toast[-0.5].tracking_rms(5):.4f} {high[-0.5].tracking_rms(5):.4f}")
    print(f"tracking RMS whole run (none, toast): d=+0.5 {none[0.5].tracking_rms():.4f} {toast[0.5].tracking_rms():.4f}"
          f"; d=-0.5 {none[-0.5].tracking_rms():.4f} {toast[-0.5].tracking_rms():.4f}")
    print(f"mean |du| none {np.mean([r.mean_abs_du for r in none.values()]):.4f} toast {du_toast:.4f} "
          f"high {du_high:.4f}; high gain {high_K.tolist()}")
    assert du_toast < du_high, (du_toast, du_high)


def test_swing_down_toast_chatters_much_less_than_high_gain() -> None:
    """The paper's chattering task: keep the pole hanging against the disturbance. Near the stable
    equilibrium TOAST's gain drops, the fixed High Gain (TOAST's maximum) does not."""
    toast = run_loop("toast", 0.5, duration=5.0, target="down")
    _, high_K = observed_gain_range(run_loop("toast", 0.5, duration=5.0).gains, (1, 2))
    high = run_loop("high_gain", 0.5, duration=5.0, target="down", high_gain=high_K)
    assert toast.gains[-1][0] < 0.8 * high_K[0, 0]  # the angle gain near hanging is ~30 % lower
    print(f"\nswing-down mean |du|: toast {toast.mean_abs_du:.4f} high {high.mean_abs_du:.4f}; "
          f"toast K at the end {toast.gains[-1].tolist()}, high gain {high_K.tolist()}")
    assert toast.mean_abs_du < high.mean_abs_du, (toast.mean_abs_du, high.mean_abs_du)


def test_same_seed_same_actions_bit_for_bit() -> None:
    a = run_loop("toast", 0.5, duration=2.0, seed=7, num_samples=200)
    b = run_loop("toast", 0.5, duration=2.0, seed=7, num_samples=200)
    c = run_loop("toast", 0.5, duration=2.0, seed=8, num_samples=200)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.gains, b.gains)
    assert not np.array_equal(a.u, c.u)


def test_unit_schedule_and_internals() -> None:
    unit = build_controller("pendulum", MODEL, ControllerConfig(feedback="toast", smppi=SMPPIConfig(num_samples=100)))
    x = np.array([0.3, 0.0])
    unit.reset(2.0, x)
    updates, u0s = [], []
    for k in range(25):
        t = 2.0 + k * DT
        unit.step(t, x + 0.01 * k)
        it = unit.internals()
        assert set(it) == set(INTERNALS_KEYS)
        updates.append(it["mpc_updated"])
        u0s.append(it["u0_star"][0])
        assert it["interp_s"] == pytest.approx((k % 10) / 10)
        assert len(it["K"]) == 2 and len(it["x1_star"]) == 2
    assert [i for i, v in enumerate(updates) if v] == [0, 10, 20]
    assert len(set(u0s[0:10])) == 1 and len(set(u0s[10:20])) == 1  # u0* held between MPC updates
    assert unit.internals()["x0_star"] == pytest.approx(list(x + 0.2))


def test_unit_keeps_the_mpc_grid_when_steps_are_skipped() -> None:
    unit = build_controller("pendulum", MODEL, ControllerConfig(feedback="none", smppi=replace(SMPPI, num_samples=50)))
    unit.reset(0.0, np.zeros(2))
    ran = []
    for t in (0.0, 0.01, 0.35, 0.36, 0.39, 0.4, 0.41, 1.0 - 1e-12):
        unit.step(t, np.zeros(2))
        ran.append(unit.internals()["mpc_updated"])
    # 0.35 is late for the 0.1/0.2/0.3 periods: one MPC then, the grid continues at 0.4; 1.0 - 1e-12 is 1.0.
    assert ran == [1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0]


def test_unit_rejects_bad_input() -> None:
    unit = build_controller("pendulum", MODEL, ControllerConfig(feedback="none", smppi=SMPPIConfig(num_samples=50)))
    with pytest.raises(RuntimeError, match="before reset"):
        unit.step(0.0, np.zeros(2))
    unit.reset(0.0, np.zeros(2))
    with pytest.raises(ValueError, match="state must have 2 entries, got 3"):
        unit.step(0.0, np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        unit.step(0.0, np.array([np.nan, 0.0]))
    unit.step(0.1, np.zeros(2))
    with pytest.raises(ValueError, match="time went backwards"):
        unit.step(0.05, np.zeros(2))
    with pytest.raises(ValueError, match="integer multiple"):
        ControllerConfig(dt_mpc=0.1, dt_feedback=0.03)
    with pytest.raises(ValueError, match="needs the matrix high_gain"):
        ControllerConfig(feedback="high_gain")
    with pytest.raises(ValueError, match="feedback must be one of"):
        ControllerConfig(feedback="pid")
    with pytest.raises(Exception, match="dt is 0.1 s, expected 0.05 s"):
        build_controller("pendulum", MODEL, ControllerConfig(dt_mpc=0.05, dt_feedback=0.01))
    model = load_model(MODEL, ModelExpectation(dt=0.1))
    with pytest.raises(ValueError, match="Q must be 2 diagonal entries"):
        ControllerUnit(ControllerConfig(Q=(1.0, 2.0, 3.0), R=(0.001,)), model, PendulumCost())
    with pytest.raises(ValueError, match="needs Q and R"):
        ControllerUnit(ControllerConfig(), model, PendulumCost())


def test_unit_runs_a_history_model_on_the_augmented_state() -> None:
    """Vehicle-shaped model (H = 4, kinematics): SMPPI sees the augmented rollout state, the feedback
    the physical one; the recorded history advances once per MPC period."""
    from toast_controller.dynamics.neural import NeuralDynamics, vehicle_spec

    torch.manual_seed(0)
    model = NeuralDynamics(vehicle_spec(hidden=(16, 16, 16, 16)))
    smppi = SMPPIConfig(num_samples=64, horizon=5, action_min=(-0.5, 0.0), action_max=(0.5, 15.0),
                        control_min=(-0.2, -2.0), control_max=(0.2, 2.0), noise_sigma=(0.01, 0.5),
                        smoothness_weight=(0.1, 0.1))
    cfg = ControllerConfig(feedback="toast", Q=(5, 5, 0.01, 0.05, 0.05, 0.025), R=(0.4, 0.1), smppi=smppi)
    unit = ControllerUnit(cfg, model, lambda x, a: (x[:, 0] - 10.0) ** 2 + x[:, 4] ** 2)
    assert unit.smppi.state_dim == 6 + 3 * 8 and unit.angle_states == (5,)
    x = np.array([9.0, 0.1, 0.02, 0.0, 0.5, 0.1])
    unit.reset(0.0, x)
    for k in range(21):
        u = unit.step(k * DT, x)
        assert u.shape == (2,) and np.all(u >= [-0.5, 0.0]) and np.all(u <= [0.5, 15.0])
    it = unit.internals()
    assert len(it["K"]) == 12 and np.all(np.isfinite(it["K"])) and it["riccati_fallback"] == 0.0
    past = unit.history_pairs
    assert past is not None and past.shape == (3, 8)
    np.testing.assert_allclose(past[0, :6], x)  # last period's start state


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_tracking_ratio_over_more_seeds(seed: int) -> None:
    for d in (0.5, -0.5):
        toast, none = run_loop("toast", d, seed=seed), run_loop("none", d, seed=seed)
        ratio = toast.tracking_rms(BALANCING_FROM) / none.tracking_rms(BALANCING_FROM)
        assert ratio <= 0.5, (seed, d, ratio)
