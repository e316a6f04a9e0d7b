"""Scenario files (TOML): one file holds every parameter of a run, validated with clear errors.

Every mistake is reported as ``<file>: <key>: <problem>`` (a UsageError: one line, exit 2).
Unknown keys are errors (a typo must not silently fall back to a default). The format is
documented key by key in docs/engine.md; scenarios/library/ holds worked examples.
"""
from __future__ import annotations

import math
import re
import tomllib
from importlib.resources import files
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from plant_models import registry
from plant_models.registry import PlantSpec
from plant_models.wind import PROFILES as WIND_PROFILES
from plant_models.wind import WindConfig
from scenarios.can.bus import INTERFACES
from scenarios.can import database as can_database
from scenarios.can.database import CanDatabase
from scenarios import controller_section
from scenarios.controller_section import CONTROLLERS, IMPLEMENTATIONS, PYTHON_CONTROLLERS, SMPPI_CONTROLLERS  # noqa: F401
from scenarios.errors import UsageError
from scenarios.can.faults import KINDS as FAULT_KINDS
from scenarios.can.faults import FaultSpec
from scenarios.race import RaceConfig
from scenarios.sides import UNIT_NODES, controller_io, plant_io

LIBRARY = Path(str(files("scenarios").joinpath("library")))  # package data: the shipped scenarios
COUPLINGS = ("can", "direct")
_REQUIRED = object()

# Limits, checked at load before anything is sized from them (docs/engine.md "Limits"): a scenario
# file must not be able to make the run allocate without bound or loop for years.
MAX_FILE_BYTES = 1 << 20  # a scenario file is a few kB; anything larger is not one
MAX_DEPTH = 32  # arrays and tables nested at most this deep (the library's deepest is 4)
MAX_DURATION_S = 3600.0  # one hour of simulated time (a 10-lap race is about 10 minutes)
MIN_STEP_S = 1e-4  # the feedback step; the FMUs' internal steps are smaller and their own business
MAX_STEPS = 1_000_000  # duration / step: the run's trace holds a row per step
MAX_WIND_COMPONENTS = 1024  # random wind: sinusoids summed per step (the library uses 32)
MAX_WIND_SCALE = 100.0  # [wind] scale, the Dryden series' factor (1 in the library)
MAX_WIND_SPEED = 100.0  # m/s, [wind] mean, amplitude, std, windspeed_20ft (a category 5 hurricane is about 70)
MAX_CHUNK_SIZE = 64 << 20  # recorder.chunk_size: an MCAP chunk is buffered in memory before it is written
MAX_SEED = 2**63 - 1  # seeds are recorded and handed to numpy and torch as 64-bit integers
MIN_INT, MAX_INT = -2**63, 2**64 - 1  # any integer in a file: 64-bit (larger ones overflow a float or a C int later)
MAX_INT_DIGITS = 4300  # Python's int-string limit: a longer integer cannot even be read (sys.get_int_max_str_digits)
MAX_TIME_S = MAX_DURATION_S  # every other time and period in a file (fault windows, delays, hold_s, ...)
MAX_SUBSTEPS = 100_000  # plant RK4 sub-steps per step (step / internal_step): a step must not run for minutes
# supervision.timeout_cycles: below the E2E profile 2 counter's range (16 values), so that a gap long enough
# to wrap the counter (16 cycles: counter + 0, a repeat; 17: counter + 1, fresh-looking) times out first
MAX_TIMEOUT_CYCLES = 15


@dataclass(frozen=True)
class PlantSection:
    model: str
    spec: PlantSpec  # the plant's description (plant_models/<plant>.py, plant_models.registry)
    fmi_version: int = 3
    parameters: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ControllerSection:
    kind: str
    model: Path | None = None
    parameters: dict[str, Any] = field(default_factory=dict)  # ControllerConfig fields (+ smppi table)
    value: tuple[float, ...] = ()  # constant: the command
    kp: tuple[float, ...] = ()  # pd: u = -kp . e - kd . e_dot (per state: gains on the state error)
    implementation: str = "native"  # SMPPI kinds: "native" (the C library, the default where the plant has a native cost) or "python" (toast_controller.unit, the torch reference)
    native_kernel: str = "avx512"  # [controller.native] kernel: the C rollouts' GEMM (bf16, int8: opt-in, lower precision)
    native_threads: int | str = "auto"  # [controller.native] threads: the C rollouts' worker threads (or "auto")


@dataclass(frozen=True)
class CanSection:
    interface: str = "virtual"
    channel: str | None = None
    coupling: str = "can"  # can: through frames; direct: values copied (the no-quantisation reference)
    realtime: bool = False
    signals: dict[str, str] = field(default_factory=dict)  # "<unit>.<variable>" -> "<Message>.<signal>"


@dataclass(frozen=True)
class SupervisionSection:
    timeout_cycles: int = 10
    max_delta_counter: int = 3
    recovery_frames: int = 3  # consecutive OK frames before a distrusted message is used again
    hold_s: float | None = None  # None: the timeout (timeout_cycles x the input's cycle time)
    safe_action: tuple[float, ...] | None = None  # None: zeros


@dataclass(frozen=True)
class PassSection:
    final_window: float = 1.0
    tolerance: dict[str, float] = field(default_factory=dict)
    max_state_cost_mean: float | None = None
    max_can_errors: int | None = None
    hold_from: float | None = None  # s; summary "steady" (None: half the duration)
    hold_band: float | None = None  # rad on the angle states (None: the first angle state's tolerance)


@dataclass(frozen=True)
class RecorderSection:
    chunk_size: int = 131072
    scene_period: float = 0.05
    flush_period: float = 1.0  # s of simulated time between forced chunk ends


@dataclass(frozen=True)
class Scenario:
    path: Path
    text: str
    name: str
    description: str
    plant: PlantSection
    task: str
    duration: float
    step: float
    seed: int
    initial: dict[str, float]
    controller: ControllerSection
    wind: WindConfig
    can: CanSection
    supervision: SupervisionSection
    faults: tuple[FaultSpec, ...]
    pass_criteria: PassSection
    recorder: RecorderSection
    race: RaceConfig | None = None  # vehicle scenarios: laps, friction preset, reset rule
    db: CanDatabase | None = None  # the DBC the signals were checked against (the plant's)

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.step))

    @property
    def plant_spec(self) -> PlantSpec:
        return self.plant.spec


class _Table:
    """Reads one TOML table, remembering which keys were used, so leftovers are reported."""

    def __init__(self, file: Path, data: dict, prefix: str = ""):
        self.file, self.data, self.prefix, self.used = file, data, prefix, set()

    def error(self, key: str, problem: str) -> UsageError:
        return UsageError(f"{self.file}: {self.prefix}{key}: {problem}")

    def get(self, key: str, kind: str, default: Any = _REQUIRED) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                raise self.error(key, "missing (required)")
            return default
        return _convert(self, key, self.data[key], kind)

    def table(self, key: str) -> "_Table":
        self.used.add(key)
        value = self.data.get(key, {})
        if not isinstance(value, dict):
            raise self.error(key, f"must be a table, got {_type(value)}")
        return _Table(self.file, value, f"{self.prefix}{key}.")

    def finish(self) -> None:
        unknown = [k for k in self.data if k not in self.used]
        if unknown:
            raise self.error(unknown[0], "unknown key" + (f" (known: {', '.join(sorted(self.used))})" if self.used else ""))


def _type(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(v), type(v).__name__)


def _convert(t: _Table, key: str, v: Any, kind: str) -> Any:
    if kind == "str":
        if not isinstance(v, str):
            raise t.error(key, f"must be a string, got {_type(v)}")
        return v
    if kind == "bool":
        if not isinstance(v, bool):
            raise t.error(key, f"must be true or false, got {_type(v)}")
        return v
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise t.error(key, f"must be an integer, got {_type(v)}")
        return v
    if kind == "float":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise t.error(key, f"must be a finite number, got {v!r}" if isinstance(v, float) else f"must be a number, got {_type(v)}")
        return float(v)
    if kind == "floats":
        if not isinstance(v, list):
            raise t.error(key, f"must be an array of numbers, got {_type(v)}")
        return tuple(_convert(t, f"{key}[{i}]", x, "float") for i, x in enumerate(v))
    if kind == "any":
        return v
    raise AssertionError(kind)


def _positive(t: _Table, key: str, v: float) -> float:
    if v <= 0:
        raise t.error(key, f"must be > 0, got {v:g}")
    return v


def _time(t: _Table, key: str, v: float, low: float = 0.0, high: float = MAX_TIME_S) -> float:
    """A time in seconds within [low, high] (a time past an hour-long run is a mistake, and one
    of 1e308 s overflows the step count it is turned into)."""
    if not low <= v <= high:
        raise t.error(key, f"must be {low:g} .. {high:g} s, got {v:g}")
    return v


def _period(t: _Table, key: str, v: float, step: float) -> float:
    """A period the engine counts in steps: a whole number of steps, 1 .. MAX_TIME_S / step of them."""
    if not step <= v <= MAX_TIME_S:
        raise t.error(key, f"must be one step ({step:g} s) .. {MAX_TIME_S:g} s, got {v:g}")
    if abs(v / step - round(v / step)) > 1e-6:
        raise t.error(key, f"must be a whole number of steps of {step:g} s, got {v:g}")
    return v


def resolve(name_or_path: str | Path) -> Path:
    """A scenario name from the library (with or without .toml) or a path to a TOML file."""
    return resolve_toml(name_or_path, LIBRARY, "scenario", "library", "empty")


def resolve_toml(name_or_path: str | Path, folder: Path, what: str, collection: str, empty: str) -> Path:
    """A name of a TOML file in ``folder`` (the shipped ones) or a path to one; the errors name
    ``what`` is looked for and list the ``collection``'s names (``empty`` when there are none)."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or "/" in str(name_or_path):
        if not p.is_file():
            raise UsageError(f"{p}: no such {what} file")
        return p
    candidate = folder / f"{name_or_path}.toml"
    if not candidate.is_file():
        known = ", ".join(sorted(q.stem for q in folder.glob("*.toml")))
        raise UsageError(f"{name_or_path}: no such {what} ({collection}: {known or empty}; or give a .toml path)")
    return candidate


def library() -> list[str]:
    return sorted(q.stem for q in LIBRARY.glob("*.toml"))


def load(name_or_path: str | Path, db: CanDatabase | None = None, *, check_controller: bool = True,
         overrides: dict | None = None) -> Scenario:
    """A checked Scenario from a library name or a file; ``overrides`` (nested tables, as ``toast run
    --set`` builds them) replace the file's keys before the checks."""
    path = resolve(name_or_path)
    text, data = read(path)
    if overrides:
        data = _merge(data, overrides)
    return parse(path, text, data, db, check_controller=check_controller)


def read(path: Path) -> tuple[str, dict]:
    """The file's text and TOML data. Every way a file can fail to be a scenario file (unreadable,
    too large, binary or not UTF-8, not TOML, nested past the parser's recursion) is one
    ``<file>: <problem>`` line."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise UsageError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise UsageError(f"{path}: larger than {MAX_FILE_BYTES} bytes: not a scenario file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text (byte {exc.start}: {raw[exc.start:exc.start + 1]!r}); "
                         "a scenario file is TOML in UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not valid TOML: {exc}") from None
    except ValueError:  # Python's int-string limit (a TOML integer of more than 4300 digits)
        raise UsageError(f"{path}: {long_integer_where(text)}an integer of more than {MAX_INT_DIGITS} digits "
                         f"(integers in a scenario or sweep file are 64-bit: {MIN_INT} .. {MAX_INT})") from None
    except RecursionError:
        raise UsageError(f"{path}: not valid TOML: arrays or tables nested too deeply "
                         f"(at most {MAX_DEPTH} levels)") from None
    return text, data


def long_integer_where(text: str) -> str:
    """``line N: `` of the first run of digits too long for Python's int-string limit in ``text``
    ("" when none is found: the parser's own count was of another notation)."""
    m = re.search(r"[0-9a-fA-F_]{%d,}" % (MAX_INT_DIGITS + 1), text)
    return f"line {text.count(chr(10), 0, m.start()) + 1}: " if m else ""


def digits(value: int) -> int:
    """How many decimal digits ``abs(value)`` has, without converting it to text (which Python
    refuses past 4300 digits)."""
    v = abs(value)
    d = int((v.bit_length() - 1) * math.log10(2)) + 1 if v else 1
    return d + 1 if v >= 10**d else d


def check_integers(path: Path, data: Any, prefix: str = "") -> None:
    """Every integer in ``data`` (TOML data, any depth) within 64 bits; UsageError naming the first
    one's key otherwise. Why: TOML integers have any size (``0x`` + 5000 digits is valid), and one
    that large cannot be printed in an error (Python's int-string limit), recorded as JSON, turned into
    a float or handed to C; every integer key has a limit far inside 64 bits anyway."""
    todo: list[tuple[str, Any]] = [(prefix, data)]
    while todo:
        key, value = todo.pop()
        if isinstance(value, dict):
            todo.extend((f"{key}{'.' if key else ''}{k}", v) for k, v in reversed(list(value.items())))
        elif isinstance(value, list):
            todo.extend((f"{key}[{i}]", v) for i, v in reversed(list(enumerate(value))))
        elif isinstance(value, int) and not isinstance(value, bool) and not MIN_INT <= value <= MAX_INT:
            raise UsageError(f"{path}: {key or '(top)'}: an integer of {digits(value)} digits is out of range "
                             f"(integers are 64-bit: {MIN_INT} .. {MAX_INT})")


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _depth(data: Any) -> int:
    """How deep arrays and tables nest in ``data`` (iterative: the data may be deeper than Python's
    recursion limit allows a recursive walk)."""
    deepest, todo = 0, [(data, 1)]
    while todo:
        value, d = todo.pop()
        if isinstance(value, dict):
            children = value.values()
        elif isinstance(value, list):
            children = value
        else:
            continue
        deepest = max(deepest, d)
        if d <= MAX_DEPTH:
            todo.extend((c, d + 1) for c in children)
    return deepest


def parse(path: Path, text: str, data: dict, db: CanDatabase | None = None, *,
          check_controller: bool = True) -> Scenario:
    """A checked Scenario from a file's TOML data; ``db`` None: the DBC of the plant's description
    (the project's scenarios/dbc/toast.dbc unless the plant brings its own). ``check_controller``
    False skips the [controller] table's model and weight checks (which import torch): for a
    process that does not run the scenario's controller, such as a plant node or a light node."""
    if _depth(data) > MAX_DEPTH:
        raise UsageError(f"{path}: arrays or tables nested too deeply (at most {MAX_DEPTH} levels)")
    check_integers(path, data)
    top = _Table(path, data)
    name = top.get("name", "str", path.stem)
    description = top.get("description", "str", "")

    # -- plant ----------------------------------------------------------------------------------
    pt = top.table("plant")
    model = pt.get("model", "str")
    if model not in registry.plant_names():
        raise pt.error("model", f"unknown plant {model!r} (known: {', '.join(registry.plant_names())})")
    profile = registry.plant(model)
    if db is None:
        db = can_database.load(profile.dbc)
    fmi_version = pt.get("fmi_version", "int", 3)
    if fmi_version not in (2, 3):
        raise pt.error("fmi_version", f"must be 2 or 3, got {fmi_version}")
    params_t = pt.table("parameters")
    parameters = {k: params_t.get(k, "float") for k in list(params_t.data)}
    fmu_vars = {v["name"]: v for v in profile.fmu_variables() if v.get("causality") == "parameter"}
    for k, v in parameters.items():
        _check_fmu_parameter(params_t, k, k, v, fmu_vars, model)
    pt.finish()
    plant = PlantSection(model, profile, fmi_version, parameters)

    task = top.get("task", "str")
    if task not in registry.all_tasks():
        raise top.error("task", f"unknown task {task!r} (known: {', '.join(registry.all_tasks())})")
    if task not in profile.tasks:
        raise top.error("task", f"the {model} has no task {task!r} (its tasks: {', '.join(profile.tasks)})")
    duration = _positive(top, "duration", top.get("duration", "float"))
    if duration > MAX_DURATION_S:
        raise top.error("duration", f"must be <= {MAX_DURATION_S:g} s, got {duration:g}")
    step = _positive(top, "step", top.get("step", "float", 0.01))
    if step < MIN_STEP_S:
        raise top.error("step", f"must be >= {MIN_STEP_S:g} s, got {step:g}")
    if step > duration:
        raise top.error("step", f"must be <= the duration ({duration:g} s), got {step:g}")
    if abs(duration / step - round(duration / step)) > 1e-6:
        raise top.error("duration", f"must be a whole number of steps of {step:g} s, got {duration:g}")
    if round(duration / step) > MAX_STEPS:
        raise top.error("duration", f"{duration:g} s in steps of {step:g} s is {round(duration / step)} steps, "
                                    f"more than {MAX_STEPS}")
    _check_substeps(params_t if "internal_step" in parameters else top, step, parameters, fmu_vars)
    seed = top.get("seed", "int", 0)
    if seed < 0:
        raise top.error("seed", f"must be >= 0, got {seed}")
    if seed > MAX_SEED:
        raise top.error("seed", f"must be <= 2**63-1, got {seed}")

    it = top.table("initial")
    initial = {}
    for k in list(it.data):
        if k not in profile.states:
            raise it.error(k, f"not a state of the {model} (states: {', '.join(profile.states)})")
        initial[k] = it.get(k, "float")
        _check_fmu_parameter(it, k, f"{k}0", initial[k], fmu_vars, model)
    it.finish()

    # -- controller ---------------------------------------------------------------------------
    ct = top.table("controller")
    kind = ct.get("kind", "str")
    if kind not in CONTROLLERS:
        raise ct.error("kind", f"unknown controller {kind!r} (known: {', '.join(CONTROLLERS)})")
    model_file = ct.get("model", "str", None)
    model_path = None
    if model_file is not None:
        model_path = (path.parent / model_file).resolve()
        if not model_path.is_file():
            raise ct.error("model", f"model file {model_file!r} not found (looked for {model_path})")
    cparams = ct.table("parameters")
    controller_parameters = {k: cparams.get(k, "any") for k in list(cparams.data)}
    value = ct.get("value", "floats", ())
    kp = ct.get("kp", "floats", ())
    implementation = ct.get("implementation", "str", None)
    if implementation is None:  # the C controller wherever it can run this plant, else the torch unit
        from toast_controller.native import native_supported

        implementation = "native" if native_supported(profile) else "python"
    if implementation not in IMPLEMENTATIONS:
        raise ct.error("implementation", f"unknown implementation {implementation!r} (known: "
                                         f"{', '.join(IMPLEMENTATIONS)})")
    nt = ct.table("native")
    native_kernel = nt.get("kernel", "str", "avx512")
    from toast_controller.native import KERNELS  # the C library's kernels (no library load, no torch)

    if native_kernel not in KERNELS:
        raise nt.error("kernel", f"unknown kernel {native_kernel!r} (known: {', '.join(KERNELS)})")
    native_threads = nt.get("threads", "any", "auto")
    if native_threads != "auto" and (isinstance(native_threads, bool) or not isinstance(native_threads, int)
                                     or not 1 <= native_threads <= 64):
        raise nt.error("threads", f"must be 1 to 64 or \"auto\", got {native_threads!r}")
    if nt.data and implementation != "native":
        raise nt.error(next(iter(nt.data)), "only for implementation = \"native\"")
    nt.finish()
    ct.finish()
    controller = ControllerSection(kind, model_path, controller_parameters, value, kp, implementation,
                                   native_kernel, native_threads)

    # -- wind -------------------------------------------------------------------------------
    wt = top.table("wind")
    profile_name = wt.get("profile", "str", "none")
    if profile_name not in WIND_PROFILES:
        raise wt.error("profile", f"unknown wind profile {profile_name!r} (known: {', '.join(WIND_PROFILES)})")
    wkw: dict[str, Any] = {"profile": profile_name}
    for f in fields(WindConfig):
        if f.name == "profile" or f.name not in wt.data:
            continue
        if f.name == "band":
            band = wt.get("band", "floats")
            if len(band) != 2 or not 0 <= band[0] < band[1]:
                raise wt.error("band", f"must be [low_hz, high_hz] with 0 <= low < high, got {list(band)}")
            wkw["band"] = band
        elif f.name in ("components", "severity"):
            wkw[f.name] = wt.get(f.name, "int")
        else:
            wkw[f.name] = wt.get(f.name, "float")
    wt.finish()
    if not 1 <= wkw.get("severity", 3) <= 7:
        raise wt.error("severity", f"must be 1..7, got {wkw['severity']}")
    if not 1 <= wkw.get("components", 1) <= MAX_WIND_COMPONENTS:
        raise wt.error("components", f"must be 1..{MAX_WIND_COMPONENTS}, got {wkw['components']}")
    for key in ("mean", "amplitude", "std", "windspeed_20ft"):  # a speed of 1e308 m/s makes the plant's states NaN
        if key in wkw and not abs(wkw[key]) <= MAX_WIND_SPEED:
            raise wt.error(key, f"must be within +-{MAX_WIND_SPEED:g} m/s, got {wkw[key]:g}")
    if not abs(wkw.get("scale", 1.0)) <= MAX_WIND_SCALE:
        raise wt.error("scale", f"must be within +-{MAX_WIND_SCALE:g}, got {wkw['scale']:g}")
    nyquist = 0.5 / step  # the wind is sampled once a step: a faster one aliases (and sin(2 pi 1e308 t) is NaN)
    for key, value in (("frequency", wkw.get("frequency", 0.0)), ("band", wkw.get("band", (0.0, 0.0))[1])):
        if not abs(value) <= nyquist:
            raise wt.error(key, f"must be within +-{nyquist:g} Hz (half the step rate), got {value:g}")
    wind = WindConfig(**wkw)

    # -- CAN ----------------------------------------------------------------------------------
    cant = top.table("can")
    interface = cant.get("interface", "str", "virtual")
    if interface not in INTERFACES:
        raise cant.error("interface", f"unknown CAN interface {interface!r} (known: {', '.join(INTERFACES)})")
    channel = cant.get("channel", "str", None)
    coupling = cant.get("coupling", "str", "can")
    if coupling not in COUPLINGS:
        raise cant.error("coupling", f"must be one of {', '.join(COUPLINGS)}, got {coupling!r}")
    realtime = cant.get("realtime", "bool", False)
    st = cant.table("signals")
    signals = dict(profile.default_signals)
    if st.data:
        signals = {}
        for k in list(st.data):
            signals[k] = st.get(k, "str")
    _check_signals(st, signals, profile, db)
    cant.finish()
    can = CanSection(interface, channel, coupling, realtime, signals)

    sv = top.table("supervision")
    timeout_cycles = sv.get("timeout_cycles", "int", 10)
    if not 1 <= timeout_cycles <= MAX_TIMEOUT_CYCLES:
        raise sv.error("timeout_cycles", f"must be 1..{MAX_TIMEOUT_CYCLES} (below the 16 values of the E2E "
                                         f"counter, or a gap of 16 frames would look fresh), got {timeout_cycles}")
    max_delta = sv.get("max_delta_counter", "int", 3)
    if not 1 <= max_delta <= 14:
        raise sv.error("max_delta_counter", f"must be 1..14, got {max_delta}")
    recovery_frames = sv.get("recovery_frames", "int", 3)
    if not 1 <= recovery_frames <= 1000:
        raise sv.error("recovery_frames", f"must be 1..1000, got {recovery_frames}")
    hold_s = sv.get("hold_s", "float", None)
    if hold_s is not None:
        _time(sv, "hold_s", hold_s)
    safe = sv.get("safe_action", "floats", None)
    if safe is not None and len(safe) != len(profile.actions):
        raise sv.error("safe_action", f"needs {len(profile.actions)} number(s) ({', '.join(profile.actions)}), got {len(safe)}")
    sv.finish()
    supervision = SupervisionSection(timeout_cycles, max_delta, recovery_frames, hold_s, safe)

    # -- faults ----------------------------------------------------------------------------
    top.used.add("faults")
    raw_faults = data.get("faults", [])
    if not isinstance(raw_faults, list):
        raise top.error("faults", f"must be an array of tables ([[faults]]), got {_type(raw_faults)}")
    sent = sorted({target.partition(".")[0] for var, target in signals.items()
                   if db.by_name[target.partition(".")[0]].sender == UNIT_NODES[var.partition(".")[0]]})
    faults = tuple(_fault(_Table(path, f, f"faults[{i}].") if isinstance(f, dict) else None, i, path, db, duration,
                          step, sent) for i, f in enumerate(raw_faults))

    # -- pass criteria, recorder ----------------------------------------------------------------
    ps = top.table("pass")
    final_window = _positive(ps, "final_window", ps.get("final_window", "float", 1.0))
    if final_window > duration:
        raise ps.error("final_window", f"{final_window:g} s is longer than the run ({duration:g} s)")
    tt = ps.table("tolerance")
    tolerance = dict(profile.default_tolerance)
    for k in list(tt.data):
        if k not in profile.states:
            raise tt.error(k, f"not a state of the {model} (states: {', '.join(profile.states)})")
        tolerance[k] = _positive(tt, k, tt.get(k, "float"))
    max_cost = ps.get("max_state_cost_mean", "float", None)
    max_can = ps.get("max_can_errors", "int", None)
    hold_from = ps.get("hold_from", "float", None)
    if hold_from is not None and not 0 <= hold_from < duration:
        raise ps.error("hold_from", f"must be in [0, duration = {duration:g}) s, got {hold_from:g}")
    hold_band = ps.get("hold_band", "float", None)
    if hold_band is not None:
        _positive(ps, "hold_band", hold_band)
    ps.finish()
    pass_criteria = PassSection(final_window, tolerance, max_cost, max_can, hold_from, hold_band)

    rt = top.table("recorder")
    chunk_size = rt.get("chunk_size", "int", 131072)
    if not 1024 <= chunk_size <= MAX_CHUNK_SIZE:
        raise rt.error("chunk_size", f"must be 1024..{MAX_CHUNK_SIZE} bytes, got {chunk_size}")
    scene_period = _period(rt, "scene_period", rt.get("scene_period", "float", 0.05), step)
    flush_period = _period(rt, "flush_period", rt.get("flush_period", "float", 1.0), step)
    rt.finish()
    race = _race(top, task)
    if race is not None and wind.profile != "none":
        raise wt.error("profile", f"the {model} has no wind input; use profile = \"none\"")
    top.finish()
    scenario = Scenario(path, text, name, description, plant, task, duration, step, seed, initial, controller, wind,
                        can, supervision, faults, pass_criteria, RecorderSection(chunk_size, scene_period, flush_period),
                        race, db)
    if check_controller:
        controller_section.check(scenario, kind)
    return scenario


def with_controller(sc: Scenario, kind: str) -> Scenario:
    """The scenario run with another controller kind (``--controller``), checked as at load."""
    if kind == sc.controller.kind:
        return sc
    if kind not in CONTROLLERS:
        raise UsageError(f"--controller: unknown controller {kind!r} (known: {', '.join(CONTROLLERS)})")
    out = replace(sc, controller=replace(sc.controller, kind=kind))
    try:
        controller_section.check(out, kind)
    except UsageError as exc:
        raise UsageError(f"--controller {kind}: {exc}") from None
    return out


def _race(top: _Table, task: str) -> RaceConfig | None:
    """The ``[race]`` table: required for the race task, refused for the others."""
    if task != "race":
        if "race" in top.data:
            top.used.add("race")
            raise top.error("race", f"only the race task has a [race] table (this scenario's task is {task!r})")
        return None
    rt = top.table("race")
    kw: dict[str, Any] = {}
    for key, kind in (("preset", "str"), ("laps", "int"), ("direction", "str"), ("v_ref_kmh", "float"),
                      ("start_speed", "float"), ("reset_on_departure", "bool"), ("departure_offset", "float")):
        if key in rt.data:
            kw[key] = rt.get(key, kind)
    rt.finish()
    try:
        return RaceConfig(**kw)
    except ValueError as exc:
        msg = str(exc)
        key = next((k for k in kw if msg.startswith(k)), None)
        if key is None:  # the preset check names the preset, not the key
            key = "preset"
        raise rt.error(key, msg) from None


def _check_fmu_parameter(t: _Table, key: str, name: str, value: float, fmu_vars: dict[str, dict], model: str) -> None:
    """A plant parameter (or an initial state's ``<state>0``) the FMU has, within its declared bounds."""
    var = fmu_vars.get(name)
    if var is None:
        raise t.error(key, f"the {model} FMU has no parameter {name!r} (parameters: {', '.join(sorted(fmu_vars))})")
    if var.get("type", "Float64") != "Float64":
        raise t.error(key, f"{name} is a {var['type']} parameter; scenario files set Float64 parameters only")
    if var.get("positive") and not value > 0:
        raise t.error(key, f"must be > 0, got {value:g}")
    if "min" in var and value < var["min"]:
        raise t.error(key, f"must be >= {var['min']:g}, got {value:g}")
    if "max" in var and value > var["max"]:
        raise t.error(key, f"must be <= {var['max']:g}, got {value:g}")


def _check_substeps(t: _Table, step: float, parameters: dict[str, float], fmu_vars: dict[str, dict]) -> None:
    """The plant's RK4 sub-steps per step (ceil(step / internal_step), the FMU's split) at most
    MAX_SUBSTEPS: a step runs inside one C call the run cannot interrupt, so it must stay short.
    ``t``: the [plant.parameters] table when it sets internal_step (the key named), else the top."""
    var = fmu_vars.get("internal_step")
    if var is None:
        return
    internal = parameters.get("internal_step", var.get("start", 1e-3))
    substeps = math.ceil(step / internal - 1e-9)
    if substeps > MAX_SUBSTEPS:
        key = "internal_step" if "internal_step" in parameters else "step"
        raise t.error(key, f"a step of {step:g} s in RK4 sub-steps of internal_step = {internal:g} s is {substeps} "
                           f"sub-steps, more than {MAX_SUBSTEPS} (internal_step >= step / {MAX_SUBSTEPS})")


def _check_signals(t: _Table, signals: dict[str, str], profile: PlantSpec, db: CanDatabase) -> None:
    """Every signal names a DBC signal and a variable of its unit on the right side: a message the
    unit's DBC node sends carries one of the unit's outputs, any other one of its inputs; every
    controller input and output and every plant actuator and state has a signal."""
    io = {"plant": plant_io(profile), "controller": controller_io(profile)}
    for var, target in signals.items():
        unit, _, variable = var.partition(".")
        if unit not in ("plant", "controller") or not variable:
            raise t.error(var, "must be '<unit>.<variable>' with unit plant or controller")
        msg_name, _, sig_name = target.partition(".")
        if msg_name not in db.by_name:
            raise t.error(var, f"no message {msg_name!r} in {db.path.name}")
        spec = db.by_name[msg_name]
        if sig_name not in spec.signals:
            raise t.error(var, f"message {msg_name} has no signal {sig_name!r} (signals: {', '.join(spec.signals)})")
        inputs, outputs = io[unit]
        if variable not in inputs + outputs:
            raise t.error(var, f"the {unit} has no variable {variable!r} "
                               f"(inputs {', '.join(inputs)}; outputs {', '.join(outputs)})")
        if spec.sender == UNIT_NODES[unit] and variable not in outputs:
            raise t.error(var, f"{msg_name} is sent by the {unit}, but {variable!r} is not one of its outputs "
                               f"({', '.join(outputs)})")
        if spec.sender != UNIT_NODES[unit] and variable not in inputs:
            raise t.error(var, f"the {unit} receives {msg_name}, but {variable!r} is not one of its inputs "
                               f"({', '.join(inputs)})")
    sent: dict[str, set[str]] = {}
    for var, target in signals.items():
        unit, msg_name, sig_name = var.partition(".")[0], *target.split(".", 1)
        if db.by_name[msg_name].sender == UNIT_NODES[unit]:
            sent.setdefault(msg_name, set()).add(sig_name)
    for msg_name, mapped in sorted(sent.items()):
        missing = sorted(set(db.by_name[msg_name].signals) - mapped)
        if missing:
            raise t.error(msg_name, f"the message is sent, but its signals {missing} have no unit variable mapped")
    for v in profile.states:
        if f"controller.{v}" not in signals:
            raise t.error(f"controller.{v}", "missing: every controller input needs a signal")
    for v in profile.actions:
        if f"controller.{v}" not in signals:
            raise t.error(f"controller.{v}", "missing: every controller output needs a signal")
        if f"plant.{v}" not in signals:
            raise t.error(f"plant.{v}", "missing: every plant actuator input needs a signal")
    for v in profile.states:
        if f"plant.{v}" not in signals:
            raise t.error(f"plant.{v}", "missing: every plant state output the controller reads needs a signal")


def _fault(t: _Table | None, i: int, path: Path, db: CanDatabase, duration: float, step: float,
           sent: list[str]) -> FaultSpec:
    """One [[faults]] entry, refused when it could never act: a message no unit sends, a window
    that starts after the run's last step or holds no step time, an override value the frame
    cannot carry."""
    if t is None:
        raise UsageError(f"{path}: faults[{i}]: must be a table")
    kind = t.get("kind", "str")
    if kind not in FAULT_KINDS:
        raise t.error("kind", f"unknown fault {kind!r} (known: {', '.join(FAULT_KINDS)})")
    start = t.get("start", "float", 0.0)
    end = t.get("end", "float", math.inf)
    if start < 0:
        raise t.error("start", f"must be >= 0, got {start:g}")
    if end <= start:
        raise t.error("end", f"window must satisfy 0 <= start < end, got [{start:g}, {end:g})")
    # a fault acts at the step times k*step (k < steps) inside [start, end) (FaultSpec.active)
    steps = int(round(duration / step))
    # start first compared with the duration: a start of 1e308 s would overflow the step count below
    first = max(0, math.ceil((start - 1e-9) / step - 1e-9)) if start < duration else steps
    if start >= duration - 1e-9 or first >= steps:
        raise t.error("start", f"{start:g} s is not before the run's last step ({(steps - 1) * step:g} s; duration "
                               f"{duration:g} s): the fault could never act")
    if first * step >= end - 1e-9:
        raise t.error("end", f"window [{start:g}, {end:g}) s contains no step time (steps every {step:g} s, the next "
                             f"at {first * step:g} s): the fault could never act")
    kw: dict[str, Any] = {"kind": kind, "start": start, "end": end}
    if kind == "silence":
        sender = t.get("sender", "str")
        if sender not in ("plant", "controller"):
            raise t.error("sender", f"must be plant or controller, got {sender!r}")
        kw["sender"] = sender
    else:
        message = t.get("message", "str")
        if message not in db.by_name:
            raise t.error("message", f"no message {message!r} in {db.path.name} (messages: {', '.join(sorted(db.by_name))})")
        if message not in sent:
            raise t.error("message", f"{message} is not sent in this scenario (its units send {', '.join(sent)}): "
                                     "the fault could never act")
        kw["message"] = message
    if kind == "drop":
        rate = t.get("rate", "float", 1.0)
        if not 0 < rate <= 1:
            raise t.error("rate", f"must be in (0, 1], got {rate:g}")
        kw["rate"] = rate
    if kind == "delay":
        kw["delay"] = _time(t, "delay", _positive(t, "delay", t.get("delay", "float")))
    if kind == "override":
        signal = t.get("signal", "str")
        if signal not in db.by_name[kw["message"]].signals:
            raise t.error("signal", f"message {kw['message']} has no signal {signal!r}")
        kw["signal"] = signal
        value = t.get("value", "float")
        lo, hi = db.encodable_range(kw["message"], signal)
        if not lo <= value <= hi:
            sig = db.by_name[kw["message"]].signals[signal]
            raise t.error("value", f"{value:g} cannot be encoded in {kw['message']}.{signal} (DBC range "
                                   f"[{sig.minimum:g}, {sig.maximum:g}] {sig.unit}, the frame carries [{lo:g}, {hi:g}]; "
                                   "a value outside the DBC range but inside the frame's is sent, for out_of_range)")
        kw["value"] = value
    t.finish()
    return FaultSpec(**kw)
