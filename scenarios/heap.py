"""The run loop's garbage collection: the heap that exists before the loop is frozen for it.

Why: a run allocates short-lived objects every step (frames, dicts, JSON), which start CPython's
cyclic collector; its full collections walk every object of the process, and with torch,
matplotlib and earlier runs loaded that is most of the step's time (the engine ran at about half
its speed from the third run of a process on). ``gc.freeze()`` puts the objects that exist before
the loop out of the collector's sight; what the run creates is still collected as usual, and at
the end ``gc.unfreeze()`` hands the old objects back (unless the process had frozen objects
itself, which stay frozen).
"""
from __future__ import annotations

import gc
from contextlib import contextmanager
from typing import Iterator


@contextmanager
def frozen_heap() -> Iterator[None]:
    """Freeze the objects alive now for the duration of the block."""
    owner = gc.get_freeze_count() == 0
    gc.freeze()
    try:
        yield
    finally:
        if owner:
            gc.unfreeze()
