"""Instructions per step of the SIL engine alone (``toast bench sil``'s first row), by callgrind.

Wall and CPU time on a shared two-core machine move by 30 % from one command to the next; the
instruction count of the same code does not. Run under valgrind::

    valgrind --tool=callgrind --instr-atstart=no --callgrind-out-file=build/cg/cg.%p \\
        python3 -m tools.bench.sil_callgrind

or simply ``python3 -m tools.bench.sil_callgrind --run`` (which starts that command and prints the
result). In one process: a warm-up run (imports, the FMU's unpacking, lazy caches), then the
bench's engine-alone scenario for 2 s and for 8 s with instrumentation switched on only around
each run (callgrind's client requests, through a tiny helper compiled into build/cg on first use).
Ir(8 s) - Ir(2 s) over 600 steps is what one step costs; it also counts what grows with the
duration outside the loop (the wind series, the summary's arrays), the same for every version. The
runs make no plot.png: the bench's CPU time ends before the plot too (Engine._finish), and its PNG
compression grows with the points plotted.
"""
from __future__ import annotations

import argparse
import ctypes
import glob
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "build" / "cg"
_HELPER_C = r"""
#include <valgrind/callgrind.h>
void cg_start(void) { CALLGRIND_ZERO_STATS; CALLGRIND_START_INSTRUMENTATION; }
void cg_stop(const char *name) { CALLGRIND_STOP_INSTRUMENTATION; CALLGRIND_DUMP_STATS_AT(name); }
"""
DURATIONS = (2.0, 8.0)


def _helper() -> ctypes.CDLL:
    """The client-request helper (compiled once; the macros are no-ops outside valgrind)."""
    OUT.mkdir(parents=True, exist_ok=True)
    so = OUT / "cg_helper.so"
    if not so.exists():
        src = OUT / "cg_helper.c"
        src.write_text(_HELPER_C)
        subprocess.run(["gcc", "-O1", "-shared", "-fPIC", "-o", str(so), str(src)], check=True)
    lib = ctypes.CDLL(str(so))
    lib.cg_stop.argtypes = [ctypes.c_char_p]
    return lib


def measure() -> None:
    """The runs inside valgrind (instrumentation switched on around the two timed runs)."""
    from scenarios.math_threads import limit_math_threads

    limit_math_threads()
    from scenarios.engine import run_scenario
    from tools.bench.sil import CONST, SCENARIO

    lib = _helper()
    for i, duration in enumerate((2.0, *DURATIONS)):
        with tempfile.TemporaryDirectory() as d:
            if i:
                lib.cg_start()
            run_scenario(SCENARIO, out_dir=Path(d) / "run", controller="constant",
                         overrides={**CONST, "duration": duration}, plot=False)
            if i:
                lib.cg_stop(f"run_{duration:g}s".encode())


def _total(path: str) -> int:
    text = Path(path).read_text(errors="replace")
    m = re.search(r"^totals:\s+(\d+)", text, re.M)
    if m is None:
        raise ValueError(f"{path}: no totals line")
    return int(m.group(1))


def run_valgrind() -> dict:
    """Start the measurement under valgrind and read its two dumps."""
    OUT.mkdir(parents=True, exist_ok=True)
    _helper()
    before = set(glob.glob(str(OUT / "cg.*")))
    cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={OUT}/cg.%p",
           sys.executable, "-m", "tools.bench.sil_callgrind"]
    subprocess.run(cmd, check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    dumps = sorted(set(glob.glob(str(OUT / "cg.*"))) - before)
    by_run = {}
    for p in dumps:
        head = Path(p).read_text(errors="replace")[:4000]
        m = re.search(r"^desc: Trigger: Client Request: run_([\d.]+)s", head, re.M)
        if m:
            by_run[float(m.group(1))] = (p, _total(p))
    ir2, ir8 = by_run[DURATIONS[0]][1], by_run[DURATIONS[1]][1]
    steps = round((DURATIONS[1] - DURATIONS[0]) / 0.01)
    return {"ir_2s": ir2, "ir_8s": ir8, "ir_per_step": (ir8 - ir2) / steps,
            "files": {k: v[0] for k, v in by_run.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", action="store_true", help="start valgrind and print the instructions per step")
    args = parser.parse_args()
    if args.run:
        r = run_valgrind()
        print(f"Ir 2 s {r['ir_2s']}, Ir 8 s {r['ir_8s']}: {r['ir_per_step'] / 1e3:.1f} k instructions per step")
        print(f"dumps: {r['files']}")
    else:
        measure()


if __name__ == "__main__":
    main()
