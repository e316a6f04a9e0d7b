"""can.log on a kernel SocketCAN bus (vcan0): can-utils' canplayer replays the engine's can.log
frame for frame, and a node's can.log marks its own frames T and the frames it received R (on
socketcan a frame from another local socket arrives flagged local, which python-can reads as
is_rx False). Needs a vcan0 interface (run through tools/vcan_vm.py on machines without one)."""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import textwrap
import threading
import time

import can
import pytest

pytestmark = pytest.mark.vcan

PD = """
name = "pd_can_log"
task = "swing_up"
duration = 1.0
seed = 7
[plant]
model = "pendulum"
[initial]
theta = 0.3
[controller]
kind = "pd"
kp = [20.0, 4.0]
"""


def _have_vcan0() -> bool:
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.bind(("vcan0",))
        s.close()
        return True
    except (OSError, AttributeError):
        return False


needs_vcan0 = pytest.mark.skipif(not _have_vcan0(), reason="no kernel vcan0 interface (see tools/vcan_vm.py)")


@needs_vcan0
@pytest.mark.skipif(shutil.which("canplayer") is None, reason="can-utils not installed (tools/install.sh)")
def test_canplayer_replays_the_engine_can_log_onto_vcan0(tmp_path):
    from scenarios.engine import run_scenario

    p = tmp_path / "pd.toml"
    p.write_text(textwrap.dedent(PD))
    r = run_scenario(p, out_dir=tmp_path / "out")
    logged = list(can.CanutilsLogReader(str(r.can_log)))
    assert len(logged) == 200
    bus = can.Bus(interface="socketcan", channel="vcan0")
    try:
        subprocess.run(["canplayer", "-I", str(r.can_log)], check=True, timeout=60)  # in real time: 1 s
        got = []
        msg = bus.recv(1.0)
        while msg is not None:
            got.append(msg)
            msg = bus.recv(0.2)
    finally:
        bus.shutdown()
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m in logged]
    span = got[-1].timestamp - got[0].timestamp
    assert 0.9 < span < 1.5, span  # canplayer kept the recorded spacing (0.99 s)


@needs_vcan0
def test_node_can_log_directions_on_socketcan(tmp_path):
    import plant_models
    from scenarios.can import database as can_database
    from scenarios.node import Node, NodeOptions

    plant_models.ensure_fmu("Pendulum")
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "node_dir"\ntask = "swing_up"\nduration = 1.5\n[plant]\nmodel = "pendulum"\n'
                        '[controller]\nkind = "pd"\nkp = [10.0, 2.0]\n')
    db = can_database.load()
    state, cmd = db.by_name["PendulumState"], db.by_name["PendulumCmd"]
    stop = threading.Event()

    def peer() -> None:  # another socket on this host: its frames reach the node flagged local
        bus = can.Bus(interface="socketcan", channel="vcan0")
        try:
            k = 0
            while not stop.is_set():
                bus.send(can.Message(arbitration_id=state.frame_id, data=bytes([0, k % 15, 0, 0, 0, 0, 0, 0]),
                                     is_extended_id=False))
                k += 1
                time.sleep(0.01)
        finally:
            bus.shutdown()

    thread = threading.Thread(target=peer, daemon=True)
    thread.start()
    try:
        Node(NodeOptions(role="controller", scenario=str(scenario), interface="socketcan", channel="vcan0",
                         out_dir=tmp_path / "ctrl")).run()
    finally:
        stop.set()
        thread.join(timeout=5)
    frames = list(can.CanutilsLogReader(str(tmp_path / "ctrl" / "can.log")))
    own = [f for f in frames if f.arbitration_id == cmd.frame_id]
    received = [f for f in frames if f.arbitration_id == state.frame_id]
    assert own and received, os.listdir(tmp_path / "ctrl")
    assert not any(f.is_rx for f in own), "the node's own frames must be T"
    assert all(f.is_rx for f in received), "the frames it received must be R"
