"""Where the plant FMUs are, and building them with CMake when they are missing or stale.

The C sources live in ``fmu_src/`` (one folder per model with its ``model.toml`` spec); CMake builds
``build/fmus/<Model>.fmu`` (FMI 3.0) and ``build/fmus/fmi2/<Model>.fmu`` (FMI 2.0). A build is
needed when an FMU is missing or older than any file under ``fmu_src/``; CMake then rebuilds only
what changed. Concurrent callers (several test processes) serialise on a lock file.
"""
from __future__ import annotations

import fcntl
import os
import re
import shutil
import subprocess
import sys
import tomllib
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Iterator

# The C sources are not package data: the FMUs are built from the source checkout this package
# sits in (fmu_src/ beside it), into its build/ folder.
REPO_ROOT = Path(__file__).resolve().parents[1]
FMU_SRC = REPO_ROOT / "fmu_src"
BUILD_DIR = REPO_ROOT / "build"
CMAKE_BUILD_DIR = BUILD_DIR / "cmake"
FMU_DIR = BUILD_DIR / "fmus"
FMI_VERSIONS = (3, 2)
# The shared layer's lower bound on internal_step (fmu_src/codegen/fmu_codegen.py MIN_INTERNAL_STEP, which the
# FMU enforces; the generator runs as a script, so the loader's copy is here, tests/test_fmu_build.py compares)
MIN_INTERNAL_STEP = 1e-6
PLATFORM_DIRS = {3: "x86_64-linux", 2: "linux64"}


class FmuBuildError(RuntimeError):
    """The FMUs could not be configured or built; the message carries CMake's output tail."""


def _spec_toml(path: Path) -> dict:
    """A model.toml's content; parsed once per file version (a run asks for the plant's spec a few
    dozen times, and the Vehicle's spec takes about 10 ms to parse)."""
    st = path.stat()
    return _parse_toml(str(path), st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=64)
def _parse_toml(path: str, mtime_ns: int, size: int) -> dict:
    with open(path, "rb") as f:
        return tomllib.load(f)


def model_specs() -> dict[str, Path]:
    """Model identifier -> its model.toml, for every model registered in fmu_src/CMakeLists.txt
    (a ``toast_add_fmu(<folder>)`` line: the one place that says which models are built)."""
    specs: dict[str, Path] = {}
    cmake_lists = (FMU_SRC / "CMakeLists.txt").read_text()
    for folder in re.findall(r"^\s*toast_add_fmu\(\s*([A-Za-z0-9_\-]+)\s*\)", cmake_lists, re.M):
        spec = FMU_SRC / folder / "model.toml"
        if not spec.is_file():
            continue  # CMake reports the missing spec when it configures
        ident = _spec_toml(spec).get("model", {}).get("identifier")
        if isinstance(ident, str):
            specs[ident] = spec
    return specs


def models() -> list[str]:
    """Identifiers of the models that have a spec in fmu_src/ (Pendulum, Cartpole, ...)."""
    return sorted(model_specs())


def spec_variables(model: str) -> list[dict]:
    """The [[variable]] tables of a model's spec, as written (name, causality, start, unit, ...),
    plus the shared layer's `internal_step` parameter."""
    _check(model, 3)
    return variables_of(model_specs()[model])


def variables_of(spec_path: Path) -> list[dict]:
    """The [[variable]] tables of one model.toml (any folder, a plugin's too), plus ``internal_step``."""
    spec = _spec_toml(Path(spec_path))
    variables = [dict(v) for v in spec.get("variable", [])]
    variables.append({"name": "internal_step", "causality": "parameter", "unit": "s",
                      "start": float(spec["model"].get("internal_step", 1e-3)), "positive": True,
                      "min": MIN_INTERNAL_STEP,
                      "description": "fixed RK4 step inside each communication step"})
    return variables


def start_values(model: str) -> dict[str, object]:
    """Default (start) values of every parameter and input of `model`, from its spec."""
    return {v["name"]: v["start"] for v in spec_variables(model)
            if v.get("causality") in ("parameter", "input")}


def variable_names(model: str, causality: str) -> tuple[str, ...]:
    """Names of `model`'s variables of one causality (input, output, parameter, local), spec order."""
    return tuple(v["name"] for v in spec_variables(model) if v.get("causality") == causality)


def fmu_path(model: str, fmi_version: int = 3) -> Path:
    """Where the FMU of `model` for FMI `fmi_version` is (whether or not it is built)."""
    _check(model, fmi_version)
    return FMU_DIR / f"{model}.fmu" if fmi_version == 3 else FMU_DIR / "fmi2" / f"{model}.fmu"


def binary_path(model: str, fmi_version: int = 3) -> Path:
    """The FMU's shared library in the CMake staging folder (what the harness loads)."""
    _check(model, fmi_version)
    return (CMAKE_BUILD_DIR / "stage" / f"fmi{fmi_version}" / model / "binaries"
            / PLATFORM_DIRS[fmi_version] / f"{model}.so")


def harness_path(model: str, fmi_version: int = 3) -> Path:
    """The FMI call-sequence harness built for `model` and `fmi_version` (fmu_src/harness)."""
    _check(model, fmi_version)
    return CMAKE_BUILD_DIR / "harness" / f"fmu_harness_{model}_fmi{fmi_version}"


def _check(model: str, fmi_version: int) -> None:
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"fmi_version {fmi_version!r}: expected 3 or 2")
    known = models()
    if model not in known:
        raise ValueError(f"unknown model {model!r}; models with a spec in {FMU_SRC}: {', '.join(known)}")


# Shared inputs of every model's build (besides the model's own folder).
SHARED_SOURCES = ("common", "codegen", "harness", "CMakeLists.txt")


def _newest_mtime(paths: list[Path]) -> float:
    newest = 0.0
    for path in paths:
        if path.is_file():
            newest = max(newest, path.stat().st_mtime)
        for root, _dirs, files in os.walk(path):
            for name in files:
                newest = max(newest, (Path(root) / name).stat().st_mtime)
    return newest


def is_stale(model: str, fmi_version: int = 3) -> bool:
    """True when the FMU is missing or older than its model folder or the shared layer."""
    path = fmu_path(model, fmi_version)
    if not path.exists():
        return True
    sources = [model_specs()[model].parent] + [FMU_SRC / s for s in SHARED_SOURCES]
    return path.stat().st_mtime < _newest_mtime(sources)


def model_targets(model: str) -> list[str]:
    """CMake targets of one model: both FMUs and both harnesses."""
    return [t for v in FMI_VERSIONS for t in (f"{model}_fmi{v}_fmu", f"fmu_harness_{model}_fmi{v}")]


@contextmanager
def _build_lock() -> Iterator[None]:
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with open(BUILD_DIR / ".fmu_build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _run(cmd: list[str], quiet: bool) -> None:
    proc = subprocess.run(cmd, cwd=REPO_ROOT, capture_output=quiet, text=True)
    if proc.returncode != 0:
        tail = ((proc.stdout or "") + (proc.stderr or ""))[-4000:] if quiet else ""
        raise FmuBuildError(f"command failed (exit {proc.returncode}): {' '.join(cmd)}\n{tail}")


def build_fmus(only: list[str] | None = None, quiet: bool = True, jobs: int = 2) -> list[Path]:
    """Configure (first time) and build FMUs and harnesses with CMake; return the FMU paths.

    `only`: model identifiers to build (default: every model). Needs cmake and a C compiler.
    """
    cmake = shutil.which("cmake")
    if cmake is None:
        raise FmuBuildError("cmake not found on PATH (tools/install.sh installs it)")
    names = models() if only is None else list(only)
    for name in names:
        _check(name, 3)
    with _build_lock():
        cache = CMAKE_BUILD_DIR / "CMakeCache.txt"
        configured = cache.exists() and re.search(
            rf"^Python3_EXECUTABLE:[A-Z]+={re.escape(sys.executable)}$", cache.read_text(), re.M)
        if not configured:  # first build, or another Python than the one that configured it
            _run([cmake, "-S", str(FMU_SRC), "-B", str(CMAKE_BUILD_DIR),
                  "-DCMAKE_BUILD_TYPE=Release", f"-DPython3_EXECUTABLE:FILEPATH={sys.executable}",
                  f"-DFMU_OUTPUT_DIR={FMU_DIR}"], quiet)
        cmd = [cmake, "--build", str(CMAKE_BUILD_DIR), "-j", str(jobs)]
        if only is not None:
            for name in names:
                cmd += ["--target", *model_targets(name)]
        _run(cmd, quiet)
    built = [fmu_path(m, v) for m in names for v in FMI_VERSIONS]
    missing = [p for p in built if not p.exists()]
    if missing:
        raise FmuBuildError(
            f"not produced by the build: {', '.join(map(str, missing))}; is toast_add_fmu(<folder>) "
            f"for the model in {FMU_SRC / 'CMakeLists.txt'}?")
    # CMake leaves an FMU untouched when a change did not alter it (a comment in a spec); mark it
    # checked so the mtime test does not call CMake every time.
    for p in built:
        p.touch()
    return built


def ensure_fmu(model: str, fmi_version: int = 3) -> Path:
    """Path of the built FMU of `model` (FMI 3 or 2), building that model's FMUs and harnesses
    (both FMI versions) when missing or stale."""
    path = fmu_path(model, fmi_version)
    if is_stale(model, fmi_version):
        build_fmus([model])
    return path


# -- FMUs from a folder outside fmu_src/ (a plugin plant's, the benchmarks' Null model) ------------
def folder_identifier(folder: Path) -> str:
    """The model identifier in ``folder/model.toml``."""
    spec = Path(folder) / "model.toml"
    if not spec.is_file():
        raise FmuBuildError(f"{folder}: no model.toml (an FMU folder holds model.toml and the model's *.c)")
    ident = _spec_toml(spec).get("model", {}).get("identifier")
    if not isinstance(ident, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", ident):
        raise FmuBuildError(f"{spec}: [model] identifier must be a C identifier, got {ident!r}")
    return ident


def folder_build_dir(folder: Path) -> Path:
    """build/plugins/<identifier>/: a CMake tree of its own, so the main build stays as it is."""
    return BUILD_DIR / "plugins" / folder_identifier(folder)


def ensure_folder_fmu(folder: Path, fmi_version: int = 3, quiet: bool = True) -> Path:
    """The FMU of the model in ``folder`` (model.toml + *.c over the shared FMI layer of fmu_src/),
    built with fmu_src/CMakeLists.txt's ``TOAST_FMU_EXTRA_MODELS`` into ``folder_build_dir`` when
    missing or older than the folder or the shared layer; also builds its harnesses."""
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"fmi_version {fmi_version!r}: expected 3 or 2")
    folder = Path(folder).resolve()
    ident = folder_identifier(folder)
    root = folder_build_dir(folder)
    out = root / "fmus"
    path = out / f"{ident}.fmu" if fmi_version == 3 else out / "fmi2" / f"{ident}.fmu"
    sources = [folder] + [FMU_SRC / s for s in SHARED_SOURCES]
    if path.exists() and path.stat().st_mtime >= _newest_mtime(sources):
        return path
    cmake = shutil.which("cmake")
    if cmake is None:
        raise FmuBuildError("cmake not found on PATH (tools/install.sh installs it)")
    cmake_dir = root / "cmake"
    with _build_lock():
        if not (cmake_dir / "CMakeCache.txt").exists():
            _run([cmake, "-S", str(FMU_SRC), "-B", str(cmake_dir), "-DCMAKE_BUILD_TYPE=Release",
                  f"-DPython3_EXECUTABLE:FILEPATH={sys.executable}", f"-DTOAST_FMU_EXTRA_MODELS={folder}",
                  f"-DFMU_OUTPUT_DIR={out}", "-DTOAST_FMU_HARNESS=ON"], quiet)
        _run([cmake, "--build", str(cmake_dir), "--target", *model_targets(ident)], quiet)
    for v in FMI_VERSIONS:
        built = out / f"{ident}.fmu" if v == 3 else out / "fmi2" / f"{ident}.fmu"
        if not built.exists():
            raise FmuBuildError(f"{folder}: the build did not produce {built}")
        built.touch()
    return path
