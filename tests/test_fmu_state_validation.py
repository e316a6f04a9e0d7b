"""Serialized FMU states are untrusted input: fmi3DeserializeFMUState / fmi2DeSerializeFMUstate
validate everything they restore and refuse a bad state with an error status and a message.

Each case serializes a real state through fmpy, patches bytes of it (a count field of the
Vehicle, the internal RK4 step to NaN, a state to NaN, a stray byte without repairing the
checksum), then deserializes, restores it and steps. Before the fix the patched count made the
Vehicle segfault in doStep and a NaN internal step made every model hang in doStep, so each case
runs in a subprocess with a timeout: a crash or hang fails the test instead of killing pytest.

The serialized layout is the layer's (fmu_src/common/fmu_instance.c: the snapshot followed by a
CRC-32 trailer seeded with the instantiation token). The cases find fields by value (a marker
value set through the API, located in the bytes), not by hard-coded offsets, and, where the
trailer is present, recompute it after patching, so they test the structural checks behind the
checksum as well as the checksum itself."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from plant_models import fmu_build

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 30
VERSIONS = (3, 2)
MODELS = ("Pendulum", "Cartpole", "Vehicle")

# The child: prints one JSON line {"result": ..., "errors": [...]}.
#   result "refused": deserialization returned an error (the fix)
#   result "step_error": the state was accepted, the step then failed cleanly
#   result "accepted": the state was accepted and the step succeeded
CHILD = textwrap.dedent(r"""
    import json, math, struct, sys, zlib
    from fmpy.fmi1 import FMICallException
    from plant_models.fmu_sim import FmuRunner

    model, version, case = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    H = 0.01
    MARK_D = 0.000987654321          # a double no other field holds
    MARK_I = 0x13572468              # an Int32 no other field holds

    def set_int(fmu, name, value):
        (fmu.fmu.setInt32 if version == 3 else fmu.fmu.setInteger)([fmu.vr[name]], [value])

    def blob_of(fmu):
        state = fmu.fmu.getFMUState()
        blob = bytearray(fmu.fmu.serializeFMUState(state))
        fmu.fmu.freeFMUState(state)
        return blob

    def has_crc(fmu, blob):
        seed = zlib.crc32(fmu.description.guid.encode())
        return len(blob) > 4 and struct.unpack_from("<I", blob, len(blob) - 4)[0] == zlib.crc32(bytes(blob[:-4]), seed)

    def fix_crc(fmu, blob, had_crc):
        if had_crc:
            seed = zlib.crc32(fmu.description.guid.encode())
            struct.pack_into("<I", blob, len(blob) - 4, zlib.crc32(bytes(blob[:-4]), seed))

    def find(blob, packed, which=None):
        at, pos = [], blob.find(packed)
        while pos >= 0:
            at.append(pos)
            pos = blob.find(packed, pos + 1)
        if which is None:
            assert len(at) == 1, (packed, at)
            return at[0]
        return at[which]

    def int_offset(name):
        # an Int32 parameter's place in the snapshot: set a marker in Instantiated mode
        with FmuRunner(model, version) as probe:
            set_int(probe, name, MARK_I)
            return find(blob_of(probe), struct.pack("<i", MARK_I))

    params = {"Pendulum": {"theta0": 0.3}, "Cartpole": {"theta0": 0.3}, "Vehicle": {"vx0": 10.0}}[model]
    repair = True
    if case in ("nan_internal_step", "tiny_internal_step"):
        params = dict(params, internal_step=MARK_D)
    elif case == "nan_state":
        params = dict(params, theta0=MARK_D) if model != "Vehicle" else dict(params, y0=MARK_D * 1e3)
    elif case == "bad_checksum":
        params = dict(params, internal_step=MARK_D)
        repair = False
    offset = int_offset(case) if case in ("track_segment_count", "zone_count") else None

    with FmuRunner(model, version) as fmu:
        if case == "zone_count":
            # a closed circular track of 4 arcs (radius 50 m) with one friction zone
            R = 50.0
            vr = fmu.vr
            if version == 3:
                fmu.fmu.setFloat64([vr["track_length"]], [math.pi * R / 2] * 4 + [0.0] * 28)
                fmu.fmu.setFloat64([vr["track_curvature"]], [1.0 / R] * 4 + [0.0] * 28)
                fmu.fmu.setFloat64([vr["zone_s_start"]], [10.0] + [-1.0] * 23)
                fmu.fmu.setFloat64([vr["zone_s_end"]], [20.0] + [-1.0] * 23)
                fmu.fmu.setFloat64([vr["zone_mu"]], [0.5] + [0.0] * 23)
            else:
                fmu.set({f"track_length[{k + 1}]": math.pi * R / 2 for k in range(4)})
                fmu.set({f"track_curvature[{k + 1}]": 1.0 / R for k in range(4)})
                fmu.set({"zone_s_start[1]": 10.0, "zone_s_end[1]": 20.0, "zone_mu[1]": 0.5})
            set_int(fmu, "track_segment_count", 4)
            set_int(fmu, "zone_count", 1)
        fmu.initialize(params)
        t = 0.0
        if case != "nan_state":  # nan_state: the marker is still in x[] at t = 0
            fmu.step(0.0, H)
            t = H
        blob = blob_of(fmu)
        had_crc = has_crc(fmu, blob)
        if case in ("nan_internal_step", "tiny_internal_step", "bad_checksum"):
            at = find(blob, struct.pack("<d", MARK_D))
            patch = {"nan_internal_step": math.nan, "tiny_internal_step": 1e-10}.get(case, 2 * MARK_D)
            struct.pack_into("<d", blob, at, patch)
        elif case == "nan_state":
            # marker in the parameter, the initial output and x[]: x[] is the snapshot's last field
            mark = MARK_D if model != "Vehicle" else MARK_D * 1e3
            at = find(bytes(blob), struct.pack("<d", mark), which=-1)
            struct.pack_into("<d", blob, at, math.nan)
        else:
            struct.pack_into("<i", blob, offset, 0x7FFFFFFF)
        if repair:
            fix_crc(fmu, blob, had_crc)
        before = len(fmu.errors())
        try:
            restored = fmu.fmu.deserializeFMUState(bytes(blob))
        except FMICallException:
            print(json.dumps({"result": "refused", "errors": fmu.errors()[before:], "crc": had_crc}))
            sys.exit(0)
        fmu.fmu.setFMUState(restored)
        try:
            fmu.step(t, H)
            fmu.get([n for n, var in fmu.variables.items() if var.causality == "output"])
            result = "accepted"
        except FMICallException:
            result = "step_error"
        fmu.fmu.freeFMUState(restored)
        print(json.dumps({"result": result, "errors": fmu.errors()[before:], "crc": had_crc}))
""")


def _run_child(model: str, version: int, case: str) -> dict:
    fmu_build.ensure_fmu(model, version)
    try:
        proc = subprocess.run([sys.executable, "-c", CHILD, model, str(version), case], cwd=ROOT,
                              capture_output=True, text=True, timeout=TIMEOUT_S,
                              env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    except subprocess.TimeoutExpired:
        pytest.fail(f"{model} FMI {version}, {case}: hung (no answer within {TIMEOUT_S} s)")
    assert proc.returncode == 0, (f"{model} FMI {version}, {case}: child exited with {proc.returncode} "
                                  f"(negative: killed by signal)\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _assert_refused(out: dict, *fragments: str) -> None:
    assert out["result"] == "refused", out
    assert out["crc"], "the serialized state carries a CRC-32 trailer"
    assert out["errors"], "a refusal comes with a logged message"
    text = "\n".join(out["errors"])
    for fragment in fragments:
        assert fragment in text, (fragment, out["errors"])


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", MODELS)
def test_nan_internal_step_refused(model: str, version: int) -> None:
    """Defect: a NaN internal step (valid checksum) made doStep hang."""
    out = _run_child(model, version, "nan_internal_step")
    _assert_refused(out, "serialized FMU state refused", "'internal_step'", "not finite")


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", MODELS)
def test_tiny_internal_step_refused(model: str, version: int) -> None:
    """Defect (issue 25): an internal step of 1e-10 s (valid checksum) made one 10 ms doStep take
    12.5 s of RK4 (10^8 sub-steps) inside a C call; the layer's minimum (1e-6 s) refuses it."""
    out = _run_child(model, version, "tiny_internal_step")
    _assert_refused(out, "serialized FMU state refused", "'internal_step'", "below the minimum")


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("field", ["track_segment_count", "zone_count"])
def test_vehicle_patched_count_refused(field: str, version: int) -> None:
    """Defect: a count beyond its array (valid checksum) made the Vehicle segfault in doStep."""
    out = _run_child("Vehicle", version, field)
    _assert_refused(out, "serialized FMU state refused", field)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", ["Pendulum", "Vehicle"])
def test_nan_state_refused(model: str, version: int) -> None:
    out = _run_child(model, version, "nan_state")
    _assert_refused(out, "serialized FMU state refused", "state '", "not finite")


@pytest.mark.parametrize("version", VERSIONS)
def test_checksum_mismatch_refused(version: int) -> None:
    """A changed byte without a recomputed trailer is refused by the checksum alone."""
    out = _run_child("Pendulum", version, "bad_checksum")
    _assert_refused(out, "serialized FMU state refused", "checksum")
