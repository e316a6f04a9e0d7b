"""Found while writing the FMI fuzzer: a huge (finite) track segment made the Vehicle's angle
wrapping (vehicle_track.c wrap_pi) loop forever in exitInitializationMode. It must be refused
as a track that is not closed, promptly, in both FMI versions. A subprocess with a timeout, so a
hang fails the test."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from plant_models import fmu_build

ROOT = Path(__file__).resolve().parents[1]
CHILD = textwrap.dedent(r"""
    import sys
    from fmpy.fmi1 import FMICallException
    from plant_models.fmu_sim import FmuRunner
    version, length = int(sys.argv[1]), float(sys.argv[2])
    with FmuRunner("Vehicle", version) as fmu:
        if version == 3:
            fmu.fmu.setFloat64([fmu.vr["track_length"]], [length] + [0.0] * 31)
            fmu.fmu.setFloat64([fmu.vr["track_curvature"]], [1.0] + [0.0] * 31)
            fmu.fmu.setInt32([fmu.vr["track_segment_count"]], [1])
        else:
            fmu.set({"track_length[1]": length, "track_curvature[1]": 1.0})
            fmu.fmu.setInteger([fmu.vr["track_segment_count"]], [1])
        try:
            fmu.initialize()
            print("accepted")
        except FMICallException:
            print("refused:", fmu.errors()[-1])
""")


@pytest.mark.parametrize("version", [3, 2])
@pytest.mark.parametrize("length", [1e300, 1.7e308])
def test_huge_track_segment_refused_not_hung(version: int, length: float) -> None:
    fmu_build.ensure_fmu("Vehicle", version)
    try:
        proc = subprocess.run([sys.executable, "-c", CHILD, str(version), repr(length)], cwd=ROOT,
                              capture_output=True, text=True, timeout=30, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    except subprocess.TimeoutExpired:
        pytest.fail(f"FMI {version}: exitInitializationMode hung on a {length:g} m track segment")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("refused:") and "track is not closed" in proc.stdout, proc.stdout
