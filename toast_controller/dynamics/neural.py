"""The paper's neural dynamics: a residual tanh MLP over configurable features of (state, action).

One step of the model advances the controller state by the MPC period ``dt``:

- the network sees ``features(x_t, u_t)`` (for example ``sin(theta), cos(theta), theta_dot, u``),
  optionally followed by the same features of the H-1 previous (state, action) pairs (paper Eq. 15);
- it predicts the *residual* of the ``predicted`` states: ``x_{t+1}[p] = x_t[p] + net(...)`` (paper
  Eq. 17, 19);
- the remaining states follow explicit kinematics, so the network never has to learn an integrator:
  ``integrated`` pairs ``(position, rate)`` use ``position += rate * dt`` (paper Eq. 20, cart-pole), and
  ``planar`` names ``(vx, vy, r, px, py, yaw)`` use ``p += R(yaw) [vx, vy] dt``, ``yaw += r dt`` (Eq. 16).

Inputs and outputs are normalised with statistics stored as buffers of the module (so they travel in
the model file with the weights). Everything is written with plain torch ops so that ``torch.func``
can take Jacobians through the network *and* the kinematics (:mod:`toast_controller.jacobians`).
"""
from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from toast_controller.angles import wrap_angle

_FEATURE_RE = re.compile(r"^(?:(sin|cos)\((\w+)\)|(\w+))$")
#: Smallest standard deviation used for normalisation (a constant feature must not divide by 0).
MIN_STD = 1e-6


@dataclass(frozen=True)
class NeuralModelSpec:
    """What the network sees and predicts; stored in the model file and checked on load."""

    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    features: tuple[str, ...]
    predicted: tuple[str, ...]
    dt: float
    hidden: tuple[int, ...] = (32, 32)
    history: int = 1
    integrated: tuple[tuple[str, str], ...] = ()
    planar: tuple[str, ...] = ()
    angle_states: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        # Normalise lists (e.g. from JSON / torch.load) to tuples so the spec is hashable and comparable.
        for name in ("state_names", "action_names", "features", "predicted", "hidden", "planar", "angle_states"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        object.__setattr__(self, "integrated", tuple(tuple(p) for p in self.integrated))
        self.validate()

    def validate(self) -> None:
        states, actions = list(self.state_names), list(self.action_names)
        names = states + actions
        if not states or not actions:
            raise ValueError("spec: state_names and action_names must not be empty")
        if len(set(names)) != len(names):
            raise ValueError(f"spec: state and action names must be unique, got {names}")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"spec: dt must be a positive number of seconds, got {self.dt!r}")
        if int(self.history) != self.history or self.history < 1:
            raise ValueError(f"spec: history must be an integer >= 1 (pairs incl. the current one), got {self.history!r}")
        if not self.hidden or any(int(h) != h or h < 1 for h in self.hidden):
            raise ValueError(f"spec: hidden must be a non-empty list of positive widths, got {self.hidden!r}")
        if not self.features:
            raise ValueError("spec: features must not be empty")
        for f in self.features:
            m = _FEATURE_RE.match(f)
            var = (m.group(2) or m.group(3)) if m else None
            if var not in names:
                raise ValueError(
                    f"spec: feature {f!r} is not 'name', 'sin(name)' or 'cos(name)' of a state/action in {names}")
        roles: dict[str, str] = {}

        def claim(name: str, role: str) -> None:
            if name not in states:
                raise ValueError(f"spec: {role} state {name!r} is not one of the states {states}")
            if name in roles:
                raise ValueError(f"spec: state {name!r} is both {roles[name]} and {role}")
            roles[name] = role

        for p in self.predicted:
            claim(p, "predicted")
        for pair in self.integrated:
            if len(pair) != 2 or pair[1] not in states:
                raise ValueError(f"spec: integrated entry {pair!r} must be (position, rate) of states {states}")
            claim(pair[0], "integrated")
        if self.planar:
            if len(self.planar) != 6 or any(p not in states for p in self.planar):
                raise ValueError(f"spec: planar must name the states (vx, vy, r, px, py, yaw), got {self.planar!r}")
            for p in self.planar[3:]:
                claim(p, "planar-kinematic")
            for p in self.planar[:3]:
                if p not in self.predicted:
                    raise ValueError(f"spec: planar velocity {p!r} must be a predicted state")
        missing = [s for s in states if s not in roles]
        if missing:
            raise ValueError(f"spec: states {missing} are neither predicted, integrated nor planar-kinematic")
        if not self.predicted:
            raise ValueError("spec: at least one state must be predicted by the network")
        for a in self.angle_states:
            if a not in states:
                raise ValueError(f"spec: angle state {a!r} is not one of the states {states}")

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def action_dim(self) -> int:
        return len(self.action_names)

    @property
    def input_dim(self) -> int:
        return len(self.features) * self.history

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()} | {
            "integrated": [list(p) for p in self.integrated]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "NeuralModelSpec":
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"spec: unknown keys {sorted(unknown)}")
        return cls(**d)


def pendulum_spec(dt: float = 0.1, hidden: tuple[int, ...] = (32, 32)) -> NeuralModelSpec:
    """Paper Eq. 17: [theta, theta_dot] += net(sin th, cos th, th_dot, u); two 32-wide tanh layers."""
    return NeuralModelSpec(
        state_names=("theta", "theta_dot"), action_names=("u",),
        features=("sin(theta)", "cos(theta)", "theta_dot", "u"),
        predicted=("theta", "theta_dot"), dt=dt, hidden=hidden, angle_states=("theta",))


def cartpole_spec(dt: float = 0.1, hidden: tuple[int, ...] = (32, 32)) -> NeuralModelSpec:
    """Paper Eq. 19-20: [x_dot, th_dot] += net(sin th, cos th, th_dot, force); x, th by Euler."""
    return NeuralModelSpec(
        state_names=("x", "x_dot", "theta", "theta_dot"), action_names=("force",),
        features=("sin(theta)", "cos(theta)", "theta_dot", "force"),
        predicted=("x_dot", "theta_dot"), integrated=(("x", "x_dot"), ("theta", "theta_dot")),
        dt=dt, hidden=hidden, angle_states=("theta",))


def vehicle_spec(dt: float = 0.1, hidden: tuple[int, ...] = (64, 64, 64, 64), history: int = 4) -> NeuralModelSpec:
    """Paper Sec. II-D: history of H=4 (vx, vy, r, steer, v_des), 4 tanh layers, kinematics Eq. 16."""
    return NeuralModelSpec(
        state_names=("vx", "vy", "r", "px", "py", "yaw"), action_names=("steer", "v_des"),
        features=("vx", "vy", "r", "steer", "v_des"), predicted=("vx", "vy", "r"),
        planar=("vx", "vy", "r", "px", "py", "yaw"), dt=dt, hidden=hidden, history=history,
        angle_states=("yaw",))


class NeuralDynamics(nn.Module):
    """The learned model, following the ``BatchedDynamics`` contract of :mod:`toast_controller.dynamics`.

    ``predict(x, u, past)`` is the model of the physical state: ``x`` ``(..., n)``, ``u`` ``(..., m)``
    and, only when ``spec.history > 1``, ``past`` ``(..., H-1, n + m)`` with the H-1 previous
    (state, action) pairs, most recent first.

    ``__call__(x, a)`` is the Markov rollout form SMPPI uses: for H = 1 it is ``predict``; for H > 1
    the rollout state is augmented, ``[x_t, x_{t-1}, a_{t-1}, ..., x_{t-H+1}, a_{t-H+1}]``
    (``state_dim`` = that width, ``physical_state_dim`` = n), and the call returns the shifted window.
    """

    def __init__(self, spec: NeuralModelSpec) -> None:
        super().__init__()
        self.spec = spec
        names = list(spec.state_names) + list(spec.action_names)
        self._feature_ops: list[tuple[str, int]] = []
        for f in spec.features:
            m = _FEATURE_RE.match(f)
            assert m is not None
            op = m.group(1) or "id"
            self._feature_ops.append((op, names.index(m.group(2) or m.group(3))))
        idx = {s: i for i, s in enumerate(spec.state_names)}
        self._predicted_idx = [idx[s] for s in spec.predicted]
        self._integrated_idx = [(idx[p], idx[r]) for p, r in spec.integrated]
        self._planar_idx = [idx[s] for s in spec.planar]
        self.angle_indices: tuple[int, ...] = tuple(idx[a] for a in spec.angle_states)
        widths = [spec.input_dim, *spec.hidden]
        layers: list[nn.Module] = []
        for w_in, w_out in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(w_in, w_out), nn.Tanh()]
        layers.append(nn.Linear(widths[-1], len(spec.predicted)))
        self.net = nn.Sequential(*layers)
        self.register_buffer("input_mean", torch.zeros(spec.input_dim))
        self.register_buffer("input_std", torch.ones(spec.input_dim))
        self.register_buffer("output_mean", torch.zeros(len(spec.predicted)))
        self.register_buffer("output_std", torch.ones(len(spec.predicted)))

    # -- sizes ------------------------------------------------------------------------------------
    @property
    def physical_state_dim(self) -> int:
        return self.spec.state_dim

    @property
    def action_dim(self) -> int:
        return self.spec.action_dim

    @property
    def pair_dim(self) -> int:
        return self.spec.state_dim + self.spec.action_dim

    @property
    def state_dim(self) -> int:
        """Width of the rollout state (physical state plus the flattened history)."""
        return self.spec.state_dim + (self.spec.history - 1) * self.pair_dim

    @property
    def dt(self) -> float:
        return float(self.spec.dt)

    @property
    def history(self) -> int:
        return int(self.spec.history)

    # -- the model --------------------------------------------------------------------------------
    def pair_features(self, xu: torch.Tensor) -> torch.Tensor:
        """Features of (state, action) pairs given as one tensor ``(..., n + m)``."""
        cols = []
        for op, i in self._feature_ops:
            v = xu[..., i]
            cols.append(torch.sin(v) if op == "sin" else torch.cos(v) if op == "cos" else v)
        return torch.stack(cols, dim=-1)

    def network_input(self, x: torch.Tensor, u: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        """Un-normalised network input: features of the current pair, then of the past pairs."""
        feats = self.pair_features(torch.cat([x, u], dim=-1))
        H = self.spec.history
        if H == 1:
            if past is not None and past.shape[-2] != 0:
                raise ValueError(f"model has no history (H=1) but past of shape {tuple(past.shape)} was given")
            return feats
        if past is None:
            raise ValueError(f"model uses a history of H={H} pairs: pass past of shape (..., {H - 1}, {self.pair_dim})")
        if past.shape[-2:] != (H - 1, self.pair_dim):
            raise ValueError(f"past must have shape (..., {H - 1}, {self.pair_dim}), got {tuple(past.shape)}")
        past_feats = self.pair_features(past).flatten(-2)
        batch = torch.broadcast_shapes(feats.shape[:-1], past_feats.shape[:-1])
        return torch.cat([feats.expand(*batch, -1), past_feats.expand(*batch, -1)], dim=-1)

    def residual(self, x: torch.Tensor, u: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        """Predicted change of the ``predicted`` states over one period (un-normalised)."""
        z = (self.network_input(x, u, past) - self.input_mean) / self.input_std
        return self.net(z) * self.output_std + self.output_mean

    def predict(self, x: torch.Tensor, u: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        """Next physical state ``(..., n)`` after one period ``dt`` with the action held."""
        if x.shape[-1] != self.physical_state_dim or u.shape[-1] != self.action_dim:
            raise ValueError(f"expected state (..., {self.physical_state_dim}) and action (..., {self.action_dim}), "
                             f"got {tuple(x.shape)} and {tuple(u.shape)}")
        delta = self.residual(x, u, past)
        dt = self.spec.dt
        cols: list[torch.Tensor | None] = [None] * self.physical_state_dim
        for j, i in enumerate(self._predicted_idx):
            cols[i] = x[..., i] + delta[..., j]
        for p, r in self._integrated_idx:
            cols[p] = x[..., p] + x[..., r] * dt
        if self._planar_idx:
            ivx, ivy, ir, ipx, ipy, iyaw = self._planar_idx
            vx, vy, r, yaw = x[..., ivx], x[..., ivy], x[..., ir], x[..., iyaw]
            c, s = torch.cos(yaw), torch.sin(yaw)
            cols[ipx] = x[..., ipx] + (c * vx - s * vy) * dt
            cols[ipy] = x[..., ipy] + (s * vx + c * vy) * dt
            cols[iyaw] = yaw + r * dt
        return torch.stack(cols, dim=-1)  # type: ignore[arg-type]

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Rollout step on the (possibly history-augmented) state; see the class docstring."""
        if x.shape[-1] != self.state_dim:
            raise ValueError(f"rollout state must have {self.state_dim} columns "
                             f"({self.physical_state_dim} physical + history), got {tuple(x.shape)}")
        if self.spec.history == 1:
            return self.predict(x, a)
        x_phys, past = self.split_state(x)
        x_next = self.predict(x_phys, a, past)
        return torch.cat([x_next, self.shift_history(past, x_phys, a).flatten(-2)], dim=-1)

    # -- history helpers --------------------------------------------------------------------------
    def split_state(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rollout state -> (physical state ``(..., n)``, past ``(..., H-1, n + m)``)."""
        n = self.physical_state_dim
        return x[..., :n], x[..., n:].reshape(*x.shape[:-1], self.spec.history - 1, self.pair_dim)

    def shift_history(self, past: torch.Tensor, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """History for the next step: the pair (x, u) becomes the most recent past pair."""
        pair = torch.cat([x, u], dim=-1)[..., None, :]
        return torch.cat([pair, past[..., :-1, :]], dim=-2)

    # -- normalisation ----------------------------------------------------------------------------
    @torch.no_grad()
    def set_normalisation(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Input and residual-output statistics from training data (rows = samples)."""
        for name, data, width in (("inputs", inputs, self.spec.input_dim), ("targets", targets, len(self.spec.predicted))):
            if data.ndim != 2 or data.shape[1] != width or data.shape[0] < 2:
                raise ValueError(f"{name} must be (N >= 2, {width}), got {tuple(data.shape)}")
        dev, dt_ = self.input_mean.device, self.input_mean.dtype
        self.input_mean.copy_(inputs.mean(0).to(dev, dt_))
        self.input_std.copy_(inputs.std(0).clamp_min(MIN_STD).to(dev, dt_))
        self.output_mean.copy_(targets.mean(0).to(dev, dt_))
        self.output_std.copy_(targets.std(0).clamp_min(MIN_STD).to(dev, dt_))

    def target_residual(self, x: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        """Training target: the true change of the predicted states (angles wrapped to (-pi, pi])."""
        d = x_next[..., self._predicted_idx] - x[..., self._predicted_idx]
        for j, i in enumerate(self._predicted_idx):
            if i in self.angle_indices:
                d[..., j] = wrap_angle(d[..., j])
        return d


__all__ = ["NeuralModelSpec", "NeuralDynamics", "pendulum_spec", "cartpole_spec", "vehicle_spec", "wrap_angle"]
