"""
Check the ROS-free logic of the dynamics services (serialdyn_ros.core.queries).

The terms are checked in model order for requests in any name order; the inverse dynamics
through the equations of motion (M qdd + h = B tau with the returned efforts and modal
accelerations, the actuated accelerations those asked for); every refusal names its reason.
"""

import numpy as np
import pytest

from ros_helpers import numeric
from serialdyn_ros.core.control import actuated_indices, InverseDynamicsSolver
from serialdyn_ros.core.queries import (
    compute_dynamics, DEFAULT_MAX_POINTS, inverse_dynamics, QueryError, TERM_NAMES)

RNG_SEED = 16


def _state(model, rng):
    return rng.uniform(-1.0, 1.0, model.size), rng.uniform(-1.0, 1.0, model.size)


@pytest.mark.parametrize('name', ['case51', 'flexible_small'])
def test_terms_in_model_order_for_any_name_order(name):
    model = numeric(name)
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(5):
        q, qd = _state(model, rng)
        qdd = rng.uniform(-2.0, 2.0, model.size)
        order = rng.permutation(model.size)
        names = [model.coordinates[i] for i in order]
        answer = compute_dynamics(model, names, q[order], qd[order], qdd[order])
        assert answer.coordinates == model.coordinates
        assert answer.defaulted == ()
        assert set(answer.terms) == set(TERM_NAMES)
        M = model.mass_matrix(q)
        C = model.coriolis_matrix(q, qd)
        G = model.gravity_vector(q)
        Kq = model.stiffness_matrix() @ q
        np.testing.assert_allclose(answer.terms['inertia'], M, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(answer.terms['coriolis'], C, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(answer.terms['gravity'], G, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(answer.terms['stiffness_forces'], Kq, rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(answer.terms['generalized_forces'],
                                   M @ qdd + C @ qd + Kq + G, rtol=1e-10, atol=1e-10)
        blocks = model.blocks(q)
        np.testing.assert_allclose(answer.terms['inertia_load'], blocks['M_LS'], rtol=1e-12)
        np.testing.assert_allclose(answer.terms['inertia_coupling'], blocks['M_cp'],
                                   rtol=1e-12, atol=1e-12)
        n_large = blocks['M_LS'].shape[0]
        # M_cp is M's off-diagonal block (large-arm rows, small-arm columns).
        np.testing.assert_allclose(answer.terms['inertia_coupling'], M[:n_large, n_large:],
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(answer.terms['damping_forces'], np.zeros(model.size))


def test_only_the_asked_terms_and_zero_defaults():
    model = numeric('case51')
    q = np.linspace(-0.5, 0.5, model.size)
    answer = compute_dynamics(model, model.coordinates, q, terms=['gravity', 'inertia'])
    assert set(answer.terms) == {'gravity', 'inertia'}
    np.testing.assert_allclose(answer.terms['gravity'], model.gravity_vector(q), rtol=1e-12)
    full = compute_dynamics(model, model.coordinates, q)
    # no velocities, no accelerations: C qd = 0 and generalized forces = K q + G
    np.testing.assert_allclose(full.terms['generalized_forces'],
                               model.gravity_vector(q) + model.stiffness_matrix() @ q,
                               rtol=1e-12, atol=1e-12)


def test_modal_coordinates_default_to_zero_and_are_named():
    model = numeric('flexible_small')
    modal = [c for c in model.coordinates if c not in model.actuated]
    assert modal
    rng = np.random.default_rng(RNG_SEED)
    q_r = rng.uniform(-1.0, 1.0, len(model.actuated))
    answer = compute_dynamics(model, model.actuated, q_r)
    assert answer.defaulted == tuple(modal)
    q = np.zeros(model.size)
    q[actuated_indices(model.coordinates, model.actuated)] = q_r
    np.testing.assert_allclose(answer.terms['inertia'], model.mass_matrix(q), rtol=1e-12)


@pytest.mark.parametrize('change, reason', [
    (lambda n, p, v, a, t: (n[:-1], p[:-1], v[:-1], a, t), 'missing joint(s) elbow'),
    (lambda n, p, v, a, t: (n[:-1] + ['elbw'], p, v, a, t), "unknown coordinate(s) 'elbw'"),
    (lambda n, p, v, a, t: (n[:-1] + [n[0]], p, v, a, t), "duplicate name(s) 'base_x'"),
    (lambda n, p, v, a, t: (n, p[:-1], v, a, t), 'state.position has 5 values, expected 6'),
    (lambda n, p, v, a, t: (n, p, v[:2], a, t), 'state.velocity has 2 values, expected 0 or 6'),
    (lambda n, p, v, a, t: (n, p, v, [0.0] * 7, t), 'accelerations has 7 values'),
    (lambda n, p, v, a, t: (n, p[:2] + [float('nan')] + p[3:], v, a, t),
     'state.position[2] (base_yaw) is not finite: nan'),
    (lambda n, p, v, a, t: (n, p, v[:4] + [float('inf')] + v[5:], a, t),
     'state.velocity[4] (shoulder_pitch) is not finite: inf'),
    (lambda n, p, v, a, t: (n, p, v, [0.0] * 5 + [2e6], t),
     'accelerations[5] (elbow) is beyond +-1e+06: 2000000.0'),
    (lambda n, p, v, a, t: (n, [-1.5e6] + p[1:], v, a, t),
     'state.position[0] (base_x) is beyond +-1e+06'),
    (lambda n, p, v, a, t: (n, p, v, a, ['inertia', 'mass']),
     "terms: unknown term(s) 'mass' (known: inertia, coriolis"),
])
def test_bad_requests_are_refused_with_the_reason(change, reason):
    model = numeric('case51')
    names = list(model.coordinates)
    args = change(names, [0.1] * 6, [0.2] * 6, [], [])
    with pytest.raises(QueryError) as error:
        compute_dynamics(model, *args)
    assert reason in str(error.value)


# -- inverse dynamics -------------------------------------------------------------------------

def _trajectory(model, names, points, rng):
    k = len(names)
    return ([rng.uniform(-1.0, 1.0, k).tolist() for _ in range(points)],
            [rng.uniform(-1.0, 1.0, k).tolist() for _ in range(points)],
            [rng.uniform(-2.0, 2.0, k).tolist() for _ in range(points)])


@pytest.mark.parametrize('name', ['case51', 'flexible_small', 'case52'])
def test_inverse_dynamics_satisfies_the_equations_of_motion(name):
    model = numeric(name)
    rng = np.random.default_rng(RNG_SEED)
    r = actuated_indices(model.coordinates, model.actuated)
    B = model.input_matrix()
    names = list(reversed(model.actuated))
    P, V, A = _trajectory(model, names, 6, rng)
    answer = inverse_dynamics(model, names, P, V, A)
    modal = [i for i in range(model.size) if i not in set(r.tolist())]
    assert answer.modal_coordinates == tuple(model.coordinates[i] for i in modal)
    assert answer.modal_accelerations.shape == (6, len(modal))
    assert answer.first_violation == -1
    position = {n: i for i, n in enumerate(model.coordinates)}
    for k in range(6):
        q, qd, qdd = np.zeros(model.size), np.zeros(model.size), np.zeros(model.size)
        for i, joint in enumerate(names):
            q[position[joint]], qd[position[joint]] = P[k][i], V[k][i]
            qdd[position[joint]] = A[k][i]
        qdd[modal] = answer.modal_accelerations[k]
        tau = np.zeros(len(model.actuated))
        for i, joint in enumerate(names):
            tau[model.actuated.index(joint)] = answer.efforts[k, i]
        M = model.mass_matrix(q)
        h = (model.coriolis_matrix(q, qd) @ qd + model.stiffness_matrix() @ q
             + model.gravity_vector(q))
        scale = 1.0 + np.abs(M @ qdd).max() + np.abs(h).max()
        np.testing.assert_allclose(M @ qdd + h, B @ tau, rtol=0, atol=1e-10 * scale)


def test_inverse_dynamics_equals_the_node_solver_point_by_point():
    model = numeric('flexible_small')
    rng = np.random.default_rng(RNG_SEED + 1)
    r = actuated_indices(model.coordinates, model.actuated)
    names = list(model.coordinates)  # modal state given too
    P, V, A = _trajectory(model, names, 4, rng)
    answer = inverse_dynamics(model, names, P, V, A)
    solver = InverseDynamicsSolver(model.size, r, model.input_matrix())
    for k in range(4):
        q, qd, qdd = np.array(P[k]), np.array(V[k]), np.array(A[k])
        data = model.evaluate(q, qd)
        expected = solver.solve(data.M, data.tau, qdd[r])
        np.testing.assert_allclose(answer.efforts[k, r], expected.tau, rtol=1e-12, atol=1e-12)
        modal = [i for i in range(model.size) if i not in set(r.tolist())]
        np.testing.assert_array_equal(answer.efforts[k, modal], 0.0)
        np.testing.assert_allclose(answer.modal_accelerations[k], expected.qdd[modal],
                                   rtol=1e-12, atol=1e-12)


def test_first_violation_is_the_first_point_over_max_effort():
    model = numeric('case51')
    names = list(model.actuated)
    # static points, raising the elbow: gravity torque grows with cos of the arm angle
    P = [[0.0, 0.0, 0.0, 0.0, -1.5 + 0.3 * k, 0.0] for k in range(6)]
    V = [[] for _ in P]
    A = [[] for _ in P]
    free = inverse_dynamics(model, names, P, V, A)
    peaks = np.abs(free.efforts).max(axis=1)
    limit = 0.5 * (peaks.min() + peaks.max())
    expected = int(np.flatnonzero(peaks > limit)[0])
    answer = inverse_dynamics(model, names, P, V, A, max_effort=limit)
    assert answer.first_violation == expected
    assert answer.max_effort == limit
    np.testing.assert_array_equal(answer.efforts, free.efforts)
    # the gravity torque of the elbow at rest equals G at that configuration
    for k, point in enumerate(P):
        np.testing.assert_allclose(free.efforts[k], model.gravity_vector(np.array(point)),
                                   rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('edit, reason', [
    (lambda P, V, A: ([], [], []), 'trajectory: no points'),
    (lambda P, V, A: (P, V[:1], A), 'one entry per point'),
    (lambda P, V, A: (P[:1] + [P[1][:3]] + P[2:], V, A),
     'trajectory.points[1].positions has 3 values, expected 6'),
    (lambda P, V, A: (P, V, A[:2] + [[0.0] * 5 + [float('nan')]]),
     'trajectory.points[2].accelerations[5] (elbow) is not finite: nan'),
    (lambda P, V, A: (P, [[]] * 2 + [[3e6] * 6], A),
     'trajectory.points[2].velocities[0] (base_x) is beyond +-1e+06'),
])
def test_bad_trajectories_are_refused_with_the_reason(edit, reason):
    model = numeric('case51')
    P = [[0.1] * 6 for _ in range(3)]
    V = [[] for _ in range(3)]
    A = [[] for _ in range(3)]
    with pytest.raises(QueryError) as error:
        inverse_dynamics(model, list(model.actuated), *edit(P, V, A))
    assert reason in str(error.value)


def test_trajectory_names_are_checked_and_points_bounded():
    model = numeric('case51')
    names = list(model.actuated)
    P = [[0.0] * 6] * 4
    E = [[]] * 4
    with pytest.raises(QueryError, match='trajectory.joint_names: missing joint'):
        inverse_dynamics(model, names[1:], [p[1:] for p in P], E, E)
    with pytest.raises(QueryError, match=r'4 points, more than max_trajectory_points \(3\)'):
        inverse_dynamics(model, names, P, E, E, max_points=3)
    assert DEFAULT_MAX_POINTS >= 1000
    assert inverse_dynamics(model, names, P, E, E, max_points=4).efforts.shape == (4, 6)


def test_pause_is_called_after_every_point():
    model = numeric('case51')
    calls = []
    inverse_dynamics(model, list(model.actuated), [[0.0] * 6] * 7, [[]] * 7, [[]] * 7,
                     pause=lambda: calls.append(1))
    assert len(calls) == 7


def test_near_singular_points_are_refused_with_their_index():
    model = numeric('case51')
    r = actuated_indices(model.coordinates, model.actuated)
    strict = InverseDynamicsSolver(model.size, r, model.input_matrix(), max_condition=1.0001)
    with pytest.raises(QueryError, match=r'trajectory.points\[0\]: M is near-singular'):
        inverse_dynamics(model, list(model.actuated), [[0.0] * 6], [[]], [[]], solver=strict)
