"""The controller's light mode (toast_controller/export/playback.py), used by the vcan VM tests.

Protects: the playback law u = clip(u_ff[k] - K (x - x_ref[k])) with wrapped angles and the index
from the time; a playback recorded from a real in-process TOAST run carries that run's feed-forward
and reference step for step; bad playback files are rejected naming the problem; no torch import.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toast_controller.export.playback import (Playback, PlaybackController, PlaybackError, load_playback,
                                              save_playback)

REPO = Path(__file__).resolve().parents[1]


def _playback(**kw) -> Playback:
    base = dict(dt=0.01, t0=0.0, states=("theta", "theta_dot"), actions=("u",),
                u_ff=np.array([[0.5], [1.0], [-0.25]]), x_ref=np.array([[0.0, 0.0], [0.1, 0.0], [math.pi, 1.0]]),
                K=np.array([[2.0, 0.3]]), action_min=np.array([-2.0]), action_max=np.array([2.0]),
                angle_states=(0,), source="test")
    base.update(kw)
    return Playback(**base)


def test_playback_law_index_wrap_and_clip():
    c = PlaybackController(_playback())
    c.reset(0.0, np.zeros(2))
    assert c.step(0.0, np.zeros(2)).tolist() == [0.5]  # on the reference: the feed-forward
    # k = 1: error (0.2 - 0.1, 0.5) -> u = 1.0 - (2 * 0.1 + 0.3 * 0.5)
    assert c.step(0.0101, np.array([0.2, 0.5]))[0] == pytest.approx(1.0 - 0.35)
    # k = 2, theta = -pi + 0.05 is 0.05 past the reference pi once wrapped (not 2 pi - 0.05)
    assert c.step(0.02, np.array([-math.pi + 0.05, 1.0]))[0] == pytest.approx(-0.25 - 2.0 * 0.05)
    assert c.step(5.0, np.array([math.pi - 2.0, 1.0]))[0] == 2.0  # held last sample, clipped
    assert c.internals()["playback_index"] == 2.0


def test_bad_playback_files_are_rejected_naming_the_problem(tmp_path):
    good = save_playback(tmp_path / "p.json", _playback())
    assert load_playback(good, ("theta", "theta_dot"), ("u",)).u_ff.shape == (3, 1)
    with pytest.raises(PlaybackError, match="expected \\['x'"):
        load_playback(good, ("x", "x_dot", "theta", "theta_dot"))
    data = json.loads(good.read_text())
    for key, value, message in (("K", [[1.0]], "K must be 1 x 2"), ("dt", 0.0, "dt must be > 0"),
                                ("x_ref", [[0.0, 0.0]], "x_ref must be 3 x 2"), ("format", "other", "format")):
        bad = dict(data, **{key: value})
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(PlaybackError, match=message):
            load_playback(tmp_path / "bad.json")
    with pytest.raises(PlaybackError, match="not found"):
        load_playback(tmp_path / "missing.json")


def test_light_controller_imports_no_torch():
    """The light controller node and the plant node must start fast in the (emulated) vcan VM:
    neither imports torch, not even to check the scenario's TOAST controller table."""
    code = ("import sys; from toast_controller.export.playback import PlaybackController; "
            "from scenarios.node import Node, NodeOptions; "
            "Node(NodeOptions(role='plant', scenario='pendulum_swingup_random_wind', interface='virtual')); "
            "Node(NodeOptions(role='controller', scenario='pendulum_swingup_random_wind', interface='virtual', "
            "light='x.json')); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_record_light_keeps_the_runs_feedforward_and_reference(tmp_path):
    """record-light on a real in-process TOAST run: the playback's u_ff / x_ref are the recorded
    run's u0_star / reference at every step, and on those states it reproduces u_ff."""
    from mcap.reader import make_reader

    from scenarios.engine import run_scenario
    from scenarios.node import record_light

    scenario = tmp_path / "s.toml"
    model = REPO / "scenarios" / "library" / "models" / "pendulum_mlp.pt"
    scenario.write_text(f'name = "light"\ntask = "swing_up"\nduration = 0.5\nseed = 2\n[pass]\nfinal_window = 0.2\n[plant]\nmodel = "pendulum"\n'
                        f'[initial]\ntheta = 3.14159\n[controller]\nkind = "toast"\nmodel = "{model}"\n')
    pb = load_playback(record_light(scenario, tmp_path / "pb.json", gain=[2.0, 0.3]))
    assert pb.u_ff.shape == (50, 1) and pb.dt == pytest.approx(0.01)
    run = run_scenario(scenario, out_dir=tmp_path / "run", overrides={"can": {"interface": "virtual"}})
    with open(run.mcap, "rb") as f:
        recs = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/controller/internals"])]
    np.testing.assert_array_equal(pb.u_ff, [r["u0_star"] for r in recs])
    np.testing.assert_array_equal(pb.x_ref, [r["reference"] for r in recs])
    assert np.ptp(pb.u_ff) > 0  # SMPPI moved the feed-forward: not a constant recording
