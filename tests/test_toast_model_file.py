"""Model files: round trip, provenance, and clear refusals of files that do not fit their use.

Protects: a model file carries everything needed to rebuild the exact network (spec, weights,
normalisation) plus its provenance, and loading a wrong, stale or foreign file fails with a message
naming the file and the mismatch instead of producing a controller on the wrong model.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from toast_controller.dynamics.neural import NeuralDynamics, NeuralModelSpec, cartpole_spec, pendulum_spec
from toast_controller.model_file import ModelExpectation, ModelFileError, dataset_sha256, load_model, save_model

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "scenarios" / "library" / "models" / "pendulum_mlp.pt"
PENDULUM_USE = ModelExpectation(state_names=("theta", "theta_dot"), action_names=("u",), dt=0.1, history=1)


def _model(spec: NeuralModelSpec) -> NeuralDynamics:
    torch.manual_seed(0)
    m = NeuralDynamics(spec)
    with torch.no_grad():
        m.input_std.fill_(2.0)
        m.output_mean.fill_(0.01)
    return m


def test_round_trip_gives_the_same_function(tmp_path: Path) -> None:
    model = _model(pendulum_spec())
    path = save_model(tmp_path / "p.pt", model, {"seed": 3, "command": "toast train pendulum --seed 3"})
    loaded = load_model(path, PENDULUM_USE)
    x, u = torch.randn(50, 2), torch.randn(50, 1)
    with torch.no_grad():
        assert torch.equal(model(x, u), loaded(x, u))
    assert loaded.spec == model.spec
    assert loaded.metadata["seed"] == 3
    side = json.loads((tmp_path / "p.pt.json").read_text())
    assert side["metadata"]["command"] == "toast train pendulum --seed 3"
    assert side["spec"]["features"] == ["sin(theta)", "cos(theta)", "theta_dot", "u"]


@pytest.mark.parametrize(
    "expect, message",
    [
        (ModelExpectation(dt=0.05), r"dt is 0.1 s, expected 0.05 s"),
        (ModelExpectation(state_names=("x", "x_dot", "theta", "theta_dot")), r"state_names are \['theta', 'theta_dot'\]"),
        (ModelExpectation(action_names=("force",)), r"action_names are \['u'\], expected \['force'\]"),
        (ModelExpectation(history=4), r"history is H=1, expected H=4"),
    ],
)
def test_mismatching_use_is_refused(tmp_path: Path, expect: ModelExpectation, message: str) -> None:
    path = save_model(tmp_path / "p.pt", _model(pendulum_spec()), {})
    with pytest.raises(ModelFileError, match=message) as info:
        load_model(path, expect)
    assert str(path) in str(info.value)


def test_foreign_corrupt_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "nope.pt")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"this is not a zip archive")
    with pytest.raises(ModelFileError, match="not a readable toast-neural-dynamics model file"):
        load_model(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ModelFileError, match="format is None, expected 'toast-neural-dynamics'"):
        load_model(foreign)
    good = save_model(tmp_path / "good.pt", _model(pendulum_spec()), {})
    payload = torch.load(good, weights_only=True)
    payload["state_dict"]["net.0.weight"] = torch.zeros(5, 5)
    torch.save(payload, tmp_path / "bad_weights.pt")
    with pytest.raises(ModelFileError, match="weights do not match the spec"):
        load_model(tmp_path / "bad_weights.pt")
    payload = torch.load(good, weights_only=True)
    payload["spec"]["features"] = ["tan(theta)"]
    torch.save(payload, tmp_path / "bad_spec.pt")
    with pytest.raises(ModelFileError, match=r"invalid spec: .*'tan\(theta\)'"):
        load_model(tmp_path / "bad_spec.pt")


def test_spec_validation_names_the_problem() -> None:
    base = pendulum_spec().to_dict()
    with pytest.raises(ValueError, match="neither predicted, integrated nor planar"):
        NeuralModelSpec.from_dict({**base, "predicted": ["theta_dot"]})
    with pytest.raises(ValueError, match="unknown keys"):
        NeuralModelSpec.from_dict({**base, "colour": "red"})
    with pytest.raises(ValueError, match="history must be an integer >= 1"):
        NeuralModelSpec.from_dict({**base, "history": 0})
    with pytest.raises(ValueError, match="both predicted and integrated"):
        NeuralModelSpec.from_dict({**cartpole_spec().to_dict(), "predicted": ["x", "x_dot", "theta_dot"]})


def test_dataset_hash_depends_on_content_and_shape() -> None:
    a = torch.arange(6.0).reshape(3, 2)
    assert dataset_sha256(a) == dataset_sha256(a.clone())
    assert dataset_sha256(a) != dataset_sha256(a.reshape(2, 3))
    assert dataset_sha256(a) != dataset_sha256(a + 1e-9)


def test_committed_pendulum_model_has_provenance() -> None:
    model = load_model(COMMITTED, PENDULUM_USE)
    meta = model.metadata
    assert meta["command"] == "toast train pendulum --seed 0 --out scenarios/library/models/pendulum_mlp.pt"
    assert meta["seed"] == 0 and meta["balanced"] is True
    assert len(meta["training_data_sha256"]) == 64
    side = json.loads(COMMITTED.with_name(COMMITTED.name + ".json").read_text())
    assert side["metadata"] == meta
