"""Factories named by reference: a plant's description (plant_models/<plant>.py) names its running
cost, model spec, training task and start action as ``"package.module:attribute"`` so that the plant
package needs no torch; the controller FMU carries the same strings in its JSON."""
from __future__ import annotations

import importlib
from typing import Any, Callable


def resolve(ref: str | Callable[..., Any]) -> Callable[..., Any]:
    """A factory given as a callable or as ``"package.module:attribute"``."""
    if callable(ref):
        return ref
    module, sep, attr = str(ref).partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"factory reference {ref!r} must be 'package.module:attribute'")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"factory reference {ref!r}: {exc}") from None
    if not callable(obj):
        raise ValueError(f"factory reference {ref!r} is not callable")
    return obj
