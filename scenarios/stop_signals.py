"""SIGINT and SIGTERM during a run: the run stops after a whole step, and a second signal at once.

Why: Python's SIGINT handler raises KeyboardInterrupt wherever the interpreter happens to be, in
the middle of a step: the recording then held one step more than its `run_end` said (`toast mcap
check` reported PROBLEMS) and no summary.json was written; SIGTERM ended the process with nothing
finished. Under ``StopSignals`` both only note the signal; the run loop looks at ``signum``
between two steps and ends the run cleanly (engine.py).

A second stop signal ends the process at once (exit 128 + signal), even inside a long C call (a
plant FMU's doStep, the native controller): Python runs signal handlers only between bytecodes of
the main thread, so they cannot run during such a call. The interpreter's C-level handler writes
each signal's number to the wakeup fd the moment it arrives; a watcher thread reads it and, at
the second stop signal, ends the process (ctypes releases the GIL during the call, so the thread
runs). What the process had flushed stays on disk: `toast mcap recover` finishes run.mcap.
"""
from __future__ import annotations

import os
import signal
import threading
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """``with StopSignals(last_words) as stop:`` SIGINT and SIGTERM set ``stop.signum`` (the first
    one's) instead of acting; the second one ends the process at once, writing ``last_words`` (one
    line, the signal's name in ``{signal}``) to stderr. Only the main thread can take signals: in
    another thread (a sweep worker's) it does nothing. The previous handlers and wakeup fd are back
    on leaving."""

    def __init__(self, last_words: str = "{signal} again: stopped at once") -> None:
        self.signum: int | None = None
        self.last_words = last_words
        self._previous: dict[int, Any] = {}
        self._wakeup: tuple[int, int] | None = None  # the pipe (read end, write end)
        self._old_wakeup = -1
        self._watcher: threading.Thread | None = None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum
        for sig in self._previous:  # from now on a stop signal gets the default action: the process ends
            signal.signal(sig, signal.SIG_DFL)

    def _watch(self, fd: int) -> None:
        """The watcher thread: count the stop signals as they arrive; end the process at the second."""
        seen = 0
        while True:
            try:
                data = os.read(fd, 64)
            except OSError:
                return
            if not data:  # the write end was closed: the run is over
                return
            for signum in data:
                if signum in STOP_SIGNALS:
                    seen += 1
                    if seen >= 2:
                        line = self.last_words.format(signal=signal.Signals(signum).name)
                        os.write(2, (line + "\n").encode(errors="replace"))
                        os._exit(128 + signum)

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is not threading.main_thread():
            return self
        for sig in STOP_SIGNALS:
            try:
                self._previous[sig] = signal.signal(sig, self._handler)
            except (ValueError, OSError):  # not settable here (an embedding that forbids it)
                pass
        if not self._previous:
            return self
        r, w = os.pipe()
        os.set_blocking(w, False)  # the C handler must never block
        try:
            self._old_wakeup = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        except (ValueError, OSError):
            os.close(r)
            os.close(w)
            return self
        self._wakeup = (r, w)
        self._watcher = threading.Thread(target=self._watch, args=(r,), name="toast-stop-signals", daemon=True)
        self._watcher.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        """The previous handlers and wakeup fd back, the watcher ended (idempotent)."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        self._previous.clear()
        if self._wakeup is not None:
            r, w = self._wakeup
            self._wakeup = None
            signal.set_wakeup_fd(self._old_wakeup)
            os.close(w)  # the watcher reads the end of the pipe and returns
            if self._watcher is not None:
                self._watcher.join(timeout=5.0)
                self._watcher = None
            os.close(r)
