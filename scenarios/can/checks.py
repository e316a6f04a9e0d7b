"""Reusable CAN-level assertions on a run recording (read back from run.mcap, not from the engine).

For users' SIL tests:
    rec = CanRecording.load(result.mcap)
    assert_cycle_times(rec, tolerance=0.01)   # per id mean within 1 % of GenMsgCycleTime
    assert_e2e_continuity(rec)                # every CRC valid, every counter +1 (mod 16)
    assert_no_timeouts(rec)                   # no gap of timeout_cycles cycles or more
Each raises AssertionError with the message id and simulated time of the first violation.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader

from scenarios.can import database as can_database, e2e
from scenarios.can.database import CanDatabase


@dataclass
class CanRecording:
    """The /can/frames topic of a recording: per frame id, times (s) and payloads."""

    path: Path
    times: dict[int, list[float]] = field(default_factory=dict)
    payloads: dict[int, list[bytes]] = field(default_factory=dict)
    db: CanDatabase = field(default_factory=can_database.load)

    @classmethod
    def load(cls, path: Path | str, db: CanDatabase | None = None) -> "CanRecording":
        rec = cls(Path(path), db=db or can_database.load())
        with open(path, "rb") as f:
            for _, _, msg in make_reader(f, validate_crcs=True).iter_messages(topics=["/can/frames"]):
                frame = json.loads(msg.data)
                rec.times.setdefault(frame["id"], []).append(msg.log_time / 1e9)
                rec.payloads.setdefault(frame["id"], []).append(bytes.fromhex(frame["data"]))
        return rec


def assert_cycle_times(rec: CanRecording, tolerance: float = 0.01, max_factor: float | None = None) -> None:
    """Each DBC frame id's mean cycle within `tolerance` (relative) of its GenMsgCycleTime, and
    (if given) its max interval at most `max_factor` cycles."""
    assert rec.times, f"{rec.path}: no CAN frames recorded"
    for fid, ts in rec.times.items():
        spec = rec.db.by_id.get(fid)
        assert spec is not None, f"{rec.path}: frame id 0x{fid:X} is not in {rec.db.path.name}"
        assert len(ts) >= 2, f"{spec.name}: only {len(ts)} frame(s), no cycle to measure"
        gaps = [b - a for a, b in zip(ts, ts[1:])]
        mean = sum(gaps) / len(gaps)
        assert abs(mean - spec.cycle_s) <= tolerance * spec.cycle_s, (
            f"{spec.name}: mean cycle {mean * 1000:.3f} ms, DBC says {spec.cycle_s * 1000:g} ms (tolerance {tolerance:.1%})")
        if max_factor is not None:
            worst = max(gaps)
            at = ts[gaps.index(worst) + 1]
            assert worst <= max_factor * spec.cycle_s + 1e-9, (
                f"{spec.name}: interval of {worst * 1000:.1f} ms ending at t = {at:.3f} s exceeds {max_factor:g} cycles")


def assert_e2e_continuity(rec: CanRecording) -> None:
    """Every frame's profile 2 CRC valid and every alive counter exactly one after the previous."""
    for fid, payloads in rec.payloads.items():
        spec = rec.db.by_id.get(fid)
        assert spec is not None, f"{rec.path}: frame id 0x{fid:X} is not in {rec.db.path.name}"
        prev = None
        for t, p in zip(rec.times[fid], payloads):
            assert e2e.crc_ok(p, spec.data_id), f"{spec.name}: CRC error at t = {t:.3f} s (payload {p.hex()})"
            c = e2e.counter_of(p)
            if prev is not None:
                assert e2e.counter_delta(prev, c) == 1, f"{spec.name}: counter {prev} -> {c} at t = {t:.3f} s"
            prev = c


def assert_no_timeouts(rec: CanRecording, timeout_cycles: int = 10, until: float | None = None) -> None:
    """No id silent for timeout_cycles of its cycles or more (also at the end, up to `until`)."""
    for fid, ts in rec.times.items():
        spec = rec.db.by_id[fid]
        limit = timeout_cycles * spec.cycle_s
        ends = ts + ([until] if until is not None else [])
        for a, b in zip(ends, ends[1:]):
            assert b - a < limit - 1e-9, f"{spec.name}: no frame from t = {a:.3f} s to {b:.3f} s (timeout {limit * 1000:g} ms)"
