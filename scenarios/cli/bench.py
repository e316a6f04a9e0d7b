"""Run one benchmark from tools/bench/ and print its table.

Benchmarks are the modules of the ``tools.bench`` package (tools/bench/<name>.py), each with
``run(quick: bool) -> dict`` returning {"title": str, "columns": [...], "rows": [[...]], ...figures}.
Figures are measured in this process, so ratios between rows are meaningful; absolute numbers
depend on the machine, which the table header names.
"""
from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import platform
from pathlib import Path

from scenarios.errors import UsageError

def available() -> list[str]:
    try:
        import tools.bench
    except ImportError:  # an installation without the source checkout's tools/
        return []
    return sorted(m.name for m in pkgutil.iter_modules(tools.bench.__path__) if not m.name.startswith("_"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", help=f"benchmark to run: {', '.join(available()) or '(none found)'}")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")


def machine_description() -> str:
    import os

    return f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cpus, Python {platform.python_version()}".replace("  ", " ")


def cpu_ticks(stat: Path = Path("/proc/stat")) -> list[int] | None:
    """The machine's CPU time so far by kind (/proc/stat's "cpu" line: user, nice, system, idle,
    iowait, irq, softirq, steal, ...), or None where there is no such file."""
    try:
        line = stat.read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    return [int(v) for v in line[1:]] if line and line[0] == "cpu" else None


def steal_fraction(before: list[int] | None, after: list[int] | None) -> float | None:
    """The share of the machine's CPU time that the hypervisor gave to others between two
    cpu_ticks() readings (steal, the eighth field): on a shared virtual machine the same code runs
    that much slower, which is why figures of one run are compared only with each other."""
    if before is None or after is None or len(before) < 8 or len(after) < 8:
        return None
    delta = [b - a for a, b in zip(before[:8], after[:8])]
    total = sum(delta)
    return delta[7] / total if total > 0 else None


def format_table(columns: list[str], rows: list[list[object]]) -> str:
    def cell(v: object) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    text = [[cell(c) for c in columns]] + [[cell(v) for v in r] for r in rows]
    widths = [max(len(r[i]) for r in text) for i in range(len(columns))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in text]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    if args.name not in available():
        raise UsageError(f"unknown benchmark {args.name!r}; available: {', '.join(available()) or 'none'} "
                         "(benchmarks are the tools.bench package of the source checkout)")
    module = importlib.import_module(f"tools.bench.{args.name}")
    ticks = cpu_ticks()
    result = module.run(quick=args.quick)
    result.setdefault("machine", machine_description())
    steal = steal_fraction(ticks, cpu_ticks())
    result["cpu_steal_fraction"] = None if steal is None else round(steal, 4)
    print(f"{result.get('title', args.name)}  [{result['machine']}]")
    print(format_table(result["columns"], result["rows"]))
    for note in result.get("notes", []):
        print(f"  {note}")
    if steal is not None:
        print(f"  host steal time during the run: {100 * steal:.1f} % of the machine's CPU time (the hypervisor's "
              "other guests; absolute figures slow down with it, ratios within the run much less)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    return 0
