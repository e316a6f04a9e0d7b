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
