"""Two runs of one sweep side by side: the same cases (paired by their parameters, not by case_id,
which differs between the two runs' specs) and how their verdicts and figures differ.

Why: the paper's protocol is committed twice, on the torch reference unit and on the C controller
(docs/protocol/README.md). The two run the same algorithm but round differently (float32 kernels,
the noise generator), so a chaotic swing-up can end otherwise; this says how often and by how much,
per sweep and controller, so the report can state both implementations' figures where they differ.

    python3 -m tools.compare_sweeps docs/protocol/pendulum_swingup docs/protocol/native/pendulum_swingup \
        --names python,native --out docs/protocol/native/comparison.md   # several pairs: repeat A B
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from scenarios.errors import UsageError
from scenarios.sweep.report import load_table

# the figures compared: the report's two headline metrics and the verdict
METRICS = (("state_cost_mean", "state cost"), ("derivative_action_mean", "derivative action"))


def _key(row: dict[str, str], columns: list[str]) -> tuple[str, ...]:
    return tuple(row.get(c, "") for c in columns)


def _label_columns(columns: list[str]) -> list[str]:
    """A case's parameters: the columns a sweep writes before ``status`` (scenario, controller, seed,
    model, start state, wind...), less the row index and case_id. The baselines' gains are part of
    the controller's name only, so a changed [controller_set] pairs with its old self."""
    head = columns[: columns.index("status")] if "status" in columns else columns
    return [c for c in head if c not in ("index", "case_id")]


def compare(a_dir: Path, b_dir: Path) -> list[dict[str, object]]:
    a, b = load_table(a_dir), load_table(b_dir)
    cols = [c for c in _label_columns(a.columns) if c in b.columns]
    rows_b = {_key(r, cols): r for r in b.rows if r.get("status") == "ok"}
    out = []
    for controller in dict.fromkeys(r["controller"] for r in a.rows):
        pairs = [(r, rows_b[_key(r, cols)]) for r in a.rows
                 if r["controller"] == controller and r.get("status") == "ok" and _key(r, cols) in rows_b]
        if not pairs:
            continue
        sa = np.array([r["success"].lower() == "true" for r, _ in pairs])
        sb = np.array([r["success"].lower() == "true" for _, r in pairs])
        entry: dict[str, object] = {"sweep": a_dir.name, "controller": controller, "pairs": len(pairs),
                                    "success_a": float(sa.mean()), "success_b": float(sb.mean()),
                                    "verdict_changes": int((sa != sb).sum())}
        for metric, _ in METRICS:
            va = np.array([float(r[metric]) for r, _ in pairs])
            vb = np.array([float(r[metric]) for _, r in pairs])
            rel = np.abs(vb - va) / np.maximum(np.abs(va), 1e-300)
            entry[metric] = {"mean_a": float(va.mean()), "mean_b": float(vb.mean()),
                             "ratio_of_means": float(vb.mean() / va.mean()) if va.mean() else math.nan,
                             "median_rel_diff": float(np.median(rel)), "share_within_1pct": float((rel < 0.01).mean())}
        out.append(entry)
    return out


def markdown(results: list[dict[str, object]], names: tuple[str, str]) -> str:
    a, b = names
    lines = [f"| sweep | controller | pairs | success {a} | success {b} | verdicts changed | "
             + " | ".join(f"{label} {a} / {b} (ratio; median rel. diff; within 1 %)" for _, label in METRICS) + " |",
             "|---" * (6 + len(METRICS)) + "|"]
    for e in results:
        cells = [str(e["sweep"]), str(e["controller"]), str(e["pairs"]), f"{e['success_a']:.1%}",
                 f"{e['success_b']:.1%}", str(e["verdict_changes"])]
        for metric, _ in METRICS:
            m = e[metric]
            cells.append(f"{m['mean_a']:.4g} / {m['mean_b']:.4g} ({m['ratio_of_means']:.3f}; "  # type: ignore[index]
                         f"{m['median_rel_diff']:.2%}; {m['share_within_1pct']:.0%})")  # type: ignore[index]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m tools.compare_sweeps", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dirs", nargs="+", type=Path, metavar="DIR", help="sweep folders, in pairs: A B [A B ...]")
    p.add_argument("--names", default="a,b", help="the two runs' names for the table (default: a,b)")
    p.add_argument("--out", type=Path, help="write the Markdown table here (else stdout)")
    args = p.parse_args(argv)
    try:
        if len(args.dirs) % 2:
            raise UsageError("sweep folders come in pairs: A B [A B ...]")
        names = tuple(args.names.split(","))
        if len(names) != 2:
            raise UsageError(f"--names {args.names!r}: two names, comma-separated")
        results = [e for i in range(0, len(args.dirs), 2) for e in compare(args.dirs[i], args.dirs[i + 1])]
    except UsageError as exc:
        print(f"compare_sweeps: error: {exc}", file=sys.stderr)
        return 2
    text = markdown(results, names)  # type: ignore[arg-type]
    if args.out:
        args.out.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
