"""tools/gain_analysis (issue 12, item 5): the closed-form continuous LQR gain that explains the
narrow pendulum gain range is checked against scipy's continuous Riccati solver, and the tool's
gain at an operating point is TOAST's (linearise, rate_convert, lqr_gain) on the analytic model."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from tools.gain_analysis import continuous_gain, gain_at


@pytest.mark.parametrize("a, b, q1, q2, r", [(15.0, 3.0, 1.0, 0.1, 0.001), (-15.0, 3.0, 1.0, 0.1, 0.1),
                                             (0.0, 2.0, 5.0, 1.0, 0.5)])
def test_closed_form_equals_scipy_continuous_are(a, b, q1, q2, r):
    A = np.array([[0.0, 1.0], [a, 0.0]])
    B = np.array([[0.0], [b]])
    P = scipy.linalg.solve_continuous_are(A, B, np.diag([q1, q2]), np.array([[r]]))
    K = (B.T @ P / r).reshape(-1)
    assert continuous_gain(a, b, q1, q2, r) == pytest.approx(tuple(K), rel=1e-9)


def test_gain_at_is_the_toast_gain_of_the_analytic_pendulum():
    from toast_controller.dynamics.analytic import PendulumDynamics
    from toast_controller.feedback import rate_convert
    from toast_controller.riccati import lqr_gain

    model = PendulumDynamics(dt=0.1, substeps=10)
    Q, R = np.diag([1.0, 0.1]), np.diag([0.001])
    g = gain_at(model, 0.0, Q, R)
    A2, B2 = rate_convert(np.array(g["A"]), np.array(g["B"]).reshape(2, 1), 0.01, 0.1)
    assert g["ok"] and g["K"] == pytest.approx(lqr_gain(A2, B2, Q, R).K.reshape(-1).tolist(), rel=1e-12)
    assert g["A"][1][0] == pytest.approx(15.0 * 0.1, rel=0.1)  # upright: gravity 3g/(2l) cos 0 over 0.1 s
    hanging = gain_at(model, math.pi, Q, R)
    assert 1.3 < g["K"][0] / hanging["K"][0] < 1.5  # the narrow range with the paper's weights
