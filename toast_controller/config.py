"""Controller configuration: SMPPI's parameters and the TOAST unit's, without torch.

Why a module of its own: the native C controller, the scenario checks and the CAN nodes read and
validate these settings in processes that never import torch (its import takes seconds on a host
and minutes in the emulated vcan VM). ``toast_controller.smppi`` and ``toast_controller.unit``
re-export the classes, so existing imports keep working.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    import torch

    from plant_models.registry import PlantSpec
    from toast_controller.unit import ControlledPlant

Matrix = tuple[tuple[float, ...], ...]

#: The feedback kinds of the paper's comparison (toast_controller.feedback implements them).
FEEDBACK_KINDS = ("none", "low_gain", "high_gain", "toast")
# SMPPI's K and T at most (the controller FMUs' limits; the C library's int32 fields and its own 1e7 / 1e4 are
# far above): a larger count is refused here, before torch or C allocates T x m x K buffers for it
MAX_NUM_SAMPLES = 1_000_000
MAX_PERIOD_S = 3600.0  # dt_mpc, dt_feedback: an hour (a scenario's longest run); 1e308 overflowed their ratio
MAX_HORIZON = 1000


@dataclass(frozen=True)
class SMPPIConfig:
    """SMPPI parameters. Defaults: the pendulum swing-up (K=1000, T=15) at a model step
    dt = dt1 = 0.1 s, the command held for dt1 (TOAST's MPC period), cost th^2 + 0.1 th_dot^2.

    Why these values (tuned on the analytic pendulum, 16 seeds, tests/test_smppi_controller.py):
    a 1.5 s horizon on the unstable upright pendulum amplifies early action noise about 300-fold,
    so the official example's Sigma = 1, lambda = 10 (made for a 50 ms step, 0.75 s horizon)
    gives a noisy command: it swings up but wobbles 0.17-0.37 rad. A small control noise
    (Sigma = 0.01, std 0.1 N m per command) keeps the rollouts near-linear and the weighted
    update precise (|theta| < 0.06 rad held); the lifted control U still accumulates across
    commands, so the swing-up (about 4.2 s from hanging) keeps its pumping. lambda = 0.3 with
    gamma = 0.1 and W = 0.03 balance selection against the smoothness term; dt_a = 1 as in the
    official code (dt_a only rescales U and its bounds). See docs/benchmarks.md "SMPPI".

    Per-dimension values are tuples of length ``action_dim``; ``noise_sigma`` is the covariance of
    the control noise: a tuple of variances (diagonal) or a tuple of rows (full, positive definite).
    """

    num_samples: int = 1000  # K
    horizon: int = 15  # T, in model steps
    action_min: tuple[float, ...] = (-2.0,)  # a_min (pendulum: max torque 2 N m)
    action_max: tuple[float, ...] = (2.0,)  # a_max
    control_min: tuple[float, ...] = (-8.0,)  # u_min, bound of the lifted control (action rate)
    control_max: tuple[float, ...] = (8.0,)  # u_max
    noise_sigma: tuple = (0.01,)  # Sigma (covariance of eps; std 0.1 N m per command at dt_a = 1)
    noise_mu: tuple[float, ...] | None = None  # mu (None: zero mean)
    temperature: float = 0.3  # lambda
    perturbation_weight: float = 0.1  # gamma
    smoothness_weight: tuple[float, ...] = (0.03,)  # diagonal of W
    action_dt: float = 1.0  # dt_a, the action-integration step (official code: 1)
    pure_noise_fraction: float = 0.01  # share of samples drawn around zero control (official: 1 %)
    shift_nominal: bool = True  # shift U and A by one step before each command but the first

    def __post_init__(self) -> None:
        for name, limit in (("num_samples", MAX_NUM_SAMPLES), ("horizon", MAX_HORIZON)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"SMPPIConfig.{name} must be an integer >= 1, got {v!r}")
            if v > limit:
                raise ValueError(f"SMPPIConfig.{name} must be at most {limit}, got {v}")
        for name in ("temperature", "action_dt"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"SMPPIConfig.{name} must be a finite positive number, got {v!r}")
        g = self.perturbation_weight
        if not isinstance(g, (int, float)) or not math.isfinite(g) or g < 0:
            raise ValueError(f"SMPPIConfig.perturbation_weight must be finite and >= 0, got {g!r}")
        f = self.pure_noise_fraction
        if not isinstance(f, (int, float)) or not 0.0 <= f < 1.0:
            raise ValueError(f"SMPPIConfig.pure_noise_fraction must be in [0, 1), got {f!r}")
        m = len(self.action_min)
        if m < 1:
            raise ValueError("SMPPIConfig.action_min must have one entry per action (at least one), got ()")
        for name in ("action_max", "control_min", "control_max", "smoothness_weight", "noise_sigma"):
            if len(getattr(self, name)) != m:
                raise ValueError(
                    f"SMPPIConfig.{name} has {len(getattr(self, name))} entries, action_min has {m}"
                )
        if self.noise_mu is not None and len(self.noise_mu) != m:
            raise ValueError(f"SMPPIConfig.noise_mu has {len(self.noise_mu)} entries, expected {m}")
        if self.noise_mu is not None and not all(math.isfinite(v) for v in self.noise_mu):
            raise ValueError(f"SMPPIConfig.noise_mu must be finite, got {self.noise_mu!r}")
        for lo_name, hi_name in (("action_min", "action_max"), ("control_min", "control_max")):
            for i, (lo, hi) in enumerate(zip(getattr(self, lo_name), getattr(self, hi_name))):
                if math.isnan(lo) or math.isnan(hi) or not lo < hi:
                    raise ValueError(
                        f"SMPPIConfig: {lo_name}[{i}] = {lo!r} must be below {hi_name}[{i}] = {hi!r}"
                    )
        for i, w in enumerate(self.smoothness_weight):
            if not math.isfinite(w) or w < 0:
                raise ValueError(f"SMPPIConfig.smoothness_weight[{i}] must be finite and >= 0, got {w!r}")
        self.noise_covariance()  # validates noise_sigma

    @property
    def action_dim(self) -> int:
        return len(self.action_min)

    @property
    def num_pure_noise(self) -> int:
        """How many of the K samples are pure noise (never all of them)."""
        return min(int(round(self.pure_noise_fraction * self.num_samples)), self.num_samples - 1)

    def noise_covariance(self) -> np.ndarray:
        """Sigma as an [m, m] float64 array; raises if it is not a valid covariance."""
        m = self.action_dim
        rows = list(self.noise_sigma)
        if all(isinstance(r, (int, float)) for r in rows):
            cov = np.diag(np.asarray(rows, dtype=np.float64))
        elif all(isinstance(r, (tuple, list)) and len(r) == m for r in rows):
            cov = np.asarray(rows, dtype=np.float64)
        else:
            raise ValueError(
                f"SMPPIConfig.noise_sigma must be {m} variances or {m} rows of {m}, got {self.noise_sigma!r}"
            )
        if not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T):
            raise ValueError(f"SMPPIConfig.noise_sigma must be finite and symmetric, got {cov.tolist()}")
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise ValueError(f"SMPPIConfig.noise_sigma must be positive definite, got {cov.tolist()}") from None
        return cov


def matrix(name: str, value: Sequence[float] | Sequence[Sequence[float]], size: int) -> np.ndarray:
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
    Q, R and SMPPI left as None are the plant's (its description's ``paper_Q``, ``paper_R``, ``smppi``)
    when built by :func:`build_controller`; a unit built directly runs SMPPIConfig's own defaults."""

    feedback: str = "toast"  # none | low_gain | high_gain | toast
    dt_mpc: float = 0.1  # dt1: SMPPI period, must equal the model step
    dt_feedback: float = 0.01  # dt2: feedback period = the engine's step
    Q: tuple | None = None  # TOAST state weight: diagonal or full matrix; None: the plant's paper_Q / paper_R
    R: tuple | None = None  # TOAST action weight: diagonal or full matrix; None: the plant's paper_Q / paper_R
    low_gain: Matrix | None = None  # fixed K (actions x states) for feedback "low_gain"
    high_gain: Matrix | None = None  # fixed K for "high_gain"
    gain_flip_angle: int | None = None  # cart-pole baselines: flip gain columns when cos(x[i]) < 0
    gain_flip_columns: tuple[int, ...] = ()
    gain_vehicle_frame: tuple[int, int, int] | None = None  # fixed gains: (px, py, yaw) -> vehicle-frame columns
    history_linearisation: str = "zero_past"  # toast with a history model: zero_past (paper) | equal_lag
    angle_states: tuple[int, ...] | None = None  # indices wrapped to (-pi, pi] in x - x~*; None: from the model
    smppi: SMPPIConfig | None = None  # also gives the action bounds; None: the plant's (build_controller)
    seed: int = 0  # seeds SMPPI's noise generator
    dtype: str = "float32"  # SMPPI / model precision: float32 | float64
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.feedback not in FEEDBACK_KINDS:
            raise ValueError(f"ControllerConfig.feedback must be one of {', '.join(FEEDBACK_KINDS)}, got {self.feedback!r}")
        for name in ("dt_mpc", "dt_feedback"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0 or v > MAX_PERIOD_S:
                raise ValueError(f"ControllerConfig.{name} must be a positive number of seconds, at most "
                                 f"{MAX_PERIOD_S:g}, got {v!r}")
        ratio = self.dt_mpc / self.dt_feedback  # finite: both in (0, MAX_PERIOD_S], dt_feedback a scenario's step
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
    def torch_dtype(self) -> "torch.dtype":
        import torch  # only the torch unit asks for it

        return torch.float32 if self.dtype == "float32" else torch.float64


def with_plant_defaults(config: ControllerConfig | None, plant: "PlantSpec | ControlledPlant") -> ControllerConfig:
    """Fill what the caller left open with the plant's own values (its description in
    ``plant_models/<plant>.py``): Q and R the paper's, SMPPI the plant's settings."""
    config = config if config is not None else ControllerConfig()
    return replace(config, Q=plant.paper_Q if config.Q is None else config.Q,
                   R=plant.paper_R if config.R is None else config.R,
                   smppi=plant_smppi(plant) if config.smppi is None else config.smppi)


def plant_smppi(plant: "PlantSpec | ControlledPlant", **overrides: object) -> SMPPIConfig:
    """The SMPPI settings a plant's controller starts from, with single fields overridden (so a
    partial table never inherits another plant's action bounds)."""
    return SMPPIConfig(**{**plant.smppi, **overrides})
