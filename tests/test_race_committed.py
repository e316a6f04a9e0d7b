"""The committed race results regenerate: `toast report race` over the committed summaries of the
evaluation race gives the committed Table II byte for byte (docs/race/README.md says how the runs
were made). Protects the report's determinism and that the committed table is not hand-edited."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

RACE = Path(__file__).resolve().parents[1] / "docs" / "race"
SETS = sorted(p for p in RACE.glob("*") if (p / "runs").is_dir())


@pytest.mark.parametrize("race", SETS, ids=[p.name for p in SETS])
def test_committed_table2_regenerates(race: Path, tmp_path: Path) -> None:
    runs = sorted(str(p) for p in (race / "runs").iterdir() if (p / "summary.json").is_file())
    assert len(runs) >= 2, runs  # the controllers compared (docs/race/README.md)
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "report", "race", *runs, "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "table2.md").read_text() == (race / "report" / "table2.md").read_text()


def test_there_is_a_committed_race() -> None:
    assert SETS, f"no committed race under {RACE}"
