"""The multi-body vehicle plant: parameters (with sources), FMU variables, and the C model's
test entry point (a small shared library loaded through ctypes).

The C model (`fmu_src/vehicle/vehicle_mb.c`) follows the CommonRoad multi-body (MB) model's
equations. Tests compare it with `commonroad-vehicle-models` (import `vehiclemodels`), which is a
test dependency only; nothing here imports it at module level.
"""
from __future__ import annotations

import ctypes
import os
import pathlib
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plant_models import fmu_build

VEHICLE_SRC = fmu_build.FMU_SRC / "vehicle"  # the model's C sources (the source checkout's, see fmu_build)
TEST_LIB_DIR = fmu_build.BUILD_DIR / "vehicle_test"
TEST_LIB_SOURCES = ("vehicle_mb.c", "test_entry/vehicle_test_entry.c")
TEST_LIB_HEADERS = ("vehicle_mb.h",)

N_STATES = 29
GRAVITY = 9.81

# CommonRoad parameter-object paths for the names of the C parameter list that are not plain
# attributes (steering and longitudinal constraints live in sub-structures there).
_COMMONROAD_ALIASES = {
    "steer_min": ("steering", "min"),
    "steer_max": ("steering", "max"),
    "steer_rate_min": ("steering", "v_min"),
    "steer_rate_max": ("steering", "v_max"),
    "a_max": ("longitudinal", "a_max"),
    "v_switch": ("longitudinal", "v_switch"),
    "v_min": ("longitudinal", "v_min"),
    "v_max": ("longitudinal", "v_max"),
}


@dataclass(frozen=True)
class Parameter:
    """One model parameter: value in SI units and where the number comes from."""

    value: float
    unit: str
    source: str


# PAC2002 tyre: the ADAMS example tyre that all CommonRoad parameter sets use (scale factors 1).
_TYRE_SOURCE = "CommonRoad parameters_tire.yaml (ADAMS PAC2002 example tyre), unchanged"
TYRE = {
    name: Parameter(value, "-", _TYRE_SOURCE)
    for name, value in {
        "p_cx1": 1.6411, "p_dx1": 1.1739, "p_dx3": 0.0, "p_ex1": 0.46403, "p_kx1": 22.303,
        "p_hx1": 0.0012297, "p_vx1": -8.8098e-06, "r_bx1": 13.276, "r_bx2": -13.778,
        "r_cx1": 1.2568, "r_ex1": 0.65225, "r_hx1": 0.0050722,
        "p_cy1": 1.3507, "p_dy1": 1.0489, "p_dy3": -2.8821, "p_ey1": -0.0074722,
        "p_ky1": -21.92, "p_hy1": 0.0026747, "p_hy3": 0.031415, "p_vy1": 0.037318,
        "p_vy3": -0.32931, "r_by1": 7.1433, "r_by2": 9.1916, "r_by3": -0.027856,
        "r_cy1": 1.0719, "r_ey1": -0.27572, "r_hy1": 5.7448e-06, "r_vy1": -0.027825,
        "r_vy3": -0.27568, "r_vy4": 12.12, "r_vy5": 1.9, "r_vy6": -10.704,
    }.items()
}

# XC90-like large SUV. Headline figures (mass, wheelbase, track, CG height, wheel radius) are
# the project's plausible XC90 figures (notes/vehicle.md, not verified against Volvo data); the
# rest is derived from CommonRoad parameter set 3 (VW Vanagon, "V3") by the scaling rule given
# with each value: masses and loads scale springs at constant natural frequency, inertias scale
# with mass times length squared.
_M, _M_UF, _M_UR = 2100.0, 110.0, 110.0
_M_S = _M - _M_UF - _M_UR
_L, _A = 2.984, 1.343  # wheelbase; CG 45 % of the wheelbase behind the front axle (55/45 split)
_B = _L - _A
_T_F, _T_R = 1.665, 1.661
_H_CG, _R_W = 0.70, 0.37
# Vanagon (V3) reference values used by the scaling rules.
_V3 = dict(m_s=1316.6086552490374, m_u=81.14428941630796, a=1.1507916024, b=1.3211363976,
           T_f=1.574292, T_r=1.543812, I_Phi_s=479.88430581318335, I_y_s=2204.322715845899,
           I_z=2473.1176915564442, m=1478.8979637767998, K_sf=33577.44305875984,
           K_sdf=2405.564099800005, K_sr=39125.020607598424, K_sdr=2769.727219182409,
           K_tsf=-33948.217142834066, K_tsr=-7731.374238208578, K_zt=212641.56722464017,
           I_uf=50.276902138127426, I_ur=48.34891545742069, K_lt=1.2231329122034703e-05)
_V3_L = _V3["a"] + _V3["b"]
_LOAD_F = (_M_S * _B / _L) / (_V3["m_s"] * _V3["b"] / _V3_L)  # front sprung-load ratio XC90/V3
_LOAD_R = (_M_S * _A / _L) / (_V3["m_s"] * _V3["a"] / _V3_L)
_MASS_RATIO = _M / _V3["m"]

XC90 = {
    "m": Parameter(_M, "kg", "XC90 kerb mass ~2000 kg + driver/fuel (notes/vehicle.md: about 2100 kg)"),
    "m_s": Parameter(_M_S, "kg", "m - m_uf - m_ur"),
    "m_uf": Parameter(_M_UF, "kg", "front unsprung mass per axle: ~55 kg per corner for 20-inch wheel, brake, upright (estimate)"),
    "m_ur": Parameter(_M_UR, "kg", "rear unsprung mass per axle, as front (estimate)"),
    "a": Parameter(_A, "m", "0.45 x wheelbase 2.984 m: 55/45 front/rear static load (front-engined AWD SUV, estimate)"),
    "b": Parameter(_B, "m", "wheelbase 2.984 m (XC90 II) minus a"),
    "I_Phi_s": Parameter(_V3["I_Phi_s"] * (_M_S / _V3["m_s"]) * ((_T_F + _T_R) / (_V3["T_f"] + _V3["T_r"])) ** 2,
                         "kg m^2", "V3 roll inertia x sprung-mass ratio x track-width ratio squared"),
    "I_y_s": Parameter(_V3["I_y_s"] * (_M_S / _V3["m_s"]) * (_L / _V3_L) ** 2,
                       "kg m^2", "V3 pitch inertia x sprung-mass ratio x wheelbase ratio squared"),
    "I_z": Parameter(_V3["I_z"] * _MASS_RATIO * (_L / _V3_L) ** 2,
                     "kg m^2", "V3 yaw inertia x mass ratio x wheelbase ratio squared (k_z/L = 0.52)"),
    "I_xz_s": Parameter(0.0, "kg m^2", "0 as in all CommonRoad sets"),
    "K_sf": Parameter(_V3["K_sf"] * _LOAD_F, "N/m", "V3 front spring x front sprung-load ratio (same ride frequency)"),
    "K_sdf": Parameter(_V3["K_sdf"] * _LOAD_F, "N s/m", "V3 front damper x front load ratio (same damping ratio)"),
    "K_sr": Parameter(_V3["K_sr"] * _LOAD_R, "N/m", "V3 rear spring x rear sprung-load ratio (same ride frequency)"),
    "K_sdr": Parameter(_V3["K_sdr"] * _LOAD_R, "N s/m", "V3 rear damper x rear load ratio (same damping ratio)"),
    "T_f": Parameter(_T_F, "m", "XC90 II front track 1.665 m (notes: track 1.66 m)"),
    "T_r": Parameter(_T_R, "m", "XC90 II rear track 1.661 m"),
    "K_ras": Parameter(175186.65943700788, "N/m", "compliant-pin lateral rate, same value in all CommonRoad sets"),
    "K_tsf": Parameter(_V3["K_tsf"] * _LOAD_F * (_T_F / _V3["T_f"]) ** 2, "N m/rad",
                       "V3 auxiliary torsion roll stiffness x front load ratio x track ratio squared"),
    "K_tsr": Parameter(_V3["K_tsr"] * _LOAD_R * (_T_R / _V3["T_r"]) ** 2, "N m/rad",
                       "V3 auxiliary torsion roll stiffness x rear load ratio x track ratio squared"),
    "K_rad": Parameter(10215.732056044453, "N s/m", "compliant-pin damping, same value in all CommonRoad sets"),
    "K_zt": Parameter(_V3["K_zt"] * _MASS_RATIO, "N/m", "V3 tyre vertical rate x mass ratio (same static tyre deflection)"),
    "h_cg": Parameter(_H_CG, "m", "notes/vehicle.md: about 0.70 m"),
    "h_raf": Parameter(0.0, "m", "0 as in all CommonRoad sets"),
    "h_rar": Parameter(0.0, "m", "0 as in all CommonRoad sets"),
    "h_s": Parameter((_M * _H_CG - (_M_UF + _M_UR) * _R_W) / _M_S, "m",
                     "from h_cg: (m h_cg - (m_uf + m_ur) R_w) / m_s, unsprung CG at the wheel centre"),
    "I_uf": Parameter(_V3["I_uf"] * (_M_UF / _V3["m_u"]) * (_T_F / _V3["T_f"]) ** 2, "kg m^2",
                      "V3 front unsprung roll inertia x unsprung-mass ratio x track ratio squared"),
    "I_ur": Parameter(_V3["I_ur"] * (_M_UR / _V3["m_u"]) * (_T_R / _V3["T_r"]) ** 2, "kg m^2",
                      "V3 rear unsprung roll inertia x unsprung-mass ratio x track ratio squared"),
    "I_y_w": Parameter(2.2, "kg m^2", "wheel + 275/45 R20 tyre, ~28 kg at 0.28 m radius of gyration (estimate)"),
    "K_lt": Parameter(_V3["K_lt"] / _MASS_RATIO, "m/N", "V3 lateral compliance / mass ratio (same deflection at the same ay)"),
    "R_w": Parameter(_R_W, "m", "notes/vehicle.md: wheel radius 0.37 m (275/45 R20 loaded radius)"),
    "T_sb": Parameter(0.66, "-", "front share of brake torque, CommonRoad set 2 value (typical front-heavy SUV)"),
    "T_se": Parameter(0.6, "-", "front share of drive torque: front-biased on-demand AWD (abstraction, estimate)"),
    "D_f": Parameter(-0.32808398950131235, "rad/m", "V3 camber change rate (front)"),
    "D_r": Parameter(-0.32808398950131235, "rad/m", "V3 camber change rate (rear)"),
    "E_f": Parameter(0.0, "rad/m^2", "0 as in all CommonRoad sets"),
    "E_r": Parameter(0.0, "rad/m^2", "0 as in all CommonRoad sets"),
    **TYRE,
    "steer_min": Parameter(-0.53, "rad", "road-wheel lock from the 11.8 m kerb-to-kerb turning circle: atan(L / (R - T/2))"),
    "steer_max": Parameter(0.53, "rad", "as steer_min"),
    "steer_rate_min": Parameter(-0.7, "rad/s", "~650 deg/s at the steering wheel / ratio 16 (EPS capability, estimate)"),
    "steer_rate_max": Parameter(0.7, "rad/s", "as steer_rate_min"),
    "a_max": Parameter(11.5, "m/s^2", "reference-mode acceleration limit only (CommonRoad value); the FMU uses the powertrain limits"),
    "v_switch": Parameter(7.824, "m/s", "reference-mode only (CommonRoad V3 value)"),
    "v_min": Parameter(-11.2, "m/s", "reference-mode only (CommonRoad V3 value)"),
    "v_max": Parameter(50.0, "m/s", "XC90 top speed limited to 180 km/h (reference-mode constraint only)"),
}


# What each parameter is (CommonRoad vehicle-model documentation, Tab. 6 and 7; PAC2002 names).
MEANING = {
    "m": "total vehicle mass", "m_s": "sprung mass", "m_uf": "front unsprung mass (axle)",
    "m_ur": "rear unsprung mass (axle)", "a": "sprung-mass CG to front axle", "b": "sprung-mass CG to rear axle",
    "I_Phi_s": "sprung-mass roll inertia", "I_y_s": "sprung-mass pitch inertia", "I_z": "yaw inertia",
    "I_xz_s": "sprung-mass roll-yaw product of inertia", "K_sf": "front suspension spring rate (per wheel)",
    "K_sdf": "front suspension damping rate (per wheel)", "K_sr": "rear suspension spring rate (per wheel)",
    "K_sdr": "rear suspension damping rate (per wheel)", "T_f": "front track width", "T_r": "rear track width",
    "K_ras": "lateral spring rate of the compliant joint sprung/unsprung",
    "K_tsf": "front auxiliary torsion roll stiffness (normally negative)",
    "K_tsr": "rear auxiliary torsion roll stiffness (normally negative)",
    "K_rad": "damping rate of the compliant joint", "K_zt": "tyre vertical spring rate",
    "h_cg": "CG height of the total mass", "h_raf": "front roll-axis height", "h_rar": "rear roll-axis height",
    "h_s": "sprung-mass CG height", "I_uf": "front unsprung roll inertia", "I_ur": "rear unsprung roll inertia",
    "I_y_w": "wheel spin inertia", "K_lt": "lateral compliance of tyre, wheel and suspension (per tyre)",
    "R_w": "effective wheel radius", "T_sb": "front share of brake torque", "T_se": "front share of drive torque",
    "D_f": "front camber change per suspension travel", "D_r": "rear camber change per suspension travel",
    "E_f": "front camber change, quadratic term", "E_r": "rear camber change, quadratic term",
    "p_cx1": "PAC2002 longitudinal shape factor C_x", "p_dx1": "PAC2002 longitudinal peak friction mu_x (scaled by road mu)",
    "p_dx3": "PAC2002 camber dependence of mu_x", "p_ex1": "PAC2002 longitudinal curvature E_x",
    "p_kx1": "PAC2002 longitudinal slip stiffness / F_z", "p_hx1": "PAC2002 longitudinal horizontal shift",
    "p_vx1": "PAC2002 longitudinal vertical shift / F_z", "r_bx1": "PAC2002 combined-slip x: B factor",
    "r_bx2": "PAC2002 combined-slip x: B variation with slip", "r_cx1": "PAC2002 combined-slip x: shape factor",
    "r_ex1": "PAC2002 combined-slip x: curvature", "r_hx1": "PAC2002 combined-slip x: horizontal shift",
    "p_cy1": "PAC2002 lateral shape factor C_y", "p_dy1": "PAC2002 lateral peak friction mu_y (scaled by road mu)",
    "p_dy3": "PAC2002 camber dependence of mu_y", "p_ey1": "PAC2002 lateral curvature E_y",
    "p_ky1": "PAC2002 cornering stiffness / F_z", "p_hy1": "PAC2002 lateral horizontal shift",
    "p_hy3": "PAC2002 camber dependence of the horizontal shift", "p_vy1": "PAC2002 lateral vertical shift / F_z",
    "p_vy3": "PAC2002 camber dependence of the vertical shift", "r_by1": "PAC2002 combined-slip y: B factor",
    "r_by2": "PAC2002 combined-slip y: B variation with slip angle", "r_by3": "PAC2002 combined-slip y: slip-angle shift",
    "r_cy1": "PAC2002 combined-slip y: shape factor", "r_ey1": "PAC2002 combined-slip y: curvature",
    "r_hy1": "PAC2002 combined-slip y: horizontal shift", "r_vy1": "PAC2002 slip-induced side force / mu_y F_z",
    "r_vy3": "PAC2002 slip-induced side force, camber term", "r_vy4": "PAC2002 slip-induced side force, slip-angle term",
    "r_vy5": "PAC2002 slip-induced side force, shape", "r_vy6": "PAC2002 slip-induced side force, slip term",
    "steer_min": "road-wheel steering angle lower limit", "steer_max": "road-wheel steering angle upper limit",
    "steer_rate_min": "steering-rate lower limit", "steer_rate_max": "steering-rate upper limit",
    "a_max": "acceleration limit of the reference's input constraint",
    "v_switch": "speed above which the reference's acceleration limit falls as 1/v",
    "v_min": "reference's lower speed limit", "v_max": "reference's upper speed limit",
}


def xc90_values() -> dict[str, float]:
    """The XC90-like parameter set as plain floats, by C parameter name."""
    return {name: p.value for name, p in XC90.items()}


def commonroad_values(vehicle_id: int) -> dict[str, float]:
    """A CommonRoad parameter set (1-3) flattened to the C parameter names (test dependency)."""
    from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

    p = setup_vehicle_parameters(vehicle_id=vehicle_id)
    out: dict[str, float] = {}
    for name in c_model_library().param_names:
        if name in _COMMONROAD_ALIASES:
            group, attr = _COMMONROAD_ALIASES[name]
            out[name] = float(getattr(getattr(p, group), attr))
        elif hasattr(p.tire, name):
            out[name] = float(getattr(p.tire, name))
        else:
            out[name] = float(getattr(p, name))
    return out


def commonroad_parameter_object(values: dict[str, float]):
    """A CommonRoad VehicleParameters object holding `values` (to run the reference on our set)."""
    from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

    p = setup_vehicle_parameters(vehicle_id=3)
    for name, value in values.items():
        if name in _COMMONROAD_ALIASES:
            group, attr = _COMMONROAD_ALIASES[name]
            setattr(getattr(p, group), attr, value)
        elif hasattr(p.tire, name):
            setattr(p.tire, name, value)
        else:
            setattr(p, name, value)
    return p


def _stale(target: pathlib.Path, sources: list[pathlib.Path]) -> bool:
    if not target.exists():
        return True
    t = target.stat().st_mtime
    return any(s.stat().st_mtime > t for s in sources)


def build_test_library(out_dir: pathlib.Path = TEST_LIB_DIR) -> pathlib.Path:
    """Compile the C model with its test entry point into a shared library (when stale)."""
    sources = [VEHICLE_SRC / s for s in TEST_LIB_SOURCES]
    deps = sources + [VEHICLE_SRC / h for h in TEST_LIB_HEADERS]
    target = out_dir / "libvehicle_mb_test.so"
    if not _stale(target, deps):
        return target
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("build_test_library: no C compiler found (set CC or install gcc)")
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(".so.tmp")
    cmd = [cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-fPIC", "-shared",
           "-fvisibility=hidden", "-o", str(tmp), *map(str, sources), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"build_test_library: {' '.join(cmd)} failed:\n{res.stderr}")
    tmp.replace(target)
    return target


class CModelLibrary:
    """ctypes wrapper of the C model's test entry point (fmu_src/vehicle/test_entry/vehicle_test_entry.c)."""

    def __init__(self, path: pathlib.Path):
        self._lib = ctypes.CDLL(str(path))
        self._lib.vmb_test_param_names.restype = ctypes.c_char_p
        self.param_names = self._lib.vmb_test_param_names().decode().strip(",").split(",")
        if len(self.param_names) != self._lib.vmb_test_param_count():
            raise RuntimeError("vehicle test library: parameter name list and count disagree")
        dp = ctypes.POINTER(ctypes.c_double)
        self._lib.vmb_test_reference_derivative.argtypes = [dp, dp, dp, dp]
        self._lib.vmb_test_derivative.argtypes = [dp, ctypes.c_int, ctypes.c_double, dp,
                                                  ctypes.c_double, dp, ctypes.c_double, dp, dp, dp]

    def _params(self, values: dict[str, float]) -> np.ndarray:
        missing = [n for n in self.param_names if n not in values]
        if missing:
            raise KeyError(f"vehicle parameters missing: {', '.join(missing)}")
        return np.ascontiguousarray([values[n] for n in self.param_names], dtype=np.float64)

    @staticmethod
    def _ptr(a: np.ndarray):
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def reference_derivative(self, values: dict[str, float], x, u) -> np.ndarray:
        """The reference formulation with raw inputs u = (steering rate, acceleration), mu = 1."""
        p = self._params(values)
        xa = np.ascontiguousarray(x, dtype=np.float64)
        ua = np.ascontiguousarray(u, dtype=np.float64)
        if xa.shape != (N_STATES,) or ua.shape != (2,):
            raise ValueError(f"reference_derivative: x must have {N_STATES} and u 2 entries")
        f = np.zeros(N_STATES)
        rc = self._lib.vmb_test_reference_derivative(self._ptr(p), self._ptr(xa), self._ptr(ua), self._ptr(f))
        if rc != 0:
            raise FloatingPointError(f"vmb_test_reference_derivative returned {rc}")
        return f

    MODES = {"reference": 0, "plant": 1, "plant_reference_tyre": 2}

    def derivative(self, values: dict[str, float], x, steer_rate: float, wheel_torque, mu,
                   mode: str = "plant", v_eps: float = 1.0, accel: float = 0.0):
        """A formulation (MODES) with explicit wheel torques and friction; returns (f, aux dict)."""
        if mode not in self.MODES:
            raise ValueError(f"derivative: mode {mode!r} is not one of {sorted(self.MODES)}")
        p = self._params(values)
        xa = np.ascontiguousarray(x, dtype=np.float64)
        ta = np.ascontiguousarray(wheel_torque, dtype=np.float64)
        ma = np.ascontiguousarray(mu, dtype=np.float64)
        if xa.shape != (N_STATES,) or ta.shape != (4,) or ma.shape != (4,):
            raise ValueError("derivative: x needs 29, wheel_torque 4 and mu 4 entries")
        f = np.zeros(N_STATES)
        aux = np.zeros(20)
        rc = self._lib.vmb_test_derivative(self._ptr(p), self.MODES[mode], float(v_eps), self._ptr(xa),
                                           float(steer_rate), self._ptr(ta), float(accel), self._ptr(ma),
                                           self._ptr(f), self._ptr(aux))
        if rc != 0:
            raise FloatingPointError(f"vmb_test_derivative returned {rc}")
        names = ("F_z", "F_x", "F_y", "slip", "alpha")
        return f, {n: aux[4 * i:4 * i + 4].copy() for i, n in enumerate(names)}


_C_MODEL_LIBRARY: CModelLibrary | None = None


def c_model_library() -> CModelLibrary:
    """The C model's test entry point, built on first use."""
    global _C_MODEL_LIBRARY
    if _C_MODEL_LIBRARY is None:
        _C_MODEL_LIBRARY = CModelLibrary(build_test_library())
    return _C_MODEL_LIBRARY



# ---- the FMU under fmpy -----------------------------------------------------------------------

class VehicleSimulation:
    """The Vehicle FMU under fmpy (FMI 3 or FMI 2): parameters set by name, including its Int32
    and array parameters (FMI 2: one scalar per element, name[i])."""

    def __init__(self, fmu_path: str | Path, fmi_version: int = 3, instance_name: str = "vehicle"):
        from fmpy import extract, read_model_description

        self.fmi_version = fmi_version
        self.md = read_model_description(str(fmu_path))
        self._vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self._dir = extract(str(fmu_path))
        if fmi_version == 3:
            from fmpy.fmi3 import FMU3Slave
            self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self._dir,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
        elif fmi_version == 2:
            from fmpy.fmi2 import FMU2Slave
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._dir,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
        else:
            raise ValueError(f"VehicleSimulation: fmi_version {fmi_version} must be 2 or 3")
        self.t = 0.0
        self._k = 0
        self._failed = False  # a call failed: the FMU is in its error state (no fmi*Terminate then)

    def vr(self, name: str) -> list[int]:
        """Value references of a variable (FMI 2 arrays: one per element)."""
        if name in self._vr:
            return [self._vr[name]]
        elems = [vr for n, vr in self._vr.items() if n.startswith(name + "[")]
        if not elems:
            raise KeyError(f"Vehicle FMU has no variable {name!r}")
        return sorted(elems)

    def set(self, name: str, value) -> None:
        if isinstance(value, bool):
            (self.fmu.setBoolean if self.fmi_version == 3 else self.fmu.setBoolean)(self.vr(name), [value])
        elif isinstance(value, int):
            (self.fmu.setInt32 if self.fmi_version == 3 else self.fmu.setInteger)(self.vr(name), [value])
        elif isinstance(value, (list, tuple, np.ndarray)):
            vals = [float(v) for v in value]
            if self.fmi_version == 3:
                self.fmu.setFloat64(self.vr(name), vals)
            else:
                vrs = self.vr(name)
                if len(vrs) != len(vals):
                    raise ValueError(f"{name}: {len(vals)} values for an array of {len(vrs)}")
                self.fmu.setReal(vrs, vals)
        else:
            (self.fmu.setFloat64 if self.fmi_version == 3 else self.fmu.setReal)(self.vr(name), [float(value)])

    def get(self, names) -> list[float]:
        vrs = [self._vr[n] for n in names]
        return list(self.fmu.getFloat64(vrs) if self.fmi_version == 3 else self.fmu.getReal(vrs))

    def start(self, parameters: dict[str, object]) -> None:
        try:
            self._start(parameters)
        except Exception:
            self._failed = True
            raise

    def _start(self, parameters: dict[str, object]) -> None:
        self.fmu.instantiate()
        if self.fmi_version == 3:
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        for name, value in parameters.items():
            self.set(name, value)
        self.fmu.exitInitializationMode()
        self.t, self._k = 0.0, 0

    def step(self, h: float) -> None:
        try:
            self.fmu.doStep(self._k * h, h)
        except Exception:
            self._failed = True
            raise
        self._k += 1
        self.t = self._k * h

    def close(self) -> None:
        """Terminate (not after a failed call: the FMU is in its error state, only freeing is allowed),
        free, and remove the unpacked FMU folder."""
        import shutil

        try:
            if not self._failed:
                self.fmu.terminate()
        finally:
            try:
                self.fmu.freeInstance()
            finally:
                shutil.rmtree(self._dir, ignore_errors=True)


# -- the plant's description (plant_models.registry) ---------------------------------------------
from plant_models.registry import PlantSpec, SceneSpec  # noqa: E402  (after the FMU facts it names)


# The paper's vehicle (Sec. III-C): controller state (vx, vy, r, px, py, yaw) = these FMU outputs,
# actions (steer, v_des) = the FMU's steer_cmd, speed_cmd. No wind input; the race bookkeeping
# (scenarios/race.py) reads the FMU's own track projection s_track, d_track. Its state cost is the
# cost map's M = |d| / half width (0 on the centreline, 1 at the edge), computed by the engine, so
# cost_weights are zero.
#
# SMPPI (paper: K = 10000 samples, T = 35 steps of dt1 = 0.1 s). Action bounds: steer within the
# FMU's road-wheel lock +-0.53 rad; v_des in [0, 14] m/s (the training drives command up to about
# 13 m/s; v_ref = 40 km/h = 11.1 m/s). Control (action change per step, dt_a = 1) bounds: the FMU's
# steering rate 0.7 rad/s -> 0.07 rad per 0.1 s; 1 m/s per 0.1 s on v_des. Noise, temperature and
# smoothness are this project's choices (the paper does not give them), tuned in closed loop on the
# Vehicle FMU (docs/controller.md, "Vehicle: SMPPI for driving"): noise std 0.03 rad / 0.5 m/s per
# step; lambda = 1000 for costs of order 10^3-10^4 (10000 M summed over the horizon); a strong
# perturbation weight gamma = 300 and smoothness W = (1e5, 10) damp the lifted control U, which
# otherwise carries over between commands like momentum and drives a slow weave that leaves the
# track at the first corner.
PLANT = PlantSpec(
    name="vehicle", fmu_model="Vehicle", states=("vx", "vy", "yaw_rate", "x", "y", "yaw"),
    actions=("steer_cmd", "speed_cmd"), model_states=("vx", "vy", "r", "px", "py", "yaw"),
    model_actions=("steer", "v_des"), angle_states=(5,), action_bounds=((-0.53, 0.53), (0.0, 14.0)),
    targets={"race": None}, cost_weights=(0.0,) * 6,
    paper_Q=(5.0, 5.0, 0.01, 0.05, 0.05, 0.025), paper_R=(0.4, 0.1),
    smppi=dict(num_samples=10000, horizon=35, action_min=(-0.53, 0.0), action_max=(0.53, 14.0),
               control_min=(-0.07, -1.0), control_max=(0.07, 1.0), noise_sigma=(0.03 ** 2, 0.5 ** 2),
               temperature=1000.0, perturbation_weight=300.0, smoothness_weight=(1e5, 10.0), action_dt=1.0,
               pure_noise_fraction=0.01),
    running_cost="toast_controller.costs:vehicle_cost",
    model_spec="toast_controller.dynamics.neural:vehicle_spec",
    model_history=None, initial_action="toast_controller.unit:straight_ahead",  # v_des = 0 would brake
    default_signals={
        "plant.vx": "VehicleMotion.vx", "plant.vy": "VehicleMotion.vy", "plant.yaw_rate": "VehicleMotion.yaw_rate",
        "plant.x": "VehiclePosition.x", "plant.y": "VehiclePosition.y", "plant.yaw": "VehicleHeading.yaw",
        "controller.vx": "VehicleMotion.vx", "controller.vy": "VehicleMotion.vy",
        "controller.yaw_rate": "VehicleMotion.yaw_rate", "controller.x": "VehiclePosition.x",
        "controller.y": "VehiclePosition.y", "controller.yaw": "VehicleHeading.yaw",
        "controller.steer_cmd": "VehicleCmd.steer_cmd", "controller.speed_cmd": "VehicleCmd.speed_cmd",
        "plant.steer_cmd": "VehicleCmd.steer_cmd", "plant.speed_cmd": "VehicleCmd.speed_cmd",
    },
    wind_input=None, monitor_outputs=("s_track", "d_track"), scene=SceneSpec("vehicle"),
)
