"""plot.png: states, actions, wind, tracking error and events of one run in one figure; a vehicle
race adds the top-down track (friction zones coloured by mu) with the driven path, one colour per lap."""
from __future__ import annotations

import contextlib
import logging
import sys
import warnings
from pathlib import Path
from typing import Iterator

import numpy as np

from scenarios.events import ERROR, WARNING
from scenarios.metrics import tracking_errors
from plant_models.registry import PlantSpec


def plot_run(result, profile: PlantSpec, path: Path, title: str = "", race=None) -> None:
    """The figure into `path`. What matplotlib warns about meanwhile (its log: an unwritable config
    folder; Python warnings: a degenerate axis) is one stderr line, not a block of them."""
    with _one_line_of_warnings(Path(path).name):
        _plot_run(result, profile, path, title, race)


@contextlib.contextmanager
def _one_line_of_warnings(what: str) -> Iterator[None]:
    """The warnings and matplotlib log records of the block, printed as one line at its end."""
    seen: list[str] = []

    class _Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            seen.append(record.getMessage())

    log = logging.getLogger("matplotlib")
    handler, propagate = _Collect(logging.WARNING), log.propagate
    log.addHandler(handler)
    log.propagate = False
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("default")
            yield
        seen.extend(str(w.message) for w in caught)
    finally:
        log.removeHandler(handler)
        log.propagate = propagate
        if seen:
            first = " ".join(seen[0].split())
            more = f" (and {len(seen) - 1} more)" if len(seen) > 1 else ""
            print(f"{what}: matplotlib warned: {first}{more}", file=sys.stderr)


def _plot_run(result, profile: PlantSpec, path: Path, title: str = "", race=None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.times
    if race is None:
        fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True, constrained_layout=True)
    else:
        fig = plt.figure(figsize=(18, 9), constrained_layout=True)
        grid = fig.add_gridspec(4, 2, width_ratios=(1.1, 1.0))
        axes = [fig.add_subplot(grid[0, 1])]
        axes += [fig.add_subplot(grid[i, 1], sharex=axes[0]) for i in range(1, 4)]
        _track_panel(fig.add_subplot(grid[:, 0]), result, profile, race)
    ax = axes[0]
    for i, name in enumerate(profile.states):
        ax.plot(t, result.states[:, i], color=f"C{i}", label=name, lw=1.4)
        if np.isfinite(result.references[:, i]).any():
            ax.plot(t, result.references[:, i], ":", color="k", lw=0.9, alpha=0.7,
                    label="reference x~*" if i == 0 else None)
    ax.set_ylabel("state")
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    ax = axes[1]
    for i, name in enumerate(profile.actions):
        ax.step(t, result.actions[:, i], where="post", label=f"{name} (applied)", lw=1.0)
    if profile.wind_input is not None:
        ax2 = ax.twinx()
        ax2.plot(t, result.wind, color="0.6", lw=0.8, label="wind speed")
        ax2.set_ylabel("wind (m/s)", color="0.4")
    ax.set_ylabel("action")
    ax.legend(loc="upper left", fontsize=7)
    ax = axes[2]
    if len(t):
        ax.plot(t, tracking_errors(profile, result.states, result.references), lw=1.0, color="tab:red")
    ax.set_ylabel("tracking error")
    ax = axes[3]
    kinds = sorted({e.kind for e in result.events})
    for row, kind in enumerate(kinds):
        evs = [e for e in result.events if e.kind == kind]
        color = "tab:red" if evs[0].level >= ERROR else ("tab:orange" if evs[0].level == WARNING else "tab:green")
        ax.scatter([e.t for e in evs], [row] * len(evs), s=12, color=color)
    ax.set_yticks(range(len(kinds)), kinds, fontsize=7)
    if not kinds:
        ax.text(0.5, 0.5, "no events", transform=ax.transAxes, ha="center", va="center", color="0.5")
    ax.set_ylim(-0.5, max(len(kinds), 1) - 0.5)
    ax.set_ylabel("events")
    ax.set_xlabel("simulated time (s)")
    if len(t):
        ax.set_xlim(t[0], t[-1] + (t[1] - t[0] if len(t) > 1 else 0.01))
    fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _track_panel(ax, result, profile: PlantSpec, race) -> None:
    """The driven path over the track, split at the resets (one line per lap)."""
    from plant_models.track import plot_track

    ix, iy = profile.states.index("x"), profile.states.index("y")
    cuts = [0] + [int(np.searchsorted(result.times, r - 1e-9)) for r in race.resets] + [len(result.times)]
    paths = []
    for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
        if b > a:
            t0, t1 = result.times[a], result.times[b - 1]
            laps = [lap for lap in race.laps if t0 - 1e-9 <= lap.t_start <= t1]
            label = ", ".join(f"lap {lap.number} {lap.outcome}" for lap in laps[:3]) + (" ..." if len(laps) > 3 else "")
            paths.append((result.states[a:b, ix], result.states[a:b, iy], label or None))
    plot_track(race.track, race.zones, trajectories=paths[:12], ax=ax)
