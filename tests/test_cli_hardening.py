"""Files and the command line, hardened (issue 13): every way a user can get `toast run` wrong is one
line on stderr and exit 2, never a traceback; sizes have documented limits checked at load, before
anything large is allocated; a failing run leaves nothing in the temp folder; the run folder is
locked against a second run and holds no stale outputs of a previous one.

Most cases call ``scenarios.cli.main`` in this process (an uncaught exception fails the test, as a
traceback would fail the user); ``one_line_exit_2`` checks stderr is one line.
"""
from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from pathlib import Path

import pytest

from scenarios import scenario_file
from scenarios.errors import UsageError

REPO = Path(__file__).resolve().parents[1]

GOOD = textwrap.dedent("""
    name = "t"
    task = "swing_up"
    duration = 0.5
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
    final_window = 0.2
    """)


def write(tmp_path: Path, text: str | bytes, name: str = "s.toml") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def one_line_exit_2(capsys, argv: list[str]) -> str:
    """`toast run ARGV` in this process: exit 2, one line on stderr, nothing on stdout."""
    from scenarios.cli import main

    capsys.readouterr()
    rc = main(["run", *argv, "--quiet"])
    out, err = capsys.readouterr()
    assert rc == 2, (rc, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("toast run: error: "), err
    return lines[0]


# -- files that are not scenarios --------------------------------------------------------------
@pytest.mark.parametrize("content, problem", [
    (b"\xff\xfe\x00\x01\x80binary\x00\x00", "not UTF-8"),
    (GOOD.encode("utf-16"), "not UTF-8"),
    ("a = " + "[" * 100_000 + "]" * 100_000, "nested"),
    ("a = " + "{b = " * 20_000 + "1" + "}" * 20_000, "nested"),
])
def test_binary_and_deeply_nested_files_are_one_line(tmp_path, capsys, content, problem):
    path = write(tmp_path, content)
    with pytest.raises(UsageError, match=problem) as exc:
        scenario_file.load(path)
    assert str(exc.value).startswith(f"{path}: ") and "\n" not in str(exc.value)
    line = one_line_exit_2(capsys, [str(path), "--out", str(tmp_path / "o")])
    assert str(path) in line and problem in line


@pytest.mark.parametrize("content", ["duration = = 1", b"\xff\xfe\x00binary", "a = " + "[" * 100_000])
@pytest.mark.parametrize("option", [["--duration", "2"], ["--interface", "virtual"], ["--set", "seed=3"],
                                    ["--channel", "x"], ["--realtime"]])
def test_a_bad_file_with_an_option_override_is_one_line(tmp_path, capsys, content, option):
    """The overrides path (merge into the file's data) reads and parses the file the same way."""
    path = write(tmp_path, content)
    line = one_line_exit_2(capsys, [str(path), "--out", str(tmp_path / "o"), *option])
    assert str(path) in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("key", ['"\\n"', '"a\\u0000b"', '"tab\\there"', '"\\u2028"'])
def test_a_key_with_control_characters_is_named_in_one_line(tmp_path, capsys, key):
    """Found by the loader fuzz: a quoted key holding a newline made a two-line error."""
    path = write(tmp_path, GOOD.replace("theta = 0.2", f"theta = 0.2\n{key} = false"))
    with pytest.raises(UsageError) as exc:
        scenario_file.load(path)
    assert str(exc.value).isprintable() and str(exc.value).startswith(f"{path}: initial."), str(exc.value)
    one_line_exit_2(capsys, [str(path), "--out", str(tmp_path / "o")])


# -- values that overflow, absurd sizes -------------------------------------------------------
@pytest.mark.parametrize("edit, key", [
    (("duration = 0.5", "duration = 0.5\nstep = 5e-324"), "step"),
    (("duration = 0.5", "duration = 1e300"), "duration"),
    (("duration = 0.5", "duration = 1e6"), "duration"),
    (("duration = 0.5", "duration = 1000.0\nstep = 0.0001"), "duration"),  # 10 million steps
    (("duration = 0.5", "duration = 0.5\nstep = 1e300"), "step"),
    (("amplitude = 2.0", 'amplitude = 2.0\n[recorder]\nchunk_size = 100000000000000000000'), "recorder.chunk_size"),
    (("amplitude = 2.0", 'amplitude = 2.0\n[recorder]\nchunk_size = 1e20'), "recorder.chunk_size"),
    (('profile = "sinusoidal"\namplitude = 2.0', 'profile = "random"\nstd = 1.0\ncomponents = 100000000000'),
     "wind.components"),
])
def test_overflowing_and_absurd_sizes_are_refused_at_load_naming_the_key(tmp_path, capsys, edit, key):
    path = write(tmp_path, GOOD.replace(*edit))
    assert GOOD != path.read_text()
    with pytest.raises(UsageError) as exc:
        scenario_file.load(path)
    assert str(exc.value).startswith(f"{path}: {key}: "), str(exc.value)
    line = one_line_exit_2(capsys, [str(path), "--out", str(tmp_path / "o")])
    assert f": {key}: " in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("option, key", [(["--duration", "1e6"], "duration"), (["--duration", "1e300"], "duration"),
                                         (["--set", "step=5e-324"], "step"),
                                         (["--set", "wind.components=100000000000"], "wind")])
def test_absurd_sizes_from_options_are_refused_before_the_run(tmp_path, capsys, option, key):
    path = write(tmp_path, GOOD)
    line = one_line_exit_2(capsys, [str(path), "--out", str(tmp_path / "o"), *option])
    assert f": {key}" in line
    assert not (tmp_path / "o").exists()


def test_the_documented_limits_are_accepted(tmp_path):
    text = GOOD.replace("duration = 0.5", f"duration = {scenario_file.MAX_DURATION_S}\nstep = 0.01")
    text = text.replace('profile = "sinusoidal"\namplitude = 2.0',
                        f'profile = "random"\nstd = 1.0\ncomponents = {scenario_file.MAX_WIND_COMPONENTS}')
    text += f"[recorder]\nchunk_size = {scenario_file.MAX_CHUNK_SIZE}\n"
    sc = scenario_file.load(write(tmp_path, text))
    assert sc.steps <= scenario_file.MAX_STEPS and sc.wind.components == scenario_file.MAX_WIND_COMPONENTS
    sc = scenario_file.load(write(tmp_path, GOOD.replace("duration = 0.5", f"duration = 0.5\nstep = {scenario_file.MIN_STEP_S}")))
    assert sc.steps == 5000


MODEL = REPO / "scenarios" / "library" / "models" / "pendulum_mlp.pt"
TOAST = GOOD.replace('kind = "pd"\nkp = [20.0, 4.0]', f'kind = "toast"\nmodel = "{MODEL}"')


def test_a_non_positive_definite_R_is_refused_by_toast_run_at_load(tmp_path, capsys):
    path = write(tmp_path, TOAST + "[controller.parameters]\nR = [[-1.0]]\n")
    line = one_line_exit_2(capsys, [str(path), "--out", str(tmp_path / "o")])
    assert ": controller.parameters.R: " in line and "positive definite" in line
    assert not (tmp_path / "o").exists()  # refused at load: nothing ran


# -- --controller-fmu --------------------------------------------------------------------------
def _fake_controller_fmu(tmp_path: Path) -> Path:
    """An FMU zip that looks like a controller FMU (a gain_norm output) but has no TOAST resources:
    refused after it was unpacked."""
    from plant_models.registry import plant

    src = plant("pendulum").fmu(3)
    dst = tmp_path / "Fake.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                assert 'name="theta"' in text
                data = text.replace('name="theta"', 'name="gain_norm"', 1).encode()
            zout.writestr(item, data)
    return dst


@pytest.mark.parametrize("content", [b"not a zip file", b"PK\x03\x04 truncated", b""])
def test_a_controller_fmu_that_is_not_a_zip_is_one_line(tmp_path, capsys, content):
    fmu = write(tmp_path, content, "c.fmu")
    line = one_line_exit_2(capsys, [str(write(tmp_path, GOOD)), "--out", str(tmp_path / "o"),
                                    "--controller-fmu", str(fmu)])
    assert "--controller-fmu" in line and str(fmu.name) in line


def test_a_controller_fmu_folder_is_one_line(tmp_path, capsys):
    line = one_line_exit_2(capsys, [str(write(tmp_path, GOOD)), "--out", str(tmp_path / "o"),
                                    "--controller-fmu", str(tmp_path)])
    assert "--controller-fmu" in line


# -- nothing left in the temp folder -----------------------------------------------------------
@pytest.fixture
def fresh_tmp(tmp_path, monkeypatch) -> Path:
    """TMPDIR pointed at a fresh folder, for this process (tempfile caches it) and for subprocesses."""
    d = tmp_path / "TMPDIR"
    d.mkdir()
    monkeypatch.setenv("TMPDIR", str(d))
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


def test_a_refused_controller_fmu_leaves_nothing_in_the_temp_folder(tmp_path, capsys, fresh_tmp):
    fake = _fake_controller_fmu(tmp_path)
    line = one_line_exit_2(capsys, [str(write(tmp_path, TOAST)), "--out", str(tmp_path / "o"),
                                    "--controller-fmu", str(fake)])
    assert "not a TOAST controller FMU" in line
    assert list(fresh_tmp.iterdir()) == []


def test_a_run_that_cannot_write_its_folder_leaves_nothing_in_the_temp_folder(tmp_path, capsys, fresh_tmp,
                                                                               monkeypatch):
    """The recording cannot be opened (here: the MCAP writer refuses): one line, the FMU unpacked
    for the run is removed."""
    from scenarios.recording import recorder

    def refuse(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recorder.foxglove, "open_mcap", refuse)
    line = one_line_exit_2(capsys, [str(write(tmp_path, GOOD)), "--out", str(tmp_path / "o")])
    assert "--out" in line and "No space left on device" in line
    assert list(fresh_tmp.iterdir()) == []


def test_a_run_failing_before_the_loop_leaves_nothing_in_the_temp_folder(tmp_path, capsys, fresh_tmp, monkeypatch):
    """Anything between unpacking the plant FMU and the loop (here the scene) failing: the unpacked
    FMU is removed (the error itself is the program's, it propagates)."""
    from scenarios import engine

    def boom(*args, **kwargs):
        raise MemoryError("scene")

    monkeypatch.setattr(engine, "make_scene", boom)
    from scenarios.cli import main

    with pytest.raises(MemoryError):
        main(["run", str(write(tmp_path, GOOD)), "--out", str(tmp_path / "o"), "--quiet"])
    assert list(fresh_tmp.iterdir()) == []


# -- --out -------------------------------------------------------------------------------------
def _unwritable_dir(tmp_path: Path) -> Path:
    if os.geteuid() != 0:
        d = tmp_path / "ro"
        d.mkdir()
        d.chmod(0o555)
        return d
    d = Path("/sys/kernel")  # root writes anywhere but on a read-only or pseudo file system
    try:
        (d / "toast_probe").open("wb").close()
    except OSError:
        return d
    pytest.skip("no folder this user cannot write")


@pytest.mark.parametrize("where", ["file", "under_file", "unwritable", "under_unwritable", "proc", "proc_new", "sys"])
def test_a_bad_out_folder_is_one_line_naming_out(tmp_path, capsys, where):
    f = tmp_path / "afile"
    f.write_text("x")
    out = {"file": f, "under_file": f / "sub" / "dir", "unwritable": _unwritable_dir(tmp_path),
           "under_unwritable": _unwritable_dir(tmp_path) / "run", "proc": Path("/proc/self"),
           "proc_new": Path("/proc/toast_run"), "sys": Path("/sys/toast_run")}[where]
    line = one_line_exit_2(capsys, [str(write(tmp_path, GOOD)), "--out", str(out)])
    assert line.startswith(f"toast run: error: --out {out}: "), line
    assert f.read_text() == "x"


def test_out_problems_are_found_before_the_scenario_runs(tmp_path, capsys, fresh_tmp):
    f = tmp_path / "afile"
    f.write_text("x")
    line = one_line_exit_2(capsys, [str(write(tmp_path, GOOD)), "--out", str(f)])
    assert "--out" in line
    assert list(fresh_tmp.iterdir()) == []


def test_a_second_run_into_a_locked_folder_is_refused(tmp_path, capsys):
    """While a run holds DIR (flock on the folder), a second run into it is refused in one line and
    leaves the first run's files alone."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "run.mcap").write_bytes(b"first run writing")
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # what a running `toast run --out o` holds
        line = one_line_exit_2(capsys, [str(write(tmp_path, GOOD)), "--out", str(out)])
        assert f"--out {out}: " in line and "another run" in line
        assert (out / "run.mcap").read_bytes() == b"first run writing"
    finally:
        os.close(fd)
    from scenarios.cli import main

    assert main(["run", str(write(tmp_path, GOOD)), "--out", str(out), "--quiet"]) in (0, 1)  # unlocked: runs


def test_two_concurrent_runs_into_one_folder_one_is_refused_the_recording_is_whole(tmp_path):
    """Paced to wall-clock time (--realtime, 4 s) so the two runs overlap."""
    path = write(tmp_path, GOOD.replace("duration = 0.5", "duration = 4.0"))
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "scenarios.cli", "run", str(path), "--out", str(out), "--quiet", "--realtime"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
             for _ in range(2)]
    results = [(p.wait(timeout=300), *p.communicate()) for p in procs]
    codes = sorted(rc for rc, _, _ in results)
    assert codes[1] == 2 and codes[0] in (0, 1), results
    refused = next(err for rc, _, err in results if rc == 2)
    assert "another run" in refused and len(refused.strip().splitlines()) == 1, refused
    from mcap.reader import make_reader

    with open(out / "run.mcap", "rb") as fh:
        n = sum(1 for _ in make_reader(fh).iter_messages())
    assert n > 0
    assert json.loads((out / "summary.json").read_text())["steps"] == 400


def test_a_failed_run_leaves_no_stale_summary_or_plot(tmp_path, capsys, monkeypatch):
    """A run that fails after the recording starts must not leave the previous run's summary.json
    and plot.png beside its own run.mcap."""
    from scenarios.cli import main

    path = write(tmp_path, GOOD)
    out = tmp_path / "o"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) in (0, 1)
    assert (out / "summary.json").is_file() and (out / "plot.png").is_file()
    from scenarios import engine

    def boom(*args, **kwargs):
        raise RuntimeError("the plot broke")

    monkeypatch.setattr(engine.Engine, "_summary", boom)
    with pytest.raises(RuntimeError, match="the plot broke"):
        main(["run", str(path), "--out", str(out), "--quiet"])
    assert (out / "run.mcap").is_file()
    assert not (out / "summary.json").exists() and not (out / "plot.png").exists()


def test_a_failed_run_reports_on_stderr_with_exit_1(tmp_path, capsys, monkeypatch):
    """A unit failing during the run: exit 1, the reason on stderr (stdout stays for results)."""
    from scenarios import units
    from scenarios.cli import main

    def broken(self, t, x):
        raise ValueError("the controller broke")

    monkeypatch.setattr(units.PDController, "step", broken)
    capsys.readouterr()
    assert main(["run", str(write(tmp_path, GOOD)), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    out, err = capsys.readouterr()
    assert err.startswith("toast run: run failed: ") and "the controller broke" in err and out == "", (out, err)
    assert (tmp_path / "o" / "summary.json").is_file()  # the recording and summary of the failed run are kept
