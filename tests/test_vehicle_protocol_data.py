"""The paper-protocol generator of the vehicle network's data (plant_models/vehicle_data.py, its command line tools/gen_vehicle_data.py --protocol paper).

Protects: every maneuver kind (zig-zag, 40 km/h laps, sliding on the flat pad, the validation drives)
runs and gives well-formed transitions that never cross a run; the sliding maneuver saturates the
tyres; a rollover ends its run cleanly and the maneuver goes on; one seed gives identical arrays;
the sensor-noise option changes the recorded states by the stated std and nothing else; bad
arguments exit 2 with a message; `toast train --validation` reports the validation errors.
Short maneuvers (seconds, not the protocol's 2 min) keep each test to a few seconds.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import tools.gen_vehicle_data as gen_cli
from plant_models import vehicle_data

ROOT = Path(__file__).resolve().parents[1]
G = 9.81

g = vehicle_data


def _check_well_formed(d: dict, history: int = 4) -> None:
    n = len(d["x"])
    assert d["x"].shape == (n, 6) and d["u"].shape == (n, 2) and d["x_next"].shape == (n, 6)
    assert d["past"].shape == (n, history - 1, 8) and d["aux"].shape == (n, len(g.AUX_OUTPUTS))
    for k in ("x", "u", "x_next", "past", "aux"):
        assert np.all(np.isfinite(d[k])), k
    seg = d["segment"]
    same = seg[1:] == seg[:-1]
    # inside a run, the next transition starts where this one ends, and its history holds this pair
    np.testing.assert_array_equal(d["x_next"][:-1][same], d["x"][1:][same])
    np.testing.assert_array_equal(d["past"][1:][same][:, 0, :6], d["x"][:-1][same])
    np.testing.assert_array_equal(d["past"][1:][same][:, 0, 6:], d["u"][:-1][same])
    assert np.all(np.abs(d["u"][:, 0]) <= 0.53 + 1e-12) and np.all(d["u"][:, 1] >= 0)


def test_each_maneuver_kind_runs() -> None:
    mans = g.paper_maneuvers(6.0, (0.6,))
    assert [m.kind for m in mans] == ["track"] * 4 + ["slide"]
    assert [m.direction for m in mans[:4]] == [1, -1, 1, -1] and mans[0].weave > 0 and mans[2].weave == 0
    d = g.generate_protocol(3, mans)
    _check_well_formed(d)
    periods = 60  # 6 s at 10 Hz per maneuver
    for i, m in enumerate(mans):
        sel = d["maneuver"] == i
        runs = len(np.unique(d["segment"][sel]))
        assert sel.sum() == periods - 3 * runs, m.label  # each run's first H-1 samples are history only
        vx = d["x"][sel, 0]
        if m.kind == "track" and m.weave > 0:
            assert 4.5 < vx.mean() < 7.5, (m.label, vx.mean())  # 20-25 km/h
        elif m.kind == "track":
            assert vx.max() > 9.0, (m.label, vx.max())  # heading for 40 km/h
    assert list(d["maneuver_kind"]) == [m.kind for m in mans]
    v = g.generate_protocol(3, g.validation_maneuvers(6.0), stream=1)
    _check_well_formed(v)
    assert list(v["maneuver_friction"]) == ["validation"] * 4
    assert sorted(set(v["maneuvers"][:, 0])) == [-1, 1]


def test_sliding_maneuver_reaches_the_friction_limit() -> None:
    for mu in (0.4, 0.7):
        d = g.generate_protocol(0, [g.Maneuver(1, 0.0, mu, 0.0, 30.0, kind="slide")])
        _check_well_formed(d)
        ay = np.abs(d["aux"][:, list(g.AUX_OUTPUTS).index("ay")])
        slip = np.abs(d["aux"][:, list(g.AUX_OUTPUTS).index("slip_angle_lr")])
        assert ay.max() > 0.95 * mu * G, (mu, ay.max() / (mu * G))
        assert np.mean(ay > 0.8 * mu * G) > 0.1, mu  # a good share of the time near the limit
        assert slip.max() > 0.1, (mu, slip.max())  # rear slip angle beyond the tyre's peak
        u = d["u"]
        assert np.any(u[:, 1] == 0.0) and np.any(u[:, 1] == g.SlideConfig().v_throttle)  # full brake and throttle
        assert np.abs(u[:, 0]).max() > 0.45  # steering towards lock
        assert d["x"][:, 0].min() >= g.V_STOP and d["x"][:, 0].max() < 17.0


def test_rollover_ends_the_run_cleanly() -> None:
    # sliding at mu 1.0 tips this SUV over within seconds: each rollover is one cut run
    d = g.generate_protocol(0, [g.Maneuver(1, 0.0, 1.0, 0.0, 30.0, kind="slide")])
    rollovers, fmu_errors, _ = d["cuts"][0]
    assert rollovers >= 1 and fmu_errors == 0
    _check_well_formed(d)
    runs = len(np.unique(d["segment"]))
    assert runs >= rollovers + 1
    assert len(d["x"]) == 300 - 3 * runs  # the maneuver still has its 30 s of periods
    roll = np.abs(d["aux"][:, list(g.AUX_OUTPUTS).index("roll")])
    assert roll.max() < 0.35  # nothing beyond the FMU's roll_limit
    last = np.r_[d["segment"][1:] != d["segment"][:-1], True]
    assert np.all(roll[last] <= g.ROLL_TRIM + 0.05)  # the tip-up is trimmed off a rolled-over run


def test_generation_is_deterministic() -> None:
    mans = [g.Maneuver(-1, 22 / 3.6, 0.5, 1.5, 5.0, speed_offset=0.7), g.Maneuver(1, 0.0, 0.5, 0.0, 8.0, kind="slide")]
    a = g.generate_protocol(7, mans, sensor_noise=g.SENSOR_NOISE_PRESETS["ins"])
    b = g.generate_protocol(7, mans, sensor_noise=g.SENSOR_NOISE_PRESETS["ins"])
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    c = g.generate_protocol(8, mans, sensor_noise=g.SENSOR_NOISE_PRESETS["ins"])
    assert not np.array_equal(a["u"][:20], c["u"][:20])


def test_sensor_noise_changes_only_the_recorded_states_by_the_stated_std() -> None:
    mans = g.paper_maneuvers(12.0, (0.5,))
    std = (0.05, 0.03, 0.01, 0.02, 0.02, 0.005)
    clean = g.generate_protocol(1, mans)
    noisy = g.generate_protocol(1, mans, sensor_noise=std)
    for k in clean:
        if k not in ("x", "x_next", "past", "sensor_noise_std"):
            np.testing.assert_array_equal(clean[k], noisy[k], err_msg=k)  # same driving, actions, diagnostics
    np.testing.assert_array_equal(clean["past"][..., 6:], noisy["past"][..., 6:])  # past actions untouched
    np.testing.assert_array_equal(noisy["sensor_noise_std"], std)
    _check_well_formed(noisy)  # the same noisy sample is the target of one step and the input of the next
    for key in ("x", "x_next"):
        e = noisy[key] - clean[key]
        assert np.all(np.abs(e.mean(axis=0)) < 0.15 * np.asarray(std)), key
        np.testing.assert_allclose(e.std(axis=0), std, rtol=0.1, err_msg=key)
    e = noisy["past"][..., :6] - clean["past"][..., :6]
    np.testing.assert_allclose(e.reshape(-1, 6).std(axis=0), std, rtol=0.1)


def test_sensor_noise_argument() -> None:
    assert g.parse_sensor_noise("off") == (0.0,) * 6
    assert g.parse_sensor_noise("ins") == g.SENSOR_NOISE_PRESETS["ins"]
    assert g.parse_sensor_noise("vx=0.02, r=0.001") == (0.02, 0.0, 0.001, 0.0, 0.0, 0.0)
    for bad in ("vx", "speed=0.1", "vx=abc", "vx=-1", "vx=nan", ""):
        with pytest.raises(g.DataSpecError):
            g.parse_sensor_noise(bad)


@pytest.mark.parametrize("argv, message", [
    (["--duration", "-1"], "bad arguments"),
    (["--duration", "0.3"], "bad arguments"),
    (["--history", "0"], "bad arguments"),
    (["--seed", "-2"], "bad arguments"),
    (["--steer-noise", "nan"], "bad arguments"),
    (["--speed-offset", "-1"], "bad arguments"),
    (["--validation-duration", "0"], "bad arguments"),
    (["--sensor-noise", "vx=oops"], "--sensor-noise"),
    (["--sensor-noise", "wind=0.1"], "--sensor-noise"),
    (["--validation-out", "OUT"], "must differ from --out"),
    (["--validation-out", "val.csv"], "must end in .npz"),
])
def test_bad_arguments_exit_2(argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "d.npz"
    argv = [str(out) if a == "OUT" else str(tmp_path / a) if a.endswith((".csv",)) else a for a in argv]
    assert gen_cli.main(["--protocol", "paper", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gen_vehicle_data: ") and message in err
    assert not out.exists()


def test_bad_arguments_exit_2_legacy_and_parser(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert gen_cli.main(["--out", str(tmp_path / "d.txt")]) == 2
    assert "must end in .npz" in capsys.readouterr().err
    assert gen_cli.main(["--out", str(tmp_path / "d.npz"), "--sensor-noise", "ins"]) == 2  # legacy protocol
    assert "belong to --protocol paper" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        gen_cli.main(["--protocol", "sideways", "--out", str(tmp_path / "d.npz")])
    assert exc.value.code == 2


def test_command_line_writes_training_and_validation_files(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out, val = tmp_path / "p.npz", tmp_path / "p_val.npz"
    assert gen_cli.main(["--protocol", "paper", "--seed", "2", "--duration", "1.0", "--out", str(out),
                   "--validation-out", str(val), "--sensor-noise", "ins", "--quiet"]) == 0
    assert "wrote" in capsys.readouterr().out
    with np.load(out) as d, np.load(val) as v:
        assert len(d["maneuvers"]) == 35 and len(v["maneuvers"]) == 4
        assert sorted(set(d["maneuvers"][:, 2].round(1))) == [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
        assert not bool(d["validation"]) and bool(v["validation"])
        assert float(d["dt"]) == 0.1 and int(d["history"]) == 4
        cmd = str(d["generator_command"])
        assert cmd.startswith("python tools/gen_vehicle_data.py --protocol paper --seed 2") and "--sensor-noise ins" in cmd
        np.testing.assert_array_equal(d["sensor_noise_std"], g.SENSOR_NOISE_PRESETS["ins"])


def test_train_reports_test_and_validation_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from scenarios import cli

    data, val = tmp_path / "d.npz", tmp_path / "v.npz"
    np.savez(data, **g.generate_protocol(0, g.paper_maneuvers(4.0, (0.5,))))
    np.savez(val, **g.generate_protocol(0, g.validation_maneuvers(4.0)[:2], stream=1))
    out = tmp_path / "m.pt"
    assert cli.main(["train", "vehicle", "--data", str(data), "--validation", str(val), "--seed", "0",
                     "--out", str(out), "--epochs", "2", "--hidden", "8,8", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "E_RMS / E_max" in printed and "validation (" in printed and "test split (" in printed
    meta = json.loads((tmp_path / "m.pt.json").read_text())["metadata"]
    for key in ("test_rmse", "test_max_error", "validation_rmse", "validation_max_error"):
        assert len(meta[key]) == 6 and all(math.isfinite(v) for v in meta[key]), key
        if key.endswith("max_error"):
            rmse = meta[key.replace("max_error", "rmse")]
            assert all(m >= r for m, r in zip(meta[key], rmse)), key
    assert meta["validation_samples"] > 0 and "--validation" in meta["command"]
    assert cli.main(["train", "vehicle", "--validation", str(val), "--out", str(tmp_path / "x.pt")]) == 2


def test_committed_protocol_models() -> None:
    """The two protocol models: the paper's architecture, their provenance and Table I metadata, and
    the finding of docs/vehicle_data.md -- the zero-past velocity block is unstable (spectral radius
    > 1) for the noise-free network and stable for the one trained with sensor noise."""
    import torch

    from toast_controller.jacobians import linearise
    from toast_controller.model_file import ModelExpectation, load_model

    expect = ModelExpectation(state_names=("vx", "vy", "r", "px", "py", "yaw"), action_names=("steer", "v_des"),
                              dt=0.1, history=4)
    models = {}
    for name, noise in (("vehicle_protocol_mlp", None), ("vehicle_protocol_noisy_mlp", "--sensor-noise ins")):
        model = load_model(ROOT / f"scenarios/library/models/{name}.pt", expect)
        md = model.metadata
        assert tuple(model.spec.hidden) == (64, 64, 64, 64)
        assert "--protocol paper --seed 0" in md["data_command"] and "--validation" in md["command"]
        assert (noise in md["data_command"]) if noise else ("--sensor-noise" not in md["data_command"])
        for key in ("test_rmse", "test_max_error", "validation_rmse", "validation_max_error"):
            assert len(md[key]) == 6, key
        assert md["samples"] > 40000 and md["validation_samples"] > 4000
        models[name] = model
    d = g.generate_protocol(5, g.validation_maneuvers(8.0)[1:2], stream=1)  # 8 s at 40 km/h, clockwise
    for name, model in models.items():
        rho = [np.abs(np.linalg.eigvals(linearise(model, torch.as_tensor(d["x"][k]), torch.as_tensor(d["u"][k]),
                                                  torch.as_tensor(d["past"][k]), history="zero_past").A[:3, :3])).max()
               for k in range(0, len(d["x"]), 5)]
        if name == "vehicle_protocol_mlp":
            assert np.median(rho) > 1.1, (name, np.median(rho))
        else:
            assert np.median(rho) < 1.0, (name, np.median(rho))
