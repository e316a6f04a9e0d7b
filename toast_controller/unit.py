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

The unit never imports the engine; the engine builds it with :func:`build_controller` from the
plant's description (plant_models.registry).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
import torch

from toast_controller.config import (FEEDBACK_KINDS, ControllerConfig, Matrix, matrix,  # noqa: F401
                                     plant_smppi, with_plant_defaults)
from toast_controller.feedback import Feedback, FeedbackOutput, FeedbackPlan, make_feedback
from toast_controller.smppi import SMPPI, SMPPIConfig

if TYPE_CHECKING:
    from plant_models.registry import PlantSpec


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
        if config.smppi is None:
            config = replace(config, smppi=SMPPIConfig())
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
                raise ValueError("ControllerConfig: feedback 'toast' needs Q and R (the paper's values are in each "
                                 "plant's description, plant_models/<plant>.py; build_controller fills them in)")
            Q, R = matrix("Q", cfg.Q, self.n), matrix("R", cfg.R, self.m)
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
@dataclass(frozen=True)
class ControlledPlant:
    """What the controller needs to know of a plant: the part of its description
    (``plant_models.registry.PlantSpec``, which has these fields) that the controller FMU carries
    in its JSON, so the FMU builds its unit without the plant packages."""

    name: str
    states: tuple[str, ...]  # the plant FMU's output names, in the model's state order
    actions: tuple[str, ...]  # the plant FMU's input names, in the model's action order
    model_states: tuple[str, ...]
    model_actions: tuple[str, ...]
    model_history: int | None
    paper_Q: tuple[float, ...]
    paper_R: tuple[float, ...]
    smppi: dict
    running_cost: str  # "module:factory" taking a toast_controller.costs.CostContext
    initial_action: str | None = None  # "module:function" x0 -> start actions

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.actions)

    @classmethod
    def of(cls, plant: object) -> "ControlledPlant":
        """From a plant description (or a ControlledPlant); the factories must be references, not
        callables, to travel in a file."""
        refs = {k: getattr(plant, k) for k in ("running_cost", "initial_action")}
        for k, v in refs.items():
            if v is not None and not isinstance(v, str):
                raise ValueError(f"plant {getattr(plant, 'name', '?')!r}: {k} must be a 'module:attribute' reference "
                                 "to be exported, not a callable")
        return cls(name=plant.name, states=tuple(plant.states), actions=tuple(plant.actions),  # type: ignore[attr-defined]
                   model_states=tuple(plant.model_states), model_actions=tuple(plant.model_actions),  # type: ignore[attr-defined]
                   model_history=plant.model_history, paper_Q=tuple(plant.paper_Q),  # type: ignore[attr-defined]
                   paper_R=tuple(plant.paper_R), smppi=dict(plant.smppi), **refs)  # type: ignore[attr-defined]

    def to_json(self) -> dict:
        from dataclasses import asdict

        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> "ControlledPlant":
        smppi = {k: tuple(v) if isinstance(v, list) else v for k, v in dict(data["smppi"]).items()}
        return cls(**{**data, "smppi": smppi, **{k: tuple(data[k]) for k in
                     ("states", "actions", "model_states", "model_actions", "paper_Q", "paper_R")}})


def straight_ahead(x0: np.ndarray) -> np.ndarray:
    """Start actions (steer, v_des) of a car: straight ahead at the current speed (SMPPI's zero
    action, v_des = 0, would brake)."""
    return np.array([0.0, float(x0[0])])


def build_controller(plant: "PlantSpec | ControlledPlant | str", model_path: str | Path,
                     config: ControllerConfig | None = None, *, target: str | None = None,
                     v_ref: float | None = None, cost_map: object | None = None) -> ControllerUnit:
    """The TOAST controller unit of a plant on a trained model file.

    ``plant`` is a registered plant's name or its description (:mod:`plant_models.registry`); Q, R
    and SMPPI default to the plant's. The model file must fit the plant (state and action names,
    dt = the MPC period, the history the plant asks for). The running cost comes from the plant's
    cost factory with ``target`` (``up`` / ``down`` for the swing tasks), ``v_ref`` (a race's
    reference speed) and ``cost_map`` (a race track's; None: the plant's own)."""
    from toast_controller.costs import CostContext
    from toast_controller.factories import resolve
    from toast_controller.model_file import ModelExpectation, load_model

    if isinstance(plant, str):
        from plant_models.registry import plant as registered_plant

        plant = registered_plant(plant)
    config = with_plant_defaults(config, plant)
    model = load_model(model_path, ModelExpectation(state_names=plant.model_states, action_names=plant.model_actions,
                                                    dt=config.dt_mpc, history=plant.model_history),
                       dtype=config.torch_dtype)
    assert config.smppi is not None
    cost = resolve(plant.running_cost)(CostContext(target=target, horizon=config.smppi.horizon, v_ref=v_ref,
                                                   cost_map=cost_map))
    initial = None if plant.initial_action is None else resolve(plant.initial_action)
    return ControllerUnit(config, model, cost, initial_action=initial)
