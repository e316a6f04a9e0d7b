"""The Vehicle FMU under fmpy (and its FMI 2 build under libcosimpy).

Protects: the FMU integrates the same equations as CommonRoad's MB model (trajectories against
`vehicle_dynamics_mb` integrated by scipy with the same actuation), its friction saturation and
zone blending, its low-speed behaviour, FMI 2 = FMI 3, and the error messages for bad parameters.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from plant_models import ensure_fmu
from plant_models import track as T
from plant_models import vehicle
from plant_models.vehicle import VehicleSimulation
from plant_models.fmu_build import start_values

H = 0.01
STATE_OUTPUTS = ["x", "y", "yaw", "vx", "vy", "yaw_rate"]


@pytest.fixture(scope="module")
def fmu3():
    return ensure_fmu("Vehicle", 3)


@pytest.fixture(scope="module")
def fmu2():
    return ensure_fmu("Vehicle", 2)


@pytest.mark.parametrize("version", [3, 2])
def test_fmpy_validate_is_clean(version):
    assert validate_fmu(str(ensure_fmu("Vehicle", version))) == []


def test_spec_defaults_are_the_documented_xc90_derivation():
    """model.toml's start values are the numbers plant_models.vehicle derives (one set)."""
    spec = start_values("Vehicle")
    for name, par in vehicle.XC90.items():
        assert spec[name] == pytest.approx(par.value, rel=1e-12, abs=1e-15), name


# ---- equivalence with the reference, integrated by scipy -------------------------------------

# The reference has no ABS: these comparisons switch ours off (slip_control = 0).
BRAKE_LIMIT = {"step_steer": 9.0, "brake": 9.0, "brake_moderate": 5.0}


def _scenario(kind: str):
    if kind == "step_steer":  # 40 km/h, 0.05 rad road-wheel step at 0.5 s, hold speed
        v0 = 40 / 3.6
        return v0, 5.0, (lambda t: 0.0 if t < 0.5 else 0.05), (lambda t: v0)
    # straight-line brake from 60 km/h: speed_cmd 0 from 0.5 s; at the 9 m/s2 brake limit the
    # rear wheels lock (no ABS), at 5 m/s2 they do not
    v0 = 60 / 3.6
    return v0, 1.6, (lambda t: 0.0), (lambda t: v0 if t < 0.5 else 0.0)


def _reference_trajectory(kind: str) -> np.ndarray:
    """CommonRoad's vehicle_dynamics_mb with our XC90 parameters, driven through an independent
    Python implementation of the FMU's documented actuation (steering actuator; PI speed control
    with torque/power/brake limits), inputs held over each 10 ms step, integrated by RK45."""
    from scipy.integrate import solve_ivp
    from vehiclemodels.init_mb import init_mb
    from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

    spec = start_values("Vehicle")
    p = vehicle.commonroad_parameter_object(vehicle.xc90_values())
    v0, t_end, steer, speed = _scenario(kind)

    def actuation(t, x):
        target = min(max(steer(t), p.steering.min), p.steering.max)
        steer_rate = (target - x[2]) / spec["steer_tau"]
        err = speed(t) - x[3]
        a_pi = spec["speed_kp"] * err + spec["speed_ki"] * x[29]
        w_drive = p.T_se * 0.5 * (x[23] + x[24]) + (1 - p.T_se) * 0.5 * (x[25] + x[26])
        t_lim = min(spec["drive_torque_max"], spec["drive_power_max"] / max(w_drive, 1.0 / p.R_w))
        hi, lo = t_lim / (p.m * p.R_w), -BRAKE_LIMIT[kind]
        if a_pi > hi:
            return steer_rate, hi, (0.0 if err > 0 else err)
        if a_pi < lo:
            return steer_rate, lo, (0.0 if err < 0 else err)
        return steer_rate, a_pi, err

    def rhs(t, x):
        tk = math.floor(t / H + 1e-9) * H  # zero-order hold at the communication points
        steer_rate, accel, d_int = actuation(tk, x)
        return vehicle_dynamics_mb(list(x[:29]), [steer_rate, accel], p) + [d_int]

    x0 = np.array(init_mb([0.0, 0.0, 0.0, v0, 0.0, 0.0, 0.0], p) + [0.0])
    L = p.a + p.b  # the FMU starts with the sprung mass settled (documented deviation from init_mb)
    x0[11] = (p.b * x0[16] + p.a * x0[21]) / L
    x0[8] = (x0[21] - x0[16]) / L
    ts = np.arange(0.0, t_end + 1e-9, H)
    sol = solve_ivp(rhs, (0.0, t_end), x0, method="RK45", t_eval=ts, rtol=1e-9, atol=1e-9, max_step=H)
    assert sol.success
    return sol.y[[0, 1, 4, 3, 10, 5]].T


def _fmu_trajectory(path, kind: str, version: int = 3, **params) -> np.ndarray:
    v0, t_end, steer, speed = _scenario(kind)
    sim = VehicleSimulation(path, version)
    sim.start({"vx0": v0, "slip_control": 0.0, "brake_decel_max": BRAKE_LIMIT[kind], **params})
    out = [sim.get(STATE_OUTPUTS)]
    for k in range(int(round(t_end / H))):
        sim.set("steer_cmd", steer(k * H))
        sim.set("speed_cmd", speed(k * H))
        sim.step(H)
        out.append(sim.get(STATE_OUTPUTS))
    sim.close()
    return np.array(out)


@pytest.fixture(scope="module")
def references():
    return {kind: _reference_trajectory(kind) for kind in BRAKE_LIMIT}


@pytest.mark.parametrize("kind", ["step_steer", "brake"])
def test_trajectory_matches_commonroad_mb(fmu3, references, kind):
    """With reference_tyre = true the FMU solves the reference's ODE: the only difference is RK4
    at 1 ms against RK45 at 1e-9. Halving the FMU's step moves its position by < 1e-4 m in these
    runs (its own discretisation error), so we require 1 mm; measured: 4e-5 m (step steer), 2e-5 m
    (brake, rear wheels locked)."""
    ref = references[kind]
    fmu = _fmu_trajectory(fmu3, kind, reference_tyre=True)
    assert np.hypot(fmu[:, 0] - ref[:, 0], fmu[:, 1] - ref[:, 1]).max() < 1e-3
    assert np.abs(fmu[:, 2] - ref[:, 2]).max() < 1e-4          # yaw [rad]
    assert np.abs(fmu[:, 3:] - ref[:, 3:]).max() < 1e-3        # vx, vy [m/s], yaw rate [rad/s]
    if kind == "step_steer":
        assert ref[-1, 5] > 0.15  # the manoeuvre really turned (yaw rate ~0.19 rad/s)
    else:
        assert ref[-1, 3] < 0.5 * ref[0, 3]  # and really braked


@pytest.mark.parametrize("kind", ["step_steer", "brake_moderate"])
def test_corrected_tyre_stays_close_to_the_reference(fmu3, references, kind):
    """The default (corrected PAC2002) tyre differs from the reference by S_vx outside the sine
    (a 0.05 rad shift of the reference's longitudinal curve at 5 kN), per-side p_vy1 and the slip
    sign of S_vy,kappa: measured 3 cm after 5 s (step steer), 2 cm (brake); bound 0.1 m. (With
    locked rear wheels the yaw direction is decided by these small asymmetries, so that case is
    compared at a brake level without lock-up.)"""
    ref = references[kind]
    fmu = _fmu_trajectory(fmu3, kind)
    assert np.hypot(fmu[:, 0] - ref[:, 0], fmu[:, 1] - ref[:, 1]).max() < 0.1
    assert np.abs(fmu[:, 5] - ref[:, 5]).max() < 0.01


def test_internal_step_above_1ms_is_refused(fmu3, capfd):
    sim = VehicleSimulation(fmu3, 3)
    with pytest.raises(FMICallException):
        sim.start({"internal_step": 2e-3})
    assert "internal_step" in capfd.readouterr().out


def test_abs_keeps_hard_braking_stable(fmu3):
    """9 m/s2 brake demand from 60 km/h: without ABS the rear wheels lock (slip -> 1); with the
    ABS abstraction every slip stays near the tyre's peak and the car stops straight."""
    def run(slip_control):
        sim = VehicleSimulation(fmu3, 3)
        sim.start({"vx0": 60 / 3.6, "slip_control": slip_control})
        names = ["slip_ratio_lf", "slip_ratio_lr", "yaw_rate", "vx", "ax"]
        log = []
        for _ in range(int(1.5 / H)):
            sim.set("speed_cmd", 0.0)
            sim.step(H)
            log.append(sim.get(names))
        sim.close()
        return np.array(log)
    no_abs, with_abs = run(0.0), run(0.2)
    assert no_abs[:, 1].max() > 0.9
    assert with_abs[:, :2].max() < 0.25
    assert np.abs(with_abs[:, 2]).max() < 1e-3
    assert with_abs[-1, 3] < 60 / 3.6 - 1.5 * 7.0  # still decelerates at > 7 m/s2 on average


def test_traction_control_limits_wheel_spin(fmu3):
    """Full drive demand from 5 m/s on mu = 0.45: without traction control the driven wheels
    spin far beyond the tyre's peak slip; with it the driving slip stays near the peak."""
    def run(slip_control):
        sim = VehicleSimulation(fmu3, 3)
        sim.start({"vx0": 5.0, "mu_default": 0.45, "slip_control": slip_control})
        log = []
        for _ in range(int(2.0 / H)):
            sim.set("speed_cmd", 25.0)
            sim.step(H)
            log.append(sim.get(["slip_ratio_lf", "slip_ratio_lr", "vx"]))
        sim.close()
        return np.array(log)
    free, controlled = run(0.0), run(0.2)
    assert free[:, :2].min() < -0.5
    assert controlled[:, :2].min() > -0.2 * 0.45 - 0.02
    assert controlled[-1, 2] > 5.0 + 2.0 * 0.35 * 9.81 * 0.8  # still accelerates near mu g


# ---- friction -----------------------------------------------------------------------------------

def _circle_run(path, mu_zone: float, seconds: float):
    """Fixed steering, slowly rising speed on a circular track fully covered by one zone."""
    R = 40.0
    circle = T.Track((T.Segment(2 * math.pi * R, 1.0 / R),), x0=0.0, y0=-R, psi0=0.0)
    zones = T.ZoneTable(1.0, (T.FrictionZone(0.0, circle.length, mu_zone),), blend=0.0)
    sim = VehicleSimulation(path, 3)
    params = T.fmu_parameters(circle, zones)
    params.update({"vx0": 8.0, "x0": 0.0, "y0": -R, "yaw0": 0.0})
    sim.start(params)
    names = ["ay", "mu_lf", "mu_rf", "mu_lr", "mu_rr", "vx"]
    log = []
    for k in range(int(seconds / H)):
        sim.set("steer_cmd", 0.12)
        sim.set("speed_cmd", 8.0 + 0.25 * k * H)
        sim.step(H)
        log.append(sim.get(names))
    sim.close()
    return np.array(log)


def test_cornering_on_a_low_friction_zone_saturates_at_mu_g(fmu3):
    mu = 0.45
    log = _circle_run(fmu3, mu, 40.0)
    assert np.all(log[:, 1:5] == pytest.approx(mu))          # every wheel on the zone
    ay = np.abs(log[:, 0])
    assert ay.max() <= 1.05 * mu * 9.81
    assert ay.max() >= 0.95 * mu * 9.81                        # the limit was reached
    # saturated: the last 10 s gain speed but no lateral acceleration
    assert np.ptp(ay[-1000:]) < 0.03 * mu * 9.81 and np.ptp(log[-1000:, 5]) > 1.5


def test_zone_boundary_is_crossed_without_a_jump(fmu3):
    """Main straight into corner #6's zone (mu 0.8 from 1.0): per-wheel friction changes at most
    by |delta mu| x (distance per step) / blend, and equals the Python zone function."""
    track = T.build_race_track()
    zones = T.preset_zones("evaluation", track)
    sim = VehicleSimulation(fmu3, 3)
    params = T.fmu_parameters(track, zones)
    params.update({"vx0": 10.0})
    sim.start(params)
    names = ["mu_lf", "mu_lr", "x", "y", "yaw", "vx", "ax"]
    log = []
    for _ in range(int(4.0 / H)):
        sim.set("speed_cmd", 10.0)
        sim.step(H)
        log.append(sim.get(names))
    sim.close()
    log = np.array(log)
    first = zones.zones[0]
    assert first.s_start == pytest.approx(40.0) and first.mu == pytest.approx(0.8)
    dmu = np.abs(np.diff(log[:, 0]))
    allowed = abs(first.mu - zones.mu_default) * log[:, 5].max() * H / zones.blend
    assert dmu.max() <= allowed * 1.01 + 1e-12
    assert log[0, 0] == pytest.approx(1.0) and log[-1, 0] == pytest.approx(0.8)
    assert np.count_nonzero(dmu > 1e-9) >= int(zones.blend / (10.0 * H)) - 1  # spread over the blend
    # same friction as the Python zone function at the wheel contact point
    a = vehicle.xc90_values()["a"]
    t_f = vehicle.xc90_values()["T_f"]
    px = log[:, 2] + a * np.cos(log[:, 4]) - 0.5 * t_f * np.sin(log[:, 4])
    py = log[:, 3] + a * np.sin(log[:, 4]) + 0.5 * t_f * np.cos(log[:, 4])
    s, _ = track.project(px, py)
    np.testing.assert_allclose(log[:, 0], zones.mu_at(s, track.length), atol=1e-9)
    assert np.all(np.isfinite(log[:, 6])) and np.abs(np.diff(log[:, 6])).max() < 0.5


# ---- low speed ----------------------------------------------------------------------------------

def test_brake_to_standstill_and_restart(fmu3):
    sim = VehicleSimulation(fmu3, 3)
    sim.start({"vx0": 12.0, "steer0": 0.1})
    names = ["vx", "vy", "yaw_rate", "omega_lf", "omega_rr", "x", "y"]
    log = []
    for k in range(int(12.0 / H)):
        t = k * H
        sim.set("steer_cmd", 0.1)
        sim.set("speed_cmd", 0.0 if t < 8.0 else 5.0)
        sim.step(H)
        log.append(sim.get(names))
    sim.close()
    log = np.array(log)
    t = np.arange(1, len(log) + 1) * H
    stopped = (t > 5.0) & (t < 8.0)
    assert np.all(np.abs(log[stopped, 0]) < 0.05) and np.all(np.abs(log[stopped, 1]) < 0.05)
    assert np.all(log[:, 3:5] >= 0.0)
    assert np.all(np.isfinite(log))
    pos = log[stopped, 5:7]
    assert np.hypot(*(pos[-1] - pos[0])) < 0.05                # stays where it stopped
    assert log[-1, 0] == pytest.approx(5.0, abs=0.3)          # and drives off again


def test_from_rest_with_zero_commands_nothing_moves(fmu3):
    sim = VehicleSimulation(fmu3, 3)
    sim.start({"steer0": 0.3})
    for _ in range(200):
        sim.step(H)
    out = dict(zip(STATE_OUTPUTS, sim.get(STATE_OUTPUTS)))
    sim.close()
    assert max(abs(out[n]) for n in STATE_OUTPUTS) < 1e-6


# ---- FMI 2 under libcosimpy ---------------------------------------------------------------------

def test_fmi2_build_under_libcosimpy_matches_fmi3_under_fmpy(fmu2, fmu3):
    libcosim = pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    assert libcosim is not None
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(step_size=int(H * 1e9))
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu2), instance_name="vehicle"))
    vr = {(v.name.decode() if isinstance(v.name, bytes) else v.name): v.reference for v in ex.slave_variables(idx)}
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    override = CosimManipulator.create_override()
    ex.add_manipulator(override)
    v0 = 40 / 3.6
    ex.real_initial_value(idx, vr["vx0"], v0)
    ex.real_initial_value(idx, vr["speed_cmd"], v0)
    names = STATE_OUTPUTS + ["roll", "omega_lf", "ay"]
    ex.step(50)
    override.slave_real_values(idx, [vr["steer_cmd"]], [0.05])
    ex.step(250)
    cosim = np.array(observer.last_real_values(idx, [vr[n] for n in names]))

    sim = VehicleSimulation(fmu3, 3)
    sim.start({"vx0": v0})
    sim.set("speed_cmd", v0)
    for k in range(300):
        sim.set("steer_cmd", 0.05 if k >= 50 else 0.0)
        sim.step(H)
    ours = np.array(sim.get(names))
    sim.close()
    assert ours[5] > 0.15
    np.testing.assert_allclose(cosim, ours, rtol=1e-9, atol=1e-9)


# ---- bad parameters -----------------------------------------------------------------------------

@pytest.mark.parametrize("params,expected", [
    ({"mu_default": 0.0}, "mu_default"),
    ({"mu_default": -0.3}, "mu_default"),
    ({"m": -2100.0}, "'m'"),
    ({"m_s": 1500.0}, "m = 2100 must equal m_s + m_uf + m_ur"),
    ({"I_z": 0.0}, "I_z"),
])
def test_bad_scalar_parameters_are_rejected_with_a_message(fmu3, capfd, params, expected):
    sim = VehicleSimulation(fmu3, 3)
    with pytest.raises(FMICallException):
        sim.start(params)
    out = capfd.readouterr().out
    assert expected.strip("'") in out, out


def _track_params(**zone_overrides):
    track = T.build_race_track()
    params = T.fmu_parameters(track, T.preset_zones("validation", track))
    params.update(zone_overrides)
    return params


def _three_zones():
    return _track_params(zone_count=3)


@pytest.mark.parametrize("edit,expected", [
    (lambda p: p["zone_mu"].__setitem__(2, -0.5), "zone_mu must be > 0"),
    (lambda p: p["zone_mu"].__setitem__(7, 0.9), "zone_mu[8] = 0.9 is set beyond zone_count = 6"),
    (lambda p: p.update(zone_count=7), "zone 7 of zone_count = 7 is not set"),
    (lambda p: p["zone_s_end"].__setitem__(6, 300.0), "zone_s_end[7] = 300 is set beyond zone_count = 6"),
    (lambda p: p["zone_s_start"].__setitem__(1, 10.0), "zones must be sorted"),
    (lambda p: p["zone_s_end"].__setitem__(1, 30.0), "only the last zone may wrap past the start line"),
    (lambda p: p["zone_s_end"].__setitem__(0, 150.0), "must not overlap"),
    (lambda p: p["track_length"].__setitem__(0, 60.0), "track is not closed"),
    (lambda p: p.update(track_segment_count=0), "track_length[1] = 50 is set beyond track_segment_count = 0"),
])
def test_bad_zone_and_track_tables_are_rejected_with_a_message(fmu3, capfd, edit, expected):
    params = _track_params()
    params = {k: (list(v) if isinstance(v, list) else v) for k, v in params.items()}
    edit(params)
    sim = VehicleSimulation(fmu3, 3)
    with pytest.raises(FMICallException):
        sim.start(params)
    out = capfd.readouterr().out
    assert expected in out, out


def test_zone_array_of_wrong_length_is_rejected_by_the_fmu(fmu3, capfd):
    sim = VehicleSimulation(fmu3, 3)
    sim.fmu.instantiate()
    sim.fmu.enterInitializationMode(startTime=0.0)
    with pytest.raises(FMICallException):
        sim.fmu.setFloat64(sim.vr("zone_mu"), [0.5] * 5)  # the array holds 24
    out = capfd.readouterr().out
    assert "nValues is 5 but the value references hold 24 values (variable 'zone_mu'" in out, out
    sim.fmu.freeInstance()


def test_mismatched_zone_arrays_are_rejected_in_python():
    with pytest.raises(ValueError, match="mismatched lengths: s_start 3, s_end 2, mu 3"):
        T.ZoneTable.from_arrays(1.0, [10.0, 100.0, 300.0], [50.0, 150.0], [0.5, 0.6, 0.7])
    with pytest.raises(ValueError, match="mu = 0.0 must be > 0"):
        T.ZoneTable.from_arrays(1.0, [10.0], [50.0], [0.0])


def test_rollover_stops_with_an_error(fmu3, capfd):
    """Beyond roll_limit the MB model (no bump stops) is invalid: the step fails, naming it."""
    sim = VehicleSimulation(fmu3, 3)
    sim.start({"vx0": 20.0, "roll_limit": 0.05})
    with pytest.raises(FMICallException):
        for _ in range(300):
            sim.set("speed_cmd", 20.0)
            sim.set("steer_cmd", 0.2)
            sim.step(H)
    assert "rolled over" in capfd.readouterr().out


# Memory safety of the Vehicle binary: tests/test_fmu_memcheck.py runs the harness on it.


def test_random_commands_on_the_track_stay_finite_and_physical(fmu3):
    """Seeded random steering and speed jumps on the validation friction set for 30 s: every
    output finite, wheels never backwards, no wheel runaway, the car never leaves its envelope."""
    track = T.build_race_track()
    zones = T.preset_zones("validation", track)
    rng = np.random.default_rng(1)
    names = ["vx", "vy", "yaw_rate", "roll", "omega_lf", "omega_rf", "omega_lr", "omega_rr", "ay", "ax"]
    for _ in range(2):
        sim = VehicleSimulation(fmu3, 3)
        params = T.fmu_parameters(track, zones)
        params["vx0"] = float(rng.uniform(0.0, 20.0))
        sim.start(params)
        log = []
        steer = speed = 0.0
        for k in range(3000):
            if k % 50 == 0:
                speed = float(rng.uniform(0.0, 25.0))
                steer = float(rng.uniform(-0.5, 0.5)) * (0.3 if speed > 10 else 1.0)
            sim.set("steer_cmd", steer)
            sim.set("speed_cmd", speed)
            sim.step(H)
            log.append(sim.get(names))
        sim.close()
        log = np.array(log)
        assert np.all(np.isfinite(log))
        assert np.all(log[:, 4:8] >= 0.0)
        surface = log[:, 4:8] * vehicle.xc90_values()["R_w"]
        assert np.all(surface <= np.hypot(log[:, 0], log[:, 1])[:, None] * 1.5 + 3.0)  # no runaway spin
        assert np.abs(log[:, 8]).max() < 1.3 * 9.81 and np.abs(log[:, 3]).max() < 0.35
