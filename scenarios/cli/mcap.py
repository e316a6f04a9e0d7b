"""Check or recover a run recording (MCAP).

`toast mcap check FILE` reads every record back with CRC validation, verifies the summary section
(its CRC, the statistics, the chunk, message, attachment and metadata indexes) against the data and
checks the per-step topics (exit 1 with the reasons on any problem).
`toast mcap recover FILE [-o OUT]` streams a truncated or damaged file into a finished one with
every complete chunk (default OUT: FILE with `.recovered.mcap`); a file that is not MCAP is an
error (exit 2).
`toast mcap linearisation FILE --model M` prints the linearisation validity figures of a recorded
TOAST-family run on a history model: for each linearisation (zero_past, equal_lag, augmented) the
median and 95th percentile relative error of its prediction of the network's own response to the
closed-loop deviations (toast_controller/linearisation_check.py), and the deviations' lag-1
autocorrelation per state.
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    c = sub.add_parser("check", help="validate a recording (CRCs, summary, counts)")
    c.add_argument("file", type=Path)
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    r = sub.add_parser("recover", help="rewrite a truncated recording into a readable one")
    r.add_argument("file", type=Path)
    r.add_argument("-o", "--output", type=Path, help="output file (default FILE.recovered.mcap)")
    lin = sub.add_parser("linearisation", help="validity figures of the history linearisations along a recorded run")
    lin.add_argument("file", type=Path)
    lin.add_argument("--model", type=Path, required=True, help="the model file the run used (a history model, H > 1)")
    lin.add_argument("--json", action="store_true", help="print the figures as JSON")


def main(args: argparse.Namespace) -> int:
    from scenarios.recording import mcap_tools
    from scenarios.errors import UsageError

    if not args.file.is_file():
        raise UsageError(f"{args.file}: no such file")
    try:  # a file that exists but cannot be read (no permission, /proc/self/mem) is named here, once
        with open(args.file, "rb") as f:
            f.read(len(mcap_tools.MAGIC))
    except OSError as exc:
        raise UsageError(f"{args.file}: cannot read it: {exc.strerror or exc}") from None
    if args.action == "linearisation":
        return _linearisation(args)
    if args.action == "check":
        report = mcap_tools.check(args.file)
        print(mcap_tools.to_json(report) if args.json else mcap_tools.describe(report))
        return 0 if report.ok else 1
    out = args.output or args.file.with_suffix(".recovered.mcap")
    if out.is_dir():
        raise UsageError(f"-o {out}: is a folder; give the recovered file's name (e.g. {out / 'run.mcap'})")
    if not out.parent.is_dir():
        raise UsageError(f"-o {out}: the folder {out.parent} does not exist (recover makes no folders)")
    try:
        report = mcap_tools.recover(args.file, out)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:  # the output cannot be written (no permission, a full disk): the input is untouched
        raise UsageError(f"-o {out}: cannot write it: {exc.strerror or exc}") from None
    print(f"recovered {sum(report.counts.values())} messages in {report.chunks} chunks into {out}")
    print(mcap_tools.describe(report))
    return 0 if report.ok else 1


def _linearisation(args: argparse.Namespace) -> int:
    import json

    from scenarios.errors import UsageError
    from scenarios.recording.mcap_tools import mpc_periods
    from toast_controller.linearisation_check import PERTURBATIONS, deviation_autocorrelation, validity_figures
    from toast_controller.model_file import ModelFileError, load_model

    try:
        model = load_model(args.model)
    except (ModelFileError, OSError) as exc:
        raise UsageError(f"--model: {exc}") from None
    try:
        p = mpc_periods(args.file)
        angles = tuple(getattr(model, "angle_indices", ()))
        out = {pert: {k: v.as_dict() for k, v in validity_figures(model, p.x0_star, p.applied, p.u0_star, p.x1_star,
                                                                   angle_states=angles, t=p.t, perturbation=pert).items()}
               for pert in PERTURBATIONS}
    except ValueError as exc:
        raise UsageError(f"{args.file}: {exc}") from None
    out["autocorrelation_lag1"] = dict(zip(model.spec.state_names, deviation_autocorrelation(p.x0_star, p.x1_star).round(3).tolist()))
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"{args.file}: {len(p.t)} MPC periods; relative error of the linear prediction (median / p95)")
    for pert in PERTURBATIONS:
        print(f"  perturbation {pert}:")
        for k, v in out[pert].items():
            print(f"    {k:10s} {100 * v['median']:8.3f} % / {100 * v['p95']:8.3f} %   ({v['samples']} instants)")
    print("  deviation autocorrelation (lag 1): " + ", ".join(f"{k} {v:+.2f}" for k, v in out["autocorrelation_lag1"].items()))
    return 0
