"""Training the neural dynamics: offline from a dataset, and the paper's online protocol.

Offline (:func:`fit`): Adam on the MSE of the normalised residual targets, a shuffled 70/30
train/test split, the weights with the best test loss kept (best-on-test checkpoint), early stop
after ``patience`` epochs without improvement (paper Sec. III-C.1).

Online (:func:`train_online`, paper Sec. III-A/B): ``bootstrap_samples`` random transitions (state
and action drawn uniformly from the task's box) train a first model; then only the MPC (SMPPI on the
current model, no feedback) drives the plant from hanging down, every transition is added to the
dataset, and the model is retrained every ``retrain_every`` MPC steps until the pole has been
balanced for ``balanced_steps`` consecutive steps. A final fit on all data gives the model.

The plant that produces the data is the *analytic* model of :mod:`toast_controller.dynamics.analytic`
(the same equations as the FMUs, integrated with RK4), advanced by one MPC period with the action
held -- the controller package does not depend on the SIL engine or the FMUs.

Every random draw (bootstrap samples, start states, splits, mini-batches, SMPPI noise, weight
init) comes from generators seeded by ``seed``, so a training run is reproducible bit for bit on
the same machine and thread count.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from toast_controller.angles import wrap_angle
from toast_controller.dynamics.neural import NeuralDynamics, NeuralModelSpec


@dataclass
class Transitions:
    """One-step transitions ``x -> x_next`` under action ``u`` over the model period (physical states)."""

    x: torch.Tensor
    u: torch.Tensor
    x_next: torch.Tensor
    past: torch.Tensor | None = None  # (N, H-1, n + m) for history models

    def __post_init__(self) -> None:
        n = self.x.shape[0]
        if self.x.ndim != 2 or self.u.ndim != 2 or self.x_next.shape != self.x.shape or self.u.shape[0] != n:
            raise ValueError(f"transitions: x {tuple(self.x.shape)}, u {tuple(self.u.shape)}, "
                             f"x_next {tuple(self.x_next.shape)} do not match (N, n), (N, m), (N, n)")
        if self.past is not None and self.past.shape[0] != n:
            raise ValueError(f"transitions: past has {self.past.shape[0]} rows, x has {n}")
        for name in ("x", "u", "x_next", "past"):
            t = getattr(self, name)
            if t is not None and not bool(torch.isfinite(t).all()):
                raise ValueError(f"transitions: {name} contains NaN or inf")

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def subset(self, idx: torch.Tensor) -> "Transitions":
        return Transitions(self.x[idx], self.u[idx], self.x_next[idx], None if self.past is None else self.past[idx])

    def concat(self, other: "Transitions") -> "Transitions":
        past = None if self.past is None else torch.cat([self.past, other.past])  # type: ignore[list-item]
        return Transitions(torch.cat([self.x, other.x]), torch.cat([self.u, other.u]),
                           torch.cat([self.x_next, other.x_next]), past)

    def arrays(self) -> tuple[torch.Tensor, ...]:
        return (self.x, self.u, self.x_next) + (() if self.past is None else (self.past,))


@dataclass(frozen=True)
class FitConfig:
    """Offline fit settings (defaults: the pendulum model of the paper)."""

    epochs: int = 300
    batch_size: int = 128
    learning_rate: float = 1e-3
    test_fraction: float = 0.3
    patience: int = 40  # epochs without a better test loss before stopping
    weight_decay: float = 0.0

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "patience"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"FitConfig.{name} must be an integer >= 1, got {v!r}")
        if not 0.0 < self.test_fraction < 1.0:
            raise ValueError(f"FitConfig.test_fraction must be in (0, 1), got {self.test_fraction!r}")
        if not (self.learning_rate > 0.0 and math.isfinite(self.learning_rate)):
            raise ValueError(f"FitConfig.learning_rate must be positive, got {self.learning_rate!r}")


@dataclass
class FitResult:
    best_test_mse: float  # on normalised targets
    final_train_mse: float
    epochs_run: int
    best_epoch: int
    test_rmse: list[float]  # one-step RMSE per physical state on the test split (SI units)
    test_max_error: list[float] = field(default_factory=list)  # max |one-step error| per state on the test split


def _inputs_targets(model: NeuralDynamics, data: Transitions) -> tuple[torch.Tensor, torch.Tensor]:
    return model.network_input(data.x, data.u, data.past), model.target_residual(data.x, data.x_next)


def one_step_errors(model: NeuralDynamics, data: Transitions) -> tuple[list[float], list[float]]:
    """RMSE and maximum absolute error of ``model.predict`` against ``x_next``, per physical state
    (angles wrapped) -- the paper's Table I E_RMS and E_max."""
    with torch.no_grad():
        pred = model.predict(data.x.to(model.input_mean.dtype), data.u.to(model.input_mean.dtype),
                             None if data.past is None else data.past.to(model.input_mean.dtype))
        err = pred.to(torch.float64) - data.x_next.to(torch.float64)
        for i in model.angle_indices:
            err[:, i] = wrap_angle(err[:, i])
        return torch.sqrt(torch.mean(err * err, dim=0)).tolist(), torch.amax(torch.abs(err), dim=0).tolist()


def one_step_rmse(model: NeuralDynamics, data: Transitions) -> list[float]:
    """RMSE of ``model.predict`` against ``x_next``, per physical state (angles wrapped)."""
    return one_step_errors(model, data)[0]


def fit(model: NeuralDynamics, data: Transitions, config: FitConfig, generator: torch.Generator,
        *, update_normalisation: bool = True, progress: bool = False, desc: str = "fit") -> FitResult:
    """Fit ``model`` in place on ``data``; keeps the best-on-test weights (see module docstring)."""
    if len(data) < 4:
        raise ValueError(f"fit needs at least 4 transitions, got {len(data)}")
    dtype = model.input_mean.dtype
    data = Transitions(*(t.to(dtype) for t in data.arrays())) if data.past is not None else Transitions(
        data.x.to(dtype), data.u.to(dtype), data.x_next.to(dtype))
    perm = torch.randperm(len(data), generator=generator)
    n_test = max(1, int(round(config.test_fraction * len(data))))
    test, train = data.subset(perm[:n_test]), data.subset(perm[n_test:])
    with torch.no_grad():
        train_in, train_out = _inputs_targets(model, train)
        test_in, test_out = _inputs_targets(model, test)
        if update_normalisation:
            model.set_normalisation(train_in, train_out)
    norm = lambda i, o: ((i - model.input_mean) / model.input_std, (o - model.output_mean) / model.output_std)  # noqa: E731
    train_z, train_y = norm(train_in, train_out)
    test_z, test_y = norm(test_in, test_out)
    opt = torch.optim.Adam(model.net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)

    def test_loss() -> float:
        with torch.no_grad():
            return float(torch.mean((model.net(test_z) - test_y) ** 2))

    best = test_loss()
    best_state = copy.deepcopy(model.net.state_dict())
    best_epoch, since_best, epoch, train_mse = 0, 0, 0, float("nan")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.epochs, desc=desc, unit="epoch", leave=False)
    model.train()
    for epoch in range(1, config.epochs + 1):
        order = torch.randperm(len(train), generator=generator)
        total, count = 0.0, 0
        for start in range(0, len(train), config.batch_size):
            idx = order[start:start + config.batch_size]
            loss = torch.mean((model.net(train_z[idx]) - train_y[idx]) ** 2)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        train_mse = total / count
        current = test_loss()
        if current < best:
            best, best_epoch, since_best = current, epoch, 0
            best_state = copy.deepcopy(model.net.state_dict())
        else:
            since_best += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(train=f"{train_mse:.2e}", test=f"{current:.2e}", best=f"{best:.2e}")
        if since_best >= config.patience:
            break
    if bar is not None:
        bar.close()
    model.net.load_state_dict(best_state)
    model.eval()
    test_rmse, test_max = one_step_errors(model, test)
    return FitResult(best_test_mse=best, final_train_mse=train_mse, epochs_run=epoch, best_epoch=best_epoch,
                     test_rmse=test_rmse, test_max_error=test_max)


# ---------------------------------------------------------------------------------------------
# Online protocol (pendulum, cart-pole)


@dataclass(frozen=True)
class OnlineTask:
    """A swing-up task for the online protocol: model spec, plant, sampling box, MPC and goal."""

    name: str
    spec: NeuralModelSpec
    plant: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # analytic model, one step of spec.dt
    state_low: tuple[float, ...]
    state_high: tuple[float, ...]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    start_state: tuple[float, ...]  # episodes start here (+ start_noise)
    start_noise: tuple[float, ...]
    running_cost: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
    smppi_config: object  # toast_controller.smppi.SMPPIConfig
    balance_angle: int  # index of the pole angle
    balance_rate: int  # index of its rate


@dataclass(frozen=True)
class OnlineConfig:
    bootstrap_samples: int = 1000
    retrain_every: int = 50
    episode_steps: int = 150  # MPC steps before the episode restarts from the start state
    max_steps: int = 3000
    balanced_angle: float = 0.2  # rad (11 degrees)
    balanced_rate: float = 1.0  # rad/s
    balanced_steps: int = 20  # consecutive MPC steps within both bounds
    initial_fit: FitConfig = field(default_factory=lambda: FitConfig(epochs=300, patience=40))
    retrain_fit: FitConfig = field(default_factory=lambda: FitConfig(epochs=30, patience=10))
    final_fit: FitConfig = field(default_factory=lambda: FitConfig(epochs=2000, patience=100))

    def __post_init__(self) -> None:
        for name in ("bootstrap_samples", "retrain_every", "episode_steps", "max_steps", "balanced_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"OnlineConfig.{name} must be an integer >= 1, got {v!r}")


@dataclass
class OnlineResult:
    model: NeuralDynamics
    data: Transitions
    balanced: bool
    mpc_steps: int
    retrains: int
    final_fit: FitResult
    log: list[str]


def _uniform(generator: torch.Generator, n: int, low: Sequence[float], high: Sequence[float], dtype: torch.dtype) -> torch.Tensor:
    lo = torch.tensor(low, dtype=dtype)
    hi = torch.tensor(high, dtype=dtype)
    return lo + (hi - lo) * torch.rand((n, len(low)), generator=generator, dtype=dtype)


def bootstrap_transitions(task: OnlineTask, n: int, generator: torch.Generator,
                          dtype: torch.dtype = torch.float64) -> Transitions:
    """``n`` transitions from states and actions drawn uniformly in the task's box."""
    if task.spec.history != 1:
        raise ValueError("the online protocol is for models without history (H = 1)")
    x = _uniform(generator, n, task.state_low, task.state_high, dtype)
    u = _uniform(generator, n, task.action_low, task.action_high, dtype)
    with torch.no_grad():
        x_next = task.plant(x, u)
    return Transitions(x, u, x_next)


def heldout_transitions(task: OnlineTask, seed: int, n: int = 2000) -> Transitions:
    """Independent test data for the one-step RMSE: ``n`` uniform samples, generator seeded ``seed + 1000``."""
    return bootstrap_transitions(task, n, torch.Generator().manual_seed(seed + 1000))


def train_online(task: OnlineTask, config: OnlineConfig, seed: int, *, progress: bool = False) -> OnlineResult:
    """The paper's online protocol (module docstring); returns the final model and all data."""
    from toast_controller.smppi import SMPPI

    g_data = torch.Generator().manual_seed(seed)
    g_fit = torch.Generator().manual_seed(seed + 1)
    g_mpc = torch.Generator().manual_seed(seed + 2)
    torch.manual_seed(seed)  # weight initialisation of nn.Linear uses the global generator
    model = NeuralDynamics(task.spec)
    log: list[str] = []
    data = bootstrap_transitions(task, config.bootstrap_samples, g_data)
    r = fit(model, data, config.initial_fit, g_fit, progress=progress, desc=f"{task.name} bootstrap")
    log.append(f"bootstrap: {len(data)} samples, test rmse {r.test_rmse}")
    mpc = SMPPI(model, task.running_cost, config=task.smppi_config, dtype=torch.float32, generator=g_mpc)

    def new_start() -> torch.Tensor:
        noise = (torch.rand(len(task.start_state), generator=g_data, dtype=torch.float64) * 2 - 1)
        return torch.tensor(task.start_state, dtype=torch.float64) + noise * torch.tensor(task.start_noise, dtype=torch.float64)

    x = new_start()
    mpc.reset()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.max_steps, desc=f"{task.name} online (MPC only)", unit="step")
    xs, us, xns = [], [], []
    balanced_for, retrains, episode_step, steps, balanced = 0, 0, 0, 0, False
    for steps in range(1, config.max_steps + 1):
        with torch.no_grad():
            u = mpc.command(x.to(torch.float32)).to(torch.float64)
            u = torch.clamp(u, torch.tensor(task.action_low, dtype=torch.float64),
                            torch.tensor(task.action_high, dtype=torch.float64))
            x_next = task.plant(x[None], u[None])[0]
        xs.append(x)
        us.append(u)
        xns.append(x_next)
        x = x_next
        episode_step += 1
        ang = abs(float(wrap_angle(x[task.balance_angle])))
        rate = abs(float(x[task.balance_rate]))
        balanced_for = balanced_for + 1 if (ang < config.balanced_angle and rate < config.balanced_rate) else 0
        if bar is not None:
            bar.update(1)
            bar.set_postfix(data=len(data) + len(xs), balanced=balanced_for, angle=f"{ang:.2f}")
        if balanced_for >= config.balanced_steps:
            balanced = True
            break
        if steps % config.retrain_every == 0:
            data = data.concat(Transitions(torch.stack(xs), torch.stack(us), torch.stack(xns)))
            xs, us, xns = [], [], []
            r = fit(model, data, config.retrain_fit, g_fit, update_normalisation=False)
            retrains += 1
            log.append(f"step {steps}: retrain {retrains} on {len(data)} samples, test rmse {r.test_rmse}")
        if episode_step >= config.episode_steps:
            x, episode_step, balanced_for = new_start(), 0, 0
            mpc.reset()
    if bar is not None:
        bar.close()
    if xs:
        data = data.concat(Transitions(torch.stack(xs), torch.stack(us), torch.stack(xns)))
    log.append(f"{'balanced' if balanced else 'NOT balanced'} after {steps} MPC steps, {retrains} retrains")
    final = fit(model, data, config.final_fit, g_fit, update_normalisation=False, progress=progress,
                desc=f"{task.name} final fit")
    log.append(f"final fit: {len(data)} samples, {final.epochs_run} epochs (best {final.best_epoch}), "
               f"test rmse {final.test_rmse}")
    return OnlineResult(model=model, data=data, balanced=balanced, mpc_steps=steps, retrains=retrains,
                        final_fit=final, log=log)


#: SMPPI settings of the online protocol, written out (not SMPPIConfig's defaults) so that a later
#: retuning of those defaults does not silently change what `toast train` reproduces.
PENDULUM_TRAINING_SMPPI: dict = dict(
    num_samples=1000, horizon=15, action_min=(-2.0,), action_max=(2.0,), control_min=(-8.0,), control_max=(8.0,),
    noise_sigma=(0.01,), temperature=0.3, perturbation_weight=0.1, smoothness_weight=(0.03,), action_dt=1.0,
    pure_noise_fraction=0.01)
CARTPOLE_TRAINING_SMPPI: dict = dict(
    num_samples=1000, horizon=15, action_min=(-10.0,), action_max=(10.0,), control_min=(-1.0,), control_max=(1.0,),
    noise_sigma=(5.0,), temperature=10.0, perturbation_weight=0.1, smoothness_weight=(0.03,), action_dt=1.0,
    pure_noise_fraction=0.01)

def pendulum_task(dt: float = 0.1, smppi_config: object | None = None, hidden: Sequence[int] = (32, 32)) -> OnlineTask:
    """The paper's pendulum swing-up: Gymnasium physics, cost th^2 + 0.1 th_dot^2, torque +-2."""
    from toast_controller.costs import PendulumCost
    from toast_controller.dynamics.analytic import PendulumDynamics
    from toast_controller.dynamics.neural import pendulum_spec
    from toast_controller.smppi import SMPPIConfig

    return OnlineTask(
        name="pendulum", spec=pendulum_spec(dt=dt, hidden=tuple(hidden)),
        plant=PendulumDynamics(dt=dt, substeps=max(1, int(round(dt / 0.01)))),
        state_low=(-math.pi, -8.0), state_high=(math.pi, 8.0), action_low=(-2.0,), action_high=(2.0,),
        start_state=(math.pi, 0.0), start_noise=(0.3, 0.3), running_cost=PendulumCost("up"),
        smppi_config=smppi_config if smppi_config is not None else SMPPIConfig(**PENDULUM_TRAINING_SMPPI),
        balance_angle=0, balance_rate=1)


def cartpole_task(dt: float = 0.1, smppi_config: object | None = None, hidden: Sequence[int] = (32, 32)) -> OnlineTask:
    """The paper's cart-pole swing-up: Gymnasium physics, cost 50x^2+10x_dot^2+10th^2+th_dot^2, force +-10."""
    from toast_controller.costs import CartpoleCost
    from toast_controller.dynamics.analytic import CartpoleDynamics
    from toast_controller.dynamics.neural import cartpole_spec
    from toast_controller.smppi import SMPPIConfig

    return OnlineTask(
        name="cartpole", spec=cartpole_spec(dt=dt, hidden=tuple(hidden)),
        plant=CartpoleDynamics(dt=dt, substeps=max(1, int(round(dt / 0.01)))),
        state_low=(-2.0, -4.0, -math.pi, -10.0), state_high=(2.0, 4.0, math.pi, 10.0),
        action_low=(-10.0,), action_high=(10.0,),
        start_state=(0.0, 0.0, math.pi, 0.0), start_noise=(0.2, 0.2, 0.3, 0.3), running_cost=CartpoleCost("up"),
        smppi_config=smppi_config if smppi_config is not None else SMPPIConfig(**CARTPOLE_TRAINING_SMPPI),
        balance_angle=2, balance_rate=3)


# -- offline training (the train command's --data path) ---------------------------------------------
class DatasetError(ValueError):
    """A dataset file that cannot train the model (missing, unreadable, wrong shapes or period)."""


def load_transitions(path: Path, spec: NeuralModelSpec) -> Transitions:
    """Transitions from an .npz with arrays x [N, n], u [N, m], x_next [N, n], optional past
    [N, H-1, n+m] (required for H > 1) and optional scalar dt, which must equal ``spec.dt``."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    try:
        npz = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: not a readable .npz file ({exc})") from None
    for key in ("x", "u", "x_next"):
        if key not in npz:
            raise DatasetError(f"{path}: missing array {key!r} (need x, u, x_next[, past])")
    if "dt" in npz:  # a dataset that records its sampling period (the vehicle data generator does) must match
        data_dt = float(npz["dt"])
        if not math.isclose(data_dt, spec.dt, rel_tol=1e-9):
            raise DatasetError(f"{path}: sampled every dt = {data_dt} s, but the model step is "
                               f"--dt {spec.dt} s (the model must predict one sampling period)")
    n, m = spec.state_dim, spec.action_dim
    x, u, xn = (torch.as_tensor(npz[k], dtype=torch.float64) for k in ("x", "u", "x_next"))
    if x.ndim != 2 or x.shape[1] != n:
        raise DatasetError(f"{path}: x: expected shape [N, {n}] ({', '.join(spec.state_names)}), got {tuple(x.shape)}")
    if u.ndim != 2 or u.shape[1] != m:
        raise DatasetError(f"{path}: u: expected shape [N, {m}] ({', '.join(spec.action_names)}), got {tuple(u.shape)}")
    past = None
    if spec.history > 1:
        if "past" not in npz:
            raise DatasetError(f"{path}: the model has a history of H={spec.history}: array 'past' "
                               f"[N, {spec.history - 1}, {n + m}] is missing")
        past = torch.as_tensor(npz["past"], dtype=torch.float64)
        if past.shape[1:] != (spec.history - 1, n + m):
            raise DatasetError(f"{path}: past: expected shape [N, {spec.history - 1}, {n + m}], got {tuple(past.shape)}")
    try:
        return Transitions(x, u, xn, past)
    except ValueError as exc:
        raise DatasetError(f"{path}: {exc}") from None


def dataset_generator(path: Path) -> str | None:
    """The command that wrote a dataset, when it recorded one (tools/gen_vehicle_data.py does)."""
    with np.load(path, allow_pickle=False) as npz:
        return str(npz["generator_command"]) if "generator_command" in npz else None


def train_offline(spec: NeuralModelSpec, data: Transitions, config: FitConfig, seed: int, *, progress: bool = False,
                  desc: str = "offline fit") -> tuple[NeuralDynamics, FitResult]:
    """A new network of ``spec`` fitted to ``data``: weights from ``seed``, the split and batches
    from ``seed + 1`` (so the same seed and data give the same model)."""
    torch.manual_seed(seed)
    model = NeuralDynamics(spec)
    result = fit(model, data, config, torch.Generator().manual_seed(seed + 1), progress=progress, desc=desc)
    return model, result


def one_step_error_table(spec: NeuralModelSpec, rows: list[tuple[str, list[float], list[float]]]) -> str:
    """The one-step errors of the predicted states (paper Table I layout): RMSE / max per state."""
    idx = [spec.state_names.index(s) for s in spec.predicted]
    width = max(len(r[0]) for r in rows)
    head = "one-step error over dt, E_RMS / E_max: " + ", ".join(spec.predicted)
    lines = [head]
    for label, rmse, mx in rows:
        cells = "  ".join(f"{rmse[i]:.4f} / {mx[i]:.4f}" for i in idx)
        lines.append(f"  {label:<{width}}  {cells}")
    return "\n".join(lines)
