"""CAN adapters: map a unit's variables to DBC signals and back, generic over the DBC.

A transmit adapter turns unit outputs into one protected frame (values clamped to the signal's
DBC range, alive counter, profile 2 CRC); a receive adapter decodes a frame and writes the signals
into a unit's inputs. Which variable maps to which signal comes from the scenario's [can.signals]
table; E2E checks and timeouts live in supervision.py, not here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from scenarios.can import e2e
from scenarios.can.database import MODE_NORMAL, MODE_SIGNAL, MessageSpec
from scenarios.can.tx_frame import compile_frame

if TYPE_CHECKING:
    from scenarios.can.database import CanDatabase


@dataclass
class TxAdapter:
    """Encodes one message from a unit's output vector."""

    spec: MessageSpec
    sources: list[tuple[str, int]]  # (signal, index into the unit's output vector)
    counter: int = field(default=-1)  # last counter sent; the first frame carries 0
    db: "CanDatabase | None" = None  # given: frame() hands each frame's verdict and decoded values to its memo

    def __post_init__(self) -> None:
        mapped = {s for s, _ in self.sources}
        missing = set(self.spec.signals) - mapped
        if missing:
            raise ValueError(f"message {self.spec.name}: signals {sorted(missing)} have no unit variable mapped")
        self._ranges = [(s, i, self.spec.signals[s].minimum, self.spec.signals[s].maximum) for s, i in self.sources]
        codec = self.spec.codec  # the compiled encoder itself, or cantools' through the spec
        self._encode = codec.encode if codec is not None else self.spec.encode
        # frame(): the payload from (CRC 0, counter, [mode,] the mapped signals) as positional values
        names = ("CRC", "Counter", *((MODE_SIGNAL,) if self.spec.has_mode else ()), *(s for s, _ in self.sources))
        self._encode_frame = None
        self._seed = None  # db.seed, where the frame's decoded CRC is the CRC byte itself
        if codec is not None and sorted(names) == sorted(s.name for s in codec.signals):  # each signal once
            ints = names[:len(names) - len(self.sources)]  # CRC, Counter, Mode: always ints
            self._encode_frame = codec.encoder_decoded(names, ints)
            if self.db is not None and codec.plain("CRC"):
                self._seed = self.db.seed
        # frame(): all of it in one generated function where the message allows (tx_frame.py)
        self._compiled = compile_frame(self.spec, self.sources, self._ranges, self.db.memo if self.db else None)

    def signals(self, outputs: "np.ndarray | list[float]") -> tuple[dict[str, float], list[str]]:
        """Physical signal values from the unit outputs, clamped to the DBC range.

        Returns the values and the names of the signals that had to be clamped (or were NaN,
        which is sent as the range's nearest bound to 0 and reported).
        """
        values: dict[str, float] = {}
        clamped: list[str] = []
        floats = outputs if type(outputs) is list else outputs.tolist()  # the floats float(outputs[i]) gives, in one call
        for name, index, lo, hi in self._ranges:
            v = floats[index]
            if not lo <= v <= hi:  # also catches NaN
                clamped.append(name)
                v = min(max(v, lo), hi) if v == v else min(max(0.0, lo), hi)
            values[name] = v
        return values, clamped

    def frame(self, outputs: "np.ndarray | list[float]", mode: int = MODE_NORMAL) -> tuple[bytearray, list[str]]:
        """``encode(*signals(outputs))`` in one go (no fault on the path): the payload and the
        clamped signals, through the message's compiled frame function (``tx_frame.py``), else
        :meth:`_frame_positional`. With ``db`` the frame's verdict (valid) and decoded values go
        to its memo (``CanDatabase.seed``): no CRC check or decode of the transmitter's own bytes
        afterwards."""
        compiled = self._compiled
        if compiled is not None:
            counter = (self.counter + 1) % e2e.COUNTER_MODULO if self.counter >= 0 else 0  # next_counter
            out = compiled(outputs if type(outputs) is list else outputs.tolist(), counter, mode)
            if out is not None:
                self.counter = counter
                return out
        return self._frame_positional(np.asarray(outputs, dtype=float), mode)  # also a value beyond its bit field (cantools raises)

    def _frame_positional(self, outputs: np.ndarray, mode: int = MODE_NORMAL) -> tuple[bytearray, list[str]]:
        """:meth:`frame` through the positional encoder and the CRC function (the reference for
        the compiled frame function; the path of a message it does not cover)."""
        encode = self._encode_frame
        if encode is None:
            return self._frame_dict(outputs, mode)
        clamped: list[str] = []
        floats = outputs.tolist()
        values = []
        for name, index, lo, hi in self._ranges:  # signals()' clamping
            v = floats[index]
            if not lo <= v <= hi:
                clamped.append(name)
                v = min(max(v, lo), hi) if v == v else min(max(0.0, lo), hi)
            values.append(v)
        self.counter = counter = (self.counter + 1) % e2e.COUNTER_MODULO if self.counter >= 0 else 0  # next_counter
        spec = self.spec
        data, decoded = encode(0, counter, mode, *values) if spec.has_mode else encode(0, counter, *values)
        payload = bytearray(data)
        payload[0] = crc = e2e.profile2_crc(payload, spec.data_id)  # e2e.protect, in place
        if decoded is not None and self._seed is not None:  # what the tap and the receiver would compute
            decoded["CRC"] = crc
            self._seed(spec.frame_id, bytes(payload), decoded)
        return payload, clamped

    def _frame_dict(self, outputs: np.ndarray, mode: int = MODE_NORMAL) -> tuple[bytearray, list[str]]:
        """:meth:`frame` through the values dict (a message only cantools encodes)."""
        values, clamped = self.signals(outputs)
        spec = self.spec
        self.counter = e2e.next_counter(self.counter) if self.counter >= 0 else 0
        values["CRC"] = 0
        values["Counter"] = self.counter
        if spec.has_mode:
            values[MODE_SIGNAL] = mode
        payload = bytearray(self._encode(values))
        payload[0] = e2e.profile2_crc(payload, spec.data_id)  # e2e.protect, in place
        return payload, clamped

    def encode(self, values: dict[str, float], mode: int = MODE_NORMAL, freeze_counter: bool = False) -> bytearray:
        """One protected payload; the counter advances unless frozen (a fault)."""
        if not freeze_counter or self.counter < 0:
            self.counter = e2e.next_counter(self.counter) if self.counter >= 0 else 0
        data = dict(values)
        data["CRC"] = 0
        data["Counter"] = self.counter
        if self.spec.has_mode:
            data[MODE_SIGNAL] = mode
        # as cantools' encode with strict=False: values are clamped above, so the range check would
        # only cost time; a fault override may deliberately send a value outside the DBC range
        # (the raw range still holds). The compiled codec (codec.py) gives cantools' bytes.
        payload = self.spec.encode(data)
        return e2e.protect(payload, self.spec.data_id)


@dataclass
class RxAdapter:
    """Writes the signals of one received message into a unit's input vector."""

    spec: MessageSpec
    targets: list[tuple[str, int]]  # (signal, index into the unit's input vector)

    def __post_init__(self) -> None:
        unknown = [s for s, _ in self.targets if s not in self.spec.signals]
        if unknown:
            raise ValueError(f"message {self.spec.name}: no signals {unknown} in the DBC")

    def decode(self, payload: bytes | bytearray) -> dict[str, float]:
        return self.spec.decode(payload)

    def write(self, decoded: dict[str, float], inputs: "np.ndarray | memoryview | list[float]") -> None:
        for signal, index in self.targets:
            inputs[index] = decoded[signal]
