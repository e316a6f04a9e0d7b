"""Shared pytest configuration: the SIL scenario plugin (`run` fixture, scenarios/pytest_plugin.py)
and the order and grouping of the tests for parallel workers (pytest-xdist, tools/test.sh).

Why the grouping: tools/test.sh runs the suite on one worker per core with ``--dist loadgroup``.
A module whose fixtures outlive one test (``scope="module"`` / ``"session"``: a built FMU, a
recorded lap, a VM session) keeps all its tests on one worker, so the fixture is built once; the
other tests go one by one to whichever worker is free. The two vcan VM sessions (minutes each, an
emulated guest) come first, so they start at once on their own workers instead of ending the run.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

import toast_controller  # noqa: F401

pytest_plugins = ["scenarios.pytest_plugin"]

# toast_controller is imported here, from this checkout, before any test runs: a pythonfmu3
# controller FMU loaded in-process imports the package from its own resources folder when the
# process has none yet (what a foreign host needs), and a test worker whose first such test came
# before any other import kept that copy, which the FMU deletes when it is unloaded (a later sweep
# in the same worker wrote its record files into the deleted folder and failed)

# the VM sessions, longest first (tests/test_vcan_vm.py runs the kernel-vcan tests in the guest)
FIRST = ("test_vcan_vm.py", "test_vcan_nodes.py")
_LONG_LIVED = re.compile(r"""scope\s*=\s*["'](module|session|package)["']""")
_shares_fixtures: dict[Path, bool] = {}


def _group(path: Path) -> str | None:
    if path.name in FIRST:
        return path.stem
    if path not in _shares_fixtures:
        _shares_fixtures[path] = bool(_LONG_LIVED.search(path.read_text()))
    return path.stem if _shares_fixtures[path] else None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        group = _group(Path(item.path))
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    # a stable sort: the VM sessions first, everything else in collection order
    items.sort(key=lambda item: FIRST.index(item.path.name) if item.path.name in FIRST else len(FIRST))


@pytest.fixture(autouse=True)
def _sys_path_restored():
    """sys.path as it was before the test: pythonfmu3 puts an FMU's resources folder on it when it
    loads the FMU in-process, and processes spawned later (a sweep's Dask workers) inherit the path
    and imported toast_controller from a folder that was deleted with that FMU."""
    saved = list(sys.path)
    yield
    sys.path[:] = saved

