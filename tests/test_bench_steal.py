"""`toast bench`'s host steal figure: the share of the machine's CPU time the hypervisor gave to
other guests during a run, read from /proc/stat's "cpu" line (its eighth field), so a report can
say why the same code ran slower in one run than in another."""
from __future__ import annotations

from pathlib import Path

from scenarios.cli.bench import cpu_ticks, steal_fraction


def test_steal_fraction_is_the_steal_share_of_all_cpu_time_between_two_readings(tmp_path: Path) -> None:
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 20 300 4 0 1 10 0 0\ncpu0 50 0 10 150 2 0 0 5 0 0\n")
    before = cpu_ticks(stat)
    assert before == [100, 0, 20, 300, 4, 0, 1, 10, 0, 0]
    stat.write_text("cpu  160 0 30 330 4 0 1 35 0 0\n")
    after = cpu_ticks(stat)
    # deltas: user 60, system 10, idle 30, steal 25 -> 25 / 125 of the machine's time
    assert steal_fraction(before, after) == 25 / 125


def test_no_figure_without_proc_stat_or_without_time_passing(tmp_path: Path) -> None:
    assert cpu_ticks(tmp_path / "missing") is None
    (tmp_path / "odd").write_text("intr 1 2 3\n")
    assert cpu_ticks(tmp_path / "odd") is None
    assert steal_fraction(None, [1] * 8) is None
    assert steal_fraction([1] * 8, [1] * 8) is None  # no time between the readings
    assert steal_fraction([1] * 4, [2] * 4) is None  # a kernel without the steal field


def test_this_machine_reports_a_fraction_between_0_and_1() -> None:
    import sys
    import time

    import pytest

    if not sys.platform.startswith("linux"):
        pytest.skip("/proc/stat is Linux's")
    before = cpu_ticks()
    assert before is not None and len(before) >= 8
    deadline = time.monotonic() + 5.0
    after = before
    while sum(after[:8]) - sum(before[:8]) < 20 and time.monotonic() < deadline:  # at least 20 ticks pass
        sum(i * i for i in range(100_000))
        after = cpu_ticks()
    s = steal_fraction(before, after)
    assert s is not None and 0.0 <= s <= 1.0
