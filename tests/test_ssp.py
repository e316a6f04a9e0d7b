"""The SIL rig as an SSP 1.0 package (issue 29): `toast ssp export`, the package's contents valid
against the SSP 1.0 XSDs (FMPy's copies), `toast run RIG.ssp`, and malformed packages refused as
one line with exit 2.

Protects: the export carries the plant and native controller FMUs, their connections, the
experiment and the scenario's values as parameter sets; our engine runs the package with the bound
values (an edited .ssv changes the run); every malformed package named in the issue is one line."""
from __future__ import annotations

import io
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from scenarios.ssp import schema, ssd, ssv
from scenarios.ssp.export import export

REPO = Path(__file__).resolve().parents[1]
SCENARIO = "pendulum_swingup_random_wind"
CALM = {"wind": {"profile": "none"}}


@pytest.fixture(scope="module")
def rig(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ssp") / "pendulum.ssp"
    export(SCENARIO, out, fmi_version=2, overrides=dict(CALM))
    return out


def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as zf:
        return {n: zf.read(n) for n in zf.namelist()}


def _toast(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_export_holds_the_rig_and_is_valid_ssp_1_0(rig: Path) -> None:
    m = _members(rig)
    assert {"SystemStructure.ssd", "resources/Pendulum.fmu", "resources/ToastControllerNative.fmu",
            "resources/plant.ssv", "resources/controller.ssv", "resources/wind.ssv",
            f"extra/org.toast-sil.rig/{SCENARIO}.toml", "extra/org.toast-sil.rig/toast.dbc",
            "extra/org.toast-sil.rig/rig.json", "extra/org.toast-sil.rig/model/pendulum_mlp.pt"} <= set(m)
    assert all(not n.startswith("/") and "\\" not in n for n in m)
    assert schema.problems(m["SystemStructure.ssd"], "ssd") == []
    for name in ("resources/plant.ssv", "resources/controller.ssv", "resources/wind.ssv"):
        assert schema.problems(m[name], "ssv") == [], name
    s = ssd.parse(m["SystemStructure.ssd"])
    assert [c.name for c in s.components] == ["plant", "controller"]
    assert {(c.start_element, c.start_connector, c.end_element, c.end_connector) for c in s.connections} == {
        ("plant", "theta", "controller", "theta"), ("plant", "theta_dot", "controller", "theta_dot"),
        ("controller", "u", "plant", "u")}
    assert (s.start_time, s.stop_time, s.step_size) == (0.0, 12.0, 0.01)
    plant = ssv.parse(m["resources/plant.ssv"], "plant.ssv").values
    assert plant["theta0"] == 3.14159 and plant["theta_dot0"] == 0.0  # the scenario's initial state
    ctrl = ssv.parse(m["resources/controller.ssv"], "controller.ssv").values
    assert ctrl["feedback"] == "toast" and ctrl["target"] == "up" and isinstance(ctrl["seed"], int)
    meta = json.loads(m["extra/org.toast-sil.rig/rig.json"])
    assert meta["fmi_version"] == 2 and meta["coupling"] == "direct"
    # the FMUs are FMI 2.0 and the controller is the native one (no Python needed by the importer)
    assert b'fmiVersion="2.0"' in zipfile.ZipFile(io.BytesIO(m["resources/ToastControllerNative.fmu"])).read(
        "modelDescription.xml")


def test_schema_check_is_not_vacuous(rig: Path) -> None:
    bad = _members(rig)["SystemStructure.ssd"].replace(b'kind="input"', b'kind="sideways"', 1)
    assert schema.problems(bad, "ssd")


def test_export_is_deterministic(rig: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.ssp"
    export(SCENARIO, again, fmi_version=2, overrides=dict(CALM))
    a, b = _members(again), _members(rig)
    assert a.keys() == b.keys()
    # every member the export writes is the same bytes (the controller FMU comes from its own build)
    assert [n for n in a if a[n] != b[n]] in ([], ["resources/ToastControllerNative.fmu"])


def test_toast_run_ssp_swings_up_and_applies_the_bindings(rig: Path, tmp_path: Path) -> None:
    from scenarios.engine import run_scenario
    from scenarios.ssp.rig_run import prepare

    prep = prepare(rig, overrides={"duration": 3.0})
    try:
        res = run_scenario(prep.scenario, out_dir=tmp_path / "a", overrides=prep.overrides, progress=False,
                           controller_factory=prep.controller_factory, fmu_path=prep.plant_fmu, plot=False)
    finally:
        prep.close()
    assert res.summary["can"]["coupling"] == "direct"
    assert abs(res.states[0, 0] - 3.14159) < 1e-12  # started hanging: the package's initial state
    # an edited plant.ssv changes the run: the bound initial angle wins over the scenario's
    edited = tmp_path / "edited.ssp"
    with zipfile.ZipFile(rig) as src, zipfile.ZipFile(edited, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "resources/plant.ssv":
                data = data.replace(b'value="3.14159"', b'value="3.0"')
            dst.writestr(info, data)
    prep = prepare(edited, overrides={"duration": 3.0})
    try:
        res2 = run_scenario(prep.scenario, out_dir=tmp_path / "b", overrides=prep.overrides, progress=False,
                            controller_factory=prep.controller_factory, fmu_path=prep.plant_fmu, plot=False)
    finally:
        prep.close()
    assert res2.states[0, 0] == 3.0


def test_toast_run_ssp_command_line(rig: Path, tmp_path: Path) -> None:
    r = _toast("run", str(rig), "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.splitlines()[0])
    assert summary["success"] is True and summary["sim_time_s"] == 12.0
    r = _toast("run", str(rig), "--controller", "pd", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "brings its own controller" in r.stderr


def _rewrite(rig: Path, out: Path, change: dict[str, bytes | None]) -> Path:
    """A copy of the package with members replaced (bytes) or dropped (None)."""
    with zipfile.ZipFile(rig) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if info.filename in change:
                if change[info.filename] is not None:
                    dst.writestr(info.filename, change[info.filename])
                continue
            dst.writestr(info, src.read(info))
    return out


def _malformed(rig: Path, tmp_path: Path) -> dict[str, tuple[Path, str]]:
    m = _members(rig)
    ssd_text, plant_ssv = m["SystemStructure.ssd"], m["resources/plant.ssv"]
    not_zip = tmp_path / "not_zip.ssp"
    not_zip.write_text("hello")
    return {
        "not a ZIP": (not_zip, "not a ZIP archive"),
        "no SSD": (_rewrite(rig, tmp_path / "no_ssd.ssp", {"SystemStructure.ssd": None}), "no SystemStructure.ssd"),
        "missing port": (_rewrite(rig, tmp_path / "port.ssp", {"SystemStructure.ssd": ssd_text.replace(
            b'endElement="plant" endConnector="u"', b'endElement="plant" endConnector="torque"')}),
            "has no connector 'torque'"),
        "missing FMU": (_rewrite(rig, tmp_path / "fmu.ssp", {"resources/Pendulum.fmu": None}),
                        "its FMU 'resources/Pendulum.fmu' is not in the archive"),
        "out of range": (_rewrite(rig, tmp_path / "range.ssp", {"resources/plant.ssv": plant_ssv.replace(
            b"</ssv:Parameters>", b'<ssv:Parameter name="damping"><ssv:Real value="-1.0"/></ssv:Parameter>'
                                  b"</ssv:Parameters>")}),
            "parameter 'damping' = -1.0 is outside the FMU's range [0.0, inf]"),
        "refused by the FMU": (_rewrite(rig, tmp_path / "samples.ssp", {"resources/controller.ssv": m[
            "resources/controller.ssv"].replace(b'<ssv:Integer value="1000"/>', b'<ssv:Integer value="-5"/>')}),
            "refuses its bound values: controller FMU: parameter smppi_num_samples = -5 is out of range"),
        "unknown parameter": (_rewrite(rig, tmp_path / "unknown.ssp", {"resources/plant.ssv": plant_ssv.replace(
            b'name="theta_dot0"', b'name="omega0"')}), "has no such variable"),
        "not XML": (_rewrite(rig, tmp_path / "xml.ssp", {"SystemStructure.ssd": b"<ssd:Sys"}), "not XML"),
    }


def test_malformed_packages_are_one_line_with_exit_2(rig: Path, tmp_path: Path) -> None:
    cases = _malformed(rig, tmp_path)
    assert _members(rig)["resources/controller.ssv"].count(b'<ssv:Integer value="1000"/>') == 1  # smppi_num_samples
    for what, (path, needle) in cases.items():
        for cmd in (["run", str(path), "--out", str(tmp_path / "out")], ["ssp", "check", str(path)]):
            r = _toast(*cmd)
            assert r.returncode == 2, (what, cmd, r.stdout, r.stderr)
            lines = r.stderr.strip().splitlines()
            assert len(lines) == 1 and "Traceback" not in r.stderr, (what, r.stderr)
            assert needle in lines[0], (what, lines[0])
    assert not (tmp_path / "out" / "run.mcap").exists()


def test_export_refuses_bad_arguments(tmp_path: Path) -> None:
    r = _toast("ssp", "export", SCENARIO, "--out", str(tmp_path / "rig.zip"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "must end in .ssp" in r.stderr
    r = _toast("ssp", "export", "no_such_scenario", "--out", str(tmp_path / "rig.ssp"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1


def test_check_prints_the_components(rig: Path) -> None:
    r = _toast("ssp", "check", str(rig))
    assert r.returncode == 0, r.stderr
    assert "plant: Pendulum.fmu (FMI 2.0), 3 bound parameters" in r.stdout


def test_fmi3_package_runs_in_our_engine(tmp_path: Path) -> None:
    """The FMI 3.0 variant (for tools other than libcosim and fmpy.ssp): valid, and `toast run` runs it."""
    out = export(SCENARIO, tmp_path / "rig3.ssp", fmi_version=3, overrides={**CALM, "duration": 3.0,
                                                                            "pass": {"final_window": 1.0}})
    m = _members(out.path)
    assert schema.problems(m["SystemStructure.ssd"], "ssd") == []
    assert b'fmiVersion="3.0"' in zipfile.ZipFile(io.BytesIO(m["resources/Pendulum.fmu"])).read("modelDescription.xml")
    r = _toast("run", str(out.path), "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode in (0, 1), r.stderr  # 3 s: mid swing-up, the pass criteria may not hold yet
    assert json.loads(r.stdout.splitlines()[0])["sim_time_s"] == 3.0


def test_a_foreign_package_runs_from_its_ssd(rig: Path, tmp_path: Path) -> None:
    """The package without extra/ (the structure another tool would write): `toast run` writes the
    scenario from the SSD and the bindings and runs the same closed loop, state for state."""
    from scenarios.ssp import masters

    foreign = _rewrite(rig, tmp_path / "foreign.ssp", {n: None for n in _members(rig) if n.startswith("extra/")})
    ours, theirs = masters.run_engine(rig, 300), masters.run_engine(foreign, 300)
    assert theirs.x0[0] == 3.14159
    assert np.abs(theirs.states - ours.states).max() == 0.0
    r = _toast("run", str(foreign), "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[0])["success"] is True


def test_package_with_can_coupling_rebuilds_the_sil_run(tmp_path: Path) -> None:
    """`--coupling can` with the scenario's own wind: `toast run RIG.ssp` is the SIL run of the
    scenario with the native controller (same seed, same CAN traffic, same actions to 1e-9)."""
    from scenarios.engine import run_scenario
    from scenarios.ssp.rig_run import prepare

    over = {"duration": 2.0, "pass": {"final_window": 1.0}}
    out = export(SCENARIO, tmp_path / "can.ssp", fmi_version=3, coupling="can", overrides=dict(over)).path
    prep = prepare(out)
    try:
        pkg = run_scenario(prep.scenario, out_dir=tmp_path / "pkg", progress=False, plot=False, **prep.run_kwargs())
    finally:
        prep.close()
    ref = run_scenario(SCENARIO, out_dir=tmp_path / "ref", progress=False, plot=False,
                       overrides={**over, "controller": {"implementation": "native"}})
    assert pkg.summary["can"]["coupling"] == "can" and pkg.summary["can"]["frames"] == ref.summary["can"]["frames"] > 0
    assert np.ptp(ref.wind) > 0.1  # the random wind is there
    np.testing.assert_allclose(pkg.actions, ref.actions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pkg.states, ref.states, rtol=0, atol=1e-9)
