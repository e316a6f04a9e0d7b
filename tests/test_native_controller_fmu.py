"""The native controller FMU (fmu_src/toast_controller/fmu over fmu_src/common, issue #14):
FMI 3.0 and FMI 2.0 builds that fmpy validates, with the pythonfmu3 controller FMU's variables;
closed-loop pendulum swing-ups under fmpy, libcosim and a C master; no Python in the binary; bad
parameters and non-finite inputs refused with a logged message; valgrind memcheck over a run."""
from __future__ import annotations

import math
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from plant_models import ensure_fmu
from toast_controller.export.builder import ExportError
from toast_controller.export.native_fmu import BUILD_ROOT, build_native_controller_fmus

MODELS = {p: f"scenarios/library/models/{p}_mlp.pt" for p in ("pendulum", "cartpole")}
H = 0.01


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, dict[int, Path]]:
    d = tmp_path_factory.mktemp("native_fmu")
    return {p: build_native_controller_fmus(m, p, {3: d / f"{p}3.fmu", 2: d / f"{p}2.fmu"})
            for p, m in MODELS.items()}


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("plant", sorted(MODELS))
@pytest.mark.parametrize("version", [3, 2])
def test_fmus_validate(fmus, plant: str, version: int) -> None:
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    path = fmus[plant][version]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.fmiVersion == f"{version}.0"
    assert md.coSimulation.canGetAndSetFMUstate is False and md.coSimulation.canSerializeFMUstate is False
    names = zipfile.ZipFile(path).namelist()
    assert {"resources/weights.bin", "resources/controller.bin"} <= set(names)


def test_variables_equal_the_pythonfmu3_fmu(fmus, tmp_path: Path) -> None:
    """Names, value references, types, causality, variability and start values of the pythonfmu3
    controller FMU (toast_controller/export/builder.py) for the same plant and configuration."""
    from fmpy import read_model_description

    from toast_controller.export.builder import build_controller_fmu

    py = build_controller_fmu(MODELS["pendulum"], "pendulum", tmp_path / "py.fmu")

    def rows(path: Path) -> list[tuple]:
        out = []
        for v in read_model_description(str(path)).modelVariables:
            start = v.start
            if v.type == "Float64" and start is not None:
                start = float(start)
            out.append((v.name, v.valueReference, v.type, v.causality, v.variability, start))
        return out

    a, b = rows(py), rows(fmus["pendulum"][3])
    assert len(a) == len(b) > 30
    assert a == b


def _fmpy_loop(path: Path, plant_id: str, x0: dict[str, float], states: list[str], actions: list[str],
               seconds: float, params: dict | None = None) -> np.ndarray:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    def load(p: Path, name: str):
        md = read_model_description(str(p))
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(p)), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
        return f, {v.name: v.valueReference for v in md.modelVariables}

    c, cv = load(path, "controller")
    p, pv = load(ensure_fmu(plant_id, 2), "plant")
    for f in (c, p):
        f.instantiate()
        f.setupExperiment(startTime=0.0)
    p.setReal([pv[k] for k in x0], list(x0.values()))
    for name, value in (params or {}).items():
        c.setInteger([cv[name]], [value])
    for f in (p, c):
        f.enterInitializationMode()
        f.exitInitializationMode()
    traj = []
    for k in range(int(round(seconds / H))):
        t = k * H
        x = p.getReal([pv[s] for s in states])
        c.setReal([cv[s] for s in states], x)
        c.doStep(t, H)
        p.setReal([pv[a] for a in actions], c.getReal([cv[a] for a in actions]))
        p.doStep(t, H)
        traj.append(x)
    for f in (c, p):
        f.terminate()
        f.freeInstance()
    return np.array(traj)


def test_fmpy_closed_loop_swings_the_pendulum_up(fmus) -> None:
    traj = _fmpy_loop(fmus["pendulum"][2], "Pendulum", {"theta0": math.pi}, ["theta", "theta_dot"], ["u"], 6.0)
    last = traj[-100:]  # the last second: upright and still
    assert max(abs(_wrap(th)) for th in last[:, 0]) < 0.15
    assert np.abs(last[:, 1]).max() < 0.5
    assert np.abs(traj[:200, 0] - math.pi).max() > 0.3  # it did have to swing


def test_fmpy_closed_loop_swings_the_cartpole_up(fmus) -> None:
    traj = _fmpy_loop(fmus["cartpole"][2], "Cartpole", {"theta0": math.pi}, ["x", "x_dot", "theta", "theta_dot"],
                      ["force"], 8.0)
    last = traj[-100:]
    assert max(abs(_wrap(th)) for th in last[:, 2]) < 0.15
    assert np.abs(last[:, 0]).max() < 1.0 and np.abs(last[:, 3]).max() < 0.5


def test_libcosim_closed_loop_swings_the_pendulum_up(fmus) -> None:
    pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(10_000_000)
    ci = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmus["pendulum"][2]), instance_name="controller"))
    pi = ex.add_local_slave(CosimLocalSlave(fmu_path=str(ensure_fmu("Pendulum", 2)), instance_name="plant"))
    cv = {v.name.decode(): v.reference for v in ex.slave_variables(ci)}
    pv = {v.name.decode(): v.reference for v in ex.slave_variables(pi)}
    assert ex.real_initial_value(pi, pv["theta0"], math.pi)
    for s in ("theta", "theta_dot"):
        assert ex.connect_real_variables(pi, pv[s], ci, cv[s]) == 0  # libcosim's C status: 0 = ok
    assert ex.connect_real_variables(ci, cv["u"], pi, pv["u"]) == 0
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    theta = []
    for k in range(600):
        assert ex.step(), f"libcosim step {k} failed"
        theta.append(obs.last_real_values(pi, [pv["theta"]])[0])
    assert max(abs(_wrap(t)) for t in theta[-100:]) < 0.15
    assert max(abs(t - math.pi) for t in theta[:200]) > 0.3


def test_binary_has_no_python_or_torch(fmus, tmp_path: Path) -> None:
    for version, folder in ((3, "x86_64-linux"), (2, "linux64")):
        with zipfile.ZipFile(fmus["pendulum"][version]) as z:
            so = tmp_path / f"v{version}.so"
            so.write_bytes(z.read(f"binaries/{folder}/ToastControllerNative.so"))
        ldd = subprocess.run(["ldd", str(so)], capture_output=True, text=True, check=True).stdout
        libs = {line.split()[0] for line in ldd.splitlines() if line.strip()}
        assert not [lib for lib in libs if "python" in lib or "torch" in lib or "blas" in lib]
        # libpthread: pthread_create@GLIBC_2.2.5 lives there before glibc 2.34 (test_fmu_portability.py)
        assert {lib.split(".so")[0] for lib in libs} <= {"linux-vdso", "libm", "libc", "libpthread",
                                                          "/lib64/ld-linux-x86-64"}
        nm = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True).stdout
        exported = {line.split()[-1] for line in nm.splitlines() if line.split()[1] in ("T", "D", "B")}
        assert exported and all(name.startswith(f"fmi{version}") for name in exported), exported
        undefined = subprocess.run(["nm", "-D", "--undefined-only", str(so)], capture_output=True, text=True,
                                   check=True).stdout
        assert "Py" not in undefined and "torch" not in undefined


def _fmi3(path: Path, messages: list[str]):
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(path))
    f = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="c")
    f.instantiate(logMessage=lambda env, status, category, message: messages.append(message.decode()))
    return f, {v.name: v.valueReference for v in md.modelVariables}


@pytest.mark.parametrize("name,kind,value,expected", [
    ("feedback", "string", "bogus", "parameter feedback = 'bogus', expected one of none, low_gain"),
    ("target", "string", "sideways", "parameter target = 'sideways', expected one of up, down"),
    ("dtype", "string", "float16", "parameter dtype = 'float16', expected one of float32, float64"),
    ("smppi_num_samples", "int", 0, "parameter smppi_num_samples = 0 is out of range"),
    ("smppi_horizon", "int", -3, "parameter smppi_horizon = -3 is out of range"),
    ("smppi_temperature", "float", -1.0, "temperature"),
])
def test_bad_parameters_are_refused_with_a_message(fmus, name: str, kind: str, value, expected: str) -> None:
    from fmpy.fmi1 import FMICallException

    messages: list[str] = []
    f, vr = _fmi3(fmus["pendulum"][3], messages)
    {"string": f.setString, "int": f.setInt32, "float": f.setFloat64}[kind]([vr[name]], [value])
    f.enterInitializationMode()
    with pytest.raises(FMICallException):
        f.exitInitializationMode()
    with pytest.raises(FMICallException):
        f.doStep(0.0, H)  # still in initialization mode: refused
    f.freeInstance()
    assert any(expected in m for m in messages), messages


def test_set_refusals_nonfinite_input_long_string_and_no_fmu_state(fmus) -> None:
    from fmpy.fmi1 import FMICallException

    messages: list[str] = []
    f, vr = _fmi3(fmus["pendulum"][3], messages)
    with pytest.raises(FMICallException):
        f.setString([vr["feedback"]], ["x" * 100])
    assert any("'feedback'" in m and "longer than 63" in m for m in messages), messages
    f.enterInitializationMode()
    f.exitInitializationMode()
    for bad in (math.nan, math.inf):
        with pytest.raises(FMICallException):
            f.setFloat64([vr["theta"]], [bad])
    assert any("'theta'" in m and "not finite" in m for m in messages), messages
    with pytest.raises(FMICallException):
        f.setString([vr["feedback"]], ["none"])  # a fixed parameter in step mode
    with pytest.raises(FMICallException):
        f.getFMUState()
    assert any("canGetAndSetFMUState = false" in m for m in messages), messages
    assert f.getString([vr["feedback"]]) == ["toast"]
    f.setFloat64([vr["theta"], vr["theta_dot"]], [math.pi, 0.0])
    f.doStep(0.0, H)  # the refusals changed nothing: it still steps
    u = f.getFloat64([vr["u"], vr["mpc_updated"]])
    assert abs(u[0]) <= 2.0 and u[1] == 1.0
    f.terminate()
    f.freeInstance()


def test_dtype_float64_runs_the_float64_path(fmus) -> None:
    """The dtype parameter set to float64 runs SMPPI in float64 (tc_controller_set_precision): the
    in-process native controller's float64 actions bit for bit, not its float32 ones."""
    from toast_controller.native import build_native_controller
    from toast_controller.unit import ControllerConfig

    messages: list[str] = []
    f, vr = _fmi3(fmus["pendulum"][3], messages)
    f.setString([vr["dtype"]], ["float64"])
    f.enterInitializationMode()
    f.exitInitializationMode()
    nat64, nat32 = (build_native_controller("pendulum", MODELS["pendulum"], ControllerConfig(dtype=d), target="up")
                    for d in ("float64", "float32"))
    x = np.array([math.pi, 0.0])
    for unit in (nat64, nat32):
        unit.reset(0.0, x)
    differs = False
    for k in range(25):
        f.setFloat64([vr["theta"], vr["theta_dot"]], list(x))
        f.doStep(k * H, H)
        u = np.array(f.getFloat64([vr["u"]]))
        np.testing.assert_array_equal(u, nat64.step(k * H, x))
        differs |= not np.array_equal(u, nat32.step(k * H, x))
        x = x + np.array([0.002, 0.01]) * (k + 1)
    assert differs
    f.terminate()
    f.freeInstance()


def test_export_refuses_a_mismatched_model(tmp_path: Path) -> None:
    with pytest.raises(ExportError):
        build_native_controller_fmus(MODELS["cartpole"], "pendulum", {3: tmp_path / "b.fmu"})


def _cosim_args(fmus, tmp_path: Path, steps: int, samples: int) -> list[str]:
    from fmpy import extract, read_model_description

    ctl, plant = fmus["pendulum"][2], ensure_fmu("Pendulum", 2)
    cmd = [str(next(BUILD_ROOT.glob("pendulum_*/cmake/harness/tc_fmu_cosim")))]
    vrs = {}
    for path, name in ((ctl, "ctl"), (plant, "plant")):
        md = read_model_description(str(path))
        folder = extract(str(path), unzipdir=str(tmp_path / name))
        cmd += [folder, md.coSimulation.modelIdentifier, md.guid]
        vrs[name] = {v.name: v.valueReference for v in md.modelVariables}
    c, p = vrs["ctl"], vrs["plant"]
    return cmd + [str(steps), str(H), f"{c['theta']},{c['theta_dot']}", str(c["u"]),
                  f"{p['theta']},{p['theta_dot']}", str(p["u"]), str(p["theta0"]), repr(math.pi),
                  str(c["smppi_num_samples"]), str(samples), str(c["feedback"])]


def test_c_master_swings_the_pendulum_up(fmus, tmp_path: Path) -> None:
    res = subprocess.run(_cosim_args(fmus, tmp_path, 600, 1000), capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    theta, omega = (float(v) for v in res.stdout.split()[1:])
    assert abs(_wrap(theta)) < 0.15 and abs(omega) < 0.5
    assert "parameter feedback = 'bogus'" in res.stderr  # the error paths ran and logged


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_memcheck_clean_over_a_run(fmus, tmp_path: Path) -> None:
    """valgrind over the C master: a closed loop of 60 steps (6 MPC commands, K 64), the refused
    calls, a refused initialisation, every instance freed."""
    cmd = ["valgrind", "--error-exitcode=99", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect",
           "--show-leak-kinds=definite,indirect", "-q"] + _cosim_args(fmus, tmp_path, 60, 64)
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-4000:]
    assert "ERROR SUMMARY" not in res.stderr or "ERROR SUMMARY: 0 errors" in res.stderr
    assert res.stdout.startswith("final ")


def test_cli_export_controller_native_writes_both_versions(tmp_path: Path, capsys) -> None:
    from fmpy import read_model_description

    from scenarios.cli import main

    out = tmp_path / "ctl.fmu"
    rc = main(["fmus", "export-controller", "--native", "--fmi-version", "both", "--plant", "pendulum",
               "--model", MODELS["pendulum"], "--out", str(out)])
    assert rc == 0
    assert read_model_description(str(out)).fmiVersion == "3.0"
    assert read_model_description(str(tmp_path / "ctl_fmi2.fmu")).fmiVersion == "2.0"
    assert "needs no Python" in capsys.readouterr().out
    assert main(["fmus", "export-controller", "--python", "--fmi-version", "2", "--plant", "pendulum",
                 "--model", MODELS["pendulum"], "--out", str(tmp_path / "x.fmu")]) == 2
    assert "the pythonfmu3 FMU (--python) is FMI 3.0 only" in capsys.readouterr().err
    # the native FMU is the default: no flag writes it
    assert main(["fmus", "export-controller", "--fmi-version", "2", "--plant", "pendulum",
                 "--model", MODELS["pendulum"], "--out", str(tmp_path / "d.fmu")]) == 0
    assert read_model_description(str(tmp_path / "d.fmu")).fmiVersion == "2.0"
    assert "native C controller" in capsys.readouterr().out
    assert main(["fmus", "export-controller", "--native", "--plant", "pendulum",
                 "--model", MODELS["cartpole"], "--out", str(tmp_path / "y.fmu")]) == 2
    assert not (tmp_path / "y.fmu").exists()


def test_vehicle_fmu_equals_the_in_process_native_controller(tmp_path: Path) -> None:
    """The race plant's FMU (its track's cost map in the resources, the planar kinematics, H = 4)
    gives the in-process native controller's actions for the same configuration and seed: the
    exported controller.bin and the parameters rebuild the very TcConfig of the binding."""
    import dataclasses

    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    from toast_controller.native import build_native_controller
    from toast_controller.unit import ControllerConfig, with_plant_defaults
    from toast_controller.export.interface import plant_interface

    model = "scenarios/library/models/vehicle_mlp.pt"
    cfg = with_plant_defaults(ControllerConfig(feedback="toast", seed=7), plant_interface("vehicle"))
    cfg = dataclasses.replace(cfg, smppi=dataclasses.replace(cfg.smppi, num_samples=300))
    path = build_native_controller_fmus(model, "vehicle", {3: tmp_path / "v.fmu"}, config=cfg)[3]
    assert "resources/cost_map.bin" in zipfile.ZipFile(path).namelist()
    nat = build_native_controller("vehicle", model, cfg)
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    f = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(path), unzipdir=str(tmp_path / "x")),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="v")
    f.instantiate()
    f.enterInitializationMode()
    f.exitInitializationMode()
    states, actions = plant_interface("vehicle").states, plant_interface("vehicle").actions
    x = np.array([11.1, 0.2, 0.01, 0.0, 0.0, 0.05])
    h = float(cfg.dt_feedback)
    for k in range(12):
        t = k * h
        if k == 0:
            nat.reset(t, x)
        f.setFloat64([vr[s] for s in states], list(x))
        f.doStep(t, h)
        u_fmu = np.array(f.getFloat64([vr[a] for a in actions]))
        u_nat = nat.step(t, x)
        np.testing.assert_array_equal(u_fmu, u_nat)
        x = x + np.array([0.01, -0.005, 0.001, 0.11, 0.0, 0.001])  # any state sequence: both see the same
    assert f.getFloat64([vr["mpc_updated"]]) == [0.0] and np.all(np.isfinite(u_fmu))
    f.terminate()
    f.freeInstance()


def _drive3_args(fmus, tmp_path: Path, steps: int, samples: int) -> list[str]:
    from fmpy import extract, read_model_description

    path = fmus["pendulum"][3]
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    folder = extract(str(path), unzipdir=str(tmp_path / "ctl3"))
    return [str(next(BUILD_ROOT.glob("pendulum_*/cmake/harness/tc_fmu3_drive"))), folder,
            md.coSimulation.modelIdentifier, md.instantiationToken, str(steps), str(H), str(vr["theta"]),
            str(vr["theta_dot"]), str(vr["u"]), str(vr["smppi_num_samples"]), str(samples), str(vr["feedback"])]


def test_fmi3_c_driver_swings_up_and_memcheck_is_clean(fmus, tmp_path: Path) -> None:
    """The FMI 3 build from C: 6 s against the driver's pendulum (it swings up), then under
    valgrind 60 steps with K 64, the refusals and a refused initialisation: no errors, no leaks."""
    res = subprocess.run(_drive3_args(fmus, tmp_path, 600, 1000), capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    theta, omega = (float(v) for v in res.stdout.split()[1:])
    assert abs(_wrap(theta)) < 0.2 and abs(omega) < 0.5, (theta, omega)
    assert "longer than 63" in res.stderr and "parameter feedback = 'bogus'" in res.stderr
    if shutil.which("valgrind") is None:
        pytest.skip("valgrind not installed")
    cmd = ["valgrind", "--error-exitcode=99", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect",
           "--show-leak-kinds=definite,indirect", "-q"] + _drive3_args(fmus, tmp_path / "vg", 60, 64)
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-4000:]
