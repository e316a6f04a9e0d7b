"""The exported pendulum and cart-pole rigs (SSP 1.0, FMI 2.0) under three foreign masters (issue 29): libcosim
(`CosimExecution.from_ssp_file`), `fmpy.ssp.simulate_ssp` and a FMU Manipulation Toolbox container
under plain `fmpy.simulate_fmu`, checked against our engine's direct-coupling run.

Protects: in every master the parameters arrived (the pole starts hanging, theta0 = 3.14159, not
the FMU's start value) and the swing-up succeeds (upright at the end); each trajectory equals a
loop of the same coupling semantics (scenarios/ssp/masters.py): the sequential container and our
engine bit for bit, the parallel container and the parallel loop bit for bit, fmpy.ssp and its
loop (parallel, connectors from 0, accumulated time) bit for bit, libcosim and its loop (parallel,
libcosim's clock: integer nanoseconds over 1e9, the step as the difference of two such times) bit
for bit. On the k * h clock libcosim's trajectory differs at the rounding level from step 3 on,
amplified by the unstable swing to about 1e-6 rad: the controller's interpolation uses t."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scenarios.ssp import masters
from scenarios.ssp.export import export

N = 1200  # 12 s of 10 ms steps
HANGING = 3.14159
# plant -> (scenario, index of the pole angle among the plant's states)
PLANTS = {"pendulum": ("pendulum_swingup_random_wind", 0), "cartpole": ("cartpole_swingup_random_wind", 2)}


@pytest.fixture(scope="module", params=sorted(PLANTS))
def rig(request, tmp_path_factory) -> tuple[Path, int]:
    scenario, angle = PLANTS[request.param]
    out = tmp_path_factory.mktemp("ssp") / f"{request.param}.ssp"
    export(scenario, out, fmi_version=2, overrides={"wind": {"profile": "none"}})
    return out, angle


@pytest.fixture(scope="module")
def engine(rig: tuple[Path, int]) -> masters.Trajectory:
    return masters.run_engine(rig[0], N)


def _swung_up(t: masters.Trajectory, angle: int) -> None:
    assert t.states.shape[0] == N, t.master
    assert abs(t.x0[angle] - HANGING) < 1e-12, t.master  # the bound initial state (as the master shows it)
    assert abs(t.states[0, angle] - HANGING) < 1e-3, t.master  # one step on: it started hanging, in every master
    final = t.states[-200:]  # the last 2 s: upright (the angle near 0 mod 2 pi), nearly still
    theta = np.angle(np.exp(1j * final[:, angle]))
    assert np.abs(theta).max() < 0.3 and np.abs(final[:, angle + 1]).max() < 1.5, (t.master, final[-1])


def test_engine_swings_up_the_package(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    _swung_up(engine, rig[1])


def test_container_sequential_equals_the_engine(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    pytest.importorskip("fmu_manipulation_toolbox")
    cont = masters.run_container(rig[0], N, sequential=True)
    _swung_up(cont, rig[1])
    assert np.abs(cont.states - engine.states).max() <= 1e-9


def test_reference_sequential_equals_the_engine(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    ref = masters.reference(rig[0], N, sequential=True)
    assert np.abs(ref.states - engine.states).max() <= 1e-9


def test_fmpy_ssp_equals_its_parallel_zero_start_loop(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    fs = masters.run_fmpy_ssp(rig[0], N)
    _swung_up(fs, rig[1])
    ref = masters.reference(rig[0], N, sequential=False, zero_start=True, clock="accumulated")
    assert np.abs(fs.states - ref.states).max() <= 1e-9
    # not the same semantics as ours: the first step sees x = 0 and the action comes a step late
    assert np.abs(fs.states - engine.states).max() > 1e-6


def test_libcosim_equals_its_parallel_loop(rig: tuple[Path, int], engine: masters.Trajectory) -> None:
    pytest.importorskip("libcosimpy")
    lc = masters.run_libcosim(rig[0], N)
    _swung_up(lc, rig[1])
    ref = masters.reference(rig[0], N, sequential=False, clock="nanoseconds")
    assert np.abs(lc.states - ref.states).max() <= 1e-9
    grid = masters.reference(rig[0], N, sequential=False)  # the same coupling on the k * h clock
    assert 0 < np.abs(lc.states - grid.states).max() < 1e-4  # rounding-level differences, amplified
    assert np.abs(lc.states - engine.states).max() > 1e-6  # the one-step-late action shows


def test_container_parallel_equals_the_libcosim_semantics(rig: tuple[Path, int]) -> None:
    pytest.importorskip("fmu_manipulation_toolbox")
    cont = masters.run_container(rig[0], N, sequential=False)
    _swung_up(cont, rig[1])
    ref = masters.reference(rig[0], N, sequential=False)
    assert np.abs(cont.states - ref.states).max() <= 1e-9


# -- the vehicle (a race lap: no swing-up, the car must keep to the track) ---------------------------
VEHICLE = {"controller": {"parameters": {"smppi": {"num_samples": 1000}}}}  # K = 1000: ~3.5x real time here


@pytest.fixture(scope="module")
def vehicle_rig(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ssp") / "vehicle.ssp"
    export("vehicle_lap_uniform", out, fmi_version=2, overrides=VEHICLE)
    return out


def test_vehicle_rig_in_every_master_equals_its_coupling(vehicle_rig: Path) -> None:
    """10 s of the lap: our engine, the sequential container and the sequential loop bit for bit;
    libcosim and the parallel loop on its clock bit for bit; fmpy.ssp and its zero-start loop bit for bit (its
    controller's first step sees the car at rest at the origin facing +x, and the car nearly stops:
    a real consequence of fmpy.ssp's zero-initialised connectors, not a failure of the package)."""
    pytest.importorskip("libcosimpy")
    pytest.importorskip("fmu_manipulation_toolbox")
    n = 1000
    eng = masters.run_engine(vehicle_rig, n)
    assert eng.states.shape == (n, 6) and abs(eng.x0[0] - 40 / 3.6) < 1e-9  # vx0 = v_ref: bindings arrived
    assert eng.states[-1, 0] > 10.0  # still at speed, on its way round
    assert np.abs(masters.run_container(vehicle_rig, n).states - eng.states).max() <= 1e-9
    assert np.abs(masters.reference(vehicle_rig, n, sequential=True).states - eng.states).max() <= 1e-9
    lc = masters.run_libcosim(vehicle_rig, n)
    par = masters.reference(vehicle_rig, n, sequential=False, clock="nanoseconds")
    assert np.abs(lc.states - par.states).max() <= 1e-9 and lc.states[-1, 0] > 10.0
    fs = masters.run_fmpy_ssp(vehicle_rig, n)
    ref0 = masters.reference(vehicle_rig, n, sequential=False, zero_start=True, clock="accumulated")
    assert np.abs(fs.states - ref0.states).max() <= 1e-9


@pytest.mark.slow
def test_vehicle_lap_in_libcosim_and_the_container(vehicle_rig: Path) -> None:
    """The whole lap (about 95 s): our engine completes it; the sequential container drives the same
    lap bit for bit; libcosim (one step late) drives its own lap, back at the start line."""
    eng = masters.run_engine(vehicle_rig, 15000)  # ends with the lap
    n = eng.states.shape[0]
    assert 8000 < n < 15000, n
    start = eng.x0[3:5]
    assert np.hypot(*(eng.states[-1, 3:5] - start)) < 5.0  # back at the start line
    assert np.abs(masters.run_container(vehicle_rig, n).states - eng.states).max() <= 1e-9
    lc = masters.run_libcosim(vehicle_rig, n + 300)
    d = np.hypot(lc.states[:, 3] - start[0], lc.states[:, 4] - start[1])
    assert d[n - 300:].min() < 5.0 and lc.states[-1, 0] > 8.0  # it came round to the start line at speed


def test_the_toolbox_variant_and_the_toolboxs_own_ssp_import(tmp_path: Path) -> None:
    """`--variant toolbox` (system-level outputs for the plant's states) is valid SSP 1.0 and FMU
    Manipulation Toolbox's own SSP reader builds a container exposing them; that reader ignores the
    ParameterBindings (the pendulum starts at the FMU's start value 0, upright: why `toast ssp
    container` goes through the toolbox's JSON) and libcosim refuses the variant (docs/integration.md)."""
    import shutil
    import zipfile

    import fmpy

    from scenarios.ssp import schema

    pytest.importorskip("fmu_manipulation_toolbox")
    from fmu_manipulation_toolbox.assembly import Assembly

    out = tmp_path / "rig_tb.ssp"
    export("pendulum_swingup_random_wind", out, fmi_version=2, variant="toolbox",
           overrides={"wind": {"profile": "none"}})
    assert schema.problems(zipfile.ZipFile(out).read("SystemStructure.ssd"), "ssd") == []
    work = tmp_path / "tb"
    work.mkdir()
    shutil.copyfile(out, work / out.name)
    Assembly(out.name, fmu_directory=work, default_step_size=0.01, default_sequential=True).make_fmu(fmi_version=2)
    res = fmpy.simulate_fmu(str(work / "rig_tb.fmu"), stop_time=0.1, step_size=0.01, output_interval=0.01)
    assert {"theta", "theta_dot"} <= set(res.dtype.names)
    assert res["theta"][0] == 0.0, "the toolbox's SSP import now applies bindings: update docs/integration.md"
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution

    with pytest.raises(AssertionError):
        CosimExecution.from_ssp_file(str(out))


def test_libcosim_needs_the_literal_ssd_prefix(rig: tuple[Path, int], tmp_path: Path) -> None:
    """Why the export writes ``ssd:`` (scenarios/ssp/ssd.py): the same SSD under another prefix for
    the same namespace is valid XML and SSP 1.0 (our reader takes it), and libcosim refuses it;
    `toast ssp container` and the CLI build a container FMU fmpy runs."""
    import subprocess
    import sys
    import zipfile

    import fmpy

    from scenarios.ssp.archive import open_rig

    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution

    renamed = tmp_path / "prefix.ssp"
    with zipfile.ZipFile(rig[0]) as src, zipfile.ZipFile(renamed, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "SystemStructure.ssd":
                data = data.replace(b"xmlns:ssd=", b"xmlns:s=").replace(b"<ssd:", b"<s:").replace(b"</ssd:", b"</s:")
            dst.writestr(info, data)
    with open_rig(renamed) as r:
        assert [c.name for c in r.system.components] == ["plant", "controller"]
    with pytest.raises(AssertionError):
        CosimExecution.from_ssp_file(str(renamed))
    pytest.importorskip("fmu_manipulation_toolbox")
    out = tmp_path / "rig.fmu"
    res = subprocess.run([sys.executable, "-m", "scenarios.cli", "ssp", "container", str(rig[0]), "--out", str(out)],
                         capture_output=True, text=True, timeout=300, cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stderr
    sim = fmpy.simulate_fmu(str(out), stop_time=0.05, step_size=0.01, output_interval=0.01)
    assert sim["theta"][0] == HANGING  # the bound initial angle, as a start value of the container
