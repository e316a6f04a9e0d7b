"""Numbers of docs/vehicle_data.md: the paper's Table I (one-step RMSE and max error of vx, vy, r)
for vehicle models on protocol datasets, and the spectral radius of the zero-past Jacobian's
velocity block along validation drives.

  python tools/vehicle_protocol_report.py \
      --model old=scenarios/library/models/vehicle_mlp.pt \
      --model protocol=scenarios/library/models/vehicle_protocol_mlp.pt \
      --data validation=build/data/vehicle_protocol_validation.npz --jacobian validation

Table I's test split is the one the training run held out (its 30 %, from the model's sidecar);
here every model is evaluated on whole files (``--data NAME=FILE``), e.g. validation drives. The
Jacobian (`toast_controller.jacobians.linearise(model, x, u, past, history="zero_past")`, A[:3, :3]
= d(vx, vy, r)'/d(vx, vy, r) with the past held) is taken at every recorded state of each drive
of the ``--jacobian`` dataset.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _pairs(items: list[str], what: str) -> list[tuple[str, Path]]:
    out = []
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"vehicle_protocol_report: {what} {item!r}: expected NAME=FILE")
        if not Path(path).is_file():
            raise SystemExit(f"vehicle_protocol_report: {what} {item!r}: {path}: file not found")
        out.append((name, Path(path)))
    return out


def _transitions(path: Path, sel: np.ndarray | None = None):
    import torch

    from toast_controller.training import Transitions

    with np.load(path) as d:
        arrays = [d[k] if sel is None else d[k][sel] for k in ("x", "u", "x_next", "past")]
    return Transitions(*(torch.as_tensor(a, dtype=torch.float64) for a in arrays))


def _kinds(path: Path) -> dict[str, np.ndarray]:
    """Transition masks per maneuver kind: zig-zag, 40 km/h laps (cruise), sliding."""
    with np.load(path) as d:
        man = d["maneuver"]
        table = d["maneuvers"]
        kinds = d["maneuver_kind"] if "maneuver_kind" in d else np.asarray(["track"] * len(table))
    label = np.where(kinds == "slide", "slide", np.where(table[:, 3] > 0, "zig-zag", "cruise"))[man]
    return {k: label == k for k in ("zig-zag", "cruise", "slide") if np.any(label == k)}


def spectral_radii(model, path: Path) -> dict[str, np.ndarray]:
    """Per drive (label): the zero-past velocity block's spectral radius and dvx'/dvx at each sample."""
    from toast_controller.jacobians import linearise

    with np.load(path) as d:
        x, u, past, man = d["x"], d["u"], d["past"], d["maneuver"]
        labels = [str(s) for s in d["maneuver_label"]] if "maneuver_label" in d else [str(i) for i in range(man.max() + 1)]
    out = {}
    for i, label in enumerate(labels):
        idx = np.flatnonzero(man == i)
        rho, dvx = np.empty(len(idx)), np.empty(len(idx))
        for j, k in enumerate(idx):
            A = linearise(model, x[k], u[k], past[k], history="zero_past").A[:3, :3]
            rho[j] = np.abs(np.linalg.eigvals(A)).max()
            dvx[j] = A[0, 0]
        out[label] = np.stack([rho, dvx])
    return out


def main(argv: list[str] | None = None) -> int:
    import torch

    from toast_controller.model_file import load_model
    from toast_controller.training import one_step_errors

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", action="append", default=[], help="NAME=MODEL.pt (repeatable)")
    p.add_argument("--data", action="append", default=[], help="NAME=DATA.npz to evaluate on (repeatable)")
    p.add_argument("--by-kind", action="store_true", help="also split each data set by maneuver kind")
    p.add_argument("--jacobian", default=None, help="NAME of a --data set: spectral radii along its drives")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    models = [(n, load_model(path)) for n, path in _pairs(a.model, "--model")]
    datas = _pairs(a.data, "--data")
    if not models:
        raise SystemExit("vehicle_protocol_report: give at least one --model NAME=FILE")
    print("| model | sidecar test split: vx | vy | r (E_RMS / E_max) |")
    print("|---|---|---|---|")
    for name, m in models:
        md = m.metadata
        if "test_max_error" in md:
            cells = " | ".join(f"{md['test_rmse'][i]:.4f} / {md['test_max_error'][i]:.4f}" for i in range(3))
        else:
            cells = " | ".join(f"{md['test_rmse'][i]:.4f} / -" for i in range(3))
        print(f"| {name} | {cells} |")
    print()
    print("| model | data | N | vx [m/s] | vy [m/s] | r [rad/s] (E_RMS / E_max) |")
    print("|---|---|---|---|---|---|")
    for dname, path in datas:
        data = _transitions(path)
        for name, m in models:
            rmse, mx = one_step_errors(m, data)
            cells = " | ".join(f"{rmse[i]:.4f} / {mx[i]:.4f}" for i in range(3))
            print(f"| {name} | {dname} | {len(data)} | {cells} |")
        xs = data.x.numpy()
        base = np.sqrt(np.mean((data.x_next.numpy()[:, :3] - xs[:, :3]) ** 2, axis=0))
        print(f"| \"no change\" | {dname} | {len(data)} | " + " | ".join(f"{b:.4f} / -" for b in base) + " |")
        if a.by_kind:
            for kind, sel in _kinds(path).items():
                part = _transitions(path, sel)
                for name, m in models:
                    rmse, mx = one_step_errors(m, part)
                    cells = " | ".join(f"{rmse[i]:.4f} / {mx[i]:.4f}" for i in range(3))
                    print(f"| {name} | {dname}: {kind} | {len(part)} | {cells} |")
    if a.jacobian is not None:
        path = dict(datas).get(a.jacobian)
        if path is None:
            raise SystemExit(f"vehicle_protocol_report: --jacobian {a.jacobian}: not one of the --data names")
        print()
        print(f"Zero-past Jacobian along the drives of {path.name}: spectral radius of A[:3, :3] "
              "(median [p5, p95], max) and dvx'/dvx (median)")
        print()
        print("| model | drive | rho median [p5, p95] | rho max | dvx'/dvx median |")
        print("|---|---|---|---|---|")
        for name, m in models:
            radii = spectral_radii(m, path)
            pooled = np.concatenate(list(radii.values()), axis=1)
            for label, (rho, dvx) in list(radii.items()) + [("all", pooled)]:
                print(f"| {name} | {label} | {np.median(rho):.3f} [{np.percentile(rho, 5):.3f}, "
                      f"{np.percentile(rho, 95):.3f}] | {rho.max():.3f} | {np.median(dvx):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
