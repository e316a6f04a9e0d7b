"""Run events (supervision findings, fault windows, fallback mode changes, FMI errors).

Each becomes a `foxglove.Log` message in the recording and a marker in plot.png.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

# foxglove.LogLevel numbers
DEBUG, INFO, WARNING, ERROR, FATAL = 1, 2, 3, 4, 5

# kind -> level. The kinds are the vocabulary tests and users assert on.
KINDS: dict[str, int] = {
    "timeout": ERROR,  # no valid frame of an id for timeout_cycles cycles
    "recovered": INFO,  # recovery_frames consecutive OK frames after a timeout or counter error: used again
    "deadline_miss": WARNING,  # a frame overdue by more than half a cycle
    "counter_jump": WARNING,  # alive counter advanced by more than 1 (frames lost)
    "counter_repeat": WARNING,  # alive counter did not advance (frozen sender): data rejected
    "counter_wrong_sequence": ERROR,  # counter jumped beyond max_delta_counter: data rejected
    "crc_error": ERROR,  # profile 2 CRC mismatch: data rejected
    "out_of_range": ERROR,  # decoded value outside its DBC range: data rejected
    "tx_clamped": WARNING,  # a sender had to clamp a value to its DBC range
    "unknown_frame": WARNING,  # a frame id the receiver does not expect
    "hold": WARNING,  # receiver holds its last output (inputs missing)
    "safe_action": ERROR,  # receiver applies its documented safe action
    "normal": INFO,  # receiver back to normal operation
    "fault_start": INFO,
    "fault_end": INFO,
    "fmi_error": FATAL,
    "run_error": FATAL,
    "interrupted": WARNING,  # SIGINT / SIGTERM: the run stopped after a whole step (engine.StopSignals)
    "run_start": INFO,  # the recording's first /events message (t = 0), so every run has the channel;
    # written by the recorder only: not in a run's event list nor summary.json's counts
    # vehicle races (scenarios/race.py)
    "lap_completed": INFO,  # the car crossed the start line going forwards
    "off_track": ERROR,  # |d| beyond the departure offset: the lap failed
    "plant_error_reset": ERROR,  # the plant FMU failed a step (e.g. rollover): the lap failed
    "lap_reset": WARNING,  # the car was put back on the start line (fmi*Reset) for a new lap
}


@dataclass(frozen=True)
class Event:
    t: float  # simulated time, s
    kind: str
    node: str  # who observed it: controller, plant, engine
    message: str  # CAN message (or unit variable) concerned, "" if none
    detail: str = ""

    @property
    def level(self) -> int:
        return KINDS[self.kind]

    def text(self) -> str:
        subject = f" {self.message}" if self.message else ""
        detail = f": {self.detail}" if self.detail else ""
        return f"{self.node}: {self.kind}{subject}{detail}"

    def as_dict(self) -> dict:
        return {"t": round(self.t, 9), "kind": self.kind, "node": self.node, "message": self.message,
                "detail": self.detail}


EventSink = Callable[[Event], None]
