"""One plant FMU alone under fmpy: instantiate, set parameters, step at t = k*h, read outputs.

Used by the FMU tests and `toast bench fmus` to exercise an FMU exactly as a co-simulation master
does (FMI 3 through fmpy.fmi3.FMU3Slave, FMI 2 through fmpy.fmi2.FMU2Slave), with every log
message the FMU sends kept in `messages`. The SIL engine has its own master loop.
"""
from __future__ import annotations

import itertools
import shutil
import tempfile
import weakref
from ctypes import byref
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from plant_models.fmu_build import ensure_fmu

InputFn = Callable[[int, float], Mapping[str, float]]


# FMI 2 messages. fmpy formats an FMU's printf-style message in C (its logger proxy), and that proxy
# forwards to ONE Python callback per process, the last one registered, for every FMI 2 FMU (fmpy's
# default callbacks included). A callback per runner would take every other FMU's messages and,
# once freed, leave the proxy calling freed memory (a later FMU's first message crashed the
# process). So one immortal dispatcher is registered once; it hands a message to the runner whose
# componentEnvironment the FMU passes back, and anything else to fmpy's own printer, as before.
_RUNNERS: "weakref.WeakValueDictionary[int, FmuRunner]" = weakref.WeakValueDictionary()
_NEXT_ENV = itertools.count(1)
_DISPATCH: list = []  # [the ctypes callback], kept alive for the process


def _dispatch(env, instance_name, status, category, message) -> None:
    runner = _RUNNERS.get(int(env or 0))
    if runner is not None:
        runner._log2(env, instance_name, status, category, message)
    else:
        from fmpy.fmi1 import printLogMessage

        printLogMessage(env, instance_name, status, category, message)


def _fmi2_callbacks(runner: "FmuRunner"):
    from fmpy import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy

    env = next(_NEXT_ENV)
    _RUNNERS[env] = runner
    cb = fmi2CallbackFunctions()
    if not _DISPATCH:
        _DISPATCH.append(fmi2CallbackLoggerTYPE(_dispatch))
        cb.logger = _DISPATCH[0]
        addLoggerProxy(byref(cb))  # the proxy now calls the dispatcher; cb.logger is the proxy
        _DISPATCH.append(cb.logger)
    else:
        cb.logger = _DISPATCH[1]
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    cb.componentEnvironment = env
    return cb


class FmuRunner:
    """A live FMU instance. `messages` collects (status, category, message) from its logger."""

    def __init__(self, model: str, fmi_version: int = 3, instance_name: str = "plant",
                 path: Path | None = None, logging_on: bool = False):
        from fmpy import extract, read_model_description

        self.model = model
        self.fmi_version = fmi_version
        self.path = Path(path) if path is not None else ensure_fmu(model, fmi_version)
        self.description = read_model_description(str(self.path))
        self.variables = {v.name: v for v in self.description.modelVariables}
        self.vr = {name: v.valueReference for name, v in self.variables.items()}
        self._unzip = extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix=f"{model}_fmi{fmi_version}_"))
        self.messages: list[tuple[int, str, str]] = []
        ident = self.description.coSimulation.modelIdentifier
        if fmi_version == 3:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(guid=self.description.guid, unzipDirectory=self._unzip,
                                 modelIdentifier=ident, instanceName=instance_name)
            self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log3)
        elif fmi_version == 2:
            from fmpy.fmi2 import FMU2Slave

            self.fmu = FMU2Slave(guid=self.description.guid, unzipDirectory=self._unzip,
                                 modelIdentifier=ident, instanceName=instance_name)
            self._callbacks = _fmi2_callbacks(self)
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        else:
            raise ValueError(f"fmi_version {fmi_version!r}: expected 3 or 2")
        self._closed = False

    # -- logging ------------------------------------------------------------------------------
    def _log3(self, env, status, category, message) -> None:
        self.messages.append((int(status), (category or b"").decode(), (message or b"").decode()))

    def _log2(self, env, instance_name, status, category, message) -> None:
        self.messages.append((int(status), (category or b"").decode(), (message or b"").decode()))

    def errors(self) -> list[str]:
        """Messages logged with status Error or worse."""
        return [m for s, _c, m in self.messages if s >= 3]

    # -- life cycle ---------------------------------------------------------------------------
    def initialize(self, parameters: Mapping[str, float | bool] | None = None, start_time: float = 0.0,
                   stop_time: float | None = None) -> None:
        """Set parameters/start values, then enter and exit initialization mode."""
        if self.fmi_version == 3:
            self.set(parameters or {})
            self.fmu.enterInitializationMode(startTime=start_time, stopTime=stop_time)
        else:
            self.set(parameters or {})
            self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time)
            self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, values: Mapping[str, float | bool]) -> None:
        reals = [(self.vr[n], float(v)) for n, v in values.items() if self.variables[n].type in ("Float64", "Real")]
        bools = [(self.vr[n], bool(v)) for n, v in values.items() if self.variables[n].type == "Boolean"]
        if reals:
            vrs, vals = zip(*reals)
            (self.fmu.setFloat64 if self.fmi_version == 3 else self.fmu.setReal)(list(vrs), list(vals))
        if bools:
            vrs, vals = zip(*bools)
            self.fmu.setBoolean(list(vrs), list(vals))

    def get(self, names: Sequence[str]) -> list[float]:
        vrs = [self.vr[n] for n in names]
        return list((self.fmu.getFloat64 if self.fmi_version == 3 else self.fmu.getReal)(vrs))

    def step(self, t: float, h: float) -> None:
        self.fmu.doStep(t, h)

    def simulate(self, n_steps: int, h: float, outputs: Sequence[str], inputs: InputFn | None = None,
                 start_time: float = 0.0) -> np.ndarray:
        """Step n_steps times at t_k = start_time + k*h, setting inputs(k, t_k) before each step;
        return the outputs at t_0 .. t_n as an (n_steps + 1, len(outputs)) array."""
        out = np.empty((n_steps + 1, len(outputs)))
        out[0] = self.get(outputs)
        for k in range(n_steps):
            t = start_time + k * h
            if inputs is not None:
                self.set(inputs(k, t))
            self.step(t, h)
            out[k + 1] = self.get(outputs)
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.fmu.terminate()
        except Exception:  # terminate is refused outside step mode; the instance is freed anyway
            pass
        self.fmu.freeInstance()
        shutil.rmtree(self._unzip, ignore_errors=True)

    def __enter__(self) -> "FmuRunner":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
