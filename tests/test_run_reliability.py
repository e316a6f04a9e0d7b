"""The run's reliability under hostile conditions (issue 25, the runtime part): overlapping faults
act as each alone promises (a silence also silences the frames a delay holds back); a run that
SIGINT / SIGTERM stops ends cleanly (a finished recording whose metadata agrees with its
messages, an `interrupted` event, summary.json saying so, exit 130 / 143); a run SIGKILLed at any
moment recovers into a file that passes `toast mcap check`; a run that never started stepping
leaves the previous run's outputs in --out."""
from __future__ import annotations

import json
import textwrap
from pathlib import Path

import can
import pytest

from scenarios.can import database as can_database
from scenarios.can.checks import CanRecording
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
