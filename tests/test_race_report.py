"""`toast report race`: Table II from summaries, pooling, determinism, errors and figures.

No vehicle run is needed: the inputs are summary.json files with the engine's race keys and small
real MCAP recordings of a car driving the centreline of the race track.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant_models.track import PRESETS, build_race_track
from scenarios import race_report

REPO = Path(__file__).resolve().parents[1]
TRACK = build_race_track()
KINDS = {c.number: c.kind for c in TRACK.corners}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def write_summary(run_dir: Path, controller: str, corner_times: dict[int, list[float]], seed: int = 1,
                  preset: str = "evaluation", lap_outcomes: tuple[str, ...] = ("completed",),
                  deriv: tuple[float, float] = (0.002, 0.2), mean_speed: float = 10.0,
                  sim_time: float = 100.0) -> Path:
    """A summary.json with the keys `toast run` writes for a vehicle race."""
    run_dir.mkdir(parents=True, exist_ok=True)
    mu = PRESETS[preset][1] if preset in PRESETS else (1.0,) * 6
    laps, t = [], 0.0
    for i, outcome in enumerate(lap_outcomes):
        dt = 99.0 + i if outcome == "completed" else 30.0
        lap = {"number": i + 1, "t_start": t, "t_end": t + dt, "time_s": dt, "outcome": outcome}
        if outcome == "departure":
            lap["detail"] = "d = -5.040 m at s = 636.36 m"
        laps.append(lap)
        t += dt
    completed = [lap for lap in laps if lap["outcome"] == "completed"]
    corners = {str(c): {"kind": KINDS[c], "mu": mu[c - 1], "times_s": list(corner_times.get(c, [])),
                        "time_mean_s": round(float(np.mean(corner_times[c])), 4) if corner_times.get(c) else None,
                        "min_speed_mps": 9.0 + 0.1 * c if corner_times.get(c) else None,
                        "max_slip_deg": 2.0 + 0.1 * c if corner_times.get(c) else None} for c in range(1, 7)}
    summary = {
        "scenario": "vehicle_race_evaluation", "scenario_file": "/somewhere/vehicle_race_evaluation.toml",
        "controller": controller, "seed": seed, "task": "race", "plant": "vehicle",
        "sim_time_s": sim_time, "wall_time_s": 50.0, "real_time_factor": 2.0, "tracking_error_rms": 0.01,
        "success": len(completed) == len(laps), "step_cost_us": {"controller": 3000.0},
        "files": {"mcap": "run.mcap"},
        "race": {"preset": preset, "direction": "clockwise", "laps_planned": len(laps), "v_ref_mps": 11.111111,
                 "laps_ended": len(laps), "laps_completed": len(completed), "laps_failed": len(laps) - len(completed),
                 "success_rate": len(completed) / len(laps), "lap_times_s": [lap["time_s"] for lap in completed],
                 "laps": laps, "mean_speed_mps": mean_speed, "corners": corners,
                 "derivative_action_straights": {"steer": deriv[0], "v_des": deriv[1]}, "departure_offset_m": 5.0},
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return run_dir


K_LAT, K_LON = 0.03, -0.01  # the vehicle-frame position gains the synthetic recording encodes


def write_mcap(run_dir: Path, steps: int = 400, lateral: float = 0.0) -> Path:
    """A real MCAP: one clockwise lap along the centreline (offset `lateral` m to the left)."""
    from mcap.writer import Writer

    c = TRACK.sample(TRACK.length / steps)
    dt = 0.25
    path = run_dir / "run.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        truth_schema = w.register_schema("toast.PlantTruth", "jsonschema", b'{"type": "object"}')
        int_schema = w.register_schema("toast.ControllerInternals", "jsonschema", b'{"type": "object"}')
        truth = w.register_channel("/plant/truth", "json", truth_schema)
        internals = w.register_channel("/controller/internals", "json", int_schema)
        for i in range(steps):
            j = (steps - i) % steps  # clockwise: decreasing s
            psi = float(c["psi"][j])
            yaw = psi + math.pi
            x = float(c["x"][j]) - lateral * math.sin(psi)
            y = float(c["y"][j]) + lateral * math.cos(psi)
            # world-frame position gains whose vehicle-frame components are (K_LON, K_LAT)
            kpx = math.cos(yaw) * K_LON - math.sin(yaw) * K_LAT
            kpy = math.sin(yaw) * K_LON + math.cos(yaw) * K_LAT
            t_ns = int(round(i * dt * 1e9))
            w.add_message(truth, t_ns, json.dumps({
                "x": x, "y": y, "yaw": yaw, "vx": 10.0, "vy": 0.0, "yaw_rate": 0.0, "steer_cmd": 0.0,
                "speed_cmd": 10.0, "s_track": float(c["s"][j]) % TRACK.length, "d_track": lateral}).encode(), t_ns)
            K = [0.0, 0.17, 0.23, kpx, kpy, 0.6, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0]
            w.add_message(internals, t_ns, json.dumps({
                "K": K, "mpc_updated": 1.0 if i % 2 == 0 else 0.0, "reference": [10.0, 0, 0, x, y, yaw],
                "error": [0.0] * 6, "u": [0.0, 10.0]}).encode(), t_ns)
        w.finish()
    return path


def toast_report(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenarios.cli", "report", "race", *argv],
                          capture_output=True, text=True, cwd=REPO, timeout=120)


def table_row(markdown: str, controller: str) -> list[str]:
    """The cells of the row of `controller` in the first table of `markdown` that has one."""
    for line in markdown.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] == controller:
            return cells
    raise AssertionError(f"no row {controller!r} in:\n{markdown}")


def corners_of(times: dict[int, list[float]]) -> dict[int, list[float]]:
    return {c: times.get(c, []) for c in range(1, 7)}


def test_table2_holds_the_mean_corner_times(tmp_path: Path) -> None:
    times = {1: [3.0, 3.5], 2: [4.0, 4.1, 4.5], 3: [5.0], 4: [2.25, 2.75], 5: [3.3, 3.4], 6: []}
    run = write_summary(tmp_path / "runs" / "toast", "toast", times, lap_outcomes=("completed", "departure"))
    result = race_report.write_report(race_report.load_runs([run]), tmp_path / "report")
    row = table_row(result.table2.read_text(), "toast")
    assert row[1] == "1"  # runs
    assert row[2:8] == [f"{np.mean(times[c]):.3f}" for c in range(1, 6)] + ["–"]
    assert row[8:] == ["1 / 2", "50 %", "10.00", "99.00"]
    header = result.table2.read_text().splitlines()[2]
    assert "#1 (μ 0.55)" in header and "#6 (μ 0.80)" in header  # the evaluation preset's corner friction
    assert result.table2.read_text() in result.report.read_text()


def test_runs_of_one_controller_are_pooled_over_their_laps(tmp_path: Path) -> None:
    """Two seeds: corner and lap times are means over all laps (not means of the per-run means)."""
    a = write_summary(tmp_path / "s1", "toast", corners_of({1: [3.0, 3.2], 2: [4.0]}), seed=1,
                      lap_outcomes=("completed", "completed"), deriv=(0.003, 0.3), mean_speed=10.0, sim_time=100.0)
    b = write_summary(tmp_path / "s2", "toast", corners_of({1: [3.4], 2: [5.0]}), seed=2,
                      lap_outcomes=("completed", "departure"), deriv=(0.004, 0.4), mean_speed=11.0, sim_time=300.0)
    hg = write_summary(tmp_path / "hg", "high_gain", corners_of({1: [3.1]}), deriv=(0.008, 0.5))
    nn = write_summary(tmp_path / "nn", "none", corners_of({1: [2.9]}), deriv=(0.002, 0.1))
    runs = race_report.load_runs([a, hg, b, nn])
    result = race_report.write_report(runs, tmp_path / "report")
    table = result.table2.read_text()
    rows = [line.split("|")[1].strip() for line in table.splitlines()[4:] if line.startswith("|")]
    assert rows == ["none", "high_gain", "toast"]  # the paper's order, whatever the command line's
    row = table_row(table, "toast")
    assert row[1] == "2"
    assert row[2] == "3.200" and row[3] == "4.500"  # (3.0 + 3.2 + 3.4) / 3, (4.0 + 5.0) / 2
    assert row[8:] == ["3 / 4", "75 %", "10.75", "99.33"]  # speed weighted by sim time; laps 99, 100, 99
    detail = table_row(result.report.read_text().split("## Details")[1], "toast")
    steer = math.sqrt((0.003 ** 2 * 100 + 0.004 ** 2 * 300) / 400)
    assert detail[7] == f"{steer:#.4g}" and detail[8] == f"{100 * steer / 0.008:.0f} %"
    assert detail[1] == "9.10 / 2.10"  # corner 1: the lower minimum speed, the larger slip of both seeds


def test_report_is_deterministic_and_holds_no_absolute_path(tmp_path: Path) -> None:
    runs = [write_summary(tmp_path / "runs" / k, k, corners_of({1: [3.0 + i], 2: [4.0], 3: [5.0]}), seed=i)
            for i, k in enumerate(("toast", "none", "low_gain"))]
    write_mcap(runs[0])
    write_mcap(runs[1], lateral=1.0)
    out = tmp_path / "report"
    first = toast_report(*map(str, runs), "--out", str(out))
    assert first.returncode == 0, first.stderr
    assert len(first.stderr.strip().splitlines()) == 3  # one progress line per run
    files = sorted(p.name for p in out.iterdir())
    before = {name: (out / name).read_bytes() for name in files}
    second = toast_report(*map(str, runs), "--out", str(out))
    assert second.returncode == 0, second.stderr
    assert sorted(p.name for p in out.iterdir()) == files
    for name in files:
        assert (out / name).read_bytes() == before[name], f"{name} differs between two runs"
    text = before["report.md"].decode()
    assert str(tmp_path) not in text and "/somewhere" not in text
    assert "toast report race ../runs/toast ../runs/none ../runs/low_gain --out ." in text
    assert "`toast run vehicle_race_evaluation --controller toast --seed 0`" in text
    assert b"Software" not in before["corner_times.png"]


def test_figures_are_pngs_linked_from_the_report(tmp_path: Path) -> None:
    runs = [write_summary(tmp_path / "toast", "toast", corners_of({2: [4.0], 3: [5.0]})),
            write_summary(tmp_path / "none", "none", corners_of({2: [4.2], 3: [5.3]}))]
    write_mcap(runs[0])
    write_mcap(runs[1], lateral=-1.5)
    result = race_report.write_report(race_report.load_runs(runs), tmp_path / "report")
    names = [p.name for p in result.figures]
    assert names == ["corner_times.png", "derivative_action.png", "trajectories.png", "steering_gains.png"]
    text = result.report.read_text()
    for p in result.figures:
        assert p.read_bytes()[:8] == PNG_MAGIC
        assert f"]({p.name})" in text  # relative link: the folder stands on its own
    assert "skipped" not in text


def test_missing_recordings_skip_the_trajectory_and_gain_figures(tmp_path: Path) -> None:
    runs = [write_summary(tmp_path / "toast", "toast", corners_of({1: [3.0]})),
            write_summary(tmp_path / "none", "none", corners_of({1: [3.1]}))]
    result = race_report.write_report(race_report.load_runs(runs), tmp_path / "report")
    assert [p.name for p in result.figures] == ["corner_times.png", "derivative_action.png"]
    text = result.report.read_text()
    assert "the trajectory and steering-gain figures are skipped" in text
    assert "trajectories.png" not in text and "steering_gains.png" not in text


def test_gain_trace_recovers_the_vehicle_frame_gains(tmp_path: Path) -> None:
    """The recording's world-frame K_px, K_py rotate back to the vehicle-frame gains it was made from."""
    run = write_summary(tmp_path / "toast", "toast", corners_of({2: [4.0]}))
    trace = race_report.read_trace(write_mcap(run), gains=True)
    assert trace.K is not None and trace.mpc_updated is not None
    assert trace.mpc_updated.sum() == 200 and len(trace.t) == 400
    k_lon, k_lat = race_report.vehicle_frame_position_gains(trace.K[:, 0, 3], trace.K[:, 0, 4], trace.yaw)
    np.testing.assert_allclose(k_lon, K_LON, atol=1e-12)
    np.testing.assert_allclose(k_lat, K_LAT, atol=1e-12)
    # a car heading +y (yaw 90 deg) with a pure world-x gain: no along-track part, lateral -K_px
    lon, lat = race_report.vehicle_frame_position_gains(np.array([1.0]), np.array([0.0]), np.array([math.pi / 2]))
    np.testing.assert_allclose([lon[0], lat[0]], [0.0, -1.0], atol=1e-12)
    sec = race_report.gain_section(race_report.load_run(run), (2, 3))
    c2, c3 = TRACK.corner(2), TRACK.corner(3)
    assert sec.lap == 1 and sec.q_start == pytest.approx(TRACK.length - c2.s_end - 40.0)
    assert sec.q_end == pytest.approx(TRACK.length - c3.s_start + 40.0)


def test_presets_get_one_table_each(tmp_path: Path) -> None:
    runs = [write_summary(tmp_path / "e", "toast", corners_of({1: [3.0]}), preset="evaluation"),
            write_summary(tmp_path / "v", "toast", corners_of({1: [4.0]}), preset="validation")]
    result = race_report.write_report(race_report.load_runs(runs), tmp_path / "report")
    table = result.table2.read_text()
    assert table.count("**Table II**") == 2
    assert "#1 (μ 0.55)" in table and "#1 (μ 0.95)" in table
    assert [p.name for p in result.figures] == ["corner_times_1.png", "derivative_action_1.png",
                                                "corner_times_2.png", "derivative_action_2.png"]


def _non_race(d: Path) -> None:
    d.mkdir()
    (d / "summary.json").write_text(json.dumps({"scenario": "pendulum_swingup", "task": "swingup",
                                                "controller": "toast"}))


@pytest.mark.parametrize("case, make, problem", [
    ("missing", lambda d: None, "no such run directory"),
    ("no_summary", lambda d: d.mkdir(), "no summary.json"),
    ("not_a_race", _non_race, "no race section"),
])
def test_bad_run_dir_is_one_line_exit_2(tmp_path: Path, case: str, make, problem: str) -> None:
    good = write_summary(tmp_path / "good", "toast", corners_of({1: [3.0]}))
    bad = tmp_path / case
    make(bad)
    out = tmp_path / "report"
    proc = toast_report(str(good), str(bad), "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("toast report: error: ") and str(bad) in lines[0] and problem in lines[0]
    assert not out.exists()  # every folder is checked before anything is written
