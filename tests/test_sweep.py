"""`toast sweep` (issue 12, deliverable 1): cases as tasks on a Dask cluster, one results table.

Protects: one row per case with the case's parameters and the summary fields; the table is the same
for the same spec whatever the number of workers (runs do not depend on what ran before in a
worker); a resumed sweep runs nothing it has; a refused case is a row with its error, not the end of
the sweep; --limit; a separately started scheduler and worker (as a real cluster) run the same
cases to the same table; bad sweep files are one line naming the key.
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from scenarios.errors import UsageError
from scenarios.sweep import spec as sweep_spec
from scenarios.sweep.cluster import run_sweep

REPO = Path(__file__).resolve().parents[1]

SCENARIO = textwrap.dedent("""
    name = "pd_sweep"
    task = "swing_up"
    duration = 0.5
    [plant]
    model = "pendulum"
    [initial]
    theta = 0.2
    [controller]
    kind = "pd"
    kp = [20.0, 4.0]
    [wind]
    profile = "random"
    std = 1.0
    [pass]
    final_window = 0.2
    """)

SPEC = textwrap.dedent("""
    name = "t"
    scenarios = ["pd_sweep.toml"]
    seeds = [1, 2]
    [grid]
    "supervision.timeout_cycles" = [10, 0]   # 0 is refused at load: a failing case
    [start]
    count = 1
    theta = [0.1, 0.3]
    """)


@pytest.fixture
def spec_file(tmp_path) -> Path:
    (tmp_path / "pd_sweep.toml").write_text(SCENARIO)
    p = tmp_path / "t.toml"
    p.write_text(SPEC)
    return p


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_sweep_on_a_local_cluster_gives_one_row_per_case_and_resumes(spec_file, tmp_path):
    spec = sweep_spec.load(spec_file)
    assert len(spec.cases) == 4 and len({c.case_id for c in spec.cases}) == 4
    out = tmp_path / "out"
    report = run_sweep(spec, out, workers=2, progress=False)
    assert (report.cases, report.ran, report.skipped) == (4, 4, 0)
    assert report.statuses == {"ok": 2, "refused": 2}
    rows = _rows(report.table)
    assert [r["index"] for r in rows] == ["0", "1", "2", "3"]
    for r, case in zip(rows, spec.cases):
        assert r["case_id"] == case.case_id and r["seed"] == str(case.seed)
        assert r["supervision.timeout_cycles"] == str(case.labels["supervision.timeout_cycles"])
        assert float(r["initial.theta"]) == case.overrides["initial"]["theta"]
        if r["supervision.timeout_cycles"] == "0":
            assert r["status"] == "refused" and "supervision.timeout_cycles: must be 1..15" in r["error"]
            assert r["steps"] == ""
        else:
            assert r["status"] == "ok" and r["error"] == "" and r["steps"] == "50"
            assert r["success"] in ("true", "false") and float(r["state_cost_mean"]) >= 0
            assert "real_time_factor" not in r  # wall clock: timings.csv
    assert [t["case_id"] for t in _rows(out / "timings.csv")] == [c.case_id for c in spec.cases]
    before = report.table.read_bytes()
    again = run_sweep(spec, out, workers=2, progress=False)
    assert (again.ran, again.skipped) == (0, 4) and again.table.read_bytes() == before
    # the same table from one worker running the cases one after another
    single = run_sweep(spec, tmp_path / "single", workers=1, progress=False)
    assert single.table.read_bytes() == before


def test_limit_runs_the_first_cases_and_a_later_sweep_adds_the_rest(spec_file, tmp_path):
    spec = sweep_spec.load(spec_file)
    out = tmp_path / "out"
    first = run_sweep(spec, out, workers=1, limit=1, progress=False)
    assert (first.cases, first.ran) == (1, 1) and len(_rows(first.table)) == 1
    rest = run_sweep(spec, out, workers=1, progress=False)
    assert (rest.ran, rest.skipped) == (3, 1) and len(_rows(rest.table)) == 4


def test_keep_runs_keeps_each_case_folder(spec_file, tmp_path):
    spec = sweep_spec.load(spec_file)
    report = run_sweep(spec, tmp_path / "out", workers=1, limit=1, keep_runs=True, progress=False)
    case = spec.cases[0]
    folder = tmp_path / "out" / "runs" / case.case_id
    assert report.statuses == {"ok": 1}
    assert json.loads((folder / "summary.json").read_text())["seed"] == case.seed
    assert (folder / "run.mcap").stat().st_size > 0 and (folder / "plot.png").is_file()


def test_a_separately_started_scheduler_and_worker_run_the_sweep(spec_file, tmp_path):
    """As on a real cluster: `dask scheduler` and `dask worker` processes, the sweep connects by
    address (`toast sweep --scheduler tcp://...`); the table equals the LocalCluster's."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    sched_file = tmp_path / "scheduler.json"
    bin_dir = Path(sys.executable).parent
    dask = [str(bin_dir / "dask")] if (bin_dir / "dask").exists() else [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen([*dask, "scheduler", "--scheduler-file", str(sched_file), "--port", "0",
                               "--no-dashboard"], env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    try:
        for _ in range(600):
            if sched_file.is_file() and sched_file.stat().st_size > 0:
                break
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen([*dask, "worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                                       "--nworkers", "1", "--no-dashboard"], env=env, cwd=tmp_path,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        out = tmp_path / "remote"
        proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "sweep", str(spec_file), "--out", str(out),
                               "--scheduler", address, "--quiet"], env=env, cwd=tmp_path, capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 1, proc.stdout + proc.stderr  # two cases are refused by design
        assert "4 cases, 4 run now" in proc.stdout and "ok 2, refused 2" in proc.stdout, proc.stdout
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            p.wait(timeout=60)
    local = run_sweep(sweep_spec.load(spec_file), tmp_path / "local", workers=1, progress=False)
    assert (out / "results.csv").read_bytes() == local.table.read_bytes()


@pytest.mark.parametrize("edit, key", [
    (("seeds = [1, 2]", "seeds = [1, 1]"), "seeds"),
    (("seeds = [1, 2]", "seeds = {start = 0}"), "seeds.count"),
    (("seeds = [1, 2]", "seeds = [1, 2]\ncontrollers = [\"fast\"]"), "controllers"),
    (("seeds = [1, 2]", "seeds = [1, 2]\nbogus = 1"), "bogus"),
    (('scenarios = ["pd_sweep.toml"]', 'scenarios = ["nope.toml"]'), "scenarios"),
    (("theta = [0.1, 0.3]", "theta = [0.3, 0.1]"), "start.theta"),
    (("count = 1", "count = 0"), "start.count"),
    (('"supervision.timeout_cycles" = [10, 0]', '"supervision.timeout_cycles" = []'), "grid.supervision.timeout_cycles"),
])
def test_bad_sweep_files_are_one_line_naming_the_key(spec_file, capsys, edit, key):
    spec_file.write_text(SPEC.replace(*edit))
    with pytest.raises(UsageError) as exc:
        sweep_spec.load(spec_file)
    assert str(exc.value).startswith(f"{spec_file}: {key}: "), str(exc.value)
    from scenarios.cli import main

    capsys.readouterr()
    assert main(["sweep", str(spec_file), "--out", str(spec_file.parent / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("toast sweep: error: ") and len(err.strip().splitlines()) == 1, err


def test_start_states_are_the_same_for_every_controller_and_seed(tmp_path):
    (tmp_path / "pd_sweep.toml").write_text(SCENARIO)
    p = tmp_path / "s.toml"
    p.write_text('scenarios = ["pd_sweep.toml"]\ncontrollers = ["pd", "constant"]\nseeds = [1, 2, 3]\n'
                 '[start]\ncount = 2\nseed = 5\ntheta = [-1.0, 1.0]\n')
    spec = sweep_spec.load(p)
    assert len(spec.cases) == 12
    by_start: dict[int, set] = {}
    for c in spec.cases:
        by_start.setdefault(c.labels["start"], set()).add(c.overrides["initial"]["theta"])
    assert all(len(v) == 1 for v in by_start.values()) and len({next(iter(v)) for v in by_start.values()}) == 2
    assert sweep_spec.load(p).cases == spec.cases  # the same spec, the same cases


def test_the_shipped_sweeps_parse():
    names = sorted(q.stem for q in sweep_spec.SWEEPS.glob("*.toml"))
    assert "smoke" in names
    for n in names:
        assert sweep_spec.load(n).cases


def test_start_draws_set_any_scenario_key_and_pair_with_seeds(tmp_path):
    """The paper's protocol: each start state with its own run seed (not every seed with every
    state), and seeded draws of other keys (the sinusoidal wind's amplitude and phase)."""
    (tmp_path / "pd_sweep.toml").write_text(SCENARIO)
    p = tmp_path / "s.toml"
    p.write_text('scenarios = ["pd_sweep.toml"]\ncontrollers = ["pd", "constant"]\nseeds = {start = 1, count = 3}\n'
                 'pair_seeds_with_starts = true\n[start]\ncount = 3\ntheta = [-1.0, 1.0]\n'
                 '"wind.phase" = [0.0, 6.0]\n')
    spec = sweep_spec.load(p)
    assert len(spec.cases) == 6
    assert [(c.labels["start"], c.seed) for c in spec.cases] == [(0, 1), (0, 1), (1, 2), (1, 2), (2, 3), (2, 3)]
    for c in spec.cases:
        assert 0.0 <= c.overrides["wind"]["phase"] <= 6.0 and c.labels["wind.phase"] == c.overrides["wind"]["phase"]
    p.write_text(p.read_text().replace("count = 3}", "count = 2}"))
    with pytest.raises(UsageError, match="pair_seeds_with_starts: needs as many seeds"):
        sweep_spec.load(p)


def test_controllers_option_runs_one_controllers_cases_with_their_ids(tmp_path, capsys):
    """The baselines' recipe runs TOAST's cases first (`--controllers toast`): the same cases, index
    and case_id as in the whole spec, so the rows are the rows a whole run would give."""
    from scenarios.cli import main

    (tmp_path / "pd_sweep.toml").write_text(SCENARIO)
    p = tmp_path / "s.toml"
    p.write_text('scenarios = ["pd_sweep.toml"]\ncontrollers = ["pd", "constant"]\nseeds = [1, 2, 3]\n')
    whole = sweep_spec.load(p)
    assert main(["sweep", str(p), "--controllers", "constant", "--limit", "2", "--dry-run"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    want = [c for c in whole.cases if c.controller == "constant"][:2]
    assert [(d["index"], d["case_id"]) for d in lines] == [(c.index, c.case_id) for c in want]
    assert main(["sweep", str(p), "--controllers", "toast", "--dry-run"]) == 2
    assert "--controllers: toast: not a controller of s.toml (it has: constant, pd)" in capsys.readouterr().err


def test_controller_set_overrides_only_that_controllers_cases(tmp_path):
    """The baselines' gains go to the baselines' cases only: TOAST's (here: pd's) cases, and their
    case_ids, are the same with and without them, so the recipe's first run is reused when the
    gains are filled in; a controller the sweep does not run is refused."""
    (tmp_path / "pd_sweep.toml").write_text(SCENARIO)
    base = 'scenarios = ["pd_sweep.toml"]\ncontrollers = ["pd", "constant"]\nseeds = [1, 2]\n'
    p = tmp_path / "s.toml"
    p.write_text(base)
    before = sweep_spec.load(p).cases
    p.write_text(base + '[controller_set.constant]\n"wind.std" = 0.5\n')
    after = sweep_spec.load(p).cases
    for a, b in zip(before, after):
        if a.controller == "pd":
            assert a == b
        else:
            assert b.overrides["wind"] == {"std": 0.5} and a.case_id != b.case_id
    p.write_text(base + '[controller_set.toast]\n"wind.std" = 0.5\n')
    with pytest.raises(UsageError, match=r"controller_set.toast: not a controller of this sweep \(it has: pd, constant\)"):
        sweep_spec.load(p)
