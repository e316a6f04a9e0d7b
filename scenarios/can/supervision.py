"""Receiver-side CAN supervision: E2E (CRC, alive counter), timeouts, deadlines, value ranges.

Conventions (AUTOSAR E2E profile 2 state machine, opendbc practice):
- a frame with a wrong CRC, a repeated counter, a counter jump beyond `max_delta_counter`, or a
  signal outside its DBC range is rejected (its data is not used) and reported;
- a counter jump of 2..max_delta_counter is reported but the data is used (frames were lost);
- a frame overdue by more than half a cycle is a `deadline_miss` (once per gap);
- no valid frame for `timeout_cycles` cycles is a `timeout` (once per loss of the message);
- recovery (the E2E profile 2 check's SyncCounter, kept simple): after a `timeout`, a
  `counter_repeat` or a `counter_wrong_sequence` the receiver distrusts the message until
  `recovery_frames` (N) consecutive OK frames arrived: valid length and CRC, every signal in range,
  the counter advanced by 1..max_delta_counter over the frame before. After a timeout the first
  frame with a valid CRC only sets the counter reference (its freshness cannot be proven), so a
  sender whose counter is frozen never recovers, however long the freeze. A CRC error or an
  out-of-range frame in the middle restarts the count. The N-th OK frame is used and reported as
  `recovered`; the frames before it are rejected. The first frame of a run is trusted at once (the
  counter initialises on it), so a run without faults is unaffected.
Detection only; how a receiver reacts is fallback.py.
"""
from __future__ import annotations

from dataclasses import dataclass

from scenarios.can import e2e
from scenarios.can.database import MessageSpec
from scenarios.events import Event, EventSink

EPS = 1e-9


@dataclass(frozen=True)
class SupervisionConfig:
    timeout_cycles: int = 10
    max_delta_counter: int = 3
    deadline_factor: float = 1.5  # a frame is overdue after this many cycles without one
    recovery_frames: int = 3  # consecutive OK frames before a distrusted message is used again

    def __post_init__(self) -> None:
        if self.recovery_frames < 1:
            raise ValueError(f"recovery_frames must be >= 1, got {self.recovery_frames}")


@dataclass
class _Track:
    spec: MessageSpec
    last_valid_t: float
    last_counter: int | None = None
    timed_out: bool = False
    overdue: bool = False
    received: int = 0
    rejected: int = 0
    resync: bool = False  # after a timeout: the next frame with a valid CRC only sets the counter reference
    pending: int = 0  # consecutive OK frames still needed before the data is trusted (0: trusted)
    deadline_age: float = 0.0  # overdue beyond this age (deadline_factor x cycle + EPS), set by the Supervisor
    timeout_age: float = 0.0  # timed out from this age on (timeout_cycles x cycle - EPS)
    limits: tuple = ()  # (name, minimum - EPS, maximum + EPS, SignalSpec) per payload signal, set by the Supervisor


@dataclass
class SupervisionCounts:
    frames: int = 0
    crc_errors: int = 0
    counter_errors: int = 0
    out_of_range: int = 0
    timeouts: int = 0
    deadline_misses: int = 0
    unknown: int = 0


class Supervisor:
    """Supervises the messages one node receives."""

    def __init__(self, node: str, specs: list[MessageSpec], config: SupervisionConfig, emit: EventSink, t0: float = 0.0,
                 db=None):
        self.node = node
        self.db = db  # a CanDatabase, for its memoised decoder
        self.config = config
        self.emit = emit
        self.tracks = {s.frame_id: _Track(s, last_valid_t=t0) for s in specs}
        for track in self.tracks.values():  # the same floats as computed per check
            track.deadline_age = config.deadline_factor * track.spec.cycle_s + EPS
            track.timeout_age = config.timeout_cycles * track.spec.cycle_s - EPS
            track.limits = tuple((name, sig.minimum - EPS, sig.maximum + EPS, sig)
                                 for name, sig in track.spec.signals.items())
        self._tracks = tuple(self.tracks.values())
        self.counts = SupervisionCounts()

    def receive(self, t: float, frame_id: int, payload: bytes | bytearray) -> dict[str, float] | None:
        """Check one frame; the decoded signals when it is valid, None when it is rejected."""
        track = self.tracks.get(frame_id)
        counts = self.counts
        counts.frames += 1
        if track is None:
            counts.unknown += 1
            self.emit(Event(t, "unknown_frame", self.node, f"0x{frame_id:X}"))
            return None
        spec = track.spec
        track.received += 1
        db = self.db
        if db is not None:  # the verdict (and signals) the recorder's tap memoised for these bytes
            last = db.memo.get(frame_id)  # db.checked, its memo's hit looked up here
            ok, decoded = last[1] if last is not None and last[0] == payload else db.checked(frame_id, payload)
        else:
            decoded = None
            ok = len(payload) == spec.length and payload[0] == e2e.profile2_crc(payload, spec.data_id)
        if not ok:
            self.counts.crc_errors += 1
            track.rejected += 1
            if track.pending:
                track.pending = self.config.recovery_frames  # the OK frames must be consecutive
            detail = f"length {len(payload)} != {spec.length}" if len(payload) != spec.length else (
                f"crc 0x{payload[0]:02X} != 0x{e2e.expected_crc(payload, spec.data_id):02X}")
            self.emit(Event(t, "crc_error", self.node, spec.name, detail))
            return None
        counter = payload[1] & 0x0F  # e2e.counter_of
        cfg = self.config
        last = track.last_counter
        if last is not None and not track.resync:
            delta = (counter - last) % e2e.COUNTER_MODULO  # e2e.counter_delta
            if delta == 0:
                self.counts.counter_errors += 1
                track.rejected += 1
                track.pending = cfg.recovery_frames
                self.emit(Event(t, "counter_repeat", self.node, spec.name, f"counter {counter} repeated"))
                return None
            if delta > cfg.max_delta_counter:
                self.counts.counter_errors += 1
                track.rejected += 1
                track.last_counter = counter  # re-synchronise on the newest frame
                track.pending = cfg.recovery_frames
                self.emit(Event(t, "counter_wrong_sequence", self.node, spec.name,
                                f"counter {counter} after {(counter - delta) % e2e.COUNTER_MODULO} (delta {delta})"))
                return None
            if delta > 1:
                self.counts.counter_errors += 1
                self.emit(Event(t, "counter_jump", self.node, spec.name, f"{delta - 1} frame(s) lost"))
        if decoded is None:  # no db, or its decode raised (it raises again here)
            decoded = spec.decode(payload) if db is None else db.decode(spec.frame_id, bytes(payload))
        for name, lo, hi, sig in track.limits:
            v = decoded[name]
            if not lo <= v <= hi:
                self.counts.out_of_range += 1
                track.rejected += 1
                track.last_counter = counter
                if track.resync or track.pending:
                    track.resync, track.pending = False, cfg.recovery_frames
                self.emit(Event(t, "out_of_range", self.node, spec.name,
                                f"{name} = {v:g} outside [{sig.minimum:g}, {sig.maximum:g}]"))
                return None
        track.last_counter = counter
        if track.resync:  # the counter's reference after a timeout: not yet proven fresh
            track.resync, track.pending = False, cfg.recovery_frames
            track.rejected += 1
            return None
        if track.pending:
            track.pending -= 1
            if track.pending:
                track.rejected += 1
                return None
            self.emit(Event(t, "recovered", self.node, spec.name,
                            f"{cfg.recovery_frames} consecutive valid frame(s)"
                            + (" after a timeout" if track.timed_out else "")))
            track.timed_out = False
        track.last_valid_t = t
        track.overdue = False
        return decoded

    def check(self, t: float) -> None:
        """Deadline and timeout checks, after this step's frames were received."""
        cfg = self.config
        for track in self._tracks:
            age = t - track.last_valid_t
            if age <= track.deadline_age and age < track.timeout_age:  # the usual case: nothing to report
                continue
            if not track.overdue and age > track.deadline_age:
                track.overdue = True
                self.counts.deadline_misses += 1
                self.emit(Event(t, "deadline_miss", self.node, track.spec.name, f"no valid frame for {age * 1000:.0f} ms"))
            if not track.timed_out and age >= track.timeout_age:
                track.timed_out = True
                track.resync, track.pending = True, 0  # the next frame re-synchronises, then N OK frames
                self.counts.timeouts += 1
                self.emit(Event(t, "timeout", self.node, track.spec.name,
                                f"no valid frame for {cfg.timeout_cycles} cycles ({age * 1000:.0f} ms)"))

    def timed_out(self, frame_id: int) -> bool:
        return self.tracks[frame_id].timed_out
