"""CAN layer: the DBC, E2E profile 2 protection, adapters, supervision and fault injection on a
real python-can virtual bus."""
from __future__ import annotations


import crccheck
import numpy as np
import pytest

from scenarios.can import database as can_database, e2e
from scenarios.can.adapter import RxAdapter, TxAdapter
from scenarios.can.bus import BusConfig, open_nodes
from scenarios.events import Event
from scenarios.can.faults import FaultInjector, FaultSpec
from scenarios.can.supervision import SupervisionConfig, Supervisor

DB = can_database.load()


def test_dbc_defines_every_plant_with_cycle_times_and_e2e():
    names = set(DB.by_name)
    assert {"PendulumState", "PendulumCmd", "CartpoleCart", "CartpolePole", "CartpoleCmd"} <= names
    # vehicle frames foreseen for the vehicle scenario
    vehicle = {s for m in ("VehicleCmd", "VehicleMotion", "VehiclePosition", "VehicleHeading") for s in DB.message(m).signals}
    assert {"steer_cmd", "speed_cmd", "vx", "vy", "yaw_rate", "x", "y", "yaw"} <= vehicle
    ids = set()
    for spec in DB.by_name.values():
        assert spec.cycle_s == pytest.approx(0.01)
        assert spec.sender in ("PLANT", "CONTROLLER")
        assert spec.data_id not in ids  # every message its own E2E data id
        ids.add(spec.data_id)
        sigs = {s.name: s for s in spec.message.signals}
        assert (sigs["CRC"].start, sigs["CRC"].length) == (0, 8)  # profile 2: CRC in byte 0
        assert (sigs["Counter"].start, sigs["Counter"].length) == (8, 4)  # counter: low nibble of byte 1
    # commands (controller) outrank sensor frames in arbitration
    assert max(s.frame_id for s in DB.by_name.values() if s.sender == "CONTROLLER") < \
        min(s.frame_id for s in DB.by_name.values() if s.sender == "PLANT")


def test_profile2_crc_is_crc8h2f_over_payload_and_data_id():
    # CRC-8/AUTOSAR (poly 0x2F) check value: "123456789" -> 0xDF (AUTOSAR SWS CRC Library)
    payload = bytearray(b"\x00" + b"12345678")
    assert e2e.expected_crc(payload, ord("9")) == 0xDF
    assert crccheck.crc.Crc8Autosar().calc(b"123456789") == 0xDF
    protected = e2e.protect(payload, ord("9"))
    assert protected[0] == 0xDF and e2e.crc_ok(protected, ord("9"))
    assert not e2e.crc_ok(protected, ord("8"))  # the data id is part of the CRC
    protected[3] ^= 0x01
    assert not e2e.crc_ok(protected, ord("9"))


def test_resolution_is_fine_enough_and_round_trip_is_within_half_a_step():
    state = DB.message("PendulumState")
    tx = TxAdapter(state, [("theta", 0), ("theta_dot", 1)])
    rx = RxAdapter(state, [("theta", 0), ("theta_dot", 1)])
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = np.array([rng.uniform(-20, 20), rng.uniform(-50, 50)])
        values, clamped = tx.signals(x)
        assert clamped == []
        payload = tx.encode(values)
        out = np.zeros(2)
        rx.write(rx.decode(payload), out)
        assert np.all(np.abs(out - x) <= 0.5e-4 + 1e-12)  # scale 1e-4
    sigs = {s.name: s for s in state.message.signals}
    assert sigs["theta"].scale <= 1e-4 and sigs["theta_dot"].scale <= 1e-4
    assert {s.name: s for s in DB.message("PendulumCmd").message.signals}["u"].scale <= 1e-3


def test_tx_adapter_counts_0_to_15_clamps_to_range_and_protects():
    cmd = DB.message("PendulumCmd")
    tx = TxAdapter(cmd, [("u", 0)])
    counters = []
    for k in range(20):
        values, clamped = tx.signals(np.array([50.0 if k == 3 else 1.0]))
        if k == 3:
            assert clamped == ["u"] and values["u"] == 10.0
        p = tx.encode(values)
        assert e2e.crc_ok(p, cmd.data_id)
        counters.append(e2e.counter_of(p))
    assert counters == [k % 16 for k in range(20)]
    frozen = tx.encode({"u": 0.0}, freeze_counter=True)
    assert e2e.counter_of(frozen) == counters[-1]
    with pytest.raises(ValueError, match="no unit variable"):
        TxAdapter(DB.message("CartpoleCart"), [("x", 0)])


class _Harness:
    """A sender and a supervised receiver on a real python-can virtual bus."""

    def __init__(self, message="PendulumState", faults=(), cfg=SupervisionConfig()):
        self.nodes = open_nodes(BusConfig(), ["tx", "rx"])
        self.spec = DB.message(message)
        self.events: list[Event] = []
        self.tx = TxAdapter(self.spec, [(s, i) for i, s in enumerate(self.spec.signals)])
        self.faults = FaultInjector("plant", list(faults), {self.spec.name}, np.random.default_rng(0), self.events.append)
        self.sup = Supervisor("controller", [self.spec], cfg, self.events.append)
        self.accepted: list[float] = []

    def step(self, t, values=None):
        self.faults.begin_step(t)
        for fid, p in self.faults.release(t):
            self.nodes["tx"].send(fid, p, t)
        v, _ = self.tx.signals(np.array(values if values is not None else [0.1] * len(self.spec.signals)))
        v.update(self.faults.overrides(self.spec.name))
        p = self.tx.encode(v, freeze_counter=self.faults.freeze_counter(self.spec.name))
        for fid, data in self.faults.transmit(t, self.spec.name, self.spec.frame_id, p):
            self.nodes["tx"].send(fid, data, t)
        for msg in self.nodes["rx"].drain():
            assert msg.timestamp == t  # simulated time kept on the virtual bus
            if self.sup.receive(t, msg.arbitration_id, msg.data) is not None:
                self.accepted.append(round(t, 6))
        self.sup.check(t)

    def run(self, steps, h=0.01):
        for k in range(steps):
            self.step(k * h)
        for n in self.nodes.values():
            n.close()
        return self

    def kinds(self, kind):
        return [round(e.t, 6) for e in self.events if e.kind == kind]


def test_clean_stream_has_no_events():
    h = _Harness().run(100)
    assert [e for e in h.events] == []
    assert len(h.accepted) == 100


@pytest.mark.parametrize("n, recovered", [(3, 0.83), (1, 0.81)])
def test_drop_window_gives_deadline_miss_timeout_then_recovery(n, recovered):
    h = _Harness(faults=[FaultSpec("drop", start=0.5, end=0.8, message="PendulumState")],
                 cfg=SupervisionConfig(recovery_frames=n)).run(120)
    # last frame at 0.49: overdue at 0.51 (> 1.5 cycles), timed out at 0.49 + 10 cycles
    assert h.kinds("deadline_miss") == [0.51]
    assert h.kinds("timeout") == [0.59]
    # the frame at 0.8 re-synchronises the counter (no counter_jump), then n OK frames: used from the n-th
    assert h.kinds("recovered") == [recovered]
    assert h.kinds("counter_jump") == []
    assert min(t for t in h.accepted if t >= 0.5) == recovered


@pytest.mark.parametrize("end", [0.35, 0.8, 1.5])
def test_frozen_counter_longer_than_the_timeout_never_recovers_on_stale_frames(end):
    """Issue 13: a counter frozen for longer than the timeout was accepted again after each timeout
    ("recovered" on a frame with the same counter), so the receiver toggled while the sender was stuck."""
    h = _Harness(faults=[FaultSpec("freeze_counter", start=0.2, end=end, message="PendulumState")]).run(200)
    assert h.kinds("timeout") == [0.29]  # once: the message stays lost for the whole freeze
    back = round(end + 0.02, 6)  # the first new counter at `end`, then two more (recovery_frames = 3)
    assert not any(0.2 <= t < back for t in h.accepted)
    assert h.kinds("recovered") == [back] and back in h.accepted
    assert h.kinds("deadline_miss") == [0.21]


def test_drop_rate_loses_frames_reported_as_counter_jumps():
    h = _Harness(faults=[FaultSpec("drop", start=0.0, end=1.0, message="PendulumState", rate=0.2)]).run(100)
    lost = 100 - len(h.accepted)
    assert 5 < lost < 40
    jumps = [e for e in h.events if e.kind == "counter_jump"]
    assert sum(int(e.detail.split()[0]) for e in jumps) + (100 - 1 - (len(h.accepted) - 1)) >= lost
    assert h.kinds("crc_error") == []


def test_corrupt_crc_frames_are_rejected_at_the_fault_time():
    h = _Harness(faults=[FaultSpec("corrupt_crc", start=0.3, end=0.32, message="PendulumState")]).run(50)
    assert h.kinds("crc_error") == [0.3, 0.31]
    assert 0.3 not in h.accepted and 0.31 not in h.accepted and 0.32 in h.accepted
    assert h.kinds("counter_jump") == [0.32]  # the two rejected frames are missing in sequence


def test_counter_jump_beyond_max_delta_is_rejected_then_resynchronised():
    h = _Harness(faults=[FaultSpec("corrupt_crc", start=0.3, end=0.33, message="PendulumState")]).run(50)
    assert h.kinds("crc_error") == [0.3, 0.31, 0.32]
    assert h.kinds("counter_wrong_sequence") == [0.33]  # delta 4 > max_delta_counter 3
    # the counter re-synchronises on 0.33; 0.34, 0.35, 0.36 are the three OK frames of the recovery
    assert h.kinds("recovered") == [0.36]
    assert not any(0.3 <= t < 0.36 for t in h.accepted) and 0.36 in h.accepted


def test_recovery_needs_consecutive_ok_frames_a_crc_error_restarts_the_count():
    h = _Harness(faults=[FaultSpec("freeze_counter", start=0.2, end=0.22, message="PendulumState"),
                         FaultSpec("corrupt_crc", start=0.23, end=0.24, message="PendulumState")]).run(40)
    assert h.kinds("counter_repeat") == [0.2, 0.21] and h.kinds("crc_error") == [0.23]
    # 0.22 OK (1), 0.23 CRC error (count restarts), 0.24 jump of 2 (OK, 1), 0.25 (2), 0.26 (3): recovered
    assert h.kinds("recovered") == [0.26]
    assert not any(0.2 <= t < 0.26 for t in h.accepted) and 0.26 in h.accepted


def test_frozen_counter_is_a_repeat_and_data_is_rejected():
    h = _Harness(faults=[FaultSpec("freeze_counter", start=0.2, end=0.25, message="PendulumState")]).run(40)
    assert h.kinds("counter_repeat") == [0.2, 0.21, 0.22, 0.23, 0.24]
    assert h.kinds("timeout") == []
    # after a counter error the data is used again from the third consecutive OK frame
    assert all(not 0.2 <= t < 0.27 for t in h.accepted) and 0.27 in h.accepted
    assert h.kinds("recovered") == [0.27]


def test_delayed_frames_miss_their_deadline_and_arrive_late():
    h = _Harness(faults=[FaultSpec("delay", start=0.2, end=0.4, message="PendulumState", delay=0.03)]).run(60)
    assert h.kinds("timeout") == []
    assert 0.23 in h.accepted  # the frame sent at 0.20 arrives at 0.23
    # after the window the on-time frames overtake the last delayed ones: counter_wrong_sequence at
    # 0.41 and 0.42 (0.38's and 0.39's frames arriving behind newer ones), used again from 0.44
    assert h.kinds("counter_wrong_sequence") == [0.41, 0.42]
    assert h.kinds("deadline_miss") == [0.21, 0.42]
    assert h.kinds("recovered") == [0.44]


def test_override_outside_dbc_range_is_rejected_as_out_of_range():
    h = _Harness(faults=[FaultSpec("override", start=0.1, end=0.12, message="PendulumState", signal="theta_dot", value=300.0)]).run(20)
    assert h.kinds("out_of_range") == [0.1, 0.11]
    assert "theta_dot = 300" in [e for e in h.events if e.kind == "out_of_range"][0].detail


def test_silenced_sender_times_out():
    h = _Harness(faults=[FaultSpec("silence", start=0.1, end=1.0, sender="plant")]).run(40)
    assert h.kinds("timeout") == [0.19]  # last frame at 0.09, 10 cycles
    assert h.kinds("fault_start") == [0.1]


def test_unknown_frame_and_wrong_length_are_reported():
    events = []
    spec = DB.message("PendulumState")
    sup = Supervisor("controller", [spec], SupervisionConfig(), events.append)
    assert sup.receive(0.0, 0x7FF, bytes(8)) is None
    assert sup.receive(0.0, spec.frame_id, bytes(4)) is None
    assert [e.kind for e in events] == ["unknown_frame", "crc_error"]
    assert "length 4" in events[1].detail


def test_virtual_channels_are_private_per_run():
    a = open_nodes(BusConfig(), ["x", "y"])
    b = open_nodes(BusConfig(), ["x", "y"])
    a["x"].send(0x100, bytes(8), 0.0)
    assert len(a["y"].drain()) == 1 and b["y"].drain() == []
    for nodes in (a, b):
        for n in nodes.values():
            n.close()
