"""End-to-end SIL runs (plant FMU via fmpy + virtual CAN + recorder) with the engine's own PD unit:
CAN-level checks on the recording, MCAP read-back and recovery, determinism, candump decoding,
CAN quantisation, fault events at the right simulated time, FMI error handling."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.records import Chunk, Message

from scenarios.recording import mcap_tools
from scenarios.can.checks import CanRecording, assert_cycle_times, assert_e2e_continuity, assert_no_timeouts
from scenarios.can.database import DEFAULT_DBC
from scenarios.engine import EngineError
from scenarios.errors import UsageError

PD = """
name = "pd_balance"
task = "swing_up"
duration = 3.0
seed = 7
[plant]
model = "pendulum"
[initial]
theta = 0.3
[controller]
kind = "pd"
kp = [20.0, 4.0]
[wind]
profile = "random"
std = 3.0
[recorder]
chunk_size = 16384
"""


@pytest.fixture
def pd_file(tmp_path):
    p = tmp_path / "pd_balance.toml"
    p.write_text(textwrap.dedent(PD))
    return p


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    from scenarios.engine import run_scenario

    d = tmp_path_factory.mktemp("clean")
    p = d / "pd_balance.toml"
    p.write_text(textwrap.dedent(PD))
    return run_scenario(p, out_dir=d / "out")


def test_clean_run_succeeds_and_summary_has_the_contract_fields(clean_run):
    s = clean_run.summary
    for key in ("scenario", "controller", "seed", "sim_time_s", "wall_time_s", "real_time_factor", "state_cost_mean",
                "derivative_action_mean", "tracking_error_rms", "success"):
        assert key in s
    for key in ("frames", "cycle_ms", "counter_errors", "crc_errors", "timeouts"):
        assert key in s["can"]
    assert set(s["can"]["cycle_ms"]) == {"PendulumState", "PendulumCmd"}
    for name, cycle in s["can"]["cycle_ms"].items():  # per message: mean and max (docs/contracts.md)
        assert cycle["mean"] <= cycle["max"], (name, cycle)
    assert s["success"] and s["sim_time_s"] == 3.0 and s["steps"] == 300
    assert s["can"]["frames"] == 600 and s["can"]["cycle_ms"]["PendulumState"]["mean"] == pytest.approx(10.0)
    on_disk = json.loads((clean_run.out_dir / "summary.json").read_text())
    assert on_disk["state_cost_mean"] == s["state_cost_mean"]
    assert (clean_run.out_dir / "plot.png").stat().st_size > 10000
    # derivative action from the applied actions, independently
    du = np.linalg.norm(np.diff(clean_run.actions, axis=0), axis=1).mean()
    assert s["derivative_action_mean"] == pytest.approx(du)


def test_can_level_checks_on_the_recording(clean_run):
    rec = CanRecording.load(clean_run.mcap)
    assert set(rec.times) == {0x80, 0x100}
    assert_cycle_times(rec, tolerance=0.01, max_factor=1.0)
    assert_e2e_continuity(rec)
    assert_no_timeouts(rec, until=3.0)
    s = clean_run.summary["can"]
    assert s["counter_errors"] == s["crc_errors"] == s["timeouts"] == 0


def test_can_checks_catch_a_gap(tmp_path, pd_file):
    from scenarios.engine import run_scenario

    r = run_scenario(pd_file, out_dir=tmp_path / "o", overrides={
        "faults": [{"kind": "drop", "message": "PendulumState", "start": 1.0, "end": 1.2}]})
    rec = CanRecording.load(r.mcap)
    with pytest.raises(AssertionError, match="PendulumState: no frame from t = 0.990 s to 1.200 s"):
        assert_no_timeouts(rec)
    with pytest.raises(AssertionError, match="PendulumState: counter"):
        assert_e2e_continuity(rec)
    with pytest.raises(AssertionError, match="PendulumState: mean cycle"):
        assert_cycle_times(rec)


def test_mcap_reads_back_with_crcs_and_counts_match_the_steps(clean_run):
    report = mcap_tools.check(clean_run.mcap)
    assert report.ok, report.problems
    steps = 300
    scene_every = 5
    assert report.counts == {
        "/can/frames": 2 * steps, "/can/decoded/PendulumState": steps, "/can/decoded/PendulumCmd": steps,
        "/plant/truth": steps, "/controller/internals": steps, "/tf": steps // scene_every,
        "/scene": -(-steps // (scene_every * 20)), "/events": 1,  # the run_start event
    }
    assert set(report.attachments) == {"toast.dbc", "pd_balance.toml"}
    assert report.metadata["run"]["seed"] == "7" and report.metadata["run"]["steps"] == "300"
    with open(clean_run.mcap, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        assert schemas["foxglove.SceneUpdate"] == "protobuf"
        assert schemas["foxglove.FrameTransform"] == "protobuf" and schemas["toast.CanFrame"] == "jsonschema"
        first = next(reader.iter_messages(topics=["/plant/truth"]))
        assert first[2].log_time == 0 and set(json.loads(first[2].data)) >= {"theta", "theta_dot", "u", "wind_speed"}
    dbc = [a for a in make_reader(open(clean_run.mcap, "rb")).iter_attachments() if a.name == "toast.dbc"][0]
    assert dbc.data == DEFAULT_DBC.read_bytes()


def test_cut_recording_is_recovered_with_every_complete_chunk(clean_run, tmp_path):
    data = clean_run.mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert not mcap_tools.check(cut).ok
    # messages in chunks that lie entirely before the cut, counted from the intact file
    expected = 0
    with open(clean_run.mcap, "rb") as f:
        reader = make_reader(f)
        for ci in reader.get_summary().chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length <= len(data) // 2:
                f.seek(ci.chunk_start_offset)
                chunk = next(r for r in StreamReader(f, skip_magic=True, emit_chunks=True).records)
                assert isinstance(chunk, Chunk)
                expected += sum(isinstance(r, Message) for r in breakup_chunk(chunk))
    assert expected > 0
    out = tmp_path / "recovered.mcap"
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcap", "recover", str(cut), "-o", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = mcap_tools.check(out)
    assert report.ok, report.problems  # whole steps only: the per-step topics agree with `recovery` steps
    # every complete chunk's messages, less those of a step the cut ended inside (recover leaves them out)
    left_out = int(report.metadata["recovery"]["left_out_messages"])
    assert 0 <= left_out <= 2 and report.has_summary and sum(report.counts.values()) == expected - left_out
    with open(out, "rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == expected - left_out
    assert "toast.dbc" in report.attachments


def test_toast_mcap_check_cli(clean_run, tmp_path):
    ok = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcap", "check", str(clean_run.mcap)],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and "OK" in ok.stdout
    bad = tmp_path / "bad.mcap"
    raw = bytearray(clean_run.mcap.read_bytes())
    raw[len(raw) // 3] ^= 0xFF  # flip a byte inside a chunk: its CRC fails
    bad.write_bytes(bytes(raw))
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcap", "check", str(bad)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "problem" in proc.stdout


def test_same_seed_gives_byte_identical_logs(tmp_path, pd_file, clean_run):
    from scenarios.engine import run_scenario

    again = run_scenario(clean_run.summary["scenario_file"], out_dir=tmp_path / "again")
    assert again.mcap.read_bytes() == clean_run.mcap.read_bytes()
    assert again.can_log.read_bytes() == clean_run.can_log.read_bytes()
    other = run_scenario(clean_run.summary["scenario_file"], seed=8, out_dir=tmp_path / "other")
    assert other.mcap.read_bytes() != clean_run.mcap.read_bytes()


def test_cantools_decodes_the_candump_log(clean_run):
    with open(clean_run.can_log) as f:
        proc = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DEFAULT_DBC)], stdin=f,
                              capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert sum("PendulumState(" in l for l in lines) == 300 and sum("PendulumCmd(" in l for l in lines) == 300
    assert "theta_dot:" in proc.stdout and "Unknown" not in proc.stdout


def test_can_quantisation_does_not_degrade_control(tmp_path, pd_file, clean_run):
    from scenarios.engine import run_scenario

    direct = run_scenario(pd_file, out_dir=tmp_path / "direct", overrides={"can": {"coupling": "direct"}})
    assert direct.summary["can"]["frames"] == 0
    d_theta = np.abs(direct.states[:, 0] - clean_run.states[:, 0]).max()
    assert d_theta < 2e-3, d_theta  # theta resolution 1e-4 rad, torque 1e-3 N m
    cost_can, cost_direct = clean_run.summary["state_cost_mean"], direct.summary["state_cost_mean"]
    assert abs(cost_can - cost_direct) <= 0.01 * cost_direct
    assert direct.success == clean_run.success


FAULTS = [
    {"kind": "drop", "message": "PendulumState", "start": 0.5, "end": 0.8},
    {"kind": "corrupt_crc", "message": "PendulumCmd", "start": 1.2, "end": 1.21},
    {"kind": "freeze_counter", "message": "PendulumState", "start": 1.5, "end": 1.52},
    {"kind": "delay", "message": "PendulumCmd", "start": 2.0, "end": 2.1, "delay": 0.03},
    {"kind": "silence", "sender": "controller", "start": 2.3, "end": 2.6},
    {"kind": "override", "message": "PendulumCmd", "signal": "u", "value": 15.0, "start": 2.8, "end": 2.81},
]


def test_each_injected_fault_shows_its_event_at_the_right_time(tmp_path, pd_file):
    from scenarios.engine import run_scenario

    r = run_scenario(pd_file, out_dir=tmp_path / "faults", overrides={"faults": FAULTS})

    def times(kind, node, message=None):
        return [round(e.t, 6) for e in r.events_of(kind, node, message)]

    # drop PendulumState [0.5, 0.8): controller overdue at 0.51, times out after 10 cycles, recovers
    # after the re-synchronising frame at 0.8 and recovery_frames (3) OK frames
    assert times("deadline_miss", "controller", "PendulumState")[0] == 0.51
    assert times("timeout", "controller", "PendulumState") == [0.59]
    assert times("recovered", "controller", "PendulumState")[0] == 0.83
    assert times("hold", "controller")[0] == 0.5 and times("safe_action", "controller")[0] == 0.59
    # corrupted command CRC at 1.2
    assert times("crc_error", "plant", "PendulumCmd") == [1.2]
    # frozen counter at 1.5, 1.51
    assert times("counter_repeat", "controller", "PendulumState") == [1.5, 1.51]
    # delayed commands from 2.0: overdue at 2.01
    assert 2.01 in times("deadline_miss", "plant", "PendulumCmd")
    # silenced controller from 2.3: plant times out at 2.29 + 0.1 and goes safe
    assert times("timeout", "plant", "PendulumCmd") == [2.39]
    assert 2.39 in times("safe_action", "plant")
    # value outside the DBC range at 2.8
    assert times("out_of_range", "plant", "PendulumCmd") == [2.8]
    assert r.summary["error"] is None and r.summary["steps"] == 300
    # reactions: the controller held its last command, then commanded the safe action (0) until recovery
    k = lambda t: int(round(t / 0.01))
    assert np.all(r.actions[k(0.5):k(0.59), 0] == r.actions[k(0.49), 0])
    assert np.all(r.actions[k(0.6):k(0.83), 0] == 0.0)
    assert r.actions[k(0.83), 0] != 0.0
    assert times("normal", "controller")[0] == 0.83
    report = mcap_tools.check(r.mcap)
    assert report.ok and report.counts["/events"] == len(r.events) + 1  # + the recorder's run_start
    with open(r.mcap, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert {s.name: s.encoding for s in reader.get_summary().schemas.values()}["foxglove.Log"] == "protobuf"
        logs = [m for _, _, m in reader.iter_messages(topics=["/events"])]
    assert logs[0].log_time == 0 and b"run_start" in logs[0].data
    assert logs[1].log_time == round(r.events[0].t * 1e9)
    s = r.summary["can"]
    assert s["crc_errors"] >= 1 and s["timeouts"] == 2 and s["counter_errors"] >= 2 and s["out_of_range"] == 1


def test_counter_frozen_longer_than_the_timeout_keeps_the_receiver_safe(tmp_path, pd_file):
    """Issue 13: a frozen counter lasting several timeouts must not be accepted again after each
    timeout (it toggled safe / normal while the sender was stuck); recovery needs fresh frames."""
    from scenarios.engine import run_scenario

    r = run_scenario(pd_file, out_dir=tmp_path / "freeze", overrides={
        "faults": [{"kind": "freeze_counter", "message": "PendulumState", "start": 0.5, "end": 1.5}]})

    def times(kind, node, message=None):
        return [round(e.t, 6) for e in r.events_of(kind, node, message)]

    assert times("timeout", "controller", "PendulumState") == [0.59]
    assert times("recovered", "controller", "PendulumState") == [1.52]  # 1.5, 1.51, 1.52: three new counters
    assert times("hold", "controller") == [0.5] and times("safe_action", "controller") == [0.59]
    assert times("normal", "controller") == [1.52]
    k = lambda t: int(round(t / 0.01))
    assert np.all(r.actions[k(0.6):k(1.52), 0] == 0.0) and r.actions[k(1.52), 0] != 0.0
    assert r.summary["fallback_steps"]["controller"] == {"hold": 9, "safe": 93}
    assert r.summary["can"]["timeouts"] == 1


def test_fallback_steps_are_counted_per_node(tmp_path, pd_file):
    """Issue 13: the plant in safe mode while fallback_steps said 0 (only the controller's mode was counted)."""
    from scenarios.engine import run_scenario

    r = run_scenario(pd_file, out_dir=tmp_path / "silence", overrides={
        "faults": [{"kind": "silence", "sender": "controller", "start": 0.5, "end": 1.0}]})
    # plant: holds 0.50..0.58, safe from the timeout at 0.59 until the third OK command frame at 1.03
    assert [round(e.t, 6) for e in r.events_of("normal", "plant")] == [1.03]
    assert r.summary["fallback_steps"] == {"plant": {"hold": 9, "safe": 44}, "controller": {"hold": 0, "safe": 0}}
    k = lambda t: int(round(t / 0.01))
    assert np.all(r.actions[k(0.59):k(1.03), 0] == 0.0)


def test_fault_matrix_reads_the_events_back_from_the_recording(tmp_path):
    """tools.fault_matrix (the table in docs/engine.md) measures from run.mcap's /events."""
    from tools import fault_matrix

    row = fault_matrix.run_case("freeze_counter", "plant", tmp_path / "m")
    assert row["receiver"] == "controller" and row["detection"]["kind"] == "counter_repeat"
    assert row["detection"]["after_start_ms"] == 0 and row["timeouts"] == 1 and row["normals_during"] == 0
    assert row["hold_after_start_ms"] == 0 and row["safe_after_start_ms"] == 90
    assert row["recovered_after_end_ms"] == 20 and row["normal_after_end_ms"] == 20
    assert row["recovered_detail"] == "3 consecutive valid frame(s) after a timeout"
    events = fault_matrix.recorded_events(tmp_path / "m" / "run.mcap")
    summary = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert len(events) == sum(summary["events"].values())
    assert {e["kind"] for e in events} == set(summary["events"])


def test_fmi_error_names_unit_variable_and_time_and_closes_the_recording(tmp_path, pd_file, capfd):
    """An FMU that refuses a call: the run records the error, closes the recording and writes the
    summary. (The scenario file refuses m = -1 at load from the FMU's declared bounds, so the
    scenario is edited after loading to reach the FMU's own check.)"""
    import dataclasses

    from scenarios import scenario_file
    from scenarios.engine import Engine, run_scenario

    with pytest.raises(UsageError, match=r"plant\.parameters\.m: must be > 0, got -1"):
        run_scenario(pd_file, out_dir=tmp_path / "refused", overrides={"plant": {"parameters": {"m": -1.0}}})
    assert not (tmp_path / "refused").exists()
    sc = scenario_file.load(pd_file)
    sc = dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, parameters={"m": -1.0}))
    with pytest.raises(EngineError, match=r"plant: set parameter m = -1.0 at t = 0.000 s"):
        Engine(sc, out_dir=tmp_path / "err").run()
    log = capfd.readouterr().out
    assert "variable 'm' (valueReference 7): value -1 must be positive" in log, log
    assert "Terminate" not in log, log  # a unit that never initialised is freed, not terminated
    summary = json.loads((tmp_path / "err" / "summary.json").read_text())
    assert summary["success"] is False and "parameter m" in summary["error"]
    report = mcap_tools.check(tmp_path / "err" / "run.mcap")
    assert report.has_summary and report.counts["/events"] == 2  # run_start, the FMI error


def test_non_finite_plant_output_stops_the_run_at_its_time(tmp_path, pd_file):
    from scenarios.engine import run_scenario

    with pytest.raises(EngineError, match=r"plant: .* at t = "):
        # a pole of 1e-300 kg in a 100 m/s wind (the loader's limit; a wind of 1e200 m/s is refused at load now)
        run_scenario(pd_file, out_dir=tmp_path / "nan", overrides={"wind": {"profile": "constant", "mean": 100.0},
                                                                   "plant": {"parameters": {"m": 1e-300}}})
    summary = json.loads((tmp_path / "nan" / "summary.json").read_text())
    assert summary["success"] is False and summary["error"]
    assert mcap_tools.check(tmp_path / "nan" / "run.mcap").has_summary


def test_fmi2_build_runs_the_same_loop(tmp_path, pd_file, clean_run):
    from scenarios.engine import run_scenario

    r2 = run_scenario(pd_file, out_dir=tmp_path / "fmi2", overrides={"plant": {"model": "pendulum", "fmi_version": 2}})
    assert r2.success
    assert np.abs(r2.states - clean_run.states).max() < 1e-9  # same C model behind both interfaces


def test_run_fixture_of_the_pytest_plugin(run, pd_file):
    r = run(pd_file, controller="pd", duration=1.0, seed=3)
    assert r.success and r.summary["seed"] == 3 and r.summary["sim_time_s"] == 1.0
    assert r.mcap.is_file() and r.can_log.is_file() and (r.out_dir / "summary.json").is_file()


def test_toast_run_cli_writes_the_four_files_with_progress(tmp_path, pd_file):
    out = tmp_path / "cli"
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", str(pd_file), "--out", str(out), "--seed", "2",
                           "--duration", "1.0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert {p.name for p in out.iterdir()} >= {"run.mcap", "can.log", "summary.json", "plot.png"}
    assert "sim s" in proc.stderr  # the progress bar
    s = json.loads((out / "summary.json").read_text())
    assert s["seed"] == 2 and s["success"] is True


def test_a_killed_run_leaves_flushed_chunks_that_recover(tmp_path, pd_file):
    """Crash safety: chunks reach the disk during the run, so SIGKILL loses only the last one."""
    import os
    import signal
    import time

    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "run", str(pd_file), "--out", str(out), "--quiet",
                             "--duration", "600"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    mcap_path = out / "run.mcap"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and (not mcap_path.exists() or mcap_path.stat().st_size < 25000):
            time.sleep(0.05)
        time.sleep(2.0)  # a few more flush periods
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert mcap_path.stat().st_size >= 25000, "the run wrote no chunks while running"
    assert not mcap_tools.check(mcap_path).ok  # unfinished: no summary
    report = mcap_tools.recover(mcap_path, tmp_path / "recovered.mcap")
    assert report.has_summary and report.counts["/plant/truth"] >= 100  # at least a flush period of steps
    with open(tmp_path / "recovered.mcap", "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f, validate_crcs=True).iter_messages(topics=["/plant/truth"])]
    assert times == [k * 10_000_000 for k in range(len(times))]  # contiguous from t = 0
