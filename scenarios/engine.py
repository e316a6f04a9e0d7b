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
cleanly, and the summary says what failed where and when.
"""
from __future__ import annotations

import functools
import json
import math
import platform
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from scenarios import can_database, e2e
from scenarios.can_adapter import RxAdapter, TxAdapter
from scenarios.can_bus import BusConfig, BusNode, CanBusError, open_nodes
from scenarios.can_database import MODE_NORMAL, MODE_SAFE, CanDatabase, MessageSpec
from scenarios.errors import UsageError
from scenarios.events import Event
from scenarios.fallback import Fallback
from scenarios.faults import FaultInjector
from scenarios.metrics import CycleStats, derivative_action_mean, evaluate_pass, rms, state_cost, tracking_errors
from scenarios.race import Race
from scenarios.recorder import Recorder
from scenarios.scenario_file import SMPPI_CONTROLLERS, Scenario
from scenarios.scene import make_scene
from scenarios.supervision import SupervisionConfig, Supervisor
from scenarios.units import ConstantController, ControllerAdapter, FmuUnit, PDController, UnitError, scenario_plant

UNIT_NODES = {"plant": "PLANT", "controller": "CONTROLLER"}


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


@functools.lru_cache(maxsize=1)
def _git_commit() -> str:
    """The checkout's commit, read once per process (all runs of a process record the same one)."""
    try:
        root = Path(__file__).resolve().parents[1]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        return out.stdout.strip() if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for dist in ("toast-sil", "fmpy", "python-can", "cantools", "mcap", "foxglove-sdk", "numpy", "torch", "jsbsim"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def build_controller(scenario: Scenario, kind: str, seed: int) -> Any:
    """The controller object (reset/step/internals) for a kind: TOAST ControllerUnit or a Python unit."""
    profile = scenario.plant_spec
    section = scenario.controller
    low = np.array([b[0] for b in profile.action_bounds])
    high = np.array([b[1] for b in profile.action_bounds])
    if kind == "constant":
        return ConstantController(np.array(section.value) if section.value else np.zeros(len(profile.actions)))
    if kind == "pd":
        if not section.kp:
            raise UsageError(f"{scenario.path}: controller.kp: missing: controller 'pd' needs gains")
        return PDController(np.array(section.kp), profile.target(scenario.task), profile.angle_states, low, high)
    if kind not in SMPPI_CONTROLLERS:
        raise UsageError(f"{scenario.path}: controller.kind: unknown controller {kind!r}")
    if section.model is None:
        raise UsageError(f"{scenario.path}: controller.model: missing: controller {kind!r} needs a trained model file")
    from toast_controller.model_file import ModelFileError
    from toast_controller.unit import build_controller as build_toast

    config = _controller_config(scenario, kind, seed)
    # the swing tasks pick their target posture; a race's cost asks for its v_ref
    target = {"swing_up": "up", "swing_down": "down"}.get(scenario.task)
    v_ref = scenario.race.v_ref if scenario.race is not None else None
    try:
        return build_toast(profile, section.model, config, target=target, v_ref=v_ref)
    except (ModelFileError, OSError) as exc:
        raise UsageError(f"{scenario.path}: controller.model: {exc}") from None
    except (ValueError, TypeError) as exc:  # a parameter the controller rejects
        raise UsageError(f"{scenario.path}: controller.parameters: {exc}") from None


def _controller_config(scenario: Scenario, kind: str, seed: int) -> Any:
    import dataclasses

    from toast_controller.smppi import SMPPIConfig
    from toast_controller.unit import ControllerConfig, plant_smppi

    params = dict(scenario.controller.parameters)
    where = f"{scenario.path}: controller.parameters"

    def tuples(v: Any) -> Any:
        return tuple(tuples(x) for x in v) if isinstance(v, list) else v

    known = {f.name for f in dataclasses.fields(ControllerConfig)}
    smppi_raw = params.pop("smppi", {})
    if not isinstance(smppi_raw, dict):
        raise UsageError(f"{where}.smppi: must be a table")
    smppi_known = {f.name for f in dataclasses.fields(SMPPIConfig)}
    for k in smppi_raw:
        if k not in smppi_known:
            raise UsageError(f"{where}.smppi.{k}: unknown key (known: {', '.join(sorted(smppi_known))})")
    for k in params:
        if k not in known or k in ("feedback", "seed", "smppi", "dt_feedback"):
            raise UsageError(f"{where}.{k}: unknown or engine-owned key (known: "
                             f"{', '.join(sorted(known - {'feedback', 'seed', 'smppi', 'dt_feedback'}))})")
    try:
        # The table overrides single fields of the plant's own SMPPI settings.
        smppi = plant_smppi(scenario.plant_spec, **{k: tuples(v) for k, v in smppi_raw.items()})
        return ControllerConfig(feedback=kind, seed=seed % (2**31), dt_feedback=scenario.step, smppi=smppi,
                                **{k: tuples(v) for k, v in params.items()})
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{where}: {exc}") from None


@dataclass
class _Link:
    """One node's CAN side: what it sends, what it receives, how it supervises and reacts."""

    unit_name: str
    tx: list[TxAdapter]
    rx: dict[int, RxAdapter]
    node: BusNode | None = None
    supervisor: Supervisor | None = None
    fallback: Fallback | None = None
    faults: FaultInjector | None = None
    fresh: set[int] = field(default_factory=set)


class Engine:
    def __init__(self, scenario: Scenario, *, controller: str | None = None, seed: int | None = None,
                 out_dir: Path | str = "runs/latest", progress: bool = False, db: CanDatabase | None = None,
                 fmu_path: Path | None = None, overrides: dict | None = None,
                 controller_factory: Callable[[Scenario, str, int], Any] | None = None):
        self.scenario = scenario
        self.controller_factory = controller_factory or build_controller  # e.g. scenarios.controller_fmu
        self.overrides = overrides or {}
        self.kind = controller or scenario.controller.kind
        self.seed = scenario.seed if seed is None else seed
        self.out_dir = Path(out_dir)
        self.progress = progress
        self.db = db or can_database.load()
        self.fmu_path = fmu_path
        self.events: list[Event] = []
        self.race: Race | None = None  # a vehicle race's lap state (set by run)
        self.timing = {"fmu": 0.0, "can": 0.0, "controller": 0.0, "recorder": 0.0}

    # -- wiring -----------------------------------------------------------------------------
    def _links(self, plant: FmuUnit, ctrl: ControllerAdapter) -> dict[str, _Link]:
        units = {"plant": plant, "controller": ctrl}
        tx: dict[str, dict[str, list[tuple[str, int]]]] = {"plant": {}, "controller": {}}
        rx: dict[str, dict[str, list[tuple[str, int]]]] = {"plant": {}, "controller": {}}
        where = f"{self.scenario.path}: can.signals"
        for var, target in self.scenario.can.signals.items():
            unit_name, _, variable = var.partition(".")
            msg_name, _, signal = target.partition(".")
            spec = self.db.message(msg_name)
            unit = units[unit_name]
            if spec.sender == UNIT_NODES[unit_name]:
                if variable not in unit.outputs:
                    raise UsageError(f"{where}.{var}: {msg_name} is sent by {unit_name}, but {variable!r} is not one of its "
                                     f"outputs ({', '.join(unit.outputs)})")
                tx[unit_name].setdefault(msg_name, []).append((signal, unit.outputs.index(variable)))
            else:
                if variable not in unit.inputs:
                    raise UsageError(f"{where}.{var}: {unit_name} receives {msg_name}, but {variable!r} is not one of "
                                     f"its inputs ({', '.join(unit.inputs)})")
                rx[unit_name].setdefault(msg_name, []).append((signal, unit.inputs.index(variable)))
        links = {}
        for name in ("plant", "controller"):
            try:
                txa = [TxAdapter(self.db.message(m), src) for m, src in sorted(tx[name].items())]
            except ValueError as exc:
                raise UsageError(f"{where}: {exc}") from None
            rxa = {self.db.message(m).frame_id: RxAdapter(self.db.message(m), dst) for m, dst in sorted(rx[name].items())}
            links[name] = _Link(name, txa, rxa)
        return links

    # -- run -------------------------------------------------------------------------------
    def run(self) -> RunResult:
        sc = self.scenario
        profile = sc.plant_spec
        h, steps = sc.step, sc.steps
        seeds = np.random.SeedSequence(self.seed).spawn(3)
        wind_seed = int(seeds[0].generate_state(1)[0])
        fault_rng = np.random.default_rng(seeds[1])
        controller_seed = int(seeds[2].generate_state(1)[0])
        emit = self.events.append

        from plant_models.wind import WindProfile

        ctrl = ControllerAdapter("controller", self.controller_factory(sc, self.kind, controller_seed), profile.states,
                                 profile.actions)
        wind = WindProfile(sc.wind, wind_seed, sc.duration, h)
        fmu_path = self.fmu_path
        if fmu_path is None:
            import plant_models

            fmu_path = plant_models.ensure_fmu(profile.fmu_model, sc.plant.fmi_version)
        race = self.race = Race(sc.race) if sc.race is not None else None
        plant = scenario_plant(sc, fmu_path, race)
        i_wind = len(profile.actions)  # plant inputs: the actions, then the wind (if the plant has one)
        has_wind = profile.wind_input is not None
        n_x = len(profile.states)  # plant outputs: the states, then the monitored outputs
        try:
            links = self._links(plant, ctrl)
        except Exception:
            plant.terminate()  # removes the unpacked FMU
            raise
        direct = sc.can.coupling == "direct"
        safe = np.array(sc.supervision.safe_action if sc.supervision.safe_action is not None else [0.0] * len(profile.actions))
        sup_cfg = SupervisionConfig(sc.supervision.timeout_cycles, sc.supervision.max_delta_counter)
        nodes: dict[str, BusNode] = {}
        recorder: Recorder | None = None
        scene = make_scene(profile, race)
        scene_every = int(round(sc.recorder.scene_period / h))
        flush_every = int(round(sc.recorder.flush_period / h))
        cycles = CycleStats()
        names = {s.frame_id: s.name for s in self.db.by_name.values()}

        times = np.arange(steps) * h
        states = np.full((steps, len(profile.states)), np.nan)
        actions = np.full((steps, len(profile.actions)), np.nan)
        refs = np.full((steps, len(profile.states)), np.nan)
        winds = np.full(steps, np.nan)
        monitors = np.full((steps, len(profile.monitor_outputs)), np.nan)
        modes = np.zeros(steps, dtype=int)
        error: str | None = None
        k_done = 0
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        pbar = None
        try:
            recorder = Recorder(self.out_dir, self.db, chunk_size=sc.recorder.chunk_size,
                                metadata=self._metadata(steps, scene_every),
                                attachments=[(self.db.path.name, "text/x-dbc", self.db.text.encode()),
                                             (sc.path.name, "application/toml", sc.text.encode())])
            rec = recorder

            def emit(ev: Event) -> None:  # noqa: F811 - events go to the list and the recording
                self.events.append(ev)
                rec.event(ev)

            if not direct:
                try:
                    nodes = open_nodes(BusConfig(sc.can.interface, sc.can.channel), ["plant", "controller"])
                except CanBusError as exc:
                    raise UsageError(f"{sc.path}: can.interface: {exc}" + (
                        " (this kernel has no SocketCAN: use interface = \"virtual\", or tools/vcan_vm.py)"
                        if "Address family" in str(exc) else "")) from None
                for name, link in links.items():
                    link.node = nodes[name]
                    specs = [a.spec for a in link.rx.values()]
                    link.supervisor = Supervisor(name, specs, sup_cfg, emit, db=self.db)
                    hold = sc.supervision.hold_s
                    if hold is None:
                        hold = sup_cfg.timeout_cycles * max((s.cycle_s for s in specs), default=h)
                    link.fallback = Fallback(name, hold, safe, emit)
                    link.faults = FaultInjector(name, list(sc.faults), {a.spec.name for a in link.tx}, fault_rng, emit)
            plant.setup(0.0, sc.duration)
            ctrl.setup(0.0, sc.duration)
            if self.progress:
                from tqdm import tqdm

                pbar = tqdm(total=round(sc.duration, 6), unit="sim s", desc=f"{sc.name} [{self.kind}]",
                            bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")
            realtime = sc.can.realtime
            sent: list = []  # frames put on the bus this phase, for the recorder
            plant_link, ctrl_link = links["plant"], links["controller"]
            last_cmd = np.zeros(len(profile.actions))
            perf = time.perf_counter
            tm = self.timing
            for k in range(steps):
                t = k * h
                if realtime:
                    lag = wall0 + t - perf()
                    if lag > 0:
                        time.sleep(lag)
                w = wind.speed(t) if has_wind else 0.0
                if has_wind:
                    plant.u[i_wind] = w
                x_true = plant.y[:n_x].copy()
                t0 = perf()
                if direct:
                    ctrl.u[:] = x_true
                    t1 = perf()
                    ctrl.do_step(t, h)
                    t2 = perf()
                    plant.u[:i_wind] = ctrl.y
                    mode = MODE_NORMAL
                    tm["can"] += t1 - t0
                    tm["controller"] += t2 - t1
                    t3 = perf()
                else:
                    self._transmit(t, plant_link, plant.y, MODE_NORMAL, emit, sent)
                    ta = perf()
                    self._record_bus(t, sent, recorder, cycles)
                    tb = perf()
                    self._receive(t, ctrl_link, ctrl.u)
                    mode = ctrl_link.fallback.update(t, len(ctrl_link.fresh) == len(ctrl_link.rx))
                    t1 = perf()
                    if mode == MODE_NORMAL:
                        ctrl.do_step(t, h)
                        last_cmd = ctrl.y.copy()
                    elif mode == MODE_SAFE:
                        last_cmd = safe.copy()
                    t2 = perf()
                    self._transmit(t, ctrl_link, last_cmd, mode, emit, sent)
                    tc = perf()
                    self._record_bus(t, sent, recorder, cycles)
                    td = perf()
                    received = plant.u.copy()
                    self._receive(t, plant_link, received)
                    pmode = plant_link.fallback.update(t, len(plant_link.fresh) == len(plant_link.rx))
                    if pmode == MODE_NORMAL:
                        plant.u[:i_wind] = received[:i_wind]
                    elif pmode == MODE_SAFE:
                        plant.u[:i_wind] = safe
                    t3 = perf()
                    tap_s = (tb - ta) + (td - tc)
                    tm["can"] += (t1 - t0) + (t3 - t2) - tap_s
                    tm["recorder"] += tap_s
                    tm["controller"] += t2 - t1
                states[k] = x_true
                monitors[k] = plant.y[n_x:]
                actions[k] = plant.u[:i_wind]
                winds[k] = w
                modes[k] = mode
                ti = perf()
                internals = ctrl.internals() if mode == MODE_NORMAL else {}
                t3 += perf() - ti  # the unit's own logging cost counts as controller time
                tm["controller"] += perf() - ti
                ref = internals.get("reference")
                if ref is not None:
                    refs[k] = ref
                elif self.kind not in SMPPI_CONTROLLERS and race is None:  # a race has no target posture
                    refs[k] = profile.target(sc.task)
                truth = {n: float(v) for n, v in zip(profile.states, x_true)}
                for n, v in zip(plant.inputs, plant.u):
                    truth[n] = float(v)
                for n, v in zip(profile.monitor_outputs, plant.y[n_x:]):
                    truth[n] = float(v)
                recorder.truth(t, truth)
                recorder.internals(t, {"command": last_cmd.tolist() if not direct else ctrl.y.tolist(),
                                       "mode": int(mode), **internals})
                if scene.draws_plan and internals.get("mpc_updated") and hasattr(ctrl.controller, "planned_states"):
                    scene.plan(ctrl.controller.planned_states())
                if k % scene_every == 0:
                    recorder.scene(t, scene.update(t) if k % (scene_every * scene.full_every) == 0 else scene.partial(t),
                                   scene.transforms(t, x_true))
                if k % flush_every == flush_every - 1:
                    recorder.flush()
                t4 = perf()
                tm["recorder"] += t4 - t3
                if race is None:
                    plant.do_step(t, h)
                else:
                    self._race_step(t, h, plant, ctrl, race, emit)
                tm["fmu"] += perf() - t4
                k_done = k + 1
                if race is not None and (race.finished or self._race_over):
                    break
                if pbar is not None and k % 100 == 99:
                    pbar.update(100 * h)
        except UnitError as exc:
            error = str(exc)
            ev = Event(exc.t if exc.t is not None else k_done * h, "fmi_error" if exc.unit == "plant" else "run_error",
                       "engine", exc.unit, str(exc))
            self.events.append(ev)
            if recorder is not None:
                recorder.event(ev)
        finally:
            if pbar is not None:
                pbar.update(round(k_done * h - pbar.n, 6))
                pbar.close()
            if recorder is not None:
                recorder.close(end={"steps": str(k_done), "sim_time_s": repr(round(k_done * h, 9))})
            for node in nodes.values():
                node.close()
            plant.terminate()
            ctrl.terminate()
        wall = time.perf_counter() - wall0
        self.cpu_time_s = time.process_time() - cpu0
        n = k_done
        result = RunResult({}, self.out_dir, self.events, times[:n], states[:n], actions[:n], refs[:n], winds[:n])
        result.summary = self._summary(result, wall, cycles, names, links, error, modes[:n], monitors[:n])
        (self.out_dir / "summary.json").write_text(json.dumps(result.summary, indent=2, sort_keys=True) + "\n")
        from scenarios.plot import plot_run

        plot_run(result, profile, self.out_dir / "plot.png", title=f"{sc.name} [{self.kind}], seed {self.seed}",
                 race=race)
        if error:
            raise EngineError(error)
        return result

    # -- race --------------------------------------------------------------------------------
    _race_over = False  # a departure with reset_on_departure = false ends the run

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

    # -- CAN steps ----------------------------------------------------------------------------
    def _transmit(self, t: float, link: _Link, outputs: np.ndarray, mode: int, emit, sent: list) -> None:
        faults, node = link.faults, link.node
        faults.begin_step(t)
        for frame_id, payload in faults.release(t):
            sent.append(node.send(frame_id, payload, t))
        for adapter in link.tx:
            name = adapter.spec.name
            values, clamped = adapter.signals(outputs)
            if clamped:
                emit(Event(t, "tx_clamped", link.unit_name, name, ", ".join(clamped)))
            overrides = faults.overrides(name)
            if overrides:
                values.update(overrides)
            payload = adapter.encode(values, mode, faults.freeze_counter(name))
            for frame_id, data in faults.transmit(t, name, adapter.spec.frame_id, payload):
                sent.append(node.send(frame_id, data, t))

    def _receive(self, t: float, link: _Link, inputs: np.ndarray) -> None:
        link.fresh.clear()
        sup = link.supervisor
        for msg in link.node.drain(expected=len(link.rx)):
            decoded = sup.receive(t, msg.arbitration_id, msg.data)
            if decoded is not None:
                adapter = link.rx.get(msg.arbitration_id)
                if adapter is not None:
                    adapter.write(decoded, inputs)
                    link.fresh.add(msg.arbitration_id)
        sup.check(t)

    def _record_bus(self, t: float, sent: list, recorder: Recorder, cycles: CycleStats) -> None:
        """Record the frames just put on the bus (after fault injection: what the bus carried)."""
        for msg in sent:
            spec: MessageSpec | None = self.db.by_id.get(msg.arbitration_id)
            cycles.on_frame(t, msg.arbitration_id)
            decoded, ok = None, False
            if spec is not None:
                ok = len(msg.data) == spec.length and e2e.crc_ok(msg.data, spec.data_id)
                try:
                    decoded = self.db.decode(msg.arbitration_id, bytes(msg.data))
                except Exception:  # a payload the DBC cannot decode is still recorded raw
                    decoded = None
            recorder.frame(t, msg, spec, decoded, ok)
        sent.clear()

    # -- summary ---------------------------------------------------------------------------
    def _metadata(self, steps: int, scene_every: int) -> dict[str, dict[str, str]]:
        sc = self.scenario
        return {
            "run": {"scenario": sc.name, "scenario_file": sc.path.name, "controller": self.kind, "seed": str(self.seed),
                    "plant": sc.plant.model, "fmi_version": str(sc.plant.fmi_version), "task": sc.task,
                    "step_s": repr(sc.step), "steps": str(steps), "duration_s": repr(sc.duration),
                    "scene_every_steps": str(scene_every), "coupling": sc.can.coupling,
                    "can_interface": sc.can.interface, "commit": _git_commit()},
            "versions": _versions(),
            # keys the run replaced in the attached scenario file (command-line or test overrides)
            "overrides": {"json": json.dumps(self.overrides, sort_keys=True, default=str)},
        }

    def _summary(self, result: RunResult, wall: float, cycles: CycleStats, names: dict[int, str],
                 links: dict[str, _Link], error: str | None, modes: np.ndarray,
                 monitors: np.ndarray) -> dict[str, Any]:
        """``monitors``: the plant's monitored outputs per step (profile.monitor_outputs, e.g. s_track, d_track)."""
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
        for name, link in links.items():
            if link.supervisor is None:
                continue
            c = link.supervisor.counts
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
                                        ("steer", "v_des"))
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
            "error": error,
            "can": {"coupling": sc.can.coupling, "frames": int(sum(cycles.frames.values())),
                    "cycle_ms": cycles.cycle_ms(names), **counts, "per_receiver": per_node},
            "events": dict(sorted(kinds.items())),
            "fallback_steps": {"hold": int((modes == 1).sum()), "safe": int((modes == 2).sum())},
            "step_cost_us": {k: round(1e6 * v / steps_done, 3) for k, v in self.timing.items()},
            "files": {"mcap": "run.mcap", "can_log": "can.log", "plot": "plot.png"},
            **({"race": race_summary} if race_summary is not None else {}),
        }


def run_scenario(name_or_path: str | Path, *, controller: str | None = None, seed: int | None = None,
                 out_dir: Path | str = "runs/latest", progress: bool = False, overrides: dict | None = None,
                 controller_factory: Callable[[Scenario, str, int], Any] | None = None) -> RunResult:
    """Load a scenario (library name or path), optionally override top-level keys, and run it."""
    from scenarios import scenario_file

    if overrides:
        import tomllib

        path = scenario_file.resolve(name_or_path)
        text = path.read_text()
        data = _merge(tomllib.loads(text), overrides)
        scenario = scenario_file.parse(path, text, data, can_database.load())
    else:
        scenario = scenario_file.load(name_or_path, can_database.load())
    if controller is not None and controller not in scenario_file.CONTROLLERS:
        raise UsageError(f"--controller: unknown controller {controller!r} (known: {', '.join(scenario_file.CONTROLLERS)})")
    return Engine(scenario, controller=controller, seed=seed, out_dir=out_dir, progress=progress,
                  overrides=overrides, controller_factory=controller_factory).run()


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
