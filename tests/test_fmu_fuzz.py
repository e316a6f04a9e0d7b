"""Short fuzz run of the FMI entry points in CI: the libFuzzer harness (fmu_src/fuzz/fmu_fuzz.c,
built by tools/fuzz_fmus.py with ASan and UBSan) drives every model in both FMI versions with
fuzzed call sequences, values and serialized states; no crash, sanitizer report or hang allowed.

Not marked slow, so tools/test.sh (CI) runs it: about 8 s per fuzzer, 8 fuzzers, plus the clang
build when the binaries are stale (about a minute on 2 cores, cached in build/fuzz/bin/). The long
runs (>= 1e6 executions per FMU and version) are `python3 -m tools.fuzz_fmus --runs 1000000`;
their figures are in fmu_src/README.md ("Fuzzing"). Skipped only when clang is not installed
(tools/install.sh installs clang-14 and libclang-rt-14-dev)."""
from __future__ import annotations

import pytest

from tools import fuzz_fmus

SECONDS_PER_FUZZER = 8
# the plants and the native controller FMU (its pendulum build with K 32, T 5: tools/fuzz_fmus.py)
CASES = [(m, v) for m in [*fuzz_fmus.MODELS, fuzz_fmus.CONTROLLER] for v in fuzz_fmus.VERSIONS]


@pytest.fixture(scope="module")
def clang() -> str:
    path = fuzz_fmus.find_clang()
    if path is None:
        pytest.skip("clang not installed: no libFuzzer (tools/install.sh installs clang-14 and libclang-rt-14-dev)")
    return path


@pytest.mark.parametrize("model,version", CASES)
def test_fuzz_fmi_entry_points_briefly(clang: str, model: str, version: int) -> None:
    res = fuzz_fmus.run(model, version, clang, seconds=SECONDS_PER_FUZZER, timeout=10)
    log = (fuzz_fmus.FUZZ_DIR / f"{model}_fmi{version}.log").read_text()[-4000:]
    assert not res.crashed, f"{model} FMI {version}: {res.kind}; input: {res.artifact}\n{res.command}\n{log}"
    assert res.executions > 1000, f"{model} FMI {version}: only {res.executions} executions\n{log}"
