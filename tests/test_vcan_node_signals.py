"""Node mode's clean shutdown (scenarios/node.py), on the in-process virtual bus (no vcan needed).

Protects: `toast node ...` stops on SIGINT or SIGTERM after the step in progress, exits 0, and
leaves a finished MCAP recording (summary present, CRCs valid), a can.log and summary.json saying
which signal stopped it; the controller, alone on the bus, detects the missing sensor frames.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from toast_controller.export.playback import Playback, save_playback

REPO = Path(__file__).resolve().parents[1]


def _scenario(tmp_path: Path) -> Path:
    path = tmp_path / "s.toml"
    path.write_text('name = "node_signals"\ntask = "swing_up"\nduration = 2.0\n[plant]\nmodel = "pendulum"\n'
                    '[initial]\ntheta = 3.0\n[controller]\nkind = "pd"\nkp = [10.0, 2.0]\n')
    return path


def _start(args: list[str], log: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "node", *args], cwd=REPO,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 120
    while "running on" not in log.read_text():
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, log.read_text()
        time.sleep(0.05)
    return proc


@pytest.mark.parametrize("role,sig", [("plant", signal.SIGINT), ("controller", signal.SIGTERM)])
def test_node_stops_cleanly_on_signal(tmp_path, role, sig):
    from mcap.reader import make_reader

    import plant_models

    plant_models.ensure_fmu("Pendulum")
    extra = []
    if role == "controller":
        pb = Playback(dt=0.01, t0=0.0, states=("theta", "theta_dot"), actions=("u",), u_ff=np.zeros((10, 1)),
                      x_ref=np.zeros((10, 2)), K=np.array([[2.0, 0.3]]), action_min=np.array([-2.0]),
                      action_max=np.array([2.0]), angle_states=(0,))
        extra = ["--light", str(save_playback(tmp_path / "pb.json", pb))]
    out = tmp_path / role
    proc = _start([role, "--scenario", str(_scenario(tmp_path)), "--interface", "virtual", "--channel", "signals",
                   "--duration", "0", "--out", str(out), *extra], tmp_path / "log.txt")
    time.sleep(0.5)
    proc.send_signal(sig)
    assert proc.wait(timeout=60) == 0, (tmp_path / "log.txt").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by"] == sig.name and summary["error"] is None
    assert summary["cycles"] >= 5 and summary["steps"] >= summary["cycles"]  # steps count skipped periods too
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary() is not None
        n_frames = sum(1 for _ in reader.iter_messages(topics=["/can/frames"]))
    assert n_frames == summary["frames_sent"] == summary["cycles"]  # one frame per executed step, alone on the bus
    assert len((out / "can.log").read_text().splitlines()) == n_frames
    if role == "controller":  # alone on the bus: no sensor frames, so timeout and safe action
        assert summary["events"].get("timeout") == 1 and summary["events"].get("safe_action") == 1


@pytest.mark.skipif(Path("/sys/class/net/vcan0").exists(), reason="this host has vcan0")
def test_node_without_kernel_can_is_a_usage_error(tmp_path):
    out = subprocess.run([sys.executable, "-m", "scenarios.cli", "node", "plant", "--scenario", str(_scenario(tmp_path)),
                          "--interface", "socketcan", "--channel", "vcan0", "--out", str(tmp_path / "out")],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert "socketcan:vcan0" in out.stderr and "tools/vcan_vm.py" in out.stderr
    assert not (tmp_path / "out").exists()  # nothing half-written
