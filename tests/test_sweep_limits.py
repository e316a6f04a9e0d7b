"""Sweep files under the limits (issue 25): the case count is counted before anything is listed (a
grid of 4 keys x 1000 values reached 2.8 GB in 6 s), integers of any size are one line, a value
listed twice (two cases with one case_id, one run folder) is refused, and a damaged results.jsonl
stops a resumed sweep with one line instead of a UnicodeDecodeError. Through the real command
line (``scenarios.cli.main``, as tests/test_sweep.py does)."""
from __future__ import annotations

import textwrap
import time
import tracemalloc
from pathlib import Path

import pytest

from scenarios.cli import main
from scenarios.errors import UsageError
from scenarios.sweep import spec as sweep_spec

SCENARIO = textwrap.dedent("""
    name = "pd_sweep"
    task = "swing_up"
    duration = 0.2
    [plant]
    model = "pendulum"
    [initial]
    theta = 0.2
    [controller]
    kind = "pd"
    kp = [20.0, 4.0]
    [pass]
    final_window = 0.1
    """)


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "pd_sweep.toml").write_text(SCENARIO)
    return tmp_path


def sweep_refused(capsys, spec: Path, out: Path) -> str:
    """`toast sweep SPEC --out OUT`: exit 2, one line on stderr naming the file."""
    capsys.readouterr()
    rc = main(["sweep", str(spec), "--out", str(out), "--quiet"])
    stdout, err = capsys.readouterr()
    assert rc == 2, (rc, stdout, err[-2000:])
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err and lines[0].startswith("toast sweep: error: "), err[-3000:]
    return lines[0]


def test_a_huge_grid_is_counted_not_listed(folder, capsys):
    """4 grid keys x 1000 values: 10^12 points, refused by the case limit in well under a second and
    a few MB (before: list(itertools.product(...)) grew to 2.8 GB in 6 s)."""
    values = ", ".join(str(0.001 * i) for i in range(1000))
    keys = "\n".join(f'"wind.{k}" = [{values}]' for k in ("mean", "amplitude", "frequency", "phase"))
    spec = folder / "huge.toml"
    spec.write_text(f'scenarios = ["pd_sweep.toml"]\n[grid]\n{keys}\n')
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(UsageError, match=r"grid: the sweep has 1000000000000 cases, more than 1000000"):
        sweep_spec.load(spec)
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert elapsed < 5 and peak < 50 << 20, (elapsed, peak)
    assert "1000000000000 cases" in sweep_refused(capsys, spec, folder / "o")


@pytest.mark.parametrize("text, key", [
    ('scenarios = ["pd_sweep.toml", "pd_sweep.toml"]', "scenarios"),
    ('scenarios = ["pd_sweep.toml"]\ncontrollers = ["pd", "constant", "pd"]', "controllers"),
    ('scenarios = ["pd_sweep.toml"]\n[grid]\n"supervision.timeout_cycles" = [10, 5, 10]', "grid.supervision.timeout_cycles"),
    ('scenarios = ["pd_sweep.toml"]\n[[variants]]\nlabel = "a"\nset = {"wind.profile" = "none"}\n'
     '[[variants]]\nlabel = "b"\nset = {"wind.profile" = "none"}', "variants"),
    ('scenarios = ["pd_sweep.toml"]\n[start]\ncount = 3\ntheta = [0.2, 0.2]', "start"),
])
def test_cases_that_would_share_a_case_id_are_refused(folder, capsys, text, key):
    """Before: accepted, two cases with the same case_id sharing a run folder and a results row."""
    spec = folder / "dup.toml"
    spec.write_text(text + "\n")
    with pytest.raises(UsageError) as exc:
        sweep_spec.load(spec)
    assert str(exc.value).startswith(f"{spec}: {key}: "), str(exc.value)
    assert "twice" in str(exc.value) or "the same" in str(exc.value)
    sweep_refused(capsys, spec, folder / "o")
    assert not (folder / "o").exists()


@pytest.mark.parametrize("text, named", [
    ("seeds = [" + "9" * 5000 + "]", "line 2: an integer of more than 4300 digits"),
    ("seeds = [0x" + "f" * 5000 + "]", "seeds[0]: an integer of 6021 digits is out of range"),
    ("seeds = {start = 0x" + "f" * 5000 + ", count = 2}", "seeds.start: an integer of 6021 digits"),
    ("[grid]\n\"supervision.timeout_cycles\" = [1, 0x" + "f" * 5000 + "]",
     "grid.supervision.timeout_cycles[1]: an integer of 6021"),
    ("duration = 1e308", "duration: must be a number of seconds > 0 and <= 3600"),
    ("seeds = [1e308]", "seeds: must be integers 0..2**63-1"),
])
def test_numbers_of_every_magnitude_in_a_sweep_file_are_one_line(folder, capsys, text, named):
    spec = folder / "big.toml"
    spec.write_text('scenarios = ["pd_sweep.toml"]\n' + text + "\n")
    line = sweep_refused(capsys, spec, folder / "o")
    assert f"{spec}: {named}" in line, line


def test_a_non_utf8_byte_in_results_jsonl_stops_the_resume_in_one_line(folder, capsys):
    spec = folder / "s.toml"
    spec.write_text('scenarios = ["pd_sweep.toml"]\n')
    out = folder / "o"
    out.mkdir()
    (out / "results.jsonl").write_bytes(b'{"case_id": "0123456789abcdef", "status": "ok"}\n{"case_id": "\xff\xfe"}\n')
    line = sweep_refused(capsys, spec, out)
    assert f"{out / 'results.jsonl'}: line 2: not UTF-8 (byte b'\\xff')" in line, line
    assert (out / "results.jsonl").read_bytes().count(b"\n") == 2  # left as it was
