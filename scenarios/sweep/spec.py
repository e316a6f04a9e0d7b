"""Sweep files (TOML): which cases a sweep runs, each case a scenario with its overrides.

A case is (scenario, controller, seed, start state, variant, grid point); its ``overrides`` are the
scenario keys it replaces, as ``toast run --set`` would. Cases are numbered in a fixed order and
named by a digest of what they run (``case_id``), so a resumed sweep recognises the cases it has
and a changed spec runs only the cases that are new. Every problem is ``<file>: <key>: <problem>``.
The format is documented in docs/sweeps.md; scenarios/sweeps/ holds the shipped ones.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field, replace
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

from scenarios import scenario_file
from scenarios.controller_section import CONTROLLERS
from scenarios.errors import UsageError

SWEEPS = Path(str(files("scenarios").joinpath("sweeps")))  # package data: the shipped sweep files
MAX_CASES = 1_000_000  # a spec whose product is larger is a mistake, found before anything is built
_KEYS = ("name", "description", "scenarios", "controllers", "seeds", "pair_seeds_with_starts", "duration", "set",
         "controller_set", "grid", "start", "variants")


@dataclass(frozen=True)
class Case:
    """One run of the sweep: ``toast run SCENARIO --controller C --seed S`` with ``overrides``."""

    index: int
    scenario: str
    controller: str | None  # None: the scenario's own
    seed: int
    overrides: dict[str, Any]  # nested tables, as scenario_file.load takes them
    labels: dict[str, Any] = field(default_factory=dict)  # the case's parameters, for the table

    @property
    def case_id(self) -> str:
        """A digest of what the case runs (not of its index): stable across spec edits."""
        key = json.dumps([self.scenario, self.controller, self.seed, self.overrides], sort_keys=True)
        return hashlib.sha256(key.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class SweepSpec:
    path: Path
    name: str
    description: str
    cases: tuple[Case, ...]


def only_controllers(spec: SweepSpec, controllers: list[str]) -> SweepSpec:
    """The spec's cases of these controllers only, keeping their indices and case_ids (so their rows
    are the same rows as in a run of the whole spec)."""
    present = sorted({c.controller or "(the scenario's own)" for c in spec.cases})
    unknown = [c for c in controllers if c not in present]
    if not controllers or unknown:
        raise UsageError(f"--controllers: {', '.join(unknown) or '(empty)'}: not a controller of {spec.path.name} "
                         f"(it has: {', '.join(present)})")
    return replace(spec, cases=tuple(c for c in spec.cases if c.controller in controllers))


def resolve(name_or_path: str | Path) -> Path:
    """A shipped sweep's name (scenarios/sweeps/NAME.toml) or a path to a sweep file."""
    return scenario_file.resolve_toml(name_or_path, SWEEPS, "sweep", "shipped", "none")


def load(name_or_path: str | Path) -> SweepSpec:
    path = resolve(name_or_path)
    _, data = scenario_file.read(path)  # the scenario files' reading: size, UTF-8, nesting, TOML
    return parse(path, data)


def parse(path: Path, data: dict) -> SweepSpec:
    def err(key: str, problem: str) -> UsageError:
        return UsageError(f"{path}: {key}: {problem}")

    unknown = sorted(set(data) - set(_KEYS))
    if unknown:
        raise err(unknown[0], f"unknown key (known: {', '.join(_KEYS)})")
    scenario_file.check_integers(path, data)  # 64-bit: a larger one cannot be printed, hashed or run
    name = data.get("name", path.stem)
    description = data.get("description", "")
    if not isinstance(name, str) or not isinstance(description, str):
        raise err("name" if not isinstance(name, str) else "description", "must be a string")

    scenarios = []
    for s in _strings(data, "scenarios", err, required=True):
        as_file = s.endswith(".toml") or "/" in s  # a file, relative to the sweep file; else a library name
        target = str((path.parent / s).resolve()) if as_file else s
        try:
            scenario_file.resolve(target)
        except UsageError as exc:
            raise err("scenarios", str(exc)) from None
        scenarios.append(target)
    _no_repeats(scenarios, "scenarios", err)
    controllers: list[str | None] = list(_strings(data, "controllers", err)) or [None]
    _no_repeats(controllers, "controllers", err)
    for c in controllers:
        if c is not None and c not in CONTROLLERS:
            raise err("controllers", f"unknown controller {c!r} (known: {', '.join(CONTROLLERS)})")
    seeds = _seeds(data.get("seeds", [0]), err)

    fixed: dict[str, Any] = {}
    if "duration" in data:
        d = data["duration"]
        if (isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d) or d <= 0
                or d > scenario_file.MAX_DURATION_S):
            raise err("duration", f"must be a number of seconds > 0 and <= {scenario_file.MAX_DURATION_S:g}, got {d!r}")
        fixed["duration"] = float(d)
    for key, value in _flatten(_table(data, "set", err)).items():
        _dotted(fixed, key, value, err, "set")

    # overrides for one controller's cases only (the baselines' gains): the other controllers' cases,
    # and so their case_ids, do not depend on them, so TOAST's first run of the recipe is reused
    per_controller: dict[str, dict[str, Any]] = {}
    for ctrl, table in _table(data, "controller_set", err).items():
        if ctrl not in controllers:
            raise err(f"controller_set.{ctrl}", f"not a controller of this sweep (it has: "
                                                f"{', '.join(str(c) for c in controllers)})")
        if not isinstance(table, dict):
            raise err(f"controller_set.{ctrl}", "must be a table of dotted scenario keys")
        for key, value in _flatten(table).items():
            _dotted(per_controller.setdefault(ctrl, {}), key, value, err, f"controller_set.{ctrl}")

    grid = _flatten(_table(data, "grid", err))
    grid_keys = sorted(grid)
    for k in grid_keys:
        if not isinstance(grid[k], list) or not grid[k]:
            raise err(f"grid.{k}", "must be a non-empty array of values")
        _no_repeats(grid[k], f"grid.{k}", err)
    n_points = math.prod(len(grid[k]) for k in grid_keys)  # counted, not listed: the product may be huge

    starts = _starts(data, err)
    variants = _variants(data, err)

    paired = data.get("pair_seeds_with_starts", False)
    if not isinstance(paired, bool):
        raise err("pair_seeds_with_starts", f"must be true or false, got {paired!r}")
    if paired and len(seeds) != len(starts):
        raise err("pair_seeds_with_starts", f"needs as many seeds ({len(seeds)}) as start draws ({len(starts)})")
    n = len(scenarios) * len(controllers) * n_points * len(starts) * len(variants) * (1 if paired else len(seeds))
    if n > MAX_CASES:
        raise err("grid", f"the sweep has {n} cases, more than {MAX_CASES}")
    if n == 0:
        raise err("scenarios", "the sweep has no cases")
    cases: list[Case] = []
    seen: dict[str, Case] = {}
    # start draws outermost: --limit N takes whole start states (every model, wind and controller); the grid's
    # points are iterated, never listed (itertools.product re-reads its inputs, which are short)
    combos = ((scen, v, js, point, ctrl, seed)
              for js, point, v, scen, ctrl, seed in itertools.product(enumerate(starts), itertools.product(
                  *(grid[k] for k in grid_keys)), variants, scenarios, controllers, seeds)
              if not paired or seeds[js[0]] == seed)  # paired: start j runs with seed j only
    for scen, (vlabel, vset), (j, start), point, ctrl, seed in combos:
        over: dict[str, Any] = json.loads(json.dumps(fixed))  # a deep copy
        for key, value in _flatten(per_controller.get(ctrl or "", {})).items():
            _dotted(over, key, value, err, f"controller_set.{ctrl}")
        labels: dict[str, Any] = {}
        if vlabel is not None:
            labels["variant"] = vlabel
        for key, value in _flatten(vset).items():
            _dotted(over, key, value, err, f"variants[{vlabel}].set")
        if start is not None:
            labels["start"] = j
            for key, value in start.items():
                dotted = key if "." in key else f"initial.{key}"
                _dotted(over, dotted, value, err, "start")
                labels[dotted] = value
        for key, value in zip(grid_keys, point):
            _dotted(over, key, value, err, f"grid.{key}")
            labels[key] = value
        case = Case(len(cases), scen, ctrl, seed, over, labels)
        twin = seen.setdefault(case.case_id, case)
        if twin is not case:  # the same run twice: one case_id, one run folder, one row for two cases
            raise err(_duplicate_key(twin, case), f"cases {twin.index} and {case.index} run the same (scenario "
                                                  f"{scen}, controller {ctrl or '(its own)'}, seed {seed}, the same "
                                                  f"overrides; case_id {case.case_id}): a value is listed twice")
        cases.append(case)
    return SweepSpec(path, name, description, tuple(cases))


def _duplicate_key(a: Case, b: Case) -> str:
    """The sweep key behind two cases that run the same (the lists themselves were checked for
    repeats): the label whose values differ though the overrides agree (two variants with the same
    set, two start draws alike, a grid value that a variant or start overrides again)."""
    differ = [k for k in a.labels if a.labels.get(k) != b.labels.get(k)]
    if not differ:
        return "grid"
    k = differ[0]
    return {"variant": "variants", "start": "start"}.get(k, f"grid.{k}")


# -- the tables ---------------------------------------------------------------------------------
def _no_repeats(values: list, key: str, err) -> None:
    """A value listed twice would give two cases with one case_id (one run folder, one row)."""
    seen: set[str] = set()
    for v in values:
        text = json.dumps(v, sort_keys=True)  # as the case_id sees it (1 and 1.0 differ there too)
        if text in seen:
            raise err(key, f"{text[:80]} is listed twice (two cases would run the same, with one case_id)")
        seen.add(text)


def _strings(data: dict, key: str, err, required: bool = False) -> list[str]:
    value = data.get(key)
    if value is None:
        if required:
            raise err(key, "missing (required): an array of names")
        return []
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise err(key, f"must be a non-empty array of strings, got {value!r}")
    return list(value)


def _seeds(value: Any, err) -> list[int]:
    """An array of seeds, or ``{start = A, count = N}``."""
    if isinstance(value, dict):
        unknown = sorted(set(value) - {"start", "count"})
        if unknown:
            raise err(f"seeds.{unknown[0]}", "unknown key (known: start, count)")
        start, count = value.get("start", 0), value.get("count")
        if not isinstance(start, int) or isinstance(start, bool) or start < 0:
            raise err("seeds.start", f"must be an integer >= 0, got {start!r}")
        if not isinstance(count, int) or isinstance(count, bool) or not 1 <= count <= MAX_CASES:
            raise err("seeds.count", f"must be an integer 1..{MAX_CASES}, got {count!r}")
        value = list(range(start, start + count))
    if not isinstance(value, list) or not value:
        raise err("seeds", f"must be a non-empty array of integers or {{start, count}}, got {value!r}")
    for s in value:
        if not isinstance(s, int) or isinstance(s, bool) or not 0 <= s <= scenario_file.MAX_SEED:
            raise err("seeds", f"must be integers 0..2**63-1, got {s!r}")
    if len(set(value)) != len(value):
        raise err("seeds", "a seed is listed twice")
    return list(value)


def _table(data: dict, key: str, err) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise err(key, f"must be a table, got {type(value).__name__}")
    return value


def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    """``{"wind": {"std": v}}`` and ``{"wind.std": v}`` alike as ``{"wind.std": v}`` (TOML writes a
    bare dotted key as nested tables, a quoted one as one key)."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _dotted(target: dict, key: str, value: Any, err, where: str) -> None:
    """``a.b.c = v`` into nested tables (a value given as a table is merged key by key)."""
    parts = key.split(".")
    if not all(parts):
        raise err(where, f"{key!r} is not a dotted scenario key")
    table = target
    for p in parts[:-1]:
        table = table.setdefault(p, {})
        if not isinstance(table, dict):
            raise err(where, f"{key!r}: {p} is set to a value and used as a table")
    if isinstance(value, dict) and isinstance(table.get(parts[-1]), dict):
        table[parts[-1]] = {**table[parts[-1]], **value}
    else:
        table[parts[-1]] = value


def _starts(data: dict, err) -> list[dict[str, float] | None]:
    """``[start]``: ``count`` draws, each uniform in per-key ranges, seeded by ``seed`` (the same
    draws for every controller and run seed, so the controllers meet the same cases). A bare key is
    a state (``theta`` sets ``initial.theta``), a dotted one any scenario key (``"wind.phase"``)."""
    st = _flatten(_table(data, "start", err))
    if not st:
        return [None]
    count, seed = st.get("count", 1), st.get("seed", 0)
    if not isinstance(count, int) or isinstance(count, bool) or not 1 <= count <= 100_000:
        raise err("start.count", f"must be an integer 1..100000, got {count!r}")
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed <= scenario_file.MAX_SEED:
        raise err("start.seed", f"must be an integer 0..2**63-1, got {seed!r}")
    ranges: dict[str, tuple[float, float]] = {}
    for state, r in st.items():
        if state in ("count", "seed"):
            continue
        if (not isinstance(r, list) or len(r) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                              and math.isfinite(v) for v in r) or r[0] > r[1]):
            raise err(f"start.{state}", f"must be [low, high] with low <= high, got {r!r}")
        ranges[state] = (float(r[0]), float(r[1]))
    if not ranges:
        raise err("start", "names no state range (e.g. theta = [2.8, 3.5])")
    out: list[dict[str, float] | None] = []
    for j in range(count):
        rng = np.random.default_rng([seed, j])
        out.append({s: round(float(rng.uniform(lo, hi)), 12) for s, (lo, hi) in sorted(ranges.items())})
    return out


def _variants(data: dict, err) -> list[tuple[str | None, dict[str, Any]]]:
    """``[[variants]]``: named sets of overrides (e.g. the wind kinds), each case runs under one."""
    raw = data.get("variants")
    if raw is None:
        return [(None, {})]
    if not isinstance(raw, list) or not raw or not all(isinstance(v, dict) for v in raw):
        raise err("variants", "must be an array of tables ([[variants]] with label and set)")
    out, seen = [], set()
    for i, v in enumerate(raw):
        unknown = sorted(set(v) - {"label", "set"})
        if unknown:
            raise err(f"variants[{i}].{unknown[0]}", "unknown key (known: label, set)")
        label = v.get("label")
        if not isinstance(label, str) or not label or label in seen:
            raise err(f"variants[{i}].label", f"must be a unique non-empty string, got {label!r}")
        seen.add(label)
        s = v.get("set", {})
        if not isinstance(s, dict):
            raise err(f"variants[{i}].set", "must be a table of dotted scenario keys")
        out.append((label, s))
    return out
