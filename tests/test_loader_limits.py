"""Values that pass the loader must never crash the run (issue 25): every period, time, count and
size of a scenario file has a limit checked at load, so a hostile value is one line on stderr
naming the key, exit 2, no traceback and no output folder, never a ZeroDivisionError, an
OverflowError, a torch allocation or a C call that runs for years later.

Each case is a reproduction from the issue's probe round, through the real command line
(``scenarios.cli.main`` in this process, as tests/test_cli_hardening.py does; two of them in a
subprocess too, the way a user meets them).
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from scenarios import scenario_file
from scenarios.cli import main

REPO = Path(__file__).resolve().parents[1]
PD = textwrap.dedent("""
    name = "t"
    task = "swing_up"
    duration = 0.3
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
    [pass]
    final_window = 0.1
    """)
SMPPI = "pendulum_swingup_random_wind"  # a library scenario with the SMPPI controller (TOAST)
DIGITS_400 = "9" * 400
DIGITS_5000 = "9" * 5000
HEX_5000 = "0x" + "f" * 5000  # a TOML integer Python reads whatever its size (no int-string limit on hex)


def refused(capsys, argv: list[str], out: Path) -> str:
    """`toast run ARGV --out OUT`: exit 2, one line on stderr, nothing on stdout, no OUT folder."""
    capsys.readouterr()
    rc = main(["run", *argv, "--out", str(out), "--quiet"])
    stdout, err = capsys.readouterr()
    assert rc == 2, (rc, stdout, err[-2000:])
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err[-3000:]
    assert lines[0].startswith("toast run: error: ") and not stdout, err
    assert not out.exists(), "a refused run leaves no outputs"
    return lines[0]


@pytest.fixture
def pd_file(tmp_path: Path) -> Path:
    p = tmp_path / "pd.toml"
    p.write_text(PD)
    return p


# -- item 1: values that passed the loader and crashed the run ---------------------------------
@pytest.mark.parametrize("setting, key, problem", [
    ("recorder.scene_period=1e-300", "recorder.scene_period", "must be one step (0.01 s) .. 3600 s"),  # ZeroDivisionError
    ("recorder.scene_period=1e308", "recorder.scene_period", "must be one step"),  # OverflowError
    ("recorder.flush_period=1e308", "recorder.flush_period", "must be one step"),
    ("recorder.flush_period=5e-324", "recorder.flush_period", "must be one step"),
    ('faults=[{kind="drop",message="PendulumState",start=1e308}]', "faults[0].start", "never act"),  # OverflowError
    ('faults=[{kind="delay",message="PendulumState",delay=1e308}]', "faults[0].delay", "must be 0 .. 3600 s"),
    (f"supervision.timeout_cycles={DIGITS_400}", "supervision.timeout_cycles", "an integer of 400 digits is out of range"),
    ("supervision.hold_s=1e308", "supervision.hold_s", "must be 0 .. 3600 s"),
    # not crashes but runs that failed at their first step on a NaN plant state (exit 1): refused at load now
    ("wind.amplitude=1e308", "wind.amplitude", "must be within +-100 m/s"),
    ("wind.mean=-1e308", "wind.mean", "must be within +-100 m/s"),
    ("wind.frequency=1e308", "wind.frequency", "must be within +-50 Hz (half the step rate)"),
    ('wind={profile="random",std=1.0,band=[0.1,1e308]}', "wind.band", "must be within +-50 Hz"),
    ('wind={profile="dryden",scale=1e308}', "wind.scale", "must be within +-100"),
    ('wind={profile="dryden",windspeed_20ft=1e308}', "wind.windspeed_20ft", "must be within +-100 m/s"),
])
def test_values_that_crashed_the_run_are_refused_at_load(capsys, tmp_path, pd_file, setting, key, problem):
    line = refused(capsys, [str(pd_file), "--set", setting], tmp_path / "o")
    assert f"{pd_file}: {key}: " in line and problem in line, line


# -- item 2: integers past Python's int-string limit -------------------------------------------
@pytest.mark.parametrize("value, named", [(DIGITS_5000, "--set seed: an integer of more than 4300 digits"),
                                          (HEX_5000, ": seed: an integer of 6021 digits is out of range"),
                                          ("-" + DIGITS_5000, "--set seed: an integer of more than 4300 digits")])
def test_integers_of_thousands_of_digits_in_set_are_one_line(capsys, tmp_path, pd_file, value, named):
    line = refused(capsys, [str(pd_file), "--set", f"seed={value}"], tmp_path / "o")
    assert named in line, line


@pytest.mark.parametrize("text", [f"seed = {DIGITS_5000}", f"seed = {HEX_5000}", f"seed = 0b{'1' * 20000}",
                                  f"[recorder]\nchunk_size = {DIGITS_5000}"])
def test_integers_of_thousands_of_digits_in_a_file_are_one_line(capsys, tmp_path, text):
    path = tmp_path / "big.toml"
    path.write_text(PD.replace('name = "t"', f'name = "t"\n{text}'))
    line = refused(capsys, [str(path)], tmp_path / "o")
    assert f"{path}: " in line and ("digits" in line), line
    if text.startswith("seed = 9"):  # the parser cannot say where; the loader finds the line
        assert f"{path}: line 3: an integer of more than 4300 digits" in line, line


def test_an_integer_beyond_64_bits_anywhere_names_its_key(capsys, tmp_path, pd_file):
    line = refused(capsys, [str(pd_file), "--set", f"controller.kp=[1.0, {HEX_5000}]"], tmp_path / "o")
    assert ": controller.kp[1]: an integer of 6021 digits" in line, line


# -- items 3 and 4: SMPPI's sizes --------------------------------------------------------------
@pytest.mark.parametrize("native", [False, True], ids=["torch", "native"])
@pytest.mark.parametrize("settings, key, problem", [
    (["num_samples=1000000000"], "controller.parameters.smppi.num_samples",
     "must be 1..1000000, got 1000000000"),  # a 60 GB torch allocation; with --native a NativeError traceback
    (["num_samples=4294968296"], "controller.parameters.smppi.num_samples",
     "must be 1..1000000, got 4294968296"),  # the C controller ran 1000 samples (int32), metadata said 4294968296
    (["horizon=1001"], "controller.parameters.smppi.horizon", "must be 1..1000, got 1001"),
    (["num_samples=1000000", "horizon=1000"], "controller.parameters.smppi",  # each within its limit
     "num_samples = 1000000 over horizon = 1000 needs about 52.7 GiB, more than 2 GiB"),
])
def test_smppi_sizes_are_refused_at_load(capsys, tmp_path, native, settings, key, problem):
    argv = [SMPPI, "--duration", "0.2", "--set", "pass.final_window=0.1"]
    for s in settings:
        argv += ["--set", f"controller.parameters.smppi.{s}"]
    line = refused(capsys, argv + (["--native"] if native else []), tmp_path / "o")
    assert f": {key}: " in line and problem in line, line


def test_smppi_memory_estimate_is_the_documented_formula():
    from scenarios.controller_section import MAX_SMPPI_BYTES, smppi_bytes

    # the pendulum's model: n = 2, m = 1, history 1, widths 4 features + 32 + 32 + 2 predicted
    assert smppi_bytes(1000, 15, 2, 1, 1, 70) == 8 * 1000 * (15 * (4 + 3) + 70)
    assert smppi_bytes(1_000_000, 15, 2, 1, 1, 70) < MAX_SMPPI_BYTES < smppi_bytes(1_000_000, 1000, 2, 1, 1, 70)


# -- item 5: internal_step ---------------------------------------------------------------------
@pytest.mark.parametrize("settings, key, problem", [
    (["plant.parameters.internal_step=1e-10"], "plant.parameters.internal_step", "must be >= 1e-06"),  # 12.5 s a step
    (["plant.parameters.internal_step=1.01e-11"], "plant.parameters.internal_step", "must be >= 1e-06"),
    (["plant.parameters.internal_step=1e-6", "step=0.2", "duration=0.4"], "plant.parameters.internal_step",
     "is 200000 sub-steps, more than 100000"),
    (["step=200.0", "duration=400.0", "pass.final_window=200.0"], "step",
     "internal_step = 0.001 s is 200000 sub-steps"),  # the FMU's default internal step, a long step
])
def test_internal_step_keeps_a_steps_substeps_bounded(capsys, tmp_path, pd_file, settings, key, problem):
    argv = [str(pd_file)]
    for s in settings:
        argv += ["--set", s]
    line = refused(capsys, argv, tmp_path / "o")
    assert f"{pd_file}: {key}: " in line and problem in line, line


# -- item 12: the supervision timeout below the E2E counter's range ----------------------------
@pytest.mark.parametrize("cycles", [16, 20, 0])
def test_timeout_cycles_beyond_the_counter_range_is_refused(capsys, tmp_path, pd_file, cycles):
    line = refused(capsys, [str(pd_file), "--set", f"supervision.timeout_cycles={cycles}"], tmp_path / "o")
    assert f"{pd_file}: supervision.timeout_cycles: must be 1..15" in line, line


@pytest.mark.parametrize("dropped", [14, 15, 16, 17])
def test_at_the_largest_timeout_a_counter_wrapping_gap_times_out(capsys, tmp_path, pd_file, dropped):
    """With timeout_cycles = 20, dropping 16 frames made the next frame look like counter + 1: used
    at once, no event. At the limit (15) every gap that can wrap the 4-bit counter times out first."""
    out = tmp_path / "o"
    end = round(0.3 + dropped * 0.01, 4)
    rc = main(["run", str(pd_file), "--out", str(out), "--quiet", "--set", "duration=1.0",
               "--set", "supervision.timeout_cycles=15",
               "--set", f'faults=[{{kind="drop",message="PendulumState",start=0.3,end={end}}}]'])
    assert rc in (0, 1)
    events = json.loads((out / "summary.json").read_text())["events"]
    assert events.get("timeout") == 1 and events.get("recovered") == 1, events


# -- the same in a real process ----------------------------------------------------------------
@pytest.mark.parametrize("setting", ["recorder.scene_period=1e-300", f"seed={DIGITS_5000}"])
def test_in_a_subprocess_one_line_exit_2(tmp_path, pd_file, setting):
    out = tmp_path / "o"
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "run", str(pd_file), "--out", str(out), "--quiet",
                           "--set", setting], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert not out.exists()


def test_the_limits_themselves_are_accepted(pd_file):
    """The edges of the new limits load: one-step periods, an hour, timeout_cycles 15, the FMU's minimum
    internal step at a 10 ms step (10^4 sub-steps)."""
    over = {"recorder": {"scene_period": 0.01, "flush_period": 3600.0},
            "supervision": {"timeout_cycles": 15, "hold_s": 3600.0},
            "plant": {"parameters": {"internal_step": 1e-6}},
            "faults": [{"kind": "delay", "message": "PendulumState", "delay": 3600.0}]}
    sc = scenario_file.load(pd_file, overrides=over)
    assert sc.supervision.timeout_cycles == scenario_file.MAX_TIMEOUT_CYCLES == 15
    assert sc.recorder.scene_period == 0.01 and sc.plant.parameters["internal_step"] == 1e-6


def test_smppi_config_itself_refuses_counts_past_the_limits():
    """Every path to SMPPI (the loader, the Python controller FMU's parameters, a script) meets the limit
    in SMPPIConfig, before torch or C sizes a buffer from it."""
    from toast_controller.config import MAX_HORIZON, MAX_NUM_SAMPLES, SMPPIConfig

    assert SMPPIConfig(num_samples=MAX_NUM_SAMPLES, horizon=MAX_HORIZON).num_samples == 10**6
    with pytest.raises(ValueError, match="SMPPIConfig.num_samples must be at most 1000000, got 4294968296"):
        SMPPIConfig(num_samples=4294968296)
    with pytest.raises(ValueError, match="SMPPIConfig.horizon must be at most 1000, got 1001"):
        SMPPIConfig(horizon=1001)


@pytest.mark.parametrize("key, value, problem", [
    ("laps", 2**63 - 1, "laps must be an integer 1..1000"),
    ("v_ref_kmh", 1e308, "at most 400 km/h"),
    ("start_speed", 1e308, "at most 111.1 m/s"),
    ("departure_offset", 1e308, "at most 100"),
])
def test_race_counts_and_speeds_have_limits(capsys, tmp_path, key, value, problem):
    """Accepted before: a lap count of 2**63 - 1, a reference speed of 1e308 km/h."""
    line = refused(capsys, ["vehicle_race_evaluation", "--set", f"race.{key}={value!r}"], tmp_path / "o")
    assert f": race.{key}: " in line and problem in line, line


def test_dt_mpc_of_1e308_is_one_line(capsys, tmp_path):
    """Found by the extended fuzz: dt_mpc = 1e308 overflowed ControllerConfig's dt_mpc / dt_feedback
    ratio (OverflowError traceback)."""
    line = refused(capsys, [SMPPI, "--duration", "0.2", "--set", "pass.final_window=0.1",
                            "--set", "controller.parameters.dt_mpc=1e308"], tmp_path / "o")
    assert ": controller.parameters: ControllerConfig.dt_mpc must be a positive number of seconds, at most 3600" in line
