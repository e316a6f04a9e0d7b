"""What a user of a model file expects of it, and the error that names a mismatch -- without torch.

The model file itself is torch's (toast_controller.model_file); these checks also run on the
native controller's record file (toast_controller.export.native_weights) in processes that never
import torch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence


class ModelFileError(ValueError):
    """A model file that is missing, unreadable, of another format, or does not fit its use."""


@dataclass(frozen=True)
class ModelExpectation:
    """What the user of a model file needs; ``None`` fields are not checked."""

    state_names: Sequence[str] | None = None
    action_names: Sequence[str] | None = None
    dt: float | None = None
    history: int | None = None


def check_expectation(path: Path, spec: Any, expect: ModelExpectation) -> None:
    """``spec``: anything with state_names, action_names, dt and history (a NeuralModelSpec, or what
    :func:`toast_controller.export.native_weights.weights_spec` reads from a record file)."""
    problems = []
    if expect.state_names is not None and tuple(expect.state_names) != spec.state_names:
        problems.append(f"state_names are {list(spec.state_names)}, expected {list(expect.state_names)}")
    if expect.action_names is not None and tuple(expect.action_names) != spec.action_names:
        problems.append(f"action_names are {list(spec.action_names)}, expected {list(expect.action_names)}")
    if expect.dt is not None and not math.isclose(spec.dt, expect.dt, rel_tol=1e-9, abs_tol=1e-12):
        problems.append(f"dt is {spec.dt} s, expected {expect.dt} s (the MPC period dt1 must equal the model step)")
    if expect.history is not None and spec.history != expect.history:
        problems.append(f"history is H={spec.history}, expected H={expect.history}")
    if problems:
        raise ModelFileError(f"{path}: model does not match its use: " + "; ".join(problems))
