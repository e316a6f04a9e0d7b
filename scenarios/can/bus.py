"""The CAN bus: python-can, `virtual` (in-process, simulated-time stamps) or `socketcan`.

Every node (plant adapter, controller adapter, recorder tap) opens its own python-can Bus on the
same channel, as separate ECUs would. On the virtual bus the sender stamps each frame with the
simulated time (`preserve_timestamps`); on socketcan the kernel stamps wall time, so the engine
records the simulated time it sent the frame at, not the kernel's stamp.
"""
from __future__ import annotations

import itertools
import os
import time
from dataclasses import dataclass

import can

INTERFACES = ("virtual", "socketcan")
_virtual_ids = itertools.count()


@dataclass(frozen=True)
class BusConfig:
    interface: str = "virtual"
    channel: str | None = None  # virtual: private per run when None; socketcan: e.g. "vcan0"
    rx_wait_s: float = 0.002  # socketcan only: how long a receiver waits for the frames of a step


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
        try:
            if config.interface == "virtual":
                self.bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True,
                                   receive_own_messages=False)
            elif config.interface == "socketcan":
                self.bus = can.Bus(interface="socketcan", channel=channel, receive_own_messages=False)
            else:
                raise CanBusError(f"unknown CAN interface {config.interface!r} (expected one of {', '.join(INTERFACES)})")
        except (OSError, can.CanError, ImportError) as exc:
            raise CanBusError(f"cannot open CAN bus {config.interface}:{channel}: {exc}") from exc
        self._wall = config.interface != "virtual"

    def send(self, frame_id: int, payload: bytes | bytearray, t: float) -> can.Message:
        msg = can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False, timestamp=t)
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
        return out

    def close(self) -> None:
        self.bus.shutdown()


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
