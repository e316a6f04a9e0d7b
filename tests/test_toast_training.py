"""Training: reproducibility, best-on-test checkpointing, the committed model's accuracy, the CLI.

Protects: the paper's training recipe (Adam, MSE, shuffled 70/30 split, best-on-test checkpoint,
early stop; online protocol with bootstrap data and periodic retraining), bit-for-bit
reproducibility from a seed on CPU, the one-step accuracy of the model the scenarios ship with,
and `toast train` (online and offline) with clear errors for bad input.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from scenarios import cli
from toast_controller.dynamics.analytic import CartpoleDynamics
from toast_controller.dynamics.neural import NeuralDynamics, pendulum_spec
from toast_controller.model_file import ModelExpectation, load_model
from toast_controller.smppi import SMPPIConfig
from toast_controller.training import (FitConfig, OnlineConfig, Transitions, bootstrap_transitions, fit,
                                       heldout_transitions, one_step_rmse, pendulum_task, train_online)

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "scenarios" / "library" / "models" / "pendulum_mlp.pt"
#: Held-out one-step RMSE bounds of the committed pendulum model over one 0.1 s step, on 2000
#: transitions drawn uniformly from |theta| <= pi, |theta_dot| <= 8 rad/s, |u| <= 2 N m (seed 1000).
#: Measured: 0.00101 rad and 0.00312 rad/s (docs/controller.md).
RMSE_BOUND = (0.002, 0.006)


def _fresh(seed: int) -> NeuralDynamics:
    torch.manual_seed(seed)
    return NeuralDynamics(pendulum_spec())


def test_committed_pendulum_model_one_step_rmse_on_heldout_data() -> None:
    model = load_model(COMMITTED, ModelExpectation(state_names=("theta", "theta_dot"), action_names=("u",), dt=0.1))
    rmse = one_step_rmse(model, heldout_transitions(pendulum_task(), seed=0))
    assert rmse[0] < RMSE_BOUND[0] and rmse[1] < RMSE_BOUND[1], rmse
    # Far better than predicting "no change" (the residual network has learned the dynamics).
    data = heldout_transitions(pendulum_task(), seed=0)
    still = torch.sqrt(torch.mean((data.x_next - data.x) ** 2, dim=0)).tolist()
    assert rmse[0] < still[0] / 50 and rmse[1] < still[1] / 50


def test_fit_is_bit_for_bit_reproducible() -> None:
    task = pendulum_task()
    data = bootstrap_transitions(task, 300, torch.Generator().manual_seed(5))
    states = []
    for _ in range(2):
        model = _fresh(1)
        fit(model, data, FitConfig(epochs=15, batch_size=64), torch.Generator().manual_seed(9))
        states.append(model.state_dict())
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
    other = _fresh(1)
    fit(other, data, FitConfig(epochs=15, batch_size=64), torch.Generator().manual_seed(10))
    assert not torch.equal(states[0]["net.0.weight"], other.state_dict()["net.0.weight"])


def test_fit_keeps_the_best_test_weights_and_stops_early() -> None:
    task = pendulum_task()
    data = bootstrap_transitions(task, 400, torch.Generator().manual_seed(2))
    model = _fresh(2)
    fit(model, data, FitConfig(epochs=60, batch_size=64), torch.Generator().manual_seed(3))
    before = one_step_rmse(model, data)
    # A huge learning rate wrecks the weights within a few epochs: early stop must trigger and the
    # best (here: the starting) weights must come back.
    res = fit(model, data, FitConfig(epochs=200, batch_size=64, learning_rate=5.0, patience=3),
              torch.Generator().manual_seed(4), update_normalisation=False)
    assert res.epochs_run <= 10 and res.best_epoch == 0
    after = one_step_rmse(model, data)
    np.testing.assert_allclose(after, before, rtol=1e-6)


def test_online_protocol_is_reproducible_and_collects_mpc_data() -> None:
    task = pendulum_task(smppi_config=SMPPIConfig(num_samples=64, horizon=10))
    cfg = OnlineConfig(bootstrap_samples=200, retrain_every=10, max_steps=25, episode_steps=20,
                       initial_fit=FitConfig(epochs=10), retrain_fit=FitConfig(epochs=2),
                       final_fit=FitConfig(epochs=5))
    a = train_online(task, cfg, seed=3)
    b = train_online(task, cfg, seed=3)
    assert len(a.data) == 200 + a.mpc_steps and a.retrains == 2
    assert all(torch.equal(x, y) for x, y in zip(a.data.arrays(), b.data.arrays()))
    assert all(torch.equal(a.model.state_dict()[k], b.model.state_dict()[k]) for k in a.model.state_dict())
    # The data after the bootstrap is one MPC-driven trajectory: consecutive states chain up.
    mpc_x, mpc_xn = a.data.x[200:], a.data.x_next[200:]
    assert torch.equal(mpc_x[1:20], mpc_xn[:19])


def test_transitions_reject_bad_arrays() -> None:
    with pytest.raises(ValueError, match="do not match"):
        Transitions(torch.zeros(3, 2), torch.zeros(4, 1), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="x_next contains NaN"):
        Transitions(torch.zeros(3, 2), torch.zeros(3, 1), torch.full((3, 2), math.nan))


def test_train_cli_online_writes_model_and_command(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "p.pt"
    rc = cli.main(["train", "pendulum", "--seed", "4", "--out", str(out), "--max-steps", "30", "--epochs", "20",
                   "--quiet"])
    assert rc == 0 and out.is_file()
    meta = json.loads(out.with_name("p.pt.json").read_text())["metadata"]
    assert meta["command"] == f"toast train pendulum --seed 4 --out {out} --epochs 20 --max-steps 30"
    assert meta["seed"] == 4 and len(meta["training_data_sha256"]) == 64
    assert len(meta["heldout_rmse"]) == 2
    assert "online protocol on the analytic plant model" in meta["data_source"]
    load_model(out, ModelExpectation(dt=0.1, history=1))


def test_train_cli_offline_from_dataset(tmp_path: Path) -> None:
    plant = CartpoleDynamics(dt=0.1)
    g = torch.Generator().manual_seed(0)
    x = (torch.rand(400, 4, generator=g, dtype=torch.float64) * 2 - 1) * torch.tensor([1.0, 2.0, 3.0, 5.0], dtype=torch.float64)
    u = (torch.rand(400, 1, generator=g, dtype=torch.float64) * 2 - 1) * 10
    np.savez(tmp_path / "cp.npz", x=x.numpy(), u=u.numpy(), x_next=plant(x, u).numpy())
    out = tmp_path / "cp.pt"
    assert cli.main(["train", "cartpole", "--data", str(tmp_path / "cp.npz"), "--seed", "0", "--out", str(out),
                     "--epochs", "30", "--quiet"]) == 0
    model = load_model(out, ModelExpectation(state_names=("x", "x_dot", "theta", "theta_dot"), action_names=("force",)))
    assert model.metadata["data_source"] == "offline dataset cp.npz"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "vehicle", "--out", "v.pt"], "vehicle: there is no online protocol"),
        (["train", "pendulum", "--out", "p.txt"], "--out: model files end in .pt"),
        (["train", "pendulum", "--out", "p.pt", "--hidden", "32,x"], "--hidden: expected comma-separated integers"),
        (["train", "pendulum", "--out", "p.pt", "--history", "4"], "--history: only the vehicle"),
        (["train", "pendulum", "--out", "p.pt", "--data", "missing.npz"], "--data: missing.npz: file not found"),
    ],
)
def test_train_cli_usage_errors(argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture,
                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err


def test_train_cli_rejects_dataset_with_wrong_shape(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    np.savez(tmp_path / "bad.npz", x=np.zeros((10, 3)), u=np.zeros((10, 1)), x_next=np.zeros((10, 3)))
    assert cli.main(["train", "pendulum", "--data", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "p.pt")]) == 2
    assert "x: expected shape [N, 2] (theta, theta_dot), got (10, 3)" in capsys.readouterr().err


def test_train_cli_rejects_dataset_sampled_at_another_dt(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    np.savez(tmp_path / "d.npz", x=np.zeros((10, 2)), u=np.zeros((10, 1)), x_next=np.zeros((10, 2)), dt=np.asarray(0.05))
    assert cli.main(["train", "pendulum", "--data", str(tmp_path / "d.npz"), "--out", str(tmp_path / "p.pt")]) == 2
    assert "sampled every dt = 0.05 s, but the model step is --dt 0.1 s" in capsys.readouterr().err


@pytest.mark.slow
def test_training_the_committed_model_again_gives_the_same_weights(tmp_path: Path) -> None:
    """Bit-for-bit on this CPU type with one thread (the sidecar's command); other CPUs may differ."""
    out = tmp_path / "pendulum_mlp.pt"
    assert cli.main(["train", "pendulum", "--seed", "0", "--out", str(out), "--quiet"]) == 0
    a = torch.load(out, weights_only=True)["state_dict"]
    b = torch.load(COMMITTED, weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in b)
