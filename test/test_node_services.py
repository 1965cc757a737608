"""
Integration tests of ``~/compute_dynamics`` and ``~/inverse_dynamics`` on a running node.

One installed ``dynamics_node`` serves the mobile manipulator with a flexible forearm (an
underactuated system: one modal coordinate, damped) with ``values.m5`` set by its params
file.  The
answers are compared with the installed ``serialdyn eval`` on the same description and model
cache (to 1e-12), the inverse dynamics with the node's law solved here from
``compute_dynamics``' M and h and eval's B (:class:`~serialdyn_ros.core.control.
InverseDynamicsSolver`), point by point.  Bad requests are refused with their reason.  While
joint states stream (rate-limited lockstep, at most 1 kHz, every state resent until answered),
the services answer correctly within their timeout, no state goes unanswered and states are
answered while the services compute (the state path is not behind them).  The answer times
are in ``bench/bench_services.py``, never asserted here.
"""

import json
import math
import signal
import subprocess
import threading
import time

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectoryPoint
import yaml

import ros_helpers
from ros_helpers import Process, RosClient
from serialdyn_ros.core.control import actuated_indices, InverseDynamicsSolver
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.pipeline import build_model

pytestmark = pytest.mark.integration

NODE = '/services_test_node'
M5 = 4.5
MAX_POINTS = 2000
TIMEOUT = 30.0
TERMS = ('inertia', 'coriolis', 'inertia_load', 'inertia_coupling', 'gravity',
         'stiffness_forces', 'damping_forces', 'generalized_forces')


@pytest.fixture(scope='module')
def srv():
    from serialdyn_interfaces import srv as module
    return module


@pytest.fixture(scope='module')
def work(tmp_path_factory):
    """Return a directory with the description and a model cache warmed for it."""
    root = tmp_path_factory.mktemp('services')
    doc = ros_helpers.flexible_small_document()
    doc['small_arm']['joints'][2]['link']['flexible']['damping_ratio'] = 0.05  # D != 0
    (root / 'system.yaml').write_text(yaml.safe_dump(doc))
    build_model(system_from_document(doc), cache_dir=str(root / 'cache' / 'serialdyn_ros'))
    return root


@pytest.fixture(scope='module')
def ros():
    client = RosClient('services_test_client')
    yield client
    client.close()


@pytest.fixture(scope='module')
def node(installed_prefix, work, ros, srv):
    params = {'system_file': str(work / 'system.yaml'),
              'cache_dir': str(work / 'cache' / 'serialdyn_ros'), 'values': {'m5': M5},
              'state_timeout': 0.5, 'max_trajectory_points': MAX_POINTS}
    (work / 'params.yaml').write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    process = Process(ros_helpers.executable(installed_prefix, 'dynamics_node'),
                      ['--ros-args', '--params-file', str(work / 'params.yaml'),
                       '-r', f'__node:={NODE[1:]}'],
                      ros_helpers.node_env(installed_prefix, work / 'xdg'), work / 'logs')
    client = ros.node.create_client(srv.ComputeDynamics, NODE + '/compute_dynamics')
    try:
        ros_helpers.wait_until(lambda: client.service_is_ready() or not process.alive(), 60.0,
                               f'{NODE}/compute_dynamics (log {process.log})')
    finally:
        ros.node.destroy_client(client)
    assert process.alive(), process.output()
    yield process
    if process.alive():
        assert process.stop(signal.SIGINT) == 0, process.output()[-3000:]


@pytest.fixture(scope='module')
def coordinates(node, ros):
    from std_srvs.srv import Trigger
    doc = json.loads(ros.call(Trigger, NODE + '/describe').message)
    return doc['coordinates'], doc['actuated']


def _eval(installed_prefix, work, q, qd, qdd, values):
    """Return ``serialdyn eval``'s JSON for the state (installed CLI, same cache)."""
    exe = ros_helpers.executable(installed_prefix, 'serialdyn')
    words = [str(exe), 'eval', str(work / 'system.yaml'), '--cache-dir',
             str(work / 'cache' / 'serialdyn_ros')]
    for option, values_ in (('--q', q), ('--qd', qd), ('--qdd', qdd)):
        words += [option] + [repr(float(v)) for v in values_]
    words += ['--set'] + [f'{k}={v!r}' for k, v in values.items()]
    result = subprocess.run(words, capture_output=True, text=True, timeout=120,
                            env=ros_helpers.node_env(installed_prefix, work / 'xdg'))
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def _matrix(msg):
    dims = msg.layout.dim
    assert [d.label for d in dims] == ['rows', 'cols']
    return np.asarray(msg.data).reshape(dims[0].size, dims[1].size)


def _close(got, expected, rtol=1e-12):
    expected = np.asarray(expected, dtype=float)
    got = np.asarray(got, dtype=float).reshape(expected.shape)
    np.testing.assert_allclose(got, expected, rtol=rtol,
                               atol=rtol * (1.0 + np.abs(expected).max()))


def _compute(ros, srv, names, q, qd=(), qdd=(), terms=()):
    request = srv.ComputeDynamics.Request()
    request.state.name = list(names)
    request.state.position = [float(v) for v in q]
    request.state.velocity = [float(v) for v in qd]
    request.accelerations = [float(v) for v in qdd]
    request.terms = list(terms)
    return ros.call(srv.ComputeDynamics, NODE + '/compute_dynamics', request, TIMEOUT)


def _inverse(ros, srv, names, P, V, A):
    request = srv.InverseDynamics.Request()
    request.trajectory.joint_names = list(names)
    request.trajectory.points = [
        JointTrajectoryPoint(positions=[float(x) for x in p], velocities=[float(x) for x in v],
                             accelerations=[float(x) for x in a]) for p, v, a in zip(P, V, A)]
    return ros.call(srv.InverseDynamics, NODE + '/inverse_dynamics', request, TIMEOUT)


def _set(ros, name, value):
    pvalue = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=pvalue)])
    result = ros.call(SetParameters, NODE + '/set_parameters', request).results[0]
    assert result.successful, result.reason


def _check_terms(response, doc, q):
    assert response.success, response.message
    assert list(response.coordinates) == doc['coordinates']
    _close(_matrix(response.inertia), doc['M'])
    _close(_matrix(response.coriolis), doc['C'])
    _close(_matrix(response.inertia_load), doc['blocks']['M_LS'])
    _close(_matrix(response.inertia_coupling), doc['blocks']['M_cp'])
    _close(response.gravity, doc['G'])
    _close(response.stiffness_forces, np.asarray(doc['K']) @ q)
    _close(response.generalized_forces, doc['generalized_forces'])

def _check_damping(response, doc, qd):
    D = np.asarray(doc['D'])
    assert np.abs(D).max() > 0.0, 'the test system must have damping'
    _close(response.damping_forces, D @ qd)


def test_terms_at_random_states_equal_serialdyn_eval(installed_prefix, work, ros, srv,
                                                     coordinates):
    names, _ = coordinates
    rng = np.random.default_rng(1601)
    for _ in range(3):
        q, qd, qdd = (rng.uniform(-1.0, 1.0, len(names)) for _ in range(3))
        order = rng.permutation(len(names))       # any name order: answers in model order
        response = _compute(ros, srv, [names[i] for i in order], q[order], qd[order],
                            qdd[order])
        doc = _eval(installed_prefix, work, q, qd, qdd, {'m5': M5})
        _check_terms(response, doc, q)
        _check_damping(response, doc, qd)


def test_runtime_values_apply_to_the_services(installed_prefix, work, ros, srv, coordinates):
    names, _ = coordinates
    q = np.linspace(-0.8, 0.7, len(names))
    qd = np.linspace(0.5, -0.4, len(names))
    _set(ros, 'values.m5', 3.25)
    try:
        response = _compute(ros, srv, names, q, qd)
        doc = _eval(installed_prefix, work, q, qd, np.zeros(len(names)), {'m5': 3.25})
        _check_terms(response, doc, q)
    finally:
        _set(ros, 'values.m5', M5)


def _law(response_terms, B, r, a_r):
    """Solve the node's law from compute_dynamics' M and h (= generalized forces, qdd 0)."""
    M = _matrix(response_terms.inertia)
    h = np.asarray(response_terms.generalized_forces)
    return InverseDynamicsSolver(M.shape[0], r, B).solve(M, h, a_r)


def test_inverse_dynamics_equals_the_law_point_by_point(installed_prefix, work, ros, srv,
                                                        coordinates):
    names, actuated = coordinates
    n = len(names)
    r = actuated_indices(names, actuated)
    modal = [i for i in range(n) if i not in set(r.tolist())]
    assert modal, 'the test system must be underactuated'
    B = np.asarray(_eval(installed_prefix, work, np.zeros(n), np.zeros(n), np.zeros(n),
                         {'m5': M5})['B'])
    rng = np.random.default_rng(1602)
    P, V, A = (rng.uniform(-1.0, 1.0, (8, n)) for _ in range(3))
    response = _inverse(ros, srv, names, P, V, A)   # modal state given: all coordinates
    assert response.success, response.message
    assert list(response.trajectory.joint_names) == names
    assert list(response.modal_coordinates) == [names[i] for i in modal]
    dims = response.modal_accelerations.layout.dim
    assert [(d.label, d.size) for d in dims] == [('points', 8), ('modal', len(modal))]
    modal_acc = np.asarray(response.modal_accelerations.data).reshape(8, len(modal))
    peaks = []
    for k in range(8):
        expected = _law(_compute(ros, srv, names, P[k], V[k], terms=['inertia',
                                                                     'generalized_forces']),
                        B, r, A[k, r])
        effort = np.asarray(response.trajectory.points[k].effort)
        _close(effort[r], expected.tau, rtol=1e-10)
        np.testing.assert_array_equal(effort[modal], 0.0)
        _close(modal_acc[k], expected.qdd[modal], rtol=1e-10)
        peaks.append(np.abs(expected.tau).max())
    assert response.first_violation == -1 and response.max_effort == 0.0
    limit = 0.5 * (min(peaks) + max(peaks))
    first = next(k for k, peak in enumerate(peaks) if peak > limit)
    _set(ros, 'max_effort', limit)
    try:
        limited = _inverse(ros, srv, names, P, V, A)
    finally:
        _set(ros, 'max_effort', 0.0)
    assert limited.success
    assert limited.first_violation == first and limited.max_effort == limit
    assert f'point {first} exceeds max_effort' in limited.message


@pytest.mark.parametrize('case, reason', [
    ('missing', 'state.name: missing joint(s) elbow'),
    ('nan', 'state.position[0] (base_x) is not finite: nan'),
    ('huge', 'state.velocity[1] (base_y) is beyond +-1e+06'),
    ('term', "terms: unknown term(s) 'mass'"),
    ('unknown', "state.name: unknown coordinate(s) 'wrist'"),
])
def test_bad_state_requests_are_refused_with_the_reason(ros, srv, coordinates, case, reason):
    names, actuated = coordinates
    names, q, qd, terms = list(names), [0.1] * len(names), [0.0] * len(names), []
    if case == 'missing':
        keep = [i for i, name in enumerate(names) if name != 'elbow']
        names, q, qd = [names[i] for i in keep], [q[i] for i in keep], [qd[i] for i in keep]
    elif case == 'nan':
        q[0] = math.nan
    elif case == 'huge':
        qd[1] = 2e6
    elif case == 'term':
        terms = ['inertia', 'mass']
    elif case == 'unknown':
        names, q, qd = names + ['wrist'], q + [0.0], qd + [0.0]
    response = _compute(ros, srv, names, q, qd, terms=terms)
    assert not response.success
    assert reason in response.message
    assert len(response.coordinates) == 0 and len(response.inertia.data) == 0


def test_bad_trajectories_are_refused_with_the_reason(ros, srv, coordinates):
    names, actuated = coordinates
    k = len(actuated)
    too_many = _inverse(ros, srv, actuated, np.zeros((MAX_POINTS + 1, k)),
                        np.zeros((MAX_POINTS + 1, 0)), np.zeros((MAX_POINTS + 1, 0)))
    assert not too_many.success
    assert too_many.message == (f'trajectory: {MAX_POINTS + 1} points, more than '
                                f'max_trajectory_points ({MAX_POINTS})')
    bad = np.zeros((3, k))
    bad[2, 1] = math.inf
    response = _inverse(ros, srv, actuated, np.zeros((3, k)), np.zeros((3, 0)), bad)
    assert not response.success
    assert f'trajectory.points[2].accelerations[1] ({actuated[1]}) is not finite' \
        in response.message
    assert len(response.trajectory.points) == 0 and response.first_violation == -1
    empty = _inverse(ros, srv, actuated, [], [], [])
    assert not empty.success and empty.message == 'trajectory: no points'


class _LockstepStream(threading.Thread):
    """Publish joint states at most at 1 kHz, each resent until its effort comes back."""

    def __init__(self, ros, names):
        super().__init__(name='lockstep-stream', daemon=True)
        self.pub = ros.publisher(JointState, 'joint_states', 100)
        self.names = list(names)
        self.answered = 0
        self.resent = 0
        self.lost = []
        self.stop_event = threading.Event()
        self._waiting = None
        self._event = threading.Event()
        ros.node.create_subscription(JointState, NODE + '/computed_torque', self._torque, 100)

    def _torque(self, msg):
        if (msg.header.stamp.sec, msg.header.stamp.nanosec) == self._waiting:
            self._event.set()

    def run(self):
        k = 0
        while not self.stop_event.is_set():
            next_time = time.monotonic() + 0.001
            stamp = (2000 + k // 1000, (k % 1000) * 1000)
            msg = JointState(name=self.names)
            msg.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
            phase = 0.002 * k
            msg.position = [0.3 * math.sin(phase + j) for j in range(len(self.names))]
            msg.velocity = [0.3 * math.cos(phase + j) for j in range(len(self.names))]
            self._event.clear()
            self._waiting = stamp
            for attempt in range(40):         # best-effort joint_states: resend until seen
                self.pub.publish(msg)
                if self._event.wait(0.25):
                    break
                self.resent += 1
            else:
                self.lost.append(k)
            self.answered += self._event.is_set()
            k += 1
            delay = next_time - time.monotonic()
            if delay > 0:
                time.sleep(delay)


def test_services_answer_beside_streaming_joint_states(installed_prefix, work, ros, srv,
                                                       coordinates):
    names, actuated = coordinates
    n, k = len(names), len(actuated)
    r = actuated_indices(names, actuated)
    B = np.asarray(_eval(installed_prefix, work, np.zeros(n), np.zeros(n), np.zeros(n),
                         {'m5': M5})['B'])
    stream = _LockstepStream(ros, names)
    ros_helpers.wait_until(lambda: stream.pub.get_subscription_count() > 0, TIMEOUT,
                           'the node to subscribe to joint_states')
    rng = np.random.default_rng(1603)
    stream.start()
    during = []
    try:
        ros_helpers.wait_until(lambda: stream.answered >= 50, 60.0, '50 answered states')
        for _ in range(3):
            P = rng.uniform(-1.0, 1.0, (MAX_POINTS, k))
            A = rng.uniform(-1.0, 1.0, (MAX_POINTS, k))
            before = stream.answered
            response = _inverse(ros, srv, actuated, P, np.zeros((MAX_POINTS, 0)), A)
            during.append(stream.answered - before)
            assert response.success, response.message
            q = np.zeros(n)
            q[r] = P[-1]
            terms = _compute(ros, srv, names, q, terms=['inertia', 'generalized_forces'])
            expected = InverseDynamicsSolver(n, r, B).solve(
                _matrix(terms.inertia), np.asarray(terms.generalized_forces), A[-1])
            _close(response.trajectory.points[-1].effort, expected.tau, rtol=1e-10)
    finally:
        stream.stop_event.set()
        stream.join(15.0)
    assert stream.lost == [], f'states never answered: {stream.lost[:10]}'
    assert stream.answered > 50
    # the state path ran while the services computed (it is not queued behind them)
    print(f'states answered: {stream.answered} ({stream.resent} resent); during the calls: '
          f'{during}')
    assert sum(during) > 0, during


def test_serialdyn_call_prints_the_answers(installed_prefix, work, coordinates):
    """``serialdyn call``: the node's coordinates by default, JSON out, refusals exit 2."""
    names, actuated = coordinates
    exe = str(ros_helpers.executable(installed_prefix, 'serialdyn'))
    env = ros_helpers.node_env(installed_prefix, work / 'xdg')
    q = np.linspace(-0.6, 0.6, len(names))
    words = [exe, 'call', 'compute_dynamics', '--node', NODE, '--q']
    words += [repr(float(v)) for v in q]
    result = subprocess.run(words + ['--terms', 'inertia', 'generalized_forces'],
                            capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    doc = _eval(installed_prefix, work, q, np.zeros(len(names)), np.zeros(len(names)),
                {'m5': M5})
    assert out['coordinates'] == names and set(out) == {
        'node', 'coordinates', 'inertia', 'generalized_forces'}
    _close(out['inertia'], doc['M'])
    _close(out['generalized_forces'], doc['generalized_forces'])
    result = subprocess.run([exe, 'call', 'inverse_dynamics', '--node', NODE, '--q']
                            + ['0.1'] * len(actuated) + ['--qdd'] + ['1'] * len(actuated),
                            capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    assert out['joint_names'] == actuated and len(out['efforts']) == 1
    assert out['first_violation'] == -1
    result = subprocess.run(words[:-len(q)] + ['0.1', '0.2', '--names', 'base_x', 'elbw'],
                            capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 2
    assert result.stderr.strip() == (
        f'serialdyn: error: {NODE}/compute_dynamics refused: state.name: unknown '
        f"coordinate(s) 'elbw' (the model has {', '.join(names)})")
