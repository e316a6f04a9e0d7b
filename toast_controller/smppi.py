"""SMPPI: Smooth Model Predictive Path Integral control (Kim et al., RA-L 2022), batched in torch.

SMPPI lifts the sampled variable one derivative up: it samples the *control* ``U`` (a rate of the
action) and integrates it into the *action* ``A`` that is applied, so the action sequence stays
smooth without a filter. One ``command(x0)`` (``notes/smppi_toast.md``), with K samples, horizon T:

1. ``eps[k,t] ~ N(mu, Sigma)``; ``v[k,t] = clip(U[t] + eps[k,t], control_min, control_max)``
   (a fraction of the samples are pure noise: ``v = clip(eps)``, without ``U``).
2. ``a[k,t] = clip(A[t] + v[k,t] * dt_a, action_min, action_max)`` (element-wise per t).
3. Effective noise after both clips: ``eps~[k,t] = (a[k,t] - A[t]) / dt_a - U[t]``.
4. Rollout ``x[k,t+1] = F(x[k,t], a[k,t])``: one batched dynamics call per horizon step.
5. ``S_k = phi(x_T) + sum_t q(x_{t+1}, a_t) + gamma sum_t U_t^T Sigma^-1 eps~_t
   + sum_{t<T-1} (a_{t+1} - a_t)^T W (a_{t+1} - a_t)``.
6. ``w = softmax(-(S - min S) / lambda)``.
7. ``U += sum_k w_k eps~_k``; ``A += U dt_a``; apply ``A[0]``.
8. Before the next command: ``U`` shifts left with ``U[T-1] = 0``, ``A`` with ``A[T-1] = A[T-2]``.

Implementation choices (why): buffers are preallocated; noise and actions are stored
sample-minor, [T, m, K], so every per-dimension clip runs over contiguous memory and the sums over
samples (perturbation cost, smoothness cost, update) are matrix-vector products; the dynamics sees
each step's actions as a [K, m] view. One noise draw per command from the caller's ``torch.Generator``;
the running cost is evaluated once on all T*K predicted states after the rollout (so it must be
time-invariant); nothing in ``command`` reads a tensor value on the host, so on CUDA the whole
command is queued without synchronisation. ``torch.inference_mode`` skips autograd bookkeeping;
tensors handed out (the action, the sequences) are clones usable with autograd.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch

from toast_controller.config import SMPPIConfig
from toast_controller.dynamics import BatchedDynamics

RunningCost = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
TerminalCost = Callable[[torch.Tensor], torch.Tensor]


class SMPPI:
    """Batched SMPPI controller over any ``BatchedDynamics`` and running/terminal costs.

    ``running_cost(x_next[N, n], a[N, m]) -> [N]`` (time-invariant; N = T*K in one call) and the
    optional ``terminal_cost(x_T[K, n]) -> [K]`` must be batched torch functions. All random draws
    come from ``generator`` (a seeded ``torch.Generator`` on ``device``), so the same seed gives
    bit-identical commands on the same machine. ``compile_rollout=True`` runs the horizon loop
    through ``torch.compile`` (see ``docs/benchmarks.md`` "SMPPI" for when that pays).
    """

    def __init__(
        self,
        dynamics: BatchedDynamics,
        running_cost: RunningCost,
        terminal_cost: TerminalCost | None = None,
        config: SMPPIConfig | None = None,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        *,
        generator: torch.Generator,
        compile_rollout: bool = False,
    ) -> None:
        self.config = cfg = config if config is not None else SMPPIConfig()
        self.device = torch.device(device)
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.dtype = dtype
        if not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator, got {type(generator).__name__}")
        if torch.device(generator.device).type != self.device.type:
            raise ValueError(f"generator is on {generator.device}, the controller on {self.device}")
        self.generator = generator
        for name in ("state_dim", "action_dim", "dt"):
            if not hasattr(dynamics, name):
                raise TypeError(f"dynamics {type(dynamics).__name__} lacks the attribute {name!r}")
        if dynamics.action_dim != cfg.action_dim:
            raise ValueError(
                f"dynamics.action_dim = {dynamics.action_dim} but the config bounds have {cfg.action_dim} entries"
            )
        if not callable(running_cost) or (terminal_cost is not None and not callable(terminal_cost)):
            raise TypeError("running_cost and terminal_cost must be callables")
        self.dynamics = dynamics
        self.running_cost = running_cost
        self.terminal_cost = terminal_cost
        self.state_dim = int(dynamics.state_dim)
        self.action_dim = m = cfg.action_dim
        K, T = cfg.num_samples, cfg.horizon

        opts = dict(device=self.device, dtype=dtype)
        vec = lambda v: torch.tensor(v, **opts)  # noqa: E731
        with torch.inference_mode():
            cov = cfg.noise_covariance()
            self._diagonal = bool(np.count_nonzero(cov - np.diag(np.diag(cov))) == 0)
            self._noise_std = [float(v) for v in np.sqrt(np.diag(cov))]  # host floats: no sync
            self._noise_chol = vec(np.linalg.cholesky(cov))
            self._sigma_inv = vec(np.linalg.inv(cov))
            self._noise_mu = vec(cfg.noise_mu) if cfg.noise_mu is not None else None
            self._w_smooth_rep = vec(list(cfg.smoothness_weight) * max(T - 1, 1))
            # Preallocated per-command work buffers: noise and actions sample-minor [T, m, K] (each
            # per-dimension op runs over contiguous K, reductions over samples are matrix-vector
            # products), predicted states [T, K, n] as the dynamics returns them.
            self._eps = torch.empty(T, m, K, **opts)
            self._actions = torch.empty(T, m, K, **opts)
            self._actions_tkm = torch.empty(T, K, m, **opts)
            self._diff = torch.empty(max(T - 1, 0), m, K, **opts)
            self._states = torch.empty(T, K, self.state_dim, **opts)
            self._x0 = torch.zeros(self.state_dim, **opts)
            self._x0_rows = torch.zeros(K, self.state_dim, **opts)
            self._U = torch.zeros(T, m, **opts)
            self._A = torch.zeros(T, m, **opts)
            self._costs = torch.zeros(K, **opts)
            self._weights = torch.full((K,), 1.0 / K, **opts)
        self._n_guided = K - cfg.num_pure_noise
        # Opt-in: the whole horizon loop (T model calls) traced into one graph by torch.compile.
        # Results differ from eager by rounding only and repeat bit for bit; compiling takes
        # seconds to minutes at the first command, so it is off by default.
        self._compiled_rollout = torch.compile(self._rollout, dynamic=False) if compile_rollout else None
        self._shift_pending = False
        self._commands = 0

    # ----------------------------------------------------------------------------------------
    def reset(self, initial_action: torch.Tensor | np.ndarray | Sequence[float] | None = None) -> None:
        """Forget the nominal sequences, e.g. at the start of a new episode: U = 0 and A = 0, or
        A held at ``initial_action`` ([action_dim], inside the action bounds) over the horizon,
        so that a plant that must not start from a zero action (a car at speed) is not braked."""
        with torch.inference_mode():
            self._U.zero_()
            if initial_action is None:
                self._A.zero_()
            else:
                a0 = torch.as_tensor(initial_action, dtype=self._A.dtype).reshape(-1).to(self._A.device)
                if a0.numel() != self._A.shape[1]:
                    raise ValueError(f"SMPPI.reset: initial_action has {a0.numel()} values, "
                                     f"expected {self._A.shape[1]}")
                self._A.copy_(a0.expand_as(self._A))
        self._shift_pending = False
        self._commands = 0

    def shift(self) -> None:
        """Advance the nominal sequences by one model step: U[T-1] = 0, A[T-1] = A[T-2].

        ``command`` does this itself before each command but the first when
        ``config.shift_nominal`` is set; call it by hand only with ``shift_nominal=False``.
        """
        with torch.inference_mode():
            if self.config.horizon > 1:
                self._U[:-1] = self._U[1:].clone()
                self._A[:-1] = self._A[1:].clone()
            self._U[-1].zero_()
        self._shift_pending = False

    def command(self, x0: torch.Tensor | np.ndarray | Sequence[float]) -> torch.Tensor:
        """Optimise from state ``x0`` ([state_dim]) and return the action to apply now ([action_dim])."""
        x0 = self._check_state(x0)
        if self._shift_pending and self.config.shift_nominal:
            self.shift()
        cfg = self.config
        dt_a = float(cfg.action_dt)
        with torch.inference_mode():
            self._x0.copy_(x0, non_blocking=True)
            U, A = self._U, self._A
            eps, act, states = self._eps, self._actions, self._states  # [T, m, K], [T, m, K], [T, K, n]
            T, m, K = eps.shape
            # 1. one fused noise draw, coloured; v = clip(U + eps) for the guided samples
            torch.randn(eps.shape, generator=self.generator, out=eps)
            if self._diagonal:
                for j, std in enumerate(self._noise_std):
                    eps[:, j].mul_(std)
            else:
                eps.copy_(torch.matmul(self._noise_chol, eps))
            if self._noise_mu is not None:
                eps.add_(self._noise_mu.view(1, m, 1))
            eps[:, :, : self._n_guided].add_(U.unsqueeze(2))
            for j, (lo, hi) in enumerate(zip(cfg.control_min, cfg.control_max)):
                eps[:, j].clamp_(lo, hi)
            # 2. integrate once per horizon index, clip to the action bounds
            torch.add(A.unsqueeze(2), eps, alpha=dt_a, out=act)
            for j, (lo, hi) in enumerate(zip(cfg.action_min, cfg.action_max)):
                act[:, j].clamp_(lo, hi)
            # 3. effective noise after both clips (eps buffer reused)
            eps_eff = torch.sub(act, A.unsqueeze(2), out=eps)
            if dt_a != 1.0:
                eps_eff.div_(dt_a)
            eps_eff.sub_(U.unsqueeze(2))
            # 4. rollout, one batched dynamics call per step (actions as [K, m] views)
            x = self._x0_rows
            x.copy_(self._x0.expand(K, self.state_dim))  # contiguous like every later step's input
            if self._compiled_rollout is not None:
                states.copy_(self._compiled_rollout(x, act))
            else:
                for t in range(T):
                    states[t].copy_(self._step(x, act[t].T))
                    x = states[t]  # the model may reuse its output buffer at the next call
            # 5. costs
            n = self.state_dim
            a_flat = self._actions_tkm.copy_(act.transpose(1, 2)).view(T * K, m)  # the cost's layout
            q = self.running_cost(states.view(T * K, n), a_flat)
            if q.shape != (T * K,):
                raise ValueError(f"running_cost returned shape {tuple(q.shape)}, expected ({T * K},) (one per row)")
            S = q.view(T, K).sum(0)
            if self.terminal_cost is not None:
                phi = self.terminal_cost(states[-1])
                if phi.shape != (K,):
                    raise ValueError(f"terminal_cost returned shape {tuple(phi.shape)}, expected ({K},)")
                S = S + phi
            if cfg.perturbation_weight != 0.0:
                g = (U @ self._sigma_inv).mul_(cfg.perturbation_weight).view(T * m)
                S = S.addmv_(eps_eff.view(T * m, K).T, g)
            if T > 1:
                d = torch.sub(act[1:], act[:-1], out=self._diff).square_()
                S = S.addmv_(d.view((T - 1) * m, K).T, self._w_smooth_rep)
            big = torch.finfo(self.dtype).max / 4  # a blown-up rollout gets zero weight, never NaN
            S = S.nan_to_num_(nan=big, posinf=big, neginf=big)
            self._costs.copy_(S)
            # 6.-7. weights and update
            # beta = min S first: the best sample gets exp(0), so even all-blown-up rollouts give
            # finite weights (uniform), never NaN; -inf from a huge (S - beta) / lambda weighs 0
            torch.softmax(S.sub_(S.min()).mul_(-1.0 / cfg.temperature), dim=0, out=self._weights)
            U.add_((eps_eff.view(T * m, K) @ self._weights).view(T, m))
            A.add_(U, alpha=dt_a)
            for j, (lo, hi) in enumerate(zip(cfg.action_min, cfg.action_max)):
                A[:, j].clamp_(lo, hi)
        self._shift_pending = True
        self._commands += 1
        return A[0].clone()

    def _step(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        x_next = self.dynamics(x, a)
        if x_next.shape != x.shape:
            raise ValueError(f"dynamics returned shape {tuple(x_next.shape)}, expected {tuple(x.shape)}")
        return x_next

    def _rollout(self, x: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The horizon loop as one pure function (what ``compile_rollout`` hands to torch.compile)."""
        xs = []
        for t in range(act.shape[0]):
            x = self._step(x, act[t].T).clone()  # clone: the model may reuse its output buffer
            xs.append(x)
        return torch.stack(xs)

    # ---- what the controller unit logs or reuses --------------------------------------------
    @property
    def action_sequence(self) -> torch.Tensor:
        """The nominal action sequence A ([T, m]) planned by the last command (A[0] was returned)."""
        return self._A.clone()

    @property
    def control_sequence(self) -> torch.Tensor:
        """The nominal lifted control sequence U ([T, m]) of the last command."""
        return self._U.clone()

    @property
    def rollout_states(self) -> torch.Tensor:
        """Predicted states of every sample of the last command, [T, K, n] (x_1..x_T)."""
        return self._states.clone()

    @property
    def rollout_actions(self) -> torch.Tensor:
        """Sampled actions of the last command, [T, K, m]."""
        return self._actions.transpose(1, 2).clone()

    @property
    def sample_costs(self) -> torch.Tensor:
        """S_k of the last command, [K]."""
        return self._costs.clone()

    @property
    def sample_weights(self) -> torch.Tensor:
        """Importance weights w_k of the last command, [K]."""
        return self._weights.clone()

    def cost_stats(self) -> dict[str, float]:
        """min / mean of S_k and the effective sample size of the last command (synchronises)."""
        with torch.inference_mode():
            ess = 1.0 / torch.sum(self._weights * self._weights)
            vals = torch.stack([self._costs.min(), self._costs.mean(), ess]).tolist()
        return {"cost_min": vals[0], "cost_mean": vals[1], "effective_samples": vals[2]}

    def predicted_next_state(self) -> torch.Tensor:
        """x1* = F(x0, A[0]) for the last command's x0 ([state_dim]); one single-row model call."""
        if self._commands == 0:
            raise RuntimeError("predicted_next_state() needs a command() first")
        with torch.inference_mode():
            x1 = self.dynamics(self._x0.unsqueeze(0), self._A[:1])
        return x1[0].clone()

    # ----------------------------------------------------------------------------------------
    def _check_state(self, x0: torch.Tensor | np.ndarray | Sequence[float]) -> torch.Tensor:
        if isinstance(x0, torch.Tensor):
            t = x0.detach()
        else:
            t = torch.as_tensor(np.asarray(x0, dtype=np.float64))
        if t.dim() != 1 or t.shape[0] != self.state_dim:
            raise ValueError(f"SMPPI.command: x0 must have shape [{self.state_dim}], got {tuple(t.shape)}")
        if t.device.type == "cpu" and not bool(torch.isfinite(t).all()):
            raise ValueError(f"SMPPI.command: x0 has non-finite entries: {t.tolist()}")
        return t.to(dtype=self.dtype)
