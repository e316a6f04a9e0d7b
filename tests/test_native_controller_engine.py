"""The engine with the native (C) TOAST controller (issue #14): in process through
``[controller] implementation = "native"`` (toast_controller/native.py) and as the native
controller FMU through ``--controller-fmu`` (scenarios/controller_fmu.py, FMI 3 and FMI 2).

Protects: the pendulum swing-up with random wind succeeds with the native controller; the FMU and
the in-process library, the same C code with the same configuration and seed, give the same
actions over CAN; the scenario key is checked at load time."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scenarios.controller_fmu import controller_fmu_factory
from scenarios.engine import run_scenario
from scenarios.errors import UsageError
from toast_controller.export.native_fmu import build_native_controller_fmus

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "scenarios" / "library" / "models" / "pendulum_mlp.pt"
SCENARIO = "pendulum_swingup_random_wind"
NATIVE = {"controller": {"implementation": "native"}}


def test_swing_up_with_random_wind_succeeds_with_the_native_controller(tmp_path: Path) -> None:
    res = run_scenario(SCENARIO, out_dir=tmp_path / "run", overrides=NATIVE, progress=False)
    s = res.summary
    assert s["success"] is True, s
    assert s["controller"] == "toast"
    assert np.ptp(res.actions) > 1.0  # it swung: the actions spanned most of the torque range


@pytest.fixture(scope="module")
def native_fmus(tmp_path_factory) -> dict[int, Path]:
    d = tmp_path_factory.mktemp("nfmu")
    return build_native_controller_fmus(MODEL, "pendulum", {3: d / "n3.fmu", 2: d / "n2.fmu"})


@pytest.mark.parametrize("version", [3, 2])
def test_native_fmu_over_can_matches_the_in_process_native_controller(native_fmus, tmp_path: Path,
                                                                       version: int) -> None:
    over = {"duration": 2.0, "pass": {"final_window": 1.0}}
    ref = run_scenario(SCENARIO, seed=11, out_dir=tmp_path / "lib", overrides={**over, **NATIVE}, progress=False)
    fmu = run_scenario(SCENARIO, seed=11, out_dir=tmp_path / "fmu", overrides=over, progress=False,
                       controller_factory=controller_fmu_factory(native_fmus[version]))
    assert len(fmu.actions) == len(ref.actions) == 200
    assert np.ptp(ref.actions) > 0.5
    np.testing.assert_allclose(fmu.actions, ref.actions, rtol=0, atol=1e-9)
    assert fmu.summary["can"]["frames"] == ref.summary["can"]["frames"] > 0


def test_native_fmu_of_another_plant_is_rejected(tmp_path: Path) -> None:
    cart = build_native_controller_fmus(REPO / "scenarios/library/models/cartpole_mlp.pt", "cartpole",
                                        {3: tmp_path / "c.fmu"})[3]
    with pytest.raises(UsageError, match="controls the cartpole"):
        run_scenario(SCENARIO, out_dir=tmp_path / "run", overrides={"duration": 1.0, "pass": {"final_window": 0.5}},
                     controller_factory=controller_fmu_factory(cart), progress=False)


@pytest.mark.parametrize("controller,expected", [
    ({"implementation": "fortran"}, "unknown implementation 'fortran'"),
    ({"implementation": "native", "parameters": {"dtype": "float16"}}, "dtype must be float32 or float64"),
])
def test_scenario_key_is_checked_at_load(tmp_path: Path, controller: dict, expected: str) -> None:
    with pytest.raises(UsageError, match=expected):
        run_scenario(SCENARIO, out_dir=tmp_path / "run", overrides={"controller": controller}, progress=False)


def test_controller_node_runs_the_native_controller(tmp_path: Path) -> None:
    """``toast node controller --native`` against ``toast node plant`` in another process, over
    python-can's udp_multicast interface (no kernel CAN needed), in real time for 3 s: the
    controller node runs the C controller, both nodes end without an error and frames go both
    ways. (Real time on shared cores: how many periods each node keeps is not asserted; the
    swing-up itself is asserted in simulated time above.)"""
    import json
    import os
    import subprocess
    import sys

    import plant_models
    from scenarios.node import Node, NodeOptions
    from toast_controller.native import NativeController
    from toast_controller.realtime import RealTimeController

    plant_models.ensure_fmu("Pendulum")
    group = f"239.74.{os.getpid() % 250}.{os.getpid() // 250 % 250 + 1}"
    common = dict(scenario=SCENARIO, interface="udp_multicast", channel=group, duration=3.0)
    ctrl = Node(NodeOptions(role="controller", out_dir=tmp_path / "ctrl", native=True, **common))
    unit = ctrl._controller(0).controller
    assert isinstance(unit, RealTimeController) and isinstance(unit.controller, NativeController)  # plans on a thread
    with pytest.raises(UsageError, match="--native"):
        Node(NodeOptions(role="plant", out_dir=tmp_path / "p2", native=True, **common))
    plant = subprocess.Popen([sys.executable, "-c", "import sys; from scenarios.cli import main; sys.exit(main())",
                              "node", "plant", "--scenario", SCENARIO, "--interface", "udp_multicast",
                              "--channel", group, "--duration", "3", "--out", str(tmp_path / "plant")], cwd=REPO,
                             env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.DEVNULL)
    try:
        s_ctrl = ctrl.run()
    finally:
        rc = plant.wait(timeout=120)
    s_plant = json.loads((tmp_path / "plant" / "summary.json").read_text())
    assert rc == 0
    for role, s in (("plant", s_plant), ("controller", s_ctrl)):
        assert s["error"] is None, (role, s)
        assert s["frames_sent"] > 0 and s["frames_received"] > 0, (role, s)
    assert s_ctrl["mpc"]["plans"] >= 2, s_ctrl["mpc"]  # the worker's plans reached the feedback


def test_the_native_table_picks_the_kernel_and_threads_and_refuses_bad_values() -> None:
    """[controller.native] reaches the C controller: the float32 kernels and thread counts give the
    same bits (tests/test_native_controller.py), bf16 and int8 a close but different command; bad values and
    a table without the native implementation are refused naming the key."""
    import math

    import numpy as np

    from scenarios import scenario_file
    from scenarios.engine import build_controller
    from toast_controller.native import kernel_available

    def first_command(**native: object) -> np.ndarray:
        sc = scenario_file.load(SCENARIO, check_controller=True,
                                overrides={"controller": {"implementation": "native", "native": native}})
        c = build_controller(sc, "toast", 3)
        x = np.array([math.pi - 0.3, 0.5])
        c.reset(0.0, x)
        return c.step(0.0, x)

    ref = first_command()
    assert first_command(kernel="sse2", threads=2).tolist() == ref.tolist()
    for reduced in ("bf16", "int8"):
        if kernel_available(reduced):
            u = first_command(kernel=reduced)
            assert u.tolist() != ref.tolist() and np.max(np.abs(u - ref)) < 0.05, reduced  # of a +-2 N m range
    assert first_command(threads="auto").tolist() == ref.tolist()
    for native, match in (({"kernel": "fast"}, "kernel: unknown kernel 'fast'"),
                          ({"threads": 0}, "threads: must be 1 to 64 or \"auto\", got 0"),
                          ({"threads": "many"}, "threads: must be 1 to 64 or \"auto\", got 'many'"),
                          ({"threads": True}, "threads: must be 1 to 64"), ({"thread": 2}, "native.thread: unknown key")):
        with pytest.raises(UsageError, match=match):
            scenario_file.load(SCENARIO, check_controller=True,
                               overrides={"controller": {"implementation": "native", "native": native}})
    with pytest.raises(UsageError, match=r"controller.native.kernel: only for implementation = \"native\""):
        scenario_file.load(SCENARIO, check_controller=True,
                           overrides={"controller": {"implementation": "python", "native": {"kernel": "avx2"}}})


def test_parameters_dtype_float64_runs_the_native_controller_in_float64() -> None:
    """``[controller.parameters] dtype = "float64"`` (ControllerConfig.dtype, as for the Python unit)
    makes the native controller run SMPPI in float64: a command other than float32's by rounding."""
    import math

    from scenarios import scenario_file
    from scenarios.engine import build_controller

    def first(dtype: str) -> tuple[str, np.ndarray]:
        sc = scenario_file.load(SCENARIO, check_controller=True, overrides={
            "controller": {"implementation": "native", "parameters": {"dtype": dtype}}})
        c = build_controller(sc, "toast", 3)
        x = np.array([math.pi - 0.3, 0.5])
        c.reset(0.0, x)
        return c.precision, c.step(0.0, x)

    (p32, u32), (p64, u64) = first("float32"), first("float64")
    assert (p32, p64) == ("float32", "float64")
    assert u32.tolist() != u64.tolist() and np.max(np.abs(u64 - u32)) < 1e-3


def test_auto_threads_follow_the_samples_the_cores_and_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """``threads = "auto"`` (the default): one thread per 500 samples, no more than the cores this
    process may use; TOAST_NATIVE_THREADS (what the sweep's workers get) overrides it and a bad
    value is named."""
    import os

    from toast_controller.native import NativeError, auto_threads

    monkeypatch.delenv("TOAST_NATIVE_THREADS", raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    assert [auto_threads(k) for k in (1, 500, 501, 1000, 10000)] == [1, 1, 2, 2, 4]
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    assert auto_threads(10000) == 1
    monkeypatch.setenv("TOAST_NATIVE_THREADS", "3")
    assert auto_threads(1000) == 3
    for bad in ("two", "0", "65"):
        monkeypatch.setenv("TOAST_NATIVE_THREADS", bad)
        with pytest.raises(NativeError, match=f"TOAST_NATIVE_THREADS={bad!r}: expected an integer 1 to 64"):
            auto_threads(1000)
