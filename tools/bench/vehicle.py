"""Cost of one 10 ms doStep of the Vehicle FMU alone, and simulated seconds per wall second.

Rows: the Vehicle FMU (30 states, RK4 at its 1 ms internal step: 10 sub-steps and 40 derivative
evaluations per doStep) without a track (uniform friction) and on the 1016 m race track with the
paper's evaluation friction zones (each derivative projects the four wheel contact points onto
the 13 centreline segments), as FMI 3 and FMI 2 binaries; the Pendulum FMU (2 states, same
shared layer and step) as the baseline measured in the same process. Columns:
- fmpy doStep: `doStep(t, h)` through fmpy's wrapper;
- raw ctypes doStep: the C function through ctypes with pre-built arguments (the FMU alone);
- real-time factor: 10 ms / raw doStep (simulated seconds per second of one core);
- per derivative: raw doStep / 40 (the layer's RK4 overhead included);
- x Pendulum: raw doStep / the Pendulum's raw doStep.
Each figure is the median over repeats of the mean CPU time (time.process_time) over N
consecutive steps at t = k*h, with the vehicle at 40 km/h and a small constant steering input;
CPU time rather than wall time because the project machine is shared (wall time also counts
other processes); on an idle core the two agree.
"""
from __future__ import annotations

import math
import statistics
import sys
import time
from ctypes import byref, c_bool, c_double, c_int


from plant_models import fmu_build
from plant_models import track as T
from plant_models.vehicle import VehicleSimulation

H = 0.01
V0 = 40 / 3.6


def _derivatives_per_step(model: str) -> int:
    """RK4 derivative evaluations in one 10 ms doStep at the spec's default internal_step."""
    step = next(v["start"] for v in fmu_build.spec_variables(model) if v["name"] == "internal_step")
    return 4 * math.ceil(H / step - 1e-9)


def _per_step_us(fn, n: int, repeats: int) -> float:
    """Median over repeats of the mean CPU time per step of this process (time.process_time):
    on a shared machine the wall clock also counts the time other processes hold the core."""
    means = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn(n)
        means.append((time.process_time() - t0) / n * 1e6)
    return statistics.median(means)


def _vehicle(fmi_version: int, with_track: bool) -> VehicleSimulation:
    sim = VehicleSimulation(fmu_build.ensure_fmu("Vehicle", fmi_version), fmi_version, "bench")
    params: dict[str, object] = {"vx0": V0}
    if with_track:
        track = T.build_race_track()
        params.update(T.fmu_parameters(track, T.preset_zones("evaluation", track)))
    sim.start(params)
    sim.set("speed_cmd", V0)
    sim.set("steer_cmd", 0.02)
    return sim


def _raw_stepper(fmu, fmi_version: int, start_k: int = 0):
    raw = fmu._functions[f"fmi{fmi_version}DoStep"]
    comp = fmu.component
    if fmi_version == 3:
        ev, term, early, last = c_bool(), c_bool(), c_bool(), c_double()
        extra = (c_bool(True), byref(ev), byref(term), byref(early), byref(last))
    else:
        extra = (c_int(1),)
    state = [start_k]

    def steps(count: int) -> None:
        k0 = state[0]
        for k in range(k0, k0 + count):
            if raw(comp, k * H, H, *extra) != 0:
                raise RuntimeError(f"doStep failed at step {k}")
        state[0] = k0 + count

    return steps


def measure_vehicle(fmi_version: int, with_track: bool, n: int, repeats: int) -> dict[str, float]:
    out: dict[str, float] = {}
    sim = _vehicle(fmi_version, with_track)
    k = [0]

    def fmpy_steps(count: int) -> None:
        for _ in range(count):
            sim.fmu.doStep(k[0] * H, H)
            k[0] += 1

    fmpy_steps(100)
    out["fmpy_dostep_us"] = _per_step_us(fmpy_steps, n, repeats)
    sim.close()
    sim = _vehicle(fmi_version, with_track)
    raw = _raw_stepper(sim.fmu, fmi_version)
    raw(100)
    out["raw_dostep_us"] = _per_step_us(raw, n, repeats)
    sim.close()
    return out


def measure_pendulum(n: int, repeats: int) -> float:
    from plant_models.fmu_sim import FmuRunner

    with FmuRunner("Pendulum", 3) as fmu:
        fmu.initialize({"theta0": 0.1})
        raw = _raw_stepper(fmu.fmu, 3)
        raw(100)
        return _per_step_us(raw, n, repeats)


def run(quick: bool) -> dict:
    n, repeats = (1000, 3) if quick else (10000, 5)
    pend = measure_pendulum(n, repeats)
    rows = []
    figures: dict[str, float] = {"pendulum_raw_dostep_us": pend}
    per_step = {m: _derivatives_per_step(m) for m in ("Vehicle", "Pendulum")}
    for version in (3, 2):
        for with_track in (False, True):
            m = measure_vehicle(version, with_track, n, repeats)
            label = "race track + evaluation zones" if with_track else "no track (uniform mu)"
            rtf = H * 1e6 / m["raw_dostep_us"]
            rows.append([f"Vehicle, {label}", f"FMI {version}", m["fmpy_dostep_us"], m["raw_dostep_us"], rtf,
                         m["raw_dostep_us"] / per_step["Vehicle"], m["raw_dostep_us"] / pend])
            key = f"vehicle_fmi{version}_{'track' if with_track else 'notrack'}"
            figures[f"{key}_fmpy_dostep_us"] = m["fmpy_dostep_us"]
            figures[f"{key}_raw_dostep_us"] = m["raw_dostep_us"]
            figures[f"{key}_real_time_factor"] = rtf
    rows.append(["Pendulum (baseline)", "FMI 3", math.nan, pend, H * 1e6 / pend, pend / per_step["Pendulum"], 1.0])
    worst = min(v for k, v in figures.items() if k.endswith("_real_time_factor"))
    figures["vehicle_min_real_time_factor"] = worst
    return {
        "title": f"Vehicle FMU alone, h = 10 ms, RK4 at 1 ms, 40 km/h ({n} steps x {repeats})",
        "columns": ["FMU", "FMI", "fmpy doStep [us]", "raw doStep [us]", "real-time factor",
                    "per derivative [us]", "x Pendulum"],
        "rows": rows,
        "notes": [
            "real-time factor = 10 ms / CPU time of one raw ctypes doStep: simulated seconds per second of one core, FMU alone",
            f"goal: at least 200x real time; lowest measured here: {worst:.0f}x",
            f"per derivative = raw doStep / {per_step['Vehicle']} (RK4 sub-steps x 4 stages at the spec's internal_step), "
            "the shared layer's step overhead included",
        ],
        **figures,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
