"""Scenario files: the library validates; malformed files give one line naming file and key, exit 2."""
from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from scenarios import scenario_file
from scenarios.errors import UsageError

GOOD = """
name = "t"
task = "swing_up"
duration = 2.0
[plant]
model = "pendulum"
[initial]
theta = 0.2
[controller]
kind = "pd"
kp = [20.0, 4.0]
[wind]
profile = "sinusoidal"
amplitude = 2.0
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def usage_error_line(path: Path, out: Path, timeout: float = 300) -> str:
    """`toast run FILE` as a user runs it: must exit 2 with exactly one line on stderr, no traceback."""
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", str(path), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


@pytest.mark.parametrize("name", scenario_file.library())
def test_library_scenarios_validate(name):
    path = scenario_file.LIBRARY / f"{name}.toml"
    sc = scenario_file.load(name)  # the trained models are committed: a missing one fails here
    assert sc.name == name and sc.path == path
    assert sc.controller.kind == "toast" and sc.controller.model.is_file()
    if sc.plant.model == "vehicle":  # no wind input; a race table with the paper's settings
        assert sc.wind.profile == "none" and sc.race is not None and sc.race.v_ref_kmh == 40.0
    else:
        assert sc.wind.profile in ("random", "sinusoidal", "dryden")


def test_library_covers_plants_tasks_and_winds():
    names = set(scenario_file.library())
    assert {"vehicle_lap_uniform", "vehicle_race_evaluation", "vehicle_race_validation"} <= names
    for plant in ("pendulum", "cartpole"):
        for task in ("swingup", "swingdown"):
            for wind in ("random", "sine"):
                assert f"{plant}_{task}_{wind}_wind" in names


def test_good_file_parses_with_defaults(tmp_path):
    sc = scenario_file.load(write(tmp_path, GOOD))
    assert sc.steps == 200 and sc.step == 0.01 and sc.seed == 0
    assert sc.can.interface == "virtual" and sc.can.coupling == "can"
    assert sc.can.signals["controller.theta"] == "PendulumState.theta"
    assert sc.supervision.timeout_cycles == 10 and sc.faults == ()
    assert sc.supervision.recovery_frames == 3


@pytest.mark.parametrize("edit, key, problem", [
    (("[wind]", "[wind]\ngust = 3.0"), "wind.gust", "unknown key"),
    (('duration = 2.0', 'duration = "long"'), "duration", "must be a number"),
    (('model = "pendulum"', 'model = "unicycle"'), "plant.model", "unknown plant 'unicycle'"),
    (('kind = "pd"', 'kind = "toast"\nmodel = "missing.pt"'), "controller.model", "not found"),
    (('kind = "pd"', 'kind = "toast"'), "controller.model", "needs a trained model file"),
    (('theta = 0.2', 'phi = 0.2'), "initial.phi", "not a state"),
    (('task = "swing_up"', 'task = "juggle"'), "task", "unknown task"),
    (('kp = [20.0, 4.0]', 'kp = [20.0]'), "controller.kp", "needs 2 gains"),
    (('amplitude = 2.0', 'amplitude = 2.0\n[[faults]]\nkind = "drop"\nmessage = "NoSuchFrame"'), "faults[0].message", "no message"),
    (('amplitude = 2.0', 'amplitude = 2.0\n[[faults]]\nkind = "drop"\nmessage = "PendulumState"\nstart = 1.0\nend = 0.5'), "faults[0].end", "window"),
    (('amplitude = 2.0', 'amplitude = 2.0\n[can.signals]\n"controller.theta" = "PendulumState.nope"'), 'can.signals.controller.theta', "no signal"),
    (('amplitude = 2.0', 'amplitude = 2.0\n[supervision]\ntimeout_cycles = 0'), "supervision.timeout_cycles", "must be 1..15"),
    (('amplitude = 2.0', 'amplitude = 2.0\n[supervision]\nrecovery_frames = 0'), "supervision.recovery_frames", "must be 1..1000"),
    (('duration = 2.0', 'duration = 2.005'), "duration", "whole number of steps"),
])
def test_malformed_file_names_file_key_and_problem(tmp_path, edit, key, problem):
    text = textwrap.dedent(GOOD).replace(*edit)
    path = write(tmp_path, text)
    with pytest.raises(UsageError) as exc:
        scenario_file.load(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: {key}: "), msg
    assert problem in msg and "\n" not in msg


@pytest.mark.parametrize("edit, key", [
    (("[wind]", "[wind]\ngust = 3.0"), "wind.gust"),
    (('duration = 2.0', 'duration = [2.0]'), "duration"),
    (('kind = "pd"', 'kind = "toast"\nmodel = "missing.pt"'), "controller.model"),
    (('model = "pendulum"', 'model = "unicycle"'), "plant.model"),
])
def test_toast_run_reports_bad_scenarios_in_one_line_with_exit_2(tmp_path, edit, key):
    path = write(tmp_path, textwrap.dedent(GOOD).replace(*edit))
    line = usage_error_line(path, tmp_path / "out", timeout=120)
    assert str(path) in line and f": {key}: " in line


def test_invalid_toml_and_unknown_scenario_name(tmp_path):
    path = write(tmp_path, "duration = = 1")
    with pytest.raises(UsageError, match=f"{path}: not valid TOML"):
        scenario_file.load(path)
    with pytest.raises(UsageError, match="no such scenario"):
        scenario_file.load("no_such_scenario_name")


def toast_scenario(tmp_path: Path, plant: str, model_file: str, extra: str = "") -> Path:
    """A minimal 1 s swing-up scenario for `plant` under TOAST on a library model file, plus `extra` TOML."""
    model = scenario_file.LIBRARY / "models" / model_file
    assert model.is_file()
    return write(tmp_path, textwrap.dedent(f"""
        task = "swing_up"
        duration = 1.0
        [plant]
        model = "{plant}"
        [controller]
        kind = "toast"
        model = "{model}"
    """) + extra)


def test_a_model_file_that_does_not_fit_the_plant_is_a_usage_error(tmp_path):
    """A cart-pole scenario pointing at the pendulum model: named file, key and mismatch, exit 2."""
    path = toast_scenario(tmp_path, "cartpole", "pendulum_mlp.pt")
    line = usage_error_line(path, tmp_path / "o")
    assert f"{path}: controller.model: " in line and "pendulum_mlp.pt" in line


@pytest.mark.parametrize("params, key", [
    ("foo = 1.0", "controller.parameters.foo"),
    ("[controller.parameters.smppi]\nsamples = 10", "controller.parameters.smppi.samples"),
    ('Q = "big"', "controller.parameters"),
])
def test_bad_controller_parameters_are_named(tmp_path, params, key):
    path = toast_scenario(tmp_path, "pendulum", "pendulum_mlp.pt", "[controller.parameters]\n" + params + "\n")
    line = usage_error_line(path, tmp_path / "o")
    assert f"{path}: {key}" in line, line


def test_a_partial_smppi_table_overrides_the_plants_own_settings(tmp_path):
    """A cart-pole scenario that sets only the sample count keeps the cart-pole's +-10 N bounds and
    noise, not the pendulum's +-2 N m defaults."""
    from plant_models.registry import plant
    from scenarios.controller_section import controller_config
    from toast_controller.unit import plant_smppi

    path = toast_scenario(tmp_path, "cartpole", "cartpole_mlp.pt", "[controller.parameters.smppi]\nnum_samples = 64\n")
    config = controller_config(scenario_file.load(path), "toast", seed=1)
    base = plant_smppi(plant("cartpole"))
    assert config.smppi.num_samples == 64
    assert config.smppi.action_max == base.action_max == (10.0,)
    assert config.smppi.noise_sigma == base.noise_sigma


@pytest.mark.parametrize("argv, expected", [
    (["--seed", "-5"], "toast run: error: --seed: must be >= 0, got -5"),
    (["--duration", "-1"], "toast run: error: --duration: must be a finite number > 0, got -1"),
    (["--duration", "nan"], "toast run: error: --duration: must be a finite number > 0, got nan"),
    (["--controller-fmu", "/no/such.fmu"], "toast run: error: --controller-fmu: /no/such.fmu: no such FMU file"),
])
def test_bad_run_options_name_the_option(tmp_path, capsys, argv, expected):
    """A bad command-line value is blamed on the option, not on the scenario file; exit 2, one line."""
    from scenarios.cli import main

    assert main(["run", "pendulum_swingup_random_wind", "--out", str(tmp_path / "o"), "--quiet", *argv]) == 2
    assert capsys.readouterr().err.strip() == expected
    assert not (tmp_path / "o").exists()


def test_set_overrides_any_key_and_bad_ones_name_the_key(tmp_path, capsys):
    """--set KEY=VALUE (a TOML value) replaces a scenario key; the run records it; a value of the
    wrong type is blamed on the scenario key it replaces, a malformed item on --set."""
    import json

    from scenarios.cli import main

    path = write(tmp_path, GOOD)
    out = tmp_path / "o"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--set", "duration=1.5",
                 "--set", "controller.kp=[10.0, 2.0]"]) in (0, 1)
    assert json.loads((out / "summary.json").read_text())["sim_time_s"] == 1.5
    capsys.readouterr()
    assert main(["run", str(path), "--out", str(tmp_path / "p"), "--quiet", "--set", "duration=soon"]) == 2
    assert capsys.readouterr().err.strip() == f"toast run: error: {path}: duration: must be a number, got a string"
    assert main(["run", str(path), "--out", str(tmp_path / "p"), "--quiet", "--set", "duration"]) == 2
    assert "--set 'duration': expected KEY=VALUE" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


def test_unknown_plant_parameter_is_named_by_its_key(tmp_path, capsys):
    """A parameter the FMU does not have: the error names file and key plant.parameters.<name> and
    lists the FMU's parameters; exit 2 before any output is written."""
    from scenarios.cli import main

    path = write(tmp_path, GOOD + "[plant.parameters]\nmass = 1.0\n")
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"toast run: error: {path}: plant.parameters.mass: the pendulum FMU has no parameter 'mass'"), err
    assert "theta0" in err and "\n" not in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("params, key, problem", [
    ("Q = [1.0, -0.1]", "controller.parameters.Q", "positive semi-definite"),
    ("R = [0.0]", "controller.parameters.R", "positive definite"),
    ("Q = [[1.0, 0.5], [0.0, 0.1]]", "controller.parameters.Q", "symmetric"),
    ("high_gain = [[30.0, 8.0, 1.0]]", "controller.parameters.high_gain", "1 x 2 finite numbers"),
])
def test_weights_and_gains_the_controller_cannot_use_are_refused_at_load(tmp_path, params, key, problem):
    """The Riccati equation needs Q >= 0 and R > 0 (symmetric); a fixed gain must be actions x
    states. Refused when the file is loaded, not at the run's first MPC update."""
    path = toast_scenario(tmp_path, "pendulum", "pendulum_mlp.pt", "[controller.parameters]\n" + params + "\n")
    with pytest.raises(UsageError, match=f"{re.escape(key)}: .*{problem}"):
        scenario_file.load(path)


def test_a_controller_override_is_checked_like_the_file(tmp_path):
    """--controller high_gain on a scenario without a high_gain matrix is a usage error before the run."""
    from scenarios.engine import run_scenario

    path = toast_scenario(tmp_path, "pendulum", "pendulum_mlp.pt")
    with pytest.raises(UsageError, match="--controller high_gain: .*high_gain"):
        run_scenario(path, controller="high_gain", out_dir=tmp_path / "o")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("extra, key, problem", [
    ("[plant.parameters]\nm = -1.0\n", "plant.parameters.m", "must be > 0"),
    ("[plant.parameters]\nmax_torque = -2.0\n", "plant.parameters.max_torque", "must be >= 0"),
    ('[[faults]]\nkind = "drop"\nmessage = "CartpoleCart"\n', "faults[0].message", "could never act"),
    ('[can.signals]\n"plant.theta" = "PendulumCmd.u"\n', "can.signals.plant.theta", "receives PendulumCmd"),
])
def test_plant_parameters_faults_and_wiring_are_checked_at_load(tmp_path, extra, key, problem):
    """What the engine used to find out when it opened the FMU or wired the bus is a load-time error."""
    with pytest.raises(UsageError, match=f"{re.escape(key)}: .*{problem}"):
        scenario_file.load(write(tmp_path, GOOD + extra))


_DROP = '[[faults]]\nkind = "drop"\nmessage = "PendulumState"\n'
_OVERRIDE = '[[faults]]\nkind = "override"\nmessage = "PendulumCmd"\nsignal = "u"\n'


@pytest.mark.parametrize("extra, key, problem", [
    (_DROP + "start = -0.5\nend = 1.0\n", "faults[0].start", "must be >= 0, got -0.5"),
    (_DROP + "start = 2.0\n", "faults[0].start", "not before the run's last step.*could never act"),
    (_DROP + "start = 1.995\n", "faults[0].start", "not before the run's last step.*could never act"),
    (_DROP + "start = 1.001\nend = 1.005\n", "faults[0].end", r"contains no step time .*next at 1.01 s"),
    (_OVERRIDE + "value = 50.0\n", "faults[0].value",
     r"50 cannot be encoded in PendulumCmd.u \(DBC range \[-10, 10\] N.m, the frame carries \[-32.768, 32.767\]"),
    (_OVERRIDE + "value = -1e9\n", "faults[0].value", "cannot be encoded"),
])
def test_faults_that_could_never_act_or_cannot_be_sent_are_refused_at_load(tmp_path, extra, key, problem):
    """Issue 13: these were accepted silently (start < 0 named `end`), and an override the frame
    cannot carry crashed the run in cantools' encoder with a traceback and no summary.json."""
    with pytest.raises(UsageError, match=f"{re.escape(key)}: .*{problem}"):
        scenario_file.load(write(tmp_path, GOOD + extra))


@pytest.mark.parametrize("extra", [
    _DROP + "start = 1.0\nend = 1.001\n",  # holds the step time 1.0
    _DROP + "start = 1.99\n",  # the last step
    _OVERRIDE + "value = 15.0\n",  # outside the DBC range, inside the frame's: the receiver's out_of_range
    _OVERRIDE + "value = -32.768\n",
])
def test_faults_that_act_at_least_once_are_accepted(tmp_path, extra):
    assert len(scenario_file.load(write(tmp_path, GOOD + extra)).faults) == 1


def test_an_override_the_frame_cannot_carry_is_a_usage_error_not_a_traceback(tmp_path):
    path = write(tmp_path, GOOD + _OVERRIDE + "value = 50.0\nstart = 0.5\nend = 0.6\n")
    line = usage_error_line(path, tmp_path / "out")
    assert f"{path}: faults[0].value: 50 cannot be encoded" in line, line
    assert not (tmp_path / "out").exists()
