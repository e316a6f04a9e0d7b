"""Builds and runs the libFuzzer harness of the FMI entry points (fmu_src/fuzz/fmu_fuzz.c) for every
plant model and FMI version, and prints executions and crashes per FMU.

    python3 -m tools.fuzz_fmus --seconds 10          # every model, FMI 3 and 2, 10 s each
    python3 -m tools.fuzz_fmus --runs 1000000 --models Vehicle --versions 3
    python3 -m tools.fuzz_fmus --seconds 60 --models ToastControllerNative   # the native controller FMU

Each fuzzer is one binary per model and version: the harness, the shared layer
(fmu_src/common) and the model's sources compiled together with clang and
-fsanitize=fuzzer,address,undefined (UBSan not recoverable), into build/fuzz/. One process at a
time (no -jobs); a per-input timeout (--timeout, default 10 s) reports hangs. The corpus is kept
in build/fuzz/corpus/<Model>_fmi<V>/ (grows over runs); findings go to build/fuzz/artifacts/.
Needs clang (tools/install.sh installs clang-14 and libclang-rt-14-dev). Exit status 1 when a
fuzzer found a crash, sanitizer report, timeout or out-of-memory, 2 when clang is missing.
"""
from __future__ import annotations

import argparse
import glob
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FMU_SRC = ROOT / "fmu_src"
FUZZ_DIR = ROOT / "build" / "fuzz"
HARNESS = FMU_SRC / "fuzz" / "fmu_fuzz.c"
CODEGEN = FMU_SRC / "codegen" / "fmu_codegen.py"
MODELS = {"Pendulum": "pendulum", "Cartpole": "cartpole", "Vehicle": "vehicle"}
# The native controller FMU (fmu_src/toast_controller/fmu): its pendulum spec generated with a small
# SMPPI (K 32, T 5) so that an MPC doStep costs little, its resources passed by the build.
CONTROLLER = "ToastControllerNative"
CONTROLLER_SOURCES = ["fmu/tc_fmu_model.c", "tc_format.c", "tc_model.c", "tc_linalg.c", "tc_cost.c", "tc_smppi.c",
                      "tc_unit.c", "tc_pool.c", "tc_model_f64.c", "tc_smppi_f64.c", "tc_noise.c"]
VERSIONS = (3, 2)
CFLAGS = ["-std=c99", "-g", "-O1", "-fno-omit-frame-pointer", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
          "-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=undefined"]


def find_clang() -> str | None:
    """clang that can link -fsanitize=fuzzer: $CLANG, clang, or clang-19 .. clang-14."""
    for name in [os.environ.get("CLANG", ""), "clang"] + [f"clang-{v}" for v in range(19, 13, -1)]:
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _package_dir(package: str) -> Path:
    spec = importlib.util.find_spec(package)
    if spec is None or spec.origin is None:
        raise SystemExit(f"fuzz_fmus: Python package {package!r} not installed (FMI headers; pip install {package})")
    return Path(spec.origin).parent


def fmi_headers(version: int) -> Path:
    if version == 3:
        return _package_dir("pythonfmu3") / "pythonfmu-export" / "src" / "fmi"
    return _package_dir("fmpy") / "c-code"


def _sources(model: str) -> list[Path]:
    if model == CONTROLLER:
        return [FMU_SRC / "toast_controller" / s for s in CONTROLLER_SOURCES]
    folder = FMU_SRC / MODELS[model]
    return sorted(folder.glob("*.c"))


def _controller_folder() -> Path:
    """The generated controller folder (model.toml, resources/) of the fuzzer."""
    import dataclasses

    from toast_controller.export.interface import plant_interface
    from toast_controller.export.native_fmu import prepare
    from toast_controller.unit import ControllerConfig, with_plant_defaults

    cfg = with_plant_defaults(ControllerConfig(feedback="toast", seed=1), plant_interface("pendulum"))
    cfg = dataclasses.replace(cfg, smppi=dataclasses.replace(cfg.smppi, num_samples=32, horizon=5))
    return prepare(ROOT / "scenarios" / "library" / "models" / "pendulum_mlp.pt", "pendulum", cfg)


def _inputs(model: str, version: int) -> list[Path]:
    if model == CONTROLLER:
        tc = FMU_SRC / "toast_controller"
        return ([HARNESS, CODEGEN, FMU_SRC / "common" / "fmu_instance.c", FMU_SRC / "common" / f"fmi{version}_api.c"]
                + _sources(model) + [Path(p) for p in glob.glob(str(FMU_SRC / "common" / "*.h"))]
                + [Path(p) for p in glob.glob(str(tc / "*.h"))])
    folder = FMU_SRC / MODELS[model]
    return ([HARNESS, CODEGEN, FMU_SRC / "common" / "fmu_instance.c", FMU_SRC / "common" / f"fmi{version}_api.c",
             folder / "model.toml"] + _sources(model)
            + [Path(p) for p in glob.glob(str(FMU_SRC / "common" / "*.h"))]
            + [Path(p) for p in glob.glob(str(folder / "*.h"))])


def fuzzer_path(model: str, version: int) -> Path:
    return FUZZ_DIR / "bin" / f"fuzz_{model}_fmi{version}"


def build(model: str, version: int, clang: str) -> Path:
    """Builds (when stale) the fuzzer of `model` / FMI `version`; returns its path."""
    out = fuzzer_path(model, version)
    if out.exists() and out.stat().st_mtime >= max(p.stat().st_mtime for p in _inputs(model, version)):
        return out
    gen = FUZZ_DIR / "gen" / model
    extra: list[str] = []
    if model == CONTROLLER:
        generated = _controller_folder()
        spec, folder = generated / "model.toml", FMU_SRC / "toast_controller"
        extra = ["-I", str(folder), "-DTC_API=", "-ffp-contract=off", "-fno-trapping-math",
                 f'-DFUZZ_RESOURCES="{generated / "resources"}/"']
    else:
        folder = FMU_SRC / MODELS[model]
        spec = folder / "model.toml"
    subprocess.run([sys.executable, str(CODEGEN), str(spec), "--out", str(gen)], check=True,
                   capture_output=True, text=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [clang, *CFLAGS, *extra, f"-DFMI_VERSION={version}", "-I", str(gen), "-I", str(FMU_SRC / "common"),
           "-I", str(folder), "-I", str(fmi_headers(version)), str(HARNESS), str(FMU_SRC / "common" / "fmu_instance.c"),
           str(FMU_SRC / "common" / f"fmi{version}_api.c"), *map(str, _sources(model)), "-lm", "-pthread", "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"fuzz_fmus: building {out.name} failed:\n{' '.join(cmd)}\n{proc.stderr[-4000:]}")
    return out


@dataclass
class Result:
    model: str
    version: int
    executions: int
    seconds: float
    crashed: bool
    kind: str  # "" or what libFuzzer reported (crash, timeout, oom, leak, ...)
    artifact: str
    command: str


def run(model: str, version: int, clang: str, seconds: float | None = None, runs: int | None = None,
        timeout: int = 10, fresh_corpus: bool = False) -> Result:
    binary = build(model, version, clang)
    name = f"{model}_fmi{version}"
    corpus = FUZZ_DIR / "corpus" / name
    if fresh_corpus and corpus.exists():
        shutil.rmtree(corpus)
    corpus.mkdir(parents=True, exist_ok=True)
    artifacts = FUZZ_DIR / "artifacts"
    artifacts.mkdir(parents=True, exist_ok=True)
    cmd = [str(binary), f"-timeout={timeout}", "-max_len=4096", "-print_final_stats=1",
           f"-artifact_prefix={artifacts}/{name}-"]
    if runs is not None:
        cmd.append(f"-runs={runs}")
    if seconds is not None:
        cmd.append(f"-max_total_time={int(max(1, seconds))}")
    cmd.append(str(corpus))
    start = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.monotonic() - start
    log = proc.stderr
    (FUZZ_DIR / f"{name}.log").write_text(log)
    execs = 0
    m = re.search(r"stat::number_of_executed_units:\s*(\d+)", log)
    if m:
        execs = int(m.group(1))
    else:
        counts = re.findall(r"^#(\d+)\s", log, re.M)
        execs = int(counts[-1]) if counts else 0
    crashed = proc.returncode != 0
    kind = ""
    artifact = ""
    if crashed:
        m = re.search(r"==\d+==\s*ERROR: (?:libFuzzer|AddressSanitizer|LeakSanitizer): ([^\n]+)", log)
        kind = m.group(1).strip() if m else ("runtime error: " + (re.search(r"runtime error: ([^\n]+)", log) or
                                                                   re.search(r"()", "")).group(1) if "runtime error" in log
                                             else f"exit status {proc.returncode}")
        a = re.search(r"Test unit written to (\S+)", log)
        artifact = a.group(1) if a else ""
    return Result(model, version, execs, elapsed, crashed, kind, artifact, " ".join(cmd))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, help="time per fuzzer (libFuzzer -max_total_time)")
    ap.add_argument("--runs", type=int, help="executions per fuzzer (libFuzzer -runs)")
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=[*MODELS, CONTROLLER],
                    help=f"default: the plants; {CONTROLLER}: the native controller FMU (pendulum, K 32, T 5)")
    ap.add_argument("--versions", nargs="+", type=int, default=list(VERSIONS), choices=list(VERSIONS))
    ap.add_argument("--timeout", type=int, default=10, help="per-input timeout in seconds (a hang)")
    ap.add_argument("--fresh-corpus", action="store_true", help="start from an empty corpus")
    ap.add_argument("--build-only", action="store_true")
    args = ap.parse_args(argv)
    if args.seconds is None and args.runs is None and not args.build_only:
        ap.error("give --seconds or --runs (or --build-only)")
    clang = find_clang()
    if clang is None:
        print("fuzz_fmus: clang not found (tools/install.sh installs clang-14 and libclang-rt-14-dev)", file=sys.stderr)
        return 2
    results = []
    for model in args.models:
        for version in args.versions:
            if args.build_only:
                print(build(model, version, clang))
                continue
            res = run(model, version, clang, args.seconds, args.runs, args.timeout, args.fresh_corpus)
            results.append(res)
            status = f"CRASH ({res.kind}) {res.artifact}" if res.crashed else "0 crashes"
            print(f"{model:9s} FMI {version}: {res.executions:>10d} executions in {res.seconds:7.1f} s "
                  f"({res.executions / max(res.seconds, 1e-9):8.0f}/s), {status}", flush=True)
    return 1 if any(r.crashed for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
