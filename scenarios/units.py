"""Co-simulation units behind one interface: plant FMUs (fmpy) and Python controller units.

A unit has named inputs and outputs held in two float vectors (`u`, `y`), `setup(t0, t_stop)`,
`do_step(t, h)` and `terminate()`. The master (engine.py) moves values between them.
Timing convention: an FMU's `do_step(t, h)` integrates over [t, t+h] with inputs held, and its
outputs afterwards are at t+h; a Python controller unit is sampled with direct feedthrough, so its
`do_step(t, h)` reads inputs measured at t and sets the output held over [t, t+h).
"""
from __future__ import annotations

import inspect
import math
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from toast_controller.angles import wrap_angle

if TYPE_CHECKING:
    from scenarios.race import Race
    from scenarios.scenario_file import Scenario


class UnitError(RuntimeError):
    """A unit failed: names the unit, the call or variable, and the simulated time."""

    def __init__(self, unit: str, what: str, t: float | None, cause: str, parameter: str | None = None):
        self.unit, self.what, self.t, self.cause = unit, what, t, cause
        self.parameter = parameter  # the FMU parameter that was refused, where that is the problem
        at = f" at t = {t:.3f} s" if t is not None else ""
        super().__init__(f"{unit}: {what}{at}: {cause}")


class Unit(Protocol):
    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    u: np.ndarray
    y: np.ndarray
    # memoryviews of u and y (the same float64 memory): the per-step element writes and tolist()
    # through the buffer protocol cost a third to a half of numpy's indexing
    u_view: memoryview
    y_view: memoryview

    def setup(self, t0: float, t_stop: float) -> None: ...
    def do_step(self, t: float, h: float) -> None: ...
    def internals(self) -> dict[str, Any]: ...
    def terminate(self) -> None: ...


# ---------------------------------------------------------------------------------------------
class FmuUnit:
    """A co-simulation FMU (FMI 3 by default, FMI 2 as an option) stepped through fmpy.

    `inputs`/`outputs` are the FMU variables the engine exchanges; parameters and start values
    are set before initialisation. Values go through pre-built ctypes arrays (fmpy's own wrappers
    build them on every call, which costs more than the model step).
    """

    def __init__(self, name: str, fmu_path: Path, inputs: tuple[str, ...], outputs: tuple[str, ...],
                 parameters: dict[str, float] | None = None, fmi_version: int = 3):
        from fmpy import extract, read_model_description

        self.name = name
        self.path = Path(fmu_path)
        self.md = read_model_description(str(self.path))
        if self.md.coSimulation is None:
            raise UnitError(name, f"FMU {self.path.name}", None, "no co-simulation interface")
        self.fmi_version = fmi_version
        self.variables = {v.name: v for v in self.md.modelVariables}
        for role, names in (("input", inputs), ("output", outputs)):
            for n in names:
                v = self.variables.get(n)
                if v is None:
                    raise UnitError(name, f"variable {n!r}", None, f"not in {self.path.name} "
                                    f"(variables: {', '.join(sorted(self.variables))})")
                if v.causality != role:
                    raise UnitError(name, f"variable {n!r}", None, f"is {v.causality}, expected {role}")
        self.parameters: dict[str, Any] = {}
        self._check_parameters(parameters or {})
        self.parameters = dict(parameters or {})
        self.inputs, self.outputs = tuple(inputs), tuple(outputs)
        # what a failing get/set call reports, built once rather than every step
        self._set_what = "set inputs " + ", ".join(self.inputs)
        self._get_what = "get outputs " + ", ".join(self.outputs)
        self.u = np.zeros(len(inputs))
        self.y = np.zeros(len(outputs))
        self.u_view, self.y_view = memoryview(self.u), memoryview(self.y)  # Unit: u and y never replaced, only written
        self.y_values: list[float] = self.y.tolist()  # y as a list, made where y changes (the engine's row, the sensor frames)
        for i, n in enumerate(inputs):
            start = self.variables[n].start
            self.u[i] = float(start) if start is not None else 0.0
        self._unzip = extract(str(self.path))
        self._fmu: Any = None
        self._initialized = False  # fmi*Terminate is only allowed once initialisation has finished
        self._shared = False  # u and y are the FMI value buffers (_direct_calls)
        self._direct: tuple | None = None  # the step's FMI functions, called directly (_direct_calls)
        self._last_error: str | None = None  # the FMU's last logged error (FMI 3 logger)
        self._t = 0.0

    def _log_message(self, env, status, category, message) -> None:
        from fmpy.fmi3 import printLogMessage

        if status >= 3:  # fmi3Error, fmi3Fatal: the reason a failing call gives
            self._last_error = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
        printLogMessage(env, status, category, message)

    def _reason(self, exc: Exception) -> str:
        """fmpy's exception text, with the FMU's own logged reason where it gave one (FMI 3)."""
        reason, self._last_error = self._last_error, None
        return f"{type(exc).__name__}: {exc}" + (f" The FMU logged: {reason}" if reason else "")

    def _parameter_refs(self, n: str) -> tuple[list[int], str, int | None] | None:
        """Value references, type and size of parameter ``n``: one variable (an FMI 3 array has one
        reference and its dimensions), or the scalars ``n[1]``, ``n[2]``, ... FMI 2 flattens an
        array into; None when the FMU has no such parameter."""
        v = self.variables.get(n)
        if v is not None:
            if v.causality not in ("parameter", "input"):
                return None
            size = math.prod(int(d.start) for d in v.dimensions if d.start is not None) if v.dimensions else None
            return [v.valueReference], v.type, size
        elems = sorted((int(k[len(n) + 1:-1]), var) for k, var in self.variables.items()
                       if k.startswith(n + "[") and k.endswith("]") and k[len(n) + 1:-1].isdigit())
        if not elems:
            return None
        return [var.valueReference for _, var in elems], elems[0][1].type, len(elems)

    def _check_parameters(self, parameters: dict[str, Any]) -> None:
        """Names, finiteness and array sizes, before anything is instantiated."""
        for n, value in parameters.items():
            found = self._parameter_refs(n)
            if found is None:
                known = sorted(k for k, var in self.variables.items() if var.causality == "parameter")
                raise UnitError(self.name, f"parameter {n!r}", None, f"not a parameter of {self.path.name} (parameters: {', '.join(known)})", parameter=n)
            values = list(value) if isinstance(value, (list, tuple, np.ndarray)) else [value]
            if not all(isinstance(x, (bool, int, float, np.floating, np.integer)) and math.isfinite(x) for x in values):
                raise UnitError(self.name, f"parameter {n!r}", None, f"must be finite, got {value}", parameter=n)
            size = found[2]
            if size is not None and len(values) != size:
                raise UnitError(self.name, f"parameter {n!r}", None, f"needs {size} values, got {len(values)}", parameter=n)

    def _set_parameters(self, t: float, parameters: dict[str, Any]) -> None:
        fmu = self._fmu
        for n, value in parameters.items():
            refs, kind, _ = self._parameter_refs(n)  # type: ignore[misc]  # checked at construction
            values = list(value) if isinstance(value, (list, tuple, np.ndarray)) else [value]
            if kind == "Boolean":
                setter, values = fmu.setBoolean, [bool(x) for x in values]
            elif kind in ("Int32", "Integer"):
                setter, values = (fmu.setInt32 if self.fmi_version == 3 else fmu.setInteger), [int(x) for x in values]
            else:
                setter, values = (fmu.setFloat64 if self.fmi_version == 3 else fmu.setReal), [float(x) for x in values]
            shown = value if len(values) == 1 else f"[{len(values)} values]"
            self._call(f"set parameter {n} = {shown}", t, setter, refs, values)

    def reset(self, t: float, parameters: dict[str, Any] | None = None) -> None:
        """fmi*Reset, then initialise again at ``t`` with the unit's parameters updated by ``parameters``
        (for example a new start pose): a plant put back on the start line, also after an FMU error."""
        if self._fmu is None:
            raise UnitError(self.name, "reset", t, "the FMU is not instantiated")
        if parameters:
            self._check_parameters(parameters)
            self.parameters.update(parameters)
        self._initialized = False
        self._call("reset", t, self._fmu.reset)
        self._initialise(t, None)
        self._read(t)

    def _initialise(self, t0: float, t_stop: float | None) -> None:
        """Parameters, then the initialisation mode, from an instantiated (or reset) FMU."""
        fmu = self._fmu
        if self.fmi_version == 2:
            self._call("setupExperiment", t0, fmu.setupExperiment, None, t0, t_stop)
        self._set_parameters(t0, self.parameters)
        if self.fmi_version == 3:
            self._call("enterInitializationMode", t0, fmu.enterInitializationMode, None, t0, t_stop)
        else:
            self._call("enterInitializationMode", t0, fmu.enterInitializationMode)
        self._call("exitInitializationMode", t0, fmu.exitInitializationMode)
        self._initialized = True

    def _call(self, what: str, t: float | None, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:  # fmpy raises FMICallException with the FMI status
            raise UnitError(self.name, what, t, self._reason(exc)) from exc

    def setup(self, t0: float, t_stop: float) -> None:
        from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference
        from fmpy.fmi3 import FMU3Slave, fmi3Float64, fmi3ValueReference

        md = self.md
        kw = dict(guid=md.guid, unzipDirectory=self._unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=self.name)
        fmu = self._fmu = FMU3Slave(**kw) if self.fmi_version == 3 else FMU2Slave(**kw)
        if self.fmi_version == 3:  # our logger keeps the FMU's last error for UnitError, and prints as fmpy does
            self._call("instantiate", t0, lambda: fmu.instantiate(logMessage=self._log_message))
        else:
            self._call("instantiate", t0, fmu.instantiate)
        self._initialise(t0, t_stop)
        VR, F64 = (fmi3ValueReference, fmi3Float64) if self.fmi_version == 3 else (fmi2ValueReference, fmi2Real)
        self._in_vr = (VR * len(self.inputs))(*[self.variables[n].valueReference for n in self.inputs])
        self._out_vr = (VR * len(self.outputs))(*[self.variables[n].valueReference for n in self.outputs])
        self._in_buf = (F64 * len(self.inputs))()
        self._out_buf = (F64 * len(self.outputs))()
        if self.fmi_version == 3:
            self._get_raw = lambda: fmu.fmi3GetFloat64(fmu.component, self._out_vr, len(self.outputs), self._out_buf, len(self.outputs))
            self._set_raw = lambda: fmu.fmi3SetFloat64(fmu.component, self._in_vr, len(self.inputs), self._in_buf, len(self.inputs))
            self._step_raw = lambda t, h: fmu.doStep(t, h)[1]
        else:
            self._get_raw = lambda: fmu.fmi2GetReal(fmu.component, self._out_vr, len(self.outputs), self._out_buf)
            self._set_raw = lambda: fmu.fmi2SetReal(fmu.component, self._in_vr, len(self.inputs), self._in_buf)
            self._step_raw = lambda t, h: fmu.doStep(t, h) and False
        if getattr(fmu, "fmiCallLogger", None) is None and hasattr(fmu, "_functions"):
            self._direct_calls(fmu)
        self._read(t0)

    def _direct_calls(self, fmu: Any) -> None:
        """The step's three FMI calls straight into the ctypes functions fmpy loaded (its Python
        wrappers, which build arguments and look the function up by name, cost more than the
        model step): same calls and arguments, same status check (above fmi*Warning is an error),
        and a failure reported as fmpy's FMICallException, as fmpy's ``_call`` raises it. Only
        without an FMI call logger."""
        from ctypes import byref

        funcs, comp = fmu._functions, fmu.component
        n_in, n_out, in_vr, out_vr = len(self.inputs), len(self.outputs), self._in_vr, self._out_vr
        # the value buffers are u and y themselves (numpy's copy from a ctypes array parses its
        # buffer format on every step); u and y are float64 vectors that are only written in place
        self._in_buf = in_buf = np.ctypeslib.as_ctypes(self.u)
        self._out_buf = out_buf = np.ctypeslib.as_ctypes(self.y)
        self._shared = True
        if self.fmi_version == 3:
            from fmpy.fmi3 import fmi3Boolean, fmi3Float64

            names = ("fmi3SetFloat64", "fmi3DoStep", "fmi3GetFloat64")
            flags = [fmi3Boolean(), fmi3Boolean(), fmi3Boolean()]  # event handling needed, terminate, early return
            self._terminate = flags[1]
            self._step_tail = (fmi3Boolean(True), *[byref(f) for f in flags], byref(fmi3Float64()))
            self._set_args = (comp, in_vr, n_in, in_buf, n_in)
            self._get_args = (comp, out_vr, n_out, out_buf, n_out)
        else:
            from fmpy.fmi2 import fmi2True

            names = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")
            self._terminate = None
            self._step_tail = (fmi2True,)
            self._set_args = (comp, in_vr, n_in, in_buf)
            self._get_args = (comp, out_vr, n_out, out_buf)
        set_f, step_f, get_f = (self._bare(fmu, funcs[n], n) for n in names)
        if set_f is not None and step_f is not None and get_f is not None:
            # the constant arguments converted once, as ctypes converts them on every call
            self._set_args = _converted(funcs[names[0]].argtypes, self._set_args)
            self._get_args = _converted(funcs[names[2]].argtypes, self._get_args)
            step_types = funcs[names[1]].argtypes
            self._step_tail = _converted(step_types[3:], self._step_tail)
            self._step_time = (step_types[1](), step_types[2]())  # t and h, set per call
            comp = step_types[0].from_param(comp)
            self._step_args = (comp, *self._step_time, *self._step_tail)  # t and h in place: one tuple for every call
        else:  # fmpy's functions themselves (they convert the arguments)
            set_f, step_f, get_f = (funcs[n] for n in names)
            self._step_time = None
        self._direct = (names, set_f, step_f, get_f, comp)
        self._get_raw = lambda: self._checked(names[2], get_f(*self._get_args))

    @staticmethod
    def _bare(fmu: Any, declared: Any, name: str) -> Any:
        """The FMI function ``name`` without argument types (ctypes then converts nothing: the
        caller passes arguments converted as ``declared.argtypes`` would), with fmpy's result type;
        None where that is not the same C function or fmpy checks results itself (errcheck)."""
        import ctypes

        dll = getattr(fmu, "dll", None)
        if dll is None or getattr(declared, "errcheck", None) is not None or declared.argtypes is None:
            return None
        try:
            bare = dll[name]
        except (AttributeError, TypeError):
            return None
        if ctypes.cast(bare, ctypes.c_void_p).value != ctypes.cast(declared, ctypes.c_void_p).value:
            return None
        bare.restype = declared.restype
        return bare

    @staticmethod
    def _checked(name: str, status: int) -> int:
        if status > 1:  # above fmi*Warning, as fmpy's _call checks
            from fmpy.fmi1 import FMICallException

            raise FMICallException(function=name, status=status)
        return status

    def _do_step_direct(self, t: float, h: float, values: list[float]) -> None:
        """:meth:`do_step` after the input check, through the direct calls (_direct_calls)."""
        names, set_f, step_f, get_f, comp = self._direct
        status = set_f(*self._set_args)
        if status > 1:
            self._call(self._set_what, t, self._checked, names[0], status)
        terminate = self._terminate
        if terminate is not None:
            terminate.value = False  # an output argument: the FMU sets it
        times = self._step_time
        if times is None:
            status = step_f(comp, t, h, *self._step_tail)
        else:
            times[0].value, times[1].value = t, h
            status = step_f(*self._step_args)
        if status > 1:
            self._initialized = False  # after an error only fmi*Reset or fmi*FreeInstance are allowed
            try:
                self._checked(names[1], status)
            except Exception as exc:
                inputs = ", ".join(f"{n} = {v:.6g}" for n, v in zip(self.inputs, values))
                raise UnitError(self.name, f"doStep(t, h = {h:g}) with inputs {inputs}", t, self._reason(exc)) from exc
        if terminate is not None and terminate.value:
            raise UnitError(self.name, "doStep", t, "the FMU asked to terminate the simulation")
        status = get_f(*self._get_args)
        if status > 1:
            self._call(self._get_what, t + h, self._checked, names[2], status)

    def _read(self, t: float) -> None:
        self._call(self._get_what, t, self._get_raw)
        if not self._shared:
            self.y[:] = self._out_buf
        self.y_values = self.y_view.tolist()

    def do_step(self, t: float, h: float) -> None:
        u = self.u
        values = self.u_view.tolist()
        if not all(map(math.isfinite, values)):
            bad = [f"{n} = {u[i]}" for i, n in enumerate(self.inputs) if not math.isfinite(u[i])]
            raise UnitError(self.name, f"input {', '.join(bad)}", t, "not a finite number; the FMU was not stepped")
        if self._direct is not None:
            self._do_step_direct(t, h, values)
            self.y_values = outputs = self.y_view.tolist()
            if not all(map(math.isfinite, outputs)):
                bad = [f"{n} = {self.y[i]}" for i, n in enumerate(self.outputs) if not math.isfinite(self.y[i])]
                raise UnitError(self.name, f"output {', '.join(bad)}", t + h, "not a finite number")
            return
        self._in_buf[:] = values
        self._call(self._set_what, t, self._set_raw)
        try:
            terminate = self._step_raw(t, h)
        except Exception as exc:
            self._initialized = False  # after an error only fmi*Reset or fmi*FreeInstance are allowed
            inputs = ", ".join(f"{n} = {v:.6g}" for n, v in zip(self.inputs, values))
            raise UnitError(self.name, f"doStep(t, h = {h:g}) with inputs {inputs}", t, self._reason(exc)) from exc
        if terminate:
            raise UnitError(self.name, "doStep", t, "the FMU asked to terminate the simulation")
        self._read(t + h)
        if not all(map(math.isfinite, self.y_values)):
            bad = [f"{n} = {self.y[i]}" for i, n in enumerate(self.outputs) if not math.isfinite(self.y[i])]
            raise UnitError(self.name, f"output {', '.join(bad)}", t + h, "not a finite number")

    def internals(self) -> dict[str, Any]:
        return {}

    def terminate(self) -> None:
        if self._fmu is not None:
            fmu, self._fmu = self._fmu, None
            initialized, self._initialized = self._initialized, False
            if initialized:  # a setup that failed earlier goes straight to freeInstance
                try:
                    fmu.terminate()
                except Exception:
                    pass  # terminating after an error may be refused; the instance is freed anyway
            try:
                fmu.freeInstance()
            except Exception:
                pass
        shutil.rmtree(self._unzip, ignore_errors=True)


def _converted(argtypes: Any, args: tuple) -> tuple:
    """Each argument as ctypes converts it for a function with these argument types
    (``argtype.from_param``), done once for arguments that never change."""
    return tuple(at.from_param(a) for at, a in zip(argtypes, args))


# ---------------------------------------------------------------------------------------------
class ControllerAdapter:
    """A Python controller (``reset(t0, x0)``, ``step(t, x) -> u``, ``internals()``) as a unit.

    The TOAST ControllerUnit (toast_controller.unit) has this shape, and so do the constant and PD
    units below. The controller is reset on its first step, with the first state it receives.
    """

    def __init__(self, name: str, controller: Any, states: tuple[str, ...], actions: tuple[str, ...]):
        self.name = name
        self.controller = controller
        self.inputs, self.outputs = tuple(states), tuple(actions)
        self.u = np.zeros(len(states))
        self.y = np.zeros(len(actions))
        self.u_view, self.y_view = memoryview(self.u), memoryview(self.y)  # Unit: u and y never replaced, only written
        self._started = False
        self._reseed = True

    def setup(self, t0: float, t_stop: float) -> None:
        self._started = False
        self._reseed = True

    def restart(self) -> None:
        """A new episode within the run (a race lap from the start line): the controller is reset on
        its next step; a controller whose reset takes ``reseed`` keeps its noise stream running."""
        self._started = False
        self._reseed = False

    def do_step(self, t: float, h: float) -> None:
        x = self.u.copy()
        try:
            if not self._started:
                if not self._reseed and "reseed" in inspect.signature(self.controller.reset).parameters:
                    self.controller.reset(t, x, reseed=False)
                else:
                    self.controller.reset(t, x)
                self._started = True
            out = np.asarray(self.controller.step(t, x), dtype=float)
            if out.ndim != 1:
                out = out.reshape(-1)
        except Exception as exc:
            raise UnitError(self.name, "step", t, f"{type(exc).__name__}: {exc}") from exc
        values = out.tolist()
        if len(values) != len(self.y) or not all(map(math.isfinite, values)):
            raise UnitError(self.name, "step", t, f"returned {values}, expected {len(self.y)} finite action(s)")
        y_view = self.y_view  # the same copy as y[:] = out, element by element through the buffer (a fifth of its cost)
        for i, v in enumerate(values):
            y_view[i] = v

    def internals(self) -> dict[str, Any]:
        return self.controller.internals()

    def terminate(self) -> None:
        close = getattr(self.controller, "close", None)  # e.g. a controller FMU frees its instance
        if close is not None:
            close()


class ConstantController:
    """Commands a constant action: the benchmark's engine-only controller (no computation)."""

    def __init__(self, value: np.ndarray):
        self.value = np.asarray(value, dtype=float)

    def reset(self, t0: float, x0: np.ndarray) -> None:
        pass

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        return self.value

    def internals(self) -> dict[str, Any]:
        return {"u": self.value.tolist()}


class PDController:
    """u = clip(-kp . (x - target)) with angles wrapped: a state-feedback regulator around the
    task's target posture (stabilises the pendulum near upright; it cannot swing up)."""

    def __init__(self, kp: np.ndarray, target: np.ndarray, angle_states: tuple[int, ...], low: np.ndarray, high: np.ndarray):
        self.kp = np.atleast_2d(np.asarray(kp, dtype=float))
        self.target = np.asarray(target, dtype=float)
        self.angle_states = angle_states
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        self._u = np.zeros(len(self.low))
        self._e = np.zeros(len(self.target))

    def reset(self, t0: float, x0: np.ndarray) -> None:
        pass

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        e = np.asarray(x, dtype=float) - self.target
        for i in self.angle_states:
            e[i] = wrap_angle(e[i])
        self._e = e
        self._u = np.clip(-(self.kp @ e), self.low, self.high)
        return self._u

    def internals(self) -> dict[str, Any]:
        return {"u": self._u.tolist(), "reference": self.target.tolist(), "error": self._e.tolist()}


def scenario_plant(sc: "Scenario", fmu_path: str | Path, race: "Race | None" = None) -> FmuUnit:
    """The scenario's plant FMU as a unit, for the engine and the plant node alike: the plant's
    inputs and outputs (scenarios.sides.plant_io), the race's track and start pose, the scenario's
    parameters and initial states (``<state>0``). An FMU that still refuses one (the scenario file
    checked names and declared bounds) raises a UnitError naming it."""
    from scenarios.sides import plant_io

    start_values = {f"{k}0": v for k, v in sc.initial.items()}
    race_values: dict[str, Any] = {}
    if sc.race is not None:  # the track, its friction zones and the start pose (the caller's race, if any)
        if race is None:
            from scenarios.race import Race

            race = Race(sc.race)
        race_values = race.start_parameters()
    inputs, outputs = plant_io(sc.plant_spec)
    return FmuUnit("plant", fmu_path, inputs=inputs, outputs=outputs,
                   parameters={**race_values, **sc.plant.parameters, **start_values}, fmi_version=sc.plant.fmi_version)


def scenario_key(sc: "Scenario", exc: UnitError) -> str:
    """The scenario key a refused plant parameter came from (``initial.<state>`` or ``plant.parameters.<name>``)."""
    if exc.parameter is None:
        return "plant"
    starts = {f"{k}0" for k in sc.initial}
    return f"initial.{exc.parameter[:-1]}" if exc.parameter in starts else f"plant.parameters.{exc.parameter}"
