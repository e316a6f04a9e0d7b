"""One SSP package run by several co-simulation masters, for the cross-checks and the benchmark.

Why each master's coupling is written down here (docs/integration.md, "SSP"): a closed loop of a
sample-and-hold controller and a plant differs by master in *when* a value crosses a connection,
so trajectories can be compared to 1e-9 only with a loop of the same semantics:

- ``engine`` (ours, direct coupling) and the toolbox container with ``sequential``: at step k the
  controller reads the plant's outputs x(t_k), its action u_k drives the plant over [t_k, t_k+h]
  (same step, controller first);
- ``libcosim`` (fixed-step, every slave stepped, then the connections copied): the plant's step k
  gets the controller's output of step k-1 (one step late; at k = 0 the output the controller had
  after initialisation, its start value 0), the controller reads x(t_k); its clock counts integer
  nanoseconds, a communication point is ``ns / 1e9`` and the step ``t_{k+1} - t_k`` in double
  (cosim/time.hpp's to_double_time_point and to_double_duration), which differ from ``k * h`` and
  ``h`` in the last bits (the controller interpolates in t, so this shows after a few steps);
- ``fmpy.ssp`` (``simulate_ssp``): as libcosim, but every connector starts at 0.0, so the
  controller's first step reads x = 0 (not the initial state), and time is accumulated (``t +=
  h``), which takes one step more than the stop time over 12 s of 10 ms steps; it applies no
  ParameterBinding (the bound values go in as its ``parameter_set``, String ones left at the
  FMU's start value, which the export made equal) and cannot set a String parameter.

:func:`reference` is a plain fmpy loop of either coupling (``sequential`` or ``parallel``, the
connectors starting at the initial values or at zero) on either clock (``grid``, ``nanoseconds``,
``accumulated``): the like to compare each master with. The toolbox container with ``parallel``
scheduling is the parallel loop on the grid clock.
Every runner returns the plant's states after each step (row k = x(t_{k+1})) and its wall time.
"""
from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.ssp.archive import Rig, open_rig

MASTERS = ("engine", "fmpy.ssp", "libcosim", "container")


@dataclass(frozen=True)
class Trajectory:
    master: str
    states: np.ndarray  # (steps, n): the plant's states after each step
    wall_s: float
    x0: np.ndarray  # the states at t = 0: read from the master where it shows them (engine, container,
    # reference loops), else the bound values (libcosim, fmpy.ssp report only after a step)
    h: float = 0.01  # the step (s)

    @property
    def real_time_factor(self) -> float:
        """Simulated over wall time."""
        sim = float(self.states.shape[0]) * self.h
        return float("inf") if self.wall_s <= 0 else sim / self.wall_s


def _plant_states(rig: Rig) -> list[str]:
    ctrl = rig.system.component("controller")
    assert ctrl is not None
    return [c.name for c in ctrl.connectors if c.kind == "input"]


def run_engine(path: Path, steps: int) -> Trajectory:
    """Our engine on the package (``toast run RIG.ssp``: direct coupling, no plot)."""
    from scenarios.engine import run_scenario
    from scenarios.ssp.rig_run import prepare

    h = _step(path)
    prep = prepare(path, overrides={"duration": (steps + 1) * h})
    out = Path(tempfile.mkdtemp(prefix="toast_ssp_run_"))
    try:
        t0 = time.perf_counter()
        res = run_scenario(prep.scenario, out_dir=out, progress=False, plot=False, **prep.run_kwargs())
        wall = time.perf_counter() - t0
    finally:
        prep.close()
        shutil.rmtree(out, ignore_errors=True)
    n = len(_states_of(path))
    return Trajectory("engine", np.asarray(res.states)[1:steps + 1, :n], wall, np.asarray(res.states)[0, :n], h)


def _step(path: Path) -> float:
    with open_rig(path) as rig:
        return float(rig.system.step_size or 0.01)


def _states_of(path: Path) -> list[str]:
    with open_rig(path) as rig:
        return _plant_states(rig)


def run_libcosim(path: Path, steps: int) -> Trajectory:
    """libcosimpy's ``CosimExecution.from_ssp_file`` (it applies the bindings itself)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    states = _states_of(path)
    h = _step(path)
    log_output_level(CosimLogLevel.ERROR)
    t0 = time.perf_counter()
    ex = CosimExecution.from_ssp_file(str(path))
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx["plant"])}
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    refs = [vr[s] for s in states]
    rows = []
    for k in range(steps):
        if not ex.step():
            raise RuntimeError(f"libcosim: step {k} failed")
        rows.append(obs.last_real_values(idx["plant"], refs))
    wall = time.perf_counter() - t0
    with open_rig(path) as rig:
        x0 = np.array([float(rig.parameters["plant"].get(f"{s}0", 0.0)) for s in states])
    return Trajectory("libcosim", np.array(rows), wall, x0, h)


def fmpy_parameter_set(rig: Rig) -> Any:
    """The bound values as fmpy.ssp's ``parameter_set`` (``<component>.<name>``; no String values:
    fmpy.ssp cannot set them, the export makes the FMU's start values equal to them)."""
    from fmpy.ssp.ssd import Parameter, ParameterSet

    params = []
    for comp, values in rig.parameters.items():
        for name, value in values.items():
            if isinstance(value, str):
                continue
            kind = "Boolean" if isinstance(value, bool) else "Integer" if isinstance(value, int) else "Real"
            params.append(Parameter(name=f"{comp}.{name}", type=kind, value=value))
    return ParameterSet(parameters=params)


def run_fmpy_ssp(path: Path, steps: int) -> Trajectory:
    """``fmpy.ssp.simulate_ssp`` with the bound values passed as its parameter set."""
    from fmpy.ssp.simulation import simulate_ssp

    with open_rig(path) as rig:
        pset, states = fmpy_parameter_set(rig), _plant_states(rig)
        h = float(rig.system.step_size or 0.01)
        x0 = np.array([float(rig.parameters["plant"].get(f"{s}0", 0.0)) for s in states])
    t0 = time.perf_counter()
    res = simulate_ssp(str(path), stop_time=steps * h - h / 2, step_size=h, parameter_set=pset)
    wall = time.perf_counter() - t0
    rows = np.stack([res[f"plant.{s}"] for s in states], axis=1)
    return Trajectory("fmpy.ssp", rows[:steps], wall, x0, h)


def _simulate_container(fmu: str, stop_time: float, h: float, states: list[str]) -> tuple[np.ndarray, float]:
    """In a child process (run_container): the rows of ``states`` and the wall time of the run."""
    import fmpy

    t0 = time.perf_counter()
    res = fmpy.simulate_fmu(fmu, stop_time=stop_time, step_size=h, output_interval=h, output=states)
    wall = time.perf_counter() - t0
    return np.stack([res[s] for s in states], axis=1), wall


def run_container(path: Path, steps: int, sequential: bool = True) -> Trajectory:
    """The toolbox's container FMU (scenarios/ssp/container.py) under plain ``fmpy.simulate_fmu``.

    The container runs in a fresh child process: it is foreign C that loads our two FMUs again
    through its own loader and logs through the instantiating process's FMI 2 callbacks, and in a
    long-lived process that had loaded other FMUs before (a test worker) its instantiate crashed
    the whole process once; a child's crash is an error here instead."""
    import concurrent.futures
    import multiprocessing

    from scenarios.ssp.container import build_container

    with open_rig(path) as rig, tempfile.TemporaryDirectory(prefix="toast_cont_") as tmp:
        states, h = _plant_states(rig), float(rig.system.step_size or 0.01)
        fmu = build_container(rig, Path(tmp) / "rig.fmu", sequential=sequential)
        with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            rows, wall = pool.submit(_simulate_container, str(fmu), steps * h, h, list(states)).result()
    return Trajectory("container" + ("" if sequential else " (parallel)"), rows[1:steps + 1], wall, rows[0], h)


CLOCKS = ("grid", "nanoseconds", "accumulated")


def _time(clock: str, k: int, h: float, t_prev: float) -> float:
    """Step k's communication point as a master computes it: ``k * h`` (ours, the container),
    integer nanoseconds over 1e9 (libcosim), or ``t += h`` (fmpy.ssp)."""
    if clock == "grid":
        return k * h
    if clock == "nanoseconds":  # std::chrono: integer ns, duration_cast to double seconds divides by 1e9
        return (k * int(h * 1e9)) / 1e9
    return t_prev + h if k else 0.0


def reference(path: Path, steps: int, *, sequential: bool, zero_start: bool = False,
              clock: str = "grid") -> Trajectory:
    """A plain fmpy loop over the package's two FMUs with the given coupling and clock (module
    docstring)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    with open_rig(path) as rig:
        states, h = _plant_states(rig), float(rig.system.step_size or 0.01)
        slaves, dirs, vars_ = {}, [], {}
        try:
            for comp in ("plant", "controller"):
                md = read_model_description(str(rig.fmus[comp]), validate=False)
                d = extract(str(rig.fmus[comp]))
                dirs.append(d)
                f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                              instanceName=comp)
                f.instantiate()
                f.setupExperiment(startTime=0.0)
                v = vars_[comp] = {x.name: x for x in md.modelVariables}
                for name, value in rig.parameters.get(comp, {}).items():
                    vr = [v[name].valueReference]
                    if isinstance(value, str):
                        f.setString(vr, [value])
                    elif isinstance(value, bool):
                        f.setBoolean(vr, [value])
                    elif v[name].type in ("Integer", "Enumeration"):
                        f.setInteger(vr, [int(value)])
                    else:
                        f.setReal(vr, [float(value)])
                f.enterInitializationMode()
                f.exitInitializationMode()
                slaves[comp] = f
            p, c = slaves["plant"], slaves["controller"]
            links = [(x.start_element, x.start_connector, x.end_element, x.end_connector)
                     for x in rig.system.connections]
            vr = {(comp, n): vars_[comp][n].valueReference for comp in vars_ for n in vars_[comp]}
            value = {(a, b): (0.0 if zero_start else slaves[a].getReal([vr[a, b]])[0]) for a, b, _, _ in links}
            x0 = np.array(p.getReal([vr["plant", s] for s in states]))
            rows = []
            t0 = time.perf_counter()
            t = 0.0
            for k in range(steps):
                t = _time(clock, k, h, t)
                # libcosim passes the step as to_double(t + h) - to_double(t) (cosim/time.hpp)
                dt = _time(clock, k + 1, h, t) - t if clock == "nanoseconds" else h
                if sequential:  # controller first, on the plant's outputs now; then the plant on its action
                    for comp in ("controller", "plant"):
                        for a, b, e, d in links:
                            if e == comp:
                                slaves[e].setReal([vr[e, d]], [slaves[a].getReal([vr[a, b]])[0]])
                        slaves[comp].doStep(t, dt)
                else:  # every input from the values copied after the last step, then all step
                    for a, b, e, d in links:
                        slaves[e].setReal([vr[e, d]], [value[a, b]])
                    c.doStep(t, dt)
                    p.doStep(t, dt)
                    value = {(a, b): slaves[a].getReal([vr[a, b]])[0] for a, b, _, _ in links}
                rows.append(p.getReal([vr["plant", s] for s in states]))
            wall = time.perf_counter() - t0
        finally:
            for f in slaves.values():
                f.terminate()
                f.freeInstance()
            for d in dirs:
                shutil.rmtree(d, ignore_errors=True)
    name = "reference " + ("sequential" if sequential else "parallel" + (", zero start" if zero_start else "")) + \
        f", {clock} clock"
    return Trajectory(name, np.array(rows), wall, x0, h)


def run(master: str, path: Path, steps: int) -> Trajectory:
    return {"engine": run_engine, "fmpy.ssp": run_fmpy_ssp, "libcosim": run_libcosim,
            "container": run_container}[master](Path(path), steps)
