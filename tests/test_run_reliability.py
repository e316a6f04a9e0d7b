"""The run's reliability under hostile conditions (issue 25, the runtime part): overlapping faults
act as each alone promises (a silence also silences the frames a delay holds back); a run that
SIGINT / SIGTERM stops ends cleanly (a finished recording whose metadata agrees with its
messages, an `interrupted` event, summary.json saying so, exit 130 / 143); a run SIGKILLed at any
moment recovers into a file that passes `toast mcap check`; a run that never started stepping
leaves the previous run's outputs in --out."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from scenarios.can import database as can_database
from scenarios.can.checks import CanRecording
from scenarios.recording import mcap_tools
from scenarios.recording.recorder import CAN_LOG_ORIGIN

PD = """
name = "pd_reliability"
task = "swing_up"
duration = 2.5
seed = 7
[plant]
model = "pendulum"
[initial]
theta = 0.3
[controller]
kind = "pd"
kp = [20.0, 4.0]
[recorder]
chunk_size = 8192
"""


@pytest.fixture
def pd_file(tmp_path: Path) -> Path:
    p = tmp_path / "pd_reliability.toml"
    p.write_text(textwrap.dedent(PD))
    return p


# -- overlapping faults ------------------------------------------------------------------------------
def test_silence_also_stops_the_frames_a_delay_holds_back(tmp_path, pd_file):
    """delay [1.0, 1.5) 300 ms, then the plant silenced over [1.2, 2.0): before the fix 20
    PendulumState frames queued by the delay went out inside the silence and the controller
    returned to normal at 1.33 s from a "silent" plant."""
    from scenarios.engine import run_scenario

    r = run_scenario(pd_file, out_dir=tmp_path / "out", overrides={"faults": [
        {"kind": "delay", "message": "PendulumState", "start": 1.0, "end": 1.5, "delay": 0.3},
        {"kind": "silence", "sender": "plant", "start": 1.2, "end": 2.0}]})
    state_id = can_database.load().message("PendulumState").frame_id
    logged = [m.timestamp - CAN_LOG_ORIGIN for m in can.CanutilsLogReader(str(r.can_log))
              if m.arbitration_id == state_id]
    recorded = CanRecording.load(r.mcap).times[state_id]
    assert len(logged) == len(recorded) > 100
    inside = [t for t in logged + recorded if 1.2 - 1e-9 <= t < 2.0 - 1e-9]
    assert inside == [], f"{len(inside)} PendulumState frames inside the silence: {inside[:5]}"
    normals = [e.t for e in r.events_of("normal", node="controller")]
    assert not [t for t in normals if 1.2 <= t < 2.0], normals
    assert any(t >= 2.0 for t in normals)  # and it recovers once the plant talks again


# -- a run killed at any moment: recover gives a file that passes check ------------------------------
REPO = Path(__file__).resolve().parents[1]


def _start_run(pd_file: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "scenarios.cli", "run", str(pd_file), "--out", str(out), "--quiet",
                             "--duration", "600", *extra], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(paths, proc: subprocess.Popen, timeout: float = 120.0) -> Path:
    """The first of the paths (a callable giving candidates) to exist while the run is alive."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = [p for p in paths() if p.exists()]
        if found:
            return found[0]
        assert proc.poll() is None, f"the run ended early: {proc.stderr.read() if proc.stderr else ''}"
        time.sleep(0.002)
    raise AssertionError("the run wrote no recording")


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:  # between the staging folder and the output folder
        return 0


def _kill_recover_check(pd_file: Path, tmp_path: Path, i: int, delay: float, before_start: bool,
                        after_chunk: bool = False) -> dict:
    out = tmp_path / "out"  # one folder for all: each run also clears the staging folder a killed one left
    (out / "run.mcap").unlink(missing_ok=True)  # the previous point's file is not this run's
    proc = _start_run(pd_file, out)
    try:
        if before_start:  # the recording exists in the staging folder, the loop has not started
            target = _wait_for(lambda: list(out.glob(".run-staging-*/run.mcap")), proc)
        else:
            target = _wait_for(lambda: [out / "run.mcap"], proc)
            if after_chunk:  # the random points come after the first chunk, however loaded the machine:
                # the header and schemas are about 7 kB, written at once, and a chunk (1 s) about 17 kB
                size = _size(target)
                _wait_for(lambda: [target] if _size(target) > size + 12_000 else [], proc)
        time.sleep(delay)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    if not target.exists():  # killed while the staged recording was being moved into the folder
        target = out / "run.mcap"
    recovered = tmp_path / f"recovered_{i}.mcap"
    if target.stat().st_size < len(mcap_tools.MAGIC):  # killed as the file was made: not MCAP yet
        with pytest.raises(mcap_tools.NotMcapError):
            mcap_tools.recover(target, recovered)
        assert not recovered.exists()  # recover writes nothing for it (exit 2)
        return {"delay": delay, "before_start": before_start, "steps": 0, "chunks": 0}
    report = mcap_tools.recover(target, recovered)
    again = mcap_tools.check(recovered)  # what `toast mcap check` reports on it
    assert report.ok and again.ok, (i, delay, before_start, again.problems)
    # a file killed before its `run` metadata (in the recorder's set-up) states no steps: it has none
    recovery = again.metadata["recovery"]
    steps = int(recovery["steps"] if "run" in again.metadata else recovery.get("steps", 0))
    assert again.counts.get("/plant/truth", 0) == again.counts.get("/controller/internals", 0) == steps
    with open(recovered, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f, validate_crcs=True).iter_messages(topics=["/plant/truth"])]
    assert times == [k * 10_000_000 for k in range(steps)]  # whole steps, contiguous from t = 0
    return {"delay": delay, "before_start": before_start, "steps": steps, "chunks": again.chunks}


def _kill_points(seed: int, n: int) -> list[tuple[float, bool, bool]]:
    """Seeded kill points (delay, before_start, after_chunk): one in the set-up (before the loop),
    one at the loop's start (before the first chunk: the case that wrote zero-length summary-offset
    groups), the rest at random times after the first chunk was written."""
    rng = random.Random(seed)
    return [(0.0, True, False), (0.0, False, False)] + [(round(rng.uniform(0.0, 1.5), 3), False, True)
                                                        for _ in range(n - 2)]


def test_a_run_killed_at_any_moment_recovers_into_a_file_that_passes_check(tmp_path, pd_file):
    results = [_kill_recover_check(pd_file, tmp_path, i, d, b, c) for i, (d, b, c) in enumerate(_kill_points(25, 4))]
    assert results[1]["chunks"] == 0 or results[1]["steps"] < 200  # the loop had barely started
    assert all(r["chunks"] >= 1 and r["steps"] > 0 for r in results[2:])  # the others after whole chunks
    # the CLI on one of them: recover, then check, both exit 0
    out = tmp_path / "cli.mcap"
    rec = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcap", "recover", str(tmp_path / "recovered_1.mcap"),
                          "-o", str(out)], cwd=REPO, capture_output=True, text=True, timeout=120)
    chk = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcap", "check", str(out)], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert rec.returncode == 0 and chk.returncode == 0 and " OK " in chk.stdout, rec.stdout + chk.stdout


@pytest.mark.slow
def test_a_run_killed_at_many_moments_recovers_into_files_that_pass_check(tmp_path, pd_file):
    for i, (d, b, c) in enumerate(_kill_points(2025, 20)):
        _kill_recover_check(pd_file, tmp_path, i, d, b, c)


def test_a_recording_cut_before_its_first_chunk_recovers_into_a_file_that_passes_check(tmp_path):
    """What a run killed before its first chunk leaves: the header, the attachments and the `run`
    metadata. Its recovered copy has no chunk index, and the mcap writer states an empty
    summary-offset group for it: `check` called that a disagreement ("the summary offsets disagree
    with the summary's record groups") and counted 0 messages against the planned steps."""
    from mcap.writer import CompressionType, Writer

    full = tmp_path / "full.mcap"
    with open(full, "wb") as f:
        w = Writer(f, chunk_size=8192, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        w.add_attachment(0, 0, "pd.toml", "application/toml", b"name = 'x'\n")
        w.add_metadata("run", {"scenario": "x", "steps": "250"})
        sid = w.register_schema("toast.PlantTruth", "jsonschema", b"{}")
        cid = w.register_channel("/plant/truth", "json", sid)
        head = f.tell()
        w.add_message(cid, 0, b"{}", 0)
        w.finish()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:head])
    report = mcap_tools.recover(cut, tmp_path / "recovered.mcap")
    assert report.ok and report.chunks == 0 and report.counts == {}, report.problems
    assert report.metadata["recovery"]["steps"] == "0" and report.attachments == ["pd.toml"]
    assert mcap_tools.check(tmp_path / "recovered.mcap").ok


# -- SIGINT / SIGTERM: the run ends cleanly ---------------------------------------------------------
@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_run_ends_cleanly(tmp_path, pd_file, sig, status):
    """Before: SIGINT raised KeyboardInterrupt inside a step (a recording one step longer than its
    run_end: `mcap check` PROBLEMS; no summary.json, no event), SIGTERM ended the process with an
    unfinished recording."""
    out = tmp_path / "out"
    proc = _start_run(pd_file, out)
    try:
        _wait_for(lambda: [out / "run.mcap"], proc)
        time.sleep(0.8)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == status, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"toast run: interrupted by {sig.name} at t = ") and f"(recording and summary in {out})" in err
    report = mcap_tools.check(out / "run.mcap")
    assert report.ok, report.problems  # finished, and its run_end steps = the per-step messages
    steps = int(report.metadata["run_end"]["steps"])
    assert 0 < steps < 60000 and report.counts["/plant/truth"] == report.counts["/controller/internals"] == steps
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] == {"signal": sig.name, "t": pytest.approx(steps * 0.01), "steps": steps,
                                      "steps_planned": 60000}
    assert summary["success"] is False and summary["events"].get("interrupted") == 1
    from tools.fault_matrix import recorded_events

    last = recorded_events(out / "run.mcap")[-1]
    assert last["kind"] == "interrupted" and last["node"] == "engine"
    assert last["t"] == pytest.approx(steps * 0.01) and last["detail"] == f"{sig.name} after {steps} of 60000 steps"
    assert (out / "plot.png").is_file() and (out / "can.log").stat().st_size > 0


LONG_C_CALL = """
import hashlib, sys
from scenarios.stop_signals import StopSignals
with StopSignals("{signal} again: stopped at once") as stop:
    print("ready", flush=True)
    hashlib.pbkdf2_hmac("sha256", b"x", b"salt", int(sys.argv[1]))  # C, the GIL released, no signal checks
    print("returned", stop.signum, flush=True)
"""


@pytest.mark.parametrize("signals", [1, 2])
def test_a_second_signal_stops_the_process_inside_a_long_c_call(tmp_path, signals):
    """Python runs signal handlers only between bytecodes, so inside a C call (a plant FMU's
    doStep, the native controller) a signal waited for the call's end: with two SIGINTs a step of
    minutes could not be stopped. The first signal still waits for the step (the run then stops
    cleanly); the second ends the process at once, exit 130."""
    script = tmp_path / "long_c_call.py"
    script.write_text(LONG_C_CALL)
    iterations = 3_000_000 if signals == 1 else 300_000_000  # about 2 s; minutes
    proc = subprocess.Popen([sys.executable, str(script), str(iterations)], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        for _ in range(signals):
            time.sleep(0.3)
            proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
        took = time.monotonic() - t0
    finally:
        proc.kill()
        proc.wait(timeout=30)
    if signals == 1:  # noted, the call finished, the code after it runs
        assert proc.returncode == 0 and out == f"returned {int(signal.SIGINT)}\n" and err == "", (out, err)
    else:
        assert proc.returncode == 130 and err == "SIGINT again: stopped at once\n" and out == "", (out, err)
        assert took < 10.0, f"the second SIGINT took {took:.1f} s to act"


# -- a run that never started stepping keeps the previous run's outputs; one line on stderr ---------
def test_a_failed_bus_open_keeps_the_previous_runs_outputs(tmp_path, pd_file, capsys):
    """Before: the earlier run's four files were deleted when the lock was taken, and a run whose
    bus could not be opened left a one-message run.mcap and an empty can.log in their place."""
    from scenarios.cli import main
    from scenarios.engine import run_scenario

    out = tmp_path / "out"
    run_scenario(pd_file, out_dir=out, overrides={"duration": 0.5, "pass": {"final_window": 0.2}})
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == {"run.mcap", "can.log", "summary.json", "plot.png"}
    capsys.readouterr()
    assert main(["run", str(pd_file), "--out", str(out), "--quiet", "--interface", "kvaser"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot open CAN bus kvaser:" in err, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing staged is left either


@pytest.mark.parametrize("interface", ["pcan", "kvaser", "udp_multicast"])
def test_a_can_interface_that_cannot_open_is_one_stderr_line(tmp_path, pd_file, interface):
    """python-can logs warnings when an interface module is imported ("Kvaser canlib is
    unavailable.", "uptime library not available ...") and when a half-made bus is collected
    ("UdpMulticastBus was not properly shut down"): each was a second stderr line."""
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", str(pd_file), "--out", str(tmp_path / "o"),
                           "--quiet", "--interface", interface], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and f"cannot open CAN bus {interface}:" in proc.stderr, proc.stderr


def test_matplotlib_warnings_are_one_stderr_line(tmp_path, pd_file):
    """An unwritable matplotlib config folder made it log two warnings (two more lines after the
    run's output); now one line says what matplotlib warned about."""
    env = {**os.environ, "MPLCONFIGDIR": "/proc/no-such-folder"}
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", str(pd_file), "--out", str(tmp_path / "o"),
                           "--quiet", "--duration", "0.5", "--set", "pass.final_window=0.2"], cwd=REPO,
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode in (0, 1) and (tmp_path / "o" / "plot.png").stat().st_size > 0, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("plot.png: matplotlib warned: "), proc.stderr
