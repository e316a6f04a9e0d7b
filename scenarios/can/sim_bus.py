"""The in-process simulated CAN bus: a python-can ``Bus`` (``can.BusABC``) that the engine's
``virtual`` interface opens, registered with python-can as interface ``toast_virtual``
(``can.Bus(interface="toast_virtual", channel=...)``, through the ``can.interface`` entry point).

Why not python-can's own ``virtual`` interface: it deep-copies every frame for every receiver
and goes through ``queue.Queue`` locks and ``BusABC.recv``'s generic timeout loop, about 11 us per
frame here. This bus hands each receiver one new ``can.Message`` (the sender's fields, ``is_rx``
True, its own copy of the payload) through a C ``SimpleQueue``, and ``recv`` takes the waiting
frame directly. Semantics otherwise as python-can's virtual bus: every bus on the same channel in
this process receives what the others send (its own frames only with ``receive_own_messages``),
order is kept, filters (``set_filters``) apply, timestamps are the sender's (simulated time)
unless ``preserve_timestamps`` is False.
"""
from __future__ import annotations

import inspect
import queue
import threading
import time
from typing import Any

import can
from can.bus import BusABC

INTERFACE = "toast_virtual"
#: can.Message's constructor parameters, in python-can's order (4.x). Where the installed python-can
#: has them so, the hot path makes its frames with positional arguments, which costs half of what
#: the same keywords cost; otherwise with the keywords.
MESSAGE_FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                  "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")
POSITIONAL_MESSAGE = tuple(inspect.signature(can.Message).parameters)[:len(MESSAGE_FIELDS)] == MESSAGE_FIELDS
#: The names python-can 4.x's ``Message.__init__`` uses: it assigns its fields, makes ``data`` a
#: bytearray, sets ``dlc`` (``len(data)`` when None) and calls ``_check`` only with ``check=True``.
_INIT_NAMES = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
               "is_fd", "is_rx", "bitrate_switch", "error_state_indicator", "bytearray", "data", "isinstance",
               "TypeError", "type", "len", "dlc", "_check")
#: Where the installed python-can's Message is that (no ``__new__`` of its own, an ``__init__`` that
#: names nothing else), :meth:`SimBus.send_data` makes its classic data frames as the constructor
#: does, by ``object.__new__`` and the same twelve assignments, without the constructor's call
#: (its 13 parameters' binding: about a third of a Message's cost); otherwise by the constructor.
DIRECT_MESSAGE = (POSITIONAL_MESSAGE and can.Message.__new__ is object.__new__ and type(can.Message) is type
                  and getattr(can.Message.__init__, "__code__", None) is not None
                  and can.Message.__init__.__code__.co_names == _INIT_NAMES)

_new = object.__new__
_channels: dict[Any, list["SimBus"]] = {}
_lock = threading.Lock()


class SimBus(BusABC):
    """One node's connection to an in-process channel."""

    def __init__(self, channel: Any = "toast-sim-0", receive_own_messages: bool = False,
                 preserve_timestamps: bool = True, **kwargs: Any):
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel_id = channel
        self.channel_info = f"TOAST simulated bus channel {channel}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._queue: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._open = True
        with _lock:
            self._peers = _channels.setdefault(channel, [])
            self._peers.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        stamp = msg.timestamp if self.preserve_timestamps else time.time()
        data = msg.data
        for peer in self._peers:
            if peer is self and not self.receive_own_messages:
                continue
            if POSITIONAL_MESSAGE:  # MESSAGE_FIELDS' order
                copy = can.Message(stamp, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
                                   msg.is_error_frame, msg.channel, msg.dlc, bytearray(data), msg.is_fd, True,
                                   msg.bitrate_switch, msg.error_state_indicator)
            else:
                copy = can.Message(timestamp=stamp, arbitration_id=msg.arbitration_id, channel=msg.channel,
                                   is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                                   is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=bytearray(data),
                                   is_fd=msg.is_fd, is_rx=True, bitrate_switch=msg.bitrate_switch,
                                   error_state_indicator=msg.error_state_indicator, check=False)
            peer._queue.put(copy)

    def send_data(self, arbitration_id: int, data: bytearray, timestamp: float) -> can.Message:
        """:meth:`send` of a new classic data frame (standard id, ``data`` as its payload, stamped
        ``timestamp``; ``is_rx`` False), which it returns: the frame a node sends and the copies its
        peers receive, made from the arguments (the same fields as ``send`` reads back from the
        sender's Message). Needs :data:`POSITIONAL_MESSAGE`."""
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        message = can.Message
        if not DIRECT_MESSAGE or not isinstance(data, bytearray):
            msg = message(timestamp, arbitration_id, False, False, False, None, None, data, False, False)
            stamp = timestamp if self.preserve_timestamps else time.time()
            dlc = msg.dlc
            for peer in self._peers:
                if peer is self and not self.receive_own_messages:
                    continue
                peer._queue.put(message(stamp, arbitration_id, False, False, False, None, dlc, bytearray(data), False,
                                        True, False, False))
            return msg
        # Message(timestamp, arbitration_id, False, False, False, None, None, data, False, False) (DIRECT_MESSAGE)
        msg = _new(message)
        msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame = timestamp, arbitration_id, False, False
        msg.is_error_frame = msg.is_fd = msg.is_rx = msg.bitrate_switch = msg.error_state_indicator = False
        msg.channel, msg.data, msg.dlc = None, data, len(data)
        stamp = timestamp if self.preserve_timestamps else time.time()
        dlc = msg.dlc
        for peer in self._peers:
            if peer is self and not self.receive_own_messages:
                continue
            # Message(stamp, arbitration_id, False, False, False, None, dlc, bytearray(data), False, True, False, False)
            copy = _new(message)
            copy.timestamp, copy.arbitration_id, copy.is_extended_id, copy.is_remote_frame = stamp, arbitration_id, False, False
            copy.is_error_frame = copy.is_fd = copy.bitrate_switch = copy.error_state_indicator = False
            copy.channel, copy.is_rx, copy.data, copy.dlc = None, True, bytearray(data), dlc
            peer._queue.put(copy)
        return msg

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next waiting frame (filters applied); without one, wait up to ``timeout``."""
        q = self._queue
        if self._filters is None and self._open:  # the engine's case: no filters, no waiting
            if not q.empty():
                return q.get_nowait()
            if timeout is not None and timeout <= 0:
                return None
        return super().recv(timeout)

    def recv_all(self, expected: int = 0) -> list[can.Message]:
        """Every frame waiting now, in order, without waiting (as ``recv(0.0)`` until None): a
        simulated node's receive for one step, without a call per frame. ``expected`` (BusNode.drain's
        argument, which this is on the in-process bus) changes nothing: what was sent is here."""
        q = self._queue
        if self._filters is None and self._open:
            out = []
            while not q.empty():
                out.append(q.get_nowait())
            return out
        out = []
        msg = self.recv(0.0)
        while msg is not None:
            out.append(msg)
            msg = self.recv(0.0)
        return out

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        try:
            if timeout is not None and timeout <= 0:
                return self._queue.get_nowait(), False
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            with _lock:
                self._peers.remove(self)
                if not self._peers:
                    _channels.pop(self.channel_id, None)
        super().shutdown()
