"""The plant FMUs as built: fmpy finds no problem in them, every FMI function is exported (and
nothing else), the ZIP layout is the standard one, the XML says what the spec says, and the
generator refuses a broken spec with a message naming the file and key."""
from __future__ import annotations

import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from plant_models import ensure_fmu, fmu_build

MODELS = ("Pendulum", "Cartpole")
VERSIONS = (3, 2)
CASES = [(m, v) for m in MODELS for v in VERSIONS]
PLATFORM = {3: "x86_64-linux", 2: "linux64"}
# FMI 2 model-exchange functions: a co-simulation-only FMU need not (and ours does not) export them.
FMI2_ME_ONLY = {
    "fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
    "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives",
    "fmi2GetEventIndicators", "fmi2GetContinuousStates", "fmi2GetNominalsOfContinuousStates",
}


def _declared_functions(header: Path, prefix: str) -> set[str]:
    """Function names the standard header declares (`FMIx_Export fmixFooTYPE fmixFoo;`)."""
    return set(re.findall(rf"FMI{prefix[-1]}_Export\s+{prefix}\w+TYPE\s+({prefix}\w+)\s*;", header.read_text()))


def _header_dir(version: int) -> Path:
    cache = (fmu_build.CMAKE_BUILD_DIR / "CMakeCache.txt").read_text()
    return Path(re.search(rf"^FMI{version}_HEADERS_DIR:PATH=(.*)$", cache, re.M).group(1))


def _exported(fmu: Path, model: str, version: int, tmp_path: Path) -> set[str]:
    with zipfile.ZipFile(fmu) as zf:
        so = zf.extract(f"binaries/{PLATFORM[version]}/{model}.so", tmp_path)
    out = subprocess.run(["nm", "-D", "--defined-only", so], capture_output=True, text=True, check=True).stdout
    return {parts[2] for parts in (line.split() for line in out.splitlines()) if len(parts) == 3 and parts[1] == "T"}


@pytest.mark.parametrize("model,version", CASES)
def test_fmpy_validate_reports_no_problem(model: str, version: int) -> None:
    assert validate_fmu(str(ensure_fmu(model, version))) == []


@pytest.mark.parametrize("model,version", CASES)
def test_every_fmi_function_exported_and_nothing_else(model: str, version: int, tmp_path: Path) -> None:
    exported = _exported(ensure_fmu(model, version), model, version, tmp_path)
    prefix = f"fmi{version}"
    declared = _declared_functions(_header_dir(version) / f"fmi{version}Functions.h", prefix)
    if version == 3:
        required = declared
        assert len(required) == 75
    else:
        required = declared - FMI2_ME_ONLY
        assert len(required) == 34
    assert required - exported == set(), "missing"
    # -fvisibility=hidden: the FMI functions are the whole public surface
    assert {s for s in exported if not s.startswith("_")} == required


@pytest.mark.parametrize("model,version", CASES)
def test_zip_layout(model: str, version: int) -> None:
    with zipfile.ZipFile(ensure_fmu(model, version)) as zf:
        names = [i.orig_filename for i in zf.infolist()]
    assert "modelDescription.xml" in names
    assert f"binaries/{PLATFORM[version]}/{model}.so" in names
    for name in names:
        assert not name.startswith("/") and "\\" not in name and ".." not in name.split("/")
    assert all(n == "modelDescription.xml" or n.startswith("binaries/") for n in names)


@pytest.mark.parametrize("model,version", CASES)
def test_model_description_is_the_spec(model: str, version: int) -> None:
    md = read_model_description(str(ensure_fmu(model, version)))
    assert md.coSimulation.modelIdentifier == model
    xml = {v.name: v for v in md.modelVariables}
    for spec_var in fmu_build.spec_variables(model):
        v = xml[spec_var["name"]]
        assert v.causality == spec_var["causality"]
        if "start" in spec_var:
            start = spec_var["start"]
            assert (v.start in ("true", "false", True, False)) if isinstance(start, bool) else float(v.start) == start
    n_spec = len(fmu_build.spec_variables(model))
    assert len(xml) == n_spec + (1 if version == 3 else 0)  # FMI 3 adds the independent `time`
    outputs = [u.variable.name for u in md.outputs]
    assert outputs == list(fmu_build.variable_names(model, "output"))


# The FMU variable names other parts rely on (docs/contracts.md, "Plant FMU variables"): name -> causality.
CONTRACT = {
    "Pendulum": {"u": "input", "wind_speed": "input", "theta": "output", "theta_dot": "output",
                 "wind_torque": "output", "m": "parameter", "l": "parameter", "g": "parameter",
                 "max_torque": "parameter", "damping": "parameter", "air_density": "parameter",
                 "drag_coefficient": "parameter", "pole_diameter": "parameter", "theta0": "parameter",
                 "theta_dot0": "parameter"},
    "Cartpole": {"force": "input", "wind_speed": "input", "x": "output", "x_dot": "output",
                 "theta": "output", "theta_dot": "output"},
    "Vehicle": {"steer_cmd": "input", "speed_cmd": "input", "vx": "output", "vy": "output",
                "yaw_rate": "output", "x": "output", "y": "output", "yaw": "output"},
}


@pytest.mark.parametrize("model,version", [(m, v) for m in CONTRACT for v in VERSIONS])
def test_contract_variable_names_and_causalities(model: str, version: int) -> None:
    """A renamed spec variable would still pass the spec-vs-XML test above; this one pins the
    agreed names (SI floats) that the engine, the DBC mapping and the controller use."""
    xml = {v.name: v for v in read_model_description(str(ensure_fmu(model, version))).modelVariables}
    for name, causality in CONTRACT[model].items():
        assert name in xml, f"{model} FMI {version}: no variable {name!r}"
        assert xml[name].causality == causality, (model, name, xml[name].causality)
        assert xml[name].type in ("Float64", "Real"), (model, name, xml[name].type)


def test_guid_pairs_binary_and_description() -> None:
    """The instantiation token comes from the spec; both FMI versions of a model share it and
    different models differ."""
    tokens = {(m, v): read_model_description(str(ensure_fmu(m, v))).guid for m, v in CASES}
    for m in MODELS:
        assert tokens[(m, 3)] == tokens[(m, 2)]
    assert tokens[("Pendulum", 3)] != tokens[("Cartpole", 3)]


def test_nothing_generated_is_committed() -> None:
    files = subprocess.run(["git", "ls-files", "fmu_src"], cwd=fmu_build.REPO_ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    assert files, "fmu_src is tracked"
    assert not [f for f in files if f.endswith(("modelDescription.xml", "model_spec.h", ".so", ".fmu"))]
    assert not [f for f in files if re.search(r"fmi[23](Functions|FunctionTypes|PlatformTypes|TypesPlatform)\.h$", f)]


GOOD_SPEC = """
[model]
identifier = "Tiny"
[[state]]
name = "a"
[[variable]]
name = "k"
causality = "parameter"
start = 1.0
positive = true
[[variable]]
name = "y"
causality = "output"
[[variable]]
name = "z"
causality = "local"
"""


@pytest.mark.parametrize("edit,expected", [
    (("start = 1.0", "start = 0.0"), "variable 'k'.start: start 0.0 violates positive = true"),
    (('name = "y"\ncausality = "output"', 'name = "y"\ncausality = "output"\nstart = 2.0'),
     "variable 'y'.start: outputs are calculated"),
    (("positive = true", "positve = true"), "variable 'k'.positve: unknown key"),
    (('causality = "parameter"', 'causality = "param"'), "variable 'k'.causality: 'param' is not one of"),
    (('name = "y"', 'name = "k"'), "variable 'k': duplicate or reserved name"),
    (('identifier = "Tiny"', 'identifier = "Ti ny"'), "model.identifier: must be a C identifier"),
    (('name = "y"\ncausality = "output"', 'name = "y"\ncausality = "output"\ndepends_on = ["k"]'),
     "variable 'y'.depends_on: 'k' is not an input of this model; inputs: []"),
    (('name = "y"\ncausality = "output"', 'name = "y"\ncausality = "output"\ndepends_on = "k"'),
     "variable 'y'.depends_on: expected a list of distinct input names, got 'k'"),
    (("positive = true", "positive = true\ndepends_on = []"),
     "variable 'k'.depends_on: only outputs declare the inputs they depend on"),
])
def test_codegen_rejects_bad_spec(tmp_path: Path, edit: tuple[str, str], expected: str) -> None:
    tomllib.loads(GOOD_SPEC)  # the base spec itself is valid TOML
    spec = tmp_path / "model.toml"
    spec.write_text(GOOD_SPEC.replace(*edit, 1))
    gen = fmu_build.FMU_SRC / "codegen" / "fmu_codegen.py"
    proc = subprocess.run([sys.executable, gen, spec, "--out", tmp_path / "gen"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert f"{spec}: {expected}" in proc.stderr
    assert not (tmp_path / "gen").exists()


def test_codegen_accepts_the_base_spec(tmp_path: Path) -> None:
    spec = tmp_path / "model.toml"
    spec.write_text(GOOD_SPEC)
    gen = fmu_build.FMU_SRC / "codegen" / "fmu_codegen.py"
    subprocess.run([sys.executable, gen, spec, "--out", tmp_path / "gen"], check=True)
    header = (tmp_path / "gen" / "model_spec.h").read_text()
    assert "double k;" in header and "STATE_a = 0" in header
    # a local without a start value is calculated but, unlike an output, no InitialUnknown
    xml = (tmp_path / "gen" / "fmi3" / "modelDescription.xml").read_text()
    assert 'name="z" valueReference="3" causality="local" variability="continuous" initial="calculated"' in xml
    assert xml.count("<InitialUnknown ") == 1 and '<InitialUnknown valueReference="2"/>' in xml
    assert validate_fmu(str(tmp_path / "gen" / "fmi3")) == []
    assert validate_fmu(str(tmp_path / "gen" / "fmi2")) == []


def test_unknown_model_is_named() -> None:
    with pytest.raises(ValueError, match="unknown model 'Nope'"):
        ensure_fmu("Nope")
    with pytest.raises(ValueError, match="fmi_version 4"):
        ensure_fmu("Pendulum", 4)


def test_toast_fmus_build_command(capsys: pytest.CaptureFixture[str]) -> None:
    """`toast fmus build --model Pendulum` prints the two FMU paths; an unknown model is a usage
    error naming it (exit 2)."""
    from scenarios.cli import main

    assert main(["fmus", "build", "--model", "Pendulum"]) == 0
    out = capsys.readouterr().out.split()
    assert out == [str(fmu_build.fmu_path("Pendulum", 3)), str(fmu_build.fmu_path("Pendulum", 2))]
    assert main(["fmus", "build", "--model", "Pendel"]) == 2
    assert "--model Pendel: unknown model" in capsys.readouterr().err


def test_codegen_writes_dependencies_in_both_versions(tmp_path: Path) -> None:
    """depends_on -> FMI 3 value references and FMI 2 indices (an array input: each element);
    no depends_on: no attribute (a master assumes every input); both files pass fmpy's checks."""
    spec = tmp_path / "model.toml"
    spec.write_text(GOOD_SPEC.replace('name = "y"\ncausality = "output"',
                                      'name = "w"\ncausality = "input"\ndimensions = [2]\nstart = [0.0, 0.0]\n'
                                      '[[variable]]\nname = "y"\ncausality = "output"\ndepends_on = ["w"]\n'
                                      '[[variable]]\nname = "y2"\ncausality = "output"\ndepends_on = []\n'
                                      '[[variable]]\nname = "y3"\ncausality = "output"'))
    gen = fmu_build.FMU_SRC / "codegen" / "fmu_codegen.py"
    subprocess.run([sys.executable, gen, spec, "--out", tmp_path / "gen"], check=True)
    for version in (3, 2):
        folder = tmp_path / "gen" / f"fmi{version}"
        assert validate_fmu(str(folder)) == []
        md = read_model_description(str(folder))
        deps = {o.variable.name: o.dependencies for o in md.outputs}
        assert [d.name for d in deps["y"]] == (["w"] if version == 3 else ["w[1]", "w[2]"])
        assert deps["y2"] == [] and deps["y3"] is None
    xml2 = (tmp_path / "gen" / "fmi2" / "modelDescription.xml").read_text()
    # FMI 2: 1-based positions in ModelVariables (k, w[1], w[2], y, ...)
    assert '<Unknown index="4" dependencies="2 3" dependenciesKind="dependent dependent"/>' in xml2


@pytest.mark.parametrize("model,version", CASES + [("Vehicle", 3), ("Vehicle", 2)])
def test_internal_step_minimum_is_declared_and_mirrored_for_the_loader(model: str, version: int) -> None:
    """The layer's internal_step minimum (the generator's MIN_INTERNAL_STEP, enforced by the FMU) is in
    the modelDescription, and the loader's copy (fmu_build.MIN_INTERNAL_STEP, which the scenario
    loader checks [plant.parameters] internal_step against) is the same number."""
    md = read_model_description(str(ensure_fmu(model, version)))
    var = next(v for v in md.modelVariables if v.name == "internal_step")
    assert float(var.min) == fmu_build.MIN_INTERNAL_STEP == 1e-6
    spec_var = next(v for v in fmu_build.spec_variables(model) if v["name"] == "internal_step")
    assert spec_var["min"] == fmu_build.MIN_INTERNAL_STEP and spec_var["positive"] is True
