"""The two sides of the bus and what each does in one step: the one step logic of the lock-step
engine (simulated time, scenarios/engine.py) and of the real-time nodes (wall clock,
scenarios/node.py).

A side owns its end of the CAN wiring (:class:`Link`: the frames it sends and receives), its
supervisor and its fallback. The fault injector is a manipulator on its transmit path (the engine
gives one; a node has none), the recorder an observer of the frames (:class:`scenarios.recording.recorder.BusTap`).
What differs between engine and node is only where the frames come from (a drained in-process bus or
a kernel bus read until a deadline) and which clock supervision runs on (``clock``: the step's
simulated time, or the node's elapsed wall time).

One step, in bus order:
  plant       :func:`set_wind` sets the wind input; ``send(t)`` encodes its outputs as sensor frames;
  controller  ``decide(t, frames)`` supervises them, and the fallback picks normal (the controller
              steps), hold (the last command stays) or safe (the safe action); ``send(t)`` sends
              the command frame;
  plant       ``apply(t, frames)`` supervises the command and writes it (or holds, or the safe
              action) into the plant's inputs; the master then steps the plant.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Iterable

import numpy as np

from scenarios.can.adapter import RxAdapter, TxAdapter
from scenarios.can.database import MODE_NORMAL, MODE_SAFE, CanDatabase
from scenarios.can.fallback import Fallback
from scenarios.can.faults import FaultInjector
from scenarios.can.supervision import SupervisionConfig, Supervisor
from scenarios.events import Event

if TYPE_CHECKING:
    import can

    from plant_models.registry import PlantSpec
    from plant_models.wind import WindProfile
    from scenarios.can.bus import BusNode
    from scenarios.scenario_file import Scenario
    from scenarios.units import Unit

#: The DBC's node names of the two units (a message's sender decides its direction).
UNIT_NODES = {"plant": "PLANT", "controller": "CONTROLLER"}
EventSink = Callable[[Event], None]


@dataclass(frozen=True)
class RunSeeds:
    """The run seed's three independent streams (numpy SeedSequence spawn), drawn the same way by
    the engine and by each node, so a node replays the engine's wind and controller noise."""

    wind: int
    faults: np.random.SeedSequence
    controller: int

    @classmethod
    def of(cls, seed: int) -> "RunSeeds":
        wind, faults, controller = np.random.SeedSequence(seed).spawn(3)
        return cls(int(wind.generate_state(1)[0]), faults, int(controller.generate_state(1)[0]))


def plant_io(plant: "PlantSpec") -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The plant unit's (inputs, outputs): the actions then the wind input (if the plant has one);
    the states then the monitored outputs."""
    wind = (plant.wind_input,) if plant.wind_input else ()
    return plant.actions + wind, plant.states + plant.monitor_outputs


def controller_io(plant: "PlantSpec") -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The controller unit's (inputs, outputs): the plant's states and actions."""
    return plant.states, plant.actions


def safe_action(sc: "Scenario") -> np.ndarray:
    """``supervision.safe_action``, zeros when the scenario leaves it open."""
    safe = sc.supervision.safe_action
    return np.array(safe if safe is not None else [0.0] * len(sc.plant_spec.actions))


def hold_time(sc: "Scenario", link: "Link") -> float:
    """``supervision.hold_s``; open: the timeout (timeout_cycles x the slowest input's cycle)."""
    if sc.supervision.hold_s is not None:
        return sc.supervision.hold_s
    return sc.supervision.timeout_cycles * max((a.spec.cycle_s for a in link.rx.values()), default=sc.step)


@dataclass
class Link:
    """One unit's end of the CAN wiring: the adapters of what it sends and of what it receives."""

    unit_name: str
    tx: list[TxAdapter]
    rx: dict[int, RxAdapter]

    @property
    def rx_specs(self) -> list:
        return [a.spec for a in self.rx.values()]


def wire(sc: "Scenario", db: CanDatabase) -> dict[str, Link]:
    """Both units' links from the scenario's ``[can.signals]`` (validated by the parser): a signal
    whose message the unit's DBC node sends maps one of its outputs, otherwise one of its inputs."""
    io = {"plant": plant_io(sc.plant_spec), "controller": controller_io(sc.plant_spec)}
    tx: dict[str, dict[str, list[tuple[str, int]]]] = {"plant": {}, "controller": {}}
    rx: dict[str, dict[str, list[tuple[str, int]]]] = {"plant": {}, "controller": {}}
    for var, target in sc.can.signals.items():
        unit_name, _, variable = var.partition(".")
        msg_name, _, signal = target.partition(".")
        inputs, outputs = io[unit_name]
        if db.message(msg_name).sender == UNIT_NODES[unit_name]:
            tx[unit_name].setdefault(msg_name, []).append((signal, outputs.index(variable)))
        else:
            rx[unit_name].setdefault(msg_name, []).append((signal, inputs.index(variable)))
    return {name: Link(name, [TxAdapter(db.message(m), src, db=db) for m, src in sorted(tx[name].items())],
                       {db.message(m).frame_id: RxAdapter(db.message(m), dst) for m, dst in sorted(rx[name].items())})
            for name in ("plant", "controller")}


class Side:
    """One unit's CAN behaviour: transmit (through the fault injector, if any), receive and
    supervise, and the fallback's mode. ``clock(t)`` is the time supervision, the fallback and the
    frame stamps run on (the engine: ``t`` itself; a node: its elapsed wall time)."""

    def __init__(self, sc: "Scenario", link: Link, node: "BusNode", db: CanDatabase, emit: EventSink, *,
                 faults: FaultInjector | None = None, clock: Callable[[float], float] | None = None,
                 on_received: Callable[[float, "can.Message"], None] | None = None):
        self.name = link.unit_name
        if faults is not None and not faults.faults:  # none of the scenario's faults is on this node's path
            faults = None
        self.link, self.node, self.faults, self.emit = link, node, faults, emit
        self.clock = clock or (lambda t: t)
        self._simulated = clock is None  # the step's own t (no clock call per frame)
        self.on_received = on_received
        self.safe = safe_action(sc)
        self.supervisor = Supervisor(self.name, link.rx_specs,
                                     SupervisionConfig(sc.supervision.timeout_cycles, sc.supervision.max_delta_counter,
                                                       recovery_frames=sc.supervision.recovery_frames),
                                     emit, db=db)
        self.fallback = Fallback(self.name, hold_time(sc, link), self.safe, emit)
        self.fresh: set[int] = set()

    def transmit(self, t: float, outputs: "np.ndarray | list[float]", mode: int) -> list["can.Message"]:
        """Encode and send this step's frames (the injector may drop, delay, corrupt, override or
        silence them, or release delayed ones); returns what went on the bus."""
        faults, node, sent = self.faults, self.node, []
        stamp = t if self._simulated else self.clock(t)
        if faults is not None:
            faults.begin_step(t)
            for frame_id, payload in faults.release(t):
                sent.append(node.send(frame_id, payload, stamp))
        for adapter in self.link.tx:
            if faults is None:
                payload, clamped = adapter.frame(outputs, mode)
                if clamped:
                    self.emit(Event(stamp, "tx_clamped", self.name, adapter.spec.name, ", ".join(clamped)))
                sent.append(node.send(adapter.spec.frame_id, payload, stamp))
                continue
            name = adapter.spec.name
            values, clamped = adapter.signals(outputs)
            if clamped:
                self.emit(Event(stamp, "tx_clamped", self.name, name, ", ".join(clamped)))
            overrides = faults.overrides(name)
            if overrides:
                values.update(overrides)
            payload = adapter.encode(values, mode, faults.freeze_counter(name))
            for frame_id, data in faults.transmit(t, name, adapter.spec.frame_id, payload):
                sent.append(node.send(frame_id, data, stamp))
        return sent

    def receive(self, t: float, frames: Iterable["can.Message"], inputs: "np.ndarray | memoryview | list[float]") -> int:
        """Supervise the frames, write the valid ones' signals into ``inputs``; the fallback's mode
        for this step (normal only when every expected message came fresh)."""
        fresh = self.fresh
        fresh.clear()
        sup, rx, clock, on_received = self.supervisor, self.link.rx, self.clock, self.on_received
        simulated = self._simulated
        for msg in frames:
            t_rx = t if simulated else clock(t)
            frame_id = msg.arbitration_id
            decoded = sup.receive(t_rx, frame_id, msg.data)
            if on_received is not None:
                on_received(t_rx, msg)
            if decoded is not None:
                adapter = rx.get(frame_id)
                if adapter is not None:
                    adapter.write(decoded, inputs)
                    fresh.add(frame_id)
        now = t if simulated else clock(t)
        sup.check(now)
        return self.fallback.update(now, len(fresh) == len(rx))


def set_wind(plant: "Unit", spec: "PlantSpec", wind: "WindProfile", t: float) -> float:
    """Set the plant's wind input (after its actions) for the step [t, t + h); returns the wind speed
    (0 for a plant without a wind input)."""
    if spec.wind_input is None:
        return 0.0
    w = wind.speed(t)
    plant.u_view[len(spec.actions)] = w  # plant.u[...] = w
    return w


class PlantSide(Side):
    """The plant's end: sensor frames out, the command frame into its actuator inputs."""

    def __init__(self, sc: "Scenario", link: Link, node: "BusNode", db: CanDatabase, emit: EventSink,
                 unit: "Unit", **kw):
        super().__init__(sc, link, node, db, emit, **kw)
        self.unit = unit
        self._listed = hasattr(unit, "y_values")  # FmuUnit: y as a list, kept where y changes
        self.n_act = len(sc.plant_spec.actions)

    def send(self, t: float) -> list["can.Message"]:
        unit = self.unit  # an FmuUnit has its outputs as a list already (y_values)
        return self.transmit(t, unit.y_values if self._listed else unit.y, MODE_NORMAL)

    def apply(self, t: float, frames: Iterable["can.Message"]) -> int:
        unit = self.unit
        view = unit.u_view  # u's memory (element writes without numpy's indexing)
        received = view.tolist()  # the step's received inputs, before the fallback decides (a list: no numpy per value)
        mode = self.receive(t, frames, received)
        if mode == MODE_NORMAL:
            for i in range(self.n_act):
                view[i] = received[i]
        elif mode == MODE_SAFE:
            unit.u[: self.n_act] = self.safe
        return mode  # hold: the inputs keep the last command


class ControllerSide(Side):
    """The controller's end: sensor frames in, the controller stepped in normal mode, the command
    frame out (the last command in hold mode, the safe action in safe mode)."""

    def __init__(self, sc: "Scenario", link: Link, node: "BusNode", db: CanDatabase, emit: EventSink,
                 unit: "Unit", **kw):
        super().__init__(sc, link, node, db, emit, **kw)
        self.unit, self.h = unit, sc.step
        # the command sent (the last one in hold mode) as floats: the frame's and the recording's
        # values, without an array copy per step
        self.command_values: list[float] = [0.0] * len(sc.plant_spec.actions)
        self.mode = MODE_NORMAL
        self.unit_s = 0.0  # wall time spent in the controller's own steps

    @property
    def command(self) -> np.ndarray:
        """The command sent, as an array (a new one per read)."""
        return np.array(self.command_values, dtype=float)

    def decide(self, t: float, frames: Iterable["can.Message"]) -> int:
        self.mode = mode = self.receive(t, frames, self.unit.u_view)  # into unit.u, through its memoryview
        if mode == MODE_NORMAL:
            t0 = time.perf_counter()
            self.unit.do_step(t, self.h)
            self.unit_s += time.perf_counter() - t0
            self.command_values = self.unit.y_view.tolist()  # unit.y's floats
        elif mode == MODE_SAFE:
            self.command_values = self.safe.tolist()
        return mode

    def send(self, t: float) -> list["can.Message"]:
        return self.transmit(t, self.command_values, self.mode)


@dataclass
class Sides:
    """Both ends of one run's bus, and the bus nodes to close."""

    plant: PlantSide
    controller: ControllerSide
    nodes: list = field(default_factory=list)
