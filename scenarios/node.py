"""Real-time CAN nodes: the plant FMU or the controller as a separate process on a kernel CAN bus.

Why: on vcan0/can0 the two sides of the bus are separate ECUs with their own clocks, so each runs
in its own process and paces itself at the scenario's step (10 ms) against the wall clock. Each
node reuses the engine's parts unchanged: the DBC, the CAN adapters (counters, CRC), supervision
and fallback, the plant FMU unit, the controller builder and the recorder.

Step k of a node, due at wall time ``start + k h``:
  plant      send the sensor frames (outputs at t_k), wait until period start + ``rx_wait_s`` for this cycle's
             command frame, supervise it, apply it (or hold / go safe), ``doStep(t_k, h)``;
  controller wait until period start + ``rx_wait_s`` for the sensor frames, supervise, step the controller on the
             decoded state in normal mode (hold / safe action otherwise), send the command frame.
Supervision runs on the node's elapsed wall time (a real bus has no shared simulated time), and
so do the recorded frames: ``run.mcap`` and ``can.log`` of a node hold what it sent and received.
A late step is not skipped: the node catches up (counted in the summary as overruns).

SIGINT / SIGTERM end the loop after the current step; the recording is closed and
``summary.json`` written either way.
"""
from __future__ import annotations

import json
import math
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.can import database as can_database
from scenarios.can.bus import INTERFACES, BusConfig, BusNode, CanBusError
from scenarios.can.database import MODE_NORMAL, CanDatabase
from scenarios.can.supervision import Supervisor
from scenarios.errors import UsageError
from scenarios.events import Event
from scenarios.recording.recorder import BusTap, Recorder
from scenarios.sides import ControllerSide, PlantSide, RunSeeds, hold_time, set_wind, wire

ROLES = ("plant", "controller")
FLUSH_EVERY = 100  # steps between recording flushes


@dataclass(frozen=True)
class NodeOptions:
    role: str
    scenario: str  # library name or path
    interface: str = "socketcan"
    channel: str = "vcan0"
    out_dir: Path = Path("runs/node")
    duration: float | None = None  # s of wall time; None: the scenario's duration; 0: until signalled
    controller: str | None = None  # controller kind (default: the scenario's)
    seed: int | None = None
    light: Path | None = None  # controller only: playback file (toast_controller.export.playback)
    fmu: Path | None = None  # plant only: this FMU instead of the plant description's (no build)
    rx_wait_s: float = 0.006  # a step waits for its input frames until period start + this
    native: bool = False  # controller only: the C controller (scenario key controller.implementation = "native")
    python: bool = False  # controller only: the torch reference unit (controller.implementation = "python")


class _Stop:
    """SIGINT / SIGTERM set a flag; the loop ends after the current step."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "_Stop":
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum: int, frame: Any) -> None:
        self.signal = signum

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def __bool__(self) -> bool:
        return self.signal is not None


class Node:
    """One real-time node (module docstring)."""

    def __init__(self, options: NodeOptions, db: CanDatabase | None = None):
        from scenarios import scenario_file

        if options.role not in ROLES:
            raise UsageError(f"node role: unknown role {options.role!r} (expected {' or '.join(ROLES)})")
        if options.interface not in INTERFACES:
            raise UsageError(f"--interface: unknown CAN interface {options.interface!r} (python-can knows "
                             f"{', '.join(INTERFACES)})")
        if not 0 < options.rx_wait_s < 1:
            raise UsageError(f"--rx-wait: must be between 0 and 1 s, got {options.rx_wait_s}")
        if options.duration is not None and (not math.isfinite(options.duration) or options.duration < 0):
            raise UsageError(f"--duration: must be >= 0 s, got {options.duration}")
        if options.fmu is not None and options.role != "plant":
            raise UsageError("--fmu: only the plant node runs an FMU")
        if options.light is not None and options.role != "controller":
            raise UsageError("--light: only the controller node has a light mode")
        for flag in ("native", "python"):
            if getattr(options, flag) and (options.role != "controller" or options.light is not None):
                raise UsageError(f"--{flag}: only the controller node without --light chooses the implementation")
        if options.native and options.python:
            raise UsageError("--native and --python: choose one")
        self.o = options
        # only a controller node running the scenario's own controller needs its table checked (torch)
        runs_controller = options.role == "controller" and options.light is None
        implementation = "native" if options.native else "python" if options.python else None
        overrides = {"controller": {"implementation": implementation}} if implementation else None
        self.sc = scenario_file.load(options.scenario, db, check_controller=runs_controller, overrides=overrides)
        self.db = db or self.sc.db or can_database.load()
        self.h = self.sc.step
        self.events: list[Event] = []
        self.recorder: Recorder | None = None
        self.link = wire(self.sc, self.db)[options.role]
        self.overruns = 0  # steps that started a period or more late
        self.skipped = 0  # periods skipped to get back on the wall-clock schedule
        self.cycles = 0  # steps executed
        self.busy_s = 0.0  # wall time spent in steps (not sleeping)
        self.cpu_s = 0.0
        self.max_late_s = 0.0
        self.sent = 0
        self.steps = 0
        self.stopped_by: str | None = None
        self.realtime: Any = None  # native controller: the RealTimeController (its plan timing goes into the summary)

    # -- units ------------------------------------------------------------------------------
    def _seeds(self) -> RunSeeds:
        """The run seed's streams, drawn exactly as the engine draws them."""
        return RunSeeds.of(self.sc.seed if self.o.seed is None else self.o.seed)

    def _plant(self) -> Any:
        from scenarios.units import UnitError, scenario_key, scenario_plant

        profile = self.sc.plant_spec
        path = self.o.fmu or profile.fmu(self.sc.plant.fmi_version)
        if not Path(path).is_file():
            raise UsageError(f"--fmu: {path}: no such FMU file")
        try:
            return scenario_plant(self.sc, path)
        except UnitError as exc:
            raise UsageError(f"{self.sc.path}: {scenario_key(self.sc, exc)}: "
                             f"{exc.cause if exc.parameter is not None else exc}") from None

    def _controller(self, controller_seed: int) -> Any:
        from scenarios.units import ControllerAdapter

        profile = self.sc.plant_spec
        if self.o.light is not None:
            from toast_controller.export.playback import PlaybackController, PlaybackError, load_playback

            try:
                pb = load_playback(self.o.light, profile.states, profile.actions)
            except PlaybackError as exc:
                raise UsageError(f"--light: {exc}") from None
            controller = PlaybackController(pb)
        else:
            from scenarios.engine import build_controller

            controller = build_controller(self.sc, self.o.controller or self.sc.controller.kind, controller_seed)
            if hasattr(controller, "plan_start"):  # the native controller: on a wall clock its MPC must not stall the
                # 10 ms cycle: it runs on a worker thread (toast_controller/realtime.py)
                from toast_controller.realtime import RealTimeController

                controller = self.realtime = RealTimeController(controller)
        return ControllerAdapter("controller", controller, profile.states, profile.actions)

    # -- run --------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        o, sc, h, link = self.o, self.sc, self.h, self.link
        seeds = self._seeds()
        unit = self._plant() if o.role == "plant" else self._controller(seeds.controller)
        wind = None
        if o.role == "plant":
            from plant_models.wind import WindProfile

            wind = WindProfile(sc.wind, seeds.wind, max(sc.duration, o.duration or 0.0), h)
        duration = sc.duration if o.duration is None else o.duration
        steps = int(round(duration / h)) if duration > 0 else None
        try:  # the bus first: a missing vcan0 is a usage error, before any file is written
            bus = BusNode(BusConfig(o.interface, o.channel, rx_wait_s=o.rx_wait_s), o.channel, o.role)
        except CanBusError as exc:
            unit.terminate()
            raise UsageError(f"--interface {o.interface} --channel {o.channel}: {exc} "
                             "(no kernel CAN here? see tools/vcan_vm.py)") from None
        out = Path(o.out_dir)
        self.recorder = rec = Recorder(out, self.db, metadata={"node": {
            "role": o.role, "scenario": sc.name, "interface": o.interface, "channel": o.channel,
            "light": str(o.light or ""), "step_s": repr(h), "hold_s": repr(hold_time(sc, link))}},
            attachments=[(self.db.path.name, "text/x-dbc", self.db.text.encode())], source=o.role)
        tap = BusTap(rec, self.db, observer=False)  # can.log: the node's own frames T, received ones R

        def emit(ev: Event) -> None:
            self.events.append(ev)
            rec.event(ev)
            print(f"[{o.role} t={ev.t:.3f}] {ev.text()}", flush=True)

        perf = time.perf_counter
        wall0 = perf()  # set again when the loop starts

        def elapsed(t: float) -> float:  # a node's clock: its own elapsed wall time
            return perf() - wall0

        kw: dict[str, Any] = dict(clock=elapsed, on_received=tap.frame)
        side: PlantSide | ControllerSide = (PlantSide(sc, link, bus, self.db, emit, unit, **kw) if o.role == "plant"
                                            else ControllerSide(sc, link, bus, self.db, emit, unit, **kw))
        self.side = side
        error: str | None = None
        try:
            unit.setup(0.0, duration if duration > 0 else 1e9)
            print(f"[{o.role}] running on {o.interface}:{o.channel}, step {h * 1000:g} ms"
                  + (f", {duration:g} s" if steps else ", until signalled"), flush=True)
            with _Stop() as stop:
                wall0 = perf()
                k = 0
                cpu0 = time.process_time()
                while not stop and (steps is None or k < steps):
                    t = k * h
                    late = perf() - (wall0 + t)
                    if late < 0:
                        time.sleep(-late)
                    else:
                        self.max_late_s = max(self.max_late_s, late)
                        if late >= h:  # a missed period is skipped, not sent late in a burst
                            skip = int(late / h)
                            self.overruns += 1
                            self.skipped += skip
                            if steps is not None and k + skip >= steps:
                                break  # the run's time is up
                            if o.role == "plant":  # the physics still runs through the skipped periods
                                unit.do_step(k * h, skip * h)  # one call: a late node must not get later
                            k += skip
                            t = k * h
                    tw = perf()
                    deadline = wall0 + t + o.rx_wait_s
                    if isinstance(side, PlantSide):
                        set_wind(unit, sc.plant_spec, wind, t)  # type: ignore[arg-type]
                        self._sent(tap, side.send(t))
                        pmode = side.apply(t, bus.collect(set(link.rx), deadline))
                        rec.truth(elapsed(t), {**{n: float(v) for n, v in zip(unit.outputs, unit.y)},
                                               **{n: float(v) for n, v in zip(unit.inputs, unit.u)},
                                               "mode": pmode, "t_sim": t})
                        unit.do_step(t, h)
                    else:
                        mode = side.decide(t, bus.collect(set(link.rx), deadline))
                        self._sent(tap, side.send(t))
                        internals = unit.internals() if mode == MODE_NORMAL else {}
                        rec.internals(elapsed(t), {"command": side.command_values, "mode": int(mode),
                                                   "t_sim": t, **internals})
                    self.busy_s += perf() - tw
                    if self.cycles % FLUSH_EVERY == 0:
                        rec.flush()  # a crash loses at most the last second of recording
                    k += 1
                    self.steps = k
                    self.cycles += 1
                self.cpu_s = time.process_time() - cpu0
                if stop:
                    self.stopped_by = signal.Signals(stop.signal).name
        except Exception as exc:  # recorded, the recording still closed below
            error = f"{type(exc).__name__}: {exc}"
            emit(Event(self.steps * h, "run_error", o.role, "", error))
        finally:
            rec.close()
            bus.close()
            unit.terminate()
        summary = self._summary(side.supervisor, error)
        (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        print(f"[{o.role}] stopped after {self.steps} steps"
              + (f" by {self.stopped_by}" if self.stopped_by else "") + (f": {error}" if error else ""), flush=True)
        return summary

    def _sent(self, tap: BusTap, msgs: list) -> None:
        """The frames this node just sent, into its recording (stamped with the node's clock)."""
        for msg in msgs:
            tap.frame(msg.timestamp, msg)
        self.sent += len(msgs)

    def _summary(self, sup: Supervisor, error: str | None) -> dict[str, Any]:
        c = sup.counts
        kinds: dict[str, int] = {}
        for ev in self.events:
            kinds[ev.kind] = kinds.get(ev.kind, 0) + 1
        first = {}
        for ev in self.events:
            first.setdefault(ev.kind, round(ev.t, 6))
        return {"role": self.o.role, "scenario": self.sc.name, "interface": self.o.interface,
                "channel": self.o.channel, "light": str(self.o.light or ""), "steps": self.steps,
                "step_s": self.h, "frames_sent": self.sent, "frames_received": c.frames,
                "crc_errors": c.crc_errors, "counter_errors": c.counter_errors, "timeouts": c.timeouts,
                "deadline_misses": c.deadline_misses, "out_of_range": c.out_of_range, "unknown_frames": c.unknown,
                "overruns": self.overruns, "skipped_periods": self.skipped, "cycles": self.cycles,
                "max_late_ms": round(self.max_late_s * 1000, 3),
                "busy_ms_per_cycle": round(1000 * self.busy_s / max(self.cycles, 1), 3),
                "cpu_ms_per_cycle": round(1000 * self.cpu_s / max(self.cycles, 1), 3),
                "events": dict(sorted(kinds.items())), "first_event_t": first,
                "stopped_by": self.stopped_by, "error": error,
                "files": {"mcap": "run.mcap", "can_log": "can.log"},
                **({"mpc": self.realtime.timing()} if self.realtime is not None else {})}


def run_node(options: NodeOptions) -> dict[str, Any]:
    return Node(options).run()


def record_light(scenario: str | Path, out: str | Path, gain: list[float], controller: str | None = None,
                 seed: int | None = None, duration: float | None = None) -> Path:
    """Record a light-mode playback file: run the scenario in process (simulated time, virtual
    bus) and keep the controller's feed-forward ``u0_star`` and reference per step from the run's
    ``/controller/internals`` topic; ``gain`` is the fixed K (row-major, actions x states)."""
    import tempfile

    from mcap.reader import make_reader

    from scenarios import scenario_file
    from scenarios.engine import run_scenario
    from toast_controller.export.playback import playback_from_internals, save_playback

    sc = scenario_file.load(scenario)
    profile = sc.plant_spec
    n, m = len(profile.states), len(profile.actions)
    if len(gain) != n * m or not all(math.isfinite(g) for g in gain):
        raise UsageError(f"--gain: needs {m * n} finite numbers ({m} action(s) x {n} states: "
                         f"{', '.join(profile.states)}), got {gain}")
    overrides = {"can": {"interface": "virtual", "realtime": False}}
    if duration is not None:
        overrides["duration"] = duration
    with tempfile.TemporaryDirectory(prefix="toast_record_light_") as tmp:
        run_scenario(sc.path, controller=controller, seed=seed, out_dir=tmp, overrides=overrides)
        times, records = [], []
        with open(Path(tmp) / "run.mcap", "rb") as f:
            for _, _, msg in make_reader(f).iter_messages(topics=["/controller/internals"]):
                rec = json.loads(msg.data)
                if "u0_star" not in rec or "reference" not in rec:
                    raise UsageError(f"{sc.path}: controller {controller or sc.controller.kind!r} logs no feed-forward "
                                     "(u0_star, reference): record a TOAST-family controller")
                times.append(msg.log_time / 1e9)
                records.append(rec)
    pb = playback_from_internals(times, records, np.asarray(gain).reshape(m, n), profile.states, profile.actions,
                                 [b[0] for b in profile.action_bounds], [b[1] for b in profile.action_bounds],
                                 profile.angle_states,
                                 source=f"toast node record-light --scenario {scenario} --seed {seed} "
                                        f"--controller {controller or sc.controller.kind}")
    return save_playback(out, pb)
