"""The native controller's path imports no torch once the model's record file is cached.

Why it matters: a CAN node in the emulated vcan VM spends minutes on ``import torch``, and a user's
`toast run` with ``implementation = "native"`` spent most of its wall time on it. What is protected:
the record cache (one file per model content, byte-identical to a fresh export, never stale), the
torch-free reader of record files, the scenario check on the record file, and a whole native build
in a fresh interpreter without torch in ``sys.modules``.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from toast_controller.export.native_weights import (cached_weights, decode_records, encode_records, weights_spec,
                                                    write_weights)
from toast_controller.model_expectation import ModelFileError

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "scenarios" / "library" / "models" / "pendulum_mlp.pt"


def test_cached_record_equals_a_fresh_export_and_follows_the_content(tmp_path: Path) -> None:
    cached = cached_weights(MODEL, tmp_path / "cache")
    assert cached.read_bytes() == write_weights(MODEL, tmp_path / "fresh.bin").read_bytes()
    assert cached_weights(MODEL, tmp_path / "cache") == cached  # found, not rewritten
    other = tmp_path / "pendulum_mlp.pt"
    shutil.copy2(REPO / "scenarios" / "library" / "models" / "cartpole_mlp.pt", other)
    assert cached_weights(other, tmp_path / "cache").name != cached.name  # same stem, other content
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == sorted(
        [cached.name, cached_weights(other, tmp_path / "cache").name])  # no temporary files left


def test_missing_or_foreign_model_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="nope.pt: model file not readable"):
        cached_weights(tmp_path / "nope.pt", tmp_path)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="junk.pt: not a readable"):
        cached_weights(junk, tmp_path / "cache")
    assert not list((tmp_path / "cache").glob("*"))  # nothing half-written


def test_record_reader_round_trips_and_refuses_damage(tmp_path: Path) -> None:
    data = encode_records([("a", "int32", [1, -2]), ("b", "float64", [0.5]), ("c", "bytes", b"x,y")])
    rec = decode_records(data)
    assert rec["a"].tolist() == [1, -2] and rec["b"].tolist() == [0.5] and rec["c"] == b"x,y"
    with pytest.raises(ValueError, match="not a native record file"):
        decode_records(b"TOASTXX1" + data[8:], "f.bin")
    with pytest.raises(ValueError, match="runs past the end"):
        decode_records(data[:-2], "f.bin")
    with pytest.raises(ValueError, match="1 bytes after the last record"):
        decode_records(data + b"\0", "f.bin")
    spec = weights_spec(cached_weights(MODEL, tmp_path))
    assert (spec.state_names, spec.action_names, spec.dt, spec.history) == (("theta", "theta_dot"), ("u",), 0.1, 1)


def test_native_scenario_check_refuses_a_model_of_another_plant(tmp_path: Path) -> None:
    from scenarios import scenario_file
    from scenarios.errors import UsageError

    cartpole = REPO / "scenarios" / "library" / "models" / "cartpole_mlp.pt"
    with pytest.raises(UsageError, match=r"controller.model: .*state_names are \['x', 'x_dot', 'theta', "):
        scenario_file.load("pendulum_swingup_random_wind", check_controller=True,
                           overrides={"controller": {"implementation": "native", "model": str(cartpole)}})


def test_a_native_build_and_command_need_no_torch(tmp_path: Path) -> None:
    from toast_controller.native import model_weights

    model_weights(MODEL, tmp_path)  # warm the cache as the first (torch) run would
    script = textwrap.dedent("""
        import sys
        import numpy as np
        from scenarios import scenario_file
        from scenarios.engine import build_controller
        sc = scenario_file.load("pendulum_swingup_random_wind", check_controller=True,
                                overrides={"controller": {"implementation": "native"}})
        c = build_controller(sc, "toast", 3)
        c.reset(0.0, np.array([3.14, 0.0]))
        u = c.step(0.0, np.array([3.14, 0.0]))
        print(type(c).__name__, "torch" in sys.modules, np.isfinite(u).all())
    """)
    out = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == ["NativeController", "False", "True"], out.stdout


def test_an_unwritable_cache_without_the_model_falls_back_to_the_run_folder(tmp_path: Path, monkeypatch) -> None:
    """As in the VM, whose view of build/ is read-only: the record file goes to the run's folder."""
    import toast_controller.native as native

    blocker = tmp_path / "not_a_folder"
    blocker.write_bytes(b"")  # a cache below a file cannot be made, whoever runs the test
    monkeypatch.setattr(native, "WEIGHTS_CACHE", blocker / "weights")
    path = native.model_weights(MODEL, tmp_path / "run")
    assert path == tmp_path / "run" / "weights.bin"
    assert path.read_bytes() == write_weights(MODEL, tmp_path / "fresh.bin").read_bytes()


@pytest.mark.parametrize("scenario, extra, status", [
    ("pendulum_swingup_random_wind", [], 0),  # the README's first run, whole, plot included: a success
    # cut short, so no success (exit 1), but the whole command with its checks and plot
    ("cartpole_swingup_random_wind", ["--duration", "0.5", "--set", "pass.final_window=0.5"], 1),
    ("vehicle_lap_uniform", ["--duration", "0.5", "--set", "pass.final_window=0.5"], 1),
])
def test_toast_run_by_default_runs_c_and_imports_no_torch(tmp_path: Path, scenario: str, extra: list[str],
                                                          status: int) -> None:
    """`toast run S` without flags, as a user runs it: the C controller (summary.json says so) and
    the whole command, scenario checks and plot included, never imports torch (python -X importtime
    lists every module a process imports)."""
    import json

    from scenarios import scenario_file
    from toast_controller.native import model_weights

    model_weights(scenario_file.load(scenario).controller.model, tmp_path)  # the cache, as install.sh fills it
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "scenarios.cli", "run", scenario,
                          "--quiet", "--out", str(tmp_path / "run"), *extra],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == status, out.stderr[-3000:]
    imported = {line.split("|")[-1].strip() for line in out.stderr.splitlines() if line.startswith("import time:")}
    assert "scenarios.engine" in imported and "toast_controller.native" in imported
    assert not {m for m in imported if m == "torch" or m.startswith("torch.")}
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["implementation"] == "native" and summary["controller"] == "toast"
    assert (tmp_path / "run" / "plot.png").is_file()


def test_python_flag_runs_the_torch_unit(tmp_path: Path) -> None:
    """`--python` picks the torch reference unit, and the summary says so."""
    import json

    from scenarios.cli import main

    assert main(["run", "pendulum_swingup_random_wind", "--python", "--duration", "0.3", "--quiet",
                 "--set", "pass.final_window=0.3", "--out", str(tmp_path / "run")]) == 1  # too short to succeed
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["implementation"] == "python"
    assert main(["run", "pendulum_swingup_random_wind", "--python", "--native", "--out", str(tmp_path / "x")]) == 2


def test_a_plant_without_a_native_cost_defaults_to_the_torch_unit() -> None:
    """The default is the C controller only where the plant's cost exists in C."""
    import dataclasses

    from plant_models.registry import plant
    from toast_controller.native import native_supported

    assert all(native_supported(plant(p)) for p in ("pendulum", "cartpole", "vehicle"))
    assert not native_supported(dataclasses.replace(plant("pendulum"), running_cost="mymodule:my_cost"))


def test_toast_run_native_imports_no_torch(tmp_path: Path) -> None:
    """`toast run S --native` as a user runs it: the whole command, plot included, never imports
    torch (python -X importtime lists every module a process imports)."""
    from toast_controller.native import model_weights

    model_weights(MODEL, tmp_path)
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "scenarios.cli", "run", "pendulum_swingup_random_wind",
                          "--native", "--quiet", "--out", str(tmp_path / "run")],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    imported = {line.split("|")[-1].strip() for line in out.stderr.splitlines() if line.startswith("import time:")}
    assert "scenarios.engine" in imported and "toast_controller.native" in imported
    assert not {m for m in imported if m == "torch" or m.startswith("torch.")}
    assert (tmp_path / "run" / "summary.json").is_file() and (tmp_path / "run" / "plot.png").is_file()
