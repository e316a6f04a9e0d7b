"""tools/compare_sweeps.py pairs two runs of a sweep by the cases' parameters.

Protects: the committed pendulum swing-up subset (160 cases) re-appears inside the full run of the
same spec with other case_ids; the pairing finds all 160, the same (deterministic) None and TOAST
runs compare equal, and an odd number of folders is one line, exit 2.
"""
from __future__ import annotations

from pathlib import Path

from tools.compare_sweeps import compare, main

PROTOCOL = Path(__file__).resolve().parents[1] / "docs" / "protocol"


def test_the_subset_pairs_with_its_cases_in_the_full_run() -> None:
    results = {e["controller"]: e for e in compare(PROTOCOL / "pendulum_swingup_subset", PROTOCOL / "pendulum_swingup")}
    assert sorted(results) == ["high_gain", "low_gain", "none", "toast"]
    assert sum(e["pairs"] for e in results.values()) == 160
    for kind in ("none", "toast"):  # the same code and gains in both runs: the same figures
        e = results[kind]
        assert e["verdict_changes"] == 0 and e["state_cost_mean"]["median_rel_diff"] < 1e-9, e


def test_an_odd_number_of_folders_is_refused(capsys) -> None:
    assert main([str(PROTOCOL / "pendulum_swingup")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
