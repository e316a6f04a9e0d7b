"""The native (C) TOAST controller against the Python one: the model's forward pass, its Jacobians,
the Riccati gain, and whole closed-loop swing-ups on the same inputs and noise (issue #14), in
float32 and in float64 (ControllerConfig(dtype="float64") on both sides)."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg
import torch

from toast_controller.dynamics.analytic import CartpoleDynamics, PendulumDynamics
from toast_controller.export.native_weights import write_weights
from toast_controller.jacobians import linearise
from toast_controller.model_file import load_model
from toast_controller.native import NativeError, NativeModel, build_native_controller, dare
from toast_controller.unit import ControllerConfig, build_controller

MODELS = {p: f"scenarios/library/models/{p}_mlp.pt" for p in ("pendulum", "cartpole", "vehicle")}


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("native_weights")
    return {p: str(write_weights(path, d / f"{p}.bin")) for p, path in MODELS.items()}


def _inputs(model: torch.nn.Module, rows: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(rows, model.state_dim)) * 2.0
    a = rng.normal(size=(rows, model.action_dim))
    if model.spec.planar:  # vehicle: speeds of a car
        x[:, 0] = rng.uniform(3.0, 13.0, rows)
    return x.astype(np.float32), a.astype(np.float32)


@pytest.mark.parametrize("plant", list(MODELS))
def test_forward_equals_torch_float32(plant: str, weights: dict[str, str]) -> None:
    model = load_model(MODELS[plant])
    x, a = _inputs(model, 500, 0)
    with torch.no_grad():
        ref = model(torch.tensor(x), torch.tensor(a)).numpy()
    out = NativeModel(weights[plant]).rollout(x, a)
    assert out.shape == ref.shape
    np.testing.assert_allclose(out, ref, rtol=1e-6, atol=2e-6)  # a few float32 ulps


@pytest.mark.parametrize("plant", list(MODELS))
def test_forward_float64_equals_torch_float64(plant: str, weights: dict[str, str]) -> None:
    """tc_model_f64.c against the model .to(torch.float64): the float32 weights widened on both
    sides, so only float64 rounding is left (measured 1.8e-15 at most on states up to 13)."""
    model = load_model(MODELS[plant], dtype=torch.float64)
    x, a = _inputs(model, 500, 0)
    x64, a64 = x.astype(np.float64) * 1.1, a.astype(np.float64) * 1.1  # not float32 values
    with torch.no_grad():
        ref = model(torch.tensor(x64), torch.tensor(a64)).numpy()
    out = NativeModel(weights[plant]).rollout_f64(x64, a64)
    assert out.dtype == np.float64 and out.shape == ref.shape
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-13)


@pytest.mark.parametrize("plant,history", [("pendulum", "zero_past"), ("cartpole", "zero_past"),
                                           ("vehicle", "zero_past"), ("vehicle", "equal_lag")])
def test_jacobians_equal_autograd(plant: str, history: str, weights: dict[str, str]) -> None:
    """Closed-form backprop in C (float64 over the float32 weights) against torch autograd of the
    same weights in float64."""
    model64 = load_model(MODELS[plant], dtype=torch.float64)
    native = NativeModel(weights[plant])
    x, a = _inputs(model64, 6, 1)
    n, m, H = native.n, native.m, native.history
    for i in range(len(x)):
        past = None
        if H > 1:
            past = x[i, n:].astype(np.float64).reshape(H - 1, n + m)
        x0, u0 = x[i, :n].astype(np.float64), a[i].astype(np.float64)
        ref = linearise(model64, x0, u0, past, history=history)
        x1, A, B = native.linearise(x0, u0, past, history)
        np.testing.assert_allclose(x1, ref.x1, rtol=0, atol=1e-10)
        np.testing.assert_allclose(A, ref.A, rtol=0, atol=1e-10)
        np.testing.assert_allclose(B, ref.B, rtol=0, atol=1e-10)
        assert np.abs(A).max() > 0.5 and np.abs(B).max() > 0  # not a trivially zero Jacobian


def test_riccati_equals_scipy_on_random_stabilisable_pairs() -> None:
    rng = np.random.default_rng(7)
    worst_K = worst_P = 0.0
    for trial in range(60):
        n = int(rng.integers(1, 9))
        m = int(rng.integers(1, min(n, 4) + 1))
        A = rng.normal(size=(n, n)) * rng.uniform(0.3, 1.5)  # often unstable
        B = rng.normal(size=(n, m))
        M = rng.normal(size=(n, n))
        Q = M @ M.T + 0.1 * np.eye(n)
        Rm = rng.normal(size=(m, m))
        R = Rm @ Rm.T + 0.5 * np.eye(m)
        P_ref = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K_ref = np.linalg.solve(R + B.T @ P_ref @ B, B.T @ P_ref @ A)
        res = dare(A, B, Q, R)
        assert res.ok, (trial, res.reason)
        worst_K = max(worst_K, np.linalg.norm(res.K - K_ref) / np.linalg.norm(K_ref))
        worst_P = max(worst_P, np.linalg.norm(res.P - P_ref) / np.linalg.norm(P_ref))
        assert res.radius < 1.0
    assert worst_K < 1e-8 and worst_P < 1e-8, (worst_K, worst_P)


def test_riccati_reports_a_pair_that_is_not_stabilisable() -> None:
    A = np.diag([1.5, 0.5])
    B = np.array([[0.0], [1.0]])  # the unstable mode 1.5 cannot be reached
    res = dare(A, B, np.eye(2), np.eye(1))
    assert not res.ok and res.reason


def _plant(plant: str):
    if plant == "pendulum":
        return PendulumDynamics(dt=0.01, substeps=1), np.array([math.pi, 0.0])
    return CartpoleDynamics(dt=0.01, substeps=1), np.array([0.0, 0.0, math.pi, 0.0])


def _swing(plant: str, steps: int, feedback: str = "toast", resync: bool = True, seed: int = 3,
           **cfg_kw: object) -> tuple[float, np.ndarray, int]:
    """Closed loop of the Python unit on the analytic plant; the native unit sees the same states and
    the noise torch drew (and, with ``resync``, starts each command from the Python unit's nominal
    sequences). Returns (max |u_native - u_python|, final state, MPC commands)."""
    cfg = ControllerConfig(feedback=feedback, seed=seed, **cfg_kw)  # type: ignore[arg-type]
    py = build_controller(plant, MODELS[plant], cfg, target="up")
    nat = build_native_controller(plant, MODELS[plant], cfg, target="up")
    sim, x = _plant(plant)
    py.reset(0.0, x)
    nat.reset(0.0, x)
    s = py.config.smppi
    gen = torch.Generator().manual_seed(seed)  # the unit's generator draws the same sequence
    dtype = py.config.torch_dtype  # float64 draws are other numbers than float32 ones: drawn as the unit does
    worst, commands = 0.0, 0
    for k in range(steps):
        t = k * 0.01
        U, A = py.smppi.control_sequence.numpy(), py.smppi.action_sequence.numpy()
        u = py.step(t, x)
        if py.internals()["mpc_updated"]:
            commands += 1
            nat.inject_noise(torch.randn((s.horizon, s.action_dim, s.num_samples), generator=gen, dtype=dtype).numpy())
            if resync:
                nat.set_sequences(U, A)
        un = nat.step(t, x)
        assert nat.internals()["mpc_updated"] == py.internals()["mpc_updated"]
        worst = max(worst, float(np.max(np.abs(un - u))))
        with torch.no_grad():
            x = sim(torch.tensor(x[None]), torch.tensor(u[None]))[0].numpy()
    return worst, x, commands


# The feedback path is exact (x1*, K in float64 on both sides: the test above); what is left is
# u0*: SMPPI's float32 rollouts round differently in C and torch (MKL's output-layer kernel, Sleef's
# sin/cos), the 15-step rollouts and the weights amplify that to a few 1e-6 of u0*, and the feedback
# multiplies a change of u0* by 1 + s K B (about 3.5 pendulum, 7 cart-pole). The Python unit
# against itself with 1-ulp changes in half its rollouts' network outputs reaches 5.0e-5 N m /
# 3.6e-5 N over seeds 1, 3, 5 (docs/controller.md, "the floor"). Measured at seeds 3 / 1 / 5 with
# the float32 tanh (within 3 ulps) and tc_model.c's sin / cos for the features: 9.9e-6, 4.8e-5,
# 1.1e-5 N m and 5.8e-5, 3.8e-5, 6.5e-5 N; with a correctly rounded tanh and glibc's sinf / cosf
# they were 7.9e-6, 3.7e-5, 1.5e-5 N m and 3.5e-5, 3.4e-5, 6.5e-5 N. The bounds: those seeds'
# largest, rounded up.
@pytest.mark.parametrize("plant,steps,bound", [("pendulum", 500, 4e-5), ("cartpole", 600, 7e-5)])
def test_closed_loop_swingup_action_equals_python(plant: str, steps: int, bound: float) -> None:
    worst, x, commands = _swing(plant, steps)
    assert commands == steps // 10
    assert worst < bound, worst
    theta = x[0] if plant == "pendulum" else x[2]
    assert abs(math.remainder(theta, 2 * math.pi)) < 0.15  # it did swing up


# float64 on both sides (ControllerConfig(dtype="float64"): torch's SMPPI and model in float64, the
# C controller's float64 path, the float64 noise torch drew injected): the same algorithm, so only
# float64 rounding is left, amplified as float32's is. Measured max |du| over seeds 1, 3, 5:
# pendulum 1.7e-14 / 2.6e-14 / 5.9e-14 N m, cart-pole 3.5e-12 / 4.0e-12 / 2.9e-12 N
# (docs/controller.md); in float32 the same loops differ by up to 3.7e-5 / 6.5e-5.
@pytest.mark.parametrize("seed", [1, 3, 5])
@pytest.mark.parametrize("plant,steps", [("pendulum", 500), ("cartpole", 600)])
def test_closed_loop_swingup_float64_action_equals_python_float64(plant: str, steps: int, seed: int) -> None:
    worst, x, commands = _swing(plant, steps, seed=seed, dtype="float64")
    assert commands == steps // 10
    assert worst < 1e-9, worst
    theta = x[0] if plant == "pendulum" else x[2]
    assert abs(math.remainder(theta, 2 * math.pi)) < 0.15  # it did swing up


def test_vehicle_float64_commands_equal_python_float64() -> None:
    """The float64 path on the vehicle (history H = 4, planar kinematics, the track cost with its
    discount, two actions, the straight-ahead start) at a small K and T: four MPC commands from
    moving states with torch's float64 noise injected. The first command's u0* equals Python's to
    float64 rounding (measured 5e-19). The gains differ by 2-7e-8 relative in float32 and float64
    alike, also when Python plans from the C unit's own operating point: scipy's DARE solver
    against the C doubling on the vehicle's ill-conditioned pair (positions and yaw are pure
    integrators), not SMPPI. Through the feedback term that reaches the history's mean applied
    action and so the later commands: measured |du0*| 3e-10, |dx1*| 2.6e-9; bounds about 30 times."""
    cfg = replace(_vehicle_config(256, 10), dtype="float64")
    py = build_controller("vehicle", MODELS["vehicle"], cfg)
    nat = build_native_controller("vehicle", MODELS["vehicle"], cfg)
    assert nat.precision == "float64"
    s = py.config.smppi
    gen = torch.Generator().manual_seed(cfg.seed)
    x = np.array([11.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    py.reset(0.0, x)
    nat.reset(0.0, x)
    for k in range(40):  # four MPC periods, the feedback in between
        t = k * cfg.dt_feedback
        xs = x + np.array([0.01, 0.002, 0.001, 0.1, 0.02, 0.003]) * k
        U, A = py.smppi.control_sequence.numpy(), py.smppi.action_sequence.numpy()
        u = py.step(t, xs)
        if py.internals()["mpc_updated"]:
            nat.inject_noise(torch.randn((s.horizon, s.action_dim, s.num_samples), generator=gen,
                                         dtype=torch.float64).numpy())
            nat.set_sequences(U, A)
        un = nat.step(t, xs)
        ip, inn = py.internals(), nat.internals()
        assert inn["mpc_updated"] == ip["mpc_updated"]
        if k == 0:  # the same inputs: float64 rounding only
            np.testing.assert_allclose(inn["u0_star"], ip["u0_star"], rtol=0, atol=1e-15)
            assert math.isclose(inn["mpc_cost_min"], ip["mpc_cost_min"], rel_tol=1e-13)
            assert math.isclose(inn["mpc_effective_samples"], ip["mpc_effective_samples"], rel_tol=1e-12)
        # the feedback term K e carries the gains' difference: bounded by it (e is large here)
        gain_part = 2e-6 * np.abs(ip["K"]).max() * np.abs(ip["error"]).sum()
        np.testing.assert_allclose(un, u, rtol=0, atol=1e-8 + gain_part)
        np.testing.assert_allclose(inn["u0_star"], ip["u0_star"], rtol=0, atol=1e-8)
        np.testing.assert_allclose(inn["x1_star"], ip["x1_star"], rtol=0, atol=1e-7)
        assert np.abs(np.subtract(inn["K"], ip["K"])).max() < 2e-6 * np.abs(ip["K"]).max()
        assert math.isclose(inn["mpc_cost_min"], ip["mpc_cost_min"], rel_tol=1e-7)
        assert math.isclose(inn["mpc_effective_samples"], ip["mpc_effective_samples"], rel_tol=1e-6)
        # the plan the scene draws: the C unit's rollout start (state and past pairs) and nominal
        # sequence rolled out as the torch unit does (the history, H = 4, is what can go wrong)
        plan_n, plan_py = nat.planned_states(), py.planned_states()
        assert plan_n.shape == plan_py.shape == (s.horizon, 6)
        np.testing.assert_allclose(plan_n, plan_py, rtol=0, atol=1e-6 * (1 + np.abs(plan_py).max()))


def test_precision_switch_threads_and_refusals() -> None:
    """set_precision: float64 and back carry the nominal sequences over (rounded to float32 going
    back); float64 actions do not depend on the thread count; bad values are refused with a
    message; ControllerConfig.dtype picks the precision at build time."""
    cfg = ControllerConfig(feedback="toast", seed=1)
    nat = build_native_controller("pendulum", MODELS["pendulum"], cfg, target="up")
    assert nat.precision == "float32"
    with pytest.raises(NativeError, match="unknown precision"):
        nat.set_precision("float16")
    assert nat._lib.tc_controller_set_precision(nat._ptr, 7) != 0
    assert "precision 7" in nat._lib.tc_controller_error(nat._ptr).decode()
    x = np.array([math.pi, 0.0])
    nat.reset(0.0, x)
    nat.step(0.0, x)
    U32, A32 = nat.sequences()
    nat.set_precision("float64")
    U64, A64 = nat.sequences()
    assert np.array_equal(U32, U64) and np.array_equal(A32, A64)
    nat.step(0.1, x)  # a float64 command from the float32 one's sequences
    _, A64 = nat.sequences()
    assert not np.array_equal(A64.astype(np.float32).astype(np.float64), A64)  # doubles, not float32 values
    nat.set_precision("float32")
    _, A32 = nat.sequences()
    assert np.array_equal(A32, A64.astype(np.float32).astype(np.float64))
    with pytest.raises(NativeError, match=r"T\*m\*K"):
        nat.inject_noise(np.zeros(3, dtype=np.float64))
    units = []
    for threads in (1, 3):
        u = build_native_controller("pendulum", MODELS["pendulum"], replace(cfg, dtype="float64"), target="up")
        assert u.precision == "float64"
        u.set_threads(threads)
        u.reset(0.0, x)
        units.append(u)
    for k in range(3):
        xs = x + 0.05 * k
        a, b = (u.step(k * 0.1, xs) for u in units)
        assert np.array_equal(a, b) and units[0].internals() == units[1].internals()


@pytest.mark.parametrize("plant,steps", [("pendulum", 300), ("cartpole", 300)])
def test_feedback_equals_python_at_the_native_operating_point(plant: str, steps: int) -> None:
    """The feedback alone: at every MPC command of a native closed loop, Python's TOAST feedback
    plans from the native unit's own (x0*, u0*); x1*, K and every action then agree to float64
    rounding (both evaluate the float32 weights in float64 for x1* and the Jacobians)."""
    cfg = ControllerConfig(feedback="toast", seed=1)
    py = build_controller(plant, MODELS[plant], cfg, target="up")
    nat = build_native_controller(plant, MODELS[plant], cfg, target="up")
    sim, x = _plant(plant)
    nat.reset(0.0, x)
    worst_x1 = worst_K = worst_u = 0.0
    plan = None
    for k in range(steps):
        t = k * 0.01
        u = nat.step(t, x)
        it = nat.internals()
        if it["mpc_updated"]:
            plan = py.feedback.plan(t, np.array(it["x0_star"]), np.array(it["u0_star"]))
            worst_x1 = max(worst_x1, float(np.max(np.abs(plan.x1_star - it["x1_star"]))))
            worst_K = max(worst_K, float(np.max(np.abs(plan.K.ravel() - it["K"]) / np.max(np.abs(plan.K)))))
        assert plan is not None
        worst_u = max(worst_u, float(np.max(np.abs(py.feedback.command(plan, t, x).u - u))))
        with torch.no_grad():
            x = sim(torch.tensor(x[None]), torch.tensor(u[None]))[0].numpy()
    assert worst_x1 < 1e-12 and worst_K < 1e-9 and worst_u < 1e-9, (worst_x1, worst_K, worst_u)


@pytest.mark.parametrize("feedback", ["none", "high_gain"])
def test_fixed_gain_kinds_equal_python(feedback: str) -> None:
    gain = ((5.0, 1.0),)
    worst, _, _ = _swing("pendulum", 150, feedback=feedback, high_gain=gain, low_gain=gain)
    assert worst < 1e-5, worst


def test_native_alone_swings_the_pendulum_up() -> None:
    """With its own generator (no injected noise) the native controller swings the analytic
    pendulum up and holds it."""
    cfg = ControllerConfig(feedback="toast", seed=1)
    nat = build_native_controller("pendulum", MODELS["pendulum"], cfg, target="up")
    sim, x = _plant("pendulum")
    nat.reset(0.0, x)
    for k in range(700):
        u = nat.step(k * 0.01, x)
        with torch.no_grad():
            x = sim(torch.tensor(x[None]), torch.tensor(u[None]))[0].numpy()
    assert abs(math.remainder(x[0], 2 * math.pi)) < 0.1 and abs(x[1]) < 0.5, x


def test_schedule_runs_smppi_every_mpc_period() -> None:
    cfg = ControllerConfig(feedback="none", seed=0)
    nat = build_native_controller("pendulum", MODELS["pendulum"], cfg, target="up")
    nat.reset(0.5, [math.pi, 0.0])
    flags = []
    for k in range(25):
        nat.step(0.5 + k * 0.01, [math.pi, 0.0])
        flags.append(int(nat.internals()["mpc_updated"]))
    assert [i for i, f in enumerate(flags) if f] == [0, 10, 20]
    nat.step(0.5 + 0.47, [math.pi, 0.0])  # a skipped period: the next command comes at once
    assert nat.internals()["mpc_updated"] == 1.0
    assert nat.internals()["interp_s"] == 0.0


@pytest.mark.parametrize("plant", ["pendulum", "cartpole"])
def test_internals_are_the_c_units_fields(plant: str) -> None:
    """internals() reads the C unit's struct in one unpack: the same values, keys and order as the
    struct's fields read one by one through ctypes (n and m entries of each array)."""
    import ctypes

    from toast_controller.native import _Internals

    nat = build_native_controller(plant, MODELS[plant], ControllerConfig(feedback="toast", seed=1), target="up")
    _, x = _plant(plant)
    nat.reset(0.0, x)
    n, m = nat.n, nat.m
    sizes = {"x0_star": n, "u0_star": m, "x1_star": n, "K": n * m, "reference": n, "error": n,
             "feedback_term": m, "u": m}
    for k in range(12):
        nat.step(k * 0.01, x)
        o = _Internals()
        nat._lib.tc_controller_internals(nat._ptr, ctypes.byref(o))
        want = {name: ([float(v) for v in getattr(o, name)[:sizes[name]]] if name in sizes else float(getattr(o, name)))
                for name, _ in _Internals._fields_}
        got = nat.internals()
        assert list(got) == list(want) and got == want
        assert all(type(v) is float for v in got.values() if not isinstance(v, list))


def test_bad_configuration_and_inputs_are_refused_with_a_message(tmp_path) -> None:
    from toast_controller.costs import PendulumCost
    from toast_controller.native import NativeController
    from toast_controller.unit import with_plant_defaults
    from plant_models.registry import plant

    from toast_controller.native import model_weights

    nat = build_native_controller("pendulum", MODELS["pendulum"], ControllerConfig(), work_dir=tmp_path)
    model = NativeModel(model_weights(MODELS["pendulum"], tmp_path))
    # values SMPPIConfig / ControllerConfig would refuse in Python, handed to C past those checks
    cfg = with_plant_defaults(ControllerConfig(), plant("pendulum"))
    object.__setattr__(cfg.smppi, "num_samples", 0)
    with pytest.raises(NativeError, match="num_samples = 0"):
        NativeController(model, cfg, PendulumCost())
    # issue 25: ctypes kept the low 32 bits of 4294968296 (2**32 + 1000): a controller of 1000 samples
    # recorded as 4294968296; refused now, not truncated (the C library refuses above 1e7 itself)
    for name, value in (("num_samples", 2**32 + 1000), ("horizon", 2**32 + 15), ("num_samples", 2**31)):
        cfg = with_plant_defaults(ControllerConfig(), plant("pendulum"))
        object.__setattr__(cfg.smppi, name, value)
        with pytest.raises(NativeError, match=rf"smppi.{name} = {value} does not fit the C controller's int32"):
            NativeController(model, cfg, PendulumCost())
    cfg = with_plant_defaults(ControllerConfig(), plant("pendulum"))
    object.__setattr__(cfg.smppi, "num_samples", 10_000_001)
    with pytest.raises(NativeError, match="num_samples = 10000001"):  # the C library's own limit
        NativeController(model, cfg, PendulumCost())
    cfg = with_plant_defaults(ControllerConfig(Q=(1.0, math.nan)), plant("pendulum"))
    with pytest.raises(NativeError, match="Q and R must be finite"):
        NativeController(model, cfg, PendulumCost())
    cfg = with_plant_defaults(ControllerConfig(), plant("pendulum"))
    object.__setattr__(cfg, "dt_mpc", 0.2)
    object.__setattr__(cfg, "dt_feedback", 0.02)
    with pytest.raises(NativeError, match="differs from dt_mpc"):
        NativeController(model, cfg, PendulumCost())
    with pytest.raises(NativeError, match="before reset"):
        nat.step(0.0, [0.0, 0.0])
    with pytest.raises(NativeError, match="finite"):
        nat.reset(0.0, [math.inf, 0.0])
    nat.reset(0.0, [0.0, 0.0])
    with pytest.raises(NativeError, match=r"state\[1\] = nan is not finite"):
        nat.step(0.0, [0.0, math.nan])
    nat.step(0.1, [0.0, 0.0])
    with pytest.raises(NativeError, match="time went backwards"):
        nat.step(0.05, [0.0, 0.0])
    with pytest.raises(NativeError, match=r"T\*m\*K"):
        nat.inject_noise(np.zeros(3))
    bad = tmp_path / "bad.bin"
    data = model_weights(MODELS["pendulum"], tmp_path).read_bytes()
    bad.write_bytes(data[:-7])
    with pytest.raises(NativeError, match="truncated or corrupt|after the last record"):
        NativeModel(bad)
    bad.write_bytes(b"XXXXXXXX" + data[8:])
    with pytest.raises(NativeError, match="magic"):
        NativeModel(bad)


def test_library_links_no_python_or_torch() -> None:
    """The C library needs only libc, libm and libpthread on the importing machine (the symbol
    versions: tests/test_fmu_portability.py)."""
    import subprocess

    from toast_controller.native import ensure_library

    lib = str(ensure_library())
    ldd = subprocess.run(["ldd", lib], capture_output=True, text=True, check=True).stdout
    needed = sorted(line.split()[0] for line in ldd.splitlines() if line.strip())
    assert not [n for n in needed if "python" in n or "torch" in n or "blas" in n or "mkl" in n], needed
    assert any(n.startswith("libm.so") for n in needed) and any(n.startswith("libc.so") for n in needed)
    undefined = subprocess.run(["nm", "-D", "--undefined-only", lib], capture_output=True, text=True,
                               check=True).stdout
    assert "Py" not in undefined and "torch" not in undefined


def test_memcheck_clean_over_a_short_closed_loop(weights: dict[str, str]) -> None:
    """valgrind memcheck over fmu_src/toast_controller/tc_memcheck.c: config refusal, step before
    reset, 40 closed-loop steps (4 MPC periods, TOAST gain), a non-finite state, free; then
    helgrind and drd over the same driver, whose rollouts run on two threads."""
    import shutil
    import subprocess

    from toast_controller.native import BUILD_DIR, ensure_library

    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind not installed (tools/install.sh installs it; CI has it)")
    ensure_library()
    res = subprocess.run([valgrind, "--error-exitcode=99", "--leak-check=full",
                          "--errors-for-leak-kinds=definite,indirect", "-q", str(BUILD_DIR / "tc_memcheck"),
                          weights["pendulum"]], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "fallbacks 0" in res.stdout
    # the same loop runs its rollouts on the pool's two threads: no data race, no lock misuse
    # (helgrind and drd; the pool returns without waiting for a worker that took no chunk)
    for tool in ("helgrind", "drd"):
        res = subprocess.run([valgrind, f"--tool={tool}", "--error-exitcode=99", "-q", str(BUILD_DIR / "tc_memcheck"),
                              weights["pendulum"]], capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, (tool, res.stdout + res.stderr)


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in float32 units in the last place (the ordered integer line of the bit patterns)."""
    def ordered(v: np.ndarray) -> np.ndarray:
        i = v.astype(np.float32).view(np.int32).astype(np.int64)
        return np.where(i < 0, -(i & 0x7FFFFFFF), i)
    return np.abs(ordered(a) - ordered(b))


def test_tanh_against_libm_and_the_correctly_rounded_value() -> None:
    """tc_tanh_f32 (the rollouts' vectorisable tanh, float32 arithmetic) on 3.2 million floats: a
    dense grid over [-12, 12], random normals, tiny values, and the specials. Reference: tanh in
    float64 rounded to float32; within 3 ulps of it (measured: 3, at |x| of 0.01 to 0.1, where
    m + 2 and the division round on top of e^2x - 1), nine in ten values exact; glibc's tanhf
    is checked on the same points for comparison."""
    import ctypes
    import ctypes.util

    from toast_controller.native import tanh_f32

    rng = np.random.default_rng(0)
    x = np.concatenate([np.linspace(-12, 12, 2_000_001, dtype=np.float32),
                        (rng.normal(size=1_000_000) * 3).astype(np.float32),
                        (rng.random(200_000) * 2.0 ** -10).astype(np.float32) * rng.choice([-1, 1], 200_000),
                        np.float32([0.0, 2.0 ** -12, 2.0 ** -13, 1e-30, 1e-40, 9.0, 9.1, 10.0, 1e30, 3.4e38])])
    ours = tanh_f32(x)
    exact = np.tanh(x.astype(np.float64)).astype(np.float32)
    assert _ulps(ours, exact).max() <= 3
    assert (_ulps(ours, exact) <= 1).mean() > 0.99 and (_ulps(ours, exact) == 0).mean() > 0.9
    libm = ctypes.CDLL(ctypes.util.find_library("m"))
    libm.tanhf.restype, libm.tanhf.argtypes = ctypes.c_float, [ctypes.c_float]
    sample = x[::37]
    glibc = np.array([libm.tanhf(float(v)) for v in sample], dtype=np.float32)
    assert _ulps(ours[::37], glibc).max() <= 4  # glibc's tanhf is itself within 2 ulps of exact
    special = tanh_f32(np.float32([np.nan, np.inf, -np.inf, -0.0, 0.0]))
    assert np.isnan(special[0]) and special[1] == 1.0 and special[2] == -1.0
    assert special[3] == 0.0 and np.signbit(special[3]) and not np.signbit(special[4])
    assert np.array_equal(tanh_f32(-x[:1000]), -tanh_f32(x[:1000]))  # odd
    # the bf16 kernel's float32-arithmetic tanh feeds bfloat16 inputs (8 significant bits): its
    # relative error stays below 1e-4, 20 x below bfloat16's half ulp (measured 5.7e-5 with the
    # AVX-512 build's clamped rational and vrcp14ps), the same specials
    f32 = tanh_f32(x, bf16=True).astype(np.float64)
    exact64 = np.tanh(x.astype(np.float64))
    nonzero = exact64 != 0
    assert np.max(np.abs(f32[nonzero] - exact64[nonzero]) / np.abs(exact64[nonzero])) < 1e-4
    assert np.all(f32[~nonzero] == 0)
    special = tanh_f32(np.float32([np.nan, np.inf, -np.inf, -0.0, 0.0]), bf16=True)
    assert np.isnan(special[0]) and special[1] == 1.0 and special[2] == -1.0
    assert special[3] == 0.0 and np.signbit(special[3]) and not np.signbit(special[4])


@pytest.mark.parametrize("plant", list(MODELS))
def test_blocked_forward_is_bit_identical_to_rows_and_close_with_the_fast_tanh(plant: str,
                                                                               weights: dict[str, str]) -> None:
    """The batched forward (blocks of 32 rows, each layer a small GEMM) sums every output in the
    row path's order: with libm's tanhf it equals the row-by-row forward bit for bit with each of
    its kernels (plain loops, SSE2, AVX2, AVX-512), also for a row count that is not a multiple of the block
    or of four; with tc_tanh_f32 it stays within float32 ulps."""
    model = load_model(MODELS[plant])
    x, a = _inputs(model, 1003, 1)
    m = NativeModel(weights[plant])
    rows, blocked, fast, plain, sse2 = (m.rollout(x, a, mode) for mode in (0, 1, 2, 3, 4))
    assert np.array_equal(rows, blocked)  # the default kernel: AVX-512 / AVX2 where the CPU has it
    assert np.array_equal(rows, plain) and np.array_equal(rows, sse2)  # the other two kernels
    np.testing.assert_allclose(fast, rows, rtol=1e-6, atol=4e-6)
    assert np.array_equal(m.rollout(x[:7], a[:7], 2), fast[:7])  # a block's rows do not see each other
    # the AVX-512 and AVX2 kernels (and builds of tc_tanh_f32) by name, each where the CPU has
    # it, else the narrower one it falls back to: the same bits with either tanh
    assert np.array_equal(m.rollout_kernel(x, a, "avx512"), rows)
    assert np.array_equal(m.rollout_kernel(x, a, "avx2"), rows)
    assert np.array_equal(m.rollout_kernel(x, a, "avx512", fast_tanh=True), fast)
    assert np.array_equal(m.rollout_kernel(x, a, "avx2", fast_tanh=True), fast)


@pytest.mark.parametrize("features,history", [(("sin(theta)", "cos(theta)", "theta_dot", "u"), 2),
                                              (("theta", "theta_dot", "u"), 6)])
def test_kernels_agree_bit_for_bit_on_odd_widths_and_block_tails(tmp_path, features: tuple[str, ...],
                                                                 history: int) -> None:
    """Layer widths that are not multiples of the kernels' 8 / 16 / 32 columns or of the 16 x 16
    transpose tile (hidden 40 and 24: column tails in every GEMM kernel, a transpose tail in the
    output layer), and row counts that leave 16 <= B < 32 rows in a block (a tile and a tail):
    every float32 kernel gives the row path's bits. Inputs with sin / cos, and inputs as they are
    from a long history (18 inputs from a row of 17 floats: AVX-512's permuted inputs, both of its
    registers)."""
    from toast_controller.dynamics.neural import NeuralDynamics, NeuralModelSpec
    from toast_controller.model_file import save_model

    torch.manual_seed(7)
    spec = NeuralModelSpec(state_names=("theta", "theta_dot"), action_names=("u",),
                           features=features, predicted=("theta", "theta_dot"),
                           dt=0.1, hidden=(40, 24), history=history, angle_states=("theta",))
    net = NeuralDynamics(spec)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.4)
    path = save_model(tmp_path / "odd.pt", net, {"purpose": "kernel tails"})
    m = NativeModel(write_weights(path, tmp_path / "odd.bin"))
    rng = np.random.default_rng(3)  # rows of (x, past pairs) and actions
    x = (rng.normal(size=(1000, m.rollout_dim)) * 2.0).astype(np.float32)
    a = rng.normal(size=(1000, m.m)).astype(np.float32)
    for rows_count in (50, 61, 1000):
        xs, acts = x[:rows_count], a[:rows_count]
        rows = m.rollout(xs, acts, 0)
        for kernel in ("plain", "sse2", "avx2", "avx512"):
            assert np.array_equal(m.rollout_kernel(xs, acts, kernel), rows), (kernel, rows_count)
        fast = m.rollout_kernel(xs, acts, "plain", fast_tanh=True)
        for kernel in ("sse2", "avx2", "avx512"):
            assert np.array_equal(m.rollout_kernel(xs, acts, kernel, fast_tanh=True), fast), (kernel, rows_count)


def _vehicle_config(samples: int, horizon: int) -> ControllerConfig:
    from plant_models.registry import plant
    from toast_controller.unit import plant_smppi

    return ControllerConfig(feedback="toast", seed=1,
                            smppi=plant_smppi(plant("vehicle"), num_samples=samples, horizon=horizon))


@pytest.mark.parametrize("plant,mode,kernel", [("pendulum", 1, "avx2"), ("vehicle", 2, "avx2"),
                                               ("vehicle", 2, "bf16"), ("vehicle", 2, "int8")])
def test_threads_give_the_actions_of_one_thread_bit_for_bit(plant: str, mode: int, kernel: str) -> None:
    """The rollout split among 2 or 3 threads (fixed chunks of rows, every sum in its
    order) gives one thread's actions, costs and nominal sequences bit for bit, also for a sample
    count that is not a multiple of the block (1000, 1003) and with the bf16 and int8 kernels."""
    from toast_controller.native import kernel_available

    if kernel in ("bf16", "int8") and not kernel_available(kernel):
        pytest.skip(f"this CPU lacks the {kernel} kernel's instructions")
    if plant == "pendulum":
        cfg, x, target = ControllerConfig(feedback="toast", seed=1), np.array([math.pi, 0.0]), "up"
    else:
        cfg, x, target = _vehicle_config(1003, 12), np.array([11.1, 0.0, 0.0, 0.0, 0.0, 0.0]), None
    units = []
    for threads in (1, 2, 3):
        nat = build_native_controller(plant, MODELS[plant], cfg, target=target)
        nat.set_forward(mode)
        nat.set_kernel(kernel)
        nat.set_threads(threads)
        nat.reset(0.0, x)
        units.append(nat)
    for k in range(4):  # four MPC commands, the state moving
        xs = x + 0.05 * k
        out = [(u.step(k * u.config.dt_mpc, xs), u.internals(), u.sequences()) for u in units]
        for u_k, internals, (U, A) in out[1:]:
            assert np.array_equal(u_k, out[0][0])
            assert internals == out[0][1]
            assert np.array_equal(U, out[0][2][0]) and np.array_equal(A, out[0][2][1])
    with pytest.raises(NativeError, match="set_threads"):
        units[0].set_threads(0)


def _vehicle_rollout_starts(model: NativeModel, K: int, T: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Rollout states of a car at speed (the past slots copies of the state) and actions [T, K, m]
    over the race's range (steer within +-0.4 rad, v_des 3-13 m/s)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((K, model.rollout_dim), np.float32)
    x[:, 0] = rng.uniform(3.0, 13.0, K)
    x[:, 1:3] = rng.normal(0.0, 0.3, (K, 2))
    pd = model.n + model.m
    for h in range(model.history - 1):
        x[:, model.n + h * pd: model.n + h * pd + model.n] = x[:, :model.n]
        x[:, 2 * model.n + h * pd: 2 * model.n + h * pd + model.m] = np.stack([np.zeros(K), x[:, 0]], -1)
    acts = np.stack([rng.uniform(-0.4, 0.4, (T, K)), rng.uniform(3.0, 13.0, (T, K))], -1).astype(np.float32)
    return x, acts


def _first_vehicle_action(kernel: str, seed: int) -> np.ndarray:
    """The first action of a vehicle SMPPI command (K 10000, T 35, the fast forward) with `kernel`,
    from a car at 11.1 m/s; the same noise for every kernel of a seed."""
    x0 = np.array([11.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    nat = build_native_controller("vehicle", MODELS["vehicle"], ControllerConfig(feedback="toast", seed=seed))
    nat.set_forward(2)
    nat.set_kernel(kernel)
    nat.reset(0.0, x0)
    return nat.step(0.0, x0)


def test_bf16_kernel_accuracy_against_float32(weights: dict[str, str]) -> None:
    """The opt-in bf16 kernel (hidden-to-hidden matmuls on bfloat16 inputs, float32 sums; the
    first and the output layer float32; with the fast forward its float32 tanh) against the
    float32 fast forward (AVX2 kernel, tc_tanh_f32) on the vehicle network:
    1. open-loop rollouts over the horizon (35 steps, 2000 samples, actions over the race's range):
       the worst state error at the last step (3.5 s ahead), measured on these inputs vx 0.0145 m/s,
       vy 0.0035 m/s, r 0.0023 rad/s, px 0.046 m, py 0.042 m, yaw 0.0046 rad; bounds about twice.
    2. the chosen action of one SMPPI command (K 10000, T 35, the same noise): |du0| measured up
       to 5.9e-6 rad steer and 9.7e-5 m/s v_des over seeds 1-5 (the C generator's noise since
       tc_noise.c), i.e. below 2e-4 noise sigmas (0.03 rad, 0.5 m/s); bound 1e-3 sigma.
    Closed-loop equivalence on the race is not tested here (docs/benchmarks.md)."""
    from toast_controller.native import kernel_available

    if not kernel_available("bf16"):
        pytest.skip("this CPU has no AVX512_BF16")
    m = NativeModel(weights["vehicle"])
    T = 35
    x, acts = _vehicle_rollout_starts(m, 2000, T, 0)
    xf, xb = x.copy(), x.copy()
    for t in range(T):
        xf = m.rollout_kernel(xf, acts[t], "avx2", fast_tanh=True)
        xb = m.rollout_kernel(xb, acts[t], "bf16", fast_tanh=True)
        err = np.abs(xb[:, :m.n] - xf[:, :m.n]).max(axis=0)
        if t == 0:
            assert err.max() > 0  # the bf16 path does round
    assert np.all(err < [0.03, 0.008, 0.005, 0.09, 0.09, 0.01]), err
    sigma = np.array([0.03, 0.5])
    for seed in (1, 3):
        u = [_first_vehicle_action(kernel, seed) for kernel in ("avx2", "bf16")]
        assert np.all(np.abs(u[1] - u[0]) < 1e-3 * sigma), (seed, u)


def _int8_or_skip() -> None:
    from toast_controller.native import kernel_available

    if not kernel_available("int8"):
        pytest.skip("this CPU has no AVX512_VNNI (the int8 kernel's)")


def test_tanh_u8_is_tanh_on_the_byte_grid() -> None:
    """The int8 kernel's inputs: tanh on a grid of 1/127 as the bytes 127 tanh + 128. Its clamped
    rational (absolute error 7.4e-5) gives round(127 tanh(x)) + 128 except next to the grid's
    midpoints: never more than one byte off, for 0.27 % of 2e6 values spread over [-8, 8]; the
    saturated ends are the bytes 1 and 255, and the grid is odd about 128."""
    from toast_controller.native import tanh_u8

    _int8_or_skip()
    x = np.linspace(-8.0, 8.0, 2_000_001, dtype=np.float32)
    ours = tanh_u8(x).astype(np.int64)
    exact = np.round(127.0 * np.tanh(x.astype(np.float64))).astype(np.int64) + 128
    assert np.abs(ours - exact).max() <= 1
    assert (ours != exact).mean() < 0.005
    # where it is off, the exact value sits within 1e-4 (in tanh) of a grid midpoint
    off = ours != exact
    frac = 127.0 * np.tanh(x[off].astype(np.float64))
    assert np.all(np.abs(np.abs(frac - np.floor(frac)) - 0.5) < 127.0 * 1e-4)
    special = tanh_u8(np.float32([np.inf, -np.inf, 0.0, -0.0, 1e30, -1e30]))
    assert special.tolist() == [255, 1, 128, 128, 255, 1]
    assert np.array_equal(256 - tanh_u8(x[:100_000]).astype(np.int64), tanh_u8(-x[:100_000]).astype(np.int64))


def test_int8_kernel_is_the_quantisation_it_documents(weights: dict[str, str]) -> None:
    """The int8 kernel computes the network its header describes: the first layer on inputs
    gridded to 2^-10 (clamped to +-32767 steps) times int16 weights, the hidden layers on tanh
    values gridded to 1/127 times int8 weights, each output column scaled by its own max |w| over
    the largest integer (127; for int16 the one that keeps the int32 sums exact). An emulation of
    exactly that in torch float64 (the exact tanh, the torch model's own features and kinematics)
    stands for an independent reference: one step from 2000 starts, the kernel is three times
    closer to it (RMS over the rows) than float32 is; the rest is the rational tanh's rare
    one-byte flips next to a grid midpoint (tests above)."""
    _int8_or_skip()
    m = NativeModel(weights["vehicle"])
    model = load_model(MODELS["vehicle"], dtype=torch.float64)
    x, acts = _vehicle_rollout_starts(m, 2000, 1, 0)
    linear = [layer for layer in model.net if isinstance(layer, torch.nn.Linear)]

    def scaled(w: torch.Tensor, top: float) -> torch.Tensor:
        scale = w.abs().amax(1, keepdim=True) / top
        return torch.round(w / scale) * scale

    hooks = []
    for i, layer in enumerate(linear[:-1]):
        if i == 0:
            top = float(np.floor((2**31 - 1) / (32767 * layer.weight.shape[1])))
            layer.weight.data = scaled(layer.weight.data, top)
            hooks.append(layer.register_forward_pre_hook(
                lambda mod, inp: (torch.clamp(torch.round(inp[0] * 1024), -32767, 32767) / 1024,)))
        else:
            layer.weight.data = scaled(layer.weight.data, 127.0)
            hooks.append(layer.register_forward_pre_hook(lambda mod, inp: (torch.round(inp[0] * 127) / 127,)))
    with torch.no_grad():
        emulated = model(torch.tensor(x, dtype=torch.float64), torch.tensor(acts[0], dtype=torch.float64)).numpy()
    for h in hooks:
        h.remove()

    def rms(a: np.ndarray) -> np.ndarray:
        return np.sqrt(((a - emulated)[:, :3] ** 2).mean(axis=0))  # vx, vy, r: what the network predicts

    int8 = rms(m.rollout_kernel(x, acts[0], "int8", fast_tanh=True))
    f32 = rms(m.rollout_kernel(x, acts[0], "avx2", fast_tanh=True))
    assert np.all(int8 < f32 / 2), (int8, f32)  # measured 3.8e-4 / 1.0e-4 / 1.1e-4 against 1.2e-3 / 3.2e-4 / 3.6e-4


def test_int8_kernel_accuracy_against_float32(weights: dict[str, str]) -> None:
    """The opt-in int8 kernel (above) against the float32 fast forward (AVX2 kernel, tc_tanh_f32)
    on the vehicle network, as the bf16 test does, with the same inputs:
    1. one step: its RMS deviation from float32 stays below half the model's own test RMSE (its
       sidecar) in every predicted state, i.e. it adds at most 12 % to the model's error in
       quadrature (measured: vx 0.34, vy 0.12, r 0.23 of it);
    2. open-loop rollouts over the horizon (35 steps, 2000 samples): the worst state error at the
       last step, measured vx 0.039 m/s, vy 0.016 m/s, r 0.0097 rad/s, px 0.19 m, py 0.16 m, yaw
       0.013 rad (3-4 x the bf16 kernel's); bounds about twice;
    3. the chosen action of one SMPPI command (K 10000, T 35, the same noise): |du0| measured up to
       2.1e-3 noise sigmas over seeds 1-5 (6e-5 rad of steer); bound 5e-3 sigma.
    Closed-loop equivalence on the race: docs/race/README.md."""
    import json

    _int8_or_skip()
    m = NativeModel(weights["vehicle"])
    T = 35
    x, acts = _vehicle_rollout_starts(m, 2000, T, 0)
    sidecar = json.loads(open(MODELS["vehicle"] + ".json").read())
    test_rmse = np.array(sidecar["metadata"]["test_rmse"][:3])  # vx, vy, r: the network's outputs
    xf, xi = x.copy(), x.copy()
    for t in range(T):
        xf = m.rollout_kernel(xf, acts[t], "avx2", fast_tanh=True)
        xi = m.rollout_kernel(xi, acts[t], "int8", fast_tanh=True)
        if t == 0:
            one_step = np.sqrt(((xi - xf)[:, :3] ** 2).mean(axis=0))
            assert np.all(one_step > 0) and np.all(one_step < 0.5 * test_rmse), (one_step, test_rmse)
    err = np.abs(xi[:, :m.n] - xf[:, :m.n]).max(axis=0)
    assert np.all(err < [0.08, 0.032, 0.02, 0.4, 0.32, 0.027]), err
    sigma = np.array([0.03, 0.5])
    for seed in (1, 3):
        u = [_first_vehicle_action(kernel, seed) for kernel in ("avx2", "int8")]
        assert np.all(np.abs(u[1] - u[0]) < 5e-3 * sigma), (seed, u)


def test_controller_rollouts_default_to_the_fast_tanh_and_libm_stays_selectable() -> None:
    """The controller's rollouts run forward mode 2 (blocked, tc_tanh_f32) unless told otherwise;
    mode 1 (glibc's tanhf) still runs and differs from it by float32 rounding only."""
    cfg = ControllerConfig(feedback="toast", seed=2)
    default, fast, libm = (build_native_controller("pendulum", MODELS["pendulum"], cfg, target="up") for _ in range(3))
    fast.set_forward(2)
    libm.set_forward(1)
    sim, x = _plant("pendulum")
    for unit in (default, fast, libm):
        unit.reset(0.0, x)
    worst = 0.0
    for k in range(40):
        u, u_fast, u_libm = (unit.step(k * 0.01, x) for unit in (default, fast, libm))
        assert np.array_equal(u, u_fast)
        worst = max(worst, float(np.max(np.abs(u_libm - u))))
        with torch.no_grad():
            x = sim(torch.tensor(x[None]), torch.tensor(u[None]))[0].numpy()
    assert 0.0 < worst < 1e-4, worst
    with pytest.raises(NativeError, match="not 0, 1 or 2"):
        default.set_forward(3)


def test_times_the_schedule_cannot_resolve_are_refused() -> None:
    """The FMU fuzzer's finding: a doStep at t = 1e300 (or a reset at t0 = 1e20) made the MPC
    period count loop for ever, as t0 + count * dt_mpc no longer moved. Such times are refused
    with a message; ordinary ones still run."""
    nat = build_native_controller("pendulum", MODELS["pendulum"], ControllerConfig(feedback="toast", seed=1),
                                  target="up")
    with pytest.raises(NativeError, match="schedule's resolution"):
        nat.reset(1e20, [math.pi, 0.0])
    nat.reset(0.0, [math.pi, 0.0])
    nat.step(0.0, [math.pi, 0.0])
    with pytest.raises(NativeError, match="schedule's resolution"):
        nat.step(1e300, [math.pi, 0.0])
    nat.reset(1e6, [math.pi, 0.0])  # 11.6 days in: fine
    assert abs(nat.step(1e6, [math.pi, 0.0])[0]) <= 2.0
    assert abs(nat.step(1e6 + 3600.0, [math.pi, 0.0])[0]) <= 2.0  # an hour-long step: periods skipped
    assert nat.internals()["mpc_updated"] == 1.0
