"""Validate and recover run recordings with the mcap library (the `mcap` CLI is not installable here).

check: every record read back with CRC validation (chunks, data section, attachments), the summary
present, its per-channel message counts equal to what the file holds, and the per-step topics
holding one message per simulated step (the run's `steps` metadata).
recover: stream a truncated or damaged file up to the first unreadable record and write a new,
finished file with every complete chunk's messages, the schemas, channels, attachments and metadata.
"""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
import numpy as np

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

PER_STEP_TOPICS = ("/plant/truth", "/controller/internals")


@dataclass
class CheckReport:
    path: Path
    problems: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)  # messages per topic, as read
    chunks: int = 0
    attachments: list[str] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    has_summary: bool = False

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        return {"path": str(self.path), "ok": self.ok, "problems": self.problems, "counts": self.counts,
                "chunks": self.chunks, "attachments": self.attachments, "has_summary": self.has_summary}


def _stream(path: Path, problems: list[str]):
    """Records of a file in order, CRCs validated; each Chunk is yielded, then its records.

    Reading stops at the first record that cannot be read (truncation, CRC mismatch), which is
    reported in `problems`; a chunk's records are yielded only when the whole chunk was read."""
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)
                    yield record
                    yield from inner
                else:
                    yield record
        except Exception as exc:  # truncated or corrupt: report where reading stopped
            problems.append(f"unreadable after byte {f.tell()}: {type(exc).__name__}: {exc}")


def check(path: Path) -> CheckReport:
    path = Path(path)
    report = CheckReport(path)
    channels: dict[int, str] = {}
    counts: Counter[str] = Counter()
    stats: Statistics | None = None
    data_end = footer = False
    for record in _stream(path, report.problems):
        if isinstance(record, Chunk):
            report.chunks += 1
        elif isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, Message):
            counts[channels.get(record.channel_id, f"<channel {record.channel_id}>")] += 1
        elif isinstance(record, Attachment):
            report.attachments.append(record.name)
        elif isinstance(record, Metadata):
            report.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Statistics):
            stats = record
        elif isinstance(record, DataEnd):
            data_end = True
        elif isinstance(record, Footer):
            footer = True
    report.counts = dict(sorted(counts.items()))
    if not (data_end and footer):
        report.problems.append("file is not finished (no data end / footer): run `toast mcap recover`")
    if stats is None:
        report.problems.append("no summary statistics")
    else:
        report.has_summary = True
        for cid, n in stats.channel_message_counts.items():
            topic = channels.get(cid, f"<channel {cid}>")
            if counts.get(topic, 0) != n:
                report.problems.append(f"{topic}: summary says {n} messages, file holds {counts.get(topic, 0)}")
    if report.has_summary:  # the seeking reader too: index and summary agree with the data
        try:
            with open(path, "rb") as f:
                n_indexed = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
            if n_indexed != sum(counts.values()):
                report.problems.append(f"index holds {n_indexed} messages, data section {sum(counts.values())}")
        except Exception as exc:
            report.problems.append(f"indexed read failed: {type(exc).__name__}: {exc}")
    if report.has_summary:
        report.problems += _attachment_crc_problems(path)
    # the steps actually run (run_end, written at close) over the planned ones (run, written at the start)
    run = {**report.metadata.get("run", {}), **report.metadata.get("run_end", {})}
    if "steps" in run and not report.problems:
        steps = int(run["steps"])
        for topic in PER_STEP_TOPICS:
            if report.counts.get(topic, 0) != steps:
                report.problems.append(f"{topic}: {report.counts.get(topic, 0)} messages for {steps} steps")
    return report


def _attachment_crc_problems(path: Path) -> list[str]:
    """The mcap reader skips attachment CRCs; check them from the raw records via the index
    (CRC-32 over the record body after opcode and length, stored in its last 4 bytes)."""
    import struct
    import zlib

    problems = []
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
            for idx in (summary.attachment_indexes if summary else []):
                f.seek(idx.offset)
                raw = f.read(idx.length)
                stored = struct.unpack("<I", raw[-4:])[0]
                if stored != 0 and stored != zlib.crc32(raw[9:-4]):
                    problems.append(f"attachment {idx.name}: CRC mismatch")
    except Exception as exc:
        problems.append(f"attachments unreadable: {type(exc).__name__}: {exc}")
    return problems


def recover(src: Path, dst: Path, chunk_size: int = 131072) -> CheckReport:
    """Write every complete chunk of `src` (and the records before them) into a finished `dst`."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"{dst}: recover needs a different output file than its input")
    problems: list[str] = []
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    items: list = []  # Messages, Attachments, Metadata in file order
    for record in _stream(src, problems):
        if isinstance(record, Chunk):
            continue  # its records follow one by one
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, (Message, Attachment, Metadata)):
            items.append(record)
    with open(dst, "wb") as f:
        writer = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_data_crcs=True)
        writer.start(profile="", library="toast-sil recorder (recovered)")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for sid, s in schemas.items():
            schema_ids[sid] = writer.register_schema(s.name, s.encoding, s.data)
        for cid, c in channels.items():
            channel_ids[cid] = writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                                       dict(c.metadata))
        for item in items:
            if isinstance(item, Message):
                if item.channel_id in channel_ids:
                    writer.add_message(channel_ids[item.channel_id], item.log_time, item.data, item.publish_time,
                                       item.sequence)
            elif isinstance(item, Attachment):
                writer.add_attachment(item.create_time, item.log_time, item.name, item.media_type, item.data)
            else:
                writer.add_metadata(item.name, dict(item.metadata))
        writer.add_metadata("recovery", {"source": src.name, "stopped_at": problems[0] if problems else "end of file"})
        writer.finish()
    report = check(dst)
    report.problems = [p for p in report.problems if not p.endswith("steps")]  # a cut run has fewer steps
    return report


def describe(report: CheckReport) -> str:
    lines = [f"{report.path}: {'OK' if report.ok else 'PROBLEMS'} ({report.chunks} chunks, "
             f"{sum(report.counts.values())} messages, attachments: {', '.join(report.attachments) or 'none'})"]
    lines += [f"  {topic}: {n}" for topic, n in report.counts.items()]
    lines += [f"  problem: {p}" for p in report.problems]
    return "\n".join(lines)


def to_json(report: CheckReport) -> str:
    return json.dumps(report.as_dict(), indent=2, sort_keys=True)


@dataclass
class MpcPeriods:
    """What the controller logged at its MPC instants (one row each): the state it planned from,
    its first action, its prediction x1*, and the mean action it applied over the period."""

    t: np.ndarray  # [N]
    x0_star: np.ndarray  # [N, n]
    u0_star: np.ndarray  # [N, m]
    x1_star: np.ndarray  # [N, n]
    applied: np.ndarray  # [N, m]
    K: np.ndarray  # [N, m * n]


def mpc_periods(path: Path) -> MpcPeriods:
    """The MPC periods of a run from its `/controller/internals` topic (a TOAST-family controller).

    A reset (a vehicle put back on the start line) starts a new episode: the periods of every
    episode are returned in order; ``t`` tells them apart."""
    import json

    from mcap.reader import make_reader

    rows: list[dict] = []
    sums: list[np.ndarray] = []
    counts: list[int] = []
    with open(path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/controller/internals"]):
            v = json.loads(msg.data)
            if "mpc_updated" not in v:
                raise ValueError(f"{path}: /controller/internals has no MPC fields (controller without SMPPI?)")
            if v["mpc_updated"]:
                rows.append({"t": msg.log_time / 1e9, **{k: v[k] for k in ("x0_star", "u0_star", "x1_star", "K")}})
                sums.append(np.zeros(len(v["u"])))
                counts.append(0)
            if rows and v.get("u") is not None and all(isinstance(q, (int, float)) for q in v["u"]):
                sums[-1] += np.asarray(v["u"], dtype=float)
                counts[-1] += 1
    if not rows:
        raise ValueError(f"{path}: no MPC periods recorded")
    arr = lambda k: np.asarray([r[k] for r in rows], dtype=float)  # noqa: E731
    applied = np.asarray([s / max(c, 1) for s, c in zip(sums, counts)])
    return MpcPeriods(arr("t"), arr("x0_star"), arr("u0_star"), arr("x1_star"), applied, arr("K"))
