"""The testbed's one DBC, loaded once, with the per-message facts the engine needs.

Cycle times come from ``GenMsgCycleTime``, E2E data ids from ``E2EDataID``, senders from the DBC's
transmitter nodes (PLANT, CONTROLLER). Nothing about a frame is defined anywhere else.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib.resources import files
from pathlib import Path

import cantools
from cantools.database.can import Message

from scenarios.can import e2e
from scenarios.can.codec import MessageCodec, compile_message

DEFAULT_DBC = Path(str(files("scenarios").joinpath("dbc", "toast.dbc")))  # package data
E2E_SIGNALS = ("CRC", "Counter")
MODE_SIGNAL = "Mode"
MODE_NORMAL, MODE_HOLD, MODE_SAFE = 0, 1, 2


@dataclass(frozen=True)
class SignalSpec:
    name: str
    minimum: float
    maximum: float
    unit: str


@dataclass(frozen=True)
class MessageSpec:
    """One DBC message as the engine uses it."""

    name: str
    frame_id: int
    length: int
    cycle_s: float
    data_id: int
    sender: str  # DBC node name
    signals: dict[str, SignalSpec]  # payload signals (without CRC/Counter)
    has_mode: bool
    message: Message  # the cantools message (the reference codec)
    codec: MessageCodec | None = None  # compiled from it (codec.py); None: cantools encodes and decodes

    def encode(self, values: dict[str, float]) -> bytes:
        """``message.encode(values, scaling=True, padding=False, strict=False)``, compiled."""
        if self.codec is None:
            return self.message.encode(values, scaling=True, padding=False, strict=False)
        return self.codec.encode(values)

    def decode(self, payload: bytes | bytearray) -> dict[str, float]:
        """``message.decode(payload, decode_choices=False, scaling=True)``, compiled."""
        if self.codec is None:
            return self.message.decode(bytes(payload), decode_choices=False, scaling=True)
        return self.codec.decode(payload)


class CanDatabase:
    """The DBC with lookups by name and frame id; rejects a DBC the engine cannot supervise."""

    def __init__(self, path: Path = DEFAULT_DBC):
        self.path = Path(path)
        self.text = self.path.read_text()
        self.db = cantools.database.load_file(str(self.path), strict=True)
        self.by_name: dict[str, MessageSpec] = {}
        self.by_id: dict[int, MessageSpec] = {}
        for msg in self.db.messages:
            spec = self._spec(msg)
            self.by_name[spec.name] = spec
            self.by_id[spec.frame_id] = spec
        by_id = self.by_id

        @lru_cache(maxsize=256)
        def _decode(frame_id: int, payload: bytes) -> dict[str, float]:
            return by_id[frame_id].decode(payload)

        self._decode = _decode
        # checked's memo: per frame id its last payload and verdict (valid, decoded); a pure function
        # of the bytes, so what it keeps decides only what is computed again, never a value. Public
        # for the hot paths that look it up inline (BusTap, Supervisor: ``memo.get(id)``, its payload
        # compared with the frame's) or write a transmitter's entry (tx_frame), as checked and seed do.
        self.memo: dict[int, tuple[bytes, tuple[bool, dict[str, float] | None]]] = {}
        self._last = self.memo

    def _spec(self, msg: Message) -> MessageSpec:
        where = f"{self.path}: message {msg.name}"
        names = [s.name for s in msg.signals]
        for required in E2E_SIGNALS:
            if required not in names:
                raise ValueError(f"{where}: missing E2E signal {required!r}")
        if not msg.cycle_time:
            raise ValueError(f"{where}: no GenMsgCycleTime")
        attrs = msg.dbc.attributes if msg.dbc else {}
        if "E2EDataID" not in attrs:
            raise ValueError(f"{where}: no E2EDataID attribute")
        if len(msg.senders) != 1:
            raise ValueError(f"{where}: needs exactly one sender node, has {msg.senders}")
        signals = {
            s.name: SignalSpec(s.name, float(s.minimum), float(s.maximum), s.unit or "")
            for s in msg.signals
            if s.name not in E2E_SIGNALS and s.name != MODE_SIGNAL
        }
        for s in signals.values():
            if s.minimum is None or s.maximum is None:
                raise ValueError(f"{where}: signal {s.name} needs a [min|max] range")
        return MessageSpec(
            name=msg.name,
            frame_id=msg.frame_id,
            length=msg.length,
            cycle_s=msg.cycle_time / 1000.0,
            data_id=int(attrs["E2EDataID"].value),
            sender=msg.senders[0],
            signals=signals,
            has_mode=MODE_SIGNAL in names,
            message=msg,
            codec=compile_message(msg),
        )

    def decode(self, frame_id: int, payload: bytes) -> dict[str, float]:
        """Physical signal values of a payload (memoised: receiver and recorder tap decode the
        same bytes in one step). The returned dict is shared: copy it before changing it."""
        return self._decode(frame_id, payload)

    def checked(self, frame_id: int, payload: bytes | bytearray) -> tuple[bool, dict[str, float] | None]:
        """(length and E2E CRC right, :meth:`decode` or None where it raises) of a frame of a DBC
        id, memoised per id for its last payload: the recorder's tap and the receiving node's
        supervisor see the same bytes in one step, so the CRC and decode run once per frame (a
        transmitter that has both already gives them, :meth:`seed`). ``payload`` is compared, not
        kept (a bytearray needs no copy to look up). The dict is shared: copy it before changing it."""
        last = self._last.get(frame_id)
        if last is not None and last[0] == payload:
            return last[1]
        return self._check(frame_id, bytes(payload))

    def _check(self, frame_id: int, payload: bytes) -> tuple[bool, dict[str, float] | None]:
        spec = self.by_id[frame_id]
        ok = len(payload) == spec.length and payload[0] == e2e.profile2_crc(payload, spec.data_id)
        try:
            hit = ok, spec.decode(payload)
        except Exception:  # a payload the DBC cannot decode (a wrong length): the caller decides
            hit = ok, None
        self._last[frame_id] = (payload, hit)
        return hit

    def seed(self, frame_id: int, payload: bytes, decoded: dict[str, float]) -> None:
        """What :meth:`checked` gives for a frame its transmitter has just made: valid (its own
        length and CRC) and its decoded values (``MessageCodec.encoder_decoded``)."""
        self._last[frame_id] = (payload, (True, decoded))

    def encodable_range(self, message: str, signal: str) -> tuple[float, float]:
        """The physical values the signal's bit field can carry (raw integer range x scale +
        offset), wider than its DBC [min|max]; a value outside it cannot be put into the frame."""
        sig = self.by_name[message].message.get_signal_by_name(signal)
        if sig.is_float:
            return -float("inf"), float("inf")
        raw = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
        ends = sorted(r * sig.scale + sig.offset for r in raw)
        return float(ends[0]), float(ends[1])

    def message(self, name: str) -> MessageSpec:
        try:
            return self.by_name[name]
        except KeyError:
            raise KeyError(f"no message {name!r} in {self.path.name} (messages: {', '.join(sorted(self.by_name))})") from None


@lru_cache(maxsize=8)
def load(path: str | None = None) -> CanDatabase:
    """The (cached) database for a DBC path; the testbed's own DBC by default."""
    return CanDatabase(Path(path) if path else DEFAULT_DBC)
