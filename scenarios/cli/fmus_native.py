"""`toast fmus prepare-native`: the C controller's library and the record files of the shipped models,
built ahead of the first run.

Why: the C controller is the default path and never imports torch, but it reads a model as a record
file that is written from the ``.pt`` file with torch, once per model content (the cache under
``build/native/weights``). `tools/install.sh` calls this so that a fresh machine's first `toast run`
neither waits for torch nor prints the first-use message. Called by scenarios/cli/fmus.py.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from scenarios.errors import UsageError

LIBRARY_MODELS = Path(__file__).resolve().parents[1] / "library" / "models"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("models", nargs="*", type=Path, metavar="MODEL",
                        help="model files to cache (default: every .pt under scenarios/library/models/)")


def main(args: argparse.Namespace) -> int:
    from toast_controller.export.native_weights import cached_weights
    from toast_controller.model_expectation import ModelFileError
    from toast_controller.native import WEIGHTS_CACHE, NativeError, ensure_library

    models = args.models or sorted(LIBRARY_MODELS.rglob("*.pt"))
    for m in models:
        if not m.is_file():
            raise UsageError(f"{m}: model file not found")
    try:
        print(f"library {ensure_library()}")
    except NativeError as exc:
        print(f"toast fmus prepare-native: error: {exc}", file=sys.stderr)
        return 1
    WEIGHTS_CACHE.mkdir(parents=True, exist_ok=True)
    for i, m in enumerate(models, 1):
        try:
            out = cached_weights(m, WEIGHTS_CACHE, announce=False)
        except (ModelFileError, ValueError) as exc:
            raise UsageError(f"{m}: {exc}") from None
        print(f"[{i}/{len(models)}] {m.name} -> {out.name}", flush=True)
    return 0
