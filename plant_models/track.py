"""The race track of the vehicle experiments: centreline, friction zones, projection, cost map,
timing gates and a top-down plot.

The paper's track (IPG CarMaker, not published) is 1016 m long with two moderate and four sharp
corners. Ours is built from straights and constant-radius arcs: four sharp 90-degree left corners
of radius 20 m and a moderate S-bend (two 35-degree arcs of radius 60 m), driven counter-clockwise
in the direction of increasing arc length s; three straight lengths are solved so that the
centreline closes exactly and is 1016 m long. Corners are numbered in the clockwise direction
(the paper's evaluation laps run clockwise): #1-#3 sharp, #4-#5 the S-bend, #6 sharp.

The same geometry goes to the Vehicle FMU as parameters (segment lengths and curvatures, see
`fmu_parameters`), which projects each wheel's contact point to look up its friction zone; this
module holds the independent numpy projection used by the cost map, the driver and the tests.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

MAX_SEGMENTS = 32  # capacity of the Vehicle FMU's track arrays (fmu_src/vehicle/model.toml)
MAX_ZONES = 24     # capacity of its friction-zone arrays

TRACK_LENGTH = 1016.0
SHARP_RADIUS = 20.0
MODERATE_RADIUS = 60.0
MODERATE_ANGLE = math.radians(35.0)
HALF_WIDTH = 5.0  # 10 m wide


@dataclass(frozen=True)
class Segment:
    """A straight (curvature 0) or a constant-radius arc (curvature 1/R, left positive)."""

    length: float
    curvature: float = 0.0


@dataclass(frozen=True)
class Corner:
    """A corner: its number (clockwise order), kind and arc-length range [s_start, s_end]."""

    number: int
    kind: str  # "sharp" | "moderate"
    s_start: float
    s_end: float


@dataclass(frozen=True)
class Track:
    """A closed centreline from a start pose, with a constant width."""

    segments: tuple[Segment, ...]
    half_width: float = HALF_WIDTH
    x0: float = 0.0
    y0: float = 0.0
    psi0: float = 0.0
    corners: tuple[Corner, ...] = ()
    _starts: np.ndarray = field(init=False, repr=False, compare=False)
    _seg_s: list = field(init=False, repr=False, compare=False)
    _seg_start: list = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.segments:
            raise ValueError("Track: no segments")
        if len(self.segments) > MAX_SEGMENTS:
            raise ValueError(f"Track: {len(self.segments)} segments, the Vehicle FMU holds at most {MAX_SEGMENTS}")
        for i, seg in enumerate(self.segments):
            if not (seg.length > 0 and math.isfinite(seg.length) and math.isfinite(seg.curvature)):
                raise ValueError(f"Track: segment {i}: length {seg.length} must be > 0, curvature finite")
        if not self.half_width > 0:
            raise ValueError(f"Track: half_width {self.half_width} must be > 0")
        starts = np.zeros((len(self.segments) + 1, 4))  # x, y, psi, s at each segment start (+ end)
        starts[0] = (self.x0, self.y0, self.psi0, 0.0)
        for i, seg in enumerate(self.segments):
            x, y, psi, s = starts[i]
            xe, ye, pe = _advance(x, y, psi, seg.length, seg.curvature)
            starts[i + 1] = (xe, ye, pe, s + seg.length)
        object.__setattr__(self, "_starts", starts)
        object.__setattr__(self, "_seg_s", [float(v) for v in starts[:-1, 3]])
        object.__setattr__(self, "_seg_start", [tuple(float(v) for v in row) for row in starts[:-1]])

    # ---- geometry --------------------------------------------------------------------------
    @property
    def length(self) -> float:
        return float(self._starts[-1, 3])

    def closure_gap(self) -> tuple[float, float]:
        """Distance and heading mismatch between the end of the last segment and the start."""
        end = self._starts[-1]
        dpsi = (end[2] - self.psi0 + math.pi) % (2 * math.pi) - math.pi
        return float(math.hypot(end[0] - self.x0, end[1] - self.y0)), float(dpsi)

    def pose_at(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Centreline x, y, heading and curvature at arc length(s) s (wrapped to one lap)."""
        s = np.mod(np.asarray(s, dtype=float), self.length)
        idx = np.clip(np.searchsorted(self._starts[1:-1, 3], s, side="right"), 0, len(self.segments) - 1)
        x0, y0, p0, s0 = (self._starts[idx, k] for k in range(4))
        curv = np.array([seg.curvature for seg in self.segments])[idx]
        u = s - s0
        xe, ye, pe = _advance(x0, y0, p0, u, curv)
        return xe, ye, pe, curv

    def pose_scalar(self, s: float) -> tuple[float, float, float, float]:
        """pose_at for one arc length, in plain floats (fast path for per-step drivers)."""
        L = float(self._starts[-1, 3])
        s = s % L
        i = min(max(bisect.bisect_right(self._seg_s, s) - 1, 0), len(self.segments) - 1)
        x, y, psi, s0 = self._seg_start[i]
        k = self.segments[i].curvature
        u = s - s0
        if abs(k) < 1e-12:
            return x + u * math.cos(psi), y + u * math.sin(psi), psi, 0.0
        p1 = psi + u * k
        return x + (math.sin(p1) - math.sin(psi)) / k, y - (math.cos(p1) - math.cos(psi)) / k, p1, k

    def sample(self, ds: float = 0.5) -> dict[str, np.ndarray]:
        """The centreline sampled every ds metres (closed: last point is the first)."""
        n = max(int(math.ceil(self.length / ds)), 8)
        s = np.linspace(0.0, self.length, n + 1)
        x, y, psi, curv = self.pose_at(s[:-1])
        return {"s": s, "x": np.append(x, x[0]), "y": np.append(y, y[0]),
                "psi": np.append(psi, psi[0]), "curvature": np.append(curv, curv[0])}

    def project(self, px, py) -> tuple[np.ndarray, np.ndarray]:
        """Nearest centreline point of each (px, py): arc length s in [0, length) and signed
        lateral offset d (left of the driving direction of increasing s is positive)."""
        px = np.asarray(px, dtype=float)
        py = np.asarray(py, dtype=float)
        shape = np.broadcast(px, py).shape
        px = np.broadcast_to(px, shape).ravel()
        py = np.broadcast_to(py, shape).ravel()
        best = np.full(px.shape, np.inf)
        best_s = np.zeros(px.shape)
        best_d = np.zeros(px.shape)
        for i, seg in enumerate(self.segments):
            x0, y0, psi, s0 = self._starts[i]
            c, sn = math.cos(psi), math.sin(psi)
            rx, ry = px - x0, py - y0
            if abs(seg.curvature) < 1e-12:
                along = rx * c + ry * sn
                d = -rx * sn + ry * c
                u = np.clip(along, 0.0, seg.length)
                dist = np.hypot(along - u, d)
            else:
                radius = 1.0 / abs(seg.curvature)
                side = 1.0 if seg.curvature > 0 else -1.0
                cx, cy = x0 - side * sn * radius, y0 + side * c * radius  # arc centre
                wx, wy = px - cx, py - cy
                ang0 = math.atan2(y0 - cy, x0 - cx)
                swept = np.mod(side * (np.arctan2(wy, wx) - ang0), 2 * math.pi)  # in [0, 2 pi)
                sweep = seg.length / radius
                # beyond the arc: clamp to the nearer end (the gap is split in its middle)
                to_end = swept <= sweep + 0.5 * (2 * math.pi - sweep)
                ph = np.where(swept <= sweep, swept, np.where(to_end, sweep, 0.0))
                u = ph * radius
                r = np.hypot(wx, wy)
                d = side * (radius - r)
                qx = cx + radius * np.cos(ang0 + side * ph)
                qy = cy + radius * np.sin(ang0 + side * ph)
                dist = np.where(swept <= sweep, np.abs(radius - r), np.hypot(px - qx, py - qy))
            better = dist < best
            best = np.where(better, dist, best)
            best_s = np.where(better, s0 + u, best_s)
            best_d = np.where(better, d, best_d)
        best_s = np.mod(best_s, self.length)
        return best_s.reshape(shape), best_d.reshape(shape)

    def cost(self, px, py) -> np.ndarray:
        """AutoRally-convention track cost: 0 on the centreline, 1 at the edge, > 1 outside."""
        _, d = self.project(px, py)
        return np.abs(d) / self.half_width

    def corner(self, number: int) -> Corner:
        for c in self.corners:
            if c.number == number:
                return c
        raise KeyError(f"track has no corner #{number} (corners: {[c.number for c in self.corners]})")


def _advance(x, y, psi, u, curv):
    """Pose after arc length u along a segment of curvature curv (vectorised)."""
    x, y, psi, u, curv = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, psi, u, curv)))
    straight = np.abs(curv) < 1e-12
    k = np.where(straight, 1.0, curv)
    dpsi = u * curv
    xe = np.where(straight, x + u * np.cos(psi), x + (np.sin(psi + dpsi) - np.sin(psi)) / k)
    ye = np.where(straight, y + u * np.sin(psi), y - (np.cos(psi + dpsi) - np.cos(psi)) / k)
    out = (xe, ye, psi + dpsi)
    if out[0].ndim == 0:
        return tuple(float(a) for a in out)
    return out


def _arc_chord(radius: float, angle: float, psi: float) -> np.ndarray:
    """Displacement of an arc of `angle` (signed, left positive) starting at heading psi."""
    k = math.copysign(1.0 / radius, angle)
    xe, ye, _ = _advance(0.0, 0.0, psi, abs(angle) * radius, k)
    return np.array([xe, ye])


def build_race_track(length: float = TRACK_LENGTH, half_width: float = HALF_WIDTH) -> Track:
    """The 1016 m track: straights solved for closure and total length (see module doc)."""
    q = math.pi / 2
    a_mod = MODERATE_ANGLE
    # counter-clockwise layout: (kind, value); straights with None are solved
    start_straight, side_straight, bend_straight = 50.0, 40.0, 30.0
    # unknowns: main straight remainder L_m, top straight L_t, far side L_f
    # headings: main 0, side pi/2, bend pi/2 - a, top pi, far side 3pi/2
    arcs_disp = (_arc_chord(SHARP_RADIUS, q, 0.0) + _arc_chord(MODERATE_RADIUS, -a_mod, q)
                 + _arc_chord(MODERATE_RADIUS, a_mod, q - a_mod) + _arc_chord(SHARP_RADIUS, q, q)
                 + _arc_chord(SHARP_RADIUS, q, math.pi) + _arc_chord(SHARP_RADIUS, q, 1.5 * math.pi))
    fixed_disp = (np.array([start_straight, 0.0]) + np.array([0.0, 2 * side_straight])
                  + bend_straight * np.array([math.cos(q - a_mod), math.sin(q - a_mod)]))
    arc_len = 4 * q * SHARP_RADIUS + 2 * a_mod * MODERATE_RADIUS
    fixed_len = start_straight + 2 * side_straight + bend_straight + arc_len
    # closure: L_m * (1, 0) + L_t * (-1, 0) + L_f * (0, -1) + fixed + arcs = 0; total length
    A = np.array([[1.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 1.0, 1.0]])
    rhs = np.array([-(fixed_disp + arcs_disp)[0], -(fixed_disp + arcs_disp)[1], length - fixed_len])
    L_m, L_t, L_f = np.linalg.solve(A, rhs)
    if min(L_m, L_t, L_f) <= 10.0:
        raise ValueError(f"build_race_track: length {length} m leaves a straight under 10 m")
    ks, km = 1.0 / SHARP_RADIUS, 1.0 / MODERATE_RADIUS
    seq = [
        Segment(start_straight), Segment(q * SHARP_RADIUS, ks),            # corner #6
        Segment(side_straight), Segment(a_mod * MODERATE_RADIUS, -km),     # corner #5
        Segment(bend_straight), Segment(a_mod * MODERATE_RADIUS, km),      # corner #4
        Segment(side_straight), Segment(q * SHARP_RADIUS, ks),             # corner #3
        Segment(float(L_t)), Segment(q * SHARP_RADIUS, ks),                # corner #2
        Segment(float(L_f)), Segment(q * SHARP_RADIUS, ks),                # corner #1
        Segment(float(L_m)),
    ]
    corner_numbers = {1: 6, 3: 5, 5: 4, 7: 3, 9: 2, 11: 1}  # segment index -> corner number
    s = np.concatenate([[0.0], np.cumsum([seg.length for seg in seq])])
    corners = tuple(sorted(
        (Corner(num, "sharp" if abs(seq[i].curvature) > 0.9 * ks else "moderate", float(s[i]), float(s[i + 1]))
         for i, num in corner_numbers.items()), key=lambda c: c.number))
    return Track(tuple(seq), half_width=half_width, corners=corners)


# ---- friction zones ------------------------------------------------------------------------------

@dataclass(frozen=True)
class FrictionZone:
    """Road friction mu over arc length [s_start, s_end] (s_end < s_start wraps past s = 0)."""

    s_start: float
    s_end: float
    mu: float


@dataclass(frozen=True)
class ZoneTable:
    """Friction zones along the track; mu_default elsewhere; linear blends of width `blend`
    centred on each boundary (the Vehicle FMU evaluates the same function per wheel)."""

    mu_default: float
    zones: tuple[FrictionZone, ...] = ()
    blend: float = 1.5

    def __post_init__(self) -> None:
        if not (self.mu_default > 0 and math.isfinite(self.mu_default)):
            raise ValueError(f"ZoneTable: mu_default = {self.mu_default} must be > 0")
        if not self.blend >= 0:
            raise ValueError(f"ZoneTable: blend = {self.blend} must be >= 0")
        if len(self.zones) > MAX_ZONES:
            raise ValueError(f"ZoneTable: {len(self.zones)} zones, the Vehicle FMU holds at most {MAX_ZONES}")
        for i, z in enumerate(self.zones):
            if not (z.mu > 0 and math.isfinite(z.mu)):
                raise ValueError(f"ZoneTable: zone {i}: mu = {z.mu} must be > 0")
        starts = [z.s_start for z in self.zones]
        if starts != sorted(starts):
            raise ValueError("ZoneTable: zones must be sorted by s_start")

    @classmethod
    def from_arrays(cls, mu_default: float, s_start: Sequence[float], s_end: Sequence[float],
                    mu: Sequence[float], blend: float = 1.5) -> "ZoneTable":
        """From three parallel arrays (the FMU's parameter layout); their lengths must agree."""
        n = (len(s_start), len(s_end), len(mu))
        if len(set(n)) != 1:
            raise ValueError(f"ZoneTable.from_arrays: mismatched lengths: s_start {n[0]}, s_end {n[1]}, mu {n[2]}")
        return cls(mu_default, tuple(FrictionZone(float(a), float(b), float(m))
                                     for a, b, m in zip(s_start, s_end, mu)), blend)

    def check(self, track: Track) -> None:
        """The FMU's checks, on the Python side: zones inside the lap, non-overlapping, >= blend."""
        L = track.length
        for i, z in enumerate(self.zones):
            if not (0 <= z.s_start <= L and 0 <= z.s_end <= L) or z.s_start == z.s_end:
                raise ValueError(f"ZoneTable: zone {i} [{z.s_start}, {z.s_end}] must lie in [0, {L:.3f}] with nonzero length")
            lz = _zone_length(z, L)
            if lz < self.blend:
                raise ValueError(f"ZoneTable: zone {i} is {lz:.3f} m long, shorter than blend {self.blend}")
            if i > 0:
                prev = self.zones[i - 1]
                if prev.s_end < prev.s_start or z.s_start < prev.s_end:
                    raise ValueError(f"ZoneTable: zones {i - 1} and {i} overlap")
        if len(self.zones) > 1:
            last, first = self.zones[-1], self.zones[0]
            if last.s_end < last.s_start and last.s_end > first.s_start:
                raise ValueError("ZoneTable: the last zone wraps into the first")

    def mu_at(self, s, track_length: float) -> np.ndarray:
        """Blended friction at arc length(s) s (same formula as fmu_src/vehicle/vehicle_track.c)."""
        s = np.asarray(s, dtype=float)
        mu = np.full(s.shape, self.mu_default)
        for z in self.zones:
            lz = _zone_length(z, track_length)
            sig = np.mod(s - z.s_start + self.blend, track_length) - self.blend
            if self.blend > 0:
                w = np.clip(sig / self.blend + 0.5, 0, 1) * np.clip((lz - sig) / self.blend + 0.5, 0, 1)
            else:
                w = ((sig >= 0) & (sig < lz)).astype(float)
            mu = mu + w * (z.mu - self.mu_default)
        return mu


def _zone_length(z: FrictionZone, track_length: float) -> float:
    return z.s_end - z.s_start if z.s_end > z.s_start else z.s_end - z.s_start + track_length


# The paper's friction sets (Sec. V-B): corner numbers 1..6 in the clockwise order.
PRESETS: dict[str, tuple[float, tuple[float, ...]]] = {
    # validation data: default 0.8, the six curves 0.95 ... 0.45 (not in the training data)
    "validation": (0.8, (0.95, 0.85, 0.75, 0.65, 0.55, 0.45)),
    # evaluation laps: default 1.0, the corners 0.55 ... 0.80
    "evaluation": (1.0, (0.55, 0.60, 0.65, 0.70, 0.75, 0.80)),
}
CORNER_ZONE_MARGIN = 10.0  # each corner zone extends this far beyond the arc on both sides [m]


def corner_zones(track: Track, mu_default: float, corner_mu: Sequence[float],
                 margin: float = CORNER_ZONE_MARGIN, blend: float = 1.5) -> ZoneTable:
    """One zone per corner (corner numbers 1..n get corner_mu[0..n-1]), arc +- margin."""
    if len(corner_mu) != len(track.corners):
        raise ValueError(f"corner_zones: {len(corner_mu)} friction values for {len(track.corners)} corners")
    zones = []
    for c in track.corners:
        a = (c.s_start - margin) % track.length
        b = (c.s_end + margin) % track.length
        zones.append(FrictionZone(a, b, float(corner_mu[c.number - 1])))
    zones.sort(key=lambda z: z.s_start)
    table = ZoneTable(mu_default, tuple(zones), blend)
    table.check(track)
    return table


def preset_zones(name: str, track: Track | None = None) -> ZoneTable:
    """A named friction set: 'validation', 'evaluation' (the paper's) or 'uniform:<mu>'."""
    track = track or build_race_track()
    if name.startswith("uniform:"):
        try:
            mu = float(name.split(":", 1)[1])
        except ValueError as exc:
            raise ValueError(f"preset_zones: {name!r}: expected uniform:<number>") from exc
        return ZoneTable(mu)
    if name not in PRESETS:
        raise ValueError(f"preset_zones: unknown preset {name!r}; expected one of {sorted(PRESETS)} or uniform:<mu>")
    default, corners = PRESETS[name]
    return corner_zones(track, default, corners)


def fmu_parameters(track: Track, zones: ZoneTable) -> dict[str, object]:
    """The Vehicle FMU's track and friction parameters (arrays padded to the FMU's capacity with
    the 'unused' values it checks for)."""
    zones.check(track)
    n, k = len(track.segments), len(zones.zones)
    pad = lambda vals, cap, fill: list(vals) + [fill] * (cap - len(vals))  # noqa: E731
    return {
        "track_segment_count": n,
        "track_length": pad([s.length for s in track.segments], MAX_SEGMENTS, 0.0),
        "track_curvature": pad([s.curvature for s in track.segments], MAX_SEGMENTS, 0.0),
        "track_x0": track.x0, "track_y0": track.y0, "track_psi0": track.psi0,
        "mu_default": zones.mu_default,
        "zone_blend": zones.blend,
        "zone_count": k,
        "zone_s_start": pad([z.s_start for z in zones.zones], MAX_ZONES, -1.0),
        "zone_s_end": pad([z.s_end for z in zones.zones], MAX_ZONES, -1.0),
        "zone_mu": pad([z.mu for z in zones.zones], MAX_ZONES, 0.0),
    }


# ---- cost map ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CostMap:
    """Track cost M(px, py) on a row-major grid (AutoRally convention: 0 on the centreline, 1 at
    the edge, > 1 outside) with a second channel holding the friction of the nearest centreline
    point. Cell (row i, column j) covers x_min + j / ppm ... and y_min + i / ppm ..."""

    cost: np.ndarray       # (rows, cols) float32
    friction: np.ndarray   # (rows, cols) float32
    x_min: float
    y_min: float
    pixels_per_meter: float

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        rows, cols = self.cost.shape
        return (self.x_min, self.x_min + cols / self.pixels_per_meter,
                self.y_min, self.y_min + rows / self.pixels_per_meter)

    def _index(self, px, py):
        rows, cols = self.cost.shape
        j = np.floor((np.asarray(px, dtype=float) - self.x_min) * self.pixels_per_meter).astype(int)
        i = np.floor((np.asarray(py, dtype=float) - self.y_min) * self.pixels_per_meter).astype(int)
        inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        return np.clip(i, 0, rows - 1), np.clip(j, 0, cols - 1), inside

    def value(self, px, py, outside: float = 10.0) -> np.ndarray:
        """M at the given positions (nearest cell); `outside` beyond the map."""
        i, j, inside = self._index(px, py)
        return np.where(inside, self.cost[i, j], outside)

    def mu(self, px, py) -> np.ndarray:
        i, j, _ = self._index(px, py)
        return self.friction[i, j]


def build_cost_map(track: Track, zones: ZoneTable | None = None, pixels_per_meter: float = 2.0,
                   margin: float = 20.0) -> CostMap:
    """Rasterise the track cost (and friction) over its bounding box plus a margin."""
    if not pixels_per_meter > 0:
        raise ValueError(f"build_cost_map: pixels_per_meter = {pixels_per_meter} must be > 0")
    c = track.sample(1.0)
    x_min, x_max = c["x"].min() - margin, c["x"].max() + margin
    y_min, y_max = c["y"].min() - margin, c["y"].max() + margin
    cols = int(math.ceil((x_max - x_min) * pixels_per_meter))
    rows = int(math.ceil((y_max - y_min) * pixels_per_meter))
    xs = x_min + (np.arange(cols) + 0.5) / pixels_per_meter
    ys = y_min + (np.arange(rows) + 0.5) / pixels_per_meter
    gx, gy = np.meshgrid(xs, ys)
    s, d = track.project(gx, gy)
    cost = (np.abs(d) / track.half_width).astype(np.float32)
    zones = zones or ZoneTable(1.0)
    fric = zones.mu_at(s, track.length).astype(np.float32)
    return CostMap(cost, fric, float(x_min), float(y_min), float(pixels_per_meter))


# ---- timing gates --------------------------------------------------------------------------------

@dataclass
class GateTimer:
    """Lap and corner timing from a stream of (t, s) samples.

    direction +1: driving towards increasing s (counter-clockwise), -1: clockwise. The lap gate is
    the start line s = 0; each corner has an entry and an exit gate at its arc ends. Crossings
    are interpolated linearly between samples."""

    track: Track
    direction: int = 1
    laps: list[float] = field(default_factory=list)
    corner_times: dict[int, list[float]] = field(default_factory=dict)
    _last: tuple[float, float] | None = None
    _lap_start: float | None = None
    _entered: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ValueError(f"GateTimer: direction {self.direction} must be +1 or -1")

    def _crossed(self, s_prev: float, s_now: float, gate: float) -> float | None:
        """Fraction in (0, 1] of the sample interval where `gate` was crossed forwards, or None."""
        L = self.track.length
        ds = ((s_now - s_prev + L / 2) % L - L / 2) * self.direction  # forward progress
        if ds <= 0 or ds > L / 4:
            return None
        to_gate = ((gate - s_prev) * self.direction) % L
        if 0 < to_gate <= ds:
            return to_gate / ds
        return None

    def start_lap(self, t: float) -> None:
        """Start timing a lap at t (a run that begins on the start line)."""
        self._lap_start = t

    def update(self, t: float, s: float) -> None:
        if self._last is not None:
            t0, s0 = self._last
            f = self._crossed(s0, s, 0.0)
            if f is not None:
                tc = t0 + f * (t - t0)
                if self._lap_start is not None:
                    self.laps.append(tc - self._lap_start)
                self._lap_start = tc
            for c in self.track.corners:
                entry, exit_ = (c.s_start, c.s_end) if self.direction == 1 else (c.s_end, c.s_start)
                fe = self._crossed(s0, s, entry)
                if fe is not None:
                    self._entered[c.number] = t0 + fe * (t - t0)
                fx = self._crossed(s0, s, exit_)
                if fx is not None and c.number in self._entered:
                    self.corner_times.setdefault(c.number, []).append(t0 + fx * (t - t0) - self._entered.pop(c.number))
        self._last = (t, s)


# ---- plot ----------------------------------------------------------------------------------------

def plot_track(track: Track, zones: ZoneTable | None = None, path: str | Path | None = None,
               trajectories: Iterable[tuple[np.ndarray, np.ndarray, str]] = (), ax=None):
    """Top-down plot: centreline, edges, friction zones coloured by mu, corners, start line."""
    import matplotlib

    if ax is None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(9, 6))
    c = track.sample(0.5)
    nx, ny = -np.sin(c["psi"]), np.cos(c["psi"])
    w = track.half_width
    zones = zones or ZoneTable(1.0)
    mu = zones.mu_at(c["s"], track.length)
    pts = np.stack([c["x"], c["y"]], axis=1)
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    lc = LineCollection(segs, cmap="RdYlGn", norm=plt.Normalize(0.4, 1.0), linewidths=5.0)
    lc.set_array(mu[:-1])
    ax.add_collection(lc)
    for sign in (1, -1):
        ax.plot(c["x"] + sign * w * nx, c["y"] + sign * w * ny, color="k", lw=1.0)
    ax.plot(c["x"], c["y"], color="0.5", lw=0.6, ls="--")
    for cn in track.corners:
        xm, ym, _, _ = track.pose_at(0.5 * (cn.s_start + cn.s_end))
        ax.annotate(f"#{cn.number}", (float(xm), float(ym)), fontsize=9, ha="center", va="center",
                    bbox=dict(boxstyle="round", fc="w", alpha=0.8))
    x0, y0, p0, _ = track.pose_at(0.0)
    ax.plot([x0 + w * math.sin(p0), x0 - w * math.sin(p0)],
            [y0 - w * math.cos(p0), y0 + w * math.cos(p0)], color="b", lw=2, label="start / finish")
    for tx, ty, label in trajectories:
        ax.plot(tx, ty, lw=1.0, label=label)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"track {track.length:.0f} m, width {2 * w:.0f} m; colour = friction mu")
    cb = plt.colorbar(lc, ax=ax, shrink=0.7)
    cb.set_label("mu")
    ax.legend(loc="center", fontsize=8)
    if own and path is not None:
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return ax


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="Plot the race track and a friction preset (top-down).")
    parser.add_argument("out", type=Path, help="image file to write (PNG)")
    parser.add_argument("--preset", default="evaluation", help="validation | evaluation | uniform:<mu>")
    args = parser.parse_args()
    race = build_race_track()
    plot_track(race, preset_zones(args.preset, race), args.out)
    print(f"{args.out}: track {race.length:.1f} m, preset {args.preset}")
