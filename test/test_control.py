"""
Check the computed-torque law (serialdyn_ros.core.control) by independent routes.

The efforts are plugged into the forward dynamics (``NumericModel.forward_dynamics``, a
separate solve of ``M qdd = B tau - h``): the actuated accelerations must equal the
reference acceleration ``a_r`` and the free (modal) accelerations must equal those the law
reports.  The rigid case is also compared with ``tau = M a + C qd + G``, the clamped-mode
case with the Schur-complement formula written out with explicit inverses.  The trajectory
sampler is checked on polynomials it must reproduce exactly.
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest

import ros_helpers
from serialdyn_ros.core.control import (
    actuated_indices, broadcast_gains, ComputedTorque, InverseDynamicsSolver,
    reference_acceleration, sample_trajectory, SingularityError)


CASES = ('case51', 'case52', 'flexible_small')


@pytest.fixture(scope='module', params=CASES)
def model(request):
    """Return a compiled model of each test system (derived once per module)."""
    return ros_helpers.numeric(request.param)


def _state(model, rng):
    q = rng.uniform(-1.0, 1.0, model.size)
    qd = rng.uniform(-1.0, 1.0, model.size)
    return q, qd


def _h(model, q, qd):
    """Return the bias C qd + D qd + K q + G (D: the structural damping of 5.2)."""
    return (model.coriolis_matrix(q, qd) @ qd + model.damping_forces(qd)
            + model.stiffness_forces(q) + model.gravity_vector(q))


def test_efforts_give_the_reference_acceleration(model):
    """Forward dynamics with the law's efforts reproduces a_r on the actuated joints."""
    rng = np.random.default_rng(11)
    r = actuated_indices(model.coordinates, model.actuated)
    solver = InverseDynamicsSolver(model.size, r, model.input_matrix())
    for _ in range(5):
        q, qd = _state(model, rng)
        a_r = rng.uniform(-2.0, 2.0, r.size)
        result = solver.solve(model.mass_matrix(q), _h(model, q, qd), a_r)
        qdd = model.forward_dynamics(q, qd, result.tau)
        assert_allclose(qdd[r], a_r, rtol=1e-8, atol=1e-8)
        assert_allclose(qdd, result.qdd, rtol=1e-8, atol=1e-8)
        assert np.all(np.isfinite(result.tau))


def test_rigid_law_is_mass_times_acceleration_plus_bias():
    """For a rigid system, tau = M a + C qd + G (B = identity)."""
    model = ros_helpers.numeric('case51')
    rng = np.random.default_rng(3)
    law = ComputedTorque(model, kp=[0.0], kd=[0.0])
    for _ in range(5):
        q, qd = _state(model, rng)
        a = rng.uniform(-1.0, 1.0, model.size)
        result = law.efforts(q, qd, q, qd, a)
        M = model.mass_matrix(q)
        expected = M @ a + model.coriolis_matrix(q, qd) @ qd + model.gravity_vector(q)
        assert_allclose(result.tau, expected, rtol=1e-10, atol=1e-10)


def test_clamped_modes_match_the_schur_complement_formula():
    """Match tau = (M_rr - M_rf M_ff^-1 M_fr) a_r + h_r - M_rf M_ff^-1 h_f (clamped)."""
    model = ros_helpers.numeric('case52')
    r = actuated_indices(model.coordinates, model.actuated)
    f = np.array([i for i in range(model.size) if i not in r])
    assert f.size == 2
    rng = np.random.default_rng(5)
    solver = InverseDynamicsSolver(model.size, r, model.input_matrix())
    for _ in range(5):
        q, qd = _state(model, rng)
        a_r = rng.uniform(-1.0, 1.0, r.size)
        M = model.mass_matrix(q)
        h = _h(model, q, qd)
        inv_ff = np.linalg.inv(M[np.ix_(f, f)])
        M_rf = M[np.ix_(r, f)]
        expected = ((M[np.ix_(r, r)] - M_rf @ inv_ff @ M[np.ix_(f, r)]) @ a_r
                    + h[r] - M_rf @ inv_ff @ h[f])
        assert_allclose(solver.solve(M, h, a_r).tau, expected, rtol=1e-9, atol=1e-9)


def test_gains_enter_the_reference_acceleration(model):
    """The law tracks a_r = qdd_d + kd (qd_d - qd) + kp (q_d - q) with per-joint gains."""
    rng = np.random.default_rng(7)
    n = len(model.actuated)
    kp = rng.uniform(10.0, 100.0, n)
    kd = rng.uniform(1.0, 20.0, n)
    law = ComputedTorque(model, kp=kp, kd=kd)
    r = law.actuated_index
    q, qd = _state(model, rng)
    q_d, qd_d, qdd_d = (rng.uniform(-1.0, 1.0, n) for _ in range(3))
    result = law.efforts(q, qd, q_d, qd_d, qdd_d)
    qdd = model.forward_dynamics(q, qd, result.tau)
    expected = np.array([qdd_d[i] + kd[i] * (qd_d[i] - qd[r[i]]) + kp[i] * (q_d[i] - q[r[i]])
                         for i in range(n)])
    assert_allclose(qdd[r], expected, rtol=1e-8, atol=1e-8)
    assert_allclose(reference_acceleration(q[r], qd[r], q_d, qd_d, qdd_d, kp, kd), expected)


def test_general_input_matrix_solves_the_equations_of_motion():
    """With B_f != 0 the square system is solved: M qdd + h = B tau and qdd_r = a_r."""
    rng = np.random.default_rng(13)
    size, r = 5, np.array([0, 2, 3])
    A = rng.normal(size=(size, size))
    M = A @ A.T + size * np.eye(size)
    B = np.zeros((size, r.size))
    B[r, np.arange(r.size)] = 1.0
    B[1, 0], B[4, 2] = 0.7, -0.3
    h = rng.normal(size=size)
    a_r = rng.normal(size=r.size)
    result = InverseDynamicsSolver(size, r, B).solve(M, h, a_r)
    assert_allclose(M @ result.qdd + h, B @ result.tau, rtol=1e-10, atol=1e-10)
    assert_allclose(result.qdd[r], a_r)


def test_near_singular_inertia_is_refused():
    """An ill-conditioned or indefinite M raises SingularityError instead of huge efforts."""
    solver = InverseDynamicsSolver(3, [0, 1], np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]),
                                   max_condition=1e6)
    h, a_r = np.zeros(3), np.ones(2)
    with pytest.raises(SingularityError, match='condition number'):
        solver.solve(np.diag([1.0, 1.0, 1e-9]), h, a_r)
    with pytest.raises(SingularityError, match='not positive definite'):
        solver.solve(np.diag([1.0, -1.0, 1.0]), h, a_r)
    result = solver.solve(np.diag([1.0, 2.0, 3.0]), h, a_r)
    assert_allclose(result.tau, [1.0, 2.0])


def test_bad_arguments_are_reported():
    """Gains of the wrong length, negative gains and unknown joints give clear errors."""
    assert_allclose(broadcast_gains([5.0], 3, 'kp'), [5.0, 5.0, 5.0])
    with pytest.raises(ValueError, match='kp must have 1 or 3 values'):
        broadcast_gains([1.0, 2.0], 3, 'kp')
    with pytest.raises(ValueError, match='kd must be finite and non-negative'):
        broadcast_gains([-1.0], 2, 'kd')
    with pytest.raises(ValueError, match='not coordinates'):
        actuated_indices(('a', 'b'), ('a', 'c'))
    with pytest.raises(ValueError, match='input matrix'):
        InverseDynamicsSolver(3, [0], np.zeros((3, 2)))


def test_hermite_sampling_reproduces_a_cubic():
    """Cubic Hermite with exact velocities reproduces a cubic and its derivatives."""
    coeffs = np.array([[0.3, -1.0, 0.5, 2.0], [1.0, 0.0, -0.2, 0.1]])  # per joint, t^0..t^3

    def poly(t, d):
        c = coeffs
        if d == 0:
            return c[:, 0] + c[:, 1] * t + c[:, 2] * t ** 2 + c[:, 3] * t ** 3
        if d == 1:
            return c[:, 1] + 2 * c[:, 2] * t + 3 * c[:, 3] * t ** 2
        return 2 * c[:, 2] + 6 * c[:, 3] * t

    times = np.array([0.0, 0.4, 1.0, 1.7])
    positions = np.array([poly(t, 0) for t in times])
    velocities = np.array([poly(t, 1) for t in times])
    for t in np.linspace(0.01, 1.69, 23):
        pos, vel, acc = sample_trajectory(times, positions, velocities, None, t)
        assert_allclose(pos, poly(t, 0), atol=1e-12)
        assert_allclose(vel, poly(t, 1), atol=1e-11)
        assert_allclose(acc, poly(t, 2), atol=1e-10)


def test_linear_sampling_and_hold():
    """Without velocities: linear; outside the points: hold with zero rates; one point."""
    times = np.array([1.0, 2.0, 4.0])
    positions = np.array([[0.0], [1.0], [-1.0]])
    accelerations = np.array([[0.0], [2.0], [4.0]])
    pos, vel, acc = sample_trajectory(times, positions, None, accelerations, 3.0)
    assert_allclose([pos[0], vel[0], acc[0]], [0.0, -1.0, 3.0])
    pos, vel, acc = sample_trajectory(times, positions, None, None, 0.5)
    assert_allclose([pos[0], vel[0], acc[0]], [0.0, 0.0, 0.0])
    pos, vel, acc = sample_trajectory(times, positions, None, None, 9.0)
    assert_allclose([pos[0], vel[0], acc[0]], [-1.0, 0.0, 0.0])
    pos, vel, acc = sample_trajectory(times[:1], positions[:1] + 2.0, np.array([[0.5]]),
                                      None, 7.0)
    assert_allclose([pos[0], vel[0], acc[0]], [2.0, 0.5, 0.0])


# -- the controller's whole update (ComputedTorque.step, used by dynamics_node) ---------------

def _setpoint(q_d):
    zero = np.zeros(len(q_d))
    return lambda t: (np.asarray(q_d, dtype=float), zero, zero)


def test_step_without_prediction_is_the_law(model):
    """step() at prediction 0 gives efforts(); the terms are the model's at the state."""
    rng = np.random.default_rng(21)
    law = ComputedTorque(model, kp=[40.0], kd=[9.0])
    r = law.actuated_index
    for _ in range(3):
        q, qd = _state(model, rng)
        q_d = rng.uniform(-1.0, 1.0, r.size)
        step = law.step(q, qd, 0.0, _setpoint(q_d))
        assert step.problem == '', step.reason
        expected = law.efforts(q, qd, q_d, np.zeros(r.size), np.zeros(r.size)).tau
        assert_allclose(step.tau, expected, rtol=1e-10, atol=1e-10)
        assert_allclose(step.command, expected, rtol=1e-10, atol=1e-10)
        assert_allclose(step.terms[0], model.mass_matrix(q), rtol=1e-12, atol=1e-12)
        assert_allclose(step.terms[2], model.gravity_vector(q), rtol=1e-12, atol=1e-12)


def test_step_prediction_uses_the_state_ahead_under_the_last_command(model):
    """With prediction_time h the law runs at q + h qd + h^2/2 qdd, qd + h qdd (qdd under
    the last command, from the model's forward dynamics) and the reference at t + h."""
    rng = np.random.default_rng(22)
    horizon = 0.004
    law = ComputedTorque(model, kp=[40.0], kd=[9.0], prediction_time=horizon)
    r = law.actuated_index
    q, qd = _state(model, rng)
    seen = []

    def reference(t):
        seen.append(t)
        return np.full(r.size, 0.3), np.zeros(r.size), np.zeros(r.size)

    first = law.step(q, qd, 2.0, reference)
    assert seen == [2.0 + horizon]
    applied = first.command.copy()
    q2, qd2 = _state(model, rng)
    second = law.step(q2, qd2, 3.0, reference)
    qdd = model.forward_dynamics(q2, qd2, applied)
    qp = q2 + horizon * qd2 + 0.5 * horizon ** 2 * qdd
    qdp = qd2 + horizon * qdd
    expected = law.efforts(qp, qdp, np.full(r.size, 0.3), np.zeros(r.size),
                           np.zeros(r.size)).tau
    assert_allclose(second.tau, expected, rtol=1e-8, atol=1e-8)
    # the terms published are those of the measured state, not the predicted one
    assert_allclose(second.terms[0], model.mass_matrix(q2), rtol=1e-12, atol=1e-12)


def test_step_clamps_to_max_effort_and_refuses_beyond_the_limit():
    """max_effort clamps (saturated), efforts beyond effort_limit are refused with a reason."""
    model = ros_helpers.numeric('case51')
    rng = np.random.default_rng(23)
    q, qd = _state(model, rng)
    law = ComputedTorque(model, kp=[100.0], kd=[20.0], max_effort=0.5)
    far = np.full(len(model.actuated), 50.0)
    step = law.step(q, qd, 0.0, _setpoint(far))
    assert step.saturated and np.all(np.abs(step.command) <= 0.5)
    free = law.efforts(q, qd, far, np.zeros(far.size), np.zeros(far.size)).tau
    assert_allclose(step.command, np.clip(free, -0.5, 0.5))
    assert_allclose(law.applied, step.command)
    limited = ComputedTorque(model, kp=[100.0], kd=[20.0], effort_limit=1e3)
    refused = limited.step(q, qd, 0.0, _setpoint(np.full(far.size, 1e5)))
    assert refused.problem == 'beyond_limit' and refused.command is None
    assert 'beyond' in refused.reason
    assert refused.terms is not None          # the terms are still those of the state
    assert_allclose(limited.applied, 0.0)     # nothing was sent


def test_step_refuses_non_finite_terms_and_a_singular_inertia():
    """Terms beyond term_limit give non_finite; a bound max_condition gives singular."""
    model = ros_helpers.numeric('case51')
    q = np.zeros(model.size)
    qd = np.full(model.size, 1e5)
    law = ComputedTorque(model, kp=[1.0], kd=[1.0], term_limit=1e3)
    step = law.step(q, qd, 0.0, _setpoint(np.zeros(len(model.actuated))))
    assert step.problem == 'non_finite' and step.terms is None and step.command is None
    strict = ComputedTorque(model, kp=[1.0], kd=[1.0], max_condition=1.0 + 1e-9)
    step = strict.step(q, np.zeros(model.size), 0.0, _setpoint(np.zeros(len(model.actuated))))
    assert step.problem == 'singular' and 'near-singular' in step.reason


def test_gains_beyond_the_limit_are_refused():
    """kp/kd above GAIN_LIMIT are refused (absurd gains give absurd efforts)."""
    from serialdyn_ros.core.control import GAIN_LIMIT
    with pytest.raises(ValueError, match='at most'):
        broadcast_gains([GAIN_LIMIT * 10], 2, 'kp')
    assert_allclose(broadcast_gains([GAIN_LIMIT], 2, 'kp'), [GAIN_LIMIT] * 2)
