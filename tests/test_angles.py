"""The one angle wrap (toast_controller/angles.py) that costs, the model, the feedback, the engine
and the light-mode playback all use.

Protects: the interval (-pi, pi] with +pi kept and -pi mapped to +pi; agreement with an independent
reference (atan2(sin a, cos a)); the same bits for floats, numpy arrays and torch tensors; the
result types (float64 numpy array for array-likes, tensor dtype and device kept, scalar for a
scalar); the old import places still giving the same function; no torch import by the module.
"""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from toast_controller.angles import wrap_angle

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]

EDGES = [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi, -3 * math.pi,
         math.nextafter(math.pi, 0.0), math.nextafter(-math.pi, 0.0), 1e-12, -1e-12, 7.0, -7.0, 100.0, -100.0]


def _values() -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.concatenate([np.asarray(EDGES), rng.uniform(-20.0, 20.0, 2000), rng.normal(0.0, 1e3, 500)])


def test_plus_and_minus_pi_both_map_to_plus_pi():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi
    np.testing.assert_array_equal(wrap_angle(np.array([math.pi, -math.pi])), [math.pi, math.pi])
    t = wrap_angle(torch.tensor([math.pi, -math.pi], dtype=torch.float64))
    assert t.tolist() == [math.pi, math.pi]
    assert wrap_angle(0.0) == 0.0


def test_against_atan2_reference_and_in_the_half_open_interval():
    a = _values()
    w = wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    ref = np.array([math.atan2(math.sin(v), math.cos(v)) for v in a])
    ref[ref <= -math.pi] = math.pi  # atan2 may give -pi; the convention is +pi
    # the same angle: the difference is a multiple of 2 pi (0 here, or 2 pi right at the +-pi seam)
    d = np.abs(w - ref)
    assert np.all((d < 1e-9 * np.maximum(1.0, np.abs(a))) | (np.abs(d - 2 * math.pi) < 1e-9))
    # and w differs from a by a whole number of turns
    turns = (a - w) / (2 * math.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)


def test_float_numpy_and_torch_agree_bit_for_bit():
    a = _values()
    w_np = wrap_angle(a)
    w_float = np.array([wrap_angle(float(v)) for v in a])
    w_npscalar = np.array([wrap_angle(v) for v in a])  # numpy float64 scalars
    w_list = wrap_angle(a.tolist())
    w_torch = wrap_angle(torch.as_tensor(a, dtype=torch.float64)).numpy()
    for other in (w_float, w_npscalar, w_list, w_torch):
        np.testing.assert_array_equal(w_np.view(np.int64), other.view(np.int64))


def test_the_formula_is_pi_minus_remainder():
    a = _values()
    np.testing.assert_array_equal(wrap_angle(a), math.pi - np.mod(math.pi - a, 2.0 * math.pi))
    t = torch.as_tensor(a, dtype=torch.float32)
    assert torch.equal(wrap_angle(t), math.pi - torch.remainder(math.pi - t, 2.0 * math.pi))


def test_result_types():
    assert type(wrap_angle(4.0)) is float
    assert type(wrap_angle(4)) is float
    assert type(wrap_angle(np.float64(4.0))) is np.float64
    for arg in ([4.0, -4.0], (4, -4), np.array([4, -4]), np.array([4.0, -4.0], dtype=np.float32)):
        r = wrap_angle(arg)
        assert isinstance(r, np.ndarray) and r.dtype == np.float64 and r.shape == (2,)
    r = wrap_angle(np.array(4.0))
    assert r.dtype == np.float64 and r.shape == ()
    x = np.array([[4.0, -4.0], [10.0, 0.5]])
    assert wrap_angle(x).shape == (2, 2)
    assert x[0, 0] == 4.0  # the input is not changed in place


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_tensor_dtype_device_and_gradient_kept(dtype):
    t = torch.tensor([[4.0, -4.0], [10.0, 0.5]], dtype=dtype, requires_grad=True)
    w = wrap_angle(t)
    assert isinstance(w, torch.Tensor) and w.dtype == dtype and w.device == t.device and w.shape == t.shape
    w.sum().backward()
    assert torch.equal(t.grad, torch.ones_like(t))  # a shift by whole turns: derivative 1
    if torch.cuda.is_available():
        c = wrap_angle(t.detach().cuda())
        assert c.device.type == "cuda" and c.dtype == dtype
        torch.testing.assert_close(c.cpu(), w.detach())


def test_the_project_has_one_wrap_angle():
    """No second copy creeps back: one definition in the packages; the modules that use it import it."""
    from toast_controller import costs, feedback
    from toast_controller.dynamics import neural

    defs = [p for pkg in ("plant_models", "toast_controller", "scenarios", "tools")
            for p in (REPO / pkg).rglob("*.py") if "def wrap_angle" in p.read_text()]
    assert [p.relative_to(REPO).as_posix() for p in defs] == ["toast_controller/angles.py"]
    for mod in (costs, feedback, neural):
        assert mod.wrap_angle is wrap_angle


def test_module_does_not_import_torch():
    code = ("import sys; from toast_controller.angles import wrap_angle; "
            "assert wrap_angle(-3.5) > 0; assert 'torch' not in sys.modules")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
