"""The paper's driving experiment in the SIL: the Vehicle FMU raced over CAN by SMPPI and TOAST.

What is protected:
- SMPPI alone and TOAST each complete `vehicle_lap_uniform` (one clockwise lap at mu 1.0) through
  FMU + CAN + recorder without leaving the track, and TOAST's mean tracking error |x - x~*| is lower
  than SMPPI alone's (the feedback corrects, it does not fight the MPC). K = 1000 samples here (the
  scenario's K = 10000 is the documented full race); T = 35 as in the paper.
- The chosen linearisation (equal-lag) predicts the network's own response to closed-loop-sized
  persistent deviations within a bound (see test_linearisation_validity_on_the_recorded_lap for the
  bound and why), where the paper's zero-past Jacobian of this network is off by about 20 %.
- The reset rule: a departure (or the FMU's rollover error) ends the lap as failed, records events,
  puts the car back on the start line through fmi*Reset and the race goes on.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from scenarios.recording.mcap_tools import mpc_periods
from toast_controller.linearisation_check import deviation_autocorrelation, validity_figures
from toast_controller.model_file import load_model

MODEL = Path(__file__).resolve().parents[1] / "scenarios" / "library" / "models" / "vehicle_mlp.pt"
FAST = {"controller": {"parameters": {"smppi": {"num_samples": 1000}}}}


@pytest.fixture(scope="module")
def laps(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One lap each with SMPPI alone and TOAST (same seed, same settings), one torch thread (the
    engine's setting for SIL runs: two threads on this 2-core machine are far slower)."""
    from scenarios.engine import run_scenario

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return {kind: run_scenario("vehicle_lap_uniform", controller=kind, out_dir=tmp_path_factory.mktemp(f"lap-{kind}"),
                                   overrides=FAST)
                for kind in ("none", "toast")}
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("kind", ["none", "toast"])
def test_lap_completed_without_leaving_the_track(laps: dict, kind: str) -> None:
    result = laps[kind]
    s = result.summary
    race = s["race"]
    assert s["success"], s["pass"]
    assert race["laps_completed"] == 1 and race["laps_failed"] == 0 and race["success_rate"] == 1.0
    assert result.events_of("off_track") == [] and len(result.events_of("lap_completed")) == 1
    assert s["state_cost_mean"] < 0.1  # mean |d| / half width: well inside the track
    # near v_ref = 40 km/h: a lap of 1016 m in about 95-105 s, mean speed about 10 m/s
    assert 85.0 < race["lap_times_s"][0] < 115.0 and 9.0 < race["mean_speed_mps"] < 11.5
    assert all(c["time_mean_s"] is not None for c in race["corners"].values())
    # the CAN chain carried it: no counter/CRC errors or timeouts, every state frame at 100 Hz
    assert s["can"]["counter_errors"] == 0 and s["can"]["crc_errors"] == 0 and s["can"]["timeouts"] == 0
    assert abs(s["can"]["cycle_ms"]["VehicleMotion"]["mean"] - 10.0) < 0.1
    assert json.loads((result.out_dir / "summary.json").read_text())["race"] == race


def test_toast_tracks_better_than_smppi_alone(laps: dict) -> None:
    none, toast = laps["none"].summary, laps["toast"].summary
    assert toast["tracking_error_rms"] < none["tracking_error_rms"], (toast["tracking_error_rms"], none["tracking_error_rms"])


def test_linearisation_validity_on_the_recorded_lap(laps: dict) -> None:
    """The bound: 1 % median, 5 % at the 95th percentile of the relative error of A d against the
    network's own F(x + d, past + d) - F(x, past) for the recorded closed-loop deviations d held
    over the 0.3 s history. A linearisation is only as good as its first-order term: at 1 % the
    linear model's error is an order below the network's own one-step error relative to the state
    change it predicts (test RMSE 0.002-0.003 m/s against deviations of the same size), so the gain
    is computed on the network, not on an artefact of the linearisation."""
    model = load_model(MODEL)
    p = mpc_periods(laps["toast"].mcap)
    persistent = validity_figures(model, p.x0_star, p.applied, p.u0_star, p.x1_star, angle_states=(5,), t=p.t,
                                  perturbation="persistent")
    recorded = validity_figures(model, p.x0_star, p.applied, p.u0_star, p.x1_star, angle_states=(5,), t=p.t)
    assert persistent["equal_lag"].samples > 900
    assert persistent["equal_lag"].median < 0.01 and persistent["equal_lag"].p95 < 0.05
    # the paper's zero-past Jacobian of this network: about 20 % off, whatever the perturbation model
    assert persistent["zero_past"].median > 0.1 and recorded["zero_past"].median > 0.1
    # with each past state perturbed by its own deviation only the augmented (history-in-the-state)
    # linearisation is exact; the equal-lag one is not (reported in docs/controller.md)
    assert recorded["augmented"].median < 0.01 and recorded["equal_lag"].median > recorded["augmented"].median
    ac = deviation_autocorrelation(p.x0_star, p.x1_star)
    assert ac.shape == (6,) and np.all(np.abs(ac) <= 1.0)


def test_validity_figures_agree_with_finite_differences_of_the_network() -> None:
    """Independent check of the Jacobians behind the figures: on a synthetic history the augmented
    prediction equals the network's central finite difference for a tiny perturbation."""
    model = load_model(MODEL).double()
    rng = np.random.default_rng(0)
    N = 12
    x = np.column_stack([10 + 0.1 * rng.standard_normal(N), 0.05 * rng.standard_normal(N), 0.02 * rng.standard_normal(N),
                         np.arange(N) * 1.0, 0.01 * rng.standard_normal(N), 0.01 * rng.standard_normal(N)])
    a = np.column_stack([0.01 * rng.standard_normal(N), 10 + 0.1 * rng.standard_normal(N)])
    x1 = np.empty_like(x)  # predictions 1e-5 off the next state: deviations in the linear regime
    x1[:-1] = x[1:] - 1e-5 * rng.standard_normal((N - 1, 6))
    x1[-1] = x[-1]
    figs = validity_figures(model, x, a, a, x1)
    assert figs["augmented"].median < 1e-3
    with pytest.raises(ValueError, match="perturbation"):
        validity_figures(model, x, a, a, x1, perturbation="sideways")


def _constant_race(tmp_path: Path, **extra) -> object:
    """A race driven by a constant command (no torch): steering 0.25 rad at 8 m/s leaves the track."""
    from scenarios.engine import run_scenario

    over = {"controller": {"kind": "constant", "value": [0.25, 8.0]}, "race": {"laps": 2, **extra.pop("race", {})},
            "duration": 20.0, **extra}
    return run_scenario("vehicle_lap_uniform", out_dir=tmp_path, overrides=over)


def test_reset_rule_puts_the_car_back_on_the_start_line(tmp_path: Path) -> None:
    result = _constant_race(tmp_path)
    race = result.summary["race"]
    off = result.events_of("off_track")
    resets = result.events_of("lap_reset")
    assert len(off) == 2 and len(resets) == 1  # the second departure ends the race: nothing to reset for
    assert [lap["outcome"] for lap in race["laps"]] == ["departure", "departure"]
    assert race["laps_completed"] == 0 and race["laps_failed"] == 2 and not result.summary["success"]
    assert result.summary["error"] is None  # a departure never ends the run as an error
    # right after the reset the car is back at the start pose, at the start speed
    t_reset = resets[0].t
    k = int(round(t_reset / 0.01))
    assert abs(result.times[k] - t_reset) < 1e-9
    start_x, start_y = result.states[0, 3], result.states[0, 4]
    assert math.hypot(result.states[k, 3] - start_x, result.states[k, 4] - start_y) < 1e-6
    assert abs(result.states[k, 0] - result.states[0, 0]) < 1e-6
    assert math.hypot(result.states[k - 1, 3] - start_x, result.states[k - 1, 4] - start_y) > 5.0
    # the recording ends where the race ended (before the scenario's duration) and checks clean
    from scenarios.recording import mcap_tools

    report = mcap_tools.check(result.mcap)
    assert report.ok, report.problems
    assert report.metadata["run_end"]["steps"] == str(len(result.times)) and len(result.times) < 2000
    # the second lap started at the reset and ran on after it
    assert race["laps"][1]["t_start"] == pytest.approx(t_reset) and race["laps"][1]["t_end"] > t_reset + 1.0


def test_departure_ends_the_run_without_the_reset_rule(tmp_path: Path) -> None:
    result = _constant_race(tmp_path, race={"reset_on_departure": False})
    assert len(result.events_of("off_track")) == 1 and result.events_of("lap_reset") == []
    assert result.summary["race"]["laps_ended"] == 1 and result.times[-1] < 20.0 - 1.0


def test_fmu_error_is_a_failed_lap_not_the_end_of_the_race(tmp_path: Path) -> None:
    """The rollover error (here provoked with a tiny roll limit) goes through fmi*Reset like a departure."""
    result = _constant_race(tmp_path, plant={"parameters": {"roll_limit": 0.002}})
    race = result.summary["race"]
    assert result.summary["error"] is None
    assert [lap["outcome"] for lap in race["laps"]] == ["plant_error", "plant_error"]
    assert "fmi3DoStep" in race["laps"][0]["detail"] and "rolled over" in race["laps"][0]["detail"]  # the FMU's reason
    assert len(result.events_of("plant_error_reset")) == 2 and len(result.events_of("lap_reset")) == 1


def test_a_restarted_lap_is_a_new_draw_not_a_replay() -> None:
    """reset(reseed=False) (what the engine does for a lap restarted on the start line) keeps the
    SMPPI noise stream running; the default reset replays the episode exactly."""
    from toast_controller.smppi import SMPPIConfig
    from plant_models.registry import plant
    from toast_controller.unit import build_controller, ControllerConfig

    cfg = ControllerConfig(feedback="none", smppi=SMPPIConfig(**{**plant("vehicle").smppi, "num_samples": 64, "horizon": 10}), seed=5)
    unit = build_controller("vehicle", MODEL, cfg)
    x0 = np.array([11.0, 0.0, 0.0, 0.0, 0.0, math.pi])

    def first_command(**kw) -> np.ndarray:
        unit.reset(0.0, x0, **kw)
        return unit.step(0.0, x0)

    a = first_command()
    assert np.array_equal(first_command(), a)
    assert not np.array_equal(first_command(reseed=False), a)


def test_foxglove_scene_has_track_car_and_plan(laps: dict) -> None:
    """The /scene updates carry the track (edges + friction-coloured surface), the car and the MPC's
    plan; /tf moves the frame `vehicle`. (Protobuf payloads: the entity ids appear as strings.)"""
    from mcap.reader import make_reader

    with open(laps["toast"].mcap, "rb") as f:
        scene = [m.data for _, _, m in make_reader(f).iter_messages(topics=["/scene"])]
    with open(laps["toast"].mcap, "rb") as f:
        tf = [m.data for _, _, m in make_reader(f).iter_messages(topics=["/tf"])]
    full = [d for d in scene if b"track" in d]
    assert full and all(b"car" in d for d in full)  # the static entities, re-sent every 200 scene periods
    assert len(full) == -(-len(tf) // 200)  # scene period 0.1 s: one full update per 200 periods
    plans = [d for d in scene if b"mpc_plan" in d]
    assert len(plans) > 0.9 * len(tf)  # the plan changes every MPC period: sent at nearly every scene period
    plan_only = [d for d in plans if b"track" not in d]
    assert max(len(d) for d in full) > 50_000 > max(len(d) for d in plan_only)  # the track is big, the plan small
    assert tf and all(b"vehicle" in d and b"world" in d for d in tf[:10])
