"""Why TOAST's pendulum gain barely varies (issue 12, item 5): the LQR gain of the linearised model
as a function of the operating point, for the paper's Q and R and for other R, on the shipped
network and on the analytic pendulum; and the closed-form continuous-time gain that explains it.

    python3 -m tools.gain_analysis --out docs/gain_analysis   # gain_analysis.json + gain_vs_theta.png

The TOAST gain at an operating point (theta, theta_dot = 0, u = 0) is the discrete LQR gain of the
model's one-step Jacobians (dt1 = 0.1 s) after the rate conversion to dt2 = 0.01 s (paper Eq. 7),
exactly as toast_controller.feedback.ToastFeedback computes it each MPC period.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def gain_at(model, theta: float, Q, R) -> dict:
    import numpy as np

    from toast_controller.feedback import rate_convert
    from toast_controller.jacobians import linearise
    from toast_controller.riccati import lqr_gain

    lin = linearise(model, np.array([theta, 0.0]), np.array([0.0]))
    A2, B2 = rate_convert(lin.A, lin.B, 0.01, 0.1)
    res = lqr_gain(A2, B2, np.asarray(Q), np.asarray(R))
    eig = np.linalg.eigvals(lin.A)
    return {"theta": theta, "K": res.K.reshape(-1).tolist() if res.ok else None, "ok": res.ok,
            "A": lin.A.tolist(), "B": lin.B.reshape(-1).tolist(),
            "open_loop_eig_abs_max": float(np.max(np.abs(eig)))}


def continuous_gain(a: float, b: float, q1: float, q2: float, r: float) -> tuple[float, float]:
    """LQR gain of x_dot = [[0, 1], [a, 0]] x + [0, b] u with Q = diag(q1, q2), R = r, in closed form
    (the (1,1) and (2,2) entries of the continuous Riccati equation): k1 = (a + sqrt(a^2 + b^2 q1 / r)) / b,
    k2 = sqrt(q2 / r + 2 k1 / b). For the pendulum a = 3g/(2l) cos(theta), b = 3/(m l^2)."""
    k1 = (a + math.sqrt(a * a + b * b * q1 / r)) / b
    return k1, math.sqrt(q2 / r + 2.0 * k1 / b)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m tools.gain_analysis", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="folder for gain_analysis.json and gain_vs_theta.png")
    ap.add_argument("--model", type=Path, help="pendulum model file (default: the shipped pendulum_mlp.pt)")
    args = ap.parse_args(argv)
    from scenarios.math_threads import limit_math_threads

    limit_math_threads()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    from plant_models.registry import plant
    from scenarios.scenario_file import LIBRARY
    from toast_controller.dynamics.analytic import PendulumDynamics
    from toast_controller.model_file import load_model

    torch.set_num_threads(1)
    spec = plant("pendulum")
    Q, R = np.diag(spec.paper_Q), np.diag(spec.paper_R)
    net = load_model(args.model or LIBRARY / "models" / "pendulum_mlp.pt", dtype=torch.float64)
    analytic = PendulumDynamics(dt=0.1, substeps=10)
    thetas = np.linspace(-math.pi, math.pi, 73)
    out: dict = {"Q": Q.tolist(), "R": R.tolist(), "theta": thetas.tolist(), "curves": {}}
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, model in (("network", net), ("analytic", analytic)):
        for scale in (1.0, 10.0, 100.0):
            rows = [gain_at(model, float(th), Q, R * scale) for th in thetas]
            k = np.array([r["K"] if r["ok"] else [np.nan, np.nan] for r in rows])
            key = f"{name}, R x {scale:g}"
            out["curves"][key] = {"k_theta": k[:, 0].tolist(), "k_theta_dot": k[:, 1].tolist(),
                                  "fallbacks": int(sum(not r["ok"] for r in rows))}
            style = "-" if name == "network" else "--"
            axes[0].plot(thetas, k[:, 0], style, label=key)
            axes[1].plot(thetas, k[:, 1], style, label=key)
    # the continuous-time closed form at the paper's weights, per unit of the rate-converted step
    b, q1, q2, r = 3.0, float(Q[0, 0]), float(Q[1, 1]), float(R[0, 0])
    closed = [(a, *continuous_gain(a, b, q1, q2, r)) for a in (15.0, 0.0, -15.0)]
    out["closed_form"] = [{"a": a, "k_theta": k1, "k_theta_dot": k2} for a, k1, k2 in closed]
    for ax, label in zip(axes, ("k_theta", "k_theta_dot")):
        ax.set_xlabel("theta of the operating point [rad] (0 = upright)")
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("TOAST's pendulum gain at (theta, 0, u = 0): the paper's Q = diag(1, 0.1), R = 0.001 and larger R",
                 fontsize=9)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "gain_vs_theta.png", dpi=110, metadata={"Software": None})
    (args.out / "gain_analysis.json").write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    for key, c in out["curves"].items():
        kt = np.array(c["k_theta"], dtype=float)
        print(f"{key:24s} k_theta {np.nanmin(kt):8.3f} .. {np.nanmax(kt):8.3f}  (max/min {np.nanmax(kt) / np.nanmin(kt):6.2f}), "
              f"upright {kt[36]:.3f}, hanging {kt[0]:.3f}, fallbacks {c['fallbacks']}")
    for a, k1, k2 in closed:
        print(f"closed form (continuous time), a = {a:+.0f}: k_theta = {k1:.2f}, k_theta_dot = {k2:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
