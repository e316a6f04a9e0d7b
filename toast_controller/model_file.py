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
from pathlib import Path
from typing import Any

import numpy as np
import torch

from toast_controller.dynamics.neural import NeuralDynamics, NeuralModelSpec
from toast_controller.model_expectation import ModelExpectation, ModelFileError, check_expectation  # noqa: F401

FORMAT = "toast-neural-dynamics"
VERSION = 1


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
