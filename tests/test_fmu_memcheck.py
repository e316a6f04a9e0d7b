"""Memory safety: valgrind memcheck runs the C harness (fmu_src/harness/fmu_harness.c), which
dlopens each FMU binary and drives the whole FMI call sequence plus every error path (wrong
state, NaN/Inf and non-positive values, unknown references, wrong nValues, wrong communication
point, negative/zero/NaN steps, FMU-state round trips and corrupted serialized states, no logger).
Any invalid access, use of uninitialised memory or leak fails the test, as does any unexpected
status inside the harness."""
from __future__ import annotations

import shutil
import subprocess

import pytest

from plant_models import fmu_build

CASES = [(m, v) for m in ("Pendulum", "Cartpole", "Vehicle") for v in (3, 2)]


@pytest.fixture(scope="module")
def valgrind() -> str:
    path = shutil.which("valgrind")
    if path is None:
        pytest.skip("valgrind not installed (tools/install.sh installs it; CI has it)")
    return path


@pytest.mark.parametrize("model,version", CASES)
def test_harness_clean_under_valgrind(valgrind: str, model: str, version: int) -> None:
    fmu_build.ensure_fmu(model, version)
    harness, binary = fmu_build.harness_path(model, version), fmu_build.binary_path(model, version)
    if not harness.exists():
        fmu_build.build_fmus([model])
    proc = subprocess.run(
        [valgrind, "--tool=memcheck", "--leak-check=full", "--show-leak-kinds=all", "--errors-for-leak-kinds=all",
         "--track-origins=yes", "--error-exitcode=99", str(harness), str(binary)],
        capture_output=True, text=True, timeout=300)
    report = proc.stdout[-3000:] + proc.stderr[-6000:]
    assert proc.returncode == 0, report
    assert "ERROR SUMMARY: 0 errors" in proc.stderr, report
    assert "0 failed expectations" in proc.stdout, report
    assert "All heap blocks were freed" in proc.stderr, report
