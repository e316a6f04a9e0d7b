"""The tools/ scripts the tests exercise, loaded by file path (tools/ is not a package); not a test
module itself."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def gen_vehicle_data() -> ModuleType:
    """tools/gen_vehicle_data.py, loaded once per process."""
    name = "gen_vehicle_data"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, TOOLS / "gen_vehicle_data.py")
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod  # dataclasses look their module up there
        spec.loader.exec_module(mod)
    return sys.modules[name]
