"""Adding a plant takes its FMU folder, one plant module, its DBC messages and its scenario file:
a toy plant (tests/toy_plant/: a sled on ice) registered from this test runs through `toast run`
with the PD unit and, after `toast train` on exact transitions of its ODE, with the TOAST controller,
without a line of the project changed.

What it protects: the plant registry is the only place the engine, the scenario parser, the CAN
wiring, the controller builder and the training command learn about a plant (no dispatch on
plant names left), and a plant's FMU can be built from a folder outside fmu_src/.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from plant_models import registry

TOY = Path(__file__).resolve().parent / "toy_plant"
sys.path.insert(0, str(TOY))
import toy_sled  # noqa: E402  (the toy plant's module, as a newcomer would write it)


@pytest.fixture(scope="module")
def toy_plant():
    registry.register(toy_sled.PLANT)
    yield toy_sled.PLANT
    registry.unregister("toy_sled")


def _run(argv: list[str]) -> int:
    from scenarios.cli import main

    return main(argv)


def _topics(mcap: Path) -> set[str]:
    from mcap.reader import make_reader

    with open(mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    return {c.topic for cid, c in summary.channels.items() if counts.get(cid, 0) > 0}


def test_toy_plant_runs_through_toast_run_with_the_pd_unit(toy_plant, tmp_path):
    out = tmp_path / "pd"
    assert _run(["run", str(TOY / "toy_sled_hold.toml"), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"] == "toy_sled" and summary["success"]
    assert summary["can"]["crc_errors"] == summary["can"]["timeouts"] == 0
    assert set(summary["can"]["cycle_ms"]) == {"ToySledState", "ToySledCmd"}  # the plant's own DBC
    assert {"/can/decoded/ToySledState", "/can/decoded/ToySledCmd", "/plant/truth"} <= _topics(out / "run.mcap")
    frames = (out / "can.log").read_text().splitlines()
    assert len(frames) == summary["can"]["frames"] == 2 * 600
    assert any(" 210#" in line for line in frames)  # ToySledState, frame id 0x210 = 528


def _sled_transitions(n: int, seed: int, dt: float = 0.1, mass: float = 1.0, friction: float = 0.5):
    """Exact one-period transitions of the FMU's ODE (a zero-order-held push), for training."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-3, 3, n)])
    u = rng.uniform(-5, 5, (n, 1))
    a = friction / mass
    e = np.exp(-a * dt)
    v_inf = u[:, 0] / friction
    vel = v_inf + (x[:, 1] - v_inf) * e
    pos = x[:, 0] + v_inf * dt + (x[:, 1] - v_inf) * (1 - e) / a
    return x, u, np.column_stack([pos, vel])


def test_toy_plant_trains_and_runs_under_toast(toy_plant, tmp_path):
    x, u, x_next = _sled_transitions(3000, seed=0)
    data = tmp_path / "sled.npz"
    np.savez(data, x=x, u=u, x_next=x_next, dt=0.1)
    model = tmp_path / "sled.pt"
    assert _run(["train", "toy_sled", "--data", str(data), "--out", str(model), "--epochs", "60", "--quiet"]) == 0
    scenario = tmp_path / "toy_toast.toml"
    text = (TOY / "toy_sled_hold.toml").read_text().replace('kind = "pd"\nkp = [4.0, 3.0]',
                                                            f'kind = "toast"\nmodel = "{model}"')
    scenario.write_text(text)
    out = tmp_path / "toast"
    assert _run(["run", str(scenario), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == "toast" and summary["success"], summary["pass"]
    assert summary["events"].get("riccati_fallback", 0) == 0


def test_a_plant_needs_a_consistent_description():
    with pytest.raises(ValueError, match="paper_Q has 1 entries, expected 2"):
        toy_sled.PlantSpec(**{**toy_sled.PLANT.__dict__, "paper_Q": (1.0,)})
    with pytest.raises(ValueError, match="already registered"):
        registry.register(toy_sled.PlantSpec(**{**registry.plant("pendulum").__dict__}))
