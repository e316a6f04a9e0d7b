"""The C multi-body model's state derivative against CommonRoad's `vehicle_dynamics_mb`.

Protects: equation equivalence of our C model (fmu_src/vehicle/vehicle_mb.c, reference mode,
through its test entry point) with the independent reference implementation, on the
reference's own golden vectors and on random states; and the plant-mode properties the FMU
relies on (friction scaling keeps stiffness, finite forces at standstill, lifted wheels).
"""
from __future__ import annotations

import ast
import math
import pathlib

import numpy as np
import pytest

vehiclemodels = pytest.importorskip("vehiclemodels")
from vehiclemodels.init_mb import init_mb  # noqa: E402
from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb  # noqa: E402
from vehiclemodels.vehicle_parameters import setup_vehicle_parameters  # noqa: E402

from plant_models import vehicle  # noqa: E402

RTOL = 1e-6
ATOL = 1e-9


def _golden_mb_vectors():
    """x_mb, u and f_mb_gt as written in the reference package's own unit test."""
    path = pathlib.Path(vehiclemodels.__file__).parent / "unit_tests" / "test_derivatives.py"
    tree = ast.parse(path.read_text())
    found: dict[str, object] = {}
    env: dict[str, float] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef) and node.name in ("setUp", "test_mb"):
            for stmt in node.body:
                if isinstance(stmt, ast.Assign) and isinstance(stmt.targets[0], ast.Name):
                    name = stmt.targets[0].id
                    if name in ("x_mb", "f_mb_gt"):
                        found[name] = ast.literal_eval(stmt.value)
                    elif name in ("g", "v_delta", "acc"):
                        env[name] = float(eval(compile(ast.Expression(stmt.value), str(path), "eval"),
                                               {"__builtins__": {}}, dict(env)))
    assert {"x_mb", "f_mb_gt"} <= found.keys() and {"v_delta", "acc"} <= env.keys(), \
        "reference unit test layout changed"
    return np.array(found["x_mb"]), np.array([env["v_delta"], env["acc"]]), np.array(found["f_mb_gt"])


def test_golden_vector_of_the_reference_unit_test():
    x, u, f_gt = _golden_mb_vectors()
    lib = vehicle.c_model_library()
    f = lib.reference_derivative(vehicle.commonroad_values(2), x, u)
    np.testing.assert_allclose(f, f_gt, rtol=RTOL, atol=ATOL)
    # and the installed reference still produces its own golden vector
    np.testing.assert_allclose(vehicle_dynamics_mb(list(x), list(u), setup_vehicle_parameters(2)), f_gt,
                               rtol=RTOL, atol=ATOL)


def _random_state(rng: np.random.Generator, p, vx_range=(2.0, 30.0)) -> list[float]:
    vel = rng.uniform(*vx_range)
    beta = rng.uniform(-0.1, 0.1)
    x = np.array(init_mb([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-0.3, 0.3), vel,
                          rng.uniform(-math.pi, math.pi), rng.uniform(-0.5, 0.5), beta], p))
    # perturb the body, suspension and compliance states around the static solution
    scale = np.zeros(29)
    scale[[6, 8, 13, 18]] = 0.02          # roll, pitch, axle roll angles [rad]
    scale[[7, 9, 14, 19]] = 0.2           # their rates [rad/s]
    scale[[11, 16, 21]] = 0.01            # heave, axle heights [m]
    scale[[12, 17, 22]] = 0.1             # vertical velocities [m/s]
    scale[[15, 20]] = 0.3                 # axle lateral velocities [m/s]
    scale[[27, 28]] = 0.005               # compliant-joint deflections [m]
    x = x + rng.normal(0.0, 1.0, 29) * scale
    x[23:27] = x[3] / p.R_w * (1.0 + rng.uniform(-0.15, 0.15, 4))  # driving and braking slip
    return list(x)


@pytest.mark.parametrize("vehicle_id", [1, 2, 3, "xc90"])
def test_random_states_match_reference(vehicle_id):
    rng = np.random.default_rng(12345 if vehicle_id == "xc90" else vehicle_id)
    if vehicle_id == "xc90":
        values = vehicle.xc90_values()
        p = vehicle.commonroad_parameter_object(values)
    else:
        values = vehicle.commonroad_values(vehicle_id)
        p = setup_vehicle_parameters(vehicle_id)
    lib = vehicle.c_model_library()
    worst = 0.0
    for _ in range(200):
        x = _random_state(rng, p)
        u = [rng.uniform(-0.6, 0.6), rng.uniform(-12.0, 12.0)]  # also beyond the input constraints
        f_ref = np.array(vehicle_dynamics_mb(list(x), list(u), p))
        f = lib.reference_derivative(values, x, u)
        np.testing.assert_allclose(f, f_ref, rtol=RTOL, atol=ATOL)
        worst = max(worst, float(np.max(np.abs(f - f_ref) / np.maximum(np.abs(f_ref), 1.0))))
    assert worst < RTOL


def test_kinematic_branch_and_negative_wheel_spin_match_reference():
    p = setup_vehicle_parameters(2)
    values = vehicle.commonroad_values(2)
    lib = vehicle.c_model_library()
    rng = np.random.default_rng(7)
    for k in range(50):
        x = _random_state(rng, p, vx_range=(0.01, 0.09) if k % 2 == 0 else (2.0, 10.0))
        if k % 2 == 1:
            x[23 + k % 4] = -abs(x[23 + k % 4]) * 0.1   # a wheel spinning backwards
        u = [rng.uniform(-0.5, 0.5), rng.uniform(-5.0, 5.0)]
        f_ref = np.array(vehicle_dynamics_mb(list(x), list(u), p))
        f = lib.reference_derivative(values, x, u)
        np.testing.assert_allclose(f, f_ref, rtol=RTOL, atol=ATOL)


def _xc90_state(vel: float, omega_factor: float = 1.0, beta: float = 0.0, yaw_rate: float = 0.0):
    values = vehicle.xc90_values()
    p = vehicle.commonroad_parameter_object(values)
    x = np.array(init_mb([0.0, 0.0, 0.0, vel, 0.0, yaw_rate, beta], p))
    x[23:27] *= omega_factor
    return values, x


def test_plant_mode_friction_scales_peak_and_keeps_stiffness():
    """mu scales p_dx1/p_dy1 (the peak) while the cornering stiffness B C D stays (LMUY)."""
    lib = vehicle.c_model_library()
    values, x = _xc90_state(15.0)
    zero_t = np.zeros(4)

    def front_fy(alpha_deg: float, mu: float) -> float:
        xs = x.copy()
        xs[2] = -math.radians(alpha_deg)  # steer right: positive slip angle at the front
        _, aux = lib.derivative(values, xs, 0.0, zero_t, np.full(4, mu))
        return float(aux["F_y"][0])

    small = 0.05
    k1 = front_fy(small, 1.0) - front_fy(-small, 1.0)
    k45 = front_fy(small, 0.45) - front_fy(-small, 0.45)
    assert k45 == pytest.approx(k1, rel=0.02)
    peak1 = max(abs(front_fy(a, 1.0)) for a in np.linspace(2, 20, 37))
    peak45 = max(abs(front_fy(a, 0.45)) for a in np.linspace(2, 20, 37))
    assert peak45 / peak1 == pytest.approx(0.45, rel=0.03)
    _, aux = lib.derivative(values, x, 0.0, zero_t, np.ones(4))
    assert peak1 / aux["F_z"][0] == pytest.approx(1.0489, rel=0.05)


def test_plant_mode_standstill_has_no_tyre_forces_and_stays_finite():
    lib = vehicle.c_model_library()
    values, x = _xc90_state(0.0)
    x[2] = 0.3  # steered, at rest
    f, aux = lib.derivative(values, x, 0.0, np.zeros(4), np.ones(4), v_eps=1.0)
    assert np.all(np.isfinite(f))
    assert np.allclose(aux["F_y"], 0.0, atol=1e-6) and np.allclose(aux["F_x"], 0.0, atol=1e-6)
    assert np.allclose(f[:2], 0.0) and abs(f[3]) < 1e-9 and abs(f[5]) < 1e-9
    # brake torque at rest does not spin the wheels backwards
    f, _ = lib.derivative(values, x, 0.0, np.full(4, -2000.0), np.ones(4))
    assert np.all(f[23:27] == 0.0)


def test_plant_mode_lifted_wheel_carries_no_force():
    lib = vehicle.c_model_library()
    values, x = _xc90_state(10.0, omega_factor=0.8)  # braking slip
    x[16] -= 0.5  # front axle lifted far above its static height
    f, aux = lib.derivative(values, x, 0.0, np.zeros(4), np.ones(4))
    assert np.all(aux["F_z"][:2] == 0.0) and np.all(aux["F_x"][:2] == 0.0) and np.all(aux["F_y"][:2] == 0.0)
    assert np.all(np.isfinite(f))


def test_plant_mode_differs_from_reference_only_by_documented_tyre_fixes():
    """Same slips; forces differ only by the S_vx placement (the reference puts p_vx1 F_z, in
    newtons, inside the sine as an angle) and the slip sign of the combined-slip S_vy term."""
    lib = vehicle.c_model_library()
    values, x = _xc90_state(15.0, omega_factor=0.97, yaw_rate=0.2, beta=0.02)
    x[2] = 0.05
    _, plant = lib.derivative(values, x, 0.0, np.zeros(4), np.ones(4), mode="plant")
    _, ref = lib.derivative(values, x, 0.0, np.zeros(4), np.ones(4), mode="reference")
    np.testing.assert_allclose(plant["slip"], ref["slip"], rtol=1e-12)
    np.testing.assert_allclose(plant["alpha"], ref["alpha"], rtol=1e-9, atol=1e-12)
    fz = np.abs(ref["F_z"])
    s_vx = np.abs(values["p_vx1"] * fz)                     # the misplaced shift [rad]
    bound_x = 1.05 * (values["p_dx1"] * fz + 1.0) * s_vx     # |sin(a + s) - sin(a)| <= |s|
    assert np.all(np.abs(plant["F_x"] - ref["F_x"]) <= bound_x)
    assert np.any(np.abs(plant["F_x"] - ref["F_x"]) > 0.1 * bound_x)   # the fix is in effect
    bound_y = 2.0 * abs(values["r_vy1"]) * values["p_dy1"] * 1.1 * fz  # 2 |S_vy,kappa| upper bound
    assert np.all(np.abs(plant["F_y"] - ref["F_y"]) <= bound_y)


def test_plant_mode_with_reference_tyre_equals_reference_above_v_eps():
    """The FMU's formulation with reference_tyre = true is the reference's equations wherever
    the low-speed guards are inactive (all wheel speeds above v_eps, loaded tyres): the
    FMU-vs-scipy trajectory test then isolates integration and actuation."""
    lib = vehicle.c_model_library()
    values = vehicle.xc90_values()
    p = vehicle.commonroad_parameter_object(values)
    rng = np.random.default_rng(99)
    checked = 0
    for _ in range(100):
        x = _random_state(rng, p, vx_range=(6.0, 30.0))
        accel = rng.uniform(-8.0, 3.0)
        steer_rate = rng.uniform(-0.5, 0.5)
        f_ref = lib.reference_derivative(values, x, [steer_rate, accel])
        T = p.m * p.R_w * accel
        share = (p.T_se if accel > 0 else p.T_sb)
        torque = [0.5 * share * T, 0.5 * share * T, 0.5 * (1 - share) * T, 0.5 * (1 - share) * T]
        a_c = float(np.clip(accel, -p.longitudinal.a_max, p.longitudinal.a_max * p.longitudinal.v_switch / x[3]))
        _, ref_aux = lib.derivative(values, x, steer_rate, torque, np.ones(4), mode="reference", accel=accel)
        if a_c != accel or np.any(ref_aux["F_z"] <= 0.0):
            continue  # input constraint active, or a tyre in tension (the plant clamps F_z >= 0)
        checked += 1
        f, _ = lib.derivative(values, x, steer_rate, torque, np.ones(4), mode="plant_reference_tyre", v_eps=3.0)
        np.testing.assert_allclose(f, f_ref, rtol=1e-9, atol=1e-9)
    assert checked >= 30


def test_plant_lateral_force_is_continuous_when_camber_crosses_zero():
    """The reference switches p_vy1 F_z with sign(camber); the plant mirrors it per side."""
    lib = vehicle.c_model_library()
    values, x = _xc90_state(15.0)
    # settled suspension (zero deflection): camber = roll angle on every wheel
    x[11] = (values["b"] * x[16] + values["a"] * x[21]) / (values["a"] + values["b"])
    x[8] = (x[21] - x[16]) / (values["a"] + values["b"])
    fy = {}
    for mode in ("plant", "reference"):
        out = []
        for roll in (-1e-6, 1e-6):
            xs = x.copy()
            xs[6] = xs[13] = xs[18] = roll
            _, aux = lib.derivative(values, xs, 0.0, np.zeros(4), np.ones(4), mode=mode)
            out.append(aux["F_y"].sum())
        fy[mode] = out
    fz = 4 * 5000.0
    assert abs(fy["plant"][1] - fy["plant"][0]) < 1e-3 * fz
    assert abs(fy["reference"][1] - fy["reference"][0]) > 0.03 * fz  # the jump we avoid


def test_friction_factor_is_the_reference_with_scaled_peaks():
    """mu on a wheel = the reference tyre with p_dx1, p_dy1 and the vertical shifts (p_vx1,
    p_vy1, p_vy3) scaled by mu: PAC2002's lambda_mu convention, stiffness kept."""
    lib = vehicle.c_model_library()
    values = vehicle.xc90_values()
    rng = np.random.default_rng(21)
    p = vehicle.commonroad_parameter_object(values)
    checked = 0
    for mu in (0.45, 0.8):
        scaled = dict(values)
        for name in ("p_dx1", "p_dy1", "p_vx1", "p_vy1", "p_vy3"):
            scaled[name] = values[name] * mu
        p_scaled = vehicle.commonroad_parameter_object(scaled)
        for _ in range(40):
            x = _random_state(rng, p, vx_range=(6.0, 25.0))
            _, aux = lib.derivative(values, x, 0.0, np.zeros(4), np.ones(4), mode="reference")
            if np.any(aux["F_z"] <= 0):
                continue
            accel = rng.uniform(-6.0, 2.0)
            T = p.m * p.R_w * accel
            share = p.T_se if accel > 0 else p.T_sb
            torque = [0.5 * share * T] * 2 + [0.5 * (1 - share) * T] * 2
            f, _ = lib.derivative(values, x, 0.1, torque, np.full(4, mu), mode="plant_reference_tyre", v_eps=3.0)
            f_ref = np.array(vehicle_dynamics_mb(list(x), [0.1, accel], p_scaled))
            np.testing.assert_allclose(f, f_ref, rtol=1e-9, atol=1e-9)
            checked += 1
    assert checked >= 20
