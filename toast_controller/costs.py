"""Batched state costs of the paper's tasks (TOAST, section III), for SMPPI's running/terminal cost.

Each cost is a small callable object ``cost(x[K, n], a[K, m] | None = None) -> [K]``: it reads the
physical state from the leading columns of ``x`` (so augmented states with history columns after
them work too) and ignores the action (the paper's costs are state costs; action smoothness is
SMPPI's own term). Angles are wrapped to (-pi, pi] before squaring, so the cost measures the
shortest angular distance to the target posture.

Building a cost does not import torch (the native controller and the scenario checks read these
objects' parameters in processes without it); a call imports it, and a tensor can only reach a
call once torch is loaded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from toast_controller.angles import wrap_angle

if TYPE_CHECKING:
    import torch

TARGETS = ("up", "down")


def _check_target(target: str) -> float:
    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
    return 0.0 if target == "up" else math.pi


def _check_weight(name: str, w: float) -> float:
    w = float(w)
    if not math.isfinite(w) or w < 0.0:
        raise ValueError(f"{name} must be a finite non-negative weight, got {w!r}")
    return w


def _check_state(name: str, x: torch.Tensor, n: int) -> None:
    if x.dim() != 2 or x.shape[1] < n:
        raise ValueError(f"{name}: state must have shape [K, >={n}], got {tuple(x.shape)}")


@dataclass(frozen=True)
class PendulumCost:
    """Pendulum: swing-up ``th^2 + 0.1 th_dot^2``; swing-down ``(th - pi)^2 + 0.1 th_dot^2``.

    The paper writes the swing-down cost as ``(th + pi)^2``; with the angle wrapped to (-pi, pi]
    that is the squared angular distance to hanging down, which is what ``wrap(th - pi)^2`` computes.
    """

    target: str = "up"
    theta_weight: float = 1.0
    theta_dot_weight: float = 0.1

    def __post_init__(self) -> None:
        _check_target(self.target)
        _check_weight("theta_weight", self.theta_weight)
        _check_weight("theta_dot_weight", self.theta_dot_weight)

    def __call__(self, x: torch.Tensor, a: torch.Tensor | None = None) -> torch.Tensor:
        import torch

        _check_state("PendulumCost", x, 2)
        err = wrap_angle(x[:, 0] - _check_target(self.target))
        w = x[:, 1]
        return torch.addcmul(err.square_().mul_(self.theta_weight), w, w, value=self.theta_dot_weight)


@dataclass(frozen=True)
class CartpoleCost:
    """Cart-pole: swing-up ``50 x^2 + 10 x_dot^2 + 10 th^2 + th_dot^2`` (paper); swing-down uses
    the angular distance to hanging down in place of ``th``, as for the pendulum."""

    target: str = "up"
    x_weight: float = 50.0
    x_dot_weight: float = 10.0
    theta_weight: float = 10.0
    theta_dot_weight: float = 1.0

    def __post_init__(self) -> None:
        _check_target(self.target)
        for name in ("x_weight", "x_dot_weight", "theta_weight", "theta_dot_weight"):
            _check_weight(name, getattr(self, name))

    def __call__(self, x: torch.Tensor, a: torch.Tensor | None = None) -> torch.Tensor:
        _check_state("CartpoleCost", x, 4)
        err = wrap_angle(x[:, 2] - _check_target(self.target))
        pos, vel, rate = x[:, 0], x[:, 1], x[:, 3]
        c = err.square_().mul_(self.theta_weight)
        c.addcmul_(pos, pos, value=self.x_weight)
        c.addcmul_(vel, vel, value=self.x_dot_weight)
        return c.addcmul_(rate, rate, value=self.theta_dot_weight)


@dataclass(frozen=True, eq=False)
class VehicleCost:
    """Aggressive driving (paper Eq. 17): ``a1 Track + a2 Speed + a3 Slip`` plus a crash penalty.

    - Track = ``0.9^t * 10000 * M(px, py)``: ``M`` is the AutoRally-style cost map (0 on the
      centreline, 1 at the edge, > 1 outside) given as a grid; it is looked up *bilinearly*
      between cell centres (cell (i, j) is centred at ``x_min + (j + 0.5) / ppm``,
      ``y_min + (i + 0.5) / ppm``), ``outside`` beyond the grid. ``t`` is the horizon index of
      the row (0 for the first predicted state), known only when ``horizon`` is given: SMPPI
      calls the cost once on ``T*K`` rows in time-major order; with ``horizon=None`` no discount.
    - Speed = ``(vx - v_ref)^2``, v_ref = 40 km/h.
    - Slip = ``sigma^2 + 10000 I(|sigma| > 0.2)``, ``sigma = -atan(vy / |vx|)``.
    - Crash = ``crash_penalty * I(M >= crash_threshold)`` -- the AutoRally crash convention (the
      paper's Eq. 17 has no separate term; its Track term is already 10000 M).

    The paper gives no values for a1..a3: all are 1 by default. The grid comes in as an array so
    the controller does not depend on the plant packages (plant_models.track.build_cost_map
    makes one). The state is read from the leading columns (vx, vy, r, px, py, yaw).
    """

    cost_map: object  # (rows, cols) array-like of M values
    x_min: float
    y_min: float
    pixels_per_meter: float
    v_ref: float = 40.0 / 3.6
    track_weight: float = 1.0  # a1
    speed_weight: float = 1.0  # a2
    slip_weight: float = 1.0  # a3
    track_scale: float = 10000.0
    discount: float = 0.9
    horizon: int | None = None
    slip_limit: float = 0.2
    slip_penalty: float = 10000.0
    crash_threshold: float = 1.0
    crash_penalty: float = 10000.0
    outside: float = 10.0

    def __post_init__(self) -> None:
        grid = np.asarray(self.cost_map, dtype=np.float64)
        if grid.ndim != 2 or grid.shape[0] < 2 or grid.shape[1] < 2:
            raise ValueError(f"VehicleCost: cost_map must be a 2-D grid of at least 2x2 cells, got shape {tuple(grid.shape)}")
        if not bool(np.isfinite(grid).all()):
            raise ValueError("VehicleCost: cost_map contains NaN or inf")
        for name in ("x_min", "y_min"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"VehicleCost.{name} must be finite, got {getattr(self, name)!r}")
        if not (math.isfinite(float(self.pixels_per_meter)) and self.pixels_per_meter > 0):
            raise ValueError(f"VehicleCost.pixels_per_meter must be positive, got {self.pixels_per_meter!r}")
        for name in ("v_ref", "track_weight", "speed_weight", "slip_weight", "track_scale", "slip_limit",
                     "slip_penalty", "crash_threshold", "crash_penalty", "outside"):
            _check_weight(f"VehicleCost.{name}", getattr(self, name))
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"VehicleCost.discount must be in (0, 1], got {self.discount!r}")
        if self.horizon is not None and (isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1):
            raise ValueError(f"VehicleCost.horizon must be None or an integer >= 1, got {self.horizon!r}")
        object.__setattr__(self, "_grid", grid)
        object.__setattr__(self, "_cache", {})

    def _grid_like(self, x: torch.Tensor) -> torch.Tensor:
        key = (x.dtype, x.device)
        cache = self._cache  # type: ignore[attr-defined]
        if key not in cache:
            import torch

            cache[key] = torch.as_tensor(self._grid, dtype=x.dtype, device=x.device)  # type: ignore[attr-defined]
        return cache[key]

    def track_value(self, px: torch.Tensor, py: torch.Tensor) -> torch.Tensor:
        """M(px, py), bilinear between cell centres (clamped at the border cells), ``outside`` beyond."""
        import torch

        grid = self._grid_like(px)
        rows, cols = grid.shape
        ppm = float(self.pixels_per_meter)
        fx = (px - self.x_min) * ppm - 0.5
        fy = (py - self.y_min) * ppm - 0.5
        inside = (fx >= -0.5) & (fx <= cols - 0.5) & (fy >= -0.5) & (fy <= rows - 0.5)
        fx = fx.clamp(0.0, cols - 1.0)
        fy = fy.clamp(0.0, rows - 1.0)
        j0 = fx.floor().clamp(max=cols - 2)
        i0 = fy.floor().clamp(max=rows - 2)
        wx, wy = fx - j0, fy - i0
        j, i = j0.long(), i0.long()
        m00, m01 = grid[i, j], grid[i, j + 1]
        m10, m11 = grid[i + 1, j], grid[i + 1, j + 1]
        m = (m00 * (1 - wx) + m01 * wx) * (1 - wy) + (m10 * (1 - wx) + m11 * wx) * wy
        return torch.where(inside, m, torch.full_like(m, self.outside))

    def __call__(self, x: torch.Tensor, a: torch.Tensor | None = None) -> torch.Tensor:
        import torch

        _check_state("VehicleCost", x, 6)
        vx, vy, px, py = x[:, 0], x[:, 1], x[:, 3], x[:, 4]
        m = self.track_value(px, py)
        track = m * self.track_scale
        if self.horizon is not None and self.discount != 1.0:
            n = x.shape[0]
            if n % self.horizon:
                raise ValueError(f"VehicleCost: {n} rows are not horizon ({self.horizon}) x samples")
            t = torch.arange(n, device=x.device) // (n // self.horizon)
            track = track * torch.pow(torch.full_like(m, self.discount), t.to(m.dtype))
        sigma = -torch.atan2(vy, vx.abs())
        slip = sigma.square() + self.slip_penalty * (sigma.abs() > self.slip_limit).to(x.dtype)
        crash = self.crash_penalty * (m >= self.crash_threshold).to(x.dtype)
        speed = (vx - self.v_ref).square()
        return self.track_weight * track + self.speed_weight * speed + self.slip_weight * slip + crash


# -- factories named by the plant descriptions (plant_models/<plant>.py, ``running_cost``) ----------
@dataclass(frozen=True)
class CostContext:
    """What a plant's cost factory may use: the task's target posture (``up`` / ``down``, None for
    a task without one), SMPPI's horizon, the race's reference speed and the track's cost map
    (an object with ``cost``, ``x_min``, ``y_min``, ``pixels_per_meter``; None: the plant's own)."""

    target: str | None = None
    horizon: int | None = None
    v_ref: float | None = None
    cost_map: object | None = None


def pendulum_cost(ctx: CostContext) -> PendulumCost:
    return PendulumCost(ctx.target or "up")


def cartpole_cost(ctx: CostContext) -> CartpoleCost:
    return CartpoleCost(ctx.target or "up")


def vehicle_cost(ctx: CostContext) -> VehicleCost:
    """The race cost on the context's cost map; without one, the 1016 m race track of
    ``plant_models.track`` rasterised (the only place the controller reads a plant package)."""
    track = ctx.cost_map
    if track is None:
        from plant_models.track import build_cost_map, build_race_track

        track = build_cost_map(build_race_track())
    missing = [a for a in ("cost", "x_min", "y_min", "pixels_per_meter") if not hasattr(track, a)]
    if missing:
        raise ValueError(f"vehicle cost: the track must be a cost map with cost, x_min, y_min, "
                         f"pixels_per_meter; {type(track).__name__} lacks {', '.join(missing)}")
    return VehicleCost(np.asarray(track.cost), float(track.x_min), float(track.y_min),  # type: ignore[attr-defined]
                       float(track.pixels_per_meter), v_ref=40.0 / 3.6 if ctx.v_ref is None else ctx.v_ref,  # type: ignore[attr-defined]
                       horizon=ctx.horizon)
