"""Fault injection on a sender's transmit path, configured by the scenario's [[faults]].

Kinds (each active in a window [start, end) of simulated time; end defaults to the run's end):
- drop: the frames of `message` are not sent, each with probability `rate` (1 = all);
- delay: the frames of `message` are sent `delay` seconds late (stamped when they go out; newer
  frames may overtake them after the window, as through an overloaded gateway);
- corrupt_crc: byte 0 of each frame is inverted, so the profile 2 CRC fails;
- freeze_counter: the alive counter stops advancing (the CRC is still right);
- silence: a whole sender node (`sender` = plant or controller) transmits nothing, the frames an
  earlier `delay` still holds back included (they are discarded when the silence starts);
- override: `signal` of `message` is sent as `value` (may be outside its DBC range).
Random draws come from the run's seeded numpy Generator, so a faulty run is reproducible.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from scenarios.events import Event, EventSink

KINDS = ("drop", "delay", "corrupt_crc", "freeze_counter", "silence", "override")


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    start: float = 0.0
    end: float = float("inf")
    message: str = ""  # DBC message (all kinds but silence)
    sender: str = ""  # unit name (silence)
    rate: float = 1.0  # drop probability per frame
    delay: float = 0.0  # s
    signal: str = ""  # override
    value: float = 0.0  # override

    def active(self, t: float) -> bool:
        return self.start - 1e-9 <= t < self.end - 1e-9

    def label(self) -> str:
        target = self.sender if self.kind == "silence" else self.message
        extra = {"drop": f" rate {self.rate:g}", "delay": f" {self.delay * 1000:g} ms",
                 "override": f" {self.signal} = {self.value:g}"}.get(self.kind, "")
        return f"{self.kind} {target}{extra}"


class FaultInjector:
    """Applies the faults of one sender node to its frames."""

    def __init__(self, node: str, faults: list[FaultSpec], messages: set[str], rng: np.random.Generator, emit: EventSink):
        self.node = node
        self.faults = [f for f in faults if (f.sender == node if f.kind == "silence" else f.message in messages)]
        self.rng = rng
        self.emit = emit
        self._was_active = [False] * len(self.faults)
        self._delayed: list[tuple[float, int, str, int, bytes]] = []  # (release t, seq, message, id, payload)
        self._seq = 0
        self._active: list[FaultSpec] = []

    def begin_step(self, t: float) -> None:
        """Update which faults are active now, reporting window edges as events."""
        active = []
        for i, f in enumerate(self.faults):
            on = f.active(t)
            if on != self._was_active[i]:
                self.emit(Event(t, "fault_start" if on else "fault_end", self.node,
                                f.sender if f.kind == "silence" else f.message, f.label()))
                self._was_active[i] = on
            if on:
                active.append(f)
        self._active = active
        if self._delayed and any(f.kind == "silence" for f in active):
            # a silent node puts nothing on the bus: the frames an earlier `delay` holds back go
            # with it (sent during the silence they made the receiver "recover" from a silent
            # sender; sent after it they would be stale)
            self._delayed.clear()

    def overrides(self, message: str) -> dict[str, float]:
        return {f.signal: f.value for f in self._active if f.kind == "override" and f.message == message}

    def freeze_counter(self, message: str) -> bool:
        return any(f.kind == "freeze_counter" and f.message == message for f in self._active)

    def transmit(self, t: float, message: str, frame_id: int, payload: bytearray) -> list[tuple[int, bytes]]:
        """The frames to put on the bus now for one frame the node wants to send."""
        for f in self._active:
            if f.kind == "silence":
                return []
            if f.message != message:
                continue
            if f.kind == "drop" and (f.rate >= 1.0 or self.rng.random() < f.rate):
                return []
            if f.kind == "corrupt_crc":
                payload[0] ^= 0xFF
        for f in self._active:
            if f.kind == "delay" and f.message == message and f.delay > 0:
                heapq.heappush(self._delayed, (t + f.delay, self._seq, message, frame_id, bytes(payload)))
                self._seq += 1
                return []
        return [(frame_id, bytes(payload))]

    def release(self, t: float) -> list[tuple[int, bytes]]:
        """Delayed frames whose time has come (sent before this step's own frames)."""
        out = []
        while self._delayed and self._delayed[0][0] <= t + 1e-9:
            _, _, _, frame_id, payload = heapq.heappop(self._delayed)
            out.append((frame_id, payload))
        return out
