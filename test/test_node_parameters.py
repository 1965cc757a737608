"""
Integration tests of ``dynamics_node``'s parameters, limits and refusals (real DDS).

The node runs from the installed package on a copy of the mobile manipulator; the tests
use its parameter services as ``ros2 param`` does and compare with the core evaluated in
this process.  Covered: typed parameters (``ros2 param describe``), integers stored as
doubles, NOT_SET refused, only the loaded model's ``values.*`` declared (start-up and
reload), ``~/export`` with the running values, clear refusal messages, magnitude limits on
parameters and references, a refused update that stops commanding visibly (zero command,
``/diagnostics`` ERROR, ``~/describe``), the trajectory size bound and conflicting
joint_states publishers.
"""

import json
import math
import shutil
import signal
import time

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
import yaml

import ros_helpers
from ros_helpers import Process, RosClient
from serialdyn_ros.core.backends import available_backends
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.pipeline import derive

pytestmark = pytest.mark.integration

NODE = '/param_dynamics_node'
SMALL = '/small_dynamics_node'
M5 = 4.5
MAX_POINTS = 50
TIMEOUT = 30.0
FIELDS = {ParameterType.PARAMETER_DOUBLE: 'double_value',
          ParameterType.PARAMETER_INTEGER: 'integer_value',
          ParameterType.PARAMETER_STRING: 'string_value',
          ParameterType.PARAMETER_DOUBLE_ARRAY: 'double_array_value',
          ParameterType.PARAMETER_INTEGER_ARRAY: 'integer_array_value',
          ParameterType.PARAMETER_NOT_SET: None}
ONE_JOINT_ARM = {'name': 'arm', 'joints': [{
    'name': 'shoulder_yaw', 'type': 'revolute', 'axis': [0, 0, 1],
    'link': {'name': 'turret', 'mass': 'm5', 'com': ['L5c', 0, 0],
             'inertia': {'ixx': 'I5x', 'iyy': 'I5y', 'izz': 'I5z'}}}]}
#: the mobile manipulator's parameters the one-joint arm no longer uses
DROPPED = {'m6', 'I6x', 'I6y', 'I6z', 'L6c', 'L5'}


@pytest.fixture(scope='module')
def work(tmp_path_factory, model_cache):
    """Return a private directory with a warm model cache and a copy of the system."""
    root = tmp_path_factory.mktemp('node_parameters')
    shutil.copy(ros_helpers.CONFIG / 'mobile_manipulator.yaml', root / 'system.yaml')
    model_cache(root / 'cache' / 'serialdyn_ros', 'mobile_manipulator')
    return root


@pytest.fixture(scope='module')
def ros():
    """Return an rclpy client for the module."""
    client = RosClient('param_test_client')
    yield client
    client.close()


def _start(installed_prefix, work, name, extra):
    # integer gains on purpose: they must be stored as doubles (#13.3)
    params = {'system_file': str(work / 'system.yaml'),
              'cache_dir': str(work / 'cache' / 'serialdyn_ros'),
              'kp': [100, 110, 120, 130, 140, 150], 'kd': [15], 'state_timeout': 0.0,
              'diagnostics_period': 0.2, 'max_trajectory_points': MAX_POINTS,
              'values': {'m5': M5}, **extra}
    path = work / f'{name[1:]}.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    env = ros_helpers.node_env(installed_prefix, work / 'cache')
    process = Process(ros_helpers.executable(installed_prefix, 'dynamics_node'),
                      ['--ros-args', '--params-file', str(path), '-r', f'__node:={name[1:]}'],
                      env, work / 'logs')
    return process


@pytest.fixture(scope='module')
def node(installed_prefix, work, ros):
    """Start the node on the mobile manipulator (values.m5 = 4.5, integer kp)."""
    process = _start(installed_prefix, work, NODE, {})
    ros_helpers.wait_for_service(ros, process, NODE + '/describe')
    yield process
    if process.alive():
        process.stop(signal.SIGINT)


@pytest.fixture(scope='module')
def model():
    """Return the core model with values.m5 = 4.5 (the node's values)."""
    backend = [b for b in available_backends() if b != 'c'][0]
    numeric = compile_model(derive(system_from_document(ros_helpers.document(
        'mobile_manipulator'))), backend=backend)
    return numeric.with_values({'m5': M5})


@pytest.fixture(scope='module')
def io(ros, node):
    """Return the inboxes and publishers of the module."""
    return {'commands': ros.subscribe(Float64MultiArray, f'{NODE}/commands'),
            'torque': ros.subscribe(JointState, f'{NODE}/computed_torque'),
            'diagnostics': ros.subscribe(DiagnosticArray, '/diagnostics'),
            'states': ros.publisher(JointState, 'joint_states'),
            'reference': ros.publisher(JointTrajectory, f'{NODE}/reference')}


# -- helpers --------------------------------------------------------------------------------

def _value(kind, value):
    pvalue = ParameterValue(type=kind)
    if FIELDS[kind] is not None:
        setattr(pvalue, FIELDS[kind], value)
    return pvalue


def _set(ros, name, value, kind, node=NODE):
    request = SetParameters.Request(parameters=[ParameterMsg(name=name,
                                                             value=_value(kind, value))])
    return ros.call(SetParameters, node + '/set_parameters', request).results[0]


def _get(ros, names, node=NODE):
    return ros.call(GetParameters, node + '/get_parameters',
                    GetParameters.Request(names=list(names))).values


def _list(ros, prefix='', node=NODE):
    request = ListParameters.Request(prefixes=[prefix] if prefix else [], depth=0)
    return sorted(ros.call(ListParameters, node + '/list_parameters', request).result.names)


def _describe(ros, node=NODE):
    response = ros.call(Trigger, node + '/describe')
    assert response.success, response.message
    return json.loads(response.message)


_stamps = [5000]


def _state(names, q, qd):
    _stamps[0] += 1
    msg = JointState(name=list(names), position=[float(v) for v in q],
                     velocity=[float(v) for v in qd])
    msg.header.stamp = Time(sec=_stamps[0])
    return msg


def _setpoint(io, names, q_d):
    msg = JointTrajectory(joint_names=list(names),
                          points=[JointTrajectoryPoint(positions=[float(v) for v in q_d])])
    ros_helpers.wait_until(lambda: io['reference'].get_subscription_count() > 0, TIMEOUT,
                           'the node subscribing ~/reference')
    io['reference'].publish(msg)


def _command_for(io, msg):
    """Publish ``msg`` until ~/computed_torque answers with its stamp; return the efforts."""
    stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
    got = io['torque'].wait_for(
        lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) == stamp, TIMEOUT,
        action=lambda: io['states'].publish(msg), every=0.3)
    assert got is not None, 'no ~/computed_torque for the state'
    return np.asarray(got.effort)


def _controller(io, predicate, what, action=None):
    """Wait for a controller status (published from now on) satisfying ``predicate``."""
    got = io['diagnostics'].wait_for(
        lambda m: any(s.name == f'{NODE[1:]}: controller' and predicate(s) for s in m.status),
        TIMEOUT, since=io['diagnostics'].mark(), action=action, every=0.3)
    assert got is not None, f'no controller status {what}'
    return next(s for s in got.status if s.name == f'{NODE[1:]}: controller')


def _condition(model, q):
    eig = np.linalg.eigvalsh(model.mass_matrix(q))
    return eig[-1] / eig[0]


# -- #13.3 types ----------------------------------------------------------------------------

def test_every_parameter_has_a_static_type(ros, node):
    """describe_parameters (ros2 param describe): typed, dynamic typing off, no byte array."""
    names = _list(ros)
    descriptors = ros.call(DescribeParameters, NODE + '/describe_parameters',
                           DescribeParameters.Request(names=names)).descriptors
    ours = {d.name: d for d in descriptors if d.name not in ('use_sim_time',
                                                             'start_type_description_service')}
    expected = {'gravity': ParameterType.PARAMETER_DOUBLE_ARRAY,
                'command_joints': ParameterType.PARAMETER_STRING_ARRAY,
                'export_terms': ParameterType.PARAMETER_STRING_ARRAY,
                'kp': ParameterType.PARAMETER_DOUBLE_ARRAY,
                'kd': ParameterType.PARAMETER_DOUBLE_ARRAY,
                'qos_depth': ParameterType.PARAMETER_INTEGER,
                'max_trajectory_points': ParameterType.PARAMETER_INTEGER,
                'system_file': ParameterType.PARAMETER_STRING,
                'max_effort': ParameterType.PARAMETER_DOUBLE,
                'publish_terms': ParameterType.PARAMETER_BOOL,
                'values.m5': ParameterType.PARAMETER_DOUBLE,
                'values.g0': ParameterType.PARAMETER_DOUBLE}
    for name, kind in expected.items():
        assert ours[name].type == kind, (name, ours[name].type)
    for name, descriptor in ours.items():
        assert not descriptor.dynamic_typing, name
        assert descriptor.type not in (ParameterType.PARAMETER_NOT_SET,
                                       ParameterType.PARAMETER_BYTE_ARRAY), name
        if name.startswith('values.'):
            assert descriptor.type == ParameterType.PARAMETER_DOUBLE, name
    kp, gravity = _get(ros, ['kp', 'gravity'])
    assert kp.type == ParameterType.PARAMETER_DOUBLE_ARRAY       # integers in the file
    assert list(kp.double_array_value) == [100.0, 110.0, 120.0, 130.0, 140.0, 150.0]
    assert gravity.type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert list(gravity.double_array_value) == []


def test_integers_are_stored_as_doubles_and_not_set_is_refused(ros, node, io, model):
    """values.m6 3 is stored as 3.0 (and used); NOT_SET gravity is refused, not deleted."""
    result = _set(ros, 'values.m6', 3, ParameterType.PARAMETER_INTEGER)
    assert result.successful, result.reason
    (m6,) = _get(ros, ['values.m6'])
    assert m6.type == ParameterType.PARAMETER_DOUBLE and m6.double_value == 3.0
    assert _describe(ros)['values']['m6'] == 3.0
    result = _set(ros, 'kp', [100, 110, 120, 130, 140, 150],
                  ParameterType.PARAMETER_INTEGER_ARRAY)
    assert result.successful, result.reason
    assert _get(ros, ['kp'])[0].type == ParameterType.PARAMETER_DOUBLE_ARRAY
    result = _set(ros, 'gravity', None, ParameterType.PARAMETER_NOT_SET)
    assert not result.successful
    assert 'gravity' in _list(ros)
    result = _set(ros, 'gravity', [], ParameterType.PARAMETER_DOUBLE_ARRAY)
    assert result.successful, result.reason
    assert _set(ros, 'values.m6', 2.5, ParameterType.PARAMETER_DOUBLE).successful


# -- #13.7 export -----------------------------------------------------------------------------

def test_export_shows_the_running_values(ros, node):
    """~/export's parameter_values are the values in use (params file and run time)."""
    assert _set(ros, 'values.m6', 2.75, ParameterType.PARAMETER_DOUBLE).successful
    try:
        response = ros.call(Trigger, NODE + '/export', timeout=120.0)
        assert response.success, response.message
        doc = json.loads(response.message)
        assert doc['parameter_values']['m5'] == M5          # the description says 4.0
        assert doc['parameter_values']['m6'] == 2.75
        assert doc['gravity_values'] == [0.0, 0.0, -9.81]
    finally:
        assert _set(ros, 'values.m6', 2.5, ParameterType.PARAMETER_DOUBLE).successful


# -- #13.10 and #13.14: clear refusals, magnitude limits --------------------------------------

def test_absurd_values_are_refused_with_a_clear_reason(ros, node, io, model):
    """Beyond-limit values, gravity and gains are refused, saying why; M unchanged."""
    D = ParameterType.PARAMETER_DOUBLE
    A = ParameterType.PARAMETER_DOUBLE_ARRAY
    cases = [('values.g0', 1e300, D, 'beyond'),
             ('values.L5', 1e300, D, 'values.L5'),
             ('values.g0', 1e9, D, 'beyond'),
             ('values.m5', 1e6, D, 'gravity forces'),
             ('gravity', [0.0, 0.0, -1e300], A, 'beyond'),
             ('kp', [1e300], A, 'kp'),
             ('kd', [1e7], A, 'kd'),
             ('values.I5x', -0.5, D, 'I5x = -0.5')]
    for name, value, kind, word in cases:
        result = _set(ros, name, value, kind)
        assert not result.successful, name
        assert word in result.reason, (name, result.reason)
        assert 'did not converge' not in result.reason, result.reason
        assert 'default parameters' not in result.reason, result.reason
    values = _describe(ros)['values']
    assert values['g0'] == 9.81 and values['m5'] == M5 and values['I5x'] > 0
    q, qd = np.full(model.size, 0.2), np.zeros(model.size)
    tau = _command_for(io, _state(model.coordinates, q, qd))
    assert np.all(np.isfinite(tau)) and np.abs(tau).max() < 1e4


def test_references_beyond_the_state_limit_are_rejected(ros, node, io, model):
    """A setpoint of 1e300 rad is rejected (counted); 1e6 + 1 too."""
    before = _describe(ros)['statistics']['counters'].get('reference_rejected', 0)
    _setpoint(io, model.actuated, np.full(len(model.actuated), 1e300))
    _setpoint(io, model.actuated, np.full(len(model.actuated), 1.000001e6))
    ros_helpers.wait_until(
        lambda: _describe(ros)['statistics']['counters'].get('reference_rejected', 0)
        >= before + 2, TIMEOUT, 'two rejected references')


def test_too_long_trajectories_are_rejected(ros, node, io, model):
    """A trajectory longer than max_trajectory_points is rejected; one that fits is used."""
    counters = _describe(ros)['statistics']['counters']
    rejected, accepted = counters.get('reference_rejected', 0), counters.get('references', 0)

    def trajectory(count):
        msg = JointTrajectory(joint_names=list(model.actuated))
        msg.points = [JointTrajectoryPoint(positions=[0.0] * len(model.actuated),
                                           time_from_start=Duration(sec=k + 1))
                      for k in range(count)]
        return msg

    ros_helpers.wait_until(lambda: io['reference'].get_subscription_count() > 0, TIMEOUT,
                           'the node subscribing ~/reference')
    io['reference'].publish(trajectory(MAX_POINTS + 1))
    io['reference'].publish(trajectory(MAX_POINTS))

    def counted():
        c = _describe(ros)['statistics']['counters']
        return (c.get('reference_rejected', 0) >= rejected + 1
                and c.get('references', 0) >= accepted + 1)

    ros_helpers.wait_until(counted, TIMEOUT, 'one rejected and one accepted trajectory')


# -- #13.13: a refused update stops commanding visibly ----------------------------------------

def _two_states(model):
    """Return states A, B (zero velocity) with cond(M(B)) > 1.5 cond(M(A))."""
    rng = np.random.default_rng(31)
    best = None
    for _ in range(400):
        q = rng.uniform(-math.pi, math.pi, model.size)
        c = _condition(model, q)
        best = [q, c] if best is None else best
        if c < best[1]:
            best = [q, c]
    q_a, c_a = best
    for _ in range(400):
        q_b = rng.uniform(-math.pi, math.pi, model.size)
        if _condition(model, q_b) > 1.5 * c_a:
            return q_a, q_b
    pytest.skip('no pair of states with different conditioning')


def test_a_refused_update_sends_a_zero_command_and_raises_diagnostics(ros, node, io, model):
    """Near-singular M at the new state: one zero command, ERROR with the reason, then
    recovery with the next good state."""
    q_a, q_b = _two_states(model)
    zero = np.zeros(model.size)
    _setpoint(io, model.actuated, q_a[[model.coordinates.index(j) for j in model.actuated]])
    good = _state(model.coordinates, q_a, zero)
    tau = _command_for(io, good)
    assert np.abs(tau).max() > 0.0
    c_a, c_b = _condition(model, q_a), _condition(model, q_b)
    bound = math.sqrt(c_a * c_b)
    assert _set(ros, 'max_condition', bound, ParameterType.PARAMETER_DOUBLE).successful
    try:
        mark = io['commands'].mark()
        bad = _state(model.coordinates, q_b, zero)
        got = io['torque'].wait_for(
            lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) == (bad.header.stamp.sec, 0),
            TIMEOUT, action=lambda: io['states'].publish(bad), every=0.3)
        assert got is not None, 'no zero command for the refused state'
        assert np.all(np.asarray(got.effort) == 0.0)
        status = _controller(io, lambda s: s.level == DiagnosticStatus.ERROR, 'ERROR')
        assert 'near-singular' in status.message, status.message
        statistics = _describe(ros)['statistics']
        assert statistics['commanding'] is False
        assert 'near-singular' in statistics['refusal']
        time.sleep(1.0)                         # more refused states: silence
        for _ in range(5):
            io['states'].publish(_state(model.coordinates, q_b, zero))
        time.sleep(1.0)
        commands = [np.asarray(m.data) for m in io['commands'].messages[mark:]]
        assert commands and all(np.all(c == 0.0) for c in commands), commands
        assert len(commands) == 1, f'{len(commands)} zero commands, expected one'
        tau = _command_for(io, _state(model.coordinates, q_a, zero))
        assert np.abs(tau).max() > 0.0
        _controller(io, lambda s: s.level == DiagnosticStatus.OK, 'OK again')
        assert _describe(ros)['statistics']['commanding'] is True
    finally:
        assert _set(ros, 'max_condition', 1e8, ParameterType.PARAMETER_DOUBLE).successful


def test_efforts_beyond_the_limit_are_refused(ros, node, io, model):
    """A setpoint 1e5 m away asks ~1e7 N: refused (zero command, ERROR), not published."""
    zero = np.zeros(model.size)
    q = np.full(model.size, 0.1)
    actuated = [model.coordinates.index(j) for j in model.actuated]
    _setpoint(io, model.actuated, q[actuated])
    _command_for(io, _state(model.coordinates, q, zero))
    far = q[actuated].copy()
    far[0] = 1e5
    _setpoint(io, model.actuated, far)
    status = _controller(io, lambda s: s.level == DiagnosticStatus.ERROR, 'ERROR',
                         action=lambda: io['states'].publish(_state(model.coordinates, q,
                                                                    zero)))
    assert 'beyond' in status.message, status.message
    recent = [np.asarray(m.effort) for m in io['torque'].messages[-20:]]
    assert all(np.abs(e).max() <= 1e6 for e in recent)
    _setpoint(io, model.actuated, q[actuated])
    tau = _command_for(io, _state(model.coordinates, q, zero))
    assert np.abs(tau).max() < 1e4


# -- #13.19: conflicting publishers ----------------------------------------------------------

def test_conflicting_publishers_are_reported(ros, node, io, model):
    """Two publishers setting the elbow alternately: WARN naming it, switches counted."""
    q, zero = np.full(model.size, 0.1), np.zeros(model.size)
    stray = JointState(name=['elbow'], position=[1.0], velocity=[0.0])

    def conflict():
        for _ in range(5):
            io['states'].publish(_state(model.coordinates, q, zero))
            io['states'].publish(stray)

    got = io['diagnostics'].wait_for(
        lambda m: any(s.name == f'{NODE[1:]}: joint_states' and 'conflicting' in s.message
                      and 'elbow' in s.message for s in m.status),
        TIMEOUT, since=io['diagnostics'].mark(), action=conflict, every=0.1)
    assert got is not None, 'no conflicting-publisher warning'
    status = next(s for s in got.status if s.name == f'{NODE[1:]}: joint_states')
    assert status.level == DiagnosticStatus.WARN
    assert _describe(ros)['statistics']['source_switches']['elbow'] >= 2


# -- #13.4: only the loaded model's values.* --------------------------------------------------

def test_reload_declares_only_the_new_models_values(ros, node, work, model):
    """A reload onto a one-joint small arm undeclares values.m6 & co; a set is refused."""
    before = {n[len('values.'):] for n in _list(ros, 'values')}
    assert DROPPED <= before
    doc = ros_helpers.document('mobile_manipulator')
    doc['small_arm'] = ONE_JOINT_ARM
    (work / 'system.yaml').write_text(yaml.safe_dump(doc))
    # one gain for all: the new model has 4 actuated joints
    assert _set(ros, 'kp', [100.0], ParameterType.PARAMETER_DOUBLE_ARRAY).successful
    try:
        response = ros.call(Trigger, NODE + '/reload', timeout=300.0)
        assert response.success, response.message
        after = {n[len('values.'):] for n in _list(ros, 'values')}
        assert after == before - DROPPED
        assert not _set(ros, 'values.m6', 3.0, ParameterType.PARAMETER_DOUBLE).successful
        assert _get(ros, ['values.m5'])[0].double_value == M5        # carried over
        assert _set(ros, 'values.m5', 4.0, ParameterType.PARAMETER_DOUBLE).successful
    finally:
        shutil.copy(ros_helpers.CONFIG / 'mobile_manipulator.yaml', work / 'system.yaml')
    response = ros.call(Trigger, NODE + '/reload', timeout=300.0)
    assert response.success, response.message
    assert {n[len('values.'):] for n in _list(ros, 'values')} == before


def test_inline_small_arm_declares_only_its_values(installed_prefix, work, ros):
    """small_arm replacing the file's arm: the old arm's values.* are not declared."""
    process = _start(installed_prefix, work, SMALL, {'small_arm': yaml.safe_dump(ONE_JOINT_ARM),
                                                     'kp': [100.0],
                                                     'values': {'m5': M5, 'm6': 3.0}})
    try:
        ros_helpers.wait_for_service(ros, process, SMALL + '/describe')
        names = {n[len('values.'):] for n in _list(ros, 'values', node=SMALL)}
        everything = set(ros_helpers.document('mobile_manipulator')['parameters'])
        assert names == everything - DROPPED
        result = _set(ros, 'values.m6', 3.5, ParameterType.PARAMETER_DOUBLE, node=SMALL)
        assert not result.successful
        assert 'ignored values.m6' in process.output()
    finally:
        process.stop(signal.SIGINT)
