"""pythonfmu3 slave script of the controller FMU (copied into the FMU's resources by builder.py).

The FMU's resources hold this script (under a module name unique to the build, because every
pythonfmu3 FMU in a process shares ``sys.modules``), ``toast_controller_fmu.json`` (plant, variable
layout, fixed periods, parameter start values), the model file, and a copy of the
``toast_controller`` package, so the importing machine needs only Python with numpy, scipy and
torch.

Timing: ``doStep(t, h)`` reads the inputs (the measured state at ``t``) and sets the outputs to the
controller's action for ``[t, t + h)`` (sample-and-hold, no computation delay): the same as
``ControllerUnit.step(t, x)`` in process. The unit is built at ``exitInitializationMode`` (a bad
parameter is logged there as an error naming it, and the first ``doStep`` returns fmi3Error) and
reset at the first ``doStep`` with that step's time and inputs. ``terminate`` drops every torch object the FMU holds. No callback lets an exception
escape into pythonfmu3 (see exit_initialization_mode; docs/integration.md, "pythonfmu3 findings").
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from pythonfmu3 import Fmi3Causality, Fmi3Initial, Fmi3Slave, Fmi3Status, Fmi3Variability
from pythonfmu3 import Boolean, DefaultExperiment, Float64, Int32, String
from pythonfmu3.fmi3slave import Fmi3StepResult

CONFIG_FILE = "toast_controller_fmu.json"


class ToastController(Fmi3Slave):
    """TOAST controller unit (SMPPI feed-forward + LQR tracking feedback on a learned model)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        resources = Path(self.resources) if self.resources else Path(__file__).resolve().parent
        self._resources = resources
        spec = json.loads((resources / CONFIG_FILE).read_text())
        self._spec = spec
        self.author = "toast-sil"
        self.description = (f"TOAST controller for the {spec['plant']} (model {spec['model_file']}, "
                            f"dt_feedback {spec['fixed']['dt_feedback']} s, dt_mpc {spec['fixed']['dt_mpc']} s)")
        # fmpy's simulate_fmu and other tools take their step from here: the feedback period
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=spec["fixed"]["dt_feedback"])
        self.time = 0.0
        self._x = {name: 0.0 for name in spec["inputs"]}
        self._out = {name: 0.0 for name in spec["output_names"]}
        self._par = dict(spec["parameters"])
        self._unit = None
        self._error = None
        self._needs_reset = True

        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous, description="simulation time"))
        for name in spec["inputs"]:
            self.register_variable(Float64(name, causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                           start=0.0, description=f"measured {name}",
                                           getter=self._getter(self._x, name), setter=self._setter(self._x, name)))
        for name, what in zip(spec["output_names"], spec["output_descriptions"]):
            self.register_variable(Float64(name, causality=Fmi3Causality.output, variability=Fmi3Variability.discrete,
                                           initial=Fmi3Initial.exact, start=0.0, description=what,
                                           getter=self._getter(self._out, name)))
        kinds = {"float": Float64, "int": Int32, "bool": Boolean, "string": String}
        for name, kind, what in spec["parameter_table"]:
            self.register_variable(kinds[kind](name, causality=Fmi3Causality.parameter,
                                               variability=Fmi3Variability.fixed, initial=Fmi3Initial.exact,
                                               start=self._par[name], description=what,
                                               getter=self._getter(self._par, name),
                                               setter=self._setter(self._par, name)))

    def to_xml(self, model_options=None):
        """pythonfmu3's modelDescription with every output declaring no direct dependency
        (dependencies=""): the outputs are held values that only doStep writes, so setting an
        input shows in no output before the next doStep (docs/integration.md)."""
        root = super().to_xml({} if model_options is None else model_options)
        for output in root.iter("Output"):
            output.set("dependencies", "")
            output.set("dependenciesKind", "")
        return root

    @staticmethod
    def _getter(store, name):
        return lambda: store[name]

    @staticmethod
    def _setter(store, name):
        def set_value(value):
            store[name] = value
        return set_value

    # -- FMI ---------------------------------------------------------------------------------------
    # No callback may let an exception escape into pythonfmu3's C++ layer: its handler (0.3.4,
    # PySlaveInstance::handle_py_exception) drops the references to the slave class, instance and
    # log queue, and fmi3FreeInstance drops them again -- a double free that crashes the host
    # later ("corrupted double-linked list", or a segfault in the garbage collector). Failures are
    # logged and reported as an FMI error status instead (docs/integration.md).
    def exit_initialization_mode(self):
        self._error = None
        try:
            self._unit = self._build_unit()
        except Exception as exc:
            self._unit = None
            self._error = f"controller FMU: cannot build the controller: {exc}"
            self.log(self._error, status=Fmi3Status.error)
        self._needs_reset = True

    def do_step(self, current_time, step_size):
        try:
            return self._do_step(current_time, step_size)
        except Exception as exc:  # never into the C++ layer (see exit_initialization_mode)
            self.log(f"controller FMU: doStep at t = {current_time} failed: {exc}", status=Fmi3Status.error)
            return Fmi3StepResult(status=Fmi3Status.error)

    def _do_step(self, current_time, step_size):
        if self._unit is None:
            self.log(getattr(self, "_error", None) or "controller FMU: doStep before initialisation",
                     status=Fmi3Status.error)
            return Fmi3StepResult(status=Fmi3Status.error)
        import numpy as np

        x = np.array([float(self._x[name]) for name in self._spec["inputs"]], dtype=np.float64)
        if not np.all(np.isfinite(x)):
            bad = [n for n, v in zip(self._spec["inputs"], x) if not math.isfinite(v)]
            self.log(f"controller FMU: non-finite input {bad} at t = {current_time}", status=Fmi3Status.error)
            return Fmi3StepResult(status=Fmi3Status.error)
        try:
            if self._needs_reset:
                self._unit.reset(float(current_time), x)
                self._needs_reset = False
            u = self._unit.step(float(current_time), x)
        except Exception as exc:
            self.log(f"controller FMU: step at t = {current_time} failed: {exc}", status=Fmi3Status.error)
            return Fmi3StepResult(status=Fmi3Status.error)
        self._publish(u, self._unit.internals())
        self.time = current_time + step_size
        return True

    def terminate(self):
        try:
            self._release()
        except Exception as exc:  # never into the C++ layer
            self.log(f"controller FMU: terminate: {exc}", status=Fmi3Status.warning)
        return Fmi3Status.ok

    def __del__(self):
        self._release()

    # -- helpers -----------------------------------------------------------------------------------
    def _release(self):
        """Drop the unit and its torch objects while the FMU instance is still alive."""
        self._unit = None

    def _publish(self, u, internals):
        spec = self._spec
        for name, value in zip(spec["outputs"], u):
            self._out[name] = float(value)
        for name, value in zip(spec["outputs"], internals["feedback_term"]):
            self._out[f"feedback_term_{name}"] = float(value)
        for name, value in zip(spec["outputs"], internals["u0_star"]):
            self._out[f"u0_star_{name}"] = float(value)
        for name, value in zip(spec["inputs"], internals["reference"]):
            self._out[f"reference_{name}"] = float(value)
        K = [float(k) for k in internals["K"]]
        self._out["gain_norm"] = math.sqrt(sum(k * k for k in K)) if all(map(math.isfinite, K)) else math.nan
        self._out["mpc_updated"] = float(internals["mpc_updated"])
        self._out["mpc_cost_min"] = float(internals["mpc_cost_min"])
        self._out["mpc_cost_mean"] = float(internals["mpc_cost_mean"])
        self._out["riccati_fallback_count"] = float(internals["riccati_fallback_count"])

    def _build_unit(self):
        # the FMU's copy of the package, unless the host has imported one already; the path entry is
        # taken out again at once, so the host's later imports and the processes it spawns (which
        # inherit sys.path: a sweep's Dask workers) never pick up a folder the FMU deletes on unload
        entry = str(self._resources)
        added = entry not in sys.path
        if added:
            sys.path.insert(0, entry)
        try:
            from toast_controller.export.runtime import build_unit
        finally:
            if added and entry in sys.path:
                sys.path.remove(entry)

        return build_unit(self._spec, dict(self._par), self._resources / self._spec["model_file"])
