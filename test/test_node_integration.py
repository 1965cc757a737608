"""
Integration tests of ``dynamics_node``: the colcon-installed executable, real DDS.

One node per system runs for the whole module (started from ``lib/serialdyn_ros`` with a
``--params-file``); the tests talk to it with rclpy and compare every output with the core
evaluated in this process (a separately compiled numeric model with the same parameter
values), the efforts with :mod:`serialdyn_ros.core.control`.  The ROS environment is
isolated by test/conftest.py (``ROS_DOMAIN_ID`` per session, localhost discovery); the
node's model cache is a private temporary directory.
"""

import json
import math
from pathlib import Path
import shutil
import signal

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
import yaml

import ros_helpers
from ros_helpers import Process, RosClient
from serialdyn_ros.core.control import ComputedTorque, sample_trajectory
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.backends import available_backends
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.pipeline import derive
from serialdyn_ros.ros.common import load_description

pytestmark = pytest.mark.integration

NODE = '/dynamics_node'
KP = [100.0, 110.0, 120.0, 130.0, 140.0, 150.0]
KD = [15.0]
M5 = 4.5          # values.m5 from the params file (the description says 4.0)
TIMEOUT = 20.0
OUTPUTS = {'inertia': 'M', 'coriolis': 'C', 'gravity': 'G', 'stiffness_forces': 'Kq',
           'coupling/inertia_load': 'M_LS', 'coupling/inertia_coupling': 'M_cp'}


def _backend():
    return [b for b in available_backends() if b != 'c'][0]


@pytest.fixture(scope='module')
def work(tmp_path_factory, model_cache):
    """Return a private directory with a model cache warmed for the two configs."""
    root = tmp_path_factory.mktemp('dynamics_node')
    model_cache(root / 'cache' / 'serialdyn_ros', 'mobile_manipulator', 'macro_micro')
    return root


@pytest.fixture(scope='module')
def ros():
    """Return an rclpy client (own context, executor thread) for the module."""
    client = RosClient()
    yield client
    client.close()


def _write_params(path, system_file, cache, extra=None, values=None):
    params = {'system_file': str(system_file), 'cache_dir': str(cache), 'kp': KP, 'kd': KD,
              'state_timeout': 0.5}
    if values is None:
        params['values'] = {'m5': M5}
    elif values:
        params['values'] = values
    params.update(extra or {})
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    return path


def _start(installed_prefix, work, params_file, node_name=None, extra=()):
    """Start dynamics_node with ``params_file`` (renamed ``node_name``: own services)."""
    env = ros_helpers.node_env(installed_prefix, work / 'cache')
    args = ['--ros-args', '--params-file', str(params_file), *extra]
    if node_name:
        args += ['-r', f'__node:={node_name}']
    return Process(ros_helpers.executable(installed_prefix, 'dynamics_node'), args, env,
                   work / 'logs')


def _wait_ready(ros, process, service=NODE + '/describe'):
    ros_helpers.wait_for_service(ros, process, service)


@pytest.fixture(scope='module')
def node(installed_prefix, work, ros):
    """Start dynamics_node on a copy of the mobile manipulator with a params file."""
    system_file = work / 'system.yaml'
    shutil.copy(ros_helpers.CONFIG / 'mobile_manipulator.yaml', system_file)
    params = _write_params(work / 'params.yaml', system_file, work / 'cache' / 'serialdyn_ros')
    process = _start(installed_prefix, work, params)
    _wait_ready(ros, process)
    yield {'process': process, 'system_file': system_file, 'params': params}
    if process.alive():
        process.stop(signal.SIGINT)


@pytest.fixture(scope='module')
def model():
    """Return the core model of the mobile manipulator with values.m5 = M5 (test side)."""
    numeric = compile_model(derive(system_from_document(ros_helpers.document(
        'mobile_manipulator'))), backend=_backend())
    numeric = numeric.with_values({'m5': M5})
    return numeric


@pytest.fixture(scope='module')
def io(ros, node):
    """Return the publishers and inboxes the tests use."""
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    inboxes = {key: ros.subscribe(Float64MultiArray, f'{NODE}/{topic}')
               for topic, key in OUTPUTS.items()}
    inboxes['commands'] = ros.subscribe(Float64MultiArray, f'{NODE}/commands')
    inboxes['torque'] = ros.subscribe(JointState, f'{NODE}/computed_torque')
    inboxes['coordinates'] = ros.subscribe(String, f'{NODE}/coordinates', latched)
    inboxes['diagnostics'] = ros.subscribe(DiagnosticArray, '/diagnostics')
    return {'inbox': inboxes,
            'states': ros.publisher(JointState, 'joint_states'),
            'reference': ros.publisher(JointTrajectory, f'{NODE}/reference'),
            'ros': ros}


# -- helpers --------------------------------------------------------------------------------

_stamp_counter = [1000]


def _stamp() -> Time:
    """Return a fresh, distinct stamp (seconds since an arbitrary epoch)."""
    _stamp_counter[0] += 1
    return Time(sec=_stamp_counter[0], nanosec=250_000_000)


def _state_msg(names, q, qd=None, stamp=None) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp or _stamp()
    msg.name = list(names)
    msg.position = [float(v) for v in q]
    msg.velocity = [] if qd is None else [float(v) for v in qd]
    return msg


def _matrix(msg: Float64MultiArray) -> np.ndarray:
    dims = msg.layout.dim
    data = np.asarray(msg.data)
    if len(dims) == 2:
        return data.reshape(dims[0].size, dims[1].size)
    return data


def _wait_value(io, key, expected, action=None, timeout=TIMEOUT, rtol=1e-9, atol=1e-9):
    """Wait for an output message whose values equal ``expected``; return it."""
    inbox = io['inbox'][key]
    expected = np.asarray(expected, dtype=float)

    def matches(msg):
        value = _matrix(msg) if key != 'torque' else np.asarray(msg.effort)
        return value.shape == expected.shape and np.allclose(value, expected, rtol=rtol,
                                                             atol=atol)

    msg = inbox.wait_for(matches, timeout, since=0, action=action)
    if msg is None:
        last = inbox.messages[-1] if inbox.messages else None
        shown = None if last is None else (_matrix(last) if key != 'torque'
                                           else np.asarray(last.effort))
        raise AssertionError(f'no {key} equal to\n{expected}\nwithin {timeout} s; last:\n'
                             f'{shown}')
    return msg


def _setpoint(io, names, q_d, qd_d=None, qdd_d=None):
    msg = JointTrajectory()
    msg.joint_names = list(names)
    point = JointTrajectoryPoint(positions=[float(v) for v in q_d])
    if qd_d is not None:
        point.velocities = [float(v) for v in qd_d]
    if qdd_d is not None:
        point.accelerations = [float(v) for v in qdd_d]
    msg.points = [point]
    _publish_reference(io, msg)


def _publish_reference(io, msg):
    """Publish a reference once the node's subscription is matched (reliable QoS)."""
    publisher = io['reference']
    ros_helpers.wait_until(lambda: publisher.get_subscription_count() > 0, TIMEOUT,
                           'the node to subscribe to ~/reference')
    publisher.publish(msg)


def _describe(ros, node=NODE):
    response = ros.call(Trigger, node + '/describe')
    assert response.success, response.message
    return json.loads(response.message)


def _set(ros, name, value, kind):
    field = {ParameterType.PARAMETER_DOUBLE: 'double_value',
             ParameterType.PARAMETER_STRING: 'string_value',
             ParameterType.PARAMETER_DOUBLE_ARRAY: 'double_array_value'}[kind]
    pvalue = ParameterValue(type=kind)
    setattr(pvalue, field, value)
    request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=pvalue)])
    return ros.call(SetParameters, NODE + '/set_parameters', request).results[0]


def _random_state(model, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, model.size), rng.uniform(-1.0, 1.0, model.size)


# -- the installed package --------------------------------------------------------------

def test_ament_index_resolves_the_package(installed_prefix, monkeypatch):
    """ros2 run's lookup works: the ament index knows the package and its executables."""
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    env = ros_helpers.node_env(installed_prefix)
    monkeypatch.setenv('AMENT_PREFIX_PATH', env['AMENT_PREFIX_PATH'])
    prefix = get_package_prefix('serialdyn_ros')
    assert prefix == str(installed_prefix)
    for name in ('dynamics_node', 'sim_node', 'reference_node', 'demo'):
        ros_helpers.executable(prefix, name)
    share = get_package_share_directory('serialdyn_ros')
    for name in ('mobile_manipulator.yaml', 'macro_micro.yaml'):
        assert (Path(share) / 'config' / name).is_file()


# -- outputs -------------------------------------------------------------------------------

def test_coordinates_are_published_latched(io, model):
    """~/coordinates (transient local) lists the model order and the block layout."""
    msg = io['inbox']['coordinates'].wait_for(lambda m: True, TIMEOUT)
    assert msg is not None, 'no ~/coordinates message'
    doc = json.loads(msg.data)
    assert doc['coordinates'] == list(model.coordinates)
    assert doc['actuated'] == list(model.actuated)
    assert doc['command_joints'] == list(model.actuated)
    assert doc['large_coordinates'] == ['base_x', 'base_y', 'base_yaw']
    assert doc['small_coordinates'] == ['shoulder_yaw', 'shoulder_pitch', 'elbow']


def test_every_output_matches_the_core(io, model):
    """One joint state gives M, C, G, K q, M_L/S, M_cp and efforts equal to the core's."""
    q, qd = _random_state(model, 1)
    q_d, qd_d, qdd_d = (np.random.default_rng(2).uniform(-0.5, 0.5, 6) for _ in range(3))
    _setpoint(io, model.actuated, q_d, qd_d, qdd_d)
    msg = _state_msg(model.coordinates, q, qd)
    blocks = model.blocks(q)
    expected = {'M': model.mass_matrix(q), 'C': model.coriolis_matrix(q, qd),
                'G': model.gravity_vector(q), 'Kq': model.stiffness_forces(q),
                'M_LS': blocks['M_LS'], 'M_cp': blocks['M_cp']}
    tau = ComputedTorque(model, KP, KD).efforts(q, qd, q_d, qd_d, qdd_d).tau
    torque = _wait_value(io, 'torque', tau, action=lambda: io['states'].publish(msg))
    assert (torque.header.stamp.sec, torque.header.stamp.nanosec) == \
        (msg.header.stamp.sec, msg.header.stamp.nanosec)
    assert list(torque.name) == list(model.actuated)
    _wait_value(io, 'commands', tau, action=lambda: io['states'].publish(msg))
    for topic, key in OUTPUTS.items():
        out = _wait_value(io, key, expected[key], action=lambda: io['states'].publish(msg))
        dims = out.layout.dim
        if expected[key].ndim == 2:
            rows, cols = expected[key].shape
            assert [(d.label, d.size, d.stride) for d in dims] == \
                [('rows', rows, rows * cols), ('cols', cols, cols)], topic
        else:
            assert [(d.label, d.size, d.stride) for d in dims] == \
                [('coordinates', 6, 6)], topic
    assert np.all(np.isfinite(tau))


def test_partial_messages_are_merged_by_name(io, model):
    """Base joints and arm joints from two publishers (any order, extra names) merge."""
    ros = io['ros']
    arm_pub = ros.publisher(JointState, 'joint_states')
    q, qd = _random_state(model, 3)
    base = _state_msg(['base_yaw', 'not_a_joint', 'base_x', 'base_y'],
                      [q[2], 7.0, q[0], q[1]], [qd[2], 1.0, qd[0], qd[1]])
    arm = _state_msg(['elbow', 'shoulder_yaw', 'shoulder_pitch'], [q[5], q[3], q[4]],
                     [qd[5], qd[3], qd[4]])

    def publish_both():
        io['states'].publish(base)
        arm_pub.publish(arm)

    _wait_value(io, 'M', model.mass_matrix(q), action=publish_both)
    _wait_value(io, 'C', model.coriolis_matrix(q, qd), action=publish_both)


def test_missing_velocity_counts_as_zero(io, model):
    """A message without velocities is taken as zero velocity (so C = 0) and reported."""
    q, _ = _random_state(model, 4)
    msg = _state_msg(model.coordinates, q)
    _wait_value(io, 'M', model.mass_matrix(q), action=lambda: io['states'].publish(msg))
    _wait_value(io, 'C', np.zeros((6, 6)), action=lambda: io['states'].publish(msg))
    doc = _describe(io['ros'])
    assert doc['statistics']['counters'].get('no_velocity', 0) >= 1


def test_bad_messages_are_skipped_and_counted(io, model):
    """NaN, beyond +-1e6, mismatched lengths, duplicates and empty messages: no output."""
    names = list(model.coordinates)
    nan = _state_msg(names, [0.1, float('nan'), 0, 0, 0, 0], [0.0] * 6)
    short = _state_msg(names, [0.1] * 5, [0.0] * 6)
    dup = _state_msg(names[:5] + ['base_x'], [0.2] * 6, [0.0] * 6)
    empty = _state_msg([], [], [])
    huge = _state_msg(names, [0.1] * 6, [0.0, 0.0, 2e6, 0.0, 0.0, 0.0])
    before = _describe(io['ros'])['statistics']['invalid_messages']
    since = io['inbox']['M'].mark()
    for msg in (nan, short, dup, empty, huge):
        io['states'].publish(msg)
    reasons = ('NaN or infinite position/velocity', 'mismatched array lengths',
               'duplicate names', 'no names', 'position/velocity beyond +-1e+06')

    def counted():
        now = _describe(io['ros'])['statistics']['invalid_messages']
        return all(now.get(r, 0) > before.get(r, 0) for r in reasons)

    ros_helpers.wait_until(counted, TIMEOUT, 'the invalid messages to be counted', 0.2)
    assert io['inbox']['M'].mark() == since, 'an invalid message produced output'
    for msg in io['inbox']['M'].messages + io['inbox']['commands'].messages:
        assert np.all(np.isfinite(msg.data))


def test_reference_trajectory_is_sampled_at_the_state_stamp(io, model):
    """Several points: Hermite-sampled at the joint_states stamp; commands follow the law."""
    rng = np.random.default_rng(5)
    q, qd = _random_state(model, 6)
    start = _stamp()
    times = np.array([0.0, 0.4, 1.0])
    positions = rng.uniform(-1.0, 1.0, (3, 6))
    velocities = rng.uniform(-1.0, 1.0, (3, 6))
    traj = JointTrajectory()
    traj.header.stamp = start
    traj.joint_names = list(reversed(model.actuated))     # by name, any order
    for t, p, v in zip(times, positions, velocities):
        nanos = int(round(t * 1e9))
        traj.points.append(JointTrajectoryPoint(
            positions=list(p[::-1]), velocities=list(v[::-1]),
            time_from_start=Duration(sec=nanos // 10**9, nanosec=nanos % 10**9)))
    _publish_reference(io, traj)
    sample_at = Time(sec=start.sec, nanosec=start.nanosec + 550_000_000)
    msg = _state_msg(model.coordinates, q, qd, stamp=sample_at)
    t0 = start.sec + start.nanosec * 1e-9
    q_d, qd_d, qdd_d = sample_trajectory(t0 + times, positions, velocities, None,
                                         t0 + 0.55)
    tau = ComputedTorque(model, KP, KD).efforts(q, qd, q_d, qd_d, qdd_d).tau
    _wait_value(io, 'commands', tau, action=lambda: io['states'].publish(msg), rtol=1e-7,
                atol=1e-7)


def test_bad_reference_is_rejected(io, model):
    """A reference naming an unactuated joint is refused; the previous one stays."""
    q, qd = _random_state(model, 7)
    q_d = np.zeros(6)
    _setpoint(io, model.actuated, q_d)
    msg = _state_msg(model.coordinates, q, qd)
    tau = ComputedTorque(model, KP, KD).efforts(q, qd, q_d, np.zeros(6), np.zeros(6)).tau
    _wait_value(io, 'commands', tau, action=lambda: io['states'].publish(msg))
    before = _describe(io['ros'])['statistics']['counters'].get('reference_rejected', 0)
    _setpoint(io, ['base_x', 'wheel'], [1.0, 2.0])
    ros_helpers.wait_until(lambda: _describe(io['ros'])['statistics']['counters'].get(
        'reference_rejected', 0) > before, TIMEOUT, 'the reference to be rejected', 0.2)
    _wait_value(io, 'commands', tau, action=lambda: io['states'].publish(msg))


def _long_setpoint(names, q_d, points):
    """Return a zero-stamped trajectory of ``points`` points, all at ``q_d`` (1 ms apart)."""
    traj = JointTrajectory(joint_names=list(names))
    zeros = [0.0] * len(names)
    traj.points = [JointTrajectoryPoint(
        positions=[float(v) for v in q_d], velocities=zeros, accelerations=zeros,
        time_from_start=Duration(sec=k // 1000, nanosec=(k % 1000) * 1_000_000))
        for k in range(points)]
    return traj


def test_long_references_are_converted_off_the_state_path(io, model):
    """
    Three 10,000-point references (the default bound) in a row; states answered meanwhile.

    Every state, sent one at a time, is answered (its own stamp on ~/computed_torque), with
    the efforts of the reference in use: the earlier ones, then the newest, and never an
    older one after the newest (receipt order).  The node answered states between the
    newest reference's receipt and its install: the state path did not wait for the three
    conversions (on the state thread it could not answer any).
    """
    points = 10_000
    q, qd = _random_state(model, 21)
    rng = np.random.default_rng(22)
    targets = [rng.uniform(-1.0, 1.0, len(model.actuated)) for _ in range(3)]
    law = ComputedTorque(model, KP, KD)
    zero = np.zeros(len(model.actuated))
    efforts = [law.efforts(q, qd, t, zero, zero).tau for t in targets]
    messages = [_long_setpoint(model.actuated, t, points) for t in targets]
    before = _describe(io['ros'])['statistics']['reference'].get('received', 0)
    for msg in messages:
        _publish_reference(io, msg)
    torque = io['inbox']['torque']
    seen = []

    def answer():
        msg = _state_msg(model.coordinates, q, qd)
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        got = torque.wait_for(lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) == stamp,
                              TIMEOUT, since=torque.mark(),
                              action=lambda: io['states'].publish(msg), every=0.3)
        assert got is not None, f'state {len(seen)} was not answered'
        tau = np.asarray(got.effort)
        match = [k for k, e in enumerate(efforts) if np.allclose(tau, e, rtol=1e-7, atol=1e-7)]
        seen.append(match[0] if match else None)

    for _ in range(2000):
        answer()
        if seen[-1] == 2:
            break
    assert seen[-1] == 2, f'the newest reference was not applied: {seen[-20:]}'
    for _ in range(10):
        answer()
    newest = seen.index(2)
    assert all(k == 2 for k in seen[newest:]), seen[newest:]
    stats = _describe(io['ros'])['statistics']['reference']
    assert stats['received'] == before + 3 and stats['pending'] == 0, stats
    last = stats['last']
    assert last['sequence'] == before + 2 and last['points'] == points, stats
    assert last['updates_before_install'] >= 1, stats


def test_stale_joint_states_stop_commanding(io, model):
    """Without joint_states for state_timeout (0.5 s): one zero command, then silence."""
    q, qd = _random_state(model, 13)
    msg = _state_msg(model.coordinates, q, qd)
    io['states'].publish(msg)
    zero = io['inbox']['commands'].wait_for(lambda m: not np.any(np.asarray(m.data)), 5.0,
                                            since=io['inbox']['commands'].mark())
    assert zero is not None, 'no zero command after the state timeout'
    since = io['inbox']['commands'].mark()
    torque = io['inbox']['torque'].wait_for(lambda m: not np.any(np.asarray(m.effort)), 2.0)
    assert torque is not None
    assert io['inbox']['commands'].wait_for(lambda m: True, 0.3, since=since) is None
    _wait_value(io, 'M', model.mass_matrix(q), action=lambda: io['states'].publish(msg))


# -- parameters ----------------------------------------------------------------------------

def test_params_file_overrides_are_applied(io):
    """--params-file set kp (per joint), kd (one for all) and values.m5."""
    doc = _describe(io['ros'])
    assert doc['kp'] == KP
    assert doc['kd'] == KD * 6
    assert doc['values']['m5'] == M5
    assert doc['parameters']['values.m5'] == M5


def test_runtime_value_change_updates_the_inertia(io, model):
    """values.m6 set through the parameter service changes M as the core predicts."""
    ros = io['ros']
    result = _set(ros, 'values.m6', 3.25, ParameterType.PARAMETER_DOUBLE)
    assert result.successful, result.reason
    changed = compile_model(derive(system_from_document(ros_helpers.document(
        'mobile_manipulator'))), backend=_backend())
    changed = changed.with_values({'m5': M5, 'm6': 3.25})
    q, qd = _random_state(model, 8)
    msg = _state_msg(model.coordinates, q, qd)
    _wait_value(io, 'M', changed.mass_matrix(q), action=lambda: io['states'].publish(msg))
    assert not np.allclose(changed.mass_matrix(q), model.mass_matrix(q))
    result = _set(ros, 'values.m6', float(model.values['m6']), ParameterType.PARAMETER_DOUBLE)
    assert result.successful, result.reason
    _wait_value(io, 'M', model.mass_matrix(q), action=lambda: io['states'].publish(msg))


def test_invalid_values_are_rejected_with_a_reason(io, model):
    """Negative mass, NaN, unphysical inertia and a wrong type are refused; M unchanged."""
    ros = io['ros']
    cases = [('values.m3', -1.0, ParameterType.PARAMETER_DOUBLE, 'mass'),
             ('values.m6', math.nan, ParameterType.PARAMETER_DOUBLE, 'finite'),
             # a negative principal moment (a triangle-inequality break is only a warning
             # since planar inertias are accepted)
             ('values.I5x', -0.5, ParameterType.PARAMETER_DOUBLE, 'inertia'),
             # refused by the typed descriptor (dynamic_typing off), naming the type
             ('values.m3', 'heavy', ParameterType.PARAMETER_STRING, "expected 'Type.DOUBLE'"),
             ('kp', [1.0, 2.0], ParameterType.PARAMETER_DOUBLE_ARRAY, 'kp')]
    for name, value, kind, word in cases:
        result = _set(ros, name, value, kind)
        assert not result.successful, name
        assert word in result.reason, (name, result.reason)
    q, qd = _random_state(model, 9)
    msg = _state_msg(model.coordinates, q, qd)
    _wait_value(io, 'M', model.mass_matrix(q), action=lambda: io['states'].publish(msg))


def test_gravity_override_changes_g(io, model):
    """Override gravity with [1, 2, -3]; [] restores the description's."""
    ros = io['ros']
    result = _set(ros, 'gravity', [1.0, 2.0, -3.0], ParameterType.PARAMETER_DOUBLE_ARRAY)
    assert result.successful, result.reason
    other = compile_model(derive(system_from_document(ros_helpers.document(
        'mobile_manipulator'))), backend=_backend())
    other = other.with_values({'m5': M5}, gravity=[1.0, 2.0, -3.0])
    q, qd = _random_state(model, 10)
    msg = _state_msg(model.coordinates, q, qd)
    _wait_value(io, 'G', other.gravity_vector(q), action=lambda: io['states'].publish(msg))
    result = _set(ros, 'gravity', [], ParameterType.PARAMETER_DOUBLE_ARRAY)
    assert result.successful, result.reason
    _wait_value(io, 'G', model.gravity_vector(q), action=lambda: io['states'].publish(msg))
    result = _set(ros, 'gravity', [0.0, 1.0], ParameterType.PARAMETER_DOUBLE_ARRAY)
    assert not result.successful and '3 values' in result.reason


def test_read_only_parameters_cannot_change(io):
    """system_file is read-only (a change means re-deriving: use ~/reload)."""
    result = _set(io['ros'], 'system_file', '/tmp/other.yaml',
                  ParameterType.PARAMETER_STRING)
    assert not result.successful


# -- services ------------------------------------------------------------------------------

def test_describe_reports_the_model(io, model):
    """~/describe: coordinates, joints, parameters and values, model data, statistics."""
    doc = _describe(io['ros'])
    assert doc['coordinates'] == list(model.coordinates)
    assert doc['actuated'] == list(model.actuated)
    assert doc['command_joints'] == list(model.actuated)
    assert set(doc['values']) == set(model.parameter_names)
    assert {'values.' + p for p in model.parameter_names} <= set(doc['parameters'])
    assert len(doc['model']['description_sha256']) == 64
    assert doc['model']['load_seconds'] > 0.0
    assert doc['statistics']['updates'] > 0
    assert doc['statistics']['compute_ms']['p50_ms'] > 0.0


def test_export_returns_the_closed_form(io, model):
    """~/export: JSON with the coordinates, the parameters and the closed-form terms."""
    response = io['ros'].call(Trigger, NODE + '/export', timeout=120.0)
    assert response.success, response.message
    doc = json.loads(response.message)
    assert doc['coordinates'] == list(model.coordinates)
    assert set(doc['parameters']) == set(model.parameter_names)
    assert len(doc['terms']['M']) == 6 and len(doc['terms']['M'][0]) == 6
    assert 'm3' in doc['terms']['M'][0][0]


def test_diagnostics_are_published(io):
    """/diagnostics carries the model, joint_states and controller statuses."""
    msg = io['inbox']['diagnostics'].wait_for(
        lambda m: any(s.name.startswith('dynamics_node: controller') for s in m.status),
        10.0)
    assert msg is not None, 'no /diagnostics from dynamics_node'
    names = {s.name for s in msg.status}
    assert {'dynamics_node: model', 'dynamics_node: joint_states',
            'dynamics_node: controller'} <= names
    controller = next(s for s in msg.status if s.name == 'dynamics_node: controller')
    keys = {kv.key for kv in controller.values}
    assert {'update_rate_hz', 'compute_ms_p50', 'compute_ms_p99'} <= keys


def test_reload_good_and_bad_descriptions(io, node, model):
    """~/reload re-reads the file: a good change is swapped in, a bad one keeps the model."""
    ros = io['ros']
    system_file = node['system_file']
    doc = ros_helpers.document('mobile_manipulator')
    doc['parameters']['m3'] = 75.0
    system_file.write_text(yaml.safe_dump(doc))
    response = ros.call(Trigger, NODE + '/reload', timeout=120.0)
    assert response.success, response.message
    changed = compile_model(derive(system_from_document(doc)), backend=_backend())
    changed = changed.with_values({'m5': M5})      # still overridden by the params file
    q, qd = _random_state(model, 11)
    msg = _state_msg(model.coordinates, q, qd)
    _wait_value(io, 'M', changed.mass_matrix(q), action=lambda: io['states'].publish(msg))
    assert _describe(ros)['values']['m3'] == 75.0
    system_file.write_text('large_arm: {name: broken, joints: []}\n')
    response = ros.call(Trigger, NODE + '/reload', timeout=120.0)
    assert not response.success
    assert 'keeping the current model' in response.message
    assert 'gravity' in response.message or 'joints' in response.message, response.message
    q, qd = _random_state(model, 12)
    msg = _state_msg(model.coordinates, q, qd)
    _wait_value(io, 'M', changed.mass_matrix(q), action=lambda: io['states'].publish(msg))


# -- other processes -----------------------------------------------------------------------

def test_unknown_command_joint_is_a_startup_error(installed_prefix, work):
    """command_joints naming a joint the model does not actuate: exit 1, clear message."""
    params = _write_params(work / 'bad.yaml', ros_helpers.CONFIG / 'mobile_manipulator.yaml',
                           work / 'cache' / 'serialdyn_ros',
                           {'command_joints': ['base_x', 'wheel_left']})
    process = _start(installed_prefix, work, params)
    assert process.wait(60.0) == 1
    out = process.output()
    assert 'wheel_left' in out and 'not actuated' in out, out


def test_unknown_executor_is_a_startup_error(installed_prefix, work):
    """An executor other than events/single_threaded: exit 1, the parameter named."""
    params = _write_params(work / 'bad_executor.yaml',
                           ros_helpers.CONFIG / 'mobile_manipulator.yaml',
                           work / 'cache' / 'serialdyn_ros', {'executor': 'multi'})
    process = _start(installed_prefix, work, params)
    assert process.wait(60.0) == 1
    out = process.output()
    assert "parameter executor: 'multi' is not one of events, single_threaded" in out, out


def test_modal_coordinates_default_to_zero(installed_prefix, work, ros):
    """
    macro/micro: modes never received are 0; a separate modal estimate is merged.

    This node runs rclpy's default executor (``executor: single_threaded``; the module's
    node runs the default ``events``), so both spin paths are exercised, SIGTERM included.
    """
    params = _write_params(work / 'flex.yaml', ros_helpers.CONFIG / 'macro_micro.yaml',
                           work / 'cache' / 'serialdyn_ros',
                           {'kp': [50.0], 'kd': [5.0], 'executor': 'single_threaded'},
                           values={})
    process = _start(installed_prefix, work, params, node_name='flex_node')
    try:
        _wait_ready(ros, process, '/flex_node/describe')
        flex = compile_model(derive(system_from_document(ros_helpers.document(
            'macro_micro'))), backend=_backend())
        inbox = ros.subscribe(Float64MultiArray, '/flex_node/inertia')
        states = ros.publisher(JointState, 'joint_states')
        modes = ros.publisher(JointState, 'joint_states')
        joints = ['ralf_joint1', 'ralf_joint2', 'sam_joint1', 'sam_joint2']
        q = np.array([0.3, -0.2, 0.0, 0.0, 0.5, 0.1])
        msg = _state_msg(joints, q[[0, 1, 4, 5]], [0.0] * 4)
        io = {'inbox': {'M': inbox}}
        _wait_value(io, 'M', flex.mass_matrix(q), action=lambda: states.publish(msg))
        q_modes = q.copy()
        q_modes[2:4] = [0.05, -0.02]
        estimate = _state_msg(['ralf_link1_mode1', 'ralf_link2_mode1'], q_modes[2:4],
                              [0.0, 0.0])

        def publish():
            modes.publish(estimate)
            states.publish(msg)

        _wait_value(io, 'M', flex.mass_matrix(q_modes), action=publish)
    finally:
        assert process.stop(signal.SIGTERM) == 0, process.output()


def test_sigint_exits_cleanly(node):
    """SIGINT ends the module's node with exit code 0 (SIGTERM: the macro/micro node)."""
    process = node['process']
    assert process.alive(), process.output()
    assert process.stop(signal.SIGINT) == 0, process.output()


def test_example_params_file_starts_the_node(installed_prefix, work, ros):
    """
    config/dynamics_node.params.yaml (inline large_arm/small_arm) is accepted as is.

    It runs after the module's node has stopped (same node name, same services).
    """
    example = ros_helpers.CONFIG / 'dynamics_node.params.yaml'
    doc = yaml.safe_load(example.read_text())['dynamics_node']['ros__parameters']
    system = load_description(str(ros_helpers.CONFIG / 'mobile_manipulator.yaml'),
                              doc['large_arm'], doc['small_arm'])[1]
    assert set(doc['values']) <= set(system.parameters)
    process = _start(installed_prefix, work, example,
                     extra=['-p', f'cache_dir:={work / "cache" / "serialdyn_ros"}'])
    try:
        _wait_ready(ros, process)
        described = _describe(ros)
        assert described['values']['m6'] == doc['values']['m6']
        assert described['command_joints'] == doc['command_joints']
        expected = compile_model(derive(system), backend=_backend())
        expected = expected.with_values(doc['values'])
        q = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
        inbox = ros.subscribe(Float64MultiArray, NODE + '/inertia')
        states = ros.publisher(JointState, 'joint_states')
        msg = _state_msg(expected.coordinates, q, np.zeros(6))
        _wait_value({'inbox': {'M': inbox}}, 'M', expected.mass_matrix(q),
                    action=lambda: states.publish(msg))
    finally:
        assert process.stop(signal.SIGINT) == 0, process.output()
