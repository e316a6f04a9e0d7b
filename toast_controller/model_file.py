"""One file per trained neural dynamics model: weights, normalisation, spec and provenance.

The file is a ``torch.save`` archive of plain data (loaded with ``weights_only=True``, so opening a
model file never executes code from it):

``{"format": "toast-neural-dynamics", "version": 1, "spec": {...}, "state_dict": {...},
"metadata": {...}}``

``spec`` is :class:`~toast_controller.dynamics.neural.NeuralModelSpec` (features, predicted states,
kinematics, widths, history H, dt). The normalisation statistics are buffers in ``state_dict``.
``metadata`` records provenance: ``training_data_sha256`` (hash of the exact training arrays),
``command`` (the ``toast train ...`` line), ``seed``, test metrics, library versions.

:func:`load_model` checks the file against its intended use (:class:`ModelExpectation`: state and
action names, dt, history) and raises :class:`ModelFileError` naming the file, the field, the value
in the file and the value expected.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from toast_controller.dynamics.neural import NeuralDynamics, NeuralModelSpec

FORMAT = "toast-neural-dynamics"
VERSION = 1


class ModelFileError(ValueError):
    """A model file that is missing, unreadable, of another format, or does not fit its use."""


@dataclass(frozen=True)
class ModelExpectation:
    """What the user of a model file needs; ``None`` fields are not checked."""

    state_names: Sequence[str] | None = None
    action_names: Sequence[str] | None = None
    dt: float | None = None
    history: int | None = None


def dataset_sha256(*arrays: np.ndarray | torch.Tensor) -> str:
    """Hash of training arrays (shape, dtype and bytes), independent of how they were produced."""
    h = hashlib.sha256()
    for a in arrays:
        arr = a.detach().cpu().numpy() if isinstance(a, torch.Tensor) else np.asarray(a)
        arr = np.ascontiguousarray(arr)
        h.update(f"{arr.dtype.str}{arr.shape}".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def save_model(path: str | Path, model: NeuralDynamics, metadata: dict[str, Any]) -> Path:
    """Write ``model`` (as float32 CPU tensors) with ``metadata`` (JSON-serialisable) to ``path``.

    Also writes ``<path>.json``: the spec and metadata as readable text, for reviewers and for the
    provenance line (``command``, ``seed``) without loading torch.
    """
    path = Path(path)
    try:
        metadata = json.loads(json.dumps(metadata))  # plain JSON types only (str subclasses become str)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"model metadata must be JSON-serialisable: {exc}") from exc
    state = {k: v.detach().to("cpu", torch.float32).contiguous().clone() for k, v in model.state_dict().items()}
    payload = {"format": FORMAT, "version": VERSION, "spec": model.spec.to_dict(), "state_dict": state,
               "metadata": dict(metadata)}
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)
    sidecar = sidecar_path(path)
    sidecar.write_text(json.dumps({"format": FORMAT, "version": VERSION, "file": path.name,
                                   "spec": payload["spec"], "metadata": payload["metadata"]},
                                  indent=2, sort_keys=True) + "\n")
    return path


def sidecar_path(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".json")


def read_payload(path: str | Path) -> dict[str, Any]:
    """The raw, format-checked content of a model file."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: model file not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types (zip, pickle, legacy format)
        first_line = (str(exc).strip().splitlines() or [""])[0][:200]
        raise ModelFileError(f"{path}: not a readable {FORMAT} model file ({type(exc).__name__}: {first_line})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ModelFileError(f"{path}: format is {found!r}, expected {FORMAT!r}")
    if payload.get("version") != VERSION:
        raise ModelFileError(f"{path}: format version {payload.get('version')!r} is not supported (expected {VERSION})")
    for key in ("spec", "state_dict", "metadata"):
        if key not in payload:
            raise ModelFileError(f"{path}: missing key {key!r}")
    return payload


def load_model(path: str | Path, expect: ModelExpectation | None = None,
               dtype: torch.dtype = torch.float32) -> NeuralDynamics:
    """Load a model file and check it against ``expect`` (see :class:`ModelExpectation`)."""
    path = Path(path)
    payload = read_payload(path)
    try:
        spec = NeuralModelSpec.from_dict(payload["spec"])
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: invalid spec: {exc}") from exc
    if expect is not None:
        check_expectation(path, spec, expect)
    model = NeuralDynamics(spec)
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError as exc:
        raise ModelFileError(f"{path}: weights do not match the spec: {exc}") from exc
    for name, t in model.state_dict().items():
        if not torch.all(torch.isfinite(t)):
            raise ModelFileError(f"{path}: tensor {name!r} contains NaN or inf")
    model = model.to(dtype)
    model.metadata = dict(payload["metadata"])  # type: ignore[attr-defined]
    model.source_path = str(path)  # type: ignore[attr-defined]
    model.eval()
    return model


def check_expectation(path: Path, spec: NeuralModelSpec, expect: ModelExpectation) -> None:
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
