"""The engine on a kernel SocketCAN bus (vcan0): same frames, supervision and recording as on the
virtual bus. Needs a vcan0 interface (run through tools/vcan_vm.py on machines without one)."""
from __future__ import annotations

import socket
import textwrap

import pytest

from scenarios.can.checks import CanRecording, assert_e2e_continuity

pytestmark = pytest.mark.vcan


def _have_vcan0() -> bool:
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.bind(("vcan0",))
        s.close()
        return True
    except (OSError, AttributeError):
        return False


@pytest.mark.skipif(not _have_vcan0(), reason="no kernel vcan0 interface (see tools/vcan_vm.py)")
def test_pd_run_over_socketcan_vcan0(tmp_path):
    from scenarios.engine import run_scenario

    p = tmp_path / "pd_vcan.toml"
    p.write_text(textwrap.dedent("""
        name = "pd_vcan"
        task = "swing_up"
        duration = 1.0
        [plant]
        model = "pendulum"
        [initial]
        theta = 0.2
        [controller]
        kind = "pd"
        kp = [20.0, 4.0]
        [can]
        interface = "socketcan"
        channel = "vcan0"
    """))
    r = run_scenario(p, out_dir=tmp_path / "out")
    assert r.summary["can"]["frames"] == 200
    assert r.summary["can"]["timeouts"] == 0 and r.summary["can"]["crc_errors"] == 0
    assert_e2e_continuity(CanRecording.load(r.mcap))
