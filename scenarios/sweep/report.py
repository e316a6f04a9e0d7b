"""The sweep report (`toast report sweep TABLE --out DIR`): Markdown + PNG figures from a sweep's
results table, the paper's Fig. 5 equivalents and its claims checked with paired tests.

Groups: a *setting* is a plant, a task and a wind (the case's ``variant`` when the sweep has
variants, else the scenario's name); a *pair* is two controllers on the same case (same scenario,
seed, start state, variant and grid point), so every comparison is paired. Figures: box plots of the
state cost for the swing-up settings and of the derivative action in the stable condition for the
swing-down settings (the paper's Fig. 5), per controller. Tables: per setting and controller the
number of runs, success rates (``success``: the final window; ``steady.held``: the whole steady part),
state cost (run, steady part), derivative action (mean |du|, steady RMS). Paired tests: TOAST against
each other controller with the Wilcoxon signed-rank test (scipy), the ratio of means and the share
of pairs where TOAST is lower. The paper's goal (swing-up state cost TOAST <= 0.9 x High Gain < Low
Gain < None; swing-down derivative action TOAST <= 0.5 x High Gain) is stated met or not with the
numbers. The same table gives byte-identical files.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.errors import UsageError

ORDER = ("none", "low_gain", "high_gain", "toast")  # the paper's order; other controllers after
LABEL = {"none": "None", "low_gain": "Low Gain", "high_gain": "High Gain", "toast": "TOAST"}
COST = "state_cost_mean"
CHATTER = "steady.derivative_action_rms"  # per action, a JSON array; the report uses the first action


@dataclass
class SweepTable:
    path: Path
    columns: list[str]
    rows: list[dict[str, str]]
    info: dict[str, Any] = field(default_factory=dict)  # sweep.json beside the table, if any


def load_table(path: Path) -> SweepTable:
    path = Path(path)
    if path.is_dir():
        path = path / "results.csv"
    if not path.is_file():
        raise UsageError(f"{path}: no such results table (toast sweep writes DIR/results.csv)")
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            columns = next(reader, [])
            lines = [(reader.line_num, cells) for cells in reader]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise UsageError(f"{path}: not a results table: {exc}") from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    missing = [c for c in ("case_id", "scenario", "controller", "seed", "status") if c not in columns]
    if missing:
        raise UsageError(f"{path}: not a toast sweep results table (no column {missing[0]!r})")
    rows = []
    for line, cells in lines:
        if not cells:  # a blank line (csv gives an empty row)
            continue
        if len(cells) != len(columns):  # a row cut short (a table truncated mid-write) or run together
            raise UsageError(f"{path}: line {line}: {len(cells)} cells, the header has {len(columns)} "
                             f"(a truncated or damaged table)")
        row = dict(zip(columns, cells))
        for column, kind in READ_AS.items():
            problem = _cell_problem(row.get(column, ""), kind)
            if problem:
                raise UsageError(f"{path}: line {line}: column {column}: {problem}")
        rows.append(row)
    info: dict[str, Any] = {}
    meta = path.parent / "sweep.json"
    if meta.is_file():
        try:
            info = json.loads(meta.read_text())
        except ValueError:
            info = {}
    return SweepTable(path, columns, rows, info)


def merge_tables(tables: list[SweepTable]) -> SweepTable:
    """One table from several sweeps' (e.g. the protocol's four files, one per plant and task), so one
    report compares them side by side. Columns are the union (a case's labels first, then the status
    and the summary fields); a row lacks the columns of the other sweeps. Cases of different sweeps
    never pair, since their scenarios differ; two tables with the same case are refused."""
    if len(tables) == 1:
        return tables[0]
    labels: list[str] = []
    rest: list[str] = []
    seen_ids: dict[str, Path] = {}
    for t in tables:
        cut = t.columns.index("status")
        labels += [c for c in t.columns[:cut] if c not in labels]
        rest += [c for c in t.columns[cut:] if c not in rest]
        for r in t.rows:
            if r["case_id"] in seen_ids:
                raise UsageError(f"{t.path}: case {r['case_id']} is also in {seen_ids[r['case_id']]} "
                                 f"(the same sweep twice?)")
            seen_ids[r["case_id"]] = t.path
    info = {"name": " + ".join(str(t.info.get("name", t.path.parent.name)) for t in tables),
            "merged": [dict(t.info, table=str(t.path)) for t in tables]}
    return SweepTable(tables[0].path, labels + [c for c in rest if c not in labels],
                      [r for t in tables for r in t.rows], info)


# the columns the report reads as values, and as what: a number (or nan / inf), an array of numbers
# (JSON), a flag (true / false); every one may be empty (a failed case has no figures). load_table
# refuses any other text in them, so a damaged table is named, never averaged as NaN or a traceback.
READ_AS = {COST: "number", "steady.state_cost_mean": "number", "derivative_action_mean": "number",
           "gain.mpc_periods": "number", CHATTER: "array",
           **{f"gain.{k}": "array" for k in ("min", "max", "p05", "p95", "abs_min", "abs_max", "abs_p05", "abs_p95")},
           "success": "flag", "steady.held": "flag"}


def _cell_problem(v: str, kind: str) -> str:
    """Why the cell ``v`` is not a ``kind`` (READ_AS), or "" when it is one or empty."""
    if v == "":
        return ""
    shown = v if len(v) <= 40 else v[:40] + "..."
    if kind == "flag":
        return "" if v in ("true", "false") else f"{shown!r} is not true / false"
    if kind == "number":
        try:
            float(v)
        except ValueError:
            return f"{shown!r} is not a number"
        return ""
    try:
        arr = json.loads(v, parse_constant=float)  # NaN, Infinity as json.dumps writes them
    except (ValueError, RecursionError):
        arr = None
    if not (isinstance(arr, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in arr)):
        return f"{shown!r} is not an array of numbers"
    return ""


def _number(v: str | None) -> float:
    if v is None or v == "":
        return math.nan
    if v.startswith("["):
        arr = json.loads(v)
        return float(arr[0]) if arr else math.nan
    try:
        return float(v)
    except ValueError:
        return math.nan


def _flag(v: str | None) -> float:
    return 1.0 if v == "true" else 0.0 if v == "false" else math.nan


def _setting(row: dict[str, str]) -> tuple[str, str, str]:
    wind = row.get("variant") or row["scenario"]
    return row.get("plant", ""), row.get("task", ""), wind


def _controllers(rows: list[dict[str, str]]) -> list[str]:
    present = sorted({r["controller"] for r in rows})
    return [c for c in ORDER if c in present] + [c for c in present if c not in ORDER]


@dataclass
class Pairing:
    other: str
    n: int
    mean_toast: float
    mean_other: float
    ratio: float  # mean TOAST / mean other
    lower_share: float  # pairs where TOAST is lower
    p_value: float  # Wilcoxon signed-rank, two-sided


def paired(rows: list[dict[str, str]], label_columns: list[str], metric: str, other: str) -> Pairing | None:
    from scipy.stats import wilcoxon

    by_case: dict[tuple, dict[str, float]] = {}
    for r in rows:
        if r["status"] != "ok":
            continue
        key = tuple(r.get(c, "") for c in label_columns)
        by_case.setdefault(key, {})[r["controller"]] = _number(r.get(metric))
    pairs = [(v["toast"], v[other]) for v in by_case.values()
             if "toast" in v and other in v and math.isfinite(v["toast"]) and math.isfinite(v[other])]
    if not pairs:
        return None
    a = np.array([p[0] for p in pairs])
    b = np.array([p[1] for p in pairs])
    p = math.nan
    if len(pairs) >= 2 and np.any(a != b):
        p = float(wilcoxon(a, b).pvalue)
    mb = float(b.mean())
    return Pairing(other, len(pairs), float(a.mean()), mb, float(a.mean() / mb) if mb else math.nan,
                   float((a < b).mean()), p)


def _mean(values) -> float:
    """Mean of the finite values (NaN when there is none), without numpy's empty-slice warning."""
    arr = np.asarray(list(values), dtype=float)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if len(arr) else math.nan


def _fmt(v: float, digits: int = 4) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return f"{v:.{digits}g}"


def write_report(table: SweepTable, out_dir: Path) -> list[Path]:
    """DIR/report.md and its PNG figures; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out_dir}: cannot create it: {exc.strerror or exc}") from None
    cols = table.columns
    label_columns = [c for c in cols[: cols.index("status")] if c not in ("index", "case_id", "controller")]
    rows = table.rows
    ok = [r for r in rows if r["status"] == "ok"]
    settings = sorted({_setting(r) for r in ok})
    written: list[Path] = []
    lines = [f"# Sweep report: {table.info.get('name', table.path.parent.name)}", ""]
    for info in table.info.get("merged", [table.info]):
        if not info:
            continue
        m = info.get("machine", {})
        lines += [f"- sweep file: `{Path(info.get('spec_file', '?')).name}` ({info.get('cases', '?')} cases; "
                  f"the spec as run: `sweep.toml` beside the table{' ' + info['table'] if 'table' in info else ''})",
                  f"  - commit: `{info.get('commit', 'unknown')}`",
                  f"  - machine: {m.get('cpu', '?')}, {m.get('cores', '?')} cores, {m.get('system', '?')} "
                  f"{m.get('arch', '')}",
                  f"  - torch {info.get('versions', {}).get('torch', '?')}, "
                  f"Python {info.get('versions', {}).get('python', '?')}"]
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    lines += [f"- table: {'the merged tables' if 'merged' in table.info else '`' + table.path.name + '`'}, {len(rows)} rows ({', '.join(f'{k} {v}' for k, v in sorted(statuses.items()))})",
              "", "Definitions: docs/engine.md \"summary.json\" (state cost, `steady`); docs/sweeps.md. "
              "Success: the final window within tolerance; held: the pole within the band over the whole "
              "steady part. Derivative action (steady): RMS over the steady part of the per-step change of "
              "the first action.", ""]

    # -- the per-setting table --------------------------------------------------------------
    lines += ["## Results per setting", "",
              "| plant | task | wind / variant | controller | runs | success | held | state cost | steady state cost | "
              "derivative action (mean \\|du\\|) | derivative action (steady RMS) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for plant, task, wind in settings:
        group = [r for r in ok if _setting(r) == (plant, task, wind)]
        for c in _controllers(group):
            g = [r for r in group if r["controller"] == c]
            vals = {k: np.array([_number(r.get(k)) for r in g]) for k in
                    (COST, "steady.state_cost_mean", "derivative_action_mean", CHATTER)}
            succ = _mean([_flag(r.get("success")) for r in g])
            held = _mean([_flag(r.get("steady.held")) for r in g]) if "steady.held" in cols else math.nan
            lines.append(f"| {plant} | {task} | {wind} | {LABEL.get(c, c)} | {len(g)} | {_fmt(100 * succ, 3)} % | "
                         f"{_fmt(100 * held, 3)} % | {_fmt(_mean(vals[COST]))} | "
                         f"{_fmt(_mean(vals['steady.state_cost_mean']))} | "
                         f"{_fmt(_mean(vals['derivative_action_mean']))} | {_fmt(_mean(vals[CHATTER]))} |")
    lines.append("")

    # -- Fig. 5 equivalents ---------------------------------------------------------------------
    for task, metric, title, fname in (("swing_up", COST, "state cost (run mean)", "fig5_swing_up_state_cost.png"),
                                       ("swing_down", CHATTER, "derivative action, steady RMS",
                                        "fig5_swing_down_derivative_action.png")):
        panels = [s for s in settings if s[1] == task]
        if not panels:
            continue
        fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels) + 1, 3.6), squeeze=False)
        for ax, (plant, _, wind) in zip(axes[0], panels):
            group = [r for r in ok if _setting(r) == (plant, task, wind)]
            ctrls = _controllers(group)
            data = [[v for v in (_number(r.get(metric)) for r in group if r["controller"] == c) if math.isfinite(v)]
                    for c in ctrls]
            ax.boxplot(data, showfliers=True)
            ax.set_xticks(range(1, len(ctrls) + 1), [LABEL.get(c, c) for c in ctrls], rotation=30, fontsize=8)
            ax.set_title(f"{plant}, {wind}", fontsize=8)
            flat = [v for d in data for v in d]
            if flat and min(flat) > 0 and max(flat) / min(flat) > 20:  # log only where it spans decades
                ax.set_yscale("log")
        axes[0][0].set_ylabel(title)
        fig.suptitle(f"{task.replace('_', '-')}: {title} per controller (Fig. 5 equivalent)", fontsize=9)
        fig.tight_layout()
        path = out_dir / fname
        fig.savefig(path, dpi=110, metadata={"Software": None})
        plt.close(fig)
        written.append(path)
        lines += [f"![{task} {title}]({fname})", ""]

    fig6 = [f for f in (_fig6(table, [r for r in ok if r.get("plant", "") == plant], label_columns, out_dir,
                              len({r.get("plant", "") for r in ok}) > 1)
                        for plant in sorted({r.get("plant", "") for r in ok})) if f is not None]
    if fig6:
        lines += ["## Tracking error over one swing-up (Fig. 6 equivalent)", ""]
        for path, caption in fig6:
            written.append(path)
            lines += [caption, "", f"![Fig. 6]({path.name})", ""]
    else:
        lines += ["Fig. 6 equivalent: needs the run folders of a None and a TOAST swing-up on the same case "
                  "(`toast sweep ... --keep-runs`); this table has none.", ""]

    # -- paired tests and the paper's goal ----------------------------------------------------------
    lines += ["## Paired comparisons (TOAST against each controller, the same cases)", "",
              "| plant | task | wind / variant | metric | against | pairs | mean TOAST | mean other | ratio | TOAST lower in | "
              "Wilcoxon p |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    goals: list[str] = []
    for plant, task, wind in settings:
        group = [r for r in ok if _setting(r) == (plant, task, wind)]
        metric = COST if task == "swing_up" else CHATTER
        means = {c: float(_mean([_number(r.get(metric)) for r in group if r["controller"] == c]))
                 for c in _controllers(group)}
        for other in _controllers(group):
            if other == "toast":
                continue
            pr = paired(group, label_columns, metric, other)
            if pr is None:
                continue
            lines.append(f"| {plant} | {task} | {wind} | {metric} | {LABEL.get(other, other)} | {pr.n} | "
                         f"{_fmt(pr.mean_toast)} | {_fmt(pr.mean_other)} | {_fmt(pr.ratio, 3)} | "
                         f"{_fmt(100 * pr.lower_share, 3)} % | {_fmt(pr.p_value, 3)} |")
        goals.append(_goal(plant, task, wind, means))
    lines += _gain_section(ok, settings)
    lines += ["", "## The paper's claims", "",
              "Goal: swing-up state cost TOAST <= 0.9 x High Gain < Low Gain < None; swing-down derivative "
              "action TOAST <= 0.5 x High Gain (means over the setting's runs).", ""]
    lines += [g for g in goals if g] or ["No setting has the controllers the goal compares."]
    lines.append("")
    report = out_dir / "report.md"
    report.write_text("\n".join(lines) + "\n")
    written.insert(0, report)
    return written


def _goal(plant: str, task: str, wind: str, means: dict[str, float]) -> str:
    m = means
    if task == "swing_up" and all(k in m for k in ("toast", "high_gain", "low_gain", "none")):
        a = m["toast"] <= 0.9 * m["high_gain"]
        b = m["high_gain"] < m["low_gain"] < m["none"]
        verdict = "met" if a and b else "not met"
        return (f"- {plant}, swing-up, {wind}: {verdict} (TOAST {_fmt(m['toast'])} vs 0.9 x High "
                f"{_fmt(0.9 * m['high_gain'])}: {'yes' if a else 'no'}; High {_fmt(m['high_gain'])} < Low "
                f"{_fmt(m['low_gain'])} < None {_fmt(m['none'])}: {'yes' if b else 'no'})")
    if task == "swing_down" and all(k in m for k in ("toast", "high_gain")):
        a = m["toast"] <= 0.5 * m["high_gain"]
        return (f"- {plant}, swing-down, {wind}: {'met' if a else 'not met'} (TOAST {_fmt(m['toast'])} vs 0.5 x "
                f"High {_fmt(0.5 * m['high_gain'])})")
    return ""


def _abs_percentiles(row: dict[str, str]) -> tuple[np.ndarray, np.ndarray]:
    """A run's 5th / 95th percentiles of |K| per entry; tables written before the summary had them
    (``gain.abs_p05``) give them from the signed ones where an entry kept one sign (NaN elsewhere)."""
    if row.get("gain.abs_p05"):
        return np.array(json.loads(row["gain.abs_p05"]), float), np.array(json.loads(row["gain.abs_p95"]), float)
    lo, hi = (np.array(json.loads(row[k]), float) for k in ("gain.min", "gain.max"))
    p05, p95 = (np.array(json.loads(row[k]), float) for k in ("gain.p05", "gain.p95"))
    one_sign = lo * hi > 0
    return (np.where(one_sign, np.where(lo > 0, p05, -p95), np.nan),
            np.where(one_sign, np.where(lo > 0, p95, -p05), np.nan))


def _gain_section(ok: list[dict[str, str]], settings: list[tuple[str, str, str]]) -> list[str]:
    """TOAST's gains over the sweep per plant, task and variant, and the fixed baselines by the
    paper's recipe (Low / High Gain = the smallest / largest gain TOAST used in the experiments) in
    two readings: every MPC period (the signed entry of smallest / largest magnitude over all runs),
    and without outliers (per entry the smallest 5th and the largest 95th percentile of |K| over the
    runs), which leaves out the Riccati transients: near-uncontrollable linearisations, such as the
    cart-pole's pole passing the horizontal, give single periods of many times the usual gain."""
    out = ["", "## TOAST's gain range (K per entry, over every TOAST run of the plant, task and variant)", "",
           "| plant | task | variant | runs | MPC periods | smallest \\|K\\| | largest \\|K\\| | "
           "\\|K\\| p05 .. p95 (outliers left out) |",
           "|---|---|---|---|---|---|---|---|"]
    recipes = []
    # pooled over the winds (scenarios) and models, as the paper pools "throughout the experiments";
    # a sweep's variants (e.g. a grid over R) are kept apart, since each gives TOAST other gains
    for plant, task, variant in sorted({(r.get("plant", ""), r.get("task", ""), r.get("variant", "")) for r in ok
                                        if (r.get("plant", ""), r.get("task", "")) in {(p, t) for p, t, _ in settings}}):
        runs = [r for r in ok if r["controller"] == "toast" and r.get("plant") == plant and r.get("task") == task
                and r.get("variant", "") == variant and r.get("gain.abs_min")]
        if not runs:
            continue
        lo = np.array([json.loads(r["gain.abs_min"]) for r in runs])
        hi = np.array([json.loads(r["gain.abs_max"]) for r in runs])
        cols = np.arange(lo.shape[1])
        low = lo[np.abs(lo).argmin(axis=0), cols]
        high = hi[np.abs(hi).argmax(axis=0), cols]
        pct = [_abs_percentiles(r) for r in runs]
        a_lo = np.min([p[0] for p in pct], axis=0)
        a_hi = np.max([p[1] for p in pct], axis=0)
        periods = sum(int(float(r.get("gain.mpc_periods") or 0)) for r in runs)
        f = lambda a: "[" + ", ".join(f"{v:.4g}" for v in a) + "]"  # noqa: E731
        out.append(f"| {plant} | {task} | {variant or '-'} | {len(runs)} | {periods} | {f(low)} | {f(high)} | "
                   f"{f(a_lo)} .. {f(a_hi)} |")
        where = f"{plant}, {task}{', ' + variant if variant else ''}"
        recipes.append(f"- {where}, every period: `low_gain = [{f(low)}]`, `high_gain = [{f(high)}]`")
        recipes.append(f"- {where}, outliers left out (magnitudes): `|low_gain| = [{f(a_lo)}]`, "
                       f"`|high_gain| = [{f(a_hi)}]`")
    if not recipes:
        return []
    return out + ["", "Fixed-gain baselines by the paper's recipe (the smallest and largest gains TOAST used), "
                      "counting every MPC period, and leaving out the outliers (the smallest 5th and largest "
                      "95th percentile of |K| of any run, per entry; give them the sign the plant's fixed "
                      "gains take, e.g. the cart-pole's upper half-plane sign, which `gain_flip_*` switches below):",
                  ""] + recipes


def _tracking_error(mcap_path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times, ||x - x~*|| (the controller's own error, angles wrapped) and the MPC update times from
    a run's /controller/internals."""
    from mcap.reader import make_reader

    t, e, mpc = [], [], []
    with open(mcap_path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/controller/internals"]):
            v = json.loads(msg.data)
            err = v.get("error")
            if not isinstance(err, list) or not all(isinstance(q, (int, float)) for q in err):
                continue
            t.append(msg.log_time / 1e9)
            e.append(float(np.linalg.norm(err)))
            if v.get("mpc_updated"):
                mpc.append(msg.log_time / 1e9)
    return np.array(t), np.array(e), np.array(mpc)


def _fig6(table: SweepTable, ok: list[dict[str, str]], label_columns: list[str], out_dir: Path,
          per_plant: bool = False) -> tuple[Path, str] | None:
    """The tracking error of None and TOAST over the first swing-up case both ran, from the kept run
    folders (DIR/runs/<case_id>/run.mcap of the table, or of any of the merged tables), with TOAST's
    MPC updates marked; ``per_plant`` names the file after the plant (one figure per plant)."""
    import matplotlib.pyplot as plt

    sources = [Path(m["table"]) for m in table.info.get("merged", [])] or [table.path]
    run_dirs = [d for d in (src.parent / "runs" for src in sources) if d.is_dir()]
    if not run_dirs:
        return None
    by_case: dict[tuple, dict[str, dict[str, str]]] = {}
    for r in ok:
        if r.get("task") == "swing_up" and r["controller"] in ("none", "toast"):
            by_case.setdefault(tuple(r.get(c, "") for c in label_columns), {})[r["controller"]] = r
    runs = None
    for pair in by_case.values():
        runs = next((d for d in run_dirs if len(pair) == 2
                     and all((d / pair[c]["case_id"] / "run.mcap").is_file() for c in pair)), None)
        if runs is not None:
            break
    if runs is None:
        return None
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for c, style in (("none", "-"), ("toast", "-")):
        t, e, mpc = _tracking_error(runs / pair[c]["case_id"] / "run.mcap")
        ax.plot(t, e, style, lw=1.0, label=LABEL[c])
        if c == "toast":  # the error is zero at an update (x~* starts at x0*): mark the instants instead
            for k, tm in enumerate(mpc):
                ax.axvline(tm, color="0.8", lw=0.6, zorder=0, label="TOAST MPC updates" if k == 0 else None)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||x - x~*(t)||")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    r = pair["toast"]
    title = f"{r['scenario']}, seed {r['seed']}" + (f", start {r['start']}" if r.get("start") else "")
    ax.set_title(f"tracking error over one swing-up: {title}", fontsize=9)
    fig.tight_layout()
    path = out_dir / (f"fig6_tracking_error_{r.get('plant', '')}.png" if per_plant else "fig6_tracking_error.png")
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    caption = (f"Case {pair['none']['case_id']} (None) and {pair['toast']['case_id']} (TOAST): the norm of the error "
               "against each controller's interpolated reference x~*(t) at every 10 ms step, TOAST's MPC updates "
               "marked. Between updates None applies the held u0* open loop, TOAST corrects it with its gain.")
    return path, caption
