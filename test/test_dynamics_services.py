"""
Check the message layer of the dynamics services (serialdyn_ros.ros.dynamics_services).

Requests are built as a client builds them; the responses are compared with the core
model (layouts as on the node's topics), and every refusal leaves ``success`` false with
the reason and nothing filled.
"""

import numpy as np
import pytest

from conftest import is_ci
from ros_helpers import numeric
from serialdyn_ros.core.control import actuated_indices, InverseDynamicsSolver


@pytest.fixture(scope='module')
def srv():
    try:
        from serialdyn_interfaces import srv as module
    except ImportError as error:
        if is_ci():
            pytest.fail(f'serialdyn_interfaces is not built: {error}')
        pytest.skip(f'serialdyn_interfaces is not built: {error} (run scripts/setup)')
    return module


@pytest.fixture(scope='module')
def layer():
    from serialdyn_ros.ros import dynamics_services
    return dynamics_services


def _matrix(msg):
    dims = msg.layout.dim
    assert [d.label for d in dims] in (['rows', 'cols'], ['points', 'modal'])
    assert dims[0].stride == dims[0].size * dims[1].size
    assert dims[1].stride == dims[1].size
    return np.asarray(msg.data).reshape(dims[0].size, dims[1].size)


def test_compute_dynamics_response_matches_the_model(srv, layer):
    model = numeric('flexible_small')
    context = layer.QueryContext(model)
    rng = np.random.default_rng(7)
    q, qd, qdd = (rng.uniform(-1, 1, model.size) for _ in range(3))
    order = rng.permutation(model.size)
    request = srv.ComputeDynamics.Request()
    request.state.name = [model.coordinates[i] for i in order]
    request.state.position = q[order].tolist()
    request.state.velocity = qd[order].tolist()
    request.accelerations = qdd[order].tolist()
    response = layer.fill_compute_dynamics(request, srv.ComputeDynamics.Response(), context)
    assert response.success, response.message
    assert response.message == ''
    assert list(response.coordinates) == list(model.coordinates)
    data = model.evaluate(q, qd, qdd)
    blocks = model.blocks(q)
    np.testing.assert_allclose(_matrix(response.inertia), data.M, rtol=1e-12)
    np.testing.assert_allclose(_matrix(response.coriolis), data.C, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(_matrix(response.inertia_load), blocks['M_LS'], rtol=1e-12)
    np.testing.assert_allclose(_matrix(response.inertia_coupling), blocks['M_cp'],
                               rtol=1e-12)
    np.testing.assert_allclose(response.gravity, data.G, rtol=1e-12)
    np.testing.assert_allclose(response.stiffness_forces, data.stiffness_forces, rtol=1e-12)
    np.testing.assert_allclose(response.generalized_forces, data.tau, rtol=1e-12)
    assert list(response.damping_forces) == [0.0] * model.size


def test_compute_dynamics_only_asked_terms_and_modal_note(srv, layer):
    model = numeric('flexible_small')
    request = srv.ComputeDynamics.Request()
    request.state.name = list(model.actuated)
    request.state.position = [0.1] * len(model.actuated)
    request.terms = ['gravity']
    response = layer.fill_compute_dynamics(request, srv.ComputeDynamics.Response(),
                                           layer.QueryContext(model))
    assert response.success
    modal = [c for c in model.coordinates if c not in model.actuated]
    assert response.message == f'not given, taken as 0: {", ".join(modal)}'
    assert len(response.gravity) == model.size
    assert len(response.inertia.data) == 0 and len(response.generalized_forces) == 0


@pytest.mark.parametrize('edit, reason', [
    (lambda r: setattr(r, 'terms', ['mass']), "unknown term(s) 'mass'"),
    (lambda r: setattr(r.state, 'name', list(r.state.name)[:-1]), 'missing joint(s)'),
    (lambda r: setattr(r.state, 'velocity', [float('nan')] * len(r.state.name)),
     'state.velocity[0] (base_x) is not finite'),
])
def test_compute_dynamics_refusals(srv, layer, edit, reason):
    model = numeric('case51')
    request = srv.ComputeDynamics.Request()
    request.state.name = list(model.coordinates)
    request.state.position = [0.0] * model.size
    edit(request)
    if len(request.state.position) != len(request.state.name):
        request.state.position = [0.0] * len(request.state.name)
    response = layer.fill_compute_dynamics(request, srv.ComputeDynamics.Response(),
                                           layer.QueryContext(model))
    assert not response.success
    assert reason in response.message
    assert len(response.coordinates) == 0 and len(response.inertia.data) == 0


def test_no_model_is_refused(srv, layer):
    response = layer.fill_compute_dynamics(srv.ComputeDynamics.Request(),
                                           srv.ComputeDynamics.Response(), None)
    assert not response.success and response.message == 'no model yet'
    response = layer.fill_inverse_dynamics(srv.InverseDynamics.Request(),
                                           srv.InverseDynamics.Response(), None)
    assert not response.success and response.first_violation == -1


def _trajectory_request(srv, names, P, V, A):
    from trajectory_msgs.msg import JointTrajectoryPoint
    request = srv.InverseDynamics.Request()
    request.trajectory.joint_names = list(names)
    for k in range(len(P)):
        point = JointTrajectoryPoint()
        point.positions, point.velocities, point.accelerations = P[k], V[k], A[k]
        point.time_from_start.sec = k
        request.trajectory.points.append(point)
    return request


def test_inverse_dynamics_response_matches_the_solver(srv, layer):
    model = numeric('flexible_small')
    r = actuated_indices(model.coordinates, model.actuated)
    solver = InverseDynamicsSolver(model.size, r, model.input_matrix())
    rng = np.random.default_rng(11)
    names = list(model.actuated)
    k = len(names)
    P = [rng.uniform(-1, 1, k).tolist() for _ in range(5)]
    V = [rng.uniform(-1, 1, k).tolist() for _ in range(5)]
    A = [rng.uniform(-1, 1, k).tolist() for _ in range(5)]
    request = _trajectory_request(srv, names, P, V, A)
    context = layer.QueryContext(model, solver, max_effort=0.0, max_points=5)
    response = layer.fill_inverse_dynamics(request, srv.InverseDynamics.Response(), context)
    assert response.success, response.message
    assert list(response.trajectory.joint_names) == names
    assert [p.time_from_start.sec for p in response.trajectory.points] == list(range(5))
    modal = [i for i in range(model.size) if i not in set(r.tolist())]
    assert list(response.modal_coordinates) == [model.coordinates[i] for i in modal]
    acc = _matrix(response.modal_accelerations)
    assert acc.shape == (5, len(modal))
    for j in range(5):
        q, qd = np.zeros(model.size), np.zeros(model.size)
        q[r], qd[r] = P[j], V[j]
        data = model.evaluate(q, qd)
        expected = solver.solve(data.M, data.tau, np.asarray(A[j]))
        np.testing.assert_allclose(response.trajectory.points[j].effort, expected.tau,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(acc[j], expected.qdd[modal], rtol=1e-12, atol=1e-12)
    assert response.first_violation == -1 and response.max_effort == 0.0
    too_many = layer.QueryContext(model, solver, max_points=4)
    refused = layer.fill_inverse_dynamics(request, srv.InverseDynamics.Response(), too_many)
    assert not refused.success
    assert refused.message == 'trajectory: 5 points, more than max_trajectory_points (4)'
    assert len(refused.trajectory.points) == 0


def test_inverse_dynamics_reports_the_first_point_over_max_effort(srv, layer):
    model = numeric('case51')
    names = list(model.actuated)
    P = [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
         [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
    A = [[0.0] * 6, [0.0] * 6, [5.0] * 6]
    request = _trajectory_request(srv, names, P, [[]] * 3, A)
    rest = np.abs(model.gravity_vector(np.zeros(6))).max()
    context = layer.QueryContext(model, max_effort=rest * 1.01 + 1e-9)
    response = layer.fill_inverse_dynamics(request, srv.InverseDynamics.Response(), context)
    assert response.success
    assert response.first_violation == 2
    assert response.message == f'point 2 exceeds max_effort {context.max_effort:g}'
