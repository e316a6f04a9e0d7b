"""The run recording: one MCAP file Foxglove opens, plus a candump `can.log`.

Topics (schemas in docs/engine.md):
  /can/frames              toast.CanFrame (JSON): every frame on the bus, raw
  /can/decoded/<Message>   toast.can.<Message> (JSON): the frame's signals, counter, CRC verdict
  /plant/truth             toast.PlantTruth (JSON): FMU outputs and inputs, wind, per step
  /controller/internals    toast.ControllerInternals (JSON): command, mode, controller internals
  /events                  foxglove.Log (protobuf): supervision, fault and fallback events
  /scene                   foxglove.SceneUpdate (protobuf): the plant drawn in 3D
  /tf                      foxglove.FrameTransform (protobuf): the plant's moving frames
Every log and publish time is simulated time (ns), so the file is reproducible byte for byte;
wall-clock figures go to summary.json only. Chunks are written (and the file flushed) whenever a
chunk fills, so a crash loses at most the chunk in progress.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, BinaryIO

import can
import foxglove.messages as fg
from mcap.writer import CompressionType, Writer

from scenarios.can_database import CanDatabase, MessageSpec
from scenarios.events import Event

CAN_LOG_CHANNEL = "vcan0"  # candump channel name written to can.log (stable across runs)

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
OPEN_OBJECT = {"type": "object", "additionalProperties": {"type": ["number", "array", "string", "boolean"]}}
_LEVEL = {1: fg.LogLevel.Debug, 2: fg.LogLevel.Info, 3: fg.LogLevel.Warning, 4: fg.LogLevel.Error, 5: fg.LogLevel.Fatal}


def ns(t: float) -> int:
    return int(round(t * 1e9))


def _timestamp(t: float) -> fg.Timestamp:
    n = ns(t)
    return fg.Timestamp(n // 1_000_000_000, n % 1_000_000_000)


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=True).encode()


class _FlushingStream:
    """File wrapper that flushes after every write: the Writer writes only whole records
    (header, chunks, summary), so each completed chunk reaches the disk at once."""

    def __init__(self, f: BinaryIO):
        self.f = f

    def write(self, data: bytes) -> int:
        n = self.f.write(data)
        self.f.flush()
        return n

    def tell(self) -> int:
        return self.f.tell()


def decoded_schema(spec: MessageSpec) -> dict:
    props: dict[str, Any] = {name: {"type": "number", "description": s.unit} for name, s in spec.signals.items()}
    props["Counter"] = {"type": "integer"}
    props["crc_ok"] = {"type": "boolean"}
    if spec.has_mode:
        props["Mode"] = {"type": "integer", "description": "0 normal, 1 hold, 2 safe"}
    return {"title": f"toast.can.{spec.name}", "type": "object", "properties": props}


class Recorder:
    def __init__(self, out_dir: Path, db: CanDatabase, *, chunk_size: int = 131072,
                 metadata: dict[str, dict[str, str]] | None = None,
                 attachments: list[tuple[str, str, bytes]] = ()):
        out_dir.mkdir(parents=True, exist_ok=True)
        self.mcap_path = out_dir / "run.mcap"
        self.can_log_path = out_dir / "can.log"
        self.db = db
        self._file = open(self.mcap_path, "wb")
        self.writer = Writer(_FlushingStream(self._file), chunk_size=chunk_size, compression=CompressionType.ZSTD,
                             enable_data_crcs=True)
        self.writer.start(profile="", library="toast-sil recorder")
        self._can_log = can.CanutilsLogWriter(str(self.can_log_path), channel=CAN_LOG_CHANNEL)
        self.closed = False
        self.counts: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        for name, (media, data) in [(a[0], (a[1], a[2])) for a in attachments]:
            self.writer.add_attachment(create_time=0, log_time=0, name=name, media_type=media, data=data)
        for name, values in (metadata or {}).items():
            self.writer.add_metadata(name, {k: str(v) for k, v in values.items()})
        self.ch_frames = self._channel("/can/frames", "toast.CanFrame", "jsonschema", _dumps(CAN_FRAME_SCHEMA), "json")
        self.ch_decoded = {
            spec.frame_id: self._channel(f"/can/decoded/{spec.name}", f"toast.can.{spec.name}", "jsonschema",
                                         _dumps(decoded_schema(spec)), "json")
            for spec in db.by_name.values()
        }
        self.ch_truth = self._channel("/plant/truth", "toast.PlantTruth", "jsonschema",
                                      _dumps({"title": "toast.PlantTruth", **OPEN_OBJECT}), "json")
        self.ch_internals = self._channel("/controller/internals", "toast.ControllerInternals", "jsonschema",
                                          _dumps({"title": "toast.ControllerInternals", **OPEN_OBJECT}), "json")
        self.ch_events = self._fg_channel("/events", fg.Log)
        self.ch_scene = self._fg_channel("/scene", fg.SceneUpdate)
        self.ch_tf = self._fg_channel("/tf", fg.FrameTransform)

    # -- registration -------------------------------------------------------------------------
    def _channel(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes, encoding: str) -> int:
        if schema_name not in self._schemas:
            self._schemas[schema_name] = self.writer.register_schema(schema_name, schema_encoding, schema)
        cid = self.writer.register_channel(topic, encoding, self._schemas[schema_name])
        self._channels[topic] = cid
        self.counts[topic] = 0
        self._seq[cid] = 0
        return cid

    def _fg_channel(self, topic: str, cls: Any) -> int:
        s = cls.get_schema()
        return self._channel(topic, s.name, s.encoding, s.data, s.encoding)

    def _add(self, cid: int, topic: str, t: float, data: bytes) -> None:
        n = ns(t)
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self.writer.add_message(channel_id=cid, log_time=n, data=data, publish_time=n, sequence=seq)
        self.counts[topic] += 1

    # -- data ---------------------------------------------------------------------------------
    def frame(self, t: float, msg: can.Message, spec: MessageSpec | None, decoded: dict | None, crc_ok: bool) -> None:
        """A frame seen on the bus: raw, decoded (if its id is in the DBC) and in can.log."""
        data = bytes(msg.data)
        self._add(self.ch_frames, "/can/frames", t, _dumps({
            "id": msg.arbitration_id, "name": spec.name if spec else "", "sender": spec.sender if spec else "",
            "dlc": msg.dlc, "data": data.hex().upper()}))
        if spec is not None and decoded is not None:
            body = dict(decoded)
            body.pop("CRC", None)
            body["crc_ok"] = crc_ok
            self._add(self.ch_decoded[spec.frame_id], f"/can/decoded/{spec.name}", t, _dumps(body))
        msg.channel = None  # can.log gets the stable CAN_LOG_CHANNEL, not the private virtual channel
        msg.timestamp = t
        self._can_log(msg)

    def truth(self, t: float, values: dict[str, float]) -> None:
        self._add(self.ch_truth, "/plant/truth", t, _dumps(values))

    def internals(self, t: float, values: dict[str, Any]) -> None:
        self._add(self.ch_internals, "/controller/internals", t, _dumps(values))

    def event(self, ev: Event) -> None:
        log = fg.Log(timestamp=_timestamp(ev.t), level=_LEVEL[ev.level], message=ev.text(), name=ev.node,
                     file=ev.message, line=0)
        self._add(self.ch_events, "/events", ev.t, log.encode())

    def scene(self, t: float, update: fg.SceneUpdate | None, transforms: list[fg.FrameTransform]) -> None:
        if update is not None:
            self._add(self.ch_scene, "/scene", t, update.encode())
        for tf in transforms:
            self._add(self.ch_tf, "/tf", t, tf.encode())

    def close(self) -> None:
        """Finish both files (idempotent; called on errors too, so the recording stays readable)."""
        if self.closed:
            return
        self.closed = True
        try:
            self.writer.finish()
        finally:
            self._file.close()
            self._can_log.stop()
