"""ModelStructure dependencies (issue 26): every output of every FMU we build declares which inputs
it depends on directly (FMI 3 <Output dependencies>, FMI 2 <Unknown index dependencies>; an empty
list: none), so a strict master need not assume an algebraic loop. The declarations are read back
with fmpy (which resolves FMI 2 indices and FMI 3 value references to variables) and checked
against the model specs and against the FMU itself: setting an input and reading the outputs
without a doStep changes exactly the outputs declared to depend on it (docs/contracts.md)."""
from __future__ import annotations

from pathlib import Path

import pytest
from fmpy import read_model_description

from plant_models import ensure_fmu
from plant_models.fmu_build import spec_variables
from plant_models.fmu_sim import FmuRunner

VERSIONS = (3, 2)
# base input values, a perturbation per input that moves every output depending on it, and the
# parameters that put the plant where those outputs are live (the vehicle rolling)
CASES = {
    "Pendulum": ({"u": 0.5, "wind_speed": 1.0}, {"u": -1.5, "wind_speed": 6.0}, {"theta0": 0.4}),
    "Cartpole": ({"force": 1.0, "wind_speed": 1.0}, {"force": -4.0, "wind_speed": 6.0}, {"theta0": 0.3}),
    "Vehicle": ({"steer_cmd": 0.0, "speed_cmd": 12.0}, {"steer_cmd": 0.1, "speed_cmd": 4.0}, {"vx0": 10.0}),
}


def declared(path: Path) -> dict[str, list[str] | None]:
    """Output name -> the inputs it declares (None: no dependencies attribute), after the XSD and
    fmpy's model-structure checks (what validate_fmu runs)."""
    md = read_model_description(str(path), validate_model_structure=True)
    return {o.variable.name: (None if o.dependencies is None else [d.name for d in o.dependencies])
            for o in md.outputs}


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", sorted(CASES))
def test_plant_outputs_declare_the_specs_dependencies(model: str, version: int) -> None:
    path = ensure_fmu(model, version)  # validate_fmu: test_fmu_build.py, test_vehicle_fmu.py
    spec = {v["name"]: v.get("depends_on") for v in spec_variables(model) if v.get("causality") == "output"}
    assert all(deps is not None for deps in spec.values()), f"{model}: an output without depends_on"
    assert declared(path) == {name: sorted(deps) for name, deps in spec.items()}
    md = read_model_description(str(path))
    for o in md.outputs:
        assert o.dependenciesKind == ["dependent"] * len(o.dependencies)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", sorted(CASES))
def test_setting_an_input_moves_exactly_its_declared_outputs(model: str, version: int) -> None:
    base, moved, params = CASES[model]
    deps = declared(ensure_fmu(model, version))
    outputs = sorted(deps)
    with FmuRunner(model, version) as fmu:
        fmu.initialize(params | base)
        for k in range(5):  # off the initial state, with the actuators running
            fmu.step(k * 0.01, 0.01)
        before = fmu.get(outputs)
        for name, value in moved.items():
            fmu.set({name: value})
            after = fmu.get(outputs)
            for out, b, a in zip(outputs, before, after):
                if name in deps[out]:
                    assert a != b, f"{model} FMI {version}: {out} declares {name} but did not change"
                else:
                    assert a == b, f"{model} FMI {version}: {out} changed with {name} but declares {deps[out]}"
            fmu.set({name: base[name]})
            assert fmu.get(outputs) == before
        assert not fmu.errors()


@pytest.fixture(scope="module")
def controller_fmus(tmp_path_factory) -> dict[int, Path]:
    from toast_controller.export.native_fmu import build_native_controller_fmus

    d = tmp_path_factory.mktemp("deps_native_fmu")
    return build_native_controller_fmus("scenarios/library/models/pendulum_mlp.pt", "pendulum",
                                        {3: d / "tc3.fmu", 2: d / "tc2.fmu"})


@pytest.mark.parametrize("version", VERSIONS)
def test_controller_outputs_do_not_depend_directly_on_the_plant(controller_fmus, version: int) -> None:
    """doStep(t, h) reads the plant's state at t and writes the action for [t, t + h); between
    steps the outputs are held, so a new input shows only after the next doStep."""
    path = controller_fmus[version]
    deps = declared(path)
    assert deps and all(d == [] for d in deps.values()), deps
    outputs = sorted(deps)
    with FmuRunner("ToastControllerNative", version, path=path) as fmu:
        fmu.initialize({})
        fmu.set({"theta": 2.5, "theta_dot": 0.0})
        fmu.step(0.0, 0.01)
        before = fmu.get(outputs)
        fmu.set({"theta": -0.3, "theta_dot": 4.0})
        assert fmu.get(outputs) == before
        fmu.step(0.01, 0.01)
        assert fmu.get(outputs) != before  # the new state reaches the outputs through doStep
        assert not fmu.errors()
