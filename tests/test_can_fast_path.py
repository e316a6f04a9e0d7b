"""The engine's fast CAN and recording parts against the libraries they stand in for: the table
CRC against cantools' profile 2 CRC, the compiled codec against cantools encode/decode, the
in-process bus against python-can's bus semantics, the candump writer against python-can's
CanutilsLogWriter, the decoded-frame template against json.dumps, and a whole run on python-can's
own virtual bus against one on the in-process bus (the same bytes)."""
from __future__ import annotations

import io
import json
import random
import time

import can
import cantools
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from scenarios.can import database as can_database, e2e
from scenarios.can.bus import BusConfig, BusNode, open_nodes, private_channel
from scenarios.can.codec import compile_message
from scenarios.can.sim_bus import INTERFACE, SimBus
from scenarios.recording.candump import CandumpWriter
from scenarios.recording.recorder import decoded_template

DB = can_database.load()

# big-endian, unsigned, offsets, integer and fractional scales, choices, a 1-bit and a 64-bit frame
SYNTHETIC_DBC = '''VERSION ""
BU_: A B
BO_ 1 Motorola: 8 A
 SG_ m_signed : 7|12@0- (0.5,-3) [-1000|1000] "" B
 SG_ m_unsigned : 11|9@0+ (1,0) [0|511] "" B
 SG_ m_wide : 29|20@0- (0.001,1.5) [-500|500] "" B
 SG_ flag : 50|1@0+ (1,0) [0|1] "" B
BO_ 2 Mixed: 8 A
 SG_ l_offset : 0|10@1+ (2,100) [100|2146] "" B
 SG_ l_signed : 10|7@1- (1,0) [-64|63] "" B
 SG_ b_part : 39|16@0- (0.25,0) [-8192|8191] "" B
 SG_ mode : 56|3@1+ (1,0) [0|7] "" B
BO_ 3 Short: 3 B
 SG_ a : 0|24@1- (0.01,0) [-80000|80000] "" A
VAL_ 2 mode 0 "off" 1 "on" 5 "five" ;
VAL_ 1 flag 0 "no" 1 "yes" ;
'''


def _messages():
    yield from (spec.message for spec in DB.by_name.values())
    yield from cantools.database.load_string(SYNTHETIC_DBC, database_format="dbc").messages


def _same(a: dict, b: dict) -> bool:
    return list(a) == list(b) and all(a[k] == b[k] and type(a[k]) is type(b[k]) for k in a)


def test_table_crc_is_cantools_profile2_crc_for_every_data_id_and_counter():
    rng = random.Random(11)
    for data_id in range(256):
        for counter in range(16):
            for length in (2, 5, 8):
                payload = bytes([rng.randrange(256), (rng.randrange(16) << 4) | counter]
                                + [rng.randrange(256) for _ in range(length - 2)])
                assert e2e.profile2_crc(payload, data_id) == compute_profile2_crc(payload, data_id)
    with pytest.raises(ValueError):
        e2e.profile2_crc(b"\x00", 1)


@pytest.mark.parametrize("message", list(_messages()), ids=lambda m: m.name)
def test_compiled_codec_decodes_as_cantools(message):
    codec = compile_message(message)
    assert codec is not None
    rng = random.Random(message.frame_id)
    for _ in range(3000):
        payload = bytes(rng.randrange(256) for _ in range(message.length))
        for choices in (False, True):
            assert _same(codec.decode(payload, choices), message.decode(payload, decode_choices=choices, scaling=True))


@pytest.mark.parametrize("message", list(_messages()), ids=lambda m: m.name)
def test_compiled_codec_encodes_as_cantools(message):
    codec = compile_message(message)
    rng = random.Random(message.frame_id + 1)
    for _ in range(3000):
        values = {}
        for s in message.signals:
            lo, hi = s.minimum, s.maximum
            v = rng.uniform(lo, hi)
            # exact multiples of the scale and integers too (cantools' divmod path), and signal edges
            values[s.name] = rng.choice([v, round(v), lo, hi, s.offset + s.scale * rng.randrange(-3, 4)])
            values[s.name] = min(max(values[s.name], lo), hi)
        assert codec.encode(values) == message.encode(values, scaling=True, padding=False, strict=False), values


def test_compiled_codec_raises_as_cantools_beyond_the_raw_range():
    spec = DB.message("PendulumCmd")
    values = {"CRC": 0, "Counter": 0, "Mode": 0, "u": 40.0}  # 16-bit raw at 0.001: +-32.767
    with pytest.raises(Exception) as ours:
        spec.encode(values)
    with pytest.raises(Exception) as theirs:
        spec.message.encode(values, scaling=True, padding=False, strict=False)
    assert type(ours.value) is type(theirs.value)


@pytest.mark.parametrize("message", list(_messages()), ids=lambda m: m.name)
def test_positional_encoder_encodes_as_cantools_in_any_signal_order(message):
    codec = compile_message(message)
    rng = random.Random(message.frame_id + 2)
    for _ in range(500):
        names = [s.name for s in message.signals]
        rng.shuffle(names)
        encode = codec.encoder(tuple(names))
        values = {s.name: min(max(rng.choice([rng.uniform(s.minimum, s.maximum), s.minimum, s.maximum]), s.minimum),
                              s.maximum) for s in message.signals}
        assert encode(*[values[n] for n in names]) == message.encode(values, scaling=True, padding=False, strict=False)
    with pytest.raises(ValueError):
        codec.encoder(tuple(names[:-1]))  # every signal, once


@pytest.mark.parametrize("message", list(_messages()), ids=lambda m: m.name)
def test_encoder_with_decoded_values_is_cantools_encode_and_decode(message):
    """encoder_decoded: the bytes of cantools' encode, and the decoded values (from the raw values
    it encoded) those of cantools' decode of those bytes, key order and types included; the
    int-passed signals (the E2E fields) give the same bytes as through round()."""
    codec = compile_message(message)
    rng = random.Random(message.frame_id + 3)
    names = [s.name for s in message.signals]
    ints = tuple(s.name for s in message.signals if s.scale == 1 and s.offset == 0)
    for _ in range(500):
        rng.shuffle(names)
        encode = codec.encoder_decoded(tuple(names), ints)
        values = {}
        for s in message.signals:
            v = min(max(rng.choice([rng.uniform(s.minimum, s.maximum), s.minimum, s.maximum]), s.minimum), s.maximum)
            values[s.name] = int(round(v)) if s.name in ints else v
        payload, decoded = encode(*[values[n] for n in names])
        assert payload == message.encode(values, scaling=True, padding=False, strict=False)
        assert _same(decoded, message.decode(payload, decode_choices=False, scaling=True))
    cmd = DB.message("PendulumCmd").codec
    names = ("CRC", "Counter", "Mode", "u")
    with pytest.raises(OverflowError):  # beyond the raw range: cantools' encode, which raises as before
        cmd.encoder_decoded(names, names[:3])(0, 1, 0, 40.0)


def test_transmitted_frames_seed_the_memo_with_what_checking_them_gives():
    """A transmitter with the database hands each frame's verdict and decoded values to
    CanDatabase.checked's memo; they are what checking and decoding the bytes give."""
    import numpy as np

    from scenarios.can.adapter import TxAdapter

    db = can_database.CanDatabase()
    rng = random.Random(9)
    for spec in db.by_name.values():
        sources = [(s, i) for i, s in enumerate(spec.signals)]
        tx = TxAdapter(spec, sources, db=db)
        for _ in range(300):
            outputs = np.array([rng.choice([rng.uniform(-1, 1) * max(abs(s.minimum), abs(s.maximum)), float("nan")])
                                for s in spec.signals.values()])
            payload, _ = tx.frame(outputs, rng.randrange(3))
            kept, seeded = db._last[spec.frame_id]
            assert kept == payload
            db._last.clear()
            assert seeded[0] is True and _same(seeded[1], spec.message.decode(bytes(payload), decode_choices=False))
            assert db.checked(spec.frame_id, bytes(payload)) == seeded


def test_sim_bus_send_data_is_send_of_the_same_frame():
    """SimBus.send_data (BusNode.send's in-process path) against send() of the Message BusNode
    made before: the same sent Message, the same copies received, every field."""
    fields = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc",
              "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")
    for own in (False, True):
        channel = private_channel()
        a, b = SimBus(channel, receive_own_messages=own), SimBus(channel)
        try:
            payload = bytearray(b"\x01\x02\x03")
            ref = can.Message(arbitration_id=0x123, data=payload, is_extended_id=False, timestamp=0.75, is_rx=False)
            a.send(ref)
            expected = [b.recv(0.0)] + ([a.recv(0.0)] if own else [])
            sent = a.send_data(0x123, payload, 0.75)
            got = [b.recv(0.0)] + ([a.recv(0.0)] if own else [])
            assert {f: getattr(sent, f) for f in fields} == {f: getattr(ref, f) for f in fields} and sent.data is payload
            for g, e in zip(got, expected):
                assert {f: getattr(g, f) for f in fields} == {f: getattr(e, f) for f in fields}
                assert g.data == e.data and g.data is not payload
            assert b.recv(0.0) is None and a.recv(0.0) is None
        finally:
            a.shutdown()
            b.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send_data(1, bytearray(), 0.0)


@pytest.mark.parametrize("direct", [True, False])
@pytest.mark.parametrize("kind", [bytearray, bytes])
def test_sim_bus_send_data_frames_are_the_constructors(direct, kind, monkeypatch):
    """send_data's frames made without the constructor (DIRECT_MESSAGE) against python-can's
    constructor with the same arguments, every slot; with a payload that is no bytearray, and with
    the direct path switched off, the constructor itself. The installed python-can qualifies."""
    import scenarios.can.sim_bus as sim_bus

    assert sim_bus.DIRECT_MESSAGE  # python-can 4.x as pinned: the fast path is the one measured
    monkeypatch.setattr(sim_bus, "DIRECT_MESSAGE", direct)
    slots = [s for s in can.Message.__slots__ if s != "__weakref__"]
    channel = private_channel()
    a, b = SimBus(channel), SimBus(channel)
    try:
        for n in (0, 1, 8):
            payload = kind(range(n))
            sent = a.send_data(0x7F0 + n, payload, 0.01 * n)
            got = b.recv(0.0)
            ref_sent = can.Message(0.01 * n, 0x7F0 + n, False, False, False, None, None, payload, False, False)
            ref_got = can.Message(0.01 * n, 0x7F0 + n, False, False, False, None, n, bytearray(payload), False, True,
                                  False, False)
            for m, ref in ((sent, ref_sent), (got, ref_got)):
                assert type(m) is can.Message
                assert {k: getattr(m, k) for k in slots} == {k: getattr(ref, k) for k in slots}
                assert type(m.data) is bytearray
            assert (sent.data is payload) == (kind is bytearray) and got.data is not sent.data
    finally:
        a.shutdown()
        b.shutdown()


def test_tx_frame_is_the_dict_path_for_any_outputs():
    """TxAdapter.frame (positional encoder) against its dict path: clamping, NaN, counter, mode, CRC."""
    import numpy as np

    from scenarios.can.adapter import TxAdapter

    rng = random.Random(8)
    for spec in DB.by_name.values():
        sources = [(s, i) for i, s in enumerate(spec.signals)]
        fast, positional, ref = TxAdapter(spec, sources), TxAdapter(spec, sources), TxAdapter(spec, sources)
        assert fast._encode_frame is not None and fast._compiled is not None  # every DBC message compiles
        for _ in range(300):
            outputs = np.array([rng.choice([rng.uniform(-2, 2) * max(abs(s.minimum), abs(s.maximum)), float("nan"),
                                            s.minimum, s.maximum, 0, -0.0]) for s in spec.signals.values()])
            mode = rng.randrange(3)
            expected = ref._frame_dict(outputs, mode)
            assert fast.frame(outputs, mode) == expected and positional._frame_positional(outputs, mode) == expected
            assert fast.counter == ref.counter == positional.counter


def test_compiled_frame_leaves_a_value_beyond_its_bit_field_to_cantools():
    """compile_frame's function returns None for a value its bit field cannot carry (the adapter
    then encodes through cantools, which raises as before); a message it does not cover gives None."""
    from scenarios.can.tx_frame import compile_frame

    spec = DB.message("PendulumCmd")
    frame = compile_frame(spec, [("u", 0)], [("u", 0, -1e9, 1e9)], None)
    assert frame([40.0], 0, 0) is None and frame([1.0], 0, 0) is not None
    assert compile_frame(spec, [("u", 0)], [("u", 0, -10.0, 10.0)], None)([40.0], 0, 0)[1] == ["u"]
    short = can_database.MessageSpec(**{**spec.__dict__, "length": 3})
    assert compile_frame(short, [("u", 0)], [("u", 0, -10.0, 10.0)], None) is None


def test_checked_memo_is_the_crc_verdict_and_decode():
    rng = random.Random(9)
    for spec in DB.by_name.values():
        for _ in range(200):
            payload = bytearray(rng.randrange(256) for _ in range(spec.length if rng.random() < 0.9 else 3))
            if rng.random() < 0.5 and len(payload) == spec.length:
                payload[0] = e2e.profile2_crc(payload, spec.data_id)
            data = bytes(payload)
            expected_ok = len(data) == spec.length and e2e.crc_ok(data, spec.data_id)
            expected = spec.decode(data) if len(data) == spec.length else None
            for lookup in (data, payload, bytes(payload)):  # the first computes, then the memo (bytes or bytearray)
                ok, decoded = DB.checked(spec.frame_id, lookup)
                assert ok == expected_ok and (decoded == expected if expected is not None else decoded is None)
            if payload:
                payload[-1] ^= 0xFF  # the caller's bytearray changed afterwards: not what the memo kept
                assert DB.checked(spec.frame_id, data) == (ok, decoded)


def test_sim_bus_is_a_python_can_bus_with_its_semantics():
    channel = private_channel()
    a, b, c = SimBus(channel), SimBus(channel), SimBus(channel, receive_own_messages=True)
    try:
        assert isinstance(a, can.BusABC)
        sent = can.Message(arbitration_id=0x123, data=bytearray(b"\x01\x02"), is_extended_id=False, timestamp=1.25)
        a.send(sent)
        sent.data[0] = 0xFF  # the sender changing its message afterwards changes nothing received
        for bus in (b, c):
            got = bus.recv(0.0)
            assert (got.arbitration_id, bytes(got.data), got.timestamp, got.is_rx) == (0x123, b"\x01\x02", 1.25, True)
            assert got is not sent and bus.recv(0.0) is None
        assert a.recv(0.0) is None  # no own frames by default
        c.send(can.Message(arbitration_id=0x7, data=b"", is_extended_id=False))
        assert c.recv(0.0).arbitration_id == 0x7 and a.recv(0.0).arbitration_id == 0x7
        b.recv(0.0)
        b.set_filters([{"can_id": 0x10, "can_mask": 0x7FF, "extended": False}])
        for fid in (0x11, 0x10, 0x12):
            a.send(can.Message(arbitration_id=fid, data=b"\x00", is_extended_id=False))
        assert b.recv(0.01).arbitration_id == 0x10 and b.recv(0.01) is None  # BusABC.recv's filter loop
        t0 = time.perf_counter()
        assert b.recv(0.05) is None and time.perf_counter() - t0 >= 0.04  # waits like any python-can bus
        order = [0x200 + i for i in range(50)]
        for fid in order:
            a.send(can.Message(arbitration_id=fid, data=b"", is_extended_id=False))
        received = []
        while (m := c.recv(0.0)) is not None:
            received.append(m.arbitration_id)
        assert received == [0x11, 0x10, 0x12] + order
        for fid in order:  # recv_all: everything waiting, in order, as recv(0.0) until None
            a.send(can.Message(arbitration_id=fid, data=b"\x05", is_extended_id=False))
        assert [(m.arbitration_id, bytes(m.data), m.is_rx) for m in c.recv_all()] == [(f, b"\x05", True) for f in order]
        assert c.recv_all() == [] and [m.arbitration_id for m in b.recv_all()] == []  # b's filter passes only 0x10
    finally:
        for bus in (a, b, c):
            bus.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))


def test_frames_made_positionally_have_every_field_of_the_keyword_made_ones():
    """SimBus' receiver copies and BusNode's sent frames (positional can.Message arguments, where
    python-can's order is sim_bus.MESSAGE_FIELDS) against the same frames made with keywords."""
    from scenarios.can import sim_bus

    fields = [f for f in sim_bus.MESSAGE_FIELDS if f != "data"]
    channel = private_channel()
    a, b = SimBus(channel), SimBus(channel)
    try:
        sent = can.Message(timestamp=2.5, arbitration_id=0x1ABCDE, is_extended_id=True, channel="c0", dlc=12,
                           data=bytearray(range(12)), is_fd=True, is_rx=False, bitrate_switch=True,
                           error_state_indicator=True)
        a.send(sent)
        got = b.recv(0.0)
        expected = {f: getattr(sent, f) for f in fields} | {"is_rx": True}
        assert {f: getattr(got, f) for f in fields} == expected and got.data == sent.data and got.data is not sent.data
    finally:
        a.shutdown()
        b.shutdown()
    node = BusNode(BusConfig(INTERFACE), private_channel(), "n")
    try:
        payload = bytearray(b"\x01\x02\x03")
        msg = node.send(0x123, payload, 0.75)
        ref = can.Message(arbitration_id=0x123, data=payload, is_extended_id=False, timestamp=0.75, is_rx=False)
        assert {f: getattr(msg, f) for f in fields} == {f: getattr(ref, f) for f in fields} and msg.data is payload
    finally:
        node.close()


def test_private_virtual_channels_use_the_sim_bus_and_named_ones_python_can():
    nodes = open_nodes(BusConfig("virtual"), ["x", "y"])
    named = open_nodes(BusConfig("virtual", channel=private_channel()), ["x", "y"])
    try:
        assert all(n.interface == INTERFACE and isinstance(n.bus, SimBus) for n in nodes.values())
        assert all(n.interface == "virtual" and type(n.bus).__name__ == "VirtualBus" for n in named.values())
        nodes["x"].send(0x100, bytearray(8), 0.5)
        assert [(m.arbitration_id, m.timestamp, m.is_rx) for m in nodes["y"].drain()] == [(0x100, 0.5, True)]
    finally:
        for n in (*nodes.values(), *named.values()):
            n.close()
    node = BusNode(BusConfig(INTERFACE), private_channel(), "z")  # the interface may be named directly
    node.close()


def test_candump_writer_writes_what_python_can_writes(tmp_path):
    rng = random.Random(3)
    frames = []
    for i in range(300):
        ext = rng.random() < 0.2
        frames.append((1767225600.0 + i * 0.01 - (0.5 if i == 7 else 0.0),  # one stamp before the first
                       can.Message(arbitration_id=rng.randrange(1 << (29 if ext else 11)), is_extended_id=ext,
                                   data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))),
                                   is_remote_frame=i == 5, is_error_frame=i == 9), rng.random() < 0.5))
    ours = CandumpWriter(tmp_path / "ours.log", channel="vcan0")
    theirs = io.StringIO()
    reference = can.CanutilsLogWriter(theirs, channel="vcan0")
    for i, (stamp, msg, rx) in enumerate(frames):
        if i % 2 and not (msg.is_remote_frame or msg.is_error_frame):  # the recorder's per-id path
            ours.write_data(stamp, ours.middle(msg.arbitration_id, msg.is_extended_id), msg.data.hex().upper(), rx)
        else:
            ours.write(stamp, msg, rx)
        if i == 100:
            ours.flush()
        ref = can.Message(timestamp=stamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                          data=msg.data, is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                          is_rx=rx, check=False)
        reference.on_message_received(ref)
    ours.close()
    assert (tmp_path / "ours.log").read_text() == theirs.getvalue()


def test_decoded_template_gives_json_dumps_bytes():
    rng = random.Random(5)
    for spec in DB.by_name.values():
        names, fmt = decoded_template(spec)
        for _ in range(500):
            decoded = spec.decode(bytes(rng.randrange(256) for _ in range(spec.length)))
            ok = rng.random() < 0.5
            body = dict(decoded)
            body.pop("CRC")
            body["crc_ok"] = ok
            assert fmt % (*[decoded[k] for k in names], "true" if ok else "false") == json.dumps(body)


def test_recorder_frame_formats_give_json_dumps_bytes():
    """The recorder's per-id formats (crc_ok filled in, values picked by itemgetter) against json.dumps."""
    from scenarios.recording.recorder import _FrameOut

    rng = random.Random(6)
    for spec in DB.by_name.values():
        out = _FrameOut.of(spec.frame_id, spec, decoded_template(spec), None)
        assert out.head(8) == ('{"id":%d,"name":"%s","sender":"%s","dlc":8,"data":"' % (
            spec.frame_id, spec.name, spec.sender)).encode()
        for _ in range(300):
            decoded = spec.decode(bytes(rng.randrange(256) for _ in range(spec.length)))
            ok = rng.random() < 0.5
            body = dict(decoded)
            body.pop("CRC")
            body["crc_ok"] = ok
            assert out.formats[ok] % out.values(decoded) == json.dumps(body)


def test_strict_json_encoder_is_json_encoder_and_recovers_after_errors():
    from scenarios.recording.recorder import _STRICT_JSON, _StrictJson

    enc = _StrictJson()
    rng = random.Random(7)
    for _ in range(300):
        values = {"command": [rng.uniform(-5, 5)], "mode": rng.randrange(3), "K": [[rng.random()] * 2],
                  "name": "é\"x", "flag": rng.random() < 0.5, "none": None}
        assert enc.encode(values) == _STRICT_JSON.encode(values)
        bad = {"a": [1.0, float("nan")]} if rng.random() < 0.5 else {"a": {1, 2}}
        with pytest.raises((ValueError, TypeError)):
            enc.encode(bad)
    shared = [1.0]
    assert enc.encode({"a": shared, "b": shared}) == '{"a": [1.0], "b": [1.0]}'  # not a cycle
    cyclic: dict = {}
    cyclic["self"] = cyclic
    with pytest.raises(ValueError):
        enc.encode(cyclic)


def _recorded(out_dir, overrides: dict) -> tuple[bytes, list]:
    from mcap.reader import make_reader

    from scenarios.engine import run_scenario

    run_scenario("pendulum_swingup_random_wind", controller="high_gain", out_dir=out_dir, overrides=overrides)
    with open(out_dir / "run.mcap", "rb") as f:
        messages = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]
    return (out_dir / "can.log").read_bytes(), messages


def test_a_run_on_python_cans_virtual_bus_records_the_same_bytes(tmp_path):
    """The in-process bus (a private channel) against python-can's virtual bus (a named channel),
    with faults: can.log and every MCAP message identical (the metadata differ: the override)."""
    faults = [{"kind": "drop", "start": 0.2, "end": 0.4, "message": "PendulumState", "rate": 0.5},
              {"kind": "corrupt_crc", "start": 0.5, "end": 0.52, "message": "PendulumCmd"},
              {"kind": "delay", "start": 0.6, "end": 0.7, "message": "PendulumState", "delay": 0.025}]
    base = {"duration": 2.0, "faults": faults}
    fast = _recorded(tmp_path / "fast", base)
    stock = _recorded(tmp_path / "stock", {**base, "can": {"channel": f"stock-{private_channel()}"}})
    assert fast[0] == stock[0]
    assert len(fast[1]) == len(stock[1]) and fast[1] == stock[1]


@pytest.mark.skipif(INTERFACE not in can.interfaces.BACKENDS,
                    reason="the installed toast-sil metadata predates the can.interface entry point (pip install -e . again)")
def test_python_can_opens_the_sim_bus_by_its_interface_name():
    channel = private_channel()
    a, b = can.Bus(interface=INTERFACE, channel=channel), can.Bus(interface=INTERFACE, channel=channel)
    try:
        assert isinstance(a, SimBus)
        a.send(can.Message(arbitration_id=0x42, data=b"\x01", is_extended_id=False))
        assert b.recv(0.0).arbitration_id == 0x42
    finally:
        a.shutdown()
        b.shutdown()


def test_recorder_ns_is_int_of_round():
    """recorder.ns (float.__round__ directly) against int(round(t * 1e9)): ties, negatives, ints,
    numpy floats, and random stamps."""
    import numpy as np

    from scenarios.recording.recorder import ns

    rng = random.Random(12)
    stamps = [0, 1, 7, 0.0, -0.0, 0.01, 1.5, 2.5e-9, 3.5e-9, -1.25, -2.5e-9, np.float64(2.5e-9), np.float64(1.5)]
    stamps += [rng.uniform(-1e4, 1e4) for _ in range(20000)] + [k * 0.01 for k in range(5000)]
    for t in stamps:
        got = ns(t)
        assert type(got) is int and got == int(round(t * 1e9)), t
