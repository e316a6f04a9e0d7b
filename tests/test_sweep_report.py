"""`toast report sweep` (issue 12, item 4) on a committed table (tests/data/sweep_smoke: the shipped
`smoke` sweep, 16 cases): the report names the sweep, commit and machine, has a row per setting and
controller whose numbers are the table's means, the paired tests pair the same cases, the paper's
goal is stated with numbers, the figures are PNG files that open, and the output is byte-identical
for the same table.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from scenarios.errors import UsageError
from scenarios.sweep import report as sweep_report

DATA = Path(__file__).resolve().parent / "data" / "sweep_smoke"


def test_the_report_of_the_committed_table(tmp_path, capsys):
    from scenarios.cli import main

    assert main(["report", "sweep", str(DATA / "results.csv"), "--out", str(tmp_path / "r")]) == 0
    text = (tmp_path / "r" / "report.md").read_text()
    assert "# Sweep report: smoke" in text and "commit: `" in text and "machine: " in text
    with open(DATA / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    toast_up = [float(r["state_cost_mean"]) for r in rows
                if r["controller"] == "toast" and r["task"] == "swing_up"]
    row = next(line for line in text.splitlines()
               if line.startswith("| pendulum | swing_up |") and "| TOAST |" in line.split(" | runs")[0])
    assert f"| {np.mean(toast_up):.4g} |" in row
    assert "## The paper's claims" in text and ("not met" in text or " met " in text)
    pairs = [line for line in text.splitlines() if "| state_cost_mean | High Gain |" in line]
    assert pairs and pairs[0].split("|")[6].strip() == str(len(toast_up))  # pairs = cases run by both
    for name in ("fig5_swing_up_state_cost.png", "fig5_swing_down_derivative_action.png"):
        with Image.open(tmp_path / "r" / name) as im:
            im.verify()
        assert f"]({name})" in text
    gains = [line for line in text.splitlines() if line.startswith("| pendulum | swing_up | ")
             and line.count("|") == 9]
    assert gains and "low_gain = [[" in text and "high_gain = [[" in text  # TOAST's gain range and the recipe
    first = {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()}
    sweep_report.write_report(sweep_report.load_table(DATA), tmp_path / "again")
    assert {p.name: p.read_bytes() for p in (tmp_path / "again").iterdir()} == first


def test_paired_compares_only_the_same_cases():
    cols = ["scenario", "seed"]
    rows = [{"scenario": "s", "seed": str(k), "controller": c, "status": "ok", "m": str(v)}
            for k, (a, b) in enumerate([(1.0, 2.0), (2.0, 3.0), (5.0, 4.0)]) for c, v in (("toast", a), ("high_gain", b))]
    rows.append({"scenario": "s", "seed": "9", "controller": "toast", "status": "ok", "m": "100"})  # no partner
    pr = sweep_report.paired(rows, cols, "m", "high_gain")
    assert pr.n == 3 and pr.mean_toast == pytest.approx(8 / 3) and pr.mean_other == pytest.approx(3.0)
    assert pr.lower_share == pytest.approx(2 / 3) and 0 < pr.p_value <= 1 and not math.isnan(pr.ratio)


def test_a_file_that_is_not_a_results_table_is_one_line(tmp_path):
    bad = tmp_path / "x.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(UsageError, match="not a toast sweep results table"):
        sweep_report.load_table(bad)
    with pytest.raises(UsageError, match="no such results table"):
        sweep_report.load_table(tmp_path / "missing.csv")


def test_fig6_from_kept_runs_of_none_and_toast(tmp_path):
    """With the run folders (--keep-runs), the report draws the tracking error of None and TOAST
    over the same swing-up case; without them it says what it needs."""
    from scenarios.sweep import spec as sweep_spec
    from scenarios.sweep.cluster import run_sweep

    p = tmp_path / "s.toml"
    p.write_text('scenarios = ["pendulum_swingup_random_wind"]\ncontrollers = ["none", "toast"]\nseeds = [1]\n'
                 'duration = 1.0\n[set]\n"pass.final_window" = 0.5\n')
    report = run_sweep(sweep_spec.load(p), tmp_path / "sw", workers=1, keep_runs=True, progress=False)
    assert report.statuses == {"ok": 2}
    files = sweep_report.write_report(sweep_report.load_table(tmp_path / "sw"), tmp_path / "r")
    fig = tmp_path / "r" / "fig6_tracking_error.png"
    assert fig in files and "Fig. 6 equivalent" in (tmp_path / "r" / "report.md").read_text()
    with Image.open(fig) as im:
        im.verify()
    t, e, mpc = sweep_report._tracking_error(tmp_path / "sw" / "runs" / report_case(tmp_path, "toast") / "run.mcap")
    assert len(t) == 100 and len(mpc) == 10 and np.all(np.isfinite(e))
    text = (DATA.parent / "sweep_smoke").exists() and sweep_report.write_report(
        sweep_report.load_table(DATA), tmp_path / "r2")
    assert text and "needs the run folders" in (tmp_path / "r2" / "report.md").read_text()


def report_case(tmp_path: Path, controller: str) -> str:
    with open(tmp_path / "sw" / "results.csv", newline="") as f:
        return next(r["case_id"] for r in csv.DictReader(f) if r["controller"] == controller)


def test_variants_get_their_own_gain_range_and_recipe(tmp_path):
    """A grid over TOAST's R (the committed first stage of the grid search, docs/protocol/
    grid_pendulum_R) gives TOAST other gains at each R: the gain section and the recipe keep the
    variants apart instead of pooling them, and the spread follows docs/gain_analysis.md (about
    1.5 x at the paper's R, more than 10 x at R = 0.1)."""
    table = Path(__file__).resolve().parents[1] / "docs" / "protocol" / "grid_pendulum_R" / "results.csv"
    sweep_report.write_report(sweep_report.load_table(table), tmp_path)
    text = (tmp_path / "report.md").read_text()
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 8 and cells[0] == "pendulum" and cells[2].startswith("R="):
            rows[(cells[1], cells[2])] = (json.loads(cells[5]), json.loads(cells[6]))
    assert set(rows) == {(t, f"R={r}") for t in ("swing_up", "swing_down") for r in ("0.001", "0.01", "0.1")}
    spread = {k: hi[0] / lo[0] for k, (lo, hi) in rows.items()}
    assert 1.2 < spread[("swing_up", "R=0.001")] < 2.0 and spread[("swing_up", "R=0.1")] > 10.0
    assert text.count("low_gain = [[") == 6


def test_several_tables_give_one_report(tmp_path, capsys):
    """The protocol's files (one per plant and task) are reported together: every table's settings
    and sweep are in the one report, and a table given twice is refused (its cases would pair with
    themselves)."""
    from scenarios.cli import main

    grid = Path(__file__).resolve().parents[1] / "docs" / "protocol" / "grid_pendulum_R"
    assert main(["report", "sweep", str(DATA), str(grid), "--out", str(tmp_path / "r")]) == 0
    text = (tmp_path / "r" / "report.md").read_text()
    assert "# Sweep report: smoke + grid_pendulum_R" in text
    assert "`smoke.toml`" in text and "`grid_pendulum_R.toml`" in text
    assert "| pendulum | swing_up | pendulum_swingup_random_wind | High Gain |" in text  # from the smoke table
    assert "| pendulum | swing_up | R=0.1 | TOAST |" in text  # from the grid's
    assert main(["report", "sweep", str(DATA), str(DATA / "results.csv"), "--out", str(tmp_path / "x")]) == 2
    assert "is also in" in capsys.readouterr().err


def test_the_merged_protocol_report_draws_fig6_per_plant_from_the_kept_runs(tmp_path):
    """docs/protocol keeps the run folders of the first None/TOAST swing-up case of each plant; the
    report over both tables finds them beside their own table and draws one Fig. 6 per plant."""
    protocol = Path(__file__).resolve().parents[1] / "docs" / "protocol"
    tables = [sweep_report.load_table(protocol / d) for d in ("pendulum_swingup", "cartpole_swingup")]
    written = sweep_report.write_report(sweep_report.merge_tables(tables), tmp_path)
    names = {p.name for p in written}
    assert {"fig6_tracking_error_pendulum.png", "fig6_tracking_error_cartpole.png"} <= names
    for name in ("fig6_tracking_error_pendulum.png", "fig6_tracking_error_cartpole.png"):
        with Image.open(tmp_path / name) as im:
            im.verify()
    text = (tmp_path / "report.md").read_text()
    assert text.count("![Fig. 6](fig6_tracking_error_") == 2


def _report_cli(table: Path, out: Path, capsys) -> tuple[int, str]:
    from scenarios.cli import main

    rc = main(["report", "sweep", str(table), "--out", str(out)])
    return rc, capsys.readouterr().err


def test_a_truncated_results_table_is_one_line_naming_the_line(tmp_path, capsys):
    """A results.csv cut short mid-row (a sweep killed while writing it) is refused in one line
    naming the line, exit 2 (it was a TypeError traceback from a row with missing cells)."""
    raw = (DATA / "results.csv").read_text()
    lines = raw.splitlines(keepends=True)
    cut = tmp_path / "results.csv"
    cut.write_text("".join(lines[:5]) + lines[5][: len(lines[5]) // 2])
    rc, err = _report_cli(cut, tmp_path / "r", capsys)
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{cut}: line 6: " in err and "truncated" in err
    assert not (tmp_path / "r" / "report.md").exists()


@pytest.mark.parametrize("column, value, problem", [
    ("state_cost_mean", "fast", "'fast' is not a number"),
    ("steady.derivative_action_rms", "[0.1, oops]", "is not an array of numbers"),
    ("success", "maybe", "'maybe' is not true / false"),
])
def test_text_in_a_numeric_column_is_refused_naming_column_and_line(tmp_path, capsys, column, value, problem):
    """Text where the report reads a number was averaged silently as NaN: now it is named."""
    with open(DATA / "results.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows, columns = list(reader), list(reader.fieldnames or [])
    assert column in columns
    rows[2][column] = value
    bad = tmp_path / "results.csv"
    with open(bad, "w", newline="") as f:
        w = csv.DictWriter(f, columns)
        w.writeheader()
        w.writerows(rows)
    rc, err = _report_cli(bad, tmp_path / "r", capsys)
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{bad}: line 4: column {column}: " in err and problem in err
    rows[2][column] = ""  # an empty cell (a failed case has no figures) is accepted
    with open(bad, "w", newline="") as f:
        w = csv.DictWriter(f, columns)
        w.writeheader()
        w.writerows(rows)
    assert sweep_report.load_table(bad).rows[2][column] == ""
