"""pytest plugin for SIL scenario tests: `run` runs a scenario and hands back its result.

Enable it with ``pytest_plugins = ["scenarios.pytest_plugin"]`` in a conftest.py. Then:

    def test_swingup(run):
        result = run("pendulum_swingup_random_wind", controller="toast")
        assert result.success
        assert result.summary["can"]["timeouts"] == 0
        rec = can_recording(result)          # CAN frames read back from run.mcap

`run(scenario, controller=None, seed=None, duration=None, **overrides)` takes a library name or a
TOML path; keyword overrides replace top-level scenario keys (tables are merged). Each run writes
into its own pytest temporary folder (result.out_dir), which holds run.mcap, can.log,
summary.json and plot.png for inspection.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import pytest

from scenarios.can.checks import CanRecording


def can_recording(result: Any) -> CanRecording:
    return CanRecording.load(Path(result.out_dir) / "run.mcap")


@pytest.fixture
def run(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Any]:
    from scenarios.engine import run_scenario

    def _run(scenario: str | Path, controller: str | None = None, seed: int | None = None,
             duration: float | None = None, out_dir: Path | None = None, **overrides: Any):
        if duration is not None:
            overrides["duration"] = duration
        name = Path(str(scenario)).stem
        out = out_dir or tmp_path_factory.mktemp(f"run-{name}-{controller or 'default'}")
        return run_scenario(scenario, controller=controller, seed=seed, out_dir=out, overrides=overrides or None)

    return _run
