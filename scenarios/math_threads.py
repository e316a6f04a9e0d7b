"""Thread counts of the math libraries for SIL runs, set before numpy / torch are imported.

The engine's step is sequential and its matrices are small (a 2x2 Riccati equation, 1000 x 32
network batches): on the 2-core machine, OpenBLAS/OpenMP worker threads cost more in wake-ups and
contention than they gain (measured: the TOAST pendulum's controller step 11.5 ms with the default
threads, 4.8 ms with one, on a loaded machine). `TOAST_MATH_THREADS` overrides the count; variables
already set in the environment are left alone.
"""
from __future__ import annotations

import os
import sys

VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_math_threads() -> int:
    """Apply the thread count (default 1); returns it. No effect on libraries already loaded."""
    n = int(os.environ.get("TOAST_MATH_THREADS", "1"))
    for var in VARIABLES:
        os.environ.setdefault(var, str(n))
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)
    return n
