"""Cost of one 10 ms doStep of each plant FMU from fmpy, against an empty FMU's step.

Rows: Pendulum and Cartpole (4 and 2 states... RK4 at the default 1 ms internal step, so 10
sub-steps and 40 derivative calls per doStep), and Null (tools/bench/null_fmu: no states, one
sub-step, built through the same shared layer), each as FMI 3 and FMI 2 binaries. Columns:
- fmpy doStep: `FMU3Slave.doStep(t, h)` / `FMU2Slave.doStep`, fmpy's Python wrapper included;
- raw ctypes doStep: the same C function called through ctypes with pre-built arguments,
  which leaves out fmpy's wrapper (status check, argument conversion);
- C doStep: the same step timed inside C by the call-sequence harness (`--time`), no Python;
- master step: set the inputs + doStep + get the outputs through fmpy, one SIL plant step;
- model share: C doStep of the plant minus C doStep of Null (same FMI version), i.e. the RK4
  integration of the plant itself; fmpy overhead: fmpy doStep minus C doStep.
Each figure is the best (minimum) over repeats of the mean over N consecutive steps at t = k*h:
on a shared machine the minimum is the figure least disturbed by other processes.
"""
from __future__ import annotations

import math
import subprocess
import sys
import time
from ctypes import byref, c_bool, c_double, c_int
from pathlib import Path


from plant_models import fmu_build
from plant_models import registry
from plant_models.fmu_sim import FmuRunner

H = 0.01
NULL_DIR = Path(__file__).resolve().parent / "null_fmu"
# model -> (bench input name -> FMU input, outputs read each step, start values); the plants' from
# their descriptions (plant_models.registry), the Null FMU's own
PLANTS = {
    spec.fmu_model: ({"u": spec.actions[0]}, list(spec.states), {"theta0": 0.1})
    for spec in (registry.plant("pendulum"), registry.plant("cartpole"))
}
PLANTS["Null"] = ({"u": "u"}, ["y"], {})


def null_fmu(fmi_version: int) -> Path:
    """The Null FMU, built from its folder like any plugin plant's (plant_models.fmu_build)."""
    return fmu_build.ensure_folder_fmu(NULL_DIR, fmi_version)


def c_dostep_us(model: str, fmi_version: int, n: int) -> float:
    """The harness's own timing loop (best of 7 runs of n steps), in microseconds."""
    if model == "Null":
        cmake_dir = fmu_build.folder_build_dir(NULL_DIR) / "cmake"
        harness = cmake_dir / "harness" / f"fmu_harness_Null_fmi{fmi_version}"
        binary = (cmake_dir / "stage" / f"fmi{fmi_version}" / "Null" / "binaries"
                  / fmu_build.PLATFORM_DIRS[fmi_version] / "Null.so")
    else:
        harness, binary = fmu_build.harness_path(model, fmi_version), fmu_build.binary_path(model, fmi_version)
    out = subprocess.run([str(harness), "--time", str(n), str(binary)], check=True, capture_output=True,
                         text=True).stdout
    return float(out.split()[1]) / 1000.0


def _per_step_us(fn, n: int, repeats: int) -> float:
    means = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(n)
        means.append((time.perf_counter() - t0) / n * 1e6)
    return min(means)


def measure(model: str, fmi_version: int, n: int, repeats: int) -> dict[str, float]:
    inputs, outputs, params = PLANTS[model]
    path = null_fmu(fmi_version) if model == "Null" else fmu_build.ensure_fmu(model, fmi_version)
    result: dict[str, float] = {"c_dostep_us": c_dostep_us(model, fmi_version, n)}
    # each measurement on a fresh instance so the FMU's time starts at 0 (t = k*h)
    with FmuRunner(model, fmi_version, path=path) as fmu:
        fmu.initialize(params)

        def fmpy_steps(count: int, _k=[0]) -> None:
            step, k0 = fmu.fmu.doStep, _k[0]
            for k in range(k0, k0 + count):
                step(k * H, H)
            _k[0] = k0 + count

        fmpy_steps(100)  # warm-up
        result["fmpy_dostep_us"] = _per_step_us(fmpy_steps, n, repeats)

    with FmuRunner(model, fmi_version, path=path) as fmu:
        fmu.initialize(params)
        raw = fmu.fmu._functions[f"fmi{fmi_version}DoStep"]
        comp = fmu.fmu.component
        if fmi_version == 3:
            ev, term, early, last = c_bool(), c_bool(), c_bool(), c_double()
            extra = (c_bool(True), byref(ev), byref(term), byref(early), byref(last))
        else:
            extra = (c_int(1),)

        def raw_steps(count: int, _k=[0]) -> None:
            k0 = _k[0]
            for k in range(k0, k0 + count):
                if raw(comp, k * H, H, *extra) != 0:
                    raise RuntimeError(f"{model} FMI {fmi_version}: doStep failed at step {k}")
            _k[0] = k0 + count

        raw_steps(100)
        result["raw_ctypes_dostep_us"] = _per_step_us(raw_steps, n, repeats)

    with FmuRunner(model, fmi_version, path=path) as fmu:
        fmu.initialize(params)
        in_name = inputs["u"]
        vr_in = [fmu.vr[in_name]]
        vr_out = [fmu.vr[o] for o in outputs]
        setter = fmu.fmu.setFloat64 if fmi_version == 3 else fmu.fmu.setReal
        getter = fmu.fmu.getFloat64 if fmi_version == 3 else fmu.fmu.getReal

        def master_steps(count: int, _k=[0]) -> None:
            step, k0 = fmu.fmu.doStep, _k[0]
            for k in range(k0, k0 + count):
                setter(vr_in, [math.sin(0.01 * k)])
                step(k * H, H)
                getter(vr_out)
            _k[0] = k0 + count

        master_steps(100)
        result["master_step_us"] = _per_step_us(master_steps, n, repeats)
    return result


def run(quick: bool) -> dict:
    n, repeats = (1000, 3) if quick else (2000, 25)
    figures: dict[str, float] = {}
    rows = []
    for version in (3, 2):
        null = measure("Null", version, n, repeats)
        for model in ("Pendulum", "Cartpole", "Null"):
            m = null if model == "Null" else measure(model, version, n, repeats)
            share = m["c_dostep_us"] - null["c_dostep_us"]
            overhead = m["fmpy_dostep_us"] - m["c_dostep_us"]
            rows.append([model, f"FMI {version}", m["fmpy_dostep_us"], m["raw_ctypes_dostep_us"], m["c_dostep_us"],
                         m["master_step_us"], share, overhead])
            for key, value in m.items():
                figures[f"{model}_fmi{version}_{key}"] = value
            figures[f"{model}_fmi{version}_model_share_us"] = share
            figures[f"{model}_fmi{version}_fmpy_overhead_us"] = overhead
    return {
        "title": f"FMU doStep cost from fmpy, h = 10 ms, internal RK4 step 1 ms ({n} steps x {repeats})",
        "columns": ["FMU", "FMI", "fmpy doStep [us]", "raw ctypes doStep [us]", "C doStep [us]",
                    "set+doStep+get [us]", "model share [us]", "fmpy overhead [us]"],
        "rows": rows,
        "notes": [
            "Null: no states, one sub-step, same shared layer: fmpy's call overhead plus the layer's fixed cost",
            "model share = C doStep of the plant - C doStep of Null (same FMI version); "
            "fmpy overhead = fmpy doStep - C doStep",
            "raw ctypes: the FMU's C doStep through ctypes with pre-built arguments (no fmpy wrapper); "
            "C doStep: timed in C by fmu_src/harness (--time)",
        ],
        **figures,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
