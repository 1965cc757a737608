r"""
Check the tip-wrench mapping (serialdyn_ros.core.disturbance) by virtual work.

Independent route: central finite differences of the tip transform :math:`T(q)` along a
random virtual displacement :math:`\delta q` give :math:`\delta p` and :math:`\delta\theta`
(:math:`[\delta\theta]_\times \approx (R(q + \epsilon\delta q) - R(q - \epsilon\delta q))
R^T / 2\epsilon`); the virtual work of the wrench :math:`f^T\delta p + m^T\delta\theta`
(base-frame :math:`f = R f_t`, :math:`m = R m_t`) must equal :math:`Q^T\delta q`.  The tip
position is also checked against the large arm's rigid geometry (two 3 m links, modes at
rest).
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest

import ros_helpers
from serialdyn_ros.core.disturbance import TipWrench


@pytest.fixture(scope='module')
def setup():
    model = ros_helpers.numeric('case52')
    system = ros_helpers.system('case52')
    return model, TipWrench(system, model.coordinates, model.values)


def _skew_vector(W):
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def test_virtual_work_matches_finite_differences(setup):
    model, wrench = setup
    rng = np.random.default_rng(12)
    eps = 1e-6
    for _ in range(5):
        q = rng.uniform(-1.0, 1.0, model.size)
        q[[2, 3]] *= 0.05
        force, torque = rng.normal(size=3) * 50.0, rng.normal(size=3) * 5.0
        Q = wrench.generalized_force(q, force, torque)
        _, R = wrench.transform(q)
        for _ in range(3):
            dq = rng.normal(size=model.size)
            p_plus, R_plus = wrench.transform(q + eps * dq)
            p_minus, R_minus = wrench.transform(q - eps * dq)
            dp = (p_plus - p_minus) / (2 * eps)
            dtheta = _skew_vector((R_plus - R_minus) @ R.T / (2 * eps))
            work = (R @ force) @ dp + (R @ torque) @ dtheta
            assert Q @ dq == pytest.approx(work, rel=1e-6, abs=1e-6)
        small = [model.coordinates.index(n) for n in ('sam_joint1', 'sam_joint2')]
        assert not np.any(Q[small])


def test_tip_position_is_the_rigid_geometry_at_rest(setup):
    model, wrench = setup
    q = np.zeros(model.size)
    q[0], q[1] = 0.4, -0.7
    p, R = wrench.transform(q)
    expected = 3.0 * np.array([np.cos(0.4) + np.cos(-0.3), np.sin(0.4) + np.sin(-0.3), 0.0])
    assert_allclose(p, expected, atol=1e-12)
    assert_allclose(R[:2, :2], [[np.cos(-0.3), -np.sin(-0.3)], [np.sin(-0.3), np.cos(-0.3)]],
                    atol=1e-12)
    # a force along the tip's y bends the beams: the modal rows are not zero
    Q = wrench.generalized_force(q, [0.0, 100.0, 0.0])
    assert np.all(np.abs(Q[[2, 3]]) > 1.0)
