"""Train a neural dynamics model and write it as a model file (+ a readable .json sidecar).

Online (the paper's protocol, data from the analytic plant model):
  toast train pendulum --seed 0 --out scenarios/library/models/pendulum_mlp.pt
Offline from a dataset (.npz with arrays x [N, n], u [N, m], x_next [N, n], optional past [N, H-1, n+m],
optional scalar dt, the sampling period, which must equal --dt):
  toast train vehicle --data drives.npz --seed 0 --out vehicle.pt
Offline fits report the one-step RMSE and max error per state on the 30 % test split, and with
--validation FILE (same format, not used for fitting) also on those held-out drives (paper Table I):
  toast train vehicle --data protocol.npz --validation protocol_validation.npz --seed 0 --out vehicle.pt
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from plant_models.registry import plant, plant_names
from scenarios.errors import UsageError

#: MPC steps of the online protocol before it gives up. The cart-pole needs up to about 4400 (seeds
#: 0-9: 860-4346, docs/controller.md); a run that balances stops there, so the limit changes no
#: model that balanced under the older limit of 3000.
DEFAULT_MAX_STEPS = 8000


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("system", choices=plant_names(),
                   help="which plant's model (plant_models.registry): online when the plant has a training task "
                        "(pendulum, cartpole), else --data")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument("--out", type=Path, required=True, help="model file to write (.pt; a .pt.json sidecar is written beside it)")
    p.add_argument("--data", type=Path, help="train offline from this .npz dataset instead of the online protocol")
    p.add_argument("--validation", type=Path, default=None,
                   help="offline: also report the one-step errors on this .npz (same format; not used for fitting)")
    p.add_argument("--dt", type=float, default=0.1, help="model step = MPC period dt1 in s (default 0.1)")
    p.add_argument("--hidden", type=str, default=None,
                   help="hidden widths, comma-separated (default: 32,32; vehicle 64,64,64,64)")
    p.add_argument("--history", type=int, default=None, help="history length H (vehicle only; default 4)")
    p.add_argument("--epochs", type=int, default=None, help="epochs of the final (or offline) fit")
    p.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS,
                   help=f"online: MPC steps before giving up (default {DEFAULT_MAX_STEPS})")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1; results are bit-identical for the same thread count)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _positive_widths(text: str) -> tuple[int, ...]:
    try:
        widths = tuple(int(w) for w in text.split(","))
    except ValueError:
        raise UsageError(f"--hidden: expected comma-separated integers, got {text!r}") from None
    if not widths or any(w < 1 for w in widths):
        raise UsageError(f"--hidden: widths must be positive integers, got {text!r}")
    return widths


def command_line(args: argparse.Namespace) -> str:
    """The canonical `toast train` line that reproduces this run (stored in the model file)."""
    parts = ["toast", "train", args.system, "--seed", str(args.seed), "--out", str(args.out)]
    if args.data is not None:
        parts += ["--data", str(args.data)]
    if getattr(args, "validation", None) is not None:
        parts += ["--validation", str(args.validation)]
    if args.dt != 0.1:
        parts += ["--dt", repr(args.dt)]
    if args.hidden is not None:
        parts += ["--hidden", args.hidden]
    if args.history is not None:
        parts += ["--history", str(args.history)]
    if args.epochs is not None:
        parts += ["--epochs", str(args.epochs)]
    if args.max_steps != DEFAULT_MAX_STEPS:
        parts += ["--max-steps", str(args.max_steps)]
    if args.threads != 1:
        parts += ["--threads", str(args.threads)]
    return " ".join(parts)


def main(args: argparse.Namespace) -> int:
    import platform

    import torch

    from toast_controller import training
    from toast_controller.factories import resolve
    from toast_controller.model_file import dataset_sha256, save_model

    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if not (math.isfinite(args.dt) and args.dt > 0):
        raise UsageError(f"--dt must be a positive number of seconds, got {args.dt}")
    if args.threads < 1:
        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    if args.epochs is not None and args.epochs < 1:
        raise UsageError(f"--epochs must be >= 1, got {args.epochs}")
    if args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")
    described = plant(args.system)
    if args.history is not None and (described.model_history is not None or args.history < 1):
        raise UsageError(f"--history: only the vehicle (a plant whose model takes a history) has H, and H >= 1; "
                         f"the {args.system} model's history is fixed")
    if args.out.suffix != ".pt":
        raise UsageError(f"--out: model files end in .pt, got {args.out}")
    validation_path = getattr(args, "validation", None)
    if validation_path is not None and args.data is None:
        raise UsageError("--validation: only an offline fit (--data FILE.npz) takes a validation set")
    torch.set_num_threads(args.threads)
    hidden = _positive_widths(args.hidden) if args.hidden is not None else None
    progress = not args.quiet
    metadata: dict = {"command": command_line(args), "seed": args.seed, "system": args.system,
                      "torch": str(torch.__version__), "python": platform.python_version(),
                      "data_source": None}

    if args.data is None:
        if described.training_task is None:
            raise UsageError(f"{args.system}: there is no online protocol; pass --data FILE.npz (offline training)")
        task = resolve(described.training_task)(dt=args.dt, hidden=hidden or (32, 32))
        online = training.OnlineConfig(max_steps=args.max_steps)
        if args.epochs is not None:
            online = training.OnlineConfig(max_steps=args.max_steps,
                                           final_fit=training.FitConfig(epochs=args.epochs, patience=100))
        result = training.train_online(task, online, args.seed, progress=progress)
        for line in result.log:
            print(line)
        if not result.balanced:
            print(f"warning: the pole was not balanced within {args.max_steps} MPC steps; the model is "
                  "written anyway (check its held-out RMSE)", file=sys.stderr)
        model, data = result.model, result.data
        heldout = training.heldout_transitions(task, args.seed)
        rmse = training.one_step_rmse(model, heldout)
        metadata.update(
            data_source="online protocol on the analytic plant model (toast_controller.dynamics.analytic)",
            balanced=result.balanced, mpc_steps=result.mpc_steps, retrains=result.retrains,
            samples=len(data), test_rmse=result.final_fit.test_rmse, heldout_rmse=rmse,
            heldout="2000 transitions, state and action uniform in the task box, seed + 1000")
    else:
        spec_factory = resolve(described.model_spec)
        kwargs: dict = {"dt": args.dt}
        if hidden is not None:
            kwargs["hidden"] = hidden
        if args.history is not None:
            kwargs["history"] = args.history
        spec = spec_factory(**kwargs)
        data = _dataset(args.data, spec, "--data")
        validation = _dataset(validation_path, spec, "--validation") if validation_path is not None else None
        fit_cfg = training.FitConfig(epochs=args.epochs or 300)
        model, r = training.train_offline(spec, data, fit_cfg, args.seed, progress=progress,
                                          desc=f"{args.system} offline")
        print(f"offline fit: {len(data)} samples, {r.epochs_run} epochs (best {r.best_epoch}), test rmse {r.test_rmse}")
        metadata.update(data_source=f"offline dataset {args.data.name}", samples=len(data), test_rmse=r.test_rmse,
                        test_max_error=r.test_max_error)
        generator = training.dataset_generator(args.data)
        if generator is not None:
            metadata["data_command"] = generator
        rows = [(f"test split ({max(1, int(round(fit_cfg.test_fraction * len(data))))} of {len(data)})",
                 r.test_rmse, r.test_max_error)]
        if validation is not None:
            v_rmse, v_max = training.one_step_errors(model, validation)
            rows.append((f"validation ({len(validation)}, {validation_path.name})", v_rmse, v_max))
            metadata.update(validation_source=f"offline dataset {validation_path.name}", validation_samples=len(validation),
                            validation_rmse=v_rmse, validation_max_error=v_max,
                            validation_data_sha256=dataset_sha256(*validation.arrays()))
            v_generator = training.dataset_generator(validation_path)
            if v_generator is not None:
                metadata["validation_data_command"] = v_generator
        print(training.one_step_error_table(model.spec, rows))
    metadata["training_data_sha256"] = dataset_sha256(*data.arrays())
    metadata["state_names"] = list(model.spec.state_names)
    save_model(args.out, model, metadata)
    print(f"wrote {args.out} (+ {args.out.name}.json)")
    return 0


def _dataset(path: Path, spec, option: str):
    from toast_controller.training import DatasetError, load_transitions

    try:
        return load_transitions(path, spec)
    except DatasetError as exc:
        raise UsageError(f"{option}: {exc}") from None
