"""The results of a sweep: ``results.jsonl`` (a row appended and flushed as each case finishes, so
an interrupted sweep loses nothing and a resumed one skips what it has), ``results.csv`` (the
table: one row per case of the spec, in the spec's order, the same for the same spec) and
``timings.csv`` (wall-clock figures, which differ from run to run).
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Iterable

from scenarios.errors import UsageError
from scenarios.sweep.spec import Case

FIRST = ("index", "case_id", "scenario", "controller", "seed")  # then the case's labels, then these
AFTER_LABELS = ("status", "error", "success")
TIMING_COLUMNS = ("case_id", "case_wall_s", "case_cpu_s", "real_time_factor", "wall_time_s", "cpu_time_s")


class ResultsTable:
    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.jsonl = self.folder / "results.jsonl"
        self.rows: dict[str, dict[str, Any]] = {}
        self.timings: dict[str, dict[str, Any]] = {}
        if self.jsonl.is_file():
            self._read()

    def _read(self) -> None:
        with open(self.jsonl, "rb") as f:
            for n, raw in enumerate(f, 1):
                try:  # the rows are written as ASCII JSON: any other byte is damage, not a cut-off last row
                    line = raw.decode("utf-8").strip()
                except UnicodeDecodeError as exc:
                    raise UsageError(f"{self.jsonl}: line {n}: not UTF-8 (byte {raw[exc.start:exc.start + 1]!r}): "
                                     "the results file is damaged; move it away to run its cases again") from None
                if not line:
                    continue
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:  # the last line of a sweep killed mid-write
                    continue
                if isinstance(row, dict) and isinstance(row.get("case_id"), str):
                    self.timings[row["case_id"]] = row.pop("_timing", {})
                    self.rows[row["case_id"]] = row

    def __contains__(self, case_id: str) -> bool:
        return case_id in self.rows

    def append(self, row: dict[str, Any]) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.jsonl, "a", encoding="utf-8") as f:
            f.write(json.dumps(row, sort_keys=True, default=str) + "\n")
            f.flush()
        row = dict(row)
        self.timings[row["case_id"]] = row.pop("_timing", {})
        self.rows[row["case_id"]] = row

    def write(self, cases: Iterable[Case]) -> Path:
        """results.csv over the spec's cases that have a row (in the spec's order), timings.csv."""
        rows = []
        for case in cases:
            row = self.rows.get(case.case_id)
            if row is not None:
                rows.append({**row, "index": case.index})
        labels = sorted({k for c in cases for k in c.labels})
        fixed = list(FIRST) + labels + list(AFTER_LABELS)
        rest = sorted({k for r in rows for k in r} - set(fixed))
        columns = fixed + rest
        path = self.folder / "results.csv"
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(columns)
            for r in rows:
                w.writerow([cell(r.get(c)) for c in columns])
        with open(self.folder / "timings.csv", "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(TIMING_COLUMNS)
            for r in rows:
                t = self.timings.get(r["case_id"], {})
                w.writerow([cell(t.get(c)) for c in TIMING_COLUMNS])
        return path


def cell(v: Any) -> str:
    """One CSV cell: numbers as Python writes them (round-trip exact), booleans true/false, arrays
    and tables as JSON, nothing as empty."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, (list, dict)):
        return json.dumps(v, sort_keys=True)
    return str(v)
