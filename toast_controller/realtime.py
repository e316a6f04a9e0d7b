"""The native controller for a real-time loop: the MPC on a worker thread, the feedback on time.

Why: a real-time CAN node must send its command every 10 ms whatever the MPC costs. In the
engine and the FMU an MPC instant runs inside the step (deterministic, as the paper's Algorithm 1);
on a wall clock that step would take the whole SMPPI command (about 17 ms on the host for the
pendulum, hundreds of ms for the vehicle at K = 10000, far more in the emulated VM) and stall
the cycle. Here an MPC instant only takes the state (``plan_start``); the C library computes the
plan on a worker thread (ctypes releases the GIL) while every step runs the feedback on the
current plan; the new plan is committed at the first step after it is ready, and the feedback
tracks its reference from the instant it was started (x~*(t) interpolates from the plan's t0).

What it costs, and reports: a plan arrives ``latency`` after its instant (the TOAST feedback
meanwhile tracks the previous plan, held at x1* past its period); an instant that falls while a
plan is still computing starts at the first step after the commit (``late_starts``; the C
schedule then jumps over the instants that passed). With a latency below one MPC period every plan
starts on its instant. The first plan computes on the worker too: until it is committed the
steps send the nominal sequence's first action (the plant's initial action, zero for the
pendulum), so no step waits for an MPC, not even the first (in the emulated VM a plan takes most
of a second).
"""
from __future__ import annotations

import threading
import time
from typing import Any, Sequence

import numpy as np

from toast_controller.native import NativeController, NativeError


class RealTimeController:
    """``reset`` / ``step`` / ``internals`` / ``close`` as the engine's controller units, over a
    :class:`~toast_controller.native.NativeController` whose MPC instants run on a worker thread."""

    def __init__(self, controller: NativeController) -> None:
        self.controller = controller
        self._worker: threading.Thread | None = None
        self._hold = np.zeros(controller.m)  # set by reset: the nominal first action
        self._failure: BaseException | None = None
        self._started_at = 0.0
        self._late = False
        self.plans = 0  # committed
        self.late_starts = 0  # plans started after their instant, which fell while one was computing
        self.latency_s: list[float] = []  # wall time from plan_start to the commit, per plan

    def reset(self, t0: float, x0: Sequence[float], reseed: bool = True) -> None:
        self._join()
        self.controller.reset(t0, x0, reseed)
        self.plans, self.late_starts, self.latency_s, self._late = 0, 0, [], False
        self._hold = np.array(self.controller.sequences()[1][0])  # what the steps send before a plan

    def step(self, t: float, x: Sequence[float]) -> np.ndarray:
        c = self.controller
        if self._worker is not None and not self._worker.is_alive():
            self._finish()
        if c.plan_due(t):
            if self._worker is not None:  # the instant stays due: the first step after the commit starts it
                self._late = True
                return self._output(t, x)
            if self._late:
                self.late_starts += 1
                self._late = False
            c.plan_start(t, x)
            self._started_at = time.perf_counter()
            self._worker = threading.Thread(target=self._compute, name="toast-plan", daemon=True)
            self._worker.start()
        return self._output(t, x)

    def _output(self, t: float, x: Sequence[float]) -> np.ndarray:
        if self.plans == 0:  # nothing to track yet
            return self._hold.copy()
        return self.controller.feedback(t, x)

    def _compute(self) -> None:
        try:
            self.controller.plan_compute()
        except BaseException as exc:  # noqa: BLE001 - re-raised on the caller's thread
            self._failure = exc

    def _finish(self) -> None:
        assert self._worker is not None
        self._worker.join()
        self._worker = None
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise NativeError(f"plan on the worker thread failed: {failure}") from failure
        self._commit()

    def _commit(self) -> None:
        self.controller.plan_commit()
        self.plans += 1
        self.latency_s.append(time.perf_counter() - self._started_at)

    def _join(self) -> None:
        if self._worker is not None:
            self._worker.join()
            self._worker = None
            self._failure = None

    def internals(self) -> dict[str, Any]:
        """The C unit's; before the first plan commits, ``t_mpc`` is None (no plan tracked) and ``u``
        the nominal first action the step sent."""
        d = self.controller.internals()
        if self.plans == 0:
            d.update(t_mpc=None, u=[float(v) for v in self._hold], mpc_updated=0.0)
        return d

    def timing(self) -> dict[str, Any]:
        """Plans, late starts and the plans' latency (ms) for a node's summary."""
        lat = np.array(self.latency_s) * 1e3
        return {"plans": self.plans, "late_starts": self.late_starts,
                "latency_ms_median": round(float(np.median(lat)), 3) if lat.size else None,
                "latency_ms_max": round(float(lat.max()), 3) if lat.size else None}

    def close(self) -> None:
        self._join()
