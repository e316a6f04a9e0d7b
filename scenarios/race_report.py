"""A report on recorded vehicle races: the paper's Table II and its figures from `toast run` folders.

Tables come from each run's summary.json alone (so that a committed table can be regenerated
byte for byte from committed summaries); the trajectory and gain figures need the run's run.mcap
and are skipped, with a note in the report, where it is missing. Everything written is a pure
function of the inputs: no timestamps, no absolute paths, PNGs without a Software/date stamp.

Runs of the same controller under the same friction set, direction and reference speed are
pooled: corner and lap times over all their laps (not a mean of per-run means), lap counts
summed, minimum speeds and maximum slip angles over all runs; mean speed and the derivative action
(an RMS) are combined weighted by each run's simulated time.
"""
from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from plant_models import registry
from scenarios.errors import UsageError

CONTROLLER_ORDER = ("none", "low_gain", "high_gain", "toast")  # the paper's row order
CONTROLLER_COLOURS = {"none": "tab:gray", "low_gain": "tab:blue", "high_gain": "tab:orange", "toast": "tab:red"}
DEFAULT_CORNERS = (2, 3)  # the paper's trajectory figure; also the gain figure's track section
SECTION_MARGIN_M = 40.0   # the gain figure's section runs this far beyond its corners
CORNER_ZOOM_M = 25.0      # the trajectory panels show this much track before and after the corner
RESET_JUMP_M = 10.0       # a step longer than this is a reset to the start line: the line breaks there
ACTIONS = registry.plant("vehicle").model_actions  # (steer, v_des)
STATE_COLUMNS = registry.plant("vehicle").model_states  # K's columns (rows: ACTIONS): vx, vy, r, px, py, yaw
DPI = 110


# ---- loading -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RaceRun:
    """One `toast run` folder of a vehicle race: its summary and, when present, its recording."""

    path: Path
    summary: dict[str, Any]
    mcap: Path | None

    @property
    def race(self) -> dict[str, Any]:
        return self.summary["race"]

    @property
    def controller(self) -> str:
        return str(self.summary["controller"])

    @property
    def seed(self) -> Any:
        return self.summary.get("seed")

    @property
    def scenario(self) -> str:
        return str(self.summary.get("scenario", "?"))

    @property
    def sim_time_s(self) -> float:
        return _finite(self.summary.get("sim_time_s")) or 0.0

    def command(self) -> str:
        """The `toast run` line that reproduces the run (as far as the summary records it)."""
        parts = ["toast run", self.scenario, "--controller", self.controller]
        if self.seed is not None:
            parts += ["--seed", str(self.seed)]
        return " ".join(parts)


def load_run(path: Path) -> RaceRun:
    """Read RUN_DIR/summary.json; a missing folder or summary, or one without a race, is a UsageError."""
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{path}: no such run directory")
    if not path.is_dir():
        raise UsageError(f"{path}: not a directory (expected the output folder of `toast run`)")
    summary_path = path / "summary.json"
    if not summary_path.is_file():
        raise UsageError(f"{path}: no summary.json (not the output folder of `toast run`)")
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError) as exc:
        raise UsageError(f"{summary_path}: unreadable summary: {exc}") from None
    if not isinstance(summary, dict):
        raise UsageError(f"{summary_path}: not a JSON object")
    race = summary.get("race")
    if not isinstance(race, dict):
        raise UsageError(f"{path}: summary.json has no race section (not a vehicle race; "
                         f"scenario {summary.get('scenario', '?')!r}, task {summary.get('task', '?')!r})")
    if "controller" not in summary:
        raise UsageError(f"{summary_path}: no 'controller' key")
    for key in ("corners", "laps_planned", "laps_completed"):
        if key not in race:
            raise UsageError(f"{summary_path}: race section has no {key!r}")
    if not isinstance(race["corners"], dict):
        raise UsageError(f"{summary_path}: race.corners is not an object")
    name = (summary.get("files") or {}).get("mcap") or "run.mcap"
    mcap = path / name
    return RaceRun(path, summary, mcap if mcap.is_file() else None)


def load_runs(paths: Sequence[Path]) -> list[RaceRun]:
    """load_run for each folder, each at most once (a folder given twice would count its laps twice)."""
    seen: dict[Path, Path] = {}
    runs = []
    for p in paths:
        key = Path(p).resolve()
        if key in seen:
            raise UsageError(f"{p}: given twice (as {seen[key]}): its laps would count twice")
        runs.append(load_run(Path(p)))
        seen[key] = Path(p)
    return runs


# ---- pooling -------------------------------------------------------------------------------------

@dataclass
class ControllerStats:
    """The pooled figures of all runs of one controller in one group."""

    controller: str
    runs: list[RaceRun]
    corner_times: dict[int, list[float]] = field(default_factory=dict)
    corner_min_speed: dict[int, float | None] = field(default_factory=dict)
    corner_max_slip: dict[int, float | None] = field(default_factory=dict)
    laps_completed: int = 0
    laps_planned: int = 0
    lap_times: list[float] = field(default_factory=list)
    mean_speed: float | None = None
    derivative: dict[str, float | None] = field(default_factory=dict)
    outcomes: dict[str, int] = field(default_factory=dict)

    @property
    def success_rate(self) -> float | None:
        return self.laps_completed / self.laps_planned if self.laps_planned else None

    def corner_mean(self, corner: int) -> float | None:
        times = self.corner_times.get(corner, [])
        return float(np.mean(times)) if times else None

    @property
    def mean_lap_time(self) -> float | None:
        return float(np.mean(self.lap_times)) if self.lap_times else None


@dataclass
class RaceGroup:
    """Runs comparable in one Table II: same friction preset, direction and reference speed."""

    preset: str
    direction: str
    v_ref_mps: float | None
    corners: list[int]
    corner_mu: dict[int, float | None]
    corner_kind: dict[int, str]
    stats: list[ControllerStats]

    @property
    def runs(self) -> list[RaceRun]:
        return [r for s in self.stats for r in s.runs]

    @property
    def title(self) -> str:
        v = f", v_ref {self.v_ref_mps * 3.6:.1f} km/h" if self.v_ref_mps is not None else ""
        return f"{self.preset}, {self.direction}{v}"

    def controller(self, name: str) -> ControllerStats | None:
        return next((s for s in self.stats if s.controller == name), None)


def _finite(v: Any) -> float | None:
    """A JSON number as float, None for null, NaN or a non-number."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def controller_key(name: str) -> tuple[int, str]:
    """Sort key: the paper's order, any other controller after it alphabetically."""
    return (CONTROLLER_ORDER.index(name), "") if name in CONTROLLER_ORDER else (len(CONTROLLER_ORDER), name)


def _pool(controller: str, runs: list[RaceRun], corners: list[int]) -> ControllerStats:
    st = ControllerStats(controller, runs)
    speed_w = speed_sum = 0.0
    deriv_w = {a: 0.0 for a in ACTIONS}
    deriv_sq = {a: 0.0 for a in ACTIONS}
    for run in runs:
        race, w = run.race, run.sim_time_s
        for c in corners:
            rec = race["corners"].get(str(c)) or {}
            st.corner_times.setdefault(c, []).extend(float(t) for t in rec.get("times_s") or [] if _finite(t) is not None)
            for target, key, pick in ((st.corner_min_speed, "min_speed_mps", min), (st.corner_max_slip, "max_slip_deg", max)):
                v = _finite(rec.get(key))
                old = target.get(c)
                target[c] = v if old is None else (old if v is None else pick(old, v))
        st.laps_completed += int(race["laps_completed"])
        st.laps_planned += int(race["laps_planned"])
        st.lap_times.extend(float(t) for t in race.get("lap_times_s") or [] if _finite(t) is not None)
        v = _finite(race.get("mean_speed_mps"))
        if v is not None and w > 0:
            speed_sum += v * w
            speed_w += w
        d = race.get("derivative_action_straights") or {}
        for a in ACTIONS:
            v = _finite(d.get(a))
            if v is not None and w > 0:
                deriv_sq[a] += v * v * w
                deriv_w[a] += w
        for lap in race.get("laps") or []:
            outcome = str(lap.get("outcome", "?"))
            st.outcomes[outcome] = st.outcomes.get(outcome, 0) + 1
    st.mean_speed = speed_sum / speed_w if speed_w else None
    st.derivative = {a: math.sqrt(deriv_sq[a] / deriv_w[a]) if deriv_w[a] else None for a in ACTIONS}
    return st


def group_runs(runs: Sequence[RaceRun]) -> list[RaceGroup]:
    """Groups by (preset, direction, v_ref), in order of first appearance; controllers in the paper's order."""
    keyed: dict[tuple, list[RaceRun]] = {}
    for run in runs:
        r = run.race
        keyed.setdefault((str(r.get("preset", "?")), str(r.get("direction", "?")), _finite(r.get("v_ref_mps"))), []).append(run)
    groups = []
    for (preset, direction, v_ref), members in keyed.items():
        corners = sorted({int(k) for run in members for k in run.race["corners"]})
        mu: dict[int, float | None] = {}
        kind: dict[int, str] = {}
        for c in corners:
            recs = [run.race["corners"].get(str(c)) or {} for run in members]
            mu[c] = next((_finite(rec.get("mu")) for rec in recs if _finite(rec.get("mu")) is not None), None)
            kind[c] = next((str(rec["kind"]) for rec in recs if rec.get("kind")), "")
        by_ctrl: dict[str, list[RaceRun]] = {}
        for run in members:
            by_ctrl.setdefault(run.controller, []).append(run)
        stats = [_pool(name, by_ctrl[name], corners) for name in sorted(by_ctrl, key=controller_key)]
        groups.append(RaceGroup(preset, direction, v_ref, corners, mu, kind, stats))
    return groups


# ---- tables --------------------------------------------------------------------------------------

def _fmt(v: float | None, spec: str, unit: str = "") -> str:
    return "–" if v is None else f"{v:{spec}}{unit}"


def _md_table(header: list[str], rows: list[list[str]], align: list[str]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def table2_markdown(group: RaceGroup) -> str:
    """Table II: mean corner time per controller and corner, laps, success rate, speed, lap time."""
    header = ["controller", "runs"] + [f"#{c} (μ {_fmt(group.corner_mu[c], '.2f')})" for c in group.corners]
    header += ["laps completed / planned", "success rate", "mean speed [m/s]", "mean lap time [s]"]
    rows = []
    for st in group.stats:
        rate = None if st.success_rate is None else 100.0 * st.success_rate
        rows.append([st.controller, str(len(st.runs))] + [_fmt(st.corner_mean(c), ".3f") for c in group.corners]
                    + [f"{st.laps_completed} / {st.laps_planned}", _fmt(rate, ".0f", " %"),
                       _fmt(st.mean_speed, ".2f"), _fmt(st.mean_lap_time, ".2f")])
    return _md_table(header, rows, [":---", "---:"] + ["---:"] * (len(header) - 2))


def detail_markdown(group: RaceGroup) -> str:
    """Minimum speed / maximum body slip angle per corner, and the derivative action on the straights."""
    ref = group.controller("high_gain")
    header = ["controller"] + [f"#{c} v_min / β_max" for c in group.corners]
    header += ["Δsteer RMS [rad]"] + (["vs high_gain"] if ref else []) + ["Δv_des RMS [m/s]"] + (["vs high_gain"] if ref else [])
    rows = []
    for st in group.stats:
        row = [st.controller] + [f"{_fmt(st.corner_min_speed.get(c), '.2f')} / {_fmt(st.corner_max_slip.get(c), '.2f')}"
                                 for c in group.corners]
        for a in ACTIONS:
            v = st.derivative.get(a)
            row.append(_fmt(v, "#.4g"))
            if ref:
                r = ref.derivative.get(a)
                row.append(_fmt(100.0 * v / r if v is not None and r else None, ".0f", " %"))
        rows.append(row)
    return _md_table(header, rows, [":---"] + ["---:"] * (len(header) - 1))


def _corner_legend(group: RaceGroup) -> str:
    return ", ".join(f"#{c} {group.corner_kind[c] or '?'}" for c in group.corners)


def table2_document(groups: Sequence[RaceGroup]) -> str:
    """table2.md: Table II of each group, from the summaries alone."""
    parts = []
    for g in groups:
        parts.append(f"**Table II** (preset {g.title}): mean corner time [s] per controller (corners {_corner_legend(g)}; "
                     f"μ: the corner's friction), laps over all runs.\n\n{table2_markdown(g)}")
    return "\n".join(parts)


# ---- recordings ----------------------------------------------------------------------------------

@dataclass
class Trace:
    """The per-step plant truth of a run, and the controller's gains where it logged them."""

    t: np.ndarray      # simulated time [s]
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    s: np.ndarray      # arc length along the centreline [m]
    K: np.ndarray | None = None          # (n, 2, 6) at the truth's steps, NaN where not logged
    mpc_updated: np.ndarray | None = None  # bool (n,): the MPC (and the gain) was recomputed


def read_trace(path: Path, gains: bool = False) -> Trace:
    """/plant/truth (and, with gains, /controller/internals) of an MCAP recording."""
    from mcap.reader import make_reader

    topics = ["/plant/truth"] + (["/controller/internals"] if gains else [])
    truth: list[tuple[int, list[float]]] = []
    internals: dict[int, tuple[list[float] | None, bool]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=topics, log_time_order=True):
            d = json.loads(message.data)
            if channel.topic == "/plant/truth":
                truth.append((message.log_time, [float(d.get(k, math.nan)) for k in ("x", "y", "yaw", "s_track")]))
            else:
                K = d.get("K")
                internals[message.log_time] = (K if isinstance(K, list) and len(K) == 12 else None,
                                               bool(d.get("mpc_updated", 0.0)))
    t_ns = np.array([t for t, _ in truth], dtype=np.int64)
    v = np.array([row for _, row in truth], dtype=float).reshape(-1, 4)
    trace = Trace(t_ns / 1e9, v[:, 0], v[:, 1], v[:, 2], v[:, 3])
    if gains:
        K = np.full((len(t_ns), 2, 6), np.nan)
        upd = np.zeros(len(t_ns), dtype=bool)
        for i, t in enumerate(t_ns):
            k, u = internals.get(int(t), (None, False))
            if k is not None:
                K[i] = np.asarray(k, dtype=float).reshape(2, 6)
                upd[i] = u
        trace.K, trace.mpc_updated = K, upd
    return trace


def vehicle_frame_position_gains(k_px: np.ndarray, k_py: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(k_lon, k_lat) = R(yaw)^T (k_px, k_py): the gains on the position error in the car's frame.

    The feedback uses the world-frame error e_w = R(yaw) e_v, so k_w . e_w = (R(yaw)^T k_w) . e_v
    (toast_controller.feedback.vehicle_frame_gain, the rotation the fixed-gain baselines use)."""
    from toast_controller.feedback import vehicle_frame_gain

    yaw = np.asarray(yaw, dtype=float)
    K = np.zeros(yaw.shape + (1, 2))  # one row, columns (px, py)
    K[..., 0, 0], K[..., 0, 1] = k_px, k_py
    Kv = vehicle_frame_gain(K, yaw, (0, 1, 0))[..., 0, :]  # px, py in columns 0, 1 (the yaw index is unused)
    return Kv[..., 0], Kv[..., 1]


def _break_at_jumps(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NaN between samples further apart than a step can go (resets), so no line crosses the track."""
    if len(x) < 2:
        return x, y
    jump = np.hypot(np.diff(x), np.diff(y)) > RESET_JUMP_M
    idx = np.nonzero(jump)[0] + 1
    return np.insert(x, idx, np.nan), np.insert(y, idx, np.nan)


def _drive_distance(s: np.ndarray, direction: str, length: float) -> np.ndarray:
    """Distance from the start line in the driving direction (s falls when driving clockwise)."""
    return np.mod(-s, length) if direction == "clockwise" else np.mod(s, length)


# ---- figures -------------------------------------------------------------------------------------

def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    """A PNG that depends on the data only: no Software or date chunk."""
    fig.savefig(path, dpi=DPI, metadata={"Software": None})
    _pyplot().close(fig)


def _colour(name: str, i: int) -> str:
    return CONTROLLER_COLOURS.get(name, f"C{4 + i}")


def plot_corner_times(group: RaceGroup, path: Path) -> None:
    """Bars grouped by corner, one per controller; whiskers: the pooled standard deviation."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.2), constrained_layout=True)
    n = max(len(group.stats), 1)
    width = 0.8 / n
    xs = np.arange(len(group.corners))
    for i, st in enumerate(group.stats):
        means = [st.corner_mean(c) for c in group.corners]
        pos = xs - 0.4 + width * (i + 0.5)
        ax.bar(pos, [m if m is not None else 0.0 for m in means], width * 0.92, color=_colour(st.controller, i),
               label=st.controller)
        spread = [(p, m, float(np.std(st.corner_times[c]))) for p, m, c in zip(pos, means, group.corners)
                  if len(st.corner_times.get(c, [])) > 1]
        if spread:
            ax.errorbar([p for p, _, _ in spread], [m for _, m, _ in spread], yerr=[e for _, _, e in spread],
                        fmt="none", ecolor="k", capsize=2, lw=0.8)
        for p, m in zip(pos, means):
            ax.text(p, 0.03 if m is None else m * 0.97, "n/a" if m is None else f"{m:.2f}", rotation=90,
                    ha="center", va="bottom" if m is None else "top", fontsize=7, color="0.2" if m is None else "w")
    ax.set_xticks(xs, [f"#{c} {group.corner_kind[c]}\nμ {_fmt(group.corner_mu[c], '.2f')}" for c in group.corners])
    ax.set_ylabel("mean corner time [s]")
    ax.set_title(f"Corner times ({group.title})")
    ax.legend(fontsize=8, ncol=min(n, 4))
    ax.grid(axis="y", alpha=0.3)
    _save(fig, path)


def plot_derivative_action(group: RaceGroup, path: Path) -> None:
    """The chattering measure: RMS per-step change of steer and v_des on the straights, per controller."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6), constrained_layout=True)
    names = [st.controller for st in group.stats]
    for ax, action, unit in zip(axes, ACTIONS, ("rad", "m/s")):
        vals = [st.derivative.get(action) for st in group.stats]
        ax.bar(range(len(names)), [v if v is not None else 0.0 for v in vals],
               color=[_colour(n, i) for i, n in enumerate(names)])
        for i, v in enumerate(vals):
            ax.text(i, v or 0.0, _fmt(v, ".3g"), ha="center", va="bottom", fontsize=8)
        ax.set_xticks(range(len(names)), names)
        ax.set_title(f"Δ{action} RMS on the straights [{unit}]", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Derivative action ({group.title})", fontsize=11)
    _save(fig, path)


def _track_lines(track) -> dict[str, np.ndarray]:
    c = track.sample(0.5)
    nx, ny = -np.sin(c["psi"]), np.cos(c["psi"])
    w = track.half_width
    return {"x": c["x"], "y": c["y"], "lx": c["x"] + w * nx, "ly": c["y"] + w * ny,
            "rx": c["x"] - w * nx, "ry": c["y"] - w * ny}


def plot_corner_trajectories(group: RaceGroup, traces: dict[Path, Trace], corners: Sequence[int], path: Path) -> None:
    """x-y of every recorded run near each corner, over the track's edges and centreline."""
    from plant_models.track import build_race_track

    plt = _pyplot()
    track = build_race_track()
    lines = _track_lines(track)
    fig, axes = plt.subplots(1, len(corners), figsize=(5.2 * len(corners), 5.2), constrained_layout=True, squeeze=False)
    for ax, number in zip(axes[0], corners):
        cn = track.corner(number)
        s = np.linspace(cn.s_start - CORNER_ZOOM_M, cn.s_end + CORNER_ZOOM_M, 200)
        cx, cy, _, _ = track.pose_at(s)
        pad = track.half_width + 3.0
        x0, x1, y0, y1 = cx.min() - pad, cx.max() + pad, cy.min() - pad, cy.max() + pad
        ax.plot(lines["lx"], lines["ly"], color="k", lw=1.2)
        ax.plot(lines["rx"], lines["ry"], color="k", lw=1.2, label="track edges")
        ax.plot(lines["x"], lines["y"], color="0.5", lw=0.8, ls="--", label="centreline")
        for i, st in enumerate(group.stats):
            labelled = False
            for run in st.runs:
                tr = traces.get(run.path)
                if tr is None:
                    continue
                near = (tr.x > x0 - 20) & (tr.x < x1 + 20) & (tr.y > y0 - 20) & (tr.y < y1 + 20)
                tx, ty = _break_at_jumps(np.where(near, tr.x, np.nan), np.where(near, tr.y, np.nan))
                ax.plot(tx, ty, color=_colour(st.controller, i), lw=1.1, alpha=0.85,
                        label=None if labelled else st.controller)
                labelled = True
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"corner #{number} ({cn.kind}, μ {_fmt(group.corner_mu.get(number), '.2f')})", fontsize=10)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"Trajectories ({group.title})", fontsize=11)
    _save(fig, path)


@dataclass(frozen=True)
class GainSection:
    """The gain figure's window: one lap's time span and a stretch of track around some corners."""

    t_start: float
    t_end: float
    lap: int | None
    q_start: float  # distance from the start line in the driving direction [m]
    q_end: float


def gain_section(run: RaceRun, corners: Sequence[int]) -> GainSection:
    """The run's first completed lap (else its first lap) and the track around the given corners."""
    from plant_models.track import build_race_track

    track = build_race_track()
    direction = str(run.race.get("direction", "clockwise"))
    laps = [lap for lap in run.race.get("laps") or [] if isinstance(lap, dict)]
    pick = next((lap for lap in laps if lap.get("outcome") == "completed"), laps[0] if laps else None)
    t0 = _finite(pick.get("t_start")) if pick else None
    t1 = _finite(pick.get("t_end")) if pick else None
    ends = np.array([[c.s_start, c.s_end] for c in track.corners if c.number in corners]).ravel()
    q = _drive_distance(ends, direction, track.length)
    return GainSection(t0 if t0 is not None else 0.0, t1 if t1 is not None else math.inf,
                       int(pick["number"]) if pick and "number" in pick else None,
                       max(float(q.min()) - SECTION_MARGIN_M, 0.0), min(float(q.max()) + SECTION_MARGIN_M, track.length))


def plot_steering_gains(run: RaceRun, trace: Trace, corners: Sequence[int], path: Path) -> GainSection:
    """The steer row of K at each MPC update against arc length over one lap's stretch of track."""
    from plant_models.track import build_race_track

    plt = _pyplot()
    track = build_race_track()
    sec = gain_section(run, corners)
    direction = str(run.race.get("direction", "clockwise"))
    sign = -1.0 if direction == "clockwise" else 1.0
    q = _drive_distance(trace.s, direction, track.length)
    on = (trace.t >= sec.t_start) & (trace.t <= sec.t_end) & (q >= sec.q_start) & (q <= sec.q_end)
    if trace.mpc_updated is not None and trace.mpc_updated[on].any():
        on &= trace.mpc_updated
    assert trace.K is not None
    on &= np.isfinite(trace.K[:, 0, 0])
    # continuous arc length over the section, even where it crosses the start line
    s_ref = float(np.mod(sign * sec.q_start, track.length)) if direction == "clockwise" else sec.q_start
    s_plot = s_ref + sign * (q[on] - sec.q_start)
    k = trace.K[on, 0, :]
    k_lon, k_lat = vehicle_frame_position_gains(k[:, 3], k[:, 4], trace.yaw[on])
    fig, axes = plt.subplots(2, 1, figsize=(11, 5.6), sharex=True, constrained_layout=True)
    axes[0].plot(s_plot, k[:, 1], label="K_steer,vy", lw=1.2)
    axes[0].plot(s_plot, k[:, 2], label="K_steer,r", lw=1.2)
    axes[1].plot(s_plot, k[:, 5], label="K_steer,yaw", lw=1.2, color="C2")
    axes[1].plot(s_plot, k_lat, label="k_lat (lateral position)", lw=1.2, color="C3")
    axes[1].plot(s_plot, k_lon, label="k_lon (longitudinal position)", lw=1.2, color="C4")
    axes[0].set_ylabel("velocity gains")
    axes[1].set_ylabel("pose gains")
    bands = []
    for cn in track.corners:  # every corner whose arc lies in the section
        qa, qb = _drive_distance(np.array([cn.s_start, cn.s_end]), direction, track.length)
        lo_q, hi_q = sorted((float(qa), float(qb)))
        if hi_q - lo_q < track.length / 2 and lo_q >= sec.q_start and hi_q <= sec.q_end:
            bands.append((cn.number, *sorted(s_ref + sign * (v - sec.q_start) for v in (lo_q, hi_q))))
    for ax in axes:
        for number, lo, hi in bands:
            ax.axvspan(lo, hi, color="0.85", zorder=0)
            ax.text(0.5 * (lo + hi), 0.98, f"#{number}", transform=ax.get_xaxis_transform(),
                    ha="center", va="top", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ends = sorted(s_ref + sign * (v - sec.q_start) for v in (sec.q_start, sec.q_end))
    axes[1].set_xlim(*(ends[::-1] if sign < 0 else ends))  # the car drives from left to right
    axes[1].set_xlabel("arc length s [m]" + (" (driving clockwise: decreasing s)" if sign < 0 else ""))
    lap = f"lap {sec.lap}" if sec.lap is not None else "the run"
    fig.suptitle(f"Steering gains of {run.controller} over corners {', '.join(f'#{c}' for c in corners)} ({lap})",
                 fontsize=11)
    _save(fig, path)
    return sec


# ---- the report ----------------------------------------------------------------------------------

@dataclass
class ReportResult:
    report: Path
    table2: Path
    figures: list[Path]
    notes: list[str]


def _rel(path: Path, base: Path) -> str:
    """A run folder as seen from the report folder (never absolute)."""
    return Path(os.path.relpath(Path(path).resolve(), Path(base).resolve())).as_posix()


def report_command(runs: Sequence[RaceRun], out_dir: Path, corners: Sequence[int]) -> str:
    """The report's own command, as run from its folder (so that it holds no absolute path)."""
    extra = "" if tuple(corners) == DEFAULT_CORNERS else f" --corners {','.join(str(c) for c in corners)}"
    return "toast report race " + " ".join(_rel(r.path, out_dir) for r in runs) + " --out ." + extra


def _recording_info(mcap: Path) -> dict[str, str]:
    """The engine's run metadata (commit, overrides) from the MCAP, {} when unreadable."""
    from mcap.reader import make_reader

    info: dict[str, str] = {}
    try:
        with open(mcap, "rb") as f:
            for m in make_reader(f).iter_metadata():
                if m.name == "run" and m.metadata.get("commit"):
                    info["commit"] = m.metadata["commit"][:12]
                if m.name == "overrides" and m.metadata.get("json") not in (None, "", "{}", "null"):
                    info["overrides"] = m.metadata["json"]
    except Exception:  # a damaged file still has a summary; its figures are dealt with separately
        return {}
    return info


def _uniq(values: Iterable[Any]) -> list[str]:
    out: list[str] = []
    for v in values:
        if str(v) not in out:
            out.append(str(v))
    return out


def _header(runs: Sequence[RaceRun], groups: Sequence[RaceGroup], out_dir: Path, command: str) -> str:
    ctrl_counts = [f"{st.controller} ({len(st.runs)} run{'s' if len(st.runs) != 1 else ''})"
                   for st in sorted({s.controller: s for g in groups for s in g.stats}.values(),
                                    key=lambda s: controller_key(s.controller))]
    lines = [
        "# Race report", "",
        f"Written by `{command}` (run from this folder; run folders are given relative to it).", "",
        f"- scenarios: {', '.join(_uniq(r.scenario for r in runs))}",
        f"- presets: {', '.join(_uniq(g.title for g in groups))}",
        f"- seeds: {', '.join(_uniq(r.seed for r in runs))}",
        f"- controllers: {', '.join(ctrl_counts)}", "",
        "## Runs", "",
    ]
    rows = []
    for r in runs:
        info = _recording_info(r.mcap) if r.mcap else {}
        cmd = f"`{r.command()}`" + (f" with overrides `{info['overrides']}`" if "overrides" in info else "")
        race = r.race
        rows.append([f"`{_rel(r.path, out_dir)}`", r.controller, str(r.seed), str(race.get("preset", "?")),
                     f"{race['laps_completed']} / {race['laps_planned']}", _fmt(_finite(r.summary.get("sim_time_s")), ".2f"),
                     (r.mcap.name + (f" ({info['commit']})" if "commit" in info else "")) if r.mcap else "missing", cmd])
    lines.append(_md_table(["run", "controller", "seed", "preset", "laps completed / planned", "sim time [s]",
                            "recording (commit)", "command"], rows, [":---"] * 3 + [":---", "---:", "---:", ":---", ":---"]))
    return "\n".join(lines)


def _failures(group: RaceGroup, out_dir: Path) -> str:
    outcomes = ("completed", "departure", "plant_error", "unfinished")
    extra = sorted({o for st in group.stats for o in st.outcomes} - set(outcomes))
    cols = list(outcomes) + extra
    rows = [[st.controller] + [str(st.outcomes.get(o, 0)) for o in cols] for st in group.stats]
    text = "Lap outcomes:\n\n" + _md_table(["controller"] + cols, rows, [":---"] + ["---:"] * len(cols))
    failed = []
    for st in group.stats:
        for run in st.runs:
            for lap in run.race.get("laps") or []:
                if lap.get("outcome") not in ("completed", "unfinished"):
                    t = _fmt(_finite(lap.get("time_s")), ".2f", " s")
                    detail = f": {lap['detail']}" if lap.get("detail") else ""
                    failed.append(f"- `{_rel(run.path, out_dir)}` lap {lap.get('number', '?')}: "
                                  f"{lap.get('outcome')} after {t}{detail}")
    if failed:
        text += "\nFailed laps:\n\n" + "\n".join(failed) + "\n"
    return text


GAIN_CAPTION = (
    "The steer row of the feedback gain K (u = u* − K (x − x*)) at each MPC update (10 Hz; K is held "
    "in between) of one lap, against the arc length s of the car's centreline projection. K_steer,vy, "
    "K_steer,r and K_steer,yaw are K's own entries. Position errors enter K in the world frame, "
    "e_w = (px − px*, py − py*); with e_w = R(ψ) e_v, where e_v = (e_lon, e_lat) is the error in "
    "the car's frame and ψ the car's yaw at that step (/plant/truth), the position term is "
    "(K_px, K_py) · e_w = (k_lon, k_lat) · e_v with (k_lon, k_lat) = R(ψ)ᵀ (K_px, K_py): "
    "k_lon = cos ψ K_px + sin ψ K_py, k_lat = −sin ψ K_px + cos ψ K_py, the gains on the along-track "
    "and sideways position error. Grey bands: the corners' arcs."
)


def write_report(runs: Sequence[RaceRun], out_dir: Path, corners: Sequence[int] = DEFAULT_CORNERS,
                 log: Callable[[str], None] | None = None) -> ReportResult:
    """DIR/report.md, DIR/table2.md and the PNG figures for the given runs."""
    if not runs:
        raise UsageError("no run folders given")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"{out_dir}: exists and is not a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    groups = group_runs(runs)
    command = report_command(runs, out_dir, corners)
    figures: list[Path] = []
    notes: list[str] = []

    traces: dict[Path, Trace] = {}
    for run in runs:
        r = run.race
        line = (f"read {run.path}: {run.scenario}, controller {run.controller}, seed {run.seed}, "
                f"{r['laps_completed']}/{r['laps_planned']} laps")
        if run.mcap is None:
            if log is not None:
                log(line + ", no recording")
            continue
        try:
            traces[run.path] = read_trace(run.mcap, gains=run.controller == "toast")
        except Exception as exc:  # a truncated recording: `toast mcap recover` can repair it
            notes.append(f"`{_rel(run.path, out_dir)}`: {run.mcap.name} unreadable ({type(exc).__name__}: {exc}); "
                         f"its figures are skipped (`toast mcap recover` may repair it)")
        if log is not None:
            log(line + (f", {run.mcap.name}: {len(traces[run.path].t)} steps" if run.path in traces
                        else f", {run.mcap.name} unreadable"))

    doc = [_header(runs, groups, out_dir, command)]
    table2 = table2_document(groups)
    doc.append("## Table II\n\n" + table2)
    for gi, g in enumerate(groups):
        suffix = "" if len(groups) == 1 else f"_{gi + 1}"
        heading = f"## Preset {g.title}\n" if len(groups) > 1 else "## Details\n"
        doc.append(heading)
        doc.append(f"Minimum speed v_min [m/s] / maximum body slip angle β_max [deg] per corner, and the "
                   f"derivative action on the straights (RMS of the per-step change of each action"
                   f"{'; percentage of high_gain' if g.controller('high_gain') else ''}).\n\n{detail_markdown(g)}")
        doc.append(_failures(g, out_dir))

        fig = out_dir / f"corner_times{suffix}.png"
        plot_corner_times(g, fig)
        figures.append(fig)
        doc.append(f"![Corner times]({fig.name})\n\n*Mean corner time per corner and controller "
                   f"(whiskers: standard deviation over the pooled corner passes; n/a: never passed).*\n")
        fig = out_dir / f"derivative_action{suffix}.png"
        plot_derivative_action(g, fig)
        figures.append(fig)
        doc.append(f"![Derivative action]({fig.name})\n\n*Derivative action on the straights: the RMS of "
                   f"the per-step change of steer and v_des (the paper's chattering measure).*\n")

        missing = [r for r in g.runs if r.path not in traces]
        recorded = [r for r in g.runs if r.path in traces]
        if missing:
            doc.append("Recordings missing or unreadable for " + ", ".join(f"`{_rel(r.path, out_dir)}`" for r in missing)
                       + (": the figures below leave them out.\n" if recorded else
                          ": the trajectory and steering-gain figures are skipped.\n"))
        if recorded:
            fig = out_dir / f"trajectories{suffix}.png"
            plot_corner_trajectories(g, traces, corners, fig)
            figures.append(fig)
            doc.append(f"![Trajectories]({fig.name})\n\n*Trajectories of all recorded runs at corners "
                       f"{', '.join(f'#{c}' for c in corners)}: black the track edges, dashed the centreline; "
                       f"the panels are drawn in the world frame, each zoomed to its corner.*\n")
        toast = next((r for r in recorded if r.controller == "toast" and traces[r.path].K is not None
                      and np.isfinite(traces[r.path].K[:, 0, 0]).any()), None)
        if toast is not None:
            fig = out_dir / f"steering_gains{suffix}.png"
            sec = plot_steering_gains(toast, traces[toast.path], corners, fig)
            figures.append(fig)
            lap = f"lap {sec.lap}" if sec.lap is not None else "the run"
            doc.append(f"![Steering gains]({fig.name})\n\n*`{_rel(toast.path, out_dir)}`, {lap}, from "
                       f"{SECTION_MARGIN_M:.0f} m before corner #{corners[0]} to {SECTION_MARGIN_M:.0f} m after "
                       f"corner #{corners[-1]} in the driving direction. {GAIN_CAPTION}*\n")
        elif recorded or missing:
            doc.append("No toast run with a recording (and logged gains) in this group: the steering-gain figure is skipped.\n")
    if notes:
        doc.append("## Notes\n\n" + "\n".join(f"- {n}" for n in notes) + "\n")

    report = out_dir / "report.md"
    report.write_text("\n".join(doc))
    t2 = out_dir / "table2.md"
    t2.write_text(table2)
    return ReportResult(report, t2, figures, notes)


def parse_corners(text: str) -> tuple[int, ...]:
    """'2,3' -> (2, 3): corner numbers of the race track, in driving order."""
    from plant_models.track import build_race_track

    valid = {c.number for c in build_race_track().corners}
    try:
        out = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UsageError(f"--corners: expected comma-separated corner numbers, got {text!r}") from None
    bad = [c for c in out if c not in valid]
    if not out or bad:
        raise UsageError(f"--corners: {text!r}: corners are {', '.join(str(c) for c in sorted(valid))}")
    return out


def stderr_log(line: str) -> None:
    print(f"toast report: {line}", file=sys.stderr)
