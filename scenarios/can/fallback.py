"""How a receiving node reacts when its input frames are missing or rejected.

Documented safe behaviour (docs/engine.md): while inputs are missing the node holds its last
output for at most `hold_s` (default: the supervision timeout, timeout_cycles x cycle), then
applies its safe action (controller: the safe command of the scenario, zero torque/force by
default, so the plant coasts unactuated; plant: the same safe input on its actuator). It returns
to normal operation on the first step whose inputs are all used again (supervision.py decides when
a distrusted message is used again: its recovery_frames consecutive OK frames).
"""
from __future__ import annotations

import numpy as np

from scenarios.can.database import MODE_HOLD, MODE_NORMAL, MODE_SAFE
from scenarios.events import Event, EventSink

_KIND = {MODE_NORMAL: "normal", MODE_HOLD: "hold", MODE_SAFE: "safe_action"}


class Fallback:
    def __init__(self, node: str, hold_s: float, safe_output: np.ndarray, emit: EventSink, t0: float = 0.0):
        if hold_s < 0:
            raise ValueError(f"{node}: hold time must be >= 0, got {hold_s}")
        self.node = node
        self.hold_s = hold_s
        self.safe_output = np.asarray(safe_output, dtype=float)
        self.emit = emit
        self.last_fresh_t = t0
        self.mode = MODE_NORMAL

    def update(self, t: float, fresh: bool) -> int:
        """The mode for this step: normal (inputs valid), hold, or safe."""
        if fresh:
            mode = MODE_NORMAL
            self.last_fresh_t = t
        else:
            mode = MODE_HOLD if t - self.last_fresh_t < self.hold_s - 1e-9 else MODE_SAFE
        if mode != self.mode:
            detail = "" if mode == MODE_NORMAL else f"inputs missing for {(t - self.last_fresh_t) * 1000:.0f} ms"
            self.emit(Event(t, _KIND[mode], self.node, "", detail))
            self.mode = mode
        return mode
