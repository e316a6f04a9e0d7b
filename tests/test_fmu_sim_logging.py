"""FMI 2 log messages in a process with several FMUs (plant_models/fmu_sim.py, the dispatcher).

Protects: fmpy's logger proxy forwards every FMI 2 message in the process to one Python callback;
each FmuRunner's message lands in its own `messages` (not the last runner's), and once a runner
is gone an FMU instantiated by fmpy's defaults still logs through fmpy's printer instead of
calling a freed callback (that crashed a test worker: a container FMU's instantiate after the
FMU tests).
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from plant_models.fmu_sim import FmuRunner

REPO = Path(__file__).resolve().parents[1]
UNKNOWN = 987654  # no such value reference: the FMU logs an error naming it


def test_each_runner_gets_its_own_messages() -> None:
    a = FmuRunner("Pendulum", 2, instance_name="a", logging_on=True)
    b = FmuRunner("Pendulum", 2, instance_name="b", logging_on=True)
    with pytest.raises(Exception):
        a.fmu.setReal([UNKNOWN], [1.0])
    assert [m for _s, _c, m in a.messages] == [f"fmi2SetReal: unknown valueReference {UNKNOWN}"]
    assert b.messages == []
    a.close()
    b.close()


def test_a_freed_runner_leaves_fmpy_default_logging_working() -> None:
    code = f"""
import gc
import fmpy
from fmpy.fmi2 import FMU2Slave
from plant_models.fmu_build import ensure_fmu
from plant_models.fmu_sim import FmuRunner

r = FmuRunner("Pendulum", 2, logging_on=True)
r.close()
del r
gc.collect()
path = str(ensure_fmu("Pendulum", 2))
md = fmpy.read_model_description(path)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path), modelIdentifier=md.coSimulation.modelIdentifier)
fmu.instantiate(loggingOn=True)
try:
    fmu.setReal([{UNKNOWN}], [1.0])
except Exception:
    pass
print("survived")
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"[ERROR] fmi2SetReal: unknown valueReference {UNKNOWN}" in out.stdout and "survived" in out.stdout
