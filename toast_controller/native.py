"""ctypes binding of the native TOAST controller (C library built from fmu_src/toast_controller/).

The C library reproduces :class:`~toast_controller.unit.ControllerUnit` without Python; this module
exists so tests can compare the two on the same inputs and so Python callers (the engine, the
benchmark) can run the native controller in process. :func:`ensure_library` builds the library
with CMake into ``build/native/`` of the checkout when it is missing or older than its sources.

Noise: the native SMPPI draws from its own seeded generator (xoshiro256** + Box-Muller), which is
not torch's; :meth:`NativeController.inject_noise` hands it the standard normals torch drew for the
next command instead, which is how the equality tests run.

Precision: SMPPI runs in float32 (the default) or, with ``ControllerConfig(dtype="float64")``, in
float64 (:meth:`NativeController.set_precision`), as the Python unit does with the same setting.
"""
from __future__ import annotations

import ctypes as C
import fcntl
import math
import os
import struct
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
SOURCE_DIR = REPO_ROOT / "fmu_src" / "toast_controller"
COMMON_DIR = REPO_ROOT / "fmu_src" / "common"  # glibc_compat.*: the portable symbol versions
BUILD_DIR = REPO_ROOT / "build" / "native"
LIBRARY = BUILD_DIR / "libtoast_native.so"
WEIGHTS_CACHE = BUILD_DIR / "weights"  # one record file per model file content (model_weights)

MAX_N, MAX_M, ERR_LEN = 16, 4, 512
FEEDBACK = {"none": 0, "low_gain": 1, "high_gain": 2, "toast": 3}
HISTORY = {"zero_past": 0, "equal_lag": 1}
INITIAL_ACTIONS = {None: 0, "toast_controller.unit:straight_ahead": 1}
FORWARD_MODES = {"rows_libm": 0, "blocked_libm": 1, "blocked": 2}  # tc_model_rollout_f32_mode
# the blocked forward's GEMM kernels (TC_KERNEL_*): the first four give the same bits; bf16 and int8
# are opt-in precisions (hidden-to-hidden matmuls in bfloat16 with float32 sums, AVX512_BF16 CPUs
# only; or on tanh values gridded to 1/127 and int8 weights with int32 sums, AVX512_VNNI only)
KERNELS = {"plain": 0, "sse2": 1, "avx2": 2, "avx512": 3, "bf16": 4, "int8": 5}
# SMPPI's precision (TC_PRECISION_*), named as ControllerConfig.dtype names it
PRECISIONS = {"float32": 0, "float64": 1}
# threads = "auto": one rollout thread per this many samples, at most one per core this process
# may use (measured on 2 cores: the pendulum's K = 1000 runs its MPC step 1.4 x faster on two)
SAMPLES_PER_THREAD = 500
THREADS_ENV = "TOAST_NATIVE_THREADS"  # overrides "auto" (the sweep's workers set it to 1)


def auto_threads(num_samples: int) -> int:
    """The thread count ``threads = "auto"`` means: ``TOAST_NATIVE_THREADS`` where set, else one
    thread per SAMPLES_PER_THREAD samples, at most the cores this process may run on. The actions
    are the same bits for any count, so this choice changes the speed only."""
    env = os.environ.get(THREADS_ENV)
    if env is not None:
        try:
            n = int(env)
        except ValueError:
            raise NativeError(f"{THREADS_ENV}={env!r}: expected an integer 1 to 64") from None
        if not 1 <= n <= 64:
            raise NativeError(f"{THREADS_ENV}={env!r}: expected an integer 1 to 64")
        return n
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, 64, -(-int(num_samples) // SAMPLES_PER_THREAD)))


# the running-cost factories whose cost the C library has (the plant descriptions' running_cost)
NATIVE_COSTS = ("toast_controller.costs:pendulum_cost", "toast_controller.costs:cartpole_cost",
                "toast_controller.costs:vehicle_cost")


def native_supported(plant: Any) -> bool:
    """Whether the C controller can run ``plant`` (a PlantSpec): its cost and initial action exist in
    C. Decides the default of ``[controller] implementation`` without loading the library or torch."""
    return plant.running_cost in NATIVE_COSTS and plant.initial_action in INITIAL_ACTIONS


def kernel_available(kernel: str) -> bool:
    """Whether this CPU runs ``kernel`` itself (the float32 ones otherwise fall back to a narrower
    one with the same bits; bf16 and int8 are refused)."""
    return bool(library().tc_kernel_available(KERNELS[kernel]))


def tanh_u8(x: np.ndarray) -> np.ndarray:
    """The int8 kernel's inputs (tc_tanh_u8): tanh of every value on a grid of 1/127, as the bytes
    127 tanh + 128 rounded to nearest."""
    if not kernel_available("int8"):
        raise NativeError("tanh_u8: this CPU has no AVX512_VNNI (the int8 kernel's)")
    xs = np.ascontiguousarray(x, dtype=np.float32).reshape(-1)
    out = np.empty(xs.shape, np.uint8)
    library().tc_tanh_u8(_fp(xs), out.ctypes.data_as(C.POINTER(C.c_uint8)), xs.size)
    return out.reshape(np.shape(x))


def tanh_f32(x: np.ndarray, bf16: bool = False) -> np.ndarray:
    """The C controller's float32 tanh (tc_tanh_f32) of every value; ``bf16``: the bf16 kernel's
    float32-arithmetic one (tc_tanh_f32_bf16)."""
    xs = np.ascontiguousarray(x, dtype=np.float32).reshape(-1)
    out = np.empty_like(xs)
    (library().tc_tanh_f32_bf16 if bf16 else library().tc_tanh_f32)(_fp(xs), _fp(out), xs.size)
    return out.reshape(np.shape(x))


def normals_f32(seed: int, n: int, wide: bool = True) -> np.ndarray:
    """n of the float32 SMPPI's standard normals from the stream seeded with ``seed`` (each of a
    chunk's noise rows is drawn so), by the AVX-512 loop or the scalar one: what the tests check
    the generator's bits and distribution with."""
    out = np.empty(n, np.float32)
    library().tc_normals_f32(seed, _fp(out), n, int(wide))
    return out


class NativeError(RuntimeError):
    """The C library refused a call; the message is its own."""


class _Smppi(C.Structure):
    _fields_ = [("num_samples", C.c_int32), ("horizon", C.c_int32),
                ("action_min", C.c_double * MAX_M), ("action_max", C.c_double * MAX_M),
                ("control_min", C.c_double * MAX_M), ("control_max", C.c_double * MAX_M),
                ("noise_sigma", C.c_double * (MAX_M * MAX_M)), ("noise_mu", C.c_double * MAX_M),
                ("has_noise_mu", C.c_int32), ("temperature", C.c_double), ("perturbation_weight", C.c_double),
                ("smoothness_weight", C.c_double * MAX_M), ("action_dt", C.c_double),
                ("pure_noise_fraction", C.c_double), ("shift_nominal", C.c_int32)]


class _Cost(C.Structure):
    _fields_ = [("kind", C.c_int32), ("target_down", C.c_int32), ("params", C.c_double * 12)]


class _Config(C.Structure):
    _fields_ = [("feedback", C.c_int32), ("dt_mpc", C.c_double), ("dt_feedback", C.c_double),
                ("Q", C.c_double * (MAX_N * MAX_N)), ("R", C.c_double * (MAX_M * MAX_M)),
                ("low_gain", C.c_double * (MAX_M * MAX_N)), ("high_gain", C.c_double * (MAX_M * MAX_N)),
                ("gain_flip_angle", C.c_int32), ("gain_flip_columns", C.c_int32 * MAX_N),
                ("n_gain_flip_columns", C.c_int32), ("gain_vehicle_frame", C.c_int32 * 3),
                ("history_linearisation", C.c_int32), ("angle_states", C.c_int32 * MAX_N),
                ("n_angle_states", C.c_int32), ("initial_action", C.c_int32), ("seed", C.c_uint64),
                ("smppi", _Smppi), ("cost", _Cost)]


class _Internals(C.Structure):
    _fields_ = [("t_mpc", C.c_double), ("mpc_updated", C.c_int32), ("interp_s", C.c_double),
                ("x0_star", C.c_double * MAX_N), ("u0_star", C.c_double * MAX_M), ("x1_star", C.c_double * MAX_N),
                ("K", C.c_double * (MAX_M * MAX_N)), ("reference", C.c_double * MAX_N),
                ("error", C.c_double * MAX_N), ("feedback_term", C.c_double * MAX_M), ("u", C.c_double * MAX_M),
                ("mpc_cost_min", C.c_double), ("mpc_cost_mean", C.c_double), ("mpc_effective_samples", C.c_double),
                ("riccati_fallback", C.c_int32), ("riccati_fallback_count", C.c_int32)]


def _struct_layout(cls: type[C.Structure], counts: dict[str, int]) -> tuple[struct.Struct, tuple[tuple[str, Any], ...]]:
    """A struct.Struct that unpacks, in one call, the first ``counts[name]`` values of each array
    field of ``cls`` (all of a scalar field) into one flat tuple, and each field's place in that
    tuple (an index for a scalar, a slice for an array): a ctypes attribute read per field cost
    several times that."""
    fmt, at, values, parts = "=", 0, 0, []
    for name, ctype in cls._fields_:
        offset = getattr(cls, name).offset
        simple = ctype._type_ if hasattr(ctype, "_length_") else ctype  # a simple type's _type_ is its struct code
        count = counts.get(name)
        fmt += "x" * (offset - at) + f"{count or 1}{simple._type_}"
        at = offset + (count or 1) * C.sizeof(simple)
        parts.append((name, values if count is None else slice(values, values + count)))
        values += count or 1
    return struct.Struct(fmt + "x" * (C.sizeof(cls) - at)), tuple(parts)


def _stale() -> bool:
    if not LIBRARY.is_file():
        return True
    built = LIBRARY.stat().st_mtime
    sources = [p for p in SOURCE_DIR.iterdir() if p.suffix in (".c", ".h", ".txt")]
    sources += [COMMON_DIR / "glibc_compat.h", COMMON_DIR / "glibc_compat.cmake"]  # forced into every unit
    return any(p.stat().st_mtime > built for p in sources)


def ensure_library() -> Path:
    """Build ``build/native/libtoast_native.so`` with CMake when missing or stale; returns its path.
    A fresh library is used as it is, so a read-only view of build/ (the vcan VM's) works."""
    if not _stale():
        return LIBRARY
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with open(BUILD_DIR / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _stale():
            for cmd in (["cmake", "-S", str(SOURCE_DIR), "-B", str(BUILD_DIR), "-DCMAKE_BUILD_TYPE=Release"],
                        ["cmake", "--build", str(BUILD_DIR), "-j2"]):
                res = subprocess.run(cmd, capture_output=True, text=True)
                if res.returncode != 0:
                    raise NativeError(f"{' '.join(cmd)} failed:\n{(res.stdout + res.stderr)[-3000:]}")
    return LIBRARY


_lib: C.CDLL | None = None


def library() -> C.CDLL:
    """The loaded C library (built on first use), with its function signatures declared."""
    global _lib
    if _lib is not None:
        return _lib
    lib = C.CDLL(str(ensure_library()))
    P, D, I, S, VP = C.POINTER, C.c_double, C.c_int, C.c_size_t, C.c_void_p
    sigs = {
        "tc_model_load": (VP, [C.c_char_p, C.c_char_p, S]), "tc_model_free": (None, [VP]),
        "tc_model_dims": (None, [VP, P(I), P(I), P(I), P(I)]), "tc_model_dt": (D, [VP]),
        "tc_model_rollout_f32": (I, [VP, I, P(C.c_float), P(C.c_float), P(C.c_float)]),
        "tc_model_rollout_f32_mode": (I, [VP, I, P(C.c_float), P(C.c_float), P(C.c_float), I]),
        "tc_tanh_f32": (None, [P(C.c_float), P(C.c_float), S]),
        "tc_tanh_f32_bf16": (None, [P(C.c_float), P(C.c_float), S]),
        "tc_tanh_u8": (None, [P(C.c_float), P(C.c_uint8), S]),
        "tc_normals_f32": (None, [C.c_uint64, P(C.c_float), S, I]),
        "tc_cost_eval_f32": (I, [P(_Cost), VP, I, I, I, P(C.c_float), P(C.c_float), I]),
        "tc_controller_set_forward": (I, [VP, I]), "tc_controller_set_threads": (I, [VP, I]),
        "tc_controller_set_kernel": (I, [VP, I]), "tc_kernel_available": (I, [I]),
        "tc_model_rollout_f32_kernel": (I, [VP, I, P(C.c_float), P(C.c_float), P(C.c_float), I, I]),
        "tc_model_linearise": (I, [VP, P(D), P(D), P(D), I, P(D), P(D), P(D)]),
        "tc_cost_map_load": (VP, [C.c_char_p, C.c_char_p, S]), "tc_cost_map_free": (None, [VP]),
        "tc_dare": (I, [I, I, P(D), P(D), P(D), P(D), P(D), P(D), P(D), P(D), C.c_char_p, S]),
        "tc_config_default": (None, [P(_Config)]), "tc_config_size": (S, []), "tc_internals_size": (S, []),
        "tc_controller_new": (VP, [VP, VP, P(_Config), C.c_char_p, S]), "tc_controller_free": (None, [VP]),
        "tc_controller_reset": (I, [VP, D, P(D), I]), "tc_controller_step": (I, [VP, D, P(D), P(D)]),
        "tc_controller_inject_noise": (I, [VP, P(C.c_float), S]),
        "tc_controller_inject_noise_f64": (I, [VP, P(D), S]),
        "tc_controller_set_precision": (I, [VP, I]), "tc_controller_precision": (I, [VP]),
        "tc_model_rollout_f64": (I, [VP, I, P(D), P(D), P(D)]),
        "tc_controller_internals": (None, [VP, P(_Internals)]), "tc_controller_error": (C.c_char_p, [VP]),
        "tc_controller_sequences": (None, [VP, P(D), P(D)]),
        "tc_controller_plan_rollout_start": (I, [VP, P(D), I]),
        "tc_controller_set_sequences": (I, [VP, P(D), P(D)]),
        "tc_controller_plan_due": (I, [VP, D]), "tc_controller_plan_start": (I, [VP, D, P(D)]),
        "tc_controller_plan_compute": (I, [VP]), "tc_controller_plan_commit": (I, [VP]),
        "tc_controller_feedback": (I, [VP, D, P(D), P(D)]),
    }
    for name, (res, args) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    if lib.tc_config_size() != C.sizeof(_Config) or lib.tc_internals_size() != C.sizeof(_Internals):
        raise NativeError("the C library's TcConfig / TcInternals layout differs from this binding's")
    _lib = lib
    return lib


def _dp(a: np.ndarray) -> Any:
    return a.ctypes.data_as(C.POINTER(C.c_double))


def _fp(a: np.ndarray) -> Any:
    return a.ctypes.data_as(C.POINTER(C.c_float))


def _load_record(loader: Any, path: str | Path) -> Any:
    """A record file loaded by the C library's ``loader``; its message on refusal."""
    err = C.create_string_buffer(ERR_LEN)
    ptr = loader(str(path).encode(), err, ERR_LEN)
    if not ptr:
        raise NativeError(err.value.decode())
    return ptr


class NativeModel:
    """A weights record file (:mod:`toast_controller.export.native_weights`) loaded by the C library."""

    def __init__(self, weights: str | Path) -> None:
        self._lib = lib = library()
        self._ptr = _load_record(lib.tc_model_load, weights)
        dims = [C.c_int() for _ in range(4)]
        lib.tc_model_dims(self._ptr, *[C.byref(d) for d in dims])
        self.n, self.m, self.history, self.rollout_dim = (d.value for d in dims)
        self.dt = lib.tc_model_dt(self._ptr)

    def __del__(self) -> None:
        if getattr(self, "_ptr", None):
            self._lib.tc_model_free(self._ptr)
            self._ptr = None

    def rollout(self, x: np.ndarray, a: np.ndarray, mode: int = 1) -> np.ndarray:
        """One float32 rollout step of K rows (NeuralDynamics.forward); ``mode`` the forward path
        (FORWARD_MODES: 0 row by row + libm tanhf, 1 blocked + libm (this call's default,
        bit-identical to 0), 2 blocked + tc_tanh_f32 (the controller's default))."""
        x = np.ascontiguousarray(x, dtype=np.float32).reshape(-1, self.rollout_dim)
        a = np.ascontiguousarray(a, dtype=np.float32).reshape(-1, self.m)
        out = np.empty_like(x)
        if x.shape[0] != a.shape[0]:
            raise NativeError(f"rollout: {x.shape[0]} state rows but {a.shape[0]} action rows")
        if self._lib.tc_model_rollout_f32_mode(self._ptr, x.shape[0], _fp(x), _fp(a), _fp(out), int(mode)) != 0:
            raise NativeError("tc_model_rollout_f32 refused its arguments")
        return out

    def rollout_f64(self, x: np.ndarray, a: np.ndarray) -> np.ndarray:
        """One float64 rollout step of K rows (tc_model_f64.c: the float32 weights widened, what the
        model computes after ``.to(torch.float64)``)."""
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, self.rollout_dim)
        a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, self.m)
        if x.shape[0] != a.shape[0]:
            raise NativeError(f"rollout: {x.shape[0]} state rows but {a.shape[0]} action rows")
        out = np.empty_like(x)
        if self._lib.tc_model_rollout_f64(self._ptr, x.shape[0], _dp(x), _dp(a), _dp(out)) != 0:
            raise NativeError("tc_model_rollout_f64 refused its arguments")
        return out

    def rollout_kernel(self, x: np.ndarray, a: np.ndarray, kernel: str, fast_tanh: bool = False) -> np.ndarray:
        """The blocked forward with an explicit GEMM kernel (KERNELS) and tanh (libm's tanhf or
        tc_tanh_f32): what the tests compare the kernels and the bf16 precision with."""
        x = np.ascontiguousarray(x, dtype=np.float32).reshape(-1, self.rollout_dim)
        a = np.ascontiguousarray(a, dtype=np.float32).reshape(-1, self.m)
        if x.shape[0] != a.shape[0]:
            raise NativeError(f"rollout: {x.shape[0]} state rows but {a.shape[0]} action rows")
        out = np.empty_like(x)
        if self._lib.tc_model_rollout_f32_kernel(self._ptr, x.shape[0], _fp(x), _fp(a), _fp(out), int(fast_tanh),
                                                 KERNELS[kernel]) != 0:
            raise NativeError(f"tc_model_rollout_f32_kernel refused kernel {kernel!r} (or its arguments)")
        return out

    def linearise(self, x: Sequence[float], u: Sequence[float], past: np.ndarray | None = None,
                  history: str = "zero_past") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x1, A, B) in float64 at (x, u, past) (jacobians.linearise)."""
        xd = np.ascontiguousarray(x, dtype=np.float64)
        ud = np.ascontiguousarray(u, dtype=np.float64)
        pd = None if past is None else np.ascontiguousarray(past, dtype=np.float64)
        x1, A, B = np.zeros(self.n), np.zeros((self.n, self.n)), np.zeros((self.n, self.m))
        rc = self._lib.tc_model_linearise(self._ptr, _dp(xd), _dp(ud), None if pd is None else _dp(pd),
                                          HISTORY[history], _dp(x1), _dp(A), _dp(B))
        if rc != 0:
            raise NativeError("tc_model_linearise refused its arguments")
        return x1, A, B


class NativeCostMap:
    """A cost map record file loaded by the C library (the vehicle's track)."""

    def __init__(self, path: str | Path) -> None:
        self._lib = library()
        self._ptr = _load_record(self._lib.tc_cost_map_load, path)

    def __del__(self) -> None:
        if getattr(self, "_ptr", None):
            self._lib.tc_cost_map_free(self._ptr)
            self._ptr = None


def cost_map_of(cost: Any, folder: str | Path) -> NativeCostMap | None:
    """A VehicleCost's map written into ``folder`` (cost_map.bin) and loaded by the C library;
    None for a cost without a map."""
    from toast_controller.costs import VehicleCost
    from toast_controller.export.native_weights import write_cost_map

    if not isinstance(cost, VehicleCost):
        return None
    grid = type("Grid", (), {"cost": np.asarray(cost.cost_map), "x_min": cost.x_min, "y_min": cost.y_min,
                             "pixels_per_meter": cost.pixels_per_meter})
    return NativeCostMap(write_cost_map(grid, Path(folder) / "cost_map.bin"))


class NativeCost:
    """A running cost (a toast_controller.costs object) as the C float32 SMPPI evaluates it; a
    VehicleCost's map written into ``work_dir`` and loaded. What the tests compare the C cost's
    loops with each other and with the torch cost."""

    def __init__(self, cost: Any, work_dir: str | Path) -> None:
        self._lib = library()
        self._cost = _cost_struct(cost)
        self._map = cost_map_of(cost, work_dir)

    def rows(self, x: np.ndarray, t: int = 0, wide: bool = True) -> np.ndarray:
        """q [K] of the rows x [K][S] at horizon index t (the vehicle's discount)."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        if x.ndim != 2:
            raise NativeError(f"cost rows: x must be [K][S], got shape {x.shape}")
        q = np.empty(x.shape[0], np.float32)
        rc = self._lib.tc_cost_eval_f32(C.byref(self._cost), self._map._ptr if self._map else None, t, x.shape[0],
                                        x.shape[1], _fp(x), _fp(q), int(wide))
        if rc != 0:
            raise NativeError(f"tc_cost_eval_f32 refused rows of shape {x.shape}")
        return q


@dataclass(frozen=True)
class DareResult:
    """What :func:`dare` returns; ``ok`` False carries the C solver's reason."""

    ok: bool
    K: np.ndarray
    P: np.ndarray
    residual: float
    radius: float
    reason: str


def dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> DareResult:
    """The C Riccati solver (doubling) on one pair."""
    lib = library()
    A, B, Q, R = (np.ascontiguousarray(M, dtype=np.float64) for M in (A, B, Q, R))
    n, m = B.shape
    K, P = np.zeros((m, n)), np.zeros((n, n))
    res, rad = C.c_double(), C.c_double()
    err = C.create_string_buffer(ERR_LEN)
    rc = lib.tc_dare(n, m, _dp(A), _dp(B), _dp(Q), _dp(R), _dp(K), _dp(P), C.byref(res), C.byref(rad), err, ERR_LEN)
    return DareResult(rc == 0, K, P, res.value, rad.value, err.value.decode())


def _cost_struct(cost: Any) -> _Cost:
    """The C cost of a toast_controller.costs object (PendulumCost, CartpoleCost, VehicleCost)."""
    from toast_controller.costs import CartpoleCost, PendulumCost, VehicleCost

    c = _Cost()
    if isinstance(cost, PendulumCost):
        c.kind, c.target_down = 0, int(cost.target == "down")
        vals = [cost.theta_weight, cost.theta_dot_weight]
    elif isinstance(cost, CartpoleCost):
        c.kind, c.target_down = 1, int(cost.target == "down")
        vals = [cost.x_weight, cost.x_dot_weight, cost.theta_weight, cost.theta_dot_weight]
    elif isinstance(cost, VehicleCost):
        c.kind = 2
        vals = [cost.v_ref, cost.track_weight, cost.speed_weight, cost.slip_weight, cost.track_scale,
                cost.discount if cost.horizon is not None else 1.0, cost.slip_limit, cost.slip_penalty,
                cost.crash_threshold, cost.crash_penalty, cost.outside]
    else:
        raise NativeError(f"the native controller has no cost {type(cost).__name__}")
    for i, v in enumerate(vals):
        c.params[i] = float(v)
    return c


def config_struct(config: Any, n: int, m: int, cost: Any, initial_action: str | None = None) -> _Config:
    """The C configuration of a :class:`~toast_controller.unit.ControllerConfig` (Q, R, SMPPI filled)."""
    cfg = _Config()
    library().tc_config_default(C.byref(cfg))
    cfg.feedback = FEEDBACK[config.feedback]
    cfg.dt_mpc, cfg.dt_feedback = float(config.dt_mpc), float(config.dt_feedback)

    def put(dst: Any, value: Any, shape: tuple[int, int], diagonal_ok: bool) -> None:
        arr = np.asarray(value, dtype=np.float64)
        if diagonal_ok and arr.ndim == 1:
            arr = np.diag(arr)
        arr = arr.reshape(shape)
        for i, v in enumerate(arr.reshape(-1)):
            dst[i] = float(v)

    if config.Q is not None:
        put(cfg.Q, config.Q, (n, n), True)
    if config.R is not None:
        put(cfg.R, config.R, (m, m), True)
    for kind in ("low_gain", "high_gain"):
        if getattr(config, kind) is not None:
            put(getattr(cfg, kind), getattr(config, kind), (m, n), False)
    cfg.gain_flip_angle = -1 if config.gain_flip_angle is None else int(config.gain_flip_angle)
    cfg.n_gain_flip_columns = len(config.gain_flip_columns)
    for i, col in enumerate(config.gain_flip_columns):
        cfg.gain_flip_columns[i] = int(col)
    for i, v in enumerate(config.gain_vehicle_frame or (-1, -1, -1)):
        cfg.gain_vehicle_frame[i] = int(v)
    cfg.history_linearisation = HISTORY[config.history_linearisation]
    if config.angle_states is None:
        cfg.n_angle_states = -1
    else:
        cfg.n_angle_states = len(config.angle_states)
        for i, v in enumerate(config.angle_states):
            cfg.angle_states[i] = int(v)
    if initial_action not in INITIAL_ACTIONS:
        raise NativeError(f"the native controller has no initial action {initial_action!r}")
    cfg.initial_action = INITIAL_ACTIONS[initial_action]
    cfg.seed = int(config.seed)
    s = config.smppi
    for name in ("num_samples", "horizon"):  # ctypes would keep the low 32 bits of a larger one, silently
        if not 1 <= int(getattr(s, name)) <= 2**31 - 1:
            raise NativeError(f"smppi.{name} = {int(getattr(s, name))} does not fit the C controller's int32 "
                              "(1 .. 2**31 - 1): refused, not truncated")
    cfg.smppi.num_samples, cfg.smppi.horizon = int(s.num_samples), int(s.horizon)
    for j in range(m):
        cfg.smppi.action_min[j], cfg.smppi.action_max[j] = float(s.action_min[j]), float(s.action_max[j])
        cfg.smppi.control_min[j], cfg.smppi.control_max[j] = float(s.control_min[j]), float(s.control_max[j])
        cfg.smppi.smoothness_weight[j] = float(s.smoothness_weight[j])
    for i in range(MAX_M * MAX_M):
        cfg.smppi.noise_sigma[i] = 0.0
    put(cfg.smppi.noise_sigma, s.noise_covariance(), (m, m), False)
    cfg.smppi.has_noise_mu = int(s.noise_mu is not None)
    for j, v in enumerate(s.noise_mu or ()):
        cfg.smppi.noise_mu[j] = float(v)
    cfg.smppi.temperature = float(s.temperature)
    cfg.smppi.perturbation_weight = float(s.perturbation_weight)
    cfg.smppi.action_dt = float(s.action_dt)
    cfg.smppi.pure_noise_fraction = float(s.pure_noise_fraction)
    cfg.smppi.shift_nominal = int(bool(s.shift_nominal))
    cfg.cost = _cost_struct(cost)
    return cfg


class NativeController:
    """The C controller unit: ``reset(t0, x0)`` and ``step(t, x) -> u`` as ControllerUnit's."""

    def __init__(self, model: NativeModel, config: Any, cost: Any, initial_action: str | None = None,
                 cost_map: NativeCostMap | None = None) -> None:
        self._lib = library()
        self.model, self.cost_map = model, cost_map  # kept alive: the C controller borrows them
        self.n, self.m = model.n, model.m
        self.config = config
        self._cfg = config_struct(config, model.n, model.m, cost, initial_action)
        err = C.create_string_buffer(ERR_LEN)
        self._ptr = self._lib.tc_controller_new(model._ptr, None if cost_map is None else cost_map._ptr,
                                                C.byref(self._cfg), err, ERR_LEN)
        if not self._ptr:
            raise NativeError(err.value.decode())
        self._internals = _Internals()  # internals()' buffer, filled by the C unit per call
        self._internals_ref = C.byref(self._internals)
        n, m = model.n, model.m
        counts = {"x0_star": n, "u0_star": m, "x1_star": n, "K": n * m, "reference": n, "error": n,
                  "feedback_term": m, "u": m}
        self._internals_struct, self._internals_parts = _struct_layout(_Internals, counts)
        self.num_samples, self.horizon = int(config.smppi.num_samples), int(config.smppi.horizon)
        dtype = getattr(config, "dtype", "float32")
        if dtype not in PRECISIONS:
            raise NativeError(f"dtype {dtype!r}: the native controller computes in {' or '.join(PRECISIONS)}")
        if dtype != "float32":
            self.set_precision(dtype)

    def __del__(self) -> None:
        if getattr(self, "_ptr", None):
            self._lib.tc_controller_free(self._ptr)
            self._ptr = None

    def _check(self, rc: int) -> None:
        if rc != 0:
            raise NativeError(self._lib.tc_controller_error(self._ptr).decode())

    def reset(self, t0: float, x0: Sequence[float], reseed: bool = True) -> None:
        x = np.ascontiguousarray(x0, dtype=np.float64).reshape(-1)
        if x.size != self.n:
            raise NativeError(f"reset: state must have {self.n} entries, got {x.size}")
        self._check(self._lib.tc_controller_reset(self._ptr, float(t0), _dp(x), int(reseed)))

    def step(self, t: float, x: Sequence[float]) -> np.ndarray:
        xs = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        if xs.size != self.n:
            raise NativeError(f"step: state must have {self.n} entries, got {xs.size}")
        u = np.zeros(self.m)
        self._check(self._lib.tc_controller_step(self._ptr, float(t), _dp(xs), _dp(u)))
        return u

    # -- the MPC instant in phases (toast_controller/realtime.py runs plan_compute on a thread) --
    def _state(self, what: str, x: Sequence[float]) -> np.ndarray:
        xs = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        if xs.size != self.n:
            raise NativeError(f"{what}: state must have {self.n} entries, got {xs.size}")
        return xs

    def plan_due(self, t: float) -> bool:
        """Whether the schedule has an MPC instant due at ``t``."""
        rc = self._lib.tc_controller_plan_due(self._ptr, float(t))
        if rc < 0:
            raise NativeError(f"plan_due: not reset, or t = {t!r} is outside the schedule's range")
        return bool(rc)

    def plan_start(self, t: float, x: Sequence[float]) -> None:
        self._check(self._lib.tc_controller_plan_start(self._ptr, float(t), _dp(self._state("plan_start", x))))

    def plan_compute(self) -> None:
        """SMPPI, x1*, the Jacobians and Riccati for the started plan. ctypes releases the GIL for
        the call, so a worker thread computes while the caller's thread runs the feedback."""
        if self._lib.tc_controller_plan_compute(self._ptr) != 0:
            raise NativeError("plan_compute: no plan started (or it is computed already)")

    def plan_commit(self) -> None:
        self._check(self._lib.tc_controller_plan_commit(self._ptr))

    def feedback(self, t: float, x: Sequence[float]) -> np.ndarray:
        """The 10 ms feedback on the current plan, without running an MPC instant that is due."""
        u = np.zeros(self.m)
        self._check(self._lib.tc_controller_feedback(self._ptr, float(t), _dp(self._state("feedback", x)), _dp(u)))
        return u

    def set_forward(self, mode: int) -> None:
        """The forward path of SMPPI's rollouts (FORWARD_MODES; default 2, "blocked" with the
        vectorised tanh, the fastest; 1 "blocked_libm" and 0 "rows_libm" use glibc's tanhf, as the
        first version did). x1* and the Jacobians run in float64 whatever the mode."""
        self._check(self._lib.tc_controller_set_forward(self._ptr, int(mode)))

    def set_threads(self, n: int) -> None:
        """Threads for the rollout of each SMPPI command (default 1); the actions are bit-identical
        for any count (the samples are split in fixed chunks, every sum keeps its order)."""
        self._check(self._lib.tc_controller_set_threads(self._ptr, int(n)))

    def set_kernel(self, kernel: str) -> None:
        """The rollout's GEMM kernel (KERNELS; default "avx512", which falls back to AVX2 / SSE2 with
        the same bits where the CPU lacks it). "bf16" trades precision for speed
        (tests/test_native_controller.py bounds the rollout and action error against float32)."""
        self._check(self._lib.tc_controller_set_kernel(self._ptr, KERNELS[kernel]))

    def set_precision(self, precision: str) -> None:
        """SMPPI in "float32" (the default) or "float64" (PRECISIONS): the rollouts, costs, weights
        and command in double, as the Python unit with ``ControllerConfig(dtype="float64")``; call
        between commands. The nominal sequences carry over, injected noise not used yet is dropped."""
        if precision not in PRECISIONS:
            raise NativeError(f"unknown precision {precision!r} (known: {', '.join(PRECISIONS)})")
        self._check(self._lib.tc_controller_set_precision(self._ptr, PRECISIONS[precision]))

    @property
    def precision(self) -> str:
        code = self._lib.tc_controller_precision(self._ptr)
        return next(name for name, value in PRECISIONS.items() if value == code)

    def inject_noise(self, z: np.ndarray) -> None:
        """Standard normals [T, m, K] for the next MPC command (what torch.randn drew). A float64
        array is handed over as doubles (what torch draws in float64: exact in float64 precision),
        anything else as float32 (what it draws in float32)."""
        if np.asarray(z).dtype == np.float64:
            zd = np.ascontiguousarray(z, dtype=np.float64).reshape(-1)
            self._check(self._lib.tc_controller_inject_noise_f64(self._ptr, _dp(zd), zd.size))
            return
        zf = np.ascontiguousarray(z, dtype=np.float32).reshape(-1)
        self._check(self._lib.tc_controller_inject_noise(self._ptr, _fp(zf), zf.size))

    def set_sequences(self, U: np.ndarray, A: np.ndarray) -> None:
        """Start the next command from these nominal sequences [T, m] (rounded to float32 in
        float32 precision)."""
        Ud = np.ascontiguousarray(U, dtype=np.float64).reshape(-1)
        Ad = np.ascontiguousarray(A, dtype=np.float64).reshape(-1)
        if Ud.size != self.horizon * self.m or Ad.size != self.horizon * self.m:
            raise NativeError(f"set_sequences: U and A must have {self.horizon} x {self.m} values")
        self._check(self._lib.tc_controller_set_sequences(self._ptr, _dp(Ud), _dp(Ad)))

    def internals(self) -> dict[str, Any]:
        """ControllerUnit.internals()'s keys that the C unit tracks."""
        self._lib.tc_controller_internals(self._ptr, self._internals_ref)
        v = self._internals_struct.unpack_from(self._internals)
        return {key: (list(v[part]) if type(part) is slice else float(v[part])) for key, part in self._internals_parts}

    def sequences(self) -> tuple[np.ndarray, np.ndarray]:
        """(U, A) [T, m] of the last command."""
        U, A = np.zeros((self.horizon, self.m)), np.zeros((self.horizon, self.m))
        self._lib.tc_controller_sequences(self._ptr, _dp(U), _dp(A))
        return U, A

    def planned_states(self) -> np.ndarray:
        """The states ``[T, n]`` the last MPC command expects, as ControllerUnit.planned_states: its
        nominal action sequence rolled out through the model (in the controller's precision) from
        the rollout start it planned from. For displays (the scene's plan); not used for control."""
        x = np.zeros(self.model.rollout_dim)
        if self._lib.tc_controller_plan_rollout_start(self._ptr, _dp(x), x.size) != 0:
            return np.zeros((0, self.n))
        _, actions = self.sequences()
        out = []
        for a in actions:
            x = (self.model.rollout_f64(x, a) if self.precision == "float64" else
                 self.model.rollout(x, a).astype(np.float64))[0]
            out.append(x[: self.n].copy())
        return np.array(out)


def model_weights(model_path: str | Path, fallback_dir: str | Path) -> Path:
    """The record file of a model file: from the cache ``build/native/weights`` (written there on
    first use, which needs torch), or written into ``fallback_dir`` where the cache is read-only
    (the VM's view of the repository) and holds no file for this model yet."""
    from toast_controller.export.native_weights import cached_weights, write_weights

    try:
        WEIGHTS_CACHE.mkdir(parents=True, exist_ok=True)
        return cached_weights(model_path, WEIGHTS_CACHE)
    except OSError:
        from toast_controller.model_expectation import ModelFileError

        if not Path(model_path).is_file():
            raise ModelFileError(f"{model_path}: model file not found") from None
        return write_weights(model_path, Path(fallback_dir) / "weights.bin")


def build_native_controller(plant: Any, model_path: str | Path, config: Any = None, *, target: str | None = None,
                            v_ref: float | None = None, cost_map: Any = None,
                            work_dir: str | Path | None = None) -> NativeController:
    """The native counterpart of :func:`toast_controller.unit.build_controller`: same plant defaults,
    same cost factory; the model's record file comes from :func:`model_weights`, the cost map is
    written into ``work_dir`` (a temporary folder when None), and the C library loads both; SMPPI
    runs in ``config.dtype`` (float32, or float64 as the Python unit's). Imports no torch once the
    model's record file is cached."""
    from toast_controller.config import with_plant_defaults
    from toast_controller.costs import CostContext
    from toast_controller.factories import resolve

    if isinstance(plant, str):
        from plant_models.registry import plant as registered_plant

        plant = registered_plant(plant)
    config = with_plant_defaults(config, plant)
    if work_dir is None:  # the C library reads the files whole at load: a temporary folder will do
        with tempfile.TemporaryDirectory(prefix="toast_native_") as tmp:
            return build_native_controller(plant, model_path, config, target=target, v_ref=v_ref,
                                           cost_map=cost_map, work_dir=tmp)
    folder = Path(work_dir)
    weights = model_weights(model_path, folder)
    cost = resolve(plant.running_cost)(CostContext(target=target, horizon=config.smppi.horizon, v_ref=v_ref,
                                                   cost_map=cost_map))
    native_map = cost_map_of(cost, folder)
    model = NativeModel(weights)
    if not math.isclose(model.dt, config.dt_mpc, rel_tol=1e-9):
        raise NativeError(f"model step dt = {model.dt} s differs from dt_mpc = {config.dt_mpc} s")
    return NativeController(model, config, cost, initial_action=plant.initial_action, cost_map=native_map)
