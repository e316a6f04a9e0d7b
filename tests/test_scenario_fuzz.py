"""Fuzzing the scenario loader (issue 13): random bytes, random TOML-ish text and mutations of the
shipped library files go through ``scenario_file.load`` and ``scenario_file.parse``; the only
exception allowed out is the validation error (UsageError, one line).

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
