"""The CAN bus: a python-can ``Bus`` of any interface python-can knows (``can.VALID_INTERFACES``):
`virtual` (in-process, simulated-time stamps, the default), `socketcan` (a kernel bus such as vcan0),
or any other (pcan, kvaser, udp_multicast, ...) with its channel.

`virtual` with no channel named (the engine's default: a private channel per run, which no other
bus can join) is served by the testbed's own in-process bus (`sim_bus.SimBus`, python-can interface
``toast_virtual``: no per-receiver deep copies); with a channel named it is python-can's own
virtual bus, so other python-can virtual buses in the process can join it.

Each unit (plant, controller) opens its own python-can Bus on the same channel, as separate ECUs
would; the recorder does not open one: it observes the frames the sides send (recording.BusTap).
On the virtual bus the sender stamps each frame with the simulated time (`preserve_timestamps`); on
a hardware or kernel bus the driver stamps wall time, so the engine records the simulated time it
sent the frame at, not the driver's stamp. A frame a node sends has ``is_rx`` False, a frame it
received ``is_rx`` True, whatever the interface (can.log's T and R).
"""
from __future__ import annotations

import contextlib
import gc
import itertools
import logging
import os
import time
from dataclasses import dataclass
from typing import Iterator

import can

from scenarios.can import sim_bus

INTERFACES = tuple(sorted(can.VALID_INTERFACES | {sim_bus.INTERFACE}))  # python-can's (+ ours), passed to can.Bus
SIMULATED = ("virtual", sim_bus.INTERFACE)  # in-process buses: frames keep the sender's (simulated) stamp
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

    def __init__(self, config: BusConfig, channel: str, name: str, interface: str | None = None):
        """``interface``: the python-can interface to open, if not the configured one (open_nodes
        picks ``toast_virtual`` for a private virtual channel)."""
        self.name = name
        self.config = config
        interface = interface or config.interface
        if interface not in INTERFACES:
            raise CanBusError(f"unknown CAN interface {interface!r} (python-can knows {', '.join(INTERFACES)})")
        extra = {"preserve_timestamps": True} if interface in SIMULATED else {}
        problem = ""
        with _python_can_log_kept():
            try:
                if interface == sim_bus.INTERFACE:  # also where the entry point is not installed yet
                    self.bus: can.BusABC = sim_bus.SimBus(channel=channel, receive_own_messages=False, **extra)
                else:
                    self.bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False, **extra)
            except (OSError, can.CanError, ImportError, ValueError, TypeError) as exc:
                problem = f"cannot open CAN bus {interface}:{channel}: {exc}"
            if problem:  # the half-made bus goes now, its "was not properly shut down" into the kept log
                gc.collect()
        if problem:
            raise CanBusError(problem)
        self.interface = interface
        self._wall = interface not in SIMULATED
        self._sim = isinstance(self.bus, sim_bus.SimBus)
        if self._sim and sim_bus.POSITIONAL_MESSAGE:  # the in-process bus makes the frame and its copies at once
            self.send = self.bus.send_data  # type: ignore[method-assign]
        if self._sim:  # drain's in-process path itself (no call in between)
            self.drain = self.bus.recv_all  # type: ignore[method-assign]

    def send(self, frame_id: int, payload: bytes | bytearray, t: float) -> can.Message:
        """Send a classic data frame (standard id) stamped ``t``; returns the Message sent."""
        if sim_bus.POSITIONAL_MESSAGE:  # the same Message, without the keywords' cost (sim_bus.MESSAGE_FIELDS)
            msg = can.Message(t, frame_id, False, False, False, None, None, payload, False, False)
        else:
            msg = can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False, timestamp=t, is_rx=False)
        self.bus.send(msg)
        return msg

    def drain(self, expected: int = 0) -> list[can.Message]:
        """Every frame waiting for this node. On a kernel bus, wait briefly for `expected` frames."""
        if self._sim:  # the in-process bus: everything waiting in one call (its frames are is_rx)
            return self.bus.recv_all()  # type: ignore[attr-defined]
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


@contextlib.contextmanager
def _python_can_log_kept() -> Iterator[None]:
    """python-can's log records while a bus opens are kept from stderr: its interface modules log
    warnings when imported ("Kvaser canlib is unavailable.", "uptime library not available") and a
    bus that failed half-way logs "was not properly shut down" when collected, each a second line
    beside the one-line error (CanBusError says what failed); the engine stamps simulated time, so
    a driver's timestamp warning does not concern it. They go to the debug level of the
    ``scenarios.can.bus`` logger instead."""
    log = logging.getLogger("can")
    mine = logging.getLogger(__name__)

    class _Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            mine.debug("python-can: %s", record.getMessage())

    handler, propagate = _Keep(), log.propagate
    log.addHandler(handler)
    log.propagate = False
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.propagate = propagate


def _received(msgs: list[can.Message]) -> list[can.Message]:
    """Frames this node received are marked received (``is_rx``): socketcan marks a frame from
    another socket on the same host as local (MSG_DONTROUTE, is_rx False), the virtual bus copies
    the sender's flag; for the node they came in either way (can.log writes R)."""
    for msg in msgs:
        msg.is_rx = True
    return msgs


def open_nodes(config: BusConfig, names: list[str]) -> dict[str, BusNode]:
    """One node per name on the configured bus (a private virtual channel: the in-process SimBus)."""
    private = config.channel is None and config.interface in SIMULATED
    channel = config.channel or (private_channel() if config.interface in SIMULATED else "vcan0")
    interface = sim_bus.INTERFACE if private else config.interface
    nodes: dict[str, BusNode] = {}
    try:
        for name in names:
            nodes[name] = BusNode(config, channel, name, interface)
    except Exception:
        for node in nodes.values():
            node.close()
        raise
    return nodes
