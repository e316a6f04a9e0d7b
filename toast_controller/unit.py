"""The controller unit the SIL engine steps every feedback period: SMPPI every dt1, feedback every dt2.

Schedule (paper Algorithm 1): ``step(t, x)`` is called every ``dt_feedback`` (dt2, default 10 ms).
When an MPC period is due (every ``dt_mpc`` = dt1, default 100 ms, the first at ``reset``'s t0) the
unit runs SMPPI from ``x0* = x`` and gets ``u0*``; the feedback then fixes ``x1* = F(x0*, u0*)`` and
the gain ``K`` for the period. Every call returns ``u = clip(u0* - K (x - x~*(t)))`` with the
interpolated reference ``x~*(t)``; ``u0*`` is held between MPC updates. ``internals()`` exposes what
the engine logs.

History models (H > 1): the unit records one (state, action) pair per MPC period -- the state at
the period's start and the mean action actually applied during it -- and hands the last H-1 pairs
to SMPPI (as the augmented rollout state) and to the feedback (for the Jacobians). At reset the
history repeats (x0, midpoint of the action bounds).

The unit never imports the engine; the engine builds it with :func:`build_controller` or directly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from toast_controller.feedback import FEEDBACK_KINDS, Feedback, FeedbackOutput, FeedbackPlan, make_feedback
from toast_controller.smppi import SMPPI, SMPPIConfig

Matrix = tuple[tuple[float, ...], ...]


def _matrix(name: str, value: Sequence[float] | Sequence[Sequence[float]], size: int) -> np.ndarray:
    """A diagonal (``size`` numbers) or a full ``size x size`` matrix from configuration."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and arr.size == size:
        arr = np.diag(arr)
    if arr.shape != (size, size) or not np.all(np.isfinite(arr)):
        raise ValueError(f"ControllerConfig.{name} must be {size} diagonal entries or a {size}x{size} matrix, "
                         f"got {np.asarray(value).tolist()}")
    return arr


@dataclass(frozen=True)
class ControllerConfig:
    """Controller parameters. Defaults: the paper's periods dt1 = 0.1 s, dt2 = 0.01 s; SMPPI's own
    defaults (the pendulum); Q and R from :data:`PAPER_WEIGHTS` when built by a ``build_*_controller``."""

    feedback: str = "toast"  # none | low_gain | high_gain | toast
    dt_mpc: float = 0.1  # dt1: SMPPI period, must equal the model step
    dt_feedback: float = 0.01  # dt2: feedback period = the engine's step
    Q: tuple | None = None  # TOAST state weight: diagonal or full matrix; None: PAPER_WEIGHTS of the plant
    R: tuple | None = None  # TOAST action weight: diagonal or full matrix; None: PAPER_WEIGHTS of the plant
    low_gain: Matrix | None = None  # fixed K (actions x states) for feedback "low_gain"
    high_gain: Matrix | None = None  # fixed K for "high_gain"
    gain_flip_angle: int | None = None  # cart-pole baselines: flip gain columns when cos(x[i]) < 0
    gain_flip_columns: tuple[int, ...] = ()
    gain_vehicle_frame: tuple[int, int, int] | None = None  # fixed gains: (px, py, yaw) -> vehicle-frame columns
    history_linearisation: str = "zero_past"  # toast with a history model: zero_past (paper) | equal_lag
    angle_states: tuple[int, ...] | None = None  # indices wrapped to (-pi, pi] in x - x~*; None: from the model
    smppi: SMPPIConfig = field(default_factory=SMPPIConfig)  # also gives the action bounds
    seed: int = 0  # seeds SMPPI's noise generator
    dtype: str = "float32"  # SMPPI / model precision: float32 | float64
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.feedback not in FEEDBACK_KINDS:
            raise ValueError(f"ControllerConfig.feedback must be one of {', '.join(FEEDBACK_KINDS)}, got {self.feedback!r}")
        for name in ("dt_mpc", "dt_feedback"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"ControllerConfig.{name} must be a positive number of seconds, got {v!r}")
        ratio = self.dt_mpc / self.dt_feedback
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"ControllerConfig: dt_mpc ({self.dt_mpc} s) must be an integer multiple of "
                             f"dt_feedback ({self.dt_feedback} s)")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"ControllerConfig.dtype must be float32 or float64, got {self.dtype!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"ControllerConfig.seed must be a non-negative integer, got {self.seed!r}")
        if self.feedback in ("low_gain", "high_gain") and getattr(self, self.feedback) is None:
            raise ValueError(f"ControllerConfig: feedback {self.feedback!r} needs the matrix {self.feedback} "
                             "(actions x states)")

    @property
    def mpc_every(self) -> int:
        """Feedback steps per MPC period."""
        return int(round(self.dt_mpc / self.dt_feedback))

    @property
    def torch_dtype(self) -> torch.dtype:
        return torch.float32 if self.dtype == "float32" else torch.float64


#: The paper's TOAST weights (diagonals of Q and R) per plant (Sec. III); the vehicle's state order is
#: (vx, vy, r, px, py, yaw) and its actions (steer, v_des), as in the paper's text.
PAPER_WEIGHTS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "pendulum": ((1.0, 0.1), (0.001,)),
    "cartpole": ((1.0, 1.0, 10.0, 10.0), (0.001,)),
    "vehicle": ((5.0, 5.0, 0.01, 0.05, 0.05, 0.025), (0.4, 0.1)),
}

#: The keys of :meth:`ControllerUnit.internals` (the same for every feedback kind).
INTERNALS_KEYS = (
    "t_mpc", "mpc_updated", "interp_s", "x0_star", "u0_star", "x1_star", "K", "reference", "error",
    "feedback_term", "u", "mpc_cost_min", "mpc_cost_mean", "mpc_effective_samples", "riccati_fallback",
    "riccati_fallback_count",
)


class ControllerUnit:
    """TOAST controller unit (see module docstring). ``dynamics`` is the model SMPPI and the feedback
    share (a :class:`~toast_controller.dynamics.neural.NeuralDynamics` or an analytic model);
    ``running_cost`` / ``terminal_cost`` are SMPPI's costs (:mod:`toast_controller.costs`)."""

    def __init__(self, config: ControllerConfig, dynamics: object,
                 running_cost: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
                 terminal_cost: Callable[[torch.Tensor], torch.Tensor] | None = None,
                 initial_action: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.config = cfg = config
        # reset(x0): SMPPI's nominal action sequence and the history's actions start at
        # initial_action(x0) (None: zeros / the midpoint of the action bounds)
        self.initial_action = initial_action
        model_dt = float(getattr(dynamics, "dt"))
        if not math.isclose(model_dt, cfg.dt_mpc, rel_tol=1e-9):
            raise ValueError(f"model step dt = {model_dt} s differs from ControllerConfig.dt_mpc = {cfg.dt_mpc} s; "
                             "the model must predict one MPC period")
        if isinstance(dynamics, torch.nn.Module):
            dynamics = dynamics.to(device=cfg.device, dtype=cfg.torch_dtype).eval()
        self.dynamics = dynamics
        self.n = int(getattr(dynamics, "physical_state_dim", getattr(dynamics, "state_dim")))
        self.m = int(getattr(dynamics, "action_dim"))
        self.history = int(getattr(dynamics, "history", 1))
        if cfg.smppi.action_dim != self.m:
            raise ValueError(f"SMPPI config has {cfg.smppi.action_dim} action bounds, the model {self.m} actions")
        self.angle_states = self._angle_states(cfg, dynamics)
        for i in self.angle_states:
            if not 0 <= i < self.n:
                raise ValueError(f"ControllerConfig.angle_states: index {i} outside the {self.n} states")
        self.action_low = np.asarray(cfg.smppi.action_min, dtype=np.float64)
        self.action_high = np.asarray(cfg.smppi.action_max, dtype=np.float64)
        Q = R = None
        if cfg.feedback == "toast":
            if cfg.Q is None or cfg.R is None:
                raise ValueError("ControllerConfig: feedback 'toast' needs Q and R (the paper's values per plant are "
                                 "in toast_controller.unit.PAPER_WEIGHTS; build_*_controller fills them in)")
            Q, R = _matrix("Q", cfg.Q, self.n), _matrix("R", cfg.R, self.m)
        self.feedback: Feedback = make_feedback(
            cfg.feedback, dynamics, action_low=self.action_low, action_high=self.action_high,
            dt_mpc=cfg.dt_mpc, dt_feedback=cfg.dt_feedback, angle_indices=self.angle_states, Q=Q, R=R,
            low_gain=None if cfg.low_gain is None else np.asarray(cfg.low_gain, dtype=np.float64),
            high_gain=None if cfg.high_gain is None else np.asarray(cfg.high_gain, dtype=np.float64),
            flip_angle=cfg.gain_flip_angle, flip_columns=cfg.gain_flip_columns, history=cfg.history_linearisation,
            vehicle_frame=cfg.gain_vehicle_frame)
        self.generator = torch.Generator(device=cfg.device).manual_seed(cfg.seed)
        self.smppi = SMPPI(dynamics, running_cost, terminal_cost, config=cfg.smppi, device=cfg.device,
                           dtype=cfg.torch_dtype, generator=self.generator)
        self._plan: FeedbackPlan | None = None
        self._out: FeedbackOutput | None = None
        self._t0 = math.nan
        self._mpc_count = 0  # MPC periods since reset: the next is due at t0 + count * dt_mpc (no drift)
        self._mpc_updated = False
        self._cost_stats = {"cost_min": math.nan, "cost_mean": math.nan, "effective_samples": math.nan}
        self._past: np.ndarray | None = None
        self._x0_rollout: np.ndarray | None = None
        self._applied_sum = np.zeros(self.m)
        self._applied_count = 0
        self._fallback_count = 0
        self._t_last = -math.inf

    @staticmethod
    def _angle_states(cfg: ControllerConfig, dynamics: object) -> tuple[int, ...]:
        """Configured angle indices, else the model's (neural: its spec; analytic: theta/yaw names)."""
        if cfg.angle_states is not None:
            return tuple(int(i) for i in cfg.angle_states)
        if hasattr(dynamics, "angle_indices"):
            return tuple(int(i) for i in dynamics.angle_indices)  # type: ignore[attr-defined]
        names = list(getattr(dynamics, "state_names", ()))
        return tuple(i for i, name in enumerate(names) if name in ("theta", "yaw"))

    # ------------------------------------------------------------------------------------------
    def reset(self, t0: float, x0: np.ndarray, reseed: bool = True) -> None:
        """Start a new episode at time ``t0`` from state ``x0``: the first step runs SMPPI.

        ``reseed`` restarts SMPPI's noise stream from ``config.seed`` (the same episode again for
        the same inputs); ``False`` lets it run on, so a race lap restarted on the start line is a
        new draw and not a replay of the first lap (still deterministic for the run's seed)."""
        x0 = self._check_state(x0, "reset")
        if not math.isfinite(t0):  # checked before anything is reset: a refused call changes nothing
            raise ValueError(f"ControllerUnit.reset: t0 must be finite, got {t0!r}")
        if reseed:
            self.generator.manual_seed(self.config.seed)
        a0 = None
        if self.initial_action is not None:
            a0 = np.clip(np.asarray(self.initial_action(x0), dtype=np.float64).reshape(-1),
                         self.action_low, self.action_high)
            if a0.size != self.m or not np.all(np.isfinite(a0)):
                raise ValueError(f"ControllerUnit.reset: initial_action gave {a0.tolist()}, expected {self.m} finite values")
        self.smppi.reset(initial_action=a0)
        self.feedback.reset()
        self._plan, self._out = None, None
        self._t0 = float(t0)
        self._mpc_count = 0
        self._t_last = -math.inf
        self._mpc_updated = False
        self._fallback_count = 0
        self._applied_sum[:] = 0.0
        self._applied_count = 0
        if self.history > 1:
            pair = np.concatenate([x0, 0.5 * (self.action_low + self.action_high) if a0 is None else a0])
            self._past = np.tile(pair, (self.history - 1, 1))

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        """Action for time ``t`` given the measured state ``x`` (call every ``dt_feedback``)."""
        x = self._check_state(x, "step")
        if not math.isfinite(t):
            raise ValueError(f"ControllerUnit.step: time must be finite, got {t!r}")
        if math.isnan(self._t0):
            raise RuntimeError("ControllerUnit.step called before reset(t0, x0)")
        if t < self._t_last:
            raise ValueError(f"ControllerUnit.step: time went backwards ({t} after {self._t_last})")
        self._t_last = t
        tol = 1e-6 * self.config.dt_feedback
        self._mpc_updated = False
        dt1 = self.config.dt_mpc
        if t >= self._t0 + self._mpc_count * dt1 - tol:
            self._run_mpc(t, x)
            while self._t0 + self._mpc_count * dt1 <= t + tol:  # skip periods the caller skipped
                self._mpc_count += 1
        assert self._plan is not None
        self._out = self.feedback.command(self._plan, t, x)
        self._applied_sum += self._out.u
        self._applied_count += 1
        return self._out.u.copy()

    def _run_mpc(self, t: float, x: np.ndarray) -> None:
        if self.history > 1 and self._plan is not None:
            assert self._past is not None
            applied = self._applied_sum / max(self._applied_count, 1)
            pair = np.concatenate([self._plan.x0_star, applied])
            self._past = np.vstack([pair[None, :], self._past[:-1]])
        self._applied_sum[:] = 0.0
        self._applied_count = 0
        x0_rollout = x if self.history == 1 else np.concatenate([x, self._past.reshape(-1)])  # type: ignore[union-attr]
        self._x0_rollout = x0_rollout
        u0 = self.smppi.command(torch.as_tensor(x0_rollout, dtype=torch.float64)).to(torch.float64).cpu().numpy()
        self._cost_stats = self.smppi.cost_stats()
        self._plan = self.feedback.plan(t, x, u0, self._past if self.history > 1 else None)
        if self._plan.fallback:
            self._fallback_count += 1
        self._mpc_updated = True

    def planned_states(self) -> np.ndarray:
        """The states ``[T, n]`` the last MPC command expects: its nominal action sequence rolled out
        through the model from the state it planned from (for displays; not used for control)."""
        if self._plan is None:
            return np.zeros((0, self.n))
        from toast_controller.jacobians import model_dtype

        dtype = model_dtype(self.dynamics)
        actions = self.smppi.action_sequence.to(dtype)
        x = torch.as_tensor(self._x0_rollout, dtype=dtype, device=actions.device).unsqueeze(0)
        out = []
        with torch.inference_mode():
            for a in actions:
                x = self.dynamics(x, a.unsqueeze(0)).clone()  # type: ignore[operator]
                out.append(x[0, : self.n])
        return torch.stack(out).to("cpu", torch.float64).numpy()

    @property
    def history_pairs(self) -> np.ndarray | None:
        """The (state, mean applied action) pairs handed to SMPPI and the feedback, newest first,
        ``[H-1, n+m]`` (a copy); None for a model without history (H = 1)."""
        return None if self._past is None else self._past.copy()

    def _check_state(self, x: np.ndarray, where: str) -> np.ndarray:
        arr = np.asarray(x, dtype=np.float64).reshape(-1)
        if arr.size != self.n:
            raise ValueError(f"ControllerUnit.{where}: state must have {self.n} entries, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"ControllerUnit.{where}: state has non-finite entries {arr.tolist()}")
        return arr

    # ------------------------------------------------------------------------------------------
    def internals(self) -> dict[str, float | list[float]]:
        """Values of the last step for logging; keys :data:`INTERNALS_KEYS` (K is row-major, m x n)."""
        nan_n, nan_m = [math.nan] * self.n, [math.nan] * self.m
        plan, out = self._plan, self._out
        s = math.nan
        if plan is not None:
            s = min(max((self._t_last - plan.t0) / self.config.dt_mpc, 0.0), 1.0)
        return {
            "t_mpc": plan.t0 if plan else math.nan,
            "mpc_updated": 1.0 if self._mpc_updated else 0.0,
            "interp_s": s,
            "x0_star": plan.x0_star.tolist() if plan else nan_n,
            "u0_star": plan.u0_star.tolist() if plan else nan_m,
            "x1_star": plan.x1_star.tolist() if plan else nan_n,
            "K": plan.K.reshape(-1).tolist() if plan else [math.nan] * (self.n * self.m),
            "reference": out.reference.tolist() if out else nan_n,
            "error": out.error.tolist() if out else nan_n,
            "feedback_term": out.feedback_term.tolist() if out else nan_m,
            "u": out.u.tolist() if out else nan_m,
            "mpc_cost_min": float(self._cost_stats["cost_min"]),
            "mpc_cost_mean": float(self._cost_stats["cost_mean"]),
            "mpc_effective_samples": float(self._cost_stats["effective_samples"]),
            "riccati_fallback": 1.0 if (plan is not None and plan.fallback) else 0.0,
            "riccati_fallback_count": float(self._fallback_count),
        }


# ----------------------------------------------------------------------------------------------
def _with_plant_defaults(config: ControllerConfig | None, plant: str) -> ControllerConfig:
    """Fill what the caller left open with the plant's own values: Q, R from :data:`PAPER_WEIGHTS`,
    and :func:`default_smppi` when ``config.smppi`` is still the (pendulum) ``SMPPIConfig()``, whose
    action bounds cannot drive a cart or a car."""
    config = config if config is not None else ControllerConfig()
    Q, R = PAPER_WEIGHTS[plant]
    config = replace(config, Q=Q if config.Q is None else config.Q, R=R if config.R is None else config.R)
    if config.smppi == SMPPIConfig():
        config = replace(config, smppi=default_smppi(plant))
    return config


def build_pendulum_controller(model_path: str | Path, config: ControllerConfig | None = None,
                              target: str = "up") -> ControllerUnit:
    """The pendulum controller on a trained model file (the shipped scenarios use
    ``scenarios/library/models/pendulum_mlp.pt``; the engine passes the path). Q, R default to the
    paper's pendulum values; ``target`` picks the swing-up or swing-down cost."""
    from toast_controller.costs import PendulumCost
    from toast_controller.model_file import ModelExpectation, load_model

    config = _with_plant_defaults(config, "pendulum")
    model = load_model(model_path, ModelExpectation(state_names=("theta", "theta_dot"), action_names=("u",),
                                                    dt=config.dt_mpc, history=1), dtype=config.torch_dtype)
    return ControllerUnit(config, model, PendulumCost(target))


def build_cartpole_controller(model_path: str | Path, config: ControllerConfig | None = None,
                              target: str = "up") -> ControllerUnit:
    """The cart-pole controller on a trained model file; Q, R default to the paper's cart-pole values.
    Without an explicit SMPPI table the official cart-pole SMPPI settings are used."""
    from toast_controller.costs import CartpoleCost
    from toast_controller.model_file import ModelExpectation, load_model

    config = _with_plant_defaults(config, "cartpole")
    model = load_model(model_path, ModelExpectation(state_names=("x", "x_dot", "theta", "theta_dot"),
                                                    action_names=("force",), dt=config.dt_mpc, history=1),
                       dtype=config.torch_dtype)
    return ControllerUnit(config, model, CartpoleCost(target))


#: SMPPI settings of the vehicle (paper Sec. III-C: K = 10000 samples, T = 35 steps of dt1 = 0.1 s).
#: Action bounds: steer within the FMU's road-wheel lock +-0.53 rad; v_des in [0, 14] m/s (the
#: training drives commanded up to about 13 m/s; v_ref = 40 km/h = 11.1 m/s). Control (action
#: change per step, dt_a = 1) bounds: the FMU's steering rate 0.7 rad/s -> 0.07 rad per 0.1 s;
#: 1 m/s per 0.1 s on v_des. Noise, temperature and smoothness are this project's choices (the
#: paper does not give them), tuned in closed loop on the Vehicle FMU (docs/controller.md,
#: "Vehicle: SMPPI for driving"): noise std 0.03 rad / 0.5 m/s per step; lambda = 1000 for costs of
#: order 10^3-10^4 (10000 M summed over the horizon); a strong perturbation weight gamma = 300 and
#: smoothness W = (1e5, 10) damp the lifted control U, which otherwise carries over between
#: commands like momentum and drives a slow weave that leaves the track at the first corner.
VEHICLE_SMPPI: dict = dict(
    num_samples=10000, horizon=35, action_min=(-0.53, 0.0), action_max=(0.53, 14.0),
    control_min=(-0.07, -1.0), control_max=(0.07, 1.0), noise_sigma=(0.03 ** 2, 0.5 ** 2), temperature=1000.0,
    perturbation_weight=300.0, smoothness_weight=(1e5, 10.0), action_dt=1.0, pure_noise_fraction=0.01)


def default_smppi(plant: str) -> SMPPIConfig:
    """The SMPPI settings a plant's controller starts from; a scenario's or an FMU's SMPPI
    parameters override single fields of these (so a partial table never inherits another
    plant's action bounds)."""
    if plant == "pendulum":
        return SMPPIConfig()
    if plant == "cartpole":
        return SMPPIConfig.for_cartpole()
    if plant == "vehicle":
        return SMPPIConfig(**VEHICLE_SMPPI)
    raise ValueError(f"unknown plant {plant!r} (known: pendulum, cartpole, vehicle)")


def build_vehicle_controller(model_path: str | Path, config: ControllerConfig | None = None,
                             track: object | None = None, v_ref: float = 40.0 / 3.6) -> ControllerUnit:
    """The vehicle controller on a trained model file (``scenarios/library/models/vehicle_mlp.pt``).

    State (vx, vy, r, px, py, yaw), actions (steer, v_des). Q, R default to the paper's vehicle
    values; without an explicit SMPPI table :data:`VEHICLE_SMPPI` (K = 10000, T = 35) is used.
    ``track`` is the cost map as an object with ``cost`` (rows x cols grid of M), ``x_min``,
    ``y_min`` and ``pixels_per_meter`` (``plant_models.track.CostMap`` has them); ``None``
    rasterises the 1016 m race track of ``plant_models.track`` (the only import of a plant package,
    and only then). The friction channel of a cost map is not used: friction is unknown to the
    controller, as in the paper.
    """
    from toast_controller.costs import VehicleCost
    from toast_controller.model_file import ModelExpectation, load_model

    config = _with_plant_defaults(config, "vehicle")
    if track is None:
        from plant_models.track import build_cost_map, build_race_track

        track = build_cost_map(build_race_track())
    missing = [a for a in ("cost", "x_min", "y_min", "pixels_per_meter") if not hasattr(track, a)]
    if missing:
        raise ValueError(f"build_vehicle_controller: track must be a cost map with cost, x_min, y_min, "
                         f"pixels_per_meter; {type(track).__name__} lacks {', '.join(missing)}")
    model = load_model(model_path, ModelExpectation(state_names=("vx", "vy", "r", "px", "py", "yaw"),
                                                    action_names=("steer", "v_des"), dt=config.dt_mpc),
                       dtype=config.torch_dtype)
    cost = VehicleCost(np.asarray(track.cost), float(track.x_min), float(track.y_min),  # type: ignore[attr-defined]
                       float(track.pixels_per_meter), v_ref=v_ref, horizon=config.smppi.horizon)  # type: ignore[attr-defined]
    # start from "straight ahead at the current speed", not SMPPI's zero action (v_des = 0 brakes)
    return ControllerUnit(config, model, cost, initial_action=lambda x0: np.array([0.0, x0[0]]))
