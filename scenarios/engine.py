"""The SIL master: steps the plant FMU and the controller unit in lock-step over CAN, records all.

One step k at simulated time t = k * h (never accumulated):
  1. the wind w(t) is set on the plant's `wind_speed` input;
  2. the plant's CAN adapter sends its sensor frames (outputs at t) through its fault injector;
  3. the controller's adapter receives them, supervision checks them, the fallback decides
     (normal / hold / safe); in normal mode the controller unit steps on the decoded state;
  4. the controller's adapter sends the command frame, the plant's adapter receives and
     supervises it and writes the command into the plant's inputs (or holds / goes safe);
  5. the recorder logs every frame as it goes on the bus (after fault injection), the plant truth, the
     controller internals, events and (every scene period) the scene;
  6. the plant FMU does its step [t, t + h].
With `coupling = "direct"` steps 2-4 copy values without CAN (the reference for quantisation).
A unit failure (FMI error, NaN) ends the run: it is recorded as an event, the recording is closed
cleanly, and the summary says what failed where and when. SIGINT / SIGTERM end it the same way
after a whole step (scenarios/stop_signals.py; RunInterrupted).
"""
from __future__ import annotations

import functools
import json
import math
import platform
import signal
import subprocess
import time
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import Any, Callable

import numpy as np

from plant_models.registry import PlantSpec
from plant_models.wind import WindProfile
from scenarios.can import database as can_database
from scenarios.can.bus import BusConfig, CanBusError, open_nodes
from scenarios.can.database import MODE_HOLD, MODE_NORMAL, MODE_SAFE, CanDatabase
from scenarios.can.faults import FaultInjector
from scenarios.errors import UsageError
from scenarios.events import Event
from scenarios.heap import frozen_heap
from scenarios.metrics import (CycleStats, derivative_action_mean, evaluate_pass, gain_range, rms, state_cost,
                               steady_metrics, tracking_errors)
from scenarios.race import Race
from scenarios.recording.recorder import BusTap, JsonRow, Recorder
from scenarios.recording.run_folder import RunFolder, RunFolderError
from scenarios.recording.scene import make_scene
from scenarios.controller_section import SMPPI_CONTROLLERS, controller_config
from scenarios.scenario_file import Scenario, with_controller
from scenarios.stop_signals import StopSignals
from scenarios.sides import ControllerSide, Link, PlantSide, RunSeeds, Sides, controller_io, set_wind, wire
from scenarios.units import (ConstantController, ControllerAdapter, FmuUnit, PDController, UnitError, scenario_key,
                             scenario_plant)



@dataclass
class RunResult:
    summary: dict[str, Any]
    out_dir: Path
    events: list[Event]
    times: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    references: np.ndarray
    wind: np.ndarray

    @property
    def success(self) -> bool:
        return bool(self.summary["success"])

    @property
    def mcap(self) -> Path:
        return self.out_dir / "run.mcap"

    @property
    def can_log(self) -> Path:
        return self.out_dir / "can.log"

    def events_of(self, kind: str, node: str | None = None, message: str | None = None) -> list[Event]:
        return [e for e in self.events if e.kind == kind and (node is None or e.node == node)
                and (message is None or e.message == message)]


class EngineError(RuntimeError):
    """The run could not complete (unit failure); the recording and summary were still written."""


class RunInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the run after a whole step; the recording is finished (its
    ``run_end`` steps = the steps recorded), ``/events`` and summary.json say so. ``signum``: the
    signal; ``toast run`` exits with 128 + signum (130, 143), as a shell reports a killed command.
    A KeyboardInterrupt, not an EngineError: what called the run stops too (a test session, a
    script's loop of runs), as it did when SIGINT raised KeyboardInterrupt inside the step."""

    def __init__(self, message: str, signum: int, started: bool = True):
        super().__init__(message)
        self.signum = signum
        self.started = started  # False: stopped in its set-up, the run folder left as it was


@functools.lru_cache(maxsize=1)
def git_commit() -> str:
    """The checkout's commit, read once per process (all runs of a process record the same one)."""
    try:
        here = Path(__file__).resolve().parent  # git finds the checkout from any folder inside it
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        return out.stdout.strip() if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def versions() -> dict[str, str]:
    """The versions of Python and the packages a recording depends on (its ``versions`` metadata)."""
    return dict(_versions())


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    """Read once per process, as :func:`git_commit` (importlib.metadata scans sys.path for each
    package: about 10 ms a run, inside the run's measured CPU time)."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for dist in ("toast-sil", "fmpy", "python-can", "cantools", "mcap", "foxglove-sdk", "numpy", "torch", "jsbsim"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def build_controller(scenario: Scenario, kind: str, seed: int) -> Any:
    """The controller object (reset/step/internals) for a kind: the TOAST ControllerUnit on the
    plant's description, or a Python unit. The scenario is valid for ``kind`` (scenario_file checked it)."""
    spec = scenario.plant_spec
    section = scenario.controller
    if kind == "constant":
        return ConstantController(np.array(section.value) if section.value else np.zeros(spec.m))
    if kind == "pd":
        low = np.array([b[0] for b in spec.action_bounds])
        high = np.array([b[1] for b in spec.action_bounds])
        return PDController(np.array(section.kp), spec.target(scenario.task), spec.angle_states, low, high)
    if section.implementation == "native":  # the C library (toast_controller/native.py), same config, no torch
        from toast_controller.native import build_native_controller as build_toast
    else:
        from toast_controller.unit import build_controller as build_toast  # type: ignore[assignment]
    # the swing tasks pick their target posture; a race's cost asks for its v_ref
    controller = build_toast(spec, section.model, controller_config(scenario, kind, seed),
                             target={"swing_up": "up", "swing_down": "down"}.get(scenario.task),
                             v_ref=scenario.race.v_ref if scenario.race is not None else None)
    if section.implementation == "native":  # [controller.native]
        controller.set_kernel(section.native_kernel)
        from toast_controller.native import auto_threads

        threads = section.native_threads
        controller.set_threads(auto_threads(controller.num_samples) if threads == "auto" else threads)
    return controller


@dataclass
class _Trace:
    """The per-step arrays of a run (what RunResult and the summary are made of). The engine
    hands each step's row over as Python lists (:meth:`step`) and they are written into the arrays
    in blocks (:meth:`commit`): one numpy assignment per row and array costs about as much as a
    frame's encoding, a block's assignment about as much as one."""

    times: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    references: np.ndarray
    wind: np.ndarray
    monitors: np.ndarray
    modes: np.ndarray  # the controller's fallback mode per step
    plant_modes: np.ndarray  # the plant's fallback mode per step (for its command input)
    gains: list = field(default_factory=list)  # the feedback gain K (row-major) of each MPC period
    n_x: int = 0  # the plant's states: the first n_x outputs of a row, the monitored outputs after them
    n_u: int = 0  # the plant's actions: the first n_u inputs
    fixed_reference: np.ndarray | None = None  # the reference of a row that reports none (the task's target)
    _rows: list = field(default_factory=list)  # the rows since the last commit
    _next: int = 0  # the first step no commit has written

    BLOCK = 256  # rows per commit

    @classmethod
    def empty(cls, steps: int, h: float, spec: PlantSpec, fixed_reference: np.ndarray | None = None) -> "_Trace":
        n, m = len(spec.states), len(spec.actions)
        return cls(np.arange(steps) * h, np.full((steps, n), np.nan), np.full((steps, m), np.nan),
                   np.full((steps, n), np.nan), np.full(steps, np.nan),
                   np.full((steps, len(spec.monitor_outputs)), np.nan), np.zeros(steps, dtype=int),
                   np.zeros(steps, dtype=int), n_x=n, n_u=m, fixed_reference=fixed_reference)

    def step(self, outputs: list[float], actions: list[float], w: float, mode: int, plant_mode: int,
             fixed: bool) -> None:
        """The next step's row: the plant's outputs (states, then monitored outputs) and applied
        actions as fresh lists, the wind, both fallback modes, and whether its reference is
        ``fixed_reference`` (a controller's own reference is written at once: it may be a buffer
        the controller reuses)."""
        rows = self._rows
        rows.append((outputs, actions, w, mode, plant_mode, fixed))
        if len(rows) >= self.BLOCK:
            self.commit()

    def commit(self) -> None:
        """Write the buffered rows into the arrays (the same float64 and int values as row by row).
        Each column goes through ``np.fromiter`` with its count (a C loop setting each value as an
        assignment does): ``np.array`` of a list of lists inspects every element for its shape and
        type first, which cost about as much as the rest of a step's recording."""
        rows = self._rows
        if not rows:
            return
        n = len(rows)
        k0 = self._next
        k1 = k0 + n
        outs, acts, ws, modes, plant_modes, fixed = zip(*rows)
        width = len(outs[0])
        outputs = np.fromiter(chain.from_iterable(outs), dtype=float, count=n * width).reshape(n, width)
        self.states[k0:k1] = outputs[:, :self.n_x]
        self.monitors[k0:k1] = outputs[:, self.n_x:]
        self.actions[k0:k1] = np.fromiter(chain.from_iterable(acts), dtype=float, count=n * self.n_u).reshape(n, self.n_u)
        self.wind[k0:k1] = np.fromiter(ws, dtype=float, count=n)
        self.modes[k0:k1] = np.fromiter(modes, dtype=self.modes.dtype, count=n)
        self.plant_modes[k0:k1] = np.fromiter(plant_modes, dtype=self.plant_modes.dtype, count=n)
        if all(fixed):  # the usual case: every row's reference is the fixed one
            self.references[k0:k1] = self.fixed_reference
        elif any(fixed):
            self.references[[k0 + i for i, f in enumerate(fixed) if f]] = self.fixed_reference
        self._next = k1
        rows.clear()


class Engine:
    """The lock-step master of one scenario run (module docstring); :meth:`run` runs it once."""

    def __init__(self, scenario: Scenario, *, controller: str | None = None, seed: int | None = None,
                 out_dir: Path | str = "runs/latest", progress: bool = False, db: CanDatabase | None = None,
                 fmu_path: Path | None = None, overrides: dict | None = None,
                 controller_factory: Callable[[Scenario, str, int], Any] | None = None, plot: bool = True):
        self.kind = controller or scenario.controller.kind
        self.plot = plot  # plot.png (a sweep's runs without run folders skip it: about 1 s each)
        self.scenario = with_controller(scenario, self.kind)  # checked for that kind (scenario_file)
        self.controller_factory = controller_factory or build_controller  # e.g. scenarios.controller_fmu
        # what runs the controller, for summary.json and the recording's metadata: the SMPPI kinds'
        # [controller] implementation ("native" C or "python" torch), a factory's own word
        # (controller_fmu_factory: "fmu"), "python" for the constant and PD units
        if controller_factory is not None:
            self.implementation = str(getattr(controller_factory, "implementation", "external"))
        else:
            self.implementation = (self.scenario.controller.implementation if self.kind in SMPPI_CONTROLLERS
                                   else "python")
        self.overrides = overrides or {}
        self.seed = scenario.seed if seed is None else seed
        self.out_dir = Path(out_dir)
        self.progress = progress
        self.db = db or scenario.db or can_database.load()
        self.fmu_path = fmu_path
        self.events: list[Event] = []
        self.race: Race | None = None  # a vehicle race's lap state (set by run)
        self.sides: Sides | None = None  # the two ends of the bus (None with coupling = "direct")
        self.timing = {"fmu": 0.0, "can": 0.0, "controller": 0.0, "recorder": 0.0}
        self._race_over = False  # a departure with reset_on_departure = false ends the run
        self._truth: tuple[JsonRow | None] | None = None  # the /plant/truth row format (_truth_row)
        self._folder: RunFolder | None = None  # the run's folder while run() holds it
        self._stop: StopSignals | None = None  # SIGINT / SIGTERM seen while run() holds them
        spec, task = self.scenario.plant_spec, self.scenario.task
        # the trace's reference where the controller reports none: the task's target posture
        self._fixed_reference = (spec.target(task) if self.kind not in SMPPI_CONTROLLERS and spec.has_target(task)
                                 else None)

    # -- run -------------------------------------------------------------------------------
    def run(self) -> RunResult:
        """The run, holding its folder (``RunFolder``: made, locked against a second run; the
        recording staged there until the loop starts, when it replaces an earlier run's outputs)
        from before anything is unpacked until summary.json is written."""
        last_words = (f"{{signal}} again: the run stopped at once, inside a step ({self.out_dir / 'run.mcap'} is "
                      f"not finished: `toast mcap recover` it)")
        with RunFolder(self.out_dir) as folder, StopSignals(last_words) as stop:
            self._folder, self._stop = folder, stop
            try:
                return self._run()
            finally:
                self._folder = self._stop = None

    def _run(self) -> RunResult:
        sc, spec, h, steps = self.scenario, self.scenario.plant_spec, self.scenario.step, self.scenario.steps
        seeds = RunSeeds.of(self.seed)
        ctrl = ControllerAdapter("controller", self.controller_factory(sc, self.kind, seeds.controller),
                                 *controller_io(spec))
        plant: FmuUnit | None = None
        recorder: Recorder | None = None
        error: str | None = None
        interrupted: tuple[int, str] | None = None  # (signal, message) of a run SIGINT / SIGTERM stopped
        k_done = 0
        pbar = None
        try:  # whatever fails, every part made so far is closed (an unpacked FMU is removed)
            wind = WindProfile(sc.wind, seeds.wind, sc.duration, h)
            race = self.race = Race(sc.race) if sc.race is not None else None
            plant = scenario_plant(sc, self._plant_fmu(), race)
            links = wire(sc, self.db)
            trace = _Trace.empty(steps, h, spec, self._fixed_reference)
            scene = make_scene(spec, race)
            scene_every = int(round(sc.recorder.scene_period / h))
            flush_every = int(round(sc.recorder.flush_period / h))
            cycles = CycleStats()
            wall0, cpu0 = time.perf_counter(), time.process_time()
            try:
                recorder = self._open_recorder(steps, scene_every)
                emit = self._emitter(recorder)
                tap = BusTap(recorder, self.db, cycles)
                if sc.can.coupling != "direct":
                    self.sides = self._open_sides(links, plant, ctrl, emit, seeds)
                plant.setup(0.0, sc.duration)
                ctrl.setup(0.0, sc.duration)
                stop = self._stop if self._stop is not None else StopSignals()
                if stop.signum is not None:  # stopped before it started: DIR keeps the earlier run's files
                    raise RunInterrupted(f"interrupted by {stop.name} before the run started "
                                         f"({self.out_dir} unchanged)", stop.signum, started=False)
                pbar = self._progress_bar()
                self._start_outputs()  # the run starts stepping: its files replace an earlier run's
                with frozen_heap():  # the collector leaves the pre-run heap alone (scenarios/heap.py)
                    realtime = sc.can.realtime
                    for k in range(steps):
                        if stop.signum is not None:  # SIGINT / SIGTERM: stop between two whole steps
                            interrupted = (stop.signum, f"interrupted by {stop.name} at t = {k * h:.3f} s "
                                                        f"({k} of {steps} steps)")
                            break
                        t = k * h
                        if realtime:
                            time.sleep(max(0.0, wall0 + t - time.perf_counter()))
                        w = set_wind(plant, spec, wind, t)
                        y = plant.y_values  # the plant's outputs at t, a fresh list (only its doStep changes them)
                        mode, plant_mode, command, t3 = self._exchange(t, h, plant, ctrl, tap)
                        t4 = self._observe(k, t, trace, y, w, mode, plant_mode, command, plant, ctrl, recorder, scene,
                                           scene_every, flush_every, t3)
                        if race is None:
                            plant.do_step(t, h)
                        else:
                            self._race_step(t, h, plant, ctrl, race, emit)
                        self.timing["fmu"] += time.perf_counter() - t4
                        k_done = k + 1
                        if race is not None and (race.finished or self._race_over):
                            break
                        if pbar is not None and k % 100 == 99:
                            pbar.update(100 * h)
            except UnitError as exc:
                error = str(exc)
                ev = Event(exc.t if exc.t is not None else k_done * h,
                           "fmi_error" if exc.unit == "plant" else "run_error", "engine", exc.unit, str(exc))
                self.events.append(ev)
                if recorder is not None:
                    recorder.event(ev)
            if interrupted is not None and error is None:  # the event at the time the run stopped
                ev = Event(round(k_done * h, 9), "interrupted", "engine", "",
                           f"{signal.Signals(interrupted[0]).name} after {k_done} of {steps} steps")
                self.events.append(ev)
                if recorder is not None:
                    recorder.event(ev)
                error = interrupted[1]
            else:
                interrupted = None
        finally:
            if pbar is not None:
                pbar.update(round(k_done * h - pbar.n, 6))
                pbar.close()
            try:
                if recorder is not None:
                    recorder.close(end={"steps": str(k_done), "sim_time_s": repr(round(k_done * h, 9))})
            finally:
                for node in self.sides.nodes if self.sides is not None else ():
                    node.close()
                if plant is not None:
                    plant.terminate()
                ctrl.terminate()
        trace.commit()  # the rows since the last block
        self._start_outputs()  # a unit that failed in its setup: its recording and summary say why
        if self._stop is not None:  # summary.json and the plot are written under the usual handlers
            self._stop.__exit__()
        return self._finish(trace, k_done, time.perf_counter() - wall0, time.process_time() - cpu0, cycles, error,
                            interrupted)

    # -- the parts of a run ------------------------------------------------------------------
    def _plant_fmu(self) -> Path:
        if self.fmu_path is not None:
            return Path(self.fmu_path)
        return self.scenario.plant_spec.fmu(self.scenario.plant.fmi_version)

    def _start_outputs(self) -> None:
        """The staged recording into the run folder, the earlier run's outputs removed (RunFolder.start)."""
        if self._folder is not None:
            self._folder.start()

    def _open_recorder(self, steps: int, scene_every: int) -> Recorder:
        """The run's recording, in the run folder's staging folder (moved into the folder when the
        run starts stepping); a folder that takes no file (a full disk, a quota) is the run
        folder's problem, reported as such."""
        sc = self.scenario
        try:
            where = self._folder.staging if self._folder is not None else self.out_dir
            return Recorder(where, self.db, chunk_size=sc.recorder.chunk_size,
                            metadata=self._metadata(steps, scene_every),
                            attachments=[(self.db.path.name, "text/x-dbc", self.db.text.encode()),
                                         (sc.path.name, "application/toml", sc.text.encode())])
        except OSError as exc:
            raise RunFolderError(self.out_dir, f"cannot write the recording: {exc.strerror or exc}") from None

    def _emitter(self, recorder: Recorder) -> Callable[[Event], None]:
        """Events go to the run's list and to the recording."""

        def emit(ev: Event) -> None:
            self.events.append(ev)
            recorder.event(ev)

        return emit

    def _progress_bar(self):
        if not self.progress:
            return None
        from tqdm import tqdm

        sc = self.scenario
        return tqdm(total=round(sc.duration, 6), unit="sim s", desc=f"{sc.name} [{self.kind}]",
                    bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")

    def _open_sides(self, links: dict[str, Link], plant: FmuUnit, ctrl: ControllerAdapter,
                    emit: Callable[[Event], None], seeds: RunSeeds) -> Sides:
        """Both bus nodes and the two sides on them; the fault injectors draw from the run's fault stream."""
        sc = self.scenario
        nodes = open_nodes(BusConfig(sc.can.interface, sc.can.channel), ["plant", "controller"])  # CanBusError
        fault_rng = np.random.default_rng(seeds.faults)

        def faults(name: str) -> FaultInjector:
            return FaultInjector(name, list(sc.faults), {a.spec.name for a in links[name].tx}, fault_rng, emit)

        plant_side = PlantSide(sc, links["plant"], nodes["plant"], self.db, emit, plant, faults=faults("plant"))
        ctrl_side = ControllerSide(sc, links["controller"], nodes["controller"], self.db, emit, ctrl,
                                   faults=faults("controller"))
        return Sides(plant_side, ctrl_side, list(nodes.values()))

    def _exchange(self, t: float, h: float, plant: FmuUnit, ctrl: ControllerAdapter,
                  tap: BusTap) -> tuple[int, int, list[float], float]:
        """Sensor values to the controller, the command back to the plant: over the bus (the
        sides' step logic, every frame to the recorder's tap) or, with coupling = "direct", copied.
        Returns the controller's mode, the plant's mode, the command and the time it ended
        (``time.perf_counter``: where the next timer starts)."""
        perf, tm = time.perf_counter, self.timing
        t0 = perf()
        if self.sides is None:
            ctrl.u[:] = plant.y[: len(ctrl.u)]
            t1 = perf()
            ctrl.do_step(t, h)
            t2 = perf()
            plant.u[: len(ctrl.y)] = ctrl.y
            tm["can"] += t1 - t0
            tm["controller"] += t2 - t1
            return MODE_NORMAL, MODE_NORMAL, ctrl.y_view.tolist(), perf()
        ps, cs = self.sides.plant, self.sides.controller
        unit0 = cs.unit_s
        sent = ps.send(t)
        ta = perf()
        tap.frames(t, sent)
        tb = perf()
        mode = cs.decide(t, cs.node.drain(expected=len(cs.link.rx)))
        sent = cs.send(t)
        tc = perf()
        tap.frames(t, sent)
        td = perf()
        plant_mode = ps.apply(t, ps.node.drain(expected=len(ps.link.rx)))
        tap_s, unit_s = (tb - ta) + (td - tc), cs.unit_s - unit0
        tm["recorder"] += tap_s
        tm["controller"] += unit_s
        end = perf()
        tm["can"] += end - t0 - tap_s - unit_s
        return mode, plant_mode, cs.command_values, end

    def _observe(self, k: int, t: float, trace: _Trace, y: list[float], w: float, mode: int, plant_mode: int,
                 command: list[float], plant: FmuUnit, ctrl: ControllerAdapter, recorder: Recorder, scene: Any,
                 scene_every: int, flush_every: int, t0: float) -> float:
        """The step into the trace and the recording: plant truth, controller internals, the scene.
        ``y``: the plant's outputs at t (states, then monitored outputs); ``t0``: when the exchange
        ended (``time.perf_counter``), where this timer starts. Returns when it ended."""
        spec = self.scenario.plant_spec
        n_x, m = trace.n_x, trace.n_u
        perf = time.perf_counter
        u = plant.u_view.tolist()  # plant.u.tolist()
        x_true = y[:n_x]
        ti = perf()
        internals = ctrl.internals() if mode == MODE_NORMAL else {}
        t_internals = perf() - ti
        self.timing["controller"] += t_internals  # the unit's own logging cost is the controller's
        if internals.get("mpc_updated") and "K" in internals:
            trace.gains.append(internals["K"])
        ref = internals.get("reference")
        if ref is not None:
            trace.references[k] = ref
        trace.step(y, u[:m], w, mode, plant_mode, ref is None and trace.fixed_reference is not None)
        row = self._truth[0] if self._truth is not None else self._truth_row(spec, plant)
        if row is not None:  # the plant's states, inputs, monitored outputs
            recorder.truth_row(t, row, x_true + u + y[n_x:])
        else:
            truth = {n: float(v) for n, v in zip(spec.states, x_true)}
            for n, v in zip(plant.inputs, u):
                truth[n] = float(v)
            for n, v in zip(spec.monitor_outputs, y[n_x:]):
                truth[n] = float(v)
            recorder.truth(t, truth)
        recorder.internals(t, {"command": command, "mode": int(mode), **internals})
        if scene.draws_plan and internals.get("mpc_updated") and hasattr(ctrl.controller, "planned_states"):
            scene.plan(ctrl.controller.planned_states())
        if k % scene_every == 0:
            recorder.scene(t, scene.update(t) if k % (scene_every * scene.full_every) == 0 else scene.partial(t),
                           scene.transforms(t, x_true))
        if k % flush_every == flush_every - 1:
            recorder.flush()
        end = perf()
        self.timing["recorder"] += end - t0 - t_internals
        return end

    def _truth_row(self, spec: PlantSpec, plant: FmuUnit) -> JsonRow | None:
        """The /plant/truth row format, built on the first step; None when a name repeats (an
        input named like a state: the dict's overwriting order is kept by the dict path)."""
        if self._truth is None:
            names = (*spec.states, *plant.inputs, *spec.monitor_outputs)
            self._truth = (JsonRow(names),) if len(set(names)) == len(names) else (None,)
        return self._truth[0]

    def _finish(self, trace: _Trace, n: int, wall: float, cpu: float, cycles: CycleStats,
                error: str | None, interrupted: tuple[int, str] | None = None) -> RunResult:
        """summary.json and plot.png beside the recording; EngineError after them if a unit failed,
        RunInterrupted if a signal stopped the run (summary.json's ``interrupted`` names it)."""
        self.cpu_time_s = cpu
        sc = self.scenario
        result = RunResult({}, self.out_dir, self.events, trace.times[:n], trace.states[:n], trace.actions[:n],
                           trace.references[:n], trace.wind[:n])
        names = {s.frame_id: s.name for s in self.db.by_name.values()}
        result.summary = self._summary(result, wall, cycles, names, error,
                                       {"controller": trace.modes[:n], "plant": trace.plant_modes[:n]}, trace.monitors[:n],
                                       trace.gains)
        if interrupted is not None:
            result.summary["interrupted"] = {"signal": signal.Signals(interrupted[0]).name,
                                             "t": round(n * sc.step, 9), "steps": n, "steps_planned": sc.steps}
        (self.out_dir / "summary.json").write_text(json.dumps(result.summary, indent=2, sort_keys=True) + "\n")
        if self.plot:
            from scenarios.plot import plot_run

            plot_run(result, sc.plant_spec, self.out_dir / "plot.png",
                     title=f"{sc.name} [{self.kind}], seed {self.seed}", race=self.race)
        if interrupted is not None:
            raise RunInterrupted(interrupted[1], interrupted[0])
        if error:
            raise EngineError(error)
        return result

    # -- race --------------------------------------------------------------------------------
    def _race_step(self, t: float, h: float, plant: FmuUnit, ctrl: ControllerAdapter, race: Race, emit) -> None:
        """The plant's step in a race: a departure or a failed FMU step ends the lap, and the car
        is put back on the start line (the paper's rule) with the controller reset; the run goes on."""
        n_x = len(self.scenario.plant_spec.states)
        t1 = round(t + h, 9)
        try:
            plant.do_step(t, h)
        except UnitError as exc:
            if exc.unit != "plant":
                raise
            emit(Event(t1, "plant_error_reset", "engine", "plant", exc.cause))
            race.fail_lap(t1, "plant_error", exc.cause)
            self._restart(t1, plant, ctrl, race, emit)
            return
        s, d = float(plant.y[n_x]), float(plant.y[n_x + 1])
        outcome = race.update(t1, s, d)
        if outcome == "completed":
            lap = race.laps[-1] if race.finished else race.laps[-2]
            emit(Event(t1, "lap_completed", "engine", "plant", f"lap {lap.number} in {lap.t_end - lap.t_start:.3f} s"))
        elif outcome == "departure":
            emit(Event(t1, "off_track", "engine", "plant", f"|d| = {abs(d):.2f} m > {race.limit:g} m at s = {s:.1f} m"))
            race.fail_lap(t1, "departure", f"d = {d:.3f} m at s = {s:.2f} m")
            if not self.scenario.race.reset_on_departure:  # type: ignore[union-attr]
                self._race_over = True
                return
            self._restart(t1, plant, ctrl, race, emit)

    def _restart(self, t: float, plant: FmuUnit, ctrl: ControllerAdapter, race: Race, emit) -> None:
        if race.finished:
            return
        plant.reset(t)  # fmi*Reset, the unit's parameters (track, start pose) set again
        ctrl.restart()  # the controller resets on its next step, from the new state, its noise stream running on
        emit(Event(t, "lap_reset", "engine", "plant", f"lap {race.current.number} starts from the start line"))

    # -- summary ---------------------------------------------------------------------------
    def _metadata(self, steps: int, scene_every: int) -> dict[str, dict[str, str]]:
        sc = self.scenario
        return {
            "run": {"scenario": sc.name, "scenario_file": sc.path.name, "controller": self.kind,
                    "implementation": self.implementation, "seed": str(self.seed),
                    "plant": sc.plant.model, "fmi_version": str(sc.plant.fmi_version), "task": sc.task,
                    "step_s": repr(sc.step), "steps": str(steps), "duration_s": repr(sc.duration),
                    "scene_every_steps": str(scene_every), "coupling": sc.can.coupling,
                    "can_interface": sc.can.interface, "commit": git_commit()},
            "versions": versions(),
            # keys the run replaced in the attached scenario file (command-line or test overrides)
            "overrides": {"json": json.dumps(self.overrides, sort_keys=True, default=str)},
        }

    def _summary(self, result: RunResult, wall: float, cycles: CycleStats, names: dict[int, str],
                 error: str | None, modes: dict[str, np.ndarray], monitors: np.ndarray,
                 gains: list | None = None) -> dict[str, Any]:
        """``modes``: each node's fallback mode per step; ``monitors``: the plant's monitored outputs
        per step (its spec's monitor_outputs, e.g. s_track, d_track); ``gains``: K of each MPC period."""
        sc = self.scenario
        profile = sc.plant_spec
        n = len(result.times)
        sim = n * sc.step
        race = self.race
        if race is not None:  # the vehicle's state cost: the cost map's M = |d| / half width
            cost = np.abs(monitors[:, 1]) / race.track.half_width if n else np.array([])
        else:
            cost = state_cost(profile, result.states, sc.task) if n else np.array([])
        state_cost_mean = float(cost.mean()) if n else math.nan
        errs = tracking_errors(profile, result.states, result.references) if n else np.array([])
        counts = {"counter_errors": 0, "crc_errors": 0, "timeouts": 0, "deadline_misses": 0, "out_of_range": 0}
        per_node = {}
        for side in (self.sides.plant, self.sides.controller) if self.sides is not None else ():
            name, c = side.name, side.supervisor.counts
            per_node[name] = {"frames": c.frames, "counter_errors": c.counter_errors, "crc_errors": c.crc_errors,
                              "timeouts": c.timeouts, "deadline_misses": c.deadline_misses, "out_of_range": c.out_of_range}
            for key in counts:
                counts[key] += per_node[name][key]
        can_errors = counts["counter_errors"] + counts["crc_errors"] + counts["timeouts"] + counts["out_of_range"]
        passed = evaluate_pass(profile, sc.task, result.times, result.states, sc.pass_criteria, state_cost_mean,
                               can_errors, error)
        race_summary = None
        if race is not None:
            race_summary = race.summary(result.times, result.states, result.actions, monitors[:, 0],
                                        profile.model_actions)
            passed.checks["laps"] = {"ok": race_summary["laps_completed"] == race.config.laps,
                                     "completed": race_summary["laps_completed"], "planned": race.config.laps}
            passed.success = all(c["ok"] for c in passed.checks.values())
        kinds: dict[str, int] = {}
        for ev in self.events:
            kinds[ev.kind] = kinds.get(ev.kind, 0) + 1
        steps_done = max(n, 1)
        return {
            "scenario": sc.name,
            "scenario_file": str(sc.path),
            "controller": self.kind,
            "implementation": self.implementation,
            "seed": self.seed,
            "plant": sc.plant.model,
            "task": sc.task,
            "steps": n,
            "sim_time_s": round(sim, 9),
            "wall_time_s": round(wall, 4),
            "cpu_time_s": round(self.cpu_time_s, 4),  # this process's CPU time over the same span
            "real_time_factor": round(sim / wall, 3) if wall > 0 else math.inf,
            "state_cost_mean": state_cost_mean,
            "derivative_action_mean": derivative_action_mean(result.actions) if n else math.nan,
            "tracking_error_rms": rms(errs),
            "success": passed.success,
            "pass": passed.checks,
            **({"steady": steady_metrics(profile, sc.task, result.times, result.states, result.actions,
                                         *self._hold(sc))} if race is None else {}),
            "error": error,
            "can": {"coupling": sc.can.coupling, "frames": int(sum(cycles.frames.values())),
                    "cycle_ms": cycles.cycle_ms(names), **counts, "per_receiver": per_node},
            "events": dict(sorted(kinds.items())),
            "fallback_steps": {node: {"hold": int((m == MODE_HOLD).sum()), "safe": int((m == MODE_SAFE).sum())}
                               for node, m in modes.items()},
            "step_cost_us": {k: round(1e6 * v / steps_done, 3) for k, v in self.timing.items()},
            "files": {"mcap": "run.mcap", "can_log": "can.log", "plot": "plot.png"},
            **({"race": race_summary} if race_summary is not None else {}),
            **({"gain": gain_range(gains)} if gains else {}),
        }


    @staticmethod
    def _hold(sc: Scenario) -> tuple[float, float]:
        """[pass] hold_from (default: half the duration) and hold_band (default: the tolerance of
        the plant's first angle state, else 0.3 rad)."""
        p, spec = sc.pass_criteria, sc.plant_spec
        band = p.hold_band
        if band is None:
            angles = [spec.states[i] for i in spec.angle_states]
            band = next((p.tolerance[a] for a in angles if a in p.tolerance), 0.3)
        return (sc.duration / 2 if p.hold_from is None else p.hold_from), band


def run_scenario(name_or_path: str | Path, *, controller: str | None = None, seed: int | None = None,
                 out_dir: Path | str = "runs/latest", progress: bool = False, overrides: dict | None = None,
                 controller_factory: Callable[[Scenario, str, int], Any] | None = None,
                 plot: bool = True, fmu_path: Path | None = None, check_controller: bool = True) -> RunResult:
    """Load a scenario (library name or path), optionally override keys, check it for the
    controller kind, and run it (``fmu_path``: this plant FMU instead of the built one, e.g. an SSP
    package's; ``check_controller`` False: the controller factory brings its own model, as a foreign
    package's controller FMU does, so the scenario's controller section is not checked). Every problem of the user's making is a UsageError naming the key (a bus that
    cannot be opened included); a unit failing during the run is an EngineError."""
    from scenarios import scenario_file

    scenario = scenario_file.load(name_or_path, overrides=overrides, check_controller=check_controller)
    if controller is not None:
        scenario = scenario_file.with_controller(scenario, controller)
    engine = Engine(scenario, controller=controller, seed=seed, out_dir=out_dir, progress=progress,
                    overrides=overrides, controller_factory=controller_factory, plot=plot, fmu_path=fmu_path)
    try:
        return engine.run()
    except UnitError as exc:  # only the plant's construction lets one out (a failing run is an EngineError)
        raise UsageError(f"{scenario.path}: {scenario_key(scenario, exc)}: "
                         f"{exc.cause if exc.parameter is not None else exc}") from None
    except CanBusError as exc:
        raise UsageError(f"{scenario.path}: can.interface: {exc}" + (
            " (this kernel has no SocketCAN: use interface = \"virtual\", or tools/vcan_vm.py)"
            if "Address family" in str(exc) else "")) from None

