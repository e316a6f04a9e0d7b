#!/usr/bin/env python3
"""Generate modelDescription.xml (FMI 3.0 and FMI 2.0) and the C model header from one model spec.

The model spec (``fmu_src/<model>/model.toml``) is the single source of truth for a model's
variables: names, causality, variability, types, units, start values, array dimensions and the
value checks the FMU enforces. This script is run by CMake (add_custom_command); nothing it writes
is committed. Standard library only (tomllib, Python >= 3.11).

Usage:
    fmu_codegen.py SPEC --out DIR            write DIR/model_spec.h, DIR/fmi3/modelDescription.xml,
                                             DIR/fmi2/modelDescription.xml
    fmu_codegen.py SPEC --print-identifier   print the model identifier (CMake configure step)
"""
from __future__ import annotations

import argparse
import hashlib
import math
import re
import sys
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
TYPES = ("Float64", "Int32", "Boolean", "String")
STRING_CAPACITY = 64  # FMU_STRING_CAPACITY in common/fmu_variables.h (bytes, with the NUL)
CAUSALITIES = ("parameter", "input", "output", "local")
VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
C_TYPES = {"Float64": "double", "Int32": "int32_t", "Boolean": "bool", "String": "char"}
GENERATOR = "toast fmu_codegen.py"

# Variables every model gets from the shared layer (it reads them; the spec must not define them).
LAYER_PARAMETERS = ("internal_step",)
# internal_step's lower bound (the FMU refuses a smaller one when it is set and when a state is restored):
# with it a 10 ms step is at most 10^4 RK4 sub-steps, milliseconds; the doStep limit (common/fmu_instance.c,
# 10^6 sub-steps) bounds a longer step. plant_models/fmu_build.py MIN_INTERNAL_STEP mirrors it for the loader.
MIN_INTERNAL_STEP = 1e-6


class SpecError(Exception):
    """A mistake in a model spec; the message names the file and the key."""


@dataclass
class Variable:
    name: str
    type: str
    causality: str
    variability: str
    description: str = ""
    unit: str = ""
    start: object = None  # scalar or list (arrays)
    dimensions: list[int] = field(default_factory=list)
    positive: bool = False
    min: float | None = None
    max: float | None = None
    vr3: int = -1  # FMI 3 value reference (arrays: one VR)
    vr2: list[int] = field(default_factory=list)  # FMI 2 value references (arrays: one per element)
    # outputs: the inputs it depends on directly (ModelStructure `dependencies`); None: not
    # declared, so a master must assume every input
    depends_on: list[str] | None = None

    @property
    def count(self) -> int:
        return math.prod(self.dimensions) if self.dimensions else 1

    @property
    def initial(self) -> str | None:
        if self.causality == "output":  # a start value: held until the first step (discrete outputs)
            return "exact" if self.start is not None else "calculated"
        if self.causality == "local" and self.start is None:
            return "calculated"
        if self.causality == "parameter" or (self.causality == "local" and self.start is not None):
            return "exact"
        return None  # inputs: no initial attribute

    def starts(self) -> list:
        if self.start is None:
            return []
        return list(self.start) if isinstance(self.start, list) else [self.start]


@dataclass
class Spec:
    path: Path
    identifier: str
    description: str
    version: str
    author: str
    internal_step: float
    experiment: dict
    states: list[dict]
    variables: list[Variable]
    token: str
    discrete: bool = False  # no states, no RK4: model_start / model_step / model_stop (fmu_model.h)
    fmu_state: bool = True  # canGetAndSetFMUState / canSerializeFMUState


def _err(path: Path, key: str, msg: str) -> SpecError:
    return SpecError(f"{path}: {key}: {msg}")


def _number(path: Path, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(path, key, f"expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise _err(path, key, f"must be finite, got {value!r}")
    return float(value)


def _check_start(path: Path, key: str, var: Variable, value: object) -> None:
    if var.type == "Float64":
        v = _number(path, key, value)
        if var.positive and not v > 0:
            raise _err(path, key, f"start {v!r} violates positive = true")
        if var.min is not None and v < var.min:
            raise _err(path, key, f"start {v!r} is below min {var.min!r}")
        if var.max is not None and v > var.max:
            raise _err(path, key, f"start {v!r} is above max {var.max!r}")
    elif var.type == "Int32":
        if isinstance(value, bool) or not isinstance(value, int) or not -(2**31) <= value < 2**31:
            raise _err(path, key, f"expected a 32-bit integer, got {value!r}")
    elif var.type == "String":
        if not isinstance(value, str) or len(value.encode()) >= STRING_CAPACITY or "\0" in value:
            raise _err(path, key, f"expected a string of at most {STRING_CAPACITY - 1} bytes, got {value!r}")
    elif not isinstance(value, bool):
        raise _err(path, key, f"expected true or false, got {value!r}")


def load_spec(path: Path) -> Spec:
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"{path}: {exc}") from exc
    known_top = {"model", "state", "variable"}
    for key in data:
        if key not in known_top:
            raise _err(path, key, f"unknown table; expected one of {sorted(known_top)}")
    model = data.get("model")
    if not isinstance(model, dict):
        raise _err(path, "model", "missing [model] table")
    known_model = {"identifier", "description", "version", "author", "internal_step", "default_experiment",
                   "discrete", "fmu_state"}
    for key in model:
        if key not in known_model:
            raise _err(path, f"model.{key}", f"unknown key; expected one of {sorted(known_model)}")
    ident = model.get("identifier")
    if not isinstance(ident, str) or not NAME_RE.match(ident):
        raise _err(path, "model.identifier", f"must be a C identifier, got {ident!r}")
    internal_step = _number(path, "model.internal_step", model.get("internal_step", 1e-3))
    if not internal_step >= MIN_INTERNAL_STEP:
        raise _err(path, "model.internal_step", f"must be >= {MIN_INTERNAL_STEP!r}, got {internal_step!r}")
    flags = {}
    for key, default in (("discrete", False), ("fmu_state", True)):
        flags[key] = model.get(key, default)
        if not isinstance(flags[key], bool):
            raise _err(path, f"model.{key}", f"expected true or false, got {flags[key]!r}")
    experiment = model.get("default_experiment", {})
    if not isinstance(experiment, dict) or set(experiment) - {"start", "stop", "step"}:
        raise _err(path, "model.default_experiment", "expected a table with start, stop, step")
    for k, v in experiment.items():
        _number(path, f"model.default_experiment.{k}", v)

    states = data.get("state", [])
    if not isinstance(states, list):
        raise _err(path, "state", "expected an array of tables [[state]]")
    seen_states: set[str] = set()
    for i, st in enumerate(states):
        if flags["discrete"]:
            raise _err(path, f"state[{i}]", "a discrete model (model.discrete = true) has no continuous states")
        if not isinstance(st, dict) or set(st) - {"name", "description", "unit"}:
            raise _err(path, f"state[{i}]", "expected keys name, description, unit")
        name = st.get("name")
        if not isinstance(name, str) or not NAME_RE.match(name) or name in seen_states:
            raise _err(path, f"state[{i}].name", f"missing, invalid or duplicate name {name!r}")
        seen_states.add(name)

    raw_vars = data.get("variable", [])
    if not isinstance(raw_vars, list) or not raw_vars:
        raise _err(path, "variable", "expected a non-empty array of tables [[variable]]")
    variables: list[Variable] = []
    names: set[str] = {"time"}
    known_var = {"name", "type", "causality", "variability", "description", "unit", "start",
                 "dimensions", "positive", "min", "max", "depends_on"}
    for i, rv in enumerate(raw_vars):
        where = f"variable[{i}]"
        if not isinstance(rv, dict):
            raise _err(path, where, "expected a table")
        name = rv.get("name")
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise _err(path, f"{where}.name", f"must be a C identifier, got {name!r}")
        where = f"variable '{name}'"
        for key in rv:
            if key not in known_var:
                raise _err(path, f"{where}.{key}", f"unknown key; expected one of {sorted(known_var)}")
        if name in names or name in LAYER_PARAMETERS:
            raise _err(path, where, "duplicate or reserved name (time and internal_step come from the shared layer)")
        names.add(name)
        vtype = rv.get("type", "Float64")
        if vtype not in TYPES:
            raise _err(path, f"{where}.type", f"{vtype!r} is not one of {TYPES}")
        causality = rv.get("causality")
        if causality not in CAUSALITIES:
            raise _err(path, f"{where}.causality", f"{causality!r} is not one of {CAUSALITIES}")
        default_variability = {"parameter": "fixed", "input": "continuous", "output": "continuous",
                               "local": "continuous"}[causality]
        if vtype != "Float64" and default_variability == "continuous":
            default_variability = "discrete"
        variability = rv.get("variability", default_variability)
        if variability not in VARIABILITIES:
            raise _err(path, f"{where}.variability", f"{variability!r} is not one of {VARIABILITIES}")
        if causality == "parameter" and variability not in ("fixed", "tunable"):
            raise _err(path, f"{where}.variability", "parameters are fixed or tunable")
        if causality != "parameter" and variability in ("fixed", "tunable", "constant"):
            raise _err(path, f"{where}.variability", f"{variability} is only for parameters here")
        if vtype != "Float64" and variability == "continuous":
            raise _err(path, f"{where}.variability", f"{vtype} variables cannot be continuous")
        dims = rv.get("dimensions", [])
        if not isinstance(dims, list) or any(isinstance(d, bool) or not isinstance(d, int) or d < 1 for d in dims):
            raise _err(path, f"{where}.dimensions", f"expected a list of positive integers, got {dims!r}")
        if dims and vtype != "Float64":
            raise _err(path, f"{where}.dimensions", "arrays are supported for Float64 only")
        var = Variable(
            name=name, type=vtype, causality=causality, variability=variability,
            description=str(rv.get("description", "")), unit=str(rv.get("unit", "")),
            dimensions=list(dims), positive=bool(rv.get("positive", False)),
        )
        if (var.positive or "min" in rv or "max" in rv) and vtype != "Float64":
            raise _err(path, where, "positive/min/max apply to Float64 variables only")
        if "min" in rv:
            var.min = _number(path, f"{where}.min", rv["min"])
        if "max" in rv:
            var.max = _number(path, f"{where}.max", rv["max"])
        start = rv.get("start")
        if causality in ("parameter", "input") and start is None:
            raise _err(path, f"{where}.start", "parameters and inputs need a start value")
        if causality == "output" and start is not None and variability != "discrete":
            raise _err(path, f"{where}.start", "outputs are calculated unless discrete; give no start value "
                                               "(a discrete output may have one: initial = exact)")
        if start is not None:
            if dims:
                if not isinstance(start, list) or len(start) != var.count:
                    raise _err(path, f"{where}.start", f"expected a list of {var.count} numbers")
                for j, s in enumerate(start):
                    _check_start(path, f"{where}.start[{j}]", var, s)
                start = [float(s) for s in start]
            else:
                _check_start(path, f"{where}.start", var, start)
                if vtype == "Float64":
                    start = float(start)
        var.start = start
        if "depends_on" in rv:
            deps = rv["depends_on"]
            if causality != "output":
                raise _err(path, f"{where}.depends_on", "only outputs declare the inputs they depend on")
            if not isinstance(deps, list) or not all(isinstance(d, str) for d in deps) or len(set(deps)) != len(deps):
                raise _err(path, f"{where}.depends_on", f"expected a list of distinct input names, got {deps!r}")
            var.depends_on = list(deps)
        variables.append(var)
    inputs = {v.name for v in variables if v.causality == "input"}
    for var in variables:
        for dep in var.depends_on or []:
            if dep not in inputs:
                raise _err(path, f"variable '{var.name}'.depends_on",
                           f"{dep!r} is not an input of this model; inputs: {sorted(inputs)}")

    # The shared layer's own parameter: the fixed RK4 step inside each communication step.
    if not flags["discrete"]:
        variables.append(Variable(
            name="internal_step", type="Float64", causality="parameter", variability="fixed",
            description="fixed RK4 step inside each communication step (the step is split into "
                        "ceil(h / internal_step) equal sub-steps)",
            unit="s", start=internal_step, positive=True, min=MIN_INTERNAL_STEP,
        ))
    # Value references: FMI 3 (time = 0, then spec order); FMI 2 (arrays expanded per element).
    vr2 = 1
    for k, var in enumerate(variables, start=1):
        var.vr3 = k
        var.vr2 = list(range(vr2, vr2 + var.count))
        vr2 += var.count
    token = "{" + str(uuid.UUID(hashlib.sha256(path.read_bytes()).hexdigest()[:32])) + "}"
    return Spec(
        path=path, identifier=ident, description=str(model.get("description", "")),
        version=str(model.get("version", "1.0")), author=str(model.get("author", "")),
        internal_step=internal_step, experiment=experiment, states=states,
        variables=variables, token=token, discrete=flags["discrete"], fmu_state=flags["fmu_state"],
    )


# ----------------------------------------------------------------------------------------------
# modelDescription.xml


def _fmt(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _units(spec: Spec) -> list[str]:
    return sorted({v.unit for v in spec.variables if v.unit} | {"s"})  # "s": the time variable's


def _attrs(**kv: object) -> str:
    return "".join(f" {k}={quoteattr(_fmt(v))}" for k, v in kv.items() if v is not None and v != "")


def _experiment_xml(spec: Spec) -> str:
    e = spec.experiment
    if not e:
        return ""
    return f"  <DefaultExperiment{_attrs(startTime=e.get('start'), stopTime=e.get('stop'), stepSize=e.get('step'))}/>\n"


def _units_categories_experiment_xml(spec: Spec) -> str:
    """UnitDefinitions, LogCategories and DefaultExperiment: the same elements in FMI 3 and FMI 2."""
    out = []
    units = _units(spec)
    if units:
        out.append("  <UnitDefinitions>\n")
        out.extend(f"    <Unit{_attrs(name=u)}/>\n" for u in units)
        out.append("  </UnitDefinitions>\n")
    out.append("  <LogCategories>\n")
    for cat, desc in LOG_CATEGORIES:
        out.append(f"    <Category{_attrs(name=cat, description=desc)}/>\n")
    out.append("  </LogCategories>\n")
    out.append(_experiment_xml(spec))
    return "".join(out)


def model_description_fmi3(spec: Spec) -> str:
    out = ['<?xml version="1.0" encoding="UTF-8"?>\n']
    out.append(
        f"<fmiModelDescription{_attrs(fmiVersion='3.0', modelName=spec.identifier, description=spec.description, author=spec.author, version=spec.version, instantiationToken=spec.token, generationTool=GENERATOR, variableNamingConvention='structured')}>\n"
    )
    out.append(
        f"  <CoSimulation{_attrs(modelIdentifier=spec.identifier, canHandleVariableCommunicationStepSize=True, canGetAndSetFMUState=spec.fmu_state, canSerializeFMUState=spec.fmu_state, providesIntermediateUpdate=False, canReturnEarlyAfterIntermediateUpdate=False, hasEventMode=False)}/>\n"
    )
    out.append(_units_categories_experiment_xml(spec))
    out.append("  <ModelVariables>\n")
    out.append('    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" description="simulation time" unit="s"/>\n')
    for v in spec.variables:
        start = None
        if v.start is not None and v.type != "String":
            start = " ".join(_fmt(s) for s in v.starts())
        min_ = v.min
        attrs = _attrs(name=v.name, valueReference=v.vr3, description=v.description, causality=v.causality,
                       variability=v.variability, initial=v.initial,
                       unit=v.unit if v.type == "Float64" else None, min=min_, max=v.max, start=start)
        if v.type == "String":  # FMI 3: the start value is a child element
            out.append(f"    <String{attrs}>\n      <Start{_attrs(value=v.start)}/>\n    </String>\n")
        elif v.dimensions:
            dims = "".join(f'      <Dimension start="{d}"/>\n' for d in v.dimensions)
            out.append(f"    <{v.type}{attrs}>\n{dims}    </{v.type}>\n")
        else:
            out.append(f"    <{v.type}{attrs}/>\n")
    out.append("  </ModelVariables>\n")
    out.append("  <ModelStructure>\n")
    by_name = {v.name: v for v in spec.variables}
    for v in spec.variables:
        if v.causality == "output":
            deps = _dependencies_attrs(sorted(by_name[d].vr3 for d in v.depends_on)) if v.depends_on is not None else ""
            out.append(f'    <Output valueReference="{v.vr3}"{deps}/>\n')
    for v in spec.variables:  # co-simulation: the calculated outputs
        if v.causality == "output" and v.initial == "calculated":
            out.append(f'    <InitialUnknown valueReference="{v.vr3}"/>\n')
    out.append("  </ModelStructure>\n")
    out.append("</fmiModelDescription>\n")
    return "".join(out)


def _dependencies_attrs(knowns: list[int]) -> str:
    """` dependencies=".." dependenciesKind=".."`: the direct dependencies of an output on these
    knowns (FMI 3 value references, FMI 2 indices), each "dependent" (no particular structure);
    an empty list: none (the output is a function of the state alone, no direct feed-through)."""
    return (f' dependencies="{" ".join(str(k) for k in knowns)}"'
            f' dependenciesKind="{" ".join("dependent" for _ in knowns)}"')


def _fmi2_elements(v: Variable) -> list[tuple[str, int, object]]:
    """(name, value reference, start) per FMI 2 scalar variable (arrays: name[i,j], 1-based)."""
    starts = v.starts()
    if not v.dimensions:
        return [(v.name, v.vr2[0], starts[0] if starts else None)]
    out = []
    for flat, vr in enumerate(v.vr2):
        idx, rem = [], flat
        for d in reversed(v.dimensions):
            idx.append(rem % d + 1)
            rem //= d
        name = v.name + "[" + ",".join(str(i) for i in reversed(idx)) + "]"
        out.append((name, vr, starts[flat] if starts else None))
    return out


def model_description_fmi2(spec: Spec) -> str:
    out = ['<?xml version="1.0" encoding="UTF-8"?>\n']
    out.append(
        f"<fmiModelDescription{_attrs(fmiVersion='2.0', modelName=spec.identifier, guid=spec.token, description=spec.description, author=spec.author, version=spec.version, generationTool=GENERATOR, variableNamingConvention='structured', numberOfEventIndicators=0)}>\n"
    )
    out.append(
        f"  <CoSimulation{_attrs(modelIdentifier=spec.identifier, canHandleVariableCommunicationStepSize=True, canGetAndSetFMUstate=spec.fmu_state, canSerializeFMUstate=spec.fmu_state, canNotUseMemoryManagementFunctions=True)}/>\n"
    )
    out.append(_units_categories_experiment_xml(spec))
    out.append("  <ModelVariables>\n")
    index = 0
    indices: dict[int, int] = {}
    type2 = {"Float64": "Real", "Integer": "Integer", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}
    # No "time" variable in FMI 2 (optional there; FMI Library, libcosim's loader, rejects an
    # independent variable without a start value). The C table still answers value reference 0.
    for v in spec.variables:
        for name, vr, start in _fmi2_elements(v):
            index += 1
            indices[vr] = index
            out.append(f"    <ScalarVariable{_attrs(name=name, valueReference=vr, description=v.description, causality=v.causality, variability=v.variability, initial=v.initial)}>\n")
            tattrs = _attrs(unit=v.unit if v.type == "Float64" else None, min=v.min, max=v.max, start=start)
            out.append(f"      <{type2[v.type]}{tattrs}/>\n")
            out.append("    </ScalarVariable>\n")
    out.append("  </ModelVariables>\n")
    out.append("  <ModelStructure>\n")
    by_name = {v.name: v for v in spec.variables}
    outputs = [(v, vr) for v in spec.variables if v.causality == "output" for vr in v.vr2]
    if outputs:
        out.append("    <Outputs>\n")
        for v, vr in outputs:
            deps = ""
            if v.depends_on is not None:  # an array input: each of its elements
                deps = _dependencies_attrs(sorted(indices[e] for d in v.depends_on for e in by_name[d].vr2))
            out.append(f'      <Unknown index="{indices[vr]}"{deps}/>\n')
        out.append("    </Outputs>\n")
    calculated = [vr for v in spec.variables if v.causality == "output" and v.initial == "calculated" for vr in v.vr2]
    if calculated:
        out.append("    <InitialUnknowns>\n")
        out.extend(f'      <Unknown index="{indices[vr]}"/>\n' for vr in calculated)
        out.append("    </InitialUnknowns>\n")
    out.append("  </ModelStructure>\n")
    out.append("</fmiModelDescription>\n")
    return "".join(out)


LOG_CATEGORIES = (
    ("logStatusError", "errors: rejected calls and arguments, failed steps (always reported)"),
    ("logStatusWarning", "warnings (always reported)"),
    ("logEvents", "informational messages: mode changes, step splitting (with debug logging on)"),
)


# ----------------------------------------------------------------------------------------------
# C header


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _c_double(x: float) -> str:
    r = repr(float(x))
    return r if ("." in r or "e" in r or "inf" in r or "nan" in r) else r + ".0"


def c_header(spec: Spec) -> str:
    g = f"MODEL_SPEC_{spec.identifier.upper()}_H"
    out = [
        f"/* Generated by {GENERATOR} from {spec.path.name}: do not edit, do not commit. */\n",
        f"#ifndef {g}\n#define {g}\n\n#include <stdbool.h>\n#include <stddef.h>\n#include <stdint.h>\n#include <string.h>\n\n",
        "#include \"fmu_variables.h\"\n\n",
        f"#define MODEL_IDENTIFIER {_c_string(spec.identifier)}\n",
        f"#define MODEL_INSTANTIATION_TOKEN {_c_string(spec.token)}\n",
        f"#define MODEL_N_STATES {len(spec.states)}\n",
        f"#define MODEL_DISCRETE {int(spec.discrete)}\n",
        f"#define MODEL_FMU_STATE {int(spec.fmu_state)}\n\n",
        "/* All variables of one instance, plain data (no pointers): the shared layer copies it for\n"
        " * FMU-state snapshots. Model code reads parameters/inputs and writes outputs/locals here. */\n",
        "typedef struct {\n    double time;\n",
    ]
    for v in spec.variables:
        dims = "".join(f"[{d}]" for d in v.dimensions) + ("[FMU_STRING_CAPACITY]" if v.type == "String" else "")
        comment = f"  /* {v.causality}{', ' + v.unit if v.unit else ''} */"
        out.append(f"    {C_TYPES[v.type]} {v.name}{dims};{comment}\n")
    out.append("} ModelVariables;\n\n")

    out.append("/* Continuous states x[] (the RK4 integrator's vector), by index. */\n")
    out.append("enum {\n")
    for i, st in enumerate(spec.states):
        out.append(f"    STATE_{st['name']} = {i},\n")
    out.append("    STATE_COUNT_ = " + str(len(spec.states)) + "\n};\n")
    names = ", ".join(_c_string(st["name"]) for st in spec.states) or '""'
    out.append(f"static const char *const MODEL_STATE_NAMES[] = {{{names}}};\n\n")
    cats = ", ".join(_c_string(c) for c, _d in LOG_CATEGORIES)
    out.append("/* Log categories as in modelDescription.xml, in this order: errors, warnings, events. */\n")
    out.append(f"static const char *const MODEL_LOG_CATEGORIES[] = {{{cats}}};\n")
    out.append(f"#define MODEL_N_LOG_CATEGORIES {len(LOG_CATEGORIES)}\n\n")

    out.append("static inline void model_set_start_values(ModelVariables *v)\n{\n")
    out.append("    v->time = 0.0;\n")
    for v in spec.variables:
        if v.type == "String":
            text = v.start if v.start is not None else ""
            out.append(f"    memset(v->{v.name}, 0, sizeof v->{v.name});\n")
            out.append(f"    memcpy(v->{v.name}, {_c_string(text)}, {len(text.encode())});\n")
        elif v.start is None:
            if v.dimensions:
                out.append(f"    for (size_t i = 0; i < {v.count}; ++i) ((double *)v->{v.name})[i] = 0.0;\n")
            else:
                zero = {"Float64": "0.0", "Int32": "0", "Boolean": "false"}[v.type]
                out.append(f"    v->{v.name} = {zero};\n")
        elif v.dimensions:
            vals = ", ".join(_c_double(s) for s in v.starts())
            out.append(f"    {{\n        static const double start[{v.count}] = {{{vals}}};\n")
            out.append(f"        for (size_t i = 0; i < {v.count}; ++i) ((double *)v->{v.name})[i] = start[i];\n    }}\n")
        elif v.type == "Float64":
            out.append(f"    v->{v.name} = {_c_double(v.start)};\n")
        elif v.type == "Int32":
            out.append(f"    v->{v.name} = {int(v.start)};\n")
        else:
            out.append(f"    v->{v.name} = {'true' if v.start else 'false'};\n")
    out.append("}\n\n")

    caus = {"parameter": "FMU_CAUSALITY_PARAMETER", "input": "FMU_CAUSALITY_INPUT",
            "output": "FMU_CAUSALITY_OUTPUT", "local": "FMU_CAUSALITY_LOCAL"}
    varb = {"constant": "FMU_VARIABILITY_CONSTANT", "fixed": "FMU_VARIABILITY_FIXED",
            "tunable": "FMU_VARIABILITY_TUNABLE", "discrete": "FMU_VARIABILITY_DISCRETE",
            "continuous": "FMU_VARIABILITY_CONTINUOUS"}
    typ = {"Float64": "FMU_TYPE_FLOAT64", "Int32": "FMU_TYPE_INT32", "Boolean": "FMU_TYPE_BOOLEAN",
           "String": "FMU_TYPE_STRING"}

    def entry(name: str, vr: int, v: Variable | None, offset: str, count: int) -> str:
        if v is None:
            return (f"    {{{vr}u, \"time\", FMU_TYPE_FLOAT64, FMU_CAUSALITY_INDEPENDENT, "
                    f"FMU_VARIABILITY_CONTINUOUS, offsetof(ModelVariables, time), 1, false, false, 0.0, false, 0.0}},\n")
        return (f"    {{{vr}u, {_c_string(name)}, {typ[v.type]}, {caus[v.causality]}, {varb[v.variability]}, "
                f"{offset}, {count}, {'true' if v.positive else 'false'}, "
                f"{'true' if v.min is not None else 'false'}, {_c_double(v.min or 0.0)}, "
                f"{'true' if v.max is not None else 'false'}, {_c_double(v.max or 0.0)}}},\n")

    out.append("/* Variable table indexed by value reference (VRs are 0..N-1, time = 0). */\n")
    out.append("#if FMI_VERSION == 3\n")
    out.append("static const FmuVariable MODEL_VARIABLES[] = {\n")
    out.append(entry("time", 0, None, "", 1))
    for v in spec.variables:
        out.append(entry(v.name, v.vr3, v, f"offsetof(ModelVariables, {v.name})", v.count))
    out.append("};\n")
    for v in spec.variables:
        out.append(f"#define VR_{v.name} {v.vr3}u\n")
    out.append("#elif FMI_VERSION == 2\n")
    out.append("static const FmuVariable MODEL_VARIABLES[] = {\n")
    out.append(entry("time", 0, None, "", 1))
    for v in spec.variables:
        for flat, (name, vr, _start) in enumerate(_fmi2_elements(v)):
            off = f"offsetof(ModelVariables, {v.name})" + (f" + {flat} * sizeof(double)" if v.dimensions else "")
            out.append(entry(name, vr, v, off, 1))
    out.append("};\n")
    for v in spec.variables:
        out.append(f"#define VR_{v.name} {v.vr2[0]}u{'  /* first element */' if v.dimensions else ''}\n")
    out.append("#else\n#error \"define FMI_VERSION as 2 or 3\"\n#endif\n")
    out.append("#define MODEL_N_VARIABLES (sizeof(MODEL_VARIABLES) / sizeof(MODEL_VARIABLES[0]))\n\n")
    out.append(f"#endif /* {g} */\n")
    return "".join(out)


def write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", type=Path)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--print-identifier", action="store_true")
    args = ap.parse_args(argv)
    try:
        spec = load_spec(args.spec)
    except SpecError as exc:
        print(f"fmu_codegen: error: {exc}", file=sys.stderr)
        return 2
    if args.print_identifier:
        print(spec.identifier)
        return 0
    if args.out is None:
        ap.error("--out DIR is required unless --print-identifier")
    write(args.out / "model_spec.h", c_header(spec))
    write(args.out / "fmi3" / "modelDescription.xml", model_description_fmi3(spec))
    write(args.out / "fmi2" / "modelDescription.xml", model_description_fmi2(spec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
