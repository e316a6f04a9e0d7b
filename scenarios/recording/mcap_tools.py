"""Validate and recover run recordings with the mcap library (the `mcap` CLI is not installable here).

check: every record read back with CRC validation (the data section, each chunk, each attachment),
then the summary section against the data: the summary CRC (the footer's summary_crc) and the
footer's offsets, the schemas and channels, the statistics (counts per channel, time range, record
counts), the chunk indexes (offsets, lengths, sizes, time ranges, message index offsets), the
message indexes after each chunk (every message's log time and offset), the attachment and metadata
indexes and the summary offsets; an indexed read back; the per-step topics holding one message
per simulated step (the run's `steps` metadata). One pass over the file, one chunk in memory.
recover: stream a truncated or damaged file up to the first unreadable record and write a new,
finished file with every complete chunk's messages, the schemas, channels, attachments and
metadata, one chunk at a time; an input that is not MCAP is refused (NotMcapError).
"""
from __future__ import annotations

import dataclasses
import io
import json
import os
import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message,
                          MessageIndex, Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)
from mcap.stream_reader import get_chunk_data_stream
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


MAGIC = b"\x89MCAP0\r\n"
_PREFIX = struct.Struct("<BQ")  # a record's opcode and body length
_FOOTER_BODY = 8 + 8 + 4  # summary_start, summary_offset_start, summary_crc
_TOP_LEVEL = {
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
    Opcode.MESSAGE: Message, Opcode.CHUNK: Chunk, Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT: Attachment, Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.STATISTICS: Statistics, Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset, Opcode.DATA_END: DataEnd,
}
_IN_CHUNK = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.MESSAGE: Message}


class NotMcapError(ValueError):
    """The input does not start with the MCAP magic: nothing in it can be read or recovered."""


@dataclass
class _Item:
    """One record with where it lies: ``offset`` and ``length`` (opcode, length prefix and body) in
    the file, or in its chunk's decompressed records when ``in_chunk``."""

    record: Any
    opcode: int
    offset: int
    length: int
    in_chunk: bool = False


def _parse(opcode: int, body: bytes, classes: dict) -> Any:
    cls = classes.get(opcode)
    if cls is None:
        return None  # an unknown record type is skipped, as the format allows
    stream = ReadDataStream(io.BytesIO(body))
    record = cls.read(stream, len(body)) if cls is Message else cls.read(stream)
    if stream.count != len(body):
        raise ValueError(f"{cls.__name__} record: {len(body)} bytes long, its fields take {stream.count}")
    return record


def _chunk_items(chunk: Chunk) -> list[_Item]:
    """The records of one chunk (its CRC validated), with their offsets in the decompressed data."""
    data = get_chunk_data_stream(chunk, validate_crc=True)[0].read(chunk.uncompressed_size)
    if len(data) != chunk.uncompressed_size:
        raise ValueError(f"chunk holds {len(data)} bytes, its header says {chunk.uncompressed_size}")
    items, at = [], 0
    while at < len(data):
        if at + 9 > len(data):
            raise ValueError("chunk ends inside a record header")
        opcode, length = _PREFIX.unpack_from(data, at)
        if at + 9 + length > len(data):
            raise ValueError(f"chunk record at {at} runs past the chunk's end")
        items.append(_Item(_parse(opcode, data[at + 9: at + 9 + length], _IN_CHUNK), opcode, at, 9 + length, True))
        at += 9 + length
    return items


def _walk(path: Path, problems: list[str]) -> Iterator[_Item]:
    """Every record of a file in order with its place, CRCs validated: the data section's, each
    chunk's (a Chunk is yielded, then its records), each attachment's. The summary section and the
    footer are yielded too (they follow the DataEnd record).

    Reading stops at the first record that cannot be read (truncation, CRC mismatch, a length
    running past the end), reported in `problems`; a chunk's records are yielded only when the
    whole chunk was read. A file without the MCAP magic yields nothing ("not an MCAP file")."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        try:
            head = f.read(len(MAGIC))
        except OSError as exc:  # a file that cannot be read at all (/proc/self/mem: EIO)
            problems.append(f"cannot read it: {exc.strerror or exc}")
            return
        if head != MAGIC:
            problems.append("not an MCAP file (no MCAP magic at its start)")
            return
        crc = zlib.crc32(head)  # the data section's: every byte before the DataEnd record
        offset, in_data = len(MAGIC), True
        try:
            while True:
                prefix = f.read(9)
                if len(prefix) < 9:
                    raise EOFError("the file ends without a footer" if not prefix else "the file ends inside a record")
                opcode, length = _PREFIX.unpack(prefix)
                if offset + 9 + length > size:
                    raise EOFError(f"a record of {length} bytes runs past the end of the file")
                body = f.read(length)
                if opcode == Opcode.DATA_END:
                    in_data = False
                    stored = DataEnd.read(ReadDataStream(io.BytesIO(body))).data_section_crc
                    if stored not in (0, crc):
                        problems.append(f"data section: CRC mismatch (stored {stored:#010x}, computed {crc:#010x})")
                elif in_data:
                    crc = zlib.crc32(body, zlib.crc32(prefix, crc))
                record = _parse(opcode, body, _TOP_LEVEL)
                if opcode == Opcode.ATTACHMENT:
                    stored = struct.unpack_from("<I", body, len(body) - 4)[0]
                    if stored not in (0, zlib.crc32(body[:-4])):
                        problems.append(f"attachment {record.name}: CRC mismatch")
                inner = _chunk_items(record) if opcode == Opcode.CHUNK else []
                yield _Item(record, opcode, offset, 9 + length)
                yield from inner
                offset += 9 + length
                if opcode == Opcode.FOOTER:
                    if f.read(len(MAGIC) + 1) != MAGIC:
                        problems.append("the file does not end with the MCAP magic after its footer")
                    return
        except Exception as exc:  # truncated or corrupt: report where reading stopped
            problems.append(f"unreadable after byte {offset}: {type(exc).__name__}: {exc}")


@dataclass
class _ChunkFacts:
    item: _Item  # its record without the compressed data (check holds one of these per chunk)
    compressed_size: int
    times: dict[int, list[tuple[int, int]]] | None = field(default_factory=dict)  # channel -> (log time, offset)
    indexes: list[_Item] = field(default_factory=list)  # the MessageIndex records after the chunk
    first: int | None = None  # log time range of its messages (set by close)
    last: int | None = None

    def close(self, k: int, problems: list[str]) -> None:
        """Compare the message indexes that followed the chunk with its messages, then drop the
        per-message list (check holds one chunk's worth of them at a time)."""
        if self.times is None:
            return
        all_times = [t for ts in self.times.values() for t, _ in ts]
        self.first, self.last = (min(all_times), max(all_times)) if all_times else (None, None)
        indexed = {i.record.channel_id: sorted(i.record.records) for i in self.indexes}
        held = {cid: sorted(ts) for cid, ts in self.times.items()}
        if indexed != held:
            bad = sorted(cid for cid in set(indexed) | set(held) if indexed.get(cid) != held.get(cid))
            problems.append(f"chunk {k}: its message indexes disagree with its messages (channels {bad})")
        self.times = None
        self.indexes = [_Item(MessageIndex(i.record.channel_id, []), i.opcode, i.offset, i.length) for i in self.indexes]


def check(path: Path) -> CheckReport:
    path = Path(path)
    report = CheckReport(path)
    problems = report.problems
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    per_channel: Counter[int] = Counter()
    times: list[int] = []  # first and last log time seen, extended as messages come
    chunks: list[_ChunkFacts] = []
    attachments: list[_Item] = []
    metadata: list[_Item] = []
    summary: list[_Item] = []
    footer: _Item | None = None
    data_end: _Item | None = None
    for item in _walk(path, problems):
        rec = item.record
        if data_end is not None:  # the summary section, then the footer
            if item.opcode == Opcode.FOOTER:
                footer = item
            else:
                summary.append(item)
            continue
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            per_channel[rec.channel_id] += 1
            times[:] = [min(times[0], rec.log_time), max(times[1], rec.log_time)] if times else [rec.log_time] * 2
            if item.in_chunk:
                chunks[-1].times.setdefault(rec.channel_id, []).append((rec.log_time, item.offset))
        elif isinstance(rec, Chunk):
            if chunks:
                chunks[-1].close(len(chunks) - 1, problems)
            chunks.append(_ChunkFacts(_Item(dataclasses.replace(rec, data=b""), item.opcode, item.offset, item.length),
                                      len(rec.data)))
        elif isinstance(rec, MessageIndex):
            if chunks:
                chunks[-1].indexes.append(item)
            else:
                problems.append(f"message index at byte {item.offset} before any chunk")
        elif isinstance(rec, Attachment):
            attachments.append(item)
            report.attachments.append(rec.name)
        elif isinstance(rec, Metadata):
            metadata.append(item)
            report.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, DataEnd):
            data_end = item
    if chunks:
        chunks[-1].close(len(chunks) - 1, problems)
    report.chunks = len(chunks)
    topic = lambda cid: channels[cid].topic if cid in channels else f"<channel {cid}>"  # noqa: E731
    report.counts = dict(sorted((topic(cid), n) for cid, n in per_channel.items()))
    if data_end is None or footer is None:
        problems.append("file is not finished (no data end / footer): run `toast mcap recover`")
    else:
        problems += _summary_problems(path, footer, summary, schemas, channels, per_channel, times, chunks,
                                      attachments, metadata)
    stats = [i.record for i in summary if isinstance(i.record, Statistics)]
    if not stats:
        problems.append("no summary statistics")
    report.has_summary = bool(stats)
    if report.has_summary and not problems:  # the seeking reader too: what a viewer reads through the index
        try:
            with open(path, "rb") as f:
                n_indexed = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
            if n_indexed != sum(per_channel.values()):
                problems.append(f"summary: the index reads {n_indexed} messages, the data section holds "
                                f"{sum(per_channel.values())}")
        except Exception as exc:
            problems.append(f"summary: indexed read failed: {type(exc).__name__}: {exc}")
    # the steps actually run (run_end, written at close) over the planned ones (run, written at the
    # start); in a recovered file the whole steps it holds (recovery, written by recover)
    recovered = {k: v for k, v in report.metadata.get("recovery", {}).items() if k == "steps"}
    run = {**report.metadata.get("run", {}), **report.metadata.get("run_end", {}), **recovered}
    if "steps" in run and not problems:
        steps = int(run["steps"])
        for name in PER_STEP_TOPICS:
            if report.counts.get(name, 0) != steps:
                problems.append(f"{name}: {report.counts.get(name, 0)} messages for {steps} steps")
    return report


def _summary_problems(path: Path, footer: _Item, summary: list[_Item], schemas: dict[int, Schema],
                      channels: dict[int, Channel], per_channel: Counter, times: list[int],
                      chunks: list[_ChunkFacts], attachments: list[_Item], metadata: list[_Item]) -> list[str]:
    """The footer and the summary section against the data: the summary CRC, the footer's offsets,
    the schemas and channels, the statistics, the chunk indexes and the message indexes after each
    chunk (counts per channel, time ranges, offsets), the attachment and metadata indexes and the
    summary offsets. Each disagreement is one problem, prefixed "summary:"."""
    out: list[str] = []
    f: Footer = footer.record
    start = summary[0].offset if summary else 0
    if f.summary_start != start:
        out.append(f"summary: the footer puts the summary at byte {f.summary_start}, it starts at {start}")
    offsets = [i for i in summary if i.opcode == Opcode.SUMMARY_OFFSET]
    if f.summary_offset_start != (offsets[0].offset if offsets else 0):
        out.append(f"summary: the footer puts the summary offsets at byte {f.summary_offset_start}, "
                   f"they start at {offsets[0].offset if offsets else 0}")
    if summary and f.summary_crc != 0:
        with open(path, "rb") as fh:
            fh.seek(start)
            crc = zlib.crc32(fh.read(footer.offset + 9 + _FOOTER_BODY - 4 - start))
        if crc != f.summary_crc:
            out.append(f"summary: CRC mismatch (footer says {f.summary_crc:#010x}, computed {crc:#010x})")
    if not summary:
        return out
    of = lambda cls: [i.record for i in summary if isinstance(i.record, cls)]  # noqa: E731
    s_schemas, s_channels = {s.id: s for s in of(Schema)}, {c.id: c for c in of(Channel)}
    if s_schemas != schemas:
        out.append(f"summary: its schemas {sorted(s_schemas)} differ from the data's {sorted(schemas)}")
    if s_channels != channels:
        out.append(f"summary: its channels {sorted(s_channels)} differ from the data's {sorted(channels)}")
    stats = of(Statistics)
    if len(stats) > 1:
        out.append(f"summary: {len(stats)} statistics records")
    for st in stats[:1]:
        want = {"message_count": sum(per_channel.values()), "schema_count": len(schemas),
                "channel_count": len(channels), "attachment_count": len(attachments),
                "metadata_count": len(metadata), "chunk_count": len(chunks),
                "message_start_time": times[0] if times else 0, "message_end_time": times[1] if times else 0}
        for key, value in want.items():
            if getattr(st, key) != value:
                out.append(f"summary: statistics {key} = {getattr(st, key)}, the data has {value}")
        stated = {cid: n for cid, n in st.channel_message_counts.items() if n}
        for cid in sorted(set(stated) | set(per_channel)):
            if stated.get(cid, 0) != per_channel.get(cid, 0):
                name = channels[cid].topic if cid in channels else f"<channel {cid}>"
                out.append(f"{name}: summary statistics say {stated.get(cid, 0)} messages, "
                           f"the file holds {per_channel.get(cid, 0)}")
        for cid in set(st.channel_message_counts) - set(channels):
            out.append(f"summary: statistics count messages of channel {cid}, which the file does not have")
    indexes = of(ChunkIndex)
    if len(indexes) != len(chunks):
        out.append(f"summary: {len(indexes)} chunk indexes for {len(chunks)} chunks")
    for k, (ci, c) in enumerate(zip(indexes, chunks)):
        ch: Chunk = c.item.record
        if c.first is not None and (ch.message_start_time, ch.message_end_time) != (c.first, c.last):
            out.append(f"chunk {k}: says messages from {ch.message_start_time} to {ch.message_end_time} ns, "
                       f"holds {c.first} to {c.last}")
        want = ChunkIndex(chunk_length=c.item.length, chunk_start_offset=c.item.offset, compression=ch.compression,
                          compressed_size=c.compressed_size, message_end_time=ch.message_end_time,
                          message_index_length=sum(i.length for i in c.indexes),
                          message_index_offsets={i.record.channel_id: i.offset for i in c.indexes},
                          message_start_time=ch.message_start_time, uncompressed_size=ch.uncompressed_size)
        if ci != want:
            diff = [n for n in want.__dataclass_fields__ if getattr(ci, n) != getattr(want, n)]
            out.append(f"summary: chunk index {k} disagrees with the chunk at byte {c.item.offset} ({', '.join(diff)})")
    a_want = [AttachmentIndex(offset=i.offset, length=i.length, log_time=i.record.log_time,
                              create_time=i.record.create_time, data_size=len(i.record.data), name=i.record.name,
                              media_type=i.record.media_type) for i in attachments]
    if of(AttachmentIndex) != a_want:
        out.append("summary: the attachment indexes disagree with the attachments")
    m_want = [MetadataIndex(offset=i.offset, length=i.length, name=i.record.name) for i in metadata]
    if of(MetadataIndex) != m_want:
        out.append("summary: the metadata indexes disagree with the metadata records")
    groups: list[SummaryOffset] = []
    for i in summary:
        if i.opcode == Opcode.SUMMARY_OFFSET:
            continue
        if groups and groups[-1].group_opcode == i.opcode and groups[-1].group_start + groups[-1].group_length == i.offset:
            groups[-1].group_length += i.length
        else:
            groups.append(SummaryOffset(group_opcode=i.opcode, group_start=i.offset, group_length=i.length))
    if offsets and _nonempty_offsets([i.record for i in offsets], start) != groups:
        out.append("summary: the summary offsets disagree with the summary's record groups")
    return out


def _nonempty_offsets(offsets: list[SummaryOffset], summary_start: int) -> list[SummaryOffset]:
    """The summary offsets without the empty groups the mcap library's writer states for a kind of
    record the file has none of (a recovered run killed before its first chunk: no chunk index),
    each at the end of the group before it, where its records would have been. An empty group
    anywhere else is kept, so it disagrees with the groups found."""
    out, end = [], summary_start
    for o in offsets:
        if o.group_length == 0 and o.group_start == end:
            continue
        out.append(o)
        end = o.group_start + o.group_length
    return out


def recover(src: Path, dst: Path, chunk_size: int = 131072) -> CheckReport:
    """Write every complete chunk of `src` (and the records before them) into a finished `dst`,
    streaming: one chunk of `src` is in memory at a time (the writer holds one chunk of `dst`).
    A chunk that filled up can end inside a step (its /plant/truth written, its
    /controller/internals in the lost chunk): the messages from there on are left out, so `dst`
    holds whole steps only, and its ``recovery`` metadata says how many (``steps``; `check` counts
    the per-step topics against it). So `check` passes on every file recover writes, a run killed
    at any moment included. Raises NotMcapError when `src` is not an MCAP file (nothing is written)."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"{dst}: recover needs a different output file than its input")
    with open(src, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise NotMcapError(f"{src}: not an MCAP file (no MCAP magic at its start)")
    problems: list[str] = []
    with open(dst, "wb") as f:
        writer = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_data_crcs=True)
        writer.start(profile="", library="toast-sil recorder (recovered)")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        steps = _WholeSteps(writer)
        run_steps = False  # a run recording (its `run` metadata plans a number of steps)
        for item in _walk(src, problems):
            rec = item.record
            if isinstance(rec, Schema) and rec.id not in schema_ids:
                schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channel_ids:
                channel_ids[rec.id] = writer.register_channel(rec.topic, rec.message_encoding,
                                                              schema_ids.get(rec.schema_id, 0), dict(rec.metadata))
                steps.channel(rec.topic, channel_ids[rec.id])
            elif isinstance(rec, Message):
                if rec.channel_id in channel_ids:
                    steps.add(channel_ids[rec.channel_id], rec)
            elif isinstance(rec, Attachment):
                writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            elif isinstance(rec, Metadata):
                writer.add_metadata(rec.name, dict(rec.metadata))
                run_steps = run_steps or (rec.name == "run" and "steps" in rec.metadata)
            elif isinstance(rec, DataEnd):
                break  # the summary of a finished input is rebuilt by the writer
        left_out = steps.end()
        info = {"source": src.name, "stopped_at": problems[0] if problems else "end of file"}
        if run_steps or steps.counts != [0, 0] or left_out:
            info.update(steps=str(steps.counts[0]), left_out_messages=str(left_out))
        writer.add_metadata("recovery", info)
        writer.finish()
    return check(dst)


class _WholeSteps:
    """recover's messages to the writer, held back from a step's first per-step message
    (PER_STEP_TOPICS) until its last: the messages still held at the end belong to a step the cut
    ended inside and are left out. A file whose per-step topics drift more than one message apart
    (not a one-message-per-step recording) is written as it is, nothing held."""

    def __init__(self, writer: Writer):
        self.writer = writer
        self.per_step: dict[int, int] = {}  # output channel id -> index in PER_STEP_TOPICS
        self.counts = [0, 0]  # per-step messages written
        self._seen = [0, 0]
        self._held: list[tuple[int, Message]] = []
        self._whole = True

    def channel(self, topic: str, channel_id: int) -> None:
        if topic in PER_STEP_TOPICS:
            self.per_step[channel_id] = PER_STEP_TOPICS.index(topic)

    def add(self, channel_id: int, rec: Message) -> None:
        i = self.per_step.get(channel_id)
        if i is not None:
            self._seen[i] += 1
        self._held.append((channel_id, rec))
        apart = abs(self._seen[0] - self._seen[1])
        if apart == 0 or apart > 1 or not self._whole:
            self._whole = self._whole and apart <= 1
            self._write()

    def _write(self) -> None:
        for channel_id, rec in self._held:
            self.writer.add_message(channel_id, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            i = self.per_step.get(channel_id)
            if i is not None:
                self.counts[i] += 1
        self._held.clear()

    def end(self) -> int:
        """The number of messages left out (those of the step the file ends inside)."""
        n = len(self._held)
        self._held.clear()
        return n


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
    rows: list[dict] = []
    sums: list[np.ndarray] = []
    counts: list[int] = []
    problems: list[str] = []
    topics: dict[int, str] = {}
    # streamed by _walk (CRCs validated, one chunk in memory), so a file that is not MCAP, is cut
    # short or damaged is named in one line, as `toast mcap check` names it, not a reader's traceback
    for item in _walk(Path(path), problems):
        rec = item.record
        if isinstance(rec, Channel):
            topics[rec.id] = rec.topic
        elif isinstance(rec, DataEnd):
            break
        elif isinstance(rec, Message) and topics.get(rec.channel_id) == "/controller/internals":
            try:
                v = json.loads(rec.data)
            except ValueError as exc:
                raise ValueError(f"/controller/internals at {rec.log_time / 1e9:.3f} s: not JSON ({exc})") from None
            if not isinstance(v, dict) or "mpc_updated" not in v:
                raise ValueError("/controller/internals has no MPC fields (controller without SMPPI?)")
            try:
                if v["mpc_updated"]:
                    rows.append({"t": rec.log_time / 1e9, **{k: v[k] for k in ("x0_star", "u0_star", "x1_star", "K")}})
                    sums.append(np.zeros(len(v["u"])))
                    counts.append(0)
                if rows and v.get("u") is not None and all(isinstance(q, (int, float)) for q in v["u"]):
                    sums[-1] += np.asarray(v["u"], dtype=float)
                    counts[-1] += 1
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"/controller/internals at {rec.log_time / 1e9:.3f} s: not a TOAST controller's "
                                 f"row ({type(exc).__name__}: {exc})") from None
    if problems:  # a damaged MCAP file can be recovered; a file that is not one cannot
        hint = "" if problems[0].startswith(("not an MCAP file", "cannot read it")) else \
            " (`toast mcap check` tells more; `toast mcap recover` writes a readable copy)"
        raise ValueError(problems[0] + hint)
    if not rows:
        raise ValueError("no MPC periods recorded")
    try:
        arr = lambda k: np.asarray([r[k] for r in rows], dtype=float)  # noqa: E731
        applied = np.asarray([s / max(c, 1) for s, c in zip(sums, counts)])
        return MpcPeriods(arr("t"), arr("x0_star"), arr("u0_star"), arr("x1_star"), applied, arr("K"))
    except (ValueError, TypeError) as exc:  # rows of different lengths or non-numbers
        raise ValueError(f"/controller/internals: the MPC rows do not form arrays ({exc})") from None
