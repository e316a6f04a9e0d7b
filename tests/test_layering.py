"""The import rules of docs/architecture.md: plant_models imports neither other package, the
controller never imports the engine, and a plant description costs no torch import. Each check
imports a whole package in a fresh interpreter and looks at what got loaded."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _loaded_after(code: str) -> set[str]:
    probe = code + "\nimport sys\nprint(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert out.returncode == 0, out.stderr
    return set(out.stdout.split())


def _import_all(package: str) -> str:
    return (f"import importlib, pkgutil, {package}\n"
            f"for m in pkgutil.walk_packages({package}.__path__, '{package}.'):\n"
            "    importlib.import_module(m.name)\n")


def _top(modules: set[str]) -> set[str]:
    return {m.split(".")[0] for m in modules}


def test_plant_models_imports_neither_other_package_nor_torch():
    loaded = _top(_loaded_after(_import_all("plant_models") + "from plant_models import registry\n"
                                "[registry.plant(n) for n in registry.plant_names()]"))
    assert not loaded & {"toast_controller", "scenarios", "torch"}, loaded & {"toast_controller", "scenarios", "torch"}


def test_the_controller_never_imports_the_engine():
    loaded = _top(_loaded_after(_import_all("toast_controller")))
    assert "scenarios" not in loaded and "tools" not in loaded
