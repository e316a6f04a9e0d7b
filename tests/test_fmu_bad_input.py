"""Bad input never crashes an FMU and never lets a NaN through: each case returns an error status
(fmpy raises FMICallException with status 3) and logs a message naming the variable or argument
and the value. Asserted through fmpy for both FMI versions: every case on Pendulum and Cartpole,
the shared-layer cases (non-finite inputs, step size, communication point, call state) on the
Vehicle too."""
from __future__ import annotations

import math

import pytest
from fmpy.fmi1 import FMICallException

from plant_models.fmu_sim import FmuRunner

CASES = [(m, v) for m in ("Pendulum", "Cartpole") for v in (3, 2)]
ALL_CASES = CASES + [("Vehicle", v) for v in (3, 2)]
INPUTS = {"Pendulum": ("u", "wind_speed"), "Cartpole": ("force", "wind_speed"),
          "Vehicle": ("steer_cmd", "speed_cmd")}
POSITIVE = {"Pendulum": ("m", "l", "g"), "Cartpole": ("m_cart", "m_pole", "half_length", "g"),
            "Vehicle": ("steer_tau", "drive_torque_max")}
STATES = {"Pendulum": ["theta", "theta_dot"], "Cartpole": ["x", "x_dot", "theta", "theta_dot"],
          "Vehicle": ["vx", "vy", "yaw_rate", "x", "y", "yaw"]}
MOVING_START = {"Pendulum": {"theta0": 0.2}, "Cartpole": {"theta0": 0.2}, "Vehicle": {"vx0": 10.0}}
BAD_NUMBERS = [math.nan, math.inf, -math.inf]


def _text(value: float) -> str:
    return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(value), repr(value))


def _expect_error(fmu: FmuRunner, call, *fragments: str) -> str:
    before = len(fmu.errors())
    with pytest.raises(FMICallException) as info:
        call()
    assert info.value.status == 3  # fmi3Error / fmi2Error, not fatal
    new = fmu.errors()[before:]
    assert new, "an error status must come with a log message"
    for fragment in fragments:
        assert any(fragment in m for m in new), (fragment, new)
    return new[-1]


@pytest.mark.parametrize("model,version", ALL_CASES)
@pytest.mark.parametrize("value", BAD_NUMBERS, ids=["nan", "inf", "-inf"])
def test_non_finite_input_rejected_in_step_mode(model: str, version: int, value: float) -> None:
    with FmuRunner(model, version) as fmu:
        fmu.initialize(MOVING_START[model])
        fmu.step(0.0, 0.01)
        good = fmu.get(STATES[model])
        for name in INPUTS[model]:
            _expect_error(fmu, lambda: fmu.set({name: value}), f"'{name}'", f"value {_text(value)} is not finite")
        # the rejected values changed nothing: stepping on is fine and all outputs stay finite
        fmu.step(0.01, 0.01)
        after = fmu.get(STATES[model])
        assert all(math.isfinite(x) for x in after) and after != good


@pytest.mark.parametrize("model,version", CASES)
def test_non_finite_parameter_rejected(model: str, version: int) -> None:
    with FmuRunner(model, version) as fmu:
        for name in ("theta0", "air_density", POSITIVE[model][0]):
            for value in BAD_NUMBERS:
                _expect_error(fmu, lambda: fmu.set({name: value}), f"'{name}'", f"value {_text(value)}")
        fmu.initialize()  # still initializes with the defaults
        assert all(math.isfinite(x) for x in fmu.get(STATES[model]))


@pytest.mark.parametrize("model,version", CASES)
@pytest.mark.parametrize("value", [0.0, -1.0, -1e-9])
def test_non_positive_masses_and_lengths_rejected(model: str, version: int, value: float) -> None:
    with FmuRunner(model, version) as fmu:
        for name in POSITIVE[model]:
            _expect_error(fmu, lambda: fmu.set({name: value}), f"'{name}'", f"value {value:g} must be positive")


@pytest.mark.parametrize("model,version", CASES)
def test_negative_limits_and_drag_rejected(model: str, version: int) -> None:
    limit = "max_torque" if model == "Pendulum" else "max_force"
    with FmuRunner(model, version) as fmu:
        for name in (limit, "air_density", "drag_coefficient", "pole_diameter"):
            _expect_error(fmu, lambda: fmu.set({name: -0.5}), f"'{name}'", "value -0.5 is below the minimum 0")
        _expect_error(fmu, lambda: fmu.set({"internal_step": 0.0}), "'internal_step'", "must be positive")


@pytest.mark.parametrize("model,version", ALL_CASES)
def test_internal_step_below_the_minimum_and_too_many_substeps_rejected(model: str, version: int) -> None:
    """Defect (issue 25): internal_step = 1e-10 s made one 10 ms step 10^8 RK4 sub-steps (12.5 s in a
    C call nothing interrupts). The layer's minimum (1e-6 s, modelDescription min) refuses it when set,
    and a doStep needing more than 10^6 sub-steps is refused before it starts."""
    with FmuRunner(model, version) as fmu:
        for value in (1e-10, 1.01e-11, 9.9e-7):
            _expect_error(fmu, lambda: fmu.set({"internal_step": value}), "'internal_step'", "below the minimum 1e-06")
        fmu.set({"internal_step": 1e-6})  # the minimum itself is accepted
        fmu.initialize(MOVING_START[model])
        fmu.step(0.0, 0.01)  # 10^4 sub-steps
        _expect_error(fmu, lambda: fmu.step(0.01, 1.5), "needs 1.5e+06 sub-steps", "(limit 1e6)")
        fmu.step(0.01, 0.01)  # refused before it started: the FMU steps on


@pytest.mark.parametrize("model,version", ALL_CASES)
def test_step_at_wrong_communication_point_rejected(model: str, version: int) -> None:
    with FmuRunner(model, version) as fmu:
        fmu.initialize()
        fmu.step(0.0, 0.01)
        _expect_error(fmu, lambda: fmu.step(0.03, 0.01), "currentCommunicationPoint 0.03", "time 0.01")
        _expect_error(fmu, lambda: fmu.step(0.0, 0.01), "currentCommunicationPoint 0 ")
        fmu.step(0.01, 0.01)  # the right point still works
        # t = k*h within rounding is accepted (the master's k*h, not the FMU's running sum)
        t = 2 * 0.01
        fmu.step(t, 0.01)
        fmu.step(3 * 0.01, 0.01)


@pytest.mark.parametrize("model,version", ALL_CASES)
@pytest.mark.parametrize("h,text", [(-0.01, "-0.01"), (0.0, "0"), (math.nan, "nan"), (math.inf, "inf")])
def test_bad_step_size_rejected(model: str, version: int, h: float, text: str) -> None:
    with FmuRunner(model, version) as fmu:
        fmu.initialize()
        _expect_error(fmu, lambda: fmu.step(0.0, h), f"communicationStepSize {text} must be positive")
        fmu.step(0.0, 0.01)


@pytest.mark.parametrize("model,version", ALL_CASES)
def test_calls_in_the_wrong_state_rejected(model: str, version: int) -> None:
    with FmuRunner(model, version) as fmu:
        _expect_error(fmu, lambda: fmu.step(0.0, 0.01), "not allowed in Instantiated mode")
        _expect_error(fmu, lambda: fmu.get(STATES[model]), "not allowed in Instantiated mode")
        fmu.initialize()
        # fixed parameters cannot change once simulating
        _expect_error(fmu, lambda: fmu.set({POSITIVE[model][0]: 2.0}), f"'{POSITIVE[model][0]}'",
                      "cannot be set in Step mode")
        _expect_error(fmu, lambda: fmu.set({STATES[model][0]: 1.0}), "output", "cannot be set")
        fmu.fmu.terminate()
        _expect_error(fmu, lambda: fmu.step(0.0, 0.01), "not allowed in Terminated mode")


@pytest.mark.parametrize("model,version", CASES)
def test_overflow_is_reported_not_passed_on(model: str, version: int) -> None:
    """A finite but absurd wind makes the drag overflow to inf: the FMU reports the non-finite
    value by name instead of handing it to the master."""
    with FmuRunner(model, version) as fmu:
        fmu.initialize()
        fmu.set({"wind_speed": 1e200})
        msg = _expect_error(fmu, lambda: fmu.step(0.0, 0.01))
        assert "not finite" in msg or " is inf" in msg or " is -inf" in msg or "nan" in msg
        assert any(name in msg for name in ("wind_torque", "wind_force", *STATES[model]))


@pytest.mark.parametrize("version", [3, 2])
def test_wrong_instantiation_token_refused(version: int, tmp_path) -> None:
    """A binary refuses a modelDescription.xml from a different spec (token = hash of the spec)."""
    import zipfile

    from plant_models import ensure_fmu

    src = ensure_fmu("Pendulum", version)
    bad = tmp_path / "Pendulum.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'="{', b'="{0', 1)
            zout.writestr(item, data)
    with pytest.raises(Exception, match="[Ff]ailed to instantiate"):
        FmuRunner("Pendulum", version, path=bad)
