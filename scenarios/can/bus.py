"""The CAN bus: a python-can ``Bus`` of any interface python-can knows (``can.VALID_INTERFACES``):
`virtual` (in-process, simulated-time stamps, the default), `socketcan` (a kernel bus such as vcan0),
or any other (pcan, kvaser, udp_multicast, ...) with its channel.

Each unit (plant, controller) opens its own python-can Bus on the same channel, as separate ECUs
would; the recorder does not open one: it observes the frames the sides send (recording.BusTap).
On the virtual bus the sender stamps each frame with the simulated time (`preserve_timestamps`); on
a hardware or kernel bus the driver stamps wall time, so the engine records the simulated time it
sent the frame at, not the driver's stamp. A frame a node sends has ``is_rx`` False, a frame it
received ``is_rx`` True, whatever the interface (can.log's T and R).
"""
from __future__ import annotations

import itertools
import os
import time
from dataclasses import dataclass

import can

INTERFACES = tuple(sorted(can.VALID_INTERFACES))  # python-can's, passed through to can.Bus
_virtual_ids = itertools.count()


@dataclass(frozen=True)
class BusConfig:
    interface: str = "virtual"
    channel: str | None = None  # virtual: private per run when None; others: e.g. "vcan0" (the default)
    rx_wait_s: float = 0.002  # non-virtual only: how long a receiver waits for the frames of a step


class CanBusError(RuntimeError):
    """The bus could not be opened (unknown interface, no such socketcan device)."""


def private_channel() -> str:
    """A virtual channel name no other run in this process uses (runs never cross-talk)."""
    return f"toast-sil-{os.getpid()}-{next(_virtual_ids)}"


class BusNode:
    """One node's connection to the bus: send stamped frames, drain what arrived."""

    def __init__(self, config: BusConfig, channel: str, name: str):
        self.name = name
        self.config = config
        if config.interface not in INTERFACES:
            raise CanBusError(f"unknown CAN interface {config.interface!r} (python-can knows {', '.join(INTERFACES)})")
        extra = {"preserve_timestamps": True} if config.interface == "virtual" else {}
        try:
            self.bus = can.Bus(interface=config.interface, channel=channel, receive_own_messages=False, **extra)
        except (OSError, can.CanError, ImportError, ValueError, TypeError) as exc:
            raise CanBusError(f"cannot open CAN bus {config.interface}:{channel}: {exc}") from exc
        self._wall = config.interface != "virtual"

    def send(self, frame_id: int, payload: bytes | bytearray, t: float) -> can.Message:
        msg = can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False, timestamp=t, is_rx=False)
        self.bus.send(msg)
        return msg

    def drain(self, expected: int = 0) -> list[can.Message]:
        """Every frame waiting for this node. On a kernel bus, wait briefly for `expected` frames."""
        out: list[can.Message] = []
        recv = self.bus.recv
        msg = recv(0.0)
        while msg is not None:
            out.append(msg)
            msg = recv(0.0)
        if self._wall and len(out) < expected:
            deadline = time.monotonic() + self.config.rx_wait_s
            while len(out) < expected:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                msg = recv(remaining)
                if msg is not None:
                    out.append(msg)
        return _received(out)

    def collect(self, expected: set[int], deadline: float) -> list[can.Message]:
        """Every frame waiting, then more until one of each expected id came or ``deadline``
        (``time.perf_counter()`` seconds) passed: a real-time node's receive for one step."""
        out, ids = [], set()
        recv = self.bus.recv
        msg = recv(0.0)
        while msg is not None:
            out.append(msg)
            ids.add(msg.arbitration_id)
            msg = recv(0.0)
        while not expected <= ids:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                break
            msg = recv(remaining)
            if msg is not None:
                out.append(msg)
                ids.add(msg.arbitration_id)
        return _received(out)

    def close(self) -> None:
        self.bus.shutdown()


def _received(msgs: list[can.Message]) -> list[can.Message]:
    """Frames this node received are marked received (``is_rx``): socketcan marks a frame from
    another socket on the same host as local (MSG_DONTROUTE, is_rx False), the virtual bus copies
    the sender's flag; for the node they came in either way (can.log writes R)."""
    for msg in msgs:
        msg.is_rx = True
    return msgs


def open_nodes(config: BusConfig, names: list[str]) -> dict[str, BusNode]:
    channel = config.channel or (private_channel() if config.interface == "virtual" else "vcan0")
    nodes: dict[str, BusNode] = {}
    try:
        for name in names:
            nodes[name] = BusNode(config, channel, name)
    except Exception:
        for node in nodes.values():
            node.close()
        raise
    return nodes
