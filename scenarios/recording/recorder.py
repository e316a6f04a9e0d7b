"""The run recording: one MCAP file Foxglove opens, plus a candump `can.log`.

Topics (schemas in docs/engine.md):
  /can/frames              toast.CanFrame (JSON): every frame on the bus, raw
  /can/decoded/<Message>   toast.can.<Message> (JSON): the frame's signals, counter, CRC verdict
  /plant/truth             toast.PlantTruth (JSON): FMU outputs and inputs, wind, per step
  /controller/internals    toast.ControllerInternals (JSON): command, mode, controller internals
  /events                  foxglove.Log (protobuf): a run_start event at t = 0, then supervision,
                           fault and fallback events
  /scene                   foxglove.SceneUpdate (protobuf): the plant drawn in 3D
  /tf                      foxglove.FrameTransform (protobuf): the plant's moving frames
Every log and publish time is simulated time (ns), so the file is reproducible byte for byte;
wall-clock figures go to summary.json only. A chunk is written out whenever it fills (chunk_size)
and at every flush period of simulated time (the engine calls flush()), so a crash loses at most
the chunk in progress.
"""
from __future__ import annotations

import json
import math
from operator import itemgetter
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import can
import foxglove
import foxglove.channels as fc
import foxglove.messages as fg
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from scenarios.can.database import CanDatabase, MessageSpec
from scenarios.events import Event
from scenarios.recording.candump import CandumpWriter
from scenarios.recording.number_text import FlatDictJson, number_texts

if TYPE_CHECKING:
    from scenarios.metrics import CycleStats

MCAP_ZSTD_LEVEL = 1  # run.mcap's chunk compression level
CAN_LOG_CHANNEL = "vcan0"  # candump channel name written to can.log (stable across runs)
# can.log's timestamps: this fixed origin plus the recorded time (simulated time in the engine, the
# node's elapsed time in node mode), so a run's can.log stays byte-identical and can-utils sees
# epoch-like times (log2asc takes a zero first timestamp for "no start yet").
CAN_LOG_ORIGIN = 1767225600.0  # 2026-01-01T00:00:00Z

CAN_FRAME_SCHEMA = {
    "title": "toast.CanFrame",
    "description": "One classic CAN frame as seen on the bus (data as upper-case hex).",
    "type": "object",
    "properties": {
        "id": {"type": "integer", "description": "11-bit arbitration id"},
        "name": {"type": "string", "description": "DBC message name, '' if unknown"},
        "sender": {"type": "string", "description": "DBC transmitter node"},
        "dlc": {"type": "integer"},
        "data": {"type": "string", "description": "payload bytes, hex"},
    },
    "required": ["id", "dlc", "data"],
}
OPEN_OBJECT = {"type": "object", "additionalProperties": {"type": ["number", "array", "string", "boolean", "null"]}}
_STRICT_JSON = json.JSONEncoder(allow_nan=False)  # json.dumps' output, raising on NaN / inf


class _StrictJson:
    """``_STRICT_JSON.encode`` for a dict, through one C encoder made once: JSONEncoder.encode
    builds a new one on every call, which costs more than encoding a small dict. That encoder keeps
    no circular-reference markers (a dict per call, an entry per container: about 40 % of a small
    dict's encoding); a cycle then ends in RecursionError, and only then is the value encoded again
    by ``_STRICT_JSON`` itself, which names it as json.dumps does (ValueError). The bytes are the
    same: the markers only decide whether a cycle raises."""

    def __init__(self) -> None:
        e = _STRICT_JSON
        make = json.encoder.c_make_encoder
        self._c = None if make is None else make(
            None, e.default, json.encoder.encode_basestring_ascii, e.indent, e.key_separator, e.item_separator,
            e.sort_keys, e.skipkeys, e.allow_nan)

    def encode(self, values: dict) -> str:
        c = self._c
        if c is None:  # no C accelerator in this Python
            return _STRICT_JSON.encode(values)
        try:
            return "".join(c(values, 0))
        except RecursionError:  # a cycle (or nesting deeper than the recursion limit)
            return _STRICT_JSON.encode(values)


_LEVEL = {1: fg.LogLevel.Debug, 2: fg.LogLevel.Info, 3: fg.LogLevel.Warning, 4: fg.LogLevel.Error, 5: fg.LogLevel.Fatal}


def ns(t: float) -> int:
    """``int(round(t * 1e9))``; t * 1e9 is a float, rounded by float.__round__ itself (round()'s
    lookup of that method costs more than the rounding)."""
    return _fround(t * 1e9)


_fround = float.__round__


def _timestamp(t: float) -> fg.Timestamp:
    n = ns(t)
    return fg.Timestamp(n // 1_000_000_000, n % 1_000_000_000)


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


def json_safe(value: Any) -> Any:
    """NaN/inf become null (JSON has no NaN; Foxglove would reject the message)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    return value


def decoded_template(spec: MessageSpec) -> tuple[tuple[str, ...], str] | None:
    """The /can/decoded JSON of a message as a format string: the signal names (without the CRC)
    and ``json.dumps`` of the body with ``%r`` for each value and ``%s`` for crc_ok. Only for a
    compiled message: its values are ints or finite floats (integer raw x scale + offset), whose
    ``repr`` is what json.dumps writes; None otherwise (the body goes through json.dumps)."""
    if spec.codec is None:
        return None
    names = tuple(s.name for s in spec.codec.signals if s.name != "CRC")
    fields = "".join(json.dumps(n).replace("%", "%%") + ": %r, " for n in names)
    return names, "{" + fields + '"crc_ok": %s}'


class JsonRow:
    """``json.dumps(dict(zip(names, values)))`` for a fixed list of unique names and float values,
    as one format string (a step's plant truth): the values' texts from :func:`number_texts` (one
    call instead of a ``repr`` per value), else each value's ``%r``; values that are not finite go
    through json.dumps (JSON writes NaN there), so the bytes are the same either way."""

    def __init__(self, names: list[str] | tuple[str, ...]):
        if len(set(names)) != len(names):
            raise ValueError(f"repeated names in {names}")
        self.names = tuple(names)
        keys = [json.dumps(n).replace("%", "%%") for n in self.names]
        self._fmt = "{" + ", ".join(k + ": %r" for k in keys) + "}"
        self._bfmt = ("{" + ", ".join(k + ": %s" for k in keys) + "}").encode()  # json.dumps' keys are ASCII

    def dumps(self, values: list[float]) -> bytes:
        texts = number_texts(values)
        if texts is not None:
            return self._bfmt % tuple(texts)
        return self.dumps_reference(values)

    def dumps_reference(self, values: list[float]) -> bytes:
        """:meth:`dumps` by ``repr`` (the path of the values :func:`number_texts` leaves alone)."""
        if all(map(math.isfinite, values)):
            return (self._fmt % tuple(values)).encode()
        return json.dumps(dict(zip(self.names, values))).encode()


class _FrameOut:
    """What the records of one frame id share, prepared once: the start of its /can/frames JSON
    (per DLC), its /can/decoded body as a format string with the CRC verdict filled in, the
    decoded channel's log call and topic, and its candump line's middle (``) vcan0 100#``). A message
    of two or more payload signals formats its values by :func:`number_texts` (``bformats``): orjson's
    one call costs less than ``repr`` of two scaled values (raw x scale: a third take dtoa's long path),
    more than that of one."""

    __slots__ = ("raw_prefix", "heads", "template", "values", "formats", "bformats", "log", "topic", "middle")

    def __init__(self, frame_id: int, spec: MessageSpec | None, template: tuple[tuple[str, ...], str] | None,
                 log: Any, middle: str = ""):
        self.raw_prefix = b'{"id":%d,"name":"%s","sender":"%s","dlc":' % (
            frame_id, spec.name.encode() if spec else b"", spec.sender.encode() if spec else b"")
        self.heads: dict[int, bytes] = {}  # dlc -> raw_prefix + b'<dlc>,"data":"'
        self.template = template
        self.values: Callable[[dict], tuple] | None = None  # the template's values of a decoded dict, in order
        self.formats: tuple[str, str] = ("", "")  # the template with crc_ok false / true
        self.bformats: tuple[bytes, bytes] | None = None  # the same for number_texts' values (bytes, %s each)
        if template is not None:
            names, fmt = template
            self.values = itemgetter(*names) if len(names) > 1 else (lambda d, _n=names[0]: (d[_n],))
            self.formats = (fmt[:-3] + "false}", fmt[:-3] + "true}")  # fmt ends with crc_ok's '%s}'
            if spec is not None and len(spec.signals) >= 2:  # repr of two scaled values costs more than orjson's call
                self.bformats = tuple(f.replace(": %r", ": %s").encode() for f in self.formats)  # type: ignore[assignment]
        self.log = log
        self.topic = f"/can/decoded/{spec.name}" if spec else ""
        self.middle = middle

    @classmethod
    def of(cls, frame_id: int, spec: MessageSpec | None, template: tuple[tuple[str, ...], str] | None,
           log: Any, middle: str = "") -> "_FrameOut":
        return cls(frame_id, spec, template, log, middle)

    def head(self, dlc: int) -> bytes:
        """``raw_prefix`` and the DLC, up to the data's opening quote."""
        head = self.heads.get(dlc)
        if head is None:
            head = self.heads[dlc] = self.raw_prefix + b'%d,"data":"' % dlc
        return head


def _raw_log(channel: foxglove.Channel) -> Any:
    """The channel's log call for bytes: foxglove's BaseChannel.log itself where the wrapper
    exposes it (its Python wrapper only checks the message type, about 1 us per message)."""
    base = getattr(channel, "base", None)
    if base is not None and hasattr(base, "log"):
        return base.log
    return lambda data, log_time: channel.log(data, log_time=log_time)


def decoded_schema(spec: MessageSpec) -> dict:
    props: dict[str, Any] = {name: {"type": "number", "description": s.unit} for name, s in spec.signals.items()}
    props["Counter"] = {"type": "integer"}
    props["crc_ok"] = {"type": "boolean"}
    if spec.has_mode:
        props["Mode"] = {"type": "integer", "description": "0 normal, 1 hold, 2 safe"}
    return {"title": f"toast.can.{spec.name}", "type": "object", "properties": props}


class Recorder:
    """Writes one run. Uses foxglove-sdk's MCAP writer (Rust: about 1 us per message, a tenth of
    the pure-Python mcap writer), in a private foxglove Context so runs in one process never mix."""

    def __init__(self, out_dir: Path, db: CanDatabase, *, chunk_size: int = 131072,
                 metadata: dict[str, dict[str, str]] | None = None,
                 attachments: list[tuple[str, str, bytes]] = (), can_log_origin: float = CAN_LOG_ORIGIN,
                 source: str = "engine"):
        out_dir.mkdir(parents=True, exist_ok=True)
        self.mcap_path = out_dir / "run.mcap"
        self.can_log_path = out_dir / "can.log"
        self.db = db
        self.ctx = foxglove.Context()
        # zstd level 1 on the writing thread: against the default (level 3, a compression thread
        # per CPU) 3 % fewer instructions and about a tenth less CPU time per engine step, and
        # smaller files for these 128 KB chunks (docs/benchmarks.md, "The sixth pass")
        options = MCAPWriteOptions(chunk_size=chunk_size, compression=MCAPCompression.Zstd, profile="",
                                   compression_level=MCAP_ZSTD_LEVEL, compression_threads=0)
        self.writer = foxglove.open_mcap(str(self.mcap_path), allow_overwrite=True, context=self.ctx,
                                         writer_options=options)
        self._can_log = CandumpWriter(self.can_log_path, channel=CAN_LOG_CHANNEL)
        self.can_log_origin = can_log_origin
        self.closed = False
        self.counts: dict[str, int] = {}
        for name, media, data in attachments:
            self.writer.attach(log_time=0, create_time=0, name=name, media_type=media, data=data)
        for name, values in (metadata or {}).items():
            self.writer.write_metadata(name, {k: str(v) for k, v in values.items()})
        self.ch_frames = self._json_channel("/can/frames", CAN_FRAME_SCHEMA)
        self.ch_decoded = {spec.frame_id: self._json_channel(f"/can/decoded/{spec.name}", decoded_schema(spec))
                           for spec in db.by_name.values()}
        self._frame_out = {spec.frame_id: _FrameOut.of(spec.frame_id, spec, decoded_template(spec), self._log_decoded(spec),
                                                       self._can_log.middle(spec.frame_id, False))
                           for spec in db.by_name.values()}
        self._log_frames = _raw_log(self.ch_frames)
        self._last_t, self._last_ns = math.nan, 0
        self._json = _StrictJson()
        self._flat_json = FlatDictJson()
        self.ch_truth = self._json_channel("/plant/truth", {"title": "toast.PlantTruth", **OPEN_OBJECT})
        self.ch_internals = self._json_channel("/controller/internals", {"title": "toast.ControllerInternals", **OPEN_OBJECT})
        self._log_truth, self._log_internals = _raw_log(self.ch_truth), _raw_log(self.ch_internals)
        self.ch_events = fc.LogChannel("/events", context=self.ctx)
        self.ch_scene = fc.SceneUpdateChannel("/scene", context=self.ctx)
        self.ch_tf = fc.FrameTransformChannel("/tf", context=self.ctx)
        for topic in ("/events", "/scene", "/tf"):
            self.counts[topic] = 0
        # every recording has /events (Foxglove's Log panel needs the channel): a start event at t = 0
        scenario = next((v["scenario"] for v in (metadata or {}).values() if "scenario" in v), "")
        self.event(Event(0.0, "run_start", source, "", f"scenario {scenario}" if scenario else "recording started"))

    def _json_channel(self, topic: str, schema: dict) -> foxglove.Channel:
        self.counts[topic] = 0
        return foxglove.Channel(topic, schema=foxglove.Schema(name=schema["title"], encoding="jsonschema", data=_dumps(schema)),
                                message_encoding="json", context=self.ctx)

    # -- data ---------------------------------------------------------------------------------
    def frame(self, t: float, msg: can.Message, spec: MessageSpec | None, decoded: dict | None, crc_ok: bool,
              rx: bool = True) -> None:
        """A frame seen on the bus: raw, decoded (if its id is in the DBC) and in can.log, stamped
        ``can_log_origin + t`` and marked received (R, ``rx``) or sent (T)."""
        n = self._last_ns if t == self._last_t else self._ns(t)
        hexdata = msg.data.hex().upper()
        out = self._frame_out.get(spec.frame_id) if spec is not None else None
        if out is None:
            out = _FrameOut.of(msg.arbitration_id, spec, None, self._log_decoded(spec) if spec else None)
        counts = self.counts
        # names come from the DBC (identifiers), so plain formatting is valid JSON and 4x faster than json.dumps
        dlc = msg.dlc
        head = out.heads.get(dlc)
        self._log_frames((head if head is not None else out.head(dlc)) + hexdata.encode() + b'"}', n)
        counts["/can/frames"] += 1
        if decoded is not None and out.log is not None:
            if out.values is not None:  # json.dumps' bytes, formatted (decoded_template)
                values = out.values(decoded)
                texts = number_texts(values) if out.bformats is not None else None
                body = (out.bformats[crc_ok] % tuple(texts) if texts is not None  # type: ignore[index]
                        else (out.formats[crc_ok] % values).encode())
            else:
                values = dict(decoded)
                values.pop("CRC", None)
                values["crc_ok"] = crc_ok
                body = json.dumps(values).encode()
            out.log(body, n)
            counts[out.topic] += 1
        # can.log gets the stable CAN_LOG_CHANNEL (not the private virtual channel) and the fixed origin
        if out.middle and msg.arbitration_id == spec.frame_id and not (msg.is_error_frame or msg.is_remote_frame or msg.is_fd or msg.is_extended_id):
            self._can_log.write_data(self.can_log_origin + t, out.middle, hexdata, rx)
        else:
            self._can_log.write(self.can_log_origin + t, msg, rx, hexdata)

    def _ns(self, t: float) -> int:
        """``ns(t)``, remembered for the last t (a step logs several messages at one time)."""
        if t != self._last_t:
            self._last_t, self._last_ns = t, ns(t)
        return self._last_ns

    def _log_decoded(self, spec: MessageSpec) -> Any:
        channel = self.ch_decoded.get(spec.frame_id)
        return _raw_log(channel) if channel is not None else None

    def truth(self, t: float, values: dict[str, float]) -> None:
        self._log_truth(json.dumps(values).encode(), self._ns(t))
        self.counts["/plant/truth"] += 1

    def truth_row(self, t: float, row: JsonRow, values: list[float]) -> None:
        """:meth:`truth` of ``dict(zip(row.names, values))``, without building the dict."""
        self._log_truth(row.dumps(values), self._ns(t))
        self.counts["/plant/truth"] += 1

    def internals(self, t: float, values: dict[str, Any]) -> None:
        """``json.dumps(json_safe(values))``: by orjson where it gives those bytes (FlatDictJson), else
        by the json module."""
        data = self._flat_json.dumps(values)
        if data is None:
            try:  # the same bytes as json.dumps(json_safe(values)) when every float is finite
                data = self._json.encode(values).encode()
            except ValueError:
                data = json.dumps(json_safe(values)).encode()
        self._log_internals(data, self._ns(t))
        self.counts["/controller/internals"] += 1

    def event(self, ev: Event) -> None:
        self.ch_events.log(fg.Log(timestamp=_timestamp(ev.t), level=_LEVEL[ev.level], message=ev.text(),
                                  name=ev.node, file=ev.message, line=0), log_time=ns(ev.t))
        self.counts["/events"] += 1

    def scene(self, t: float, update: fg.SceneUpdate | None, transforms: list[fg.FrameTransform]) -> None:
        n = self._ns(t)
        if update is not None:
            self.ch_scene.log(update, log_time=n)
            self.counts["/scene"] += 1
        for tf in transforms:
            self.ch_tf.log(tf, log_time=n)
            self.counts["/tf"] += 1

    def flush(self) -> None:
        """End the chunk in progress and write it out, and can.log's lines so far (bounds what a
        crash can lose)."""
        self.writer.flush()
        self._can_log.flush()

    def close(self, end: dict[str, str] | None = None) -> None:
        """Finish both files (idempotent; called on errors too, so the recording stays readable).
        ``end`` becomes the metadata record ``run_end`` (e.g. the steps actually run: a race ends
        when its laps are done, before the scenario's duration)."""
        if self.closed:
            return
        self.closed = True
        try:
            if end:
                self.writer.write_metadata("run_end", {k: str(v) for k, v in end.items()})
            self.writer.close()
        finally:
            self._can_log.close()


class BusTap:
    """The recorder's view of the bus: every frame as it went on (or came off) the bus, decoded by
    the DBC with its E2E CRC checked, and (in the engine) the per-message cycle statistics.

    Direction in can.log: the engine's tap is an observer of the bus (``observer=True``, like a
    candump on the bus): it records the frames as their senders sent them and writes every one as
    received (R). A node's tap (``observer=False``) writes the frame's own ``is_rx``: the frames
    the node sent T, the ones it received R."""

    def __init__(self, recorder: Recorder, db: CanDatabase, cycles: "CycleStats | None" = None,
                 observer: bool = True):
        self.recorder, self.db, self.cycles = recorder, db, cycles
        self.observer = observer
        self._by_id, self._checked, self._memo = db.by_id, db.checked, db.memo

    def frames(self, t: float, msgs: list[can.Message]) -> None:
        """:meth:`frame` of each (one call for a step's frames of one sender)."""
        by_id, checked, cycles, record = self._by_id, self._checked, self.cycles, self.recorder.frame
        memo, observer = self._memo, self.observer
        for msg in msgs:
            fid = msg.arbitration_id
            spec = by_id.get(fid)
            if cycles is not None:
                cycles.on_frame(t, fid)
            if spec is not None:  # checked(fid, data), its memo's hit looked up here
                data = msg.data
                last = memo.get(fid)
                ok, decoded = last[1] if last is not None and last[0] == data else checked(fid, data)
            else:
                ok, decoded = False, None
            record(t, msg, spec, decoded, ok, True if observer else bool(msg.is_rx))

    def frame(self, t: float, msg: can.Message) -> None:
        """One frame: decoded by the DBC, its CRC verdict and signals memoised (the receiver's
        supervisor checks the same bytes), recorded."""
        self.frames(t, (msg,))
