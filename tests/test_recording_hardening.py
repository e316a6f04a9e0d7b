"""The recording's hardening (issue 13): `toast mcap check` verifies the summary section (its CRC,
the chunk and message indexes, the statistics) against the data; `toast mcap recover` refuses a
non-MCAP input and streams; the `toast` command exits quietly when its stdout closes early;
can.log marks the direction of each frame and uses epoch-like timestamps that can-utils accepts;
every run has an `/events` channel (a `run_start` event).
"""
from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from scenarios.recording import mcap_tools

REPO = Path(__file__).resolve().parents[1]
CAN_LOG_ORIGIN = 1767225600.0  # 2026-01-01T00:00:00Z, docs/engine.md "Recording"

PD = """
name = "pd_hardening"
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
[recorder]
chunk_size = 8192
"""


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    from scenarios.engine import run_scenario

    d = tmp_path_factory.mktemp("hardening")
    p = d / "pd_hardening.toml"
    p.write_text(textwrap.dedent(PD))
    return run_scenario(p, out_dir=d / "out")


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


def _read_back(path: Path) -> tuple:
    """What a reader gets from a file through its summary: the summary itself, the messages in
    index order (forwards, backwards, per topic, in a time window), the attachments and metadata."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        out = [summary, _messages(path)]
        out.append([(c.topic, m.log_time) for _, c, m in reader.iter_messages(reverse=True)])
        for c in summary.channels.values():
            out.append([m.log_time for _, _, m in reader.iter_messages(topics=[c.topic])])
        out.append([m.log_time for _, _, m in reader.iter_messages(start_time=300_000_000, end_time=600_000_000)])
        out.append([(a.name, a.data) for a in reader.iter_attachments()])
        out.append([(m.name, m.metadata) for m in reader.iter_metadata()])
    return tuple(out)


# -- toast mcap check: the summary section --------------------------------------------------------
def test_check_detects_every_single_bit_flip_in_the_summary(clean_run, tmp_path):
    raw = clean_run.mcap.read_bytes()
    assert mcap_tools.check(clean_run.mcap).ok
    summary_start = struct.unpack_from("<Q", raw, len(raw) - 8 - 29 + 9)[0]
    assert 0 < summary_start < len(raw) - 37
    first, end = summary_start * 8, (len(raw) - 8) * 8  # every bit from the summary through the footer
    n = 300
    bits = sorted({first + (i * (end - first)) // n + (i % 8) for i in range(n)} | {end - 1, first})
    expected = _read_back(clean_run.mcap)
    missed = []
    bad = tmp_path / "flipped.mcap"
    for bit in bits:
        data = bytearray(raw)
        data[bit // 8] ^= 1 << (bit % 8)
        bad.write_bytes(bytes(data))
        if mcap_tools.check(bad).ok:
            try:
                same = _read_back(bad) == expected
            except Exception:
                same = False
            if not same:
                missed.append(bit - first)
    assert not missed, f"{len(missed)} of {len(bits)} flips missed (bit offsets into the summary: {missed[:20]})"


def test_check_compares_the_indexes_and_statistics_with_the_data(clean_run, tmp_path):
    """A summary rewritten with a consistent CRC but wrong statistics is still refused."""
    from mcap.records import Statistics

    with open(clean_run.mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    stats: Statistics = summary.statistics
    out = tmp_path / "lying.mcap"
    with open(out, "wb") as f:  # the data as it is, a summary whose statistics miss a message
        w = Writer(f, chunk_size=8192, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        ids = {}
        for sid, s in summary.schemas.items():
            ids[sid] = w.register_schema(s.name, s.encoding, s.data)
        cids = {cid: w.register_channel(c.topic, c.message_encoding, ids.get(c.schema_id, 0), dict(c.metadata))
                for cid, c in summary.channels.items()}
        with open(clean_run.mcap, "rb") as g:
            for _, c, m in make_reader(g).iter_messages():
                w.add_message(cids[c.id], m.log_time, m.data, m.publish_time, m.sequence)
        w._Writer__statistics.message_count -= 1  # noqa: SLF001 (the writer's own statistics record)
        w.finish()
    report = mcap_tools.check(out)
    assert not report.ok and any("statistics" in p for p in report.problems), report.problems
    assert stats.message_count == sum(report.counts.values())


def test_check_cli_reports_a_corrupt_summary_with_exit_1(clean_run, tmp_path):
    raw = bytearray(clean_run.mcap.read_bytes())
    summary_start = struct.unpack_from("<Q", raw, len(raw) - 8 - 29 + 9)[0]
    raw[summary_start + 40] ^= 0x04
    bad = tmp_path / "bad_summary.mcap"
    bad.write_bytes(bytes(raw))
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcap", "check", str(bad)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "summary" in proc.stdout, proc.stdout + proc.stderr


# -- toast mcap recover -----------------------------------------------------------------------------
def test_recover_refuses_a_file_that_is_not_mcap(tmp_path):
    junk = tmp_path / "notes.txt"
    junk.write_text("this is not a recording\n" * 100)
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcap", "recover", str(junk), "-o",
                           str(tmp_path / "out.mcap")], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "not an MCAP file" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "out.mcap").exists()
    assert not mcap_tools.check(junk).ok


@pytest.mark.parametrize("where", ["missing_folder", "a_folder", "under_a_file"])
def test_recover_into_a_bad_output_is_one_line_naming_o_and_writes_nothing(tmp_path, capsys, where):
    from scenarios.cli import main

    src = tmp_path / "run.mcap"
    _big_recording(src, n=200)
    before = src.read_bytes()
    (tmp_path / "afile").write_text("x")
    out = {"missing_folder": tmp_path / "no" / "such" / "out.mcap", "a_folder": tmp_path,
           "under_a_file": tmp_path / "afile" / "out.mcap"}[where]
    capsys.readouterr()
    assert main(["mcap", "recover", str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"toast mcap: error: -o {out}: ") and len(err.strip().splitlines()) == 1, err
    assert src.read_bytes() == before and (tmp_path / "afile").read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "run.mcap"]


def _big_recording(path: Path, n: int = 12000, size: int = 300) -> int:
    """A few MB of barely compressible messages in 128 KiB chunks; returns the message count."""
    rng = __import__("random").Random(1)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=131072, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        sid = w.register_schema("blob", "jsonschema", b"{}")
        cid = w.register_channel("/blob", "json", sid)
        for i in range(n):
            w.add_message(cid, i * 1000, rng.randbytes(size), i * 1000)
        w.finish()
    return n


def test_recover_streams_chunk_by_chunk(tmp_path):
    import tracemalloc

    src = tmp_path / "big.mcap"
    n = _big_recording(src)
    raw = src.read_bytes()
    assert len(raw) > 3_000_000
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: int(len(raw) * 0.9)])
    tracemalloc.start()
    try:
        report = mcap_tools.recover(cut, tmp_path / "rec.mcap")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert report.has_summary and 0.8 * n < report.counts["/blob"] < n
    assert peak < len(raw) / 3, f"recover held {peak / 1e6:.1f} MB for a {len(raw) / 1e6:.1f} MB file"


# -- the toast command on a closed stdout ---------------------------------------------------------
def test_mcap_check_into_a_closed_pipe_exits_quietly(clean_run):
    cmd = [sys.executable, "-m", "scenarios.cli", "mcap", "check", str(clean_run.mcap)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the command prints anything
    err = proc.stderr.read().decode()
    rc = proc.wait(timeout=120)
    assert rc in (0, 141) and "Traceback" not in err and "BrokenPipe" not in err, (rc, err)
    shell = subprocess.run(" ".join(cmd) + " | head -1", shell=True, cwd=REPO, capture_output=True, text=True,
                           timeout=120, executable="/bin/bash")
    assert shell.stdout.count("\n") == 1 and "Traceback" not in shell.stderr, shell.stderr


# -- can.log ------------------------------------------------------------------------------------------
def test_can_log_has_epoch_like_timestamps(clean_run):
    frames = list(can.CanutilsLogReader(str(clean_run.can_log)))
    assert len(frames) == 200
    from scenarios.recording import recorder

    assert getattr(recorder, "CAN_LOG_ORIGIN", None) == CAN_LOG_ORIGIN
    assert frames[0].timestamp == CAN_LOG_ORIGIN
    assert frames[-1].timestamp == pytest.approx(CAN_LOG_ORIGIN + 0.99, abs=1e-9)
    assert clean_run.can_log.read_text().splitlines()[2].startswith("(1767225600.010000) vcan0 ")
    # the engine's recorder is an observer of the bus: every frame as received by a listener
    assert all(f.is_rx for f in frames)


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils not installed (tools/install.sh)")
def test_log2asc_converts_the_can_log(clean_run, tmp_path):
    asc = tmp_path / "run.asc"
    subprocess.run(["log2asc", "-I", str(clean_run.can_log), "-O", str(asc), "vcan0"], check=True, timeout=60)
    lines = asc.read_text().splitlines()
    assert sum(line.startswith("date ") for line in lines) == 1, lines[:12]
    assert lines[0] == "date Thu Jan  1 00:00:00 2026"
    times = [float(line.split()[0]) for line in lines if line.startswith(" ") and "Rx" in line]
    assert len(times) == 200 and times[0] == 0.0 and times[-1] == pytest.approx(0.99)
    assert all(b >= a for a, b in zip(times, times[1:])) and len(set(times)) == 100


def test_bus_node_marks_sent_frames_tx_and_received_frames_rx():
    from scenarios.can.bus import BusConfig, BusNode, private_channel

    channel = private_channel()
    a, b = BusNode(BusConfig("virtual"), channel, "a"), BusNode(BusConfig("virtual"), channel, "b")
    try:
        sent = a.send(0x100, b"\x00" * 8, 0.0)
        assert sent.is_rx is False
        local = can.Message(arbitration_id=0x80, data=b"\x01" * 8, is_rx=False)  # as socketcan marks a local frame
        a.bus.send(local)
        got = b.drain() + b.collect({0x80}, time.perf_counter() + 0.1)
        assert [m.arbitration_id for m in got] == [0x100, 0x80] and all(m.is_rx for m in got)
    finally:
        a.close()
        b.close()


def test_node_can_log_marks_its_own_frames_t_and_received_frames_r(tmp_path):
    """A controller node on a virtual bus with a peer sending the sensor frame the way socketcan
    hands over a frame from another local socket (is_rx False)."""
    import plant_models
    from scenarios.can import database as can_database
    from scenarios.node import Node, NodeOptions

    plant_models.ensure_fmu("Pendulum")
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "node_dir"\ntask = "swing_up"\nduration = 1.5\n[plant]\nmodel = "pendulum"\n'
                        '[controller]\nkind = "pd"\nkp = [10.0, 2.0]\n')
    db = can_database.load()
    state = db.by_name["PendulumState"]
    channel = f"node-dir-{os.getpid()}"
    stop = threading.Event()

    def peer() -> None:
        bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        try:
            k = 0
            while not stop.is_set():
                payload = bytes([0, k % 15, 0, 0, 0, 0, 0, 0])  # direction only: CRC and values do not matter
                bus.send(can.Message(arbitration_id=state.frame_id, data=payload, is_extended_id=False, is_rx=False))
                k += 1
                time.sleep(0.01)
        finally:
            bus.shutdown()

    thread = threading.Thread(target=peer, daemon=True)
    thread.start()
    try:
        Node(NodeOptions(role="controller", scenario=str(scenario), interface="virtual", channel=channel,
                         out_dir=tmp_path / "ctrl")).run()
    finally:
        stop.set()
        thread.join(timeout=5)
    frames = list(can.CanutilsLogReader(str(tmp_path / "ctrl" / "can.log")))
    own = [f for f in frames if f.arbitration_id == db.by_name["PendulumCmd"].frame_id]
    received = [f for f in frames if f.arbitration_id == state.frame_id]
    assert own and received
    assert not any(f.is_rx for f in own), "the node's own frames must be T"
    assert all(f.is_rx for f in received), "the frames it received must be R"
    assert frames[0].timestamp >= CAN_LOG_ORIGIN


# -- /events ----------------------------------------------------------------------------------------
def test_a_clean_run_has_an_events_channel_with_a_start_event(clean_run):
    with open(clean_run.mcap, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        assert "/events" in topics
        logs = [m for _, _, m in reader.iter_messages(topics=["/events"])]
    assert len(logs) == 1 and logs[0].log_time == 0 and b"run_start" in logs[0].data
    assert clean_run.summary["events"] == {} and clean_run.events == []  # the start event is not counted
    report = mcap_tools.check(clean_run.mcap)
    assert report.ok and report.counts["/events"] == 1, report.problems


# -- unreadable and damaged inputs: one line, exit 2 (issue 25 item 8) -----------------------------
def _mpc_recording(path: Path, n: int = 400) -> None:
    """An MCAP file with a TOAST controller's /controller/internals rows (an MPC period every 5th)."""
    import json

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4096, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        sid = w.register_schema("toast.ControllerInternals", "jsonschema", b"{}")
        cid = w.register_channel("/controller/internals", "json", sid)
        for k in range(n):
            row = {"command": [0.1], "mode": 0, "u": [0.1 * (k % 7)], "mpc_updated": k % 5 == 0,
                   "x0_star": [0.01 * k, 0.0], "u0_star": [0.1], "x1_star": [0.01 * k, 0.1], "K": [1.0, 2.0]}
            w.add_message(cid, k * 10_000_000, json.dumps(row).encode(), k * 10_000_000)
        w.finish()


@pytest.mark.parametrize("damage", ["not_mcap", "truncated", "empty"])
def test_linearisation_of_a_damaged_file_is_one_line(tmp_path, damage):
    """`toast mcap linearisation` read the file with the mcap reader: a traceback (struct.error,
    RecordLengthLimitExceeded) where `check` and `recover` name the problem in one line."""
    good = tmp_path / "good.mcap"
    _mpc_recording(good)
    assert mcap_tools.mpc_periods(good).t.shape == (80,)
    bad = tmp_path / "bad.mcap"
    raw = good.read_bytes()
    bad.write_bytes({"not_mcap": b"hello, not a recording\n" * 50, "truncated": raw[: len(raw) // 2],
                     "empty": b""}[damage])
    model = REPO / "scenarios" / "library" / "models" / "vehicle_mlp.pt"
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcap", "linearisation", str(bad), "--model",
                           str(model)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.startswith(f"toast mcap: error: {bad}: ") and proc.stderr.count("\n") == 1, proc.stderr
    assert ("not an MCAP file" if damage != "truncated" else "toast mcap recover") in proc.stderr


@pytest.mark.parametrize("action", ["check", "recover", "linearisation"])
def test_a_file_that_cannot_be_read_is_one_line(tmp_path, action):
    """/proc/self/mem is a regular file whose first bytes cannot be read (EIO): `check` gave an
    OSError traceback."""
    extra = {"recover": ["-o", str(tmp_path / "out.mcap")], "linearisation": ["--model", "m.pt"]}.get(action, [])
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcap", action, "/proc/self/mem", *extra], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr == "toast mcap: error: /proc/self/mem: cannot read it: Input/output error\n", proc.stderr
    assert not (tmp_path / "out.mcap").exists()
