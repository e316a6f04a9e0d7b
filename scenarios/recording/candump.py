"""The run's `can.log`: candump's log format (``candump -L``), line for line what python-can's
``can.CanutilsLogWriter`` writes, without a ``can.Message`` per line.

Why: the writer's per-message checks (channel, error, remote, FD flags) and one file write per
frame cost more than the frame's encoding. Here a classic data frame (the testbed's only kind) is
one formatted line, kept in a list and written at every flush (the recorder's flush period) and on
close; any other frame (remote, error, CAN FD) is formatted by python-can's writer itself.
tests/test_can_fast_path.py checks the lines against ``CanutilsLogWriter``.
"""
from __future__ import annotations

import io
from pathlib import Path

import can


class CandumpWriter:
    """Appends frames to a candump log; as CanutilsLogWriter, a stamp earlier than the first
    frame's is written as the first frame's."""

    def __init__(self, path: Path | str, channel: str = "vcan0"):
        self.path = Path(path)
        self.channel = channel
        self._file = open(self.path, "w", encoding="utf-8")
        self._lines: list[str] = []
        self._first: float | None = None
        escaped = channel.replace("%", "%%")
        self._std = f") {escaped} %03X#"
        self._ext = f") {escaped} %08X#"
        self._middle: dict[tuple[int, bool], str] = {}
        self._stamp_of, self._stamp = float("nan"), ""  # write_data's last timestamp and its "(%f" text

    def write(self, timestamp: float, msg: can.Message, rx: bool, hexdata: str | None = None) -> None:
        """One frame, stamped ``timestamp`` (s) and marked received (R) or sent (T); ``hexdata``:
        ``msg.data.hex().upper()`` where the caller has it already."""
        if self._first is None:
            self._first = timestamp or 0.0
        if timestamp < self._first:
            timestamp = self._first
        if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
            self._lines.append(self._by_python_can(timestamp, msg, rx))
            return
        self._lines.append("(%f" % timestamp + self.middle(msg.arbitration_id, msg.is_extended_id)
                           + (msg.data.hex().upper() if hexdata is None else hexdata) + (" R\n" if rx else " T\n"))

    def middle(self, arbitration_id: int, extended: bool) -> str:
        """A line's part between the stamp and the data, ``) vcan0 123#`` (made once per id)."""
        key = (arbitration_id, extended)
        middle = self._middle.get(key)
        if middle is None:
            middle = self._middle[key] = (self._ext if extended else self._std) % arbitration_id
        return middle

    def write_data(self, timestamp: float, middle: str, hexdata: str, rx: bool) -> None:
        """:meth:`write` of a classic data frame whose :meth:`middle` and hex payload the caller has
        (the recorder keeps them per id): the same line, without the frame's flag checks."""
        first = self._first
        if first is None:
            first = self._first = timestamp or 0.0
        if timestamp < first:
            timestamp = first
        if timestamp != self._stamp_of or not timestamp:  # a step's frames share it: "%f" once (0.0 and -0.0 differ)
            self._stamp_of, self._stamp = timestamp, "(%f" % timestamp
        self._lines.append(self._stamp + middle + hexdata + (" R\n" if rx else " T\n"))

    def _by_python_can(self, timestamp: float, msg: can.Message, rx: bool) -> str:
        out = io.StringIO()
        writer = can.CanutilsLogWriter(out, channel=self.channel)
        writer.on_message_received(can.Message(
            timestamp=timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=msg.data,
            is_fd=msg.is_fd, is_rx=rx, bitrate_switch=msg.bitrate_switch,
            error_state_indicator=msg.error_state_indicator, check=False))
        return out.getvalue()

    def flush(self) -> None:
        if self._lines:
            self._file.write("".join(self._lines))
            self._lines.clear()
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()
