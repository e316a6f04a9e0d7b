"""Write a model file (and a track's cost map) as the native controller's record file.

The C controller (``fmu_src/toast_controller/``) reads no torch archive: this module turns a model
file into a small binary record file it can check field by field. Layout (all little-endian):

``b"TOASTNW1"``, ``u32`` record count, then per record ``u16`` name length, the ASCII name,
``u8`` type (1 int32, 2 float32, 3 float64, 4 bytes), ``u32`` element count, the elements. The
file ends after the last record.

Weights records: ``format_version`` [1]; ``dims`` [n, m, history, features, predicted, hidden
layers]; ``hidden`` (widths); ``feature_op`` (0 id, 1 sin, 2 cos) and ``feature_var`` (index into
states + actions) per feature; ``predicted``, ``integrated`` (flat position, rate pairs),
``planar`` (6 or 0 indices), ``angle_states`` (state indices); ``dt`` (float64); the float32
normalisation ``input_mean``, ``input_std``, ``output_mean``, ``output_std``; ``layer<i>.weight``
([out][in], torch's layout) and ``layer<i>.bias`` for the hidden layers and the output layer; and
for reading by eye ``state_names``, ``action_names``, ``features`` (comma-separated bytes).

Cost map records: ``shape`` [rows, cols], ``cost`` (float32, row-major), ``x_min``, ``y_min``,
``pixels_per_meter`` (float64).

Only writing a model's records needs torch (to read the model file). :func:`cached_weights` keeps
one record file per model file content, so a process that finds it (a CAN node in the emulated
VM, a sweep worker, a second run) builds the native controller without importing torch.
"""
from __future__ import annotations

import hashlib
import os
import re
import struct
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MAGIC = b"TOASTNW1"
FORMAT_VERSION = 1
_TYPES = {"int32": (1, "<i4"), "float32": (2, "<f4"), "float64": (3, "<f8"), "bytes": (4, "u1")}
_FEATURE_RE = re.compile(r"^(?:(sin|cos)\((\w+)\)|(\w+))$")
_OPS = {None: 0, "sin": 1, "cos": 2}


def encode_records(records: list[tuple[str, str, Any]]) -> bytes:
    """The record file of ``(name, type, values)`` triples (type: int32 | float32 | float64 | bytes)."""
    out = [MAGIC, struct.pack("<I", len(records))]
    for name, kind, values in records:
        code, dtype = _TYPES[kind]
        raw = name.encode("ascii")
        if not 0 < len(raw) < 64:
            raise ValueError(f"record name {name!r} must have 1-63 ASCII characters")
        arr = (np.frombuffer(values, dtype="u1") if kind == "bytes"
               else np.ascontiguousarray(np.asarray(values).reshape(-1), dtype=dtype))
        if kind in ("float32", "float64") and not np.all(np.isfinite(arr)):
            raise ValueError(f"record {name!r} has non-finite values")
        out += [struct.pack("<H", len(raw)), raw, struct.pack("<BI", code, arr.size), arr.tobytes()]
    return b"".join(out)


def decode_records(data: bytes, where: str = "record file") -> dict[str, Any]:
    """The records of :func:`encode_records`'s output by name (numbers as arrays, bytes as bytes);
    ValueError naming ``where`` when the data is not such a file."""
    if data[:len(MAGIC)] != MAGIC or len(data) < len(MAGIC) + 4:
        raise ValueError(f"{where}: not a native record file (magic {data[:len(MAGIC)]!r})")
    (count,), pos = struct.unpack_from("<I", data, len(MAGIC)), len(MAGIC) + 4
    by_code = {code: (kind, dtype) for kind, (code, dtype) in _TYPES.items()}
    out: dict[str, Any] = {}
    try:
        for _ in range(count):
            (length,) = struct.unpack_from("<H", data, pos)
            name = data[pos + 2:pos + 2 + length].decode("ascii")
            code, size = struct.unpack_from("<BI", data, pos + 2 + length)
            kind, dtype = by_code[code]
            start = pos + 2 + length + 5
            nbytes = size * np.dtype(dtype).itemsize
            if start + nbytes > len(data):
                raise ValueError(f"record {name!r} runs past the end")
            raw = data[start:start + nbytes]
            out[name] = raw if kind == "bytes" else np.frombuffer(raw, dtype=dtype).copy()
            pos = start + nbytes
    except (struct.error, KeyError, UnicodeDecodeError) as exc:
        raise ValueError(f"{where}: damaged record file ({type(exc).__name__}: {exc})") from None
    if pos != len(data):
        raise ValueError(f"{where}: {len(data) - pos} bytes after the last record")
    return out


def model_records(model: Any) -> list[tuple[str, str, Any]]:
    """Records of a :class:`~toast_controller.dynamics.neural.NeuralDynamics` (its spec and weights)."""
    spec = model.spec
    names = list(spec.state_names) + list(spec.action_names)
    idx = {s: i for i, s in enumerate(spec.state_names)}
    ops, var = [], []
    for f in spec.features:
        m = _FEATURE_RE.match(f)
        if m is None:
            raise ValueError(f"feature {f!r} is not name, sin(name) or cos(name)")
        ops.append(_OPS[m.group(1)])
        var.append(names.index(m.group(2) or m.group(3)))
    sd = {k: v.detach().to("cpu").float().numpy() for k, v in model.state_dict().items()}
    linear = sorted({int(k.split(".")[1]) for k in sd if k.startswith("net.") and k.endswith(".weight")})
    if len(linear) != len(spec.hidden) + 1:
        raise ValueError(f"model has {len(linear)} linear layers, its spec {len(spec.hidden)} hidden + 1")
    recs: list[tuple[str, str, Any]] = [
        ("format_version", "int32", [FORMAT_VERSION]),
        ("dims", "int32", [spec.state_dim, spec.action_dim, spec.history, len(spec.features),
                           len(spec.predicted), len(spec.hidden)]),
        ("hidden", "int32", list(spec.hidden)),
        ("feature_op", "int32", ops), ("feature_var", "int32", var),
        ("predicted", "int32", [idx[s] for s in spec.predicted]),
        ("integrated", "int32", [idx[s] for pair in spec.integrated for s in pair]),
        ("planar", "int32", [idx[s] for s in spec.planar]),
        ("angle_states", "int32", [idx[s] for s in spec.angle_states]),
        ("dt", "float64", [float(spec.dt)]),
    ]
    for name in ("input_mean", "input_std", "output_mean", "output_std"):
        recs.append((name, "float32", sd[name]))
    for i, layer in enumerate(linear):
        recs.append((f"layer{i}.weight", "float32", sd[f"net.{layer}.weight"]))
        recs.append((f"layer{i}.bias", "float32", sd[f"net.{layer}.bias"]))
    for name, items in (("state_names", spec.state_names), ("action_names", spec.action_names),
                        ("features", spec.features)):
        recs.append((name, "bytes", ",".join(items).encode("ascii")))
    return recs


def write_weights(model_file: str | Path, out: str | Path) -> Path:
    """Load a model file (checked as :func:`toast_controller.model_file.load_model` does) and write
    its record file to ``out``."""
    from toast_controller.model_file import load_model

    model = load_model(model_file)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(encode_records(model_records(model)))
    return out


def write_cost_map(track: Any, out: str | Path) -> Path:
    """A cost map (``cost``, ``x_min``, ``y_min``, ``pixels_per_meter``) as a record file."""
    cost = np.asarray(track.cost, dtype=np.float32)
    if cost.ndim != 2:
        raise ValueError(f"cost map must be 2-D, got shape {cost.shape}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(encode_records([
        ("shape", "int32", list(cost.shape)), ("cost", "float32", cost),
        ("x_min", "float64", [float(track.x_min)]), ("y_min", "float64", [float(track.y_min)]),
        ("pixels_per_meter", "float64", [float(track.pixels_per_meter)])]))
    return out


def cached_weights(model_file: str | Path, cache_dir: str | Path, announce: bool = True) -> Path:
    """The record file of ``model_file`` in ``cache_dir``, written (with torch) only when no file
    for the same content and format is there. The name carries the content's SHA-256, so an edited
    or retrained model never meets a stale record file; the write goes through a temporary name, so
    concurrent processes (sweep workers) never read half a file."""
    model_file = Path(model_file)
    try:
        digest = hashlib.sha256(model_file.read_bytes()).hexdigest()
    except OSError as exc:
        from toast_controller.model_expectation import ModelFileError

        raise ModelFileError(f"{model_file}: model file not readable ({exc.strerror or exc})") from None
    out = Path(cache_dir) / f"{model_file.stem}-{digest[:20]}-v{FORMAT_VERSION}.bin"
    if out.is_file():
        return out
    if announce:  # a first use: the C path's one torch import, said once (`toast fmus prepare-native` avoids it)
        print(f"toast: writing the C controller's record file of {model_file.name} into {Path(cache_dir)} "
              "(first use of this model; loads torch once)", file=sys.stderr, flush=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    write_weights(model_file, tmp)
    os.replace(tmp, out)
    return out


@dataclass(frozen=True)
class WeightsSpec:
    """What a weights record file says about its model, named as the model file's spec names it:
    enough for :func:`toast_controller.model_expectation.check_expectation` without torch."""

    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    dt: float
    history: int
    widths: tuple[int, ...] = ()  # features, the hidden layers, predicted: one call's activations per sample


def weights_spec(path: str | Path) -> WeightsSpec:
    rec = decode_records(Path(path).read_bytes(), str(path))
    try:
        names = [tuple(rec[k].decode("ascii").split(",")) for k in ("state_names", "action_names")]
        dims = [int(d) for d in rec["dims"]]
        widths = (dims[3], *(int(w) for w in rec["hidden"]), dims[4])
        return WeightsSpec(*names, dt=float(rec["dt"][0]), history=dims[2], widths=widths)
    except (KeyError, IndexError) as exc:
        raise ValueError(f"{path}: weights record file without {exc}") from None
