"""Fuzzing the scenario loader (issue 13): random bytes, random TOML-ish text and mutations of the
shipped library files go through ``scenario_file.load`` and ``scenario_file.parse``; the only
exception allowed out is the validation error (UsageError, one line). Issue 25 added ``--set``
values and sweep files with numbers of every magnitude (1e-300 .. 1e308, subnormals, 4000-5000
digit and hex integers), where an accepted scenario must also be runnable as the engine derives
it (periods in whole steps, fault windows, sub-steps, the supervision timeout, JSON overrides).

Bounded and reproducible for CI: hypothesis derandomized (the same examples on every run), a fixed
number of examples per test and a per-example deadline; about 15 s in all on one core.
``TOAST_FUZZ_SCALE=N`` multiplies the number of examples (the long runs in docs/engine.md).
"""
from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from scenarios import scenario_file  # noqa: E402
from scenarios.errors import UsageError  # noqa: E402

LIBRARY = sorted(scenario_file.LIBRARY.glob("*.toml"))
TEXTS = [p.read_bytes() for p in LIBRARY]
SCALE = int(os.environ.get("TOAST_FUZZ_SCALE", "1"))
# deadline: a hang, not a slow example; the first examples load torch and a model, which took 6.5 s
# on a loaded 2-core machine (a 5 s deadline made the long run flaky)
FUZZ = settings(derandomize=True, deadline=60_000, database=None, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _load_bytes(tmp: Path, data: bytes) -> None:
    """``load`` on a file holding ``data``: a Scenario or a one-line UsageError, nothing else."""
    path = tmp / "fuzz.toml"
    path.write_bytes(data)
    try:
        scenario_file.load(path)
    except UsageError as exc:
        assert str(exc).isprintable() and str(exc).startswith(f"{path}: "), str(exc)


def _parse_data(data: dict) -> None:
    path = LIBRARY[0]
    try:
        scenario_file.parse(path, "", data)
    except UsageError as exc:
        assert str(exc).isprintable(), str(exc)


@pytest.fixture(scope="module")
def tmp(tmp_path_factory) -> Path:
    """A folder whose models/ is the library's, so mutated files find their trained models."""
    d = tmp_path_factory.mktemp("fuzz")
    (d / "models").symlink_to(scenario_file.LIBRARY / "models")
    return d


@settings(FUZZ, max_examples=300 * SCALE)
@given(data=st.binary(max_size=400))
def test_random_bytes(tmp, data):
    _load_bytes(tmp, data)


# -- mutations of the library files (bytes: cut, insert, flip, duplicate) ----------------------
_TOKENS = [b"=", b"[", b"]", b"[[", b"]]", b"{", b"}", b'"', b"'", b"\n", b",", b".", b"0", b"-1", b"1e300",
           b"5e-324", b"nan", b"inf", b"-inf", b"true", b"1e6", b"100000000000000000000", b"\x00", b"\xff",
           b'"\\u0000"', b"0x7fffffffffffffff", b"[]", b"{}", b'"x"', b"1979-05-27T07:32:00Z", b"#"]


@st.composite
def mutated_library_file(draw) -> bytes:
    data = bytearray(draw(st.sampled_from(TEXTS)))
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(("insert", "delete", "replace", "flip", "duplicate")))
        i = draw(st.integers(0, len(data)))
        if op == "insert":
            data[i:i] = draw(st.sampled_from(_TOKENS) | st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del data[i:i + draw(st.integers(1, 40))]
        elif op == "replace":
            data[i:i + draw(st.integers(1, 8))] = draw(st.sampled_from(_TOKENS))
        elif op == "flip" and i < len(data):
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "duplicate":
            j = draw(st.integers(i, min(len(data), i + 200)))
            data[j:j] = data[i:j]
    return bytes(data)


@settings(FUZZ, max_examples=400 * SCALE)
@given(data=mutated_library_file())
def test_mutated_library_files(tmp, data):
    _load_bytes(tmp, data)


# -- parse over TOML data: library files with values and tables swapped --------------------------
_VALUES = (st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True, allow_infinity=True)
           | st.text(max_size=12) | st.sampled_from([5e-324, 1e300, 1e6, 1e20, 10**20, 0, -1, 1e11, 10**11]))
_TOML_VALUES = st.recursive(_VALUES.filter(lambda v: v is not None),
                            lambda children: st.lists(children, max_size=4)
                            | st.dictionaries(st.text(max_size=8), children, max_size=4), max_leaves=12)


def _paths(d: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for k, v in d.items():
        out.append(prefix + (k,))
        if isinstance(v, dict):
            out.extend(_paths(v, prefix + (k,)))
    return out


# documented keys a library file may lack (docs/engine.md "Scenario files"), added with edge values
_KNOWN_KEYS = [((), k) for k in ("step", "duration", "seed", "task")] \
    + [(("plant",), k) for k in ("fmi_version", "model")] \
    + [(("wind",), k) for k in ("profile", "mean", "amplitude", "frequency", "phase", "std", "band", "components",
                                "windspeed_20ft", "severity", "scale")] \
    + [(("can",), k) for k in ("interface", "channel", "coupling", "realtime")] \
    + [(("supervision",), k) for k in ("timeout_cycles", "max_delta_counter", "recovery_frames", "hold_s",
                                       "safe_action")] \
    + [(("pass",), k) for k in ("final_window", "max_state_cost_mean", "max_can_errors", "hold_from", "hold_band")] \
    + [(("recorder",), k) for k in ("chunk_size", "scene_period", "flush_period")] \
    + [(("controller", "parameters"), k) for k in ("Q", "R", "dt_mpc", "low_gain", "high_gain")] \
    + [(("race",), k) for k in ("laps", "preset", "v_ref_kmh", "start_speed", "departure_offset")]
_WORDS = st.sampled_from(["drop", "delay", "corrupt_crc", "freeze_counter", "silence", "override", "plant",
                          "controller", "PendulumState", "PendulumCmd", "random", "dryden", "direct", "virtual"])
_FAULT = st.dictionaries(st.sampled_from(["kind", "start", "end", "sender", "message", "rate", "delay", "signal",
                                          "value"]), _VALUES.filter(lambda v: v is not None) | _WORDS, max_size=7)


@st.composite
def mutated_library_data(draw) -> dict:
    data = tomllib.loads(draw(st.sampled_from(TEXTS)).decode())
    keys = _paths(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(("set", "pop", "add", "add", "faults")))
        if op == "faults":
            data["faults"] = draw(st.lists(_FAULT, max_size=2))
            continue
        if op == "add":
            where, key = draw(st.sampled_from(_KNOWN_KEYS))
            path = (*where, key)
        else:
            path = draw(st.sampled_from(keys))
        table = data
        for k in path[:-1]:
            table = table.setdefault(k, {}) if isinstance(table, dict) else None
            if not isinstance(table, dict):
                break
        else:
            if op == "pop":
                table.pop(path[-1], None)
            else:
                table[path[-1]] = draw(_TOML_VALUES | _WORDS)
    return data


@settings(FUZZ, max_examples=400 * SCALE)
@given(data=mutated_library_data())
def test_parse_on_mutated_library_data(data):
    _parse_data(data)


# -- numbers of every magnitude through `--set` and through sweep files (issue 25) ------------------
# Values that passed the loader crashed the run later (scene_period = 1e-300, a fault starting at 1e308,
# timeout_cycles of 400 digits) and integers past Python's int-string limit (4300 digits) escaped as
# ValueError. Each example: KEY=VALUE as `toast run --set` reads it, then the loader; or a sweep file
# whose numbers are drawn the same way. The only exception allowed out is the one-line UsageError.
FAST = settings(FUZZ, deadline=None)
_EDGE_FLOATS = [1e-300, -1e-300, 5e-324, 2.2250738585072014e-308, 1e308, -1e308, 1.7976931348623157e308, 0.0, -0.0,
                1e-9, 1e-6, 0.01, 3600.0, 3600.0000001, 1e20, 4294968296.0]
_EDGE_INTS = [0, -1, 1, 15, 16, 20, 1000, 1001, 10**6, 10**6 + 1, 10**9, 2**31, 2**32 + 1000, 2**63 - 1, 2**63,
              2**64, -2**63 - 1]


def _float_text(x: float) -> str:
    return repr(x)  # Python's repr is TOML too: 1e-300, 1e+308, inf, -inf, nan, 5e-324


_NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(_float_text),
    st.sampled_from(_EDGE_FLOATS).map(_float_text),
    st.builds(lambda m, e: _float_text(m * 10.0 ** e), st.floats(-9.99, 9.99), st.integers(-308, 308)),
    st.sampled_from(_EDGE_INTS).map(str),
    st.integers(-2**70, 2**70).map(str),
    st.integers(4000, 5000).map(lambda n: "9" * n),  # past the int-string limit from 4301 digits on
    st.integers(300, 5000).map(lambda n: "0x" + "f" * n),  # hex: read whatever its size
    st.integers(1, 500).map(lambda n: "-" + "1" * n),
)
_SET_VALUE = st.one_of(_NUMBER_TEXT, st.lists(_NUMBER_TEXT, min_size=1, max_size=3).map(lambda v: f"[{', '.join(v)}]"))
_SET_KEYS = [".".join((*where, key)) for where, key in _KNOWN_KEYS if where != ("race",)] + [
    "plant.parameters.internal_step", "plant.parameters.m", "initial.theta", "supervision.timeout_cycles",
    "recorder.scene_period", "recorder.flush_period", "wind.frequency", "wind.components"]
_SMPPI_KEYS = ["controller.parameters.smppi.num_samples", "controller.parameters.smppi.horizon",
               "controller.parameters.smppi.temperature", "controller.parameters.dt_mpc"]
_FAULT_TEXT = st.builds(lambda kind, f, v: f'[{{kind="{kind}",message="PendulumState",{f}={v}}}]',
                        st.sampled_from(["drop", "delay", "freeze_counter"]), st.sampled_from(["start", "end", "delay"]),
                        _NUMBER_TEXT)


def _set_and_load(path: Path, items: list[str]) -> None:
    """What `toast run PATH --set ITEM...` does before it runs: the --set parsing, then the loader."""
    from scenarios.cli.run import _set

    overrides: dict = {}
    try:
        for item in items:
            _set(overrides, item)
        sc = scenario_file.load(path, overrides=overrides)
    except UsageError as exc:
        assert str(exc).isprintable() and "\n" not in str(exc), str(exc)
        return
    _runnable(sc, overrides)


def _runnable(sc: scenario_file.Scenario, overrides: dict) -> None:
    """What the run derives from an accepted scenario can be derived: the periods in whole steps (the
    engine divides by them), fault windows inside the run, a step's RK4 sub-steps bounded, the
    supervision timeout inside the E2E counter's range, the overrides recordable as JSON, SMPPI's K."""
    import json
    import math

    h = sc.step
    for period in (sc.recorder.scene_period, sc.recorder.flush_period):
        assert 1 <= int(round(period / h)) <= scenario_file.MAX_TIME_S / h + 1, period
    for f in sc.faults:
        assert 0 <= f.start < sc.duration and f.end > f.start and 0 <= f.delay <= scenario_file.MAX_TIME_S, f
        math.ceil(f.start / h)  # no overflow
    internal = sc.plant.parameters.get("internal_step", 1e-3)
    assert math.ceil(h / internal - 1e-9) <= scenario_file.MAX_SUBSTEPS
    assert 1 <= sc.supervision.timeout_cycles <= 15
    assert float(sc.supervision.timeout_cycles) * 0.01 < 1.0
    json.dumps(overrides)  # the run records them as metadata
    smppi = sc.controller.parameters.get("smppi", {})
    for key, limit in (("num_samples", 10**6), ("horizon", 1000)):
        if isinstance(smppi, dict) and key in smppi:
            assert 1 <= smppi[key] <= limit


@pytest.fixture(scope="module")
def pd_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("fuzz_set") / "pd.toml"
    p.write_text('task = "swing_up"\nduration = 0.5\n[plant]\nmodel = "pendulum"\n[controller]\nkind = "pd"\n'
                 'kp = [20.0, 4.0]\n[wind]\nprofile = "sinusoidal"\namplitude = 2.0\n[pass]\nfinal_window = 0.2\n')
    return p


@settings(FAST, max_examples=250 * SCALE)
@given(items=st.lists(st.one_of(st.tuples(st.sampled_from(_SET_KEYS), _SET_VALUE).map(lambda kv: "=".join(kv)),
                                _FAULT_TEXT.map(lambda f: f"faults={f}")), min_size=1, max_size=3))
def test_set_values_of_every_magnitude(pd_file, items):
    _set_and_load(pd_file, items)


@settings(FAST, max_examples=120 * SCALE)
@given(key=st.sampled_from(_SMPPI_KEYS), value=_NUMBER_TEXT)
def test_smppi_set_values_of_every_magnitude(key, value):
    _set_and_load(scenario_file.resolve("pendulum_swingup_random_wind"), [f"{key}={value}"])


@st.composite
def sweep_file_text(draw) -> str:
    """A sweep file over the library's pd-free pendulum scenario whose numbers are drawn from every magnitude."""
    num = _NUMBER_TEXT
    lines = ['scenarios = ["pendulum_swingup_sine_wind"]']
    if draw(st.booleans()):
        lines.append(f"seeds = [{', '.join(draw(st.lists(num, min_size=1, max_size=3)))}]")
    elif draw(st.booleans()):
        lines.append(f"seeds = {{start = {draw(num)}, count = {draw(num)}}}")
    if draw(st.booleans()):
        lines.append(f"duration = {draw(num)}")
    if draw(st.booleans()):
        lines.append("[grid]")
        for key in draw(st.lists(st.sampled_from(_SET_KEYS), min_size=1, max_size=3, unique=True)):
            lines.append(f'"{key}" = [{", ".join(draw(st.lists(num, min_size=1, max_size=4)))}]')
    if draw(st.booleans()):
        lines += ["[start]", f"count = {draw(num)}", f"seed = {draw(num)}", f"theta = [{draw(num)}, {draw(num)}]"]
    return "\n".join(lines) + "\n"


@settings(FAST, max_examples=200 * SCALE)
@given(text=sweep_file_text())
def test_sweep_files_with_numbers_of_every_magnitude(tmp, text):
    from scenarios.sweep import spec as sweep_spec

    path = tmp / "sweep_fuzz.toml"
    path.write_text(text)
    try:
        sweep_spec.load(path)
    except UsageError as exc:
        assert str(exc).isprintable() and str(exc).startswith(f"{path}: "), str(exc)
