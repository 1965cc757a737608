"""
URDF descriptions for ``dynamics_node``: URDF XML parameters and a ``robot_description`` topic.

The expected numbers come from an independent route: :func:`build_model` of the core on
``config/mobile_ur5.yaml`` (whose small arm is the file ``urdf/ur5.urdf``), compiled with a
backend other than the node's C one.  The node gets the same UR5 as XML text, in the
``small_arm`` parameter (with a system file whose small arm is a placeholder) or on a
transient-local topic.  The node's model cache (shared by the module's nodes) is warmed
once, so a node start costs no compile; the heavier-wrist UR5 is compiled by the node.
"""

import json
from pathlib import Path
import signal
from typing import Any, Dict, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
import yaml

import ros_helpers
from ros_helpers import Process, RosClient
from serialdyn_ros.core import cache
from serialdyn_ros.core.control import ComputedTorque
from serialdyn_ros.core.description import (
    DescriptionError, load_system, read_document, system_from_document)
from serialdyn_ros.core.backends import available_backends
from serialdyn_ros.core.pipeline import build_model
from serialdyn_ros.ros.common import load_description

MOBILE_UR5 = ros_helpers.CONFIG / 'mobile_ur5.yaml'
UR5_XML = (ros_helpers.CONFIG / 'urdf' / 'ur5.urdf').read_text()
UR5_ENDS = {'small_arm_root_link': 'base_link', 'small_arm_tip_link': 'tool0'}
# the wrist_3_link mass of the UR5 (0.1879 kg) raised by a 0.5 kg tool
WRIST_MASS = '<mass value="0.1879"/>'
HEAVY_XML = UR5_XML.replace(WRIST_MASS, '<mass value="0.6879"/>')
KP, KD = [100.0], [20.0]
TIMEOUT = 20.0
BUILD_TIMEOUT = 90.0      # the node compiles the heavier UR5 (C) on two loaded cores
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _placeholder_document() -> Dict[str, Any]:
    """Return mobile_ur5 with a one-joint stand-in small arm (replaced by the parameter)."""
    doc = read_document(str(MOBILE_UR5))
    doc['small_arm'] = {'name': 'ur5', 'joints': [
        {'name': 'stand_in', 'type': 'revolute', 'axis': [0, 0, 1]}]}
    return doc


def _expected(xml: str = UR5_XML):
    """Return the core's model of mobile_ur5 with the small arm's URDF text ``xml``."""
    backend = [b for b in available_backends() if b != 'c'][0]
    if xml == UR5_XML:
        system = load_system(str(MOBILE_UR5))        # the file route: urdf: urdf/ur5.urdf
    else:
        doc = read_document(str(MOBILE_UR5))
        doc['small_arm'] = {'name': 'ur5', 'urdf_xml': xml, 'root_link': 'base_link',
                            'tip_link': 'tool0'}
        system = system_from_document(doc)
    return build_model(system, backend=backend).model


# -- description loading (no ROS graph) ------------------------------------------------------

def test_xml_parameter_gives_the_file_model(tmp_path):
    """UR5 XML + chain ends over a stand-in arm: the same description as mobile_ur5.yaml."""
    placeholder = tmp_path / 'placeholder.yaml'
    placeholder.write_text(yaml.safe_dump(_placeholder_document()))
    reference = cache.description_fingerprint(load_system(str(MOBILE_UR5)))
    _, system = load_description(str(placeholder), '', UR5_XML, UR5_ENDS)
    assert cache.description_fingerprint(system) == reference
    # the file's URDF-based section gives name and chain ends
    _, system = load_description(str(MOBILE_UR5), '', '\n  ' + UR5_XML)
    assert cache.description_fingerprint(system) == reference
    # without chain ends over a plain section, the UR5's branching tree is refused
    with pytest.raises(DescriptionError, match='small_arm_tip_link: .*branches at link '
                                               "'base_link'.*'tool0'"):
        load_description(str(placeholder), '', UR5_XML)


def test_chain_end_parameters_override_and_need_a_urdf_arm():
    """A chain end overrides the file's URDF section; for a joints section it is an error."""
    _, system = load_description(str(MOBILE_UR5), '', '',
                                 {'small_arm_root_link': 'shoulder_link'})
    assert system.small_arm.joint_names == ('shoulder_lift_joint', 'elbow_joint',
                                            'wrist_1_joint', 'wrist_2_joint',
                                            'wrist_3_joint')
    with pytest.raises(DescriptionError, match='large_arm_tip_link: is set, but large_arm '
                                               'is not given by a URDF'):
        load_description(str(MOBILE_UR5), '', '', {'large_arm_tip_link': 'chassis'})
    with pytest.raises(ValueError, match='unknown chain end'):
        load_description(str(MOBILE_UR5), '', '', {'small_arm_tip': 'tool0'})


# -- nodes -----------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def work(tmp_path_factory) -> Path:
    """Return a private directory with a model cache warmed for mobile_ur5 (C backend)."""
    root = tmp_path_factory.mktemp('node_urdf')
    build_model(load_system(str(MOBILE_UR5)), cache_dir=str(root / 'cache'))
    (root / 'placeholder.yaml').write_text(yaml.safe_dump(_placeholder_document()))
    return root


@pytest.fixture(scope='module')
def expected():
    """Return the core's model of config/mobile_ur5.yaml (not the C backend)."""
    return _expected()


@pytest.fixture(scope='module')
def ros():
    """Return an rclpy client (own context, executor thread) for the module."""
    client = RosClient('serialdyn_urdf_test_client')
    yield client
    client.close()


def _start(installed_prefix, work: Path, name: str, params: Dict[str, Any],
           cwd: Optional[Path] = None) -> Process:
    """Start dynamics_node as ``name`` with ``params`` (the module's cache, KP, KD)."""
    params = dict({'cache_dir': str(work / 'cache'), 'kp': KP, 'kd': KD}, **params)
    params_file = work / f'{name}.params.yaml'
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    env = ros_helpers.node_env(installed_prefix, work / 'xdg')
    return Process(ros_helpers.executable(installed_prefix, 'dynamics_node'),
                   ['--ros-args', '--params-file', str(params_file), '-r', f'__node:={name}'],
                   env, work / 'logs', cwd=cwd)


def _wait_service(ros: RosClient, process: Process, name: str) -> None:
    ros_helpers.wait_for_service(ros, process, f'/{name}/describe')


def _describe(ros: RosClient, name: str) -> Optional[Dict[str, Any]]:
    """Return the ~/describe document, None while the node has no model."""
    response = ros.call(Trigger, f'/{name}/describe')
    if not response.success:
        assert 'no model yet' in response.message, response.message
        return None
    return json.loads(response.message)


def _check_efforts(ros: RosClient, name: str, model, seed: int,
                   timeout: float = TIMEOUT) -> None:
    """Hold a random setpoint; the node's efforts and M at a random state equal the core's."""
    rng = np.random.default_rng(seed)
    q, qd = rng.uniform(-1.0, 1.0, model.size), rng.uniform(-1.0, 1.0, model.size)
    q_d = rng.uniform(-0.5, 0.5, len(model.actuated))
    zero = np.zeros(len(model.actuated))
    tau = ComputedTorque(model, KP, KD).efforts(q, qd, q_d, zero, zero).tau
    inertia = model.mass_matrix(q)
    # a reference sent before the node has a model is refused: wait for the model
    ros_helpers.wait_until(lambda: _describe(ros, name) is not None, timeout,
                           f'/{name} to have a model', every=0.2)
    reference = ros.publisher(JointTrajectory, f'/{name}/reference')
    ros_helpers.wait_until(lambda: reference.get_subscription_count() > 0, TIMEOUT,
                           f'/{name}/reference to be subscribed')
    reference.publish(JointTrajectory(joint_names=list(model.actuated), points=[
        JointTrajectoryPoint(positions=[float(v) for v in q_d])]))
    torque = ros.subscribe(JointState, f'/{name}/computed_torque')
    mass = ros.subscribe(Float64MultiArray, f'/{name}/inertia')
    states = ros.publisher(JointState, 'joint_states')
    state = JointState(name=list(model.coordinates), position=[float(v) for v in q],
                       velocity=[float(v) for v in qd])
    found = torque.wait_for(lambda m: list(m.name) == list(model.actuated) and np.allclose(
        m.effort, tau, rtol=1e-9, atol=1e-9), timeout, action=lambda: states.publish(state))
    last = torque.messages[-1].effort if torque.messages else None
    assert found is not None, f'no efforts equal to\n{tau}\nlast:\n{last}'
    found = mass.wait_for(lambda m: np.allclose(np.reshape(m.data, inertia.shape), inertia,
                                                rtol=1e-9, atol=1e-9), timeout,
                          action=lambda: states.publish(state))
    assert found is not None, "no ~/inertia equal to the core's"


def _log_has(process: Process, text: str, timeout: float = TIMEOUT) -> None:
    ros_helpers.wait_until(lambda: text in process.output(), timeout,
                           f'{text!r} in the log {process.log}', every=0.1)


@pytest.mark.integration
def test_node_takes_the_small_arm_from_urdf_xml(installed_prefix, work, ros, expected):
    """small_arm = the UR5 XML with its chain ends: efforts and M equal the core's."""
    process = _start(installed_prefix, work, 'xml_node', dict(
        UR5_ENDS, system_file=str(work / 'placeholder.yaml'), small_arm=UR5_XML))
    try:
        _wait_service(ros, process, 'xml_node')
        doc = _describe(ros, 'xml_node')
        assert doc['coordinates'] == list(expected.coordinates)
        assert doc['model']['cache_status'] == 'hit'      # the same description as the file
        _check_efforts(ros, 'xml_node', expected, seed=61)
    finally:
        assert process.stop(signal.SIGINT) == 0, process.output()


def _set_value(ros: RosClient, name: str, parameter: str, value: float):
    """Set a double parameter of node ``name``; return the SetParametersResult."""
    request = SetParameters.Request(parameters=[ParameterMsg(
        name=parameter, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                             double_value=value))])
    return ros.call(SetParameters, f'/{name}/set_parameters', request).results[0]


@pytest.mark.integration
def test_file_relative_urdf_from_another_directory(installed_prefix, work, ros, expected,
                                                   tmp_path):
    """
    package://.../mobile_ur5.yaml (urdf: urdf/ur5.urdf, relative to the file) in an empty cwd.

    The node starts, and run-time values are checked on the loaded description (no file
    is read again): a good one applies, a bad one is refused naming the field and value.
    """
    name = 'relative_node'
    process = _start(installed_prefix, work, name,
                     {'system_file': 'package://serialdyn_ros/config/mobile_ur5.yaml'},
                     cwd=tmp_path)
    try:
        _wait_service(ros, process, name)
        _check_efforts(ros, name, expected, seed=66)
        result = _set_value(ros, name, 'values.m3', 70.0)
        assert result.successful, result.reason
        result = _set_value(ros, name, 'values.I3z', -1.0)
        assert not result.successful
        assert 'large_arm.joints[2].link.inertia' in result.reason, result.reason
        assert 'I3z = -1' in result.reason, result.reason
        assert 'cannot read' not in process.output(), process.output()
    finally:
        assert process.stop(signal.SIGINT) == 0, process.output()


@pytest.mark.integration
@pytest.mark.parametrize('small_arm, ends, words', [
    ('<robot name="ur5"><link name="base_link">', UR5_ENDS, ['small_arm', 'invalid XML']),
    ('<?xml version="1.0"?>\n<launch/>', UR5_ENDS, ['small_arm', 'must be <robot>']),
    (UR5_XML, {}, ['small_arm_tip_link', "'ee_link', 'tool0', 'base'"]),
])
def test_bad_urdf_parameters_stop_the_node(installed_prefix, work, small_arm, ends, words):
    """Malformed XML, a wrong root, a branching tree: exit 1, the core's message, no trace."""
    system_file = str(work / 'placeholder.yaml')
    process = _start(installed_prefix, work, 'bad_xml_node',
                     dict(ends, system_file=system_file, small_arm=small_arm))
    assert process.wait(TIMEOUT) == 1, process.output()
    output = process.output()
    assert 'Traceback' not in output, output
    with pytest.raises(DescriptionError) as caught:
        load_description(system_file, '', small_arm, ends)
    assert str(caught.value) in output, output
    for word in words:
        assert word in output, (word, output)


@pytest.mark.integration
def test_robot_description_latched_before_the_node_starts(installed_prefix, work, ros,
                                                          expected):
    """A description published (transient local) before the start is taken at start."""
    publisher = ros.publisher(String, '/before/robot_description', LATCHED)
    publisher.publish(String(data=UR5_XML))
    process = _start(installed_prefix, work, 'before_node', {
        'system_file': str(MOBILE_UR5), 'small_arm_from_topic': '/before/robot_description'})
    try:
        _wait_service(ros, process, 'before_node')
        _check_efforts(ros, 'before_node', expected, seed=62)
        _log_has(process, "model 'mobile_ur5' ready")
    finally:
        assert process.stop(signal.SIGINT) == 0, process.output()
        ros.node.destroy_publisher(publisher)


def _model_status(ros: RosClient, name: str) -> DiagnosticStatus:
    inbox = ros.subscribe(DiagnosticArray, '/diagnostics')
    msg = inbox.wait_for(lambda m: any(s.name == f'{name}: model' for s in m.status), 10.0)
    assert msg is not None, f'no /diagnostics from {name}'
    return next(s for s in msg.status if s.name == f'{name}: model')


@pytest.mark.integration
def test_robot_description_after_the_start_updates_and_errors(installed_prefix, work, ros,
                                                              expected):
    """
    Waiting (no outputs, WARN), then a description, a bad one (kept), a new one, a repeat.

    The topic is given relative (``robot_description``, resolved to ``/robot_description``).
    """
    name, topic = 'after_node', '/robot_description'
    process = _start(installed_prefix, work, name, {
        'system_file': str(MOBILE_UR5), 'small_arm_from_topic': 'robot_description'})
    publisher = None
    try:
        # -- no model yet: services and parameters answer, nothing is published
        _wait_service(ros, process, name)
        response = ros.call(Trigger, f'/{name}/describe')
        assert not response.success and topic in response.message, response.message
        request = GetParameters.Request(names=['small_arm_from_topic'])
        values = ros.call(GetParameters, f'/{name}/get_parameters', request).values
        assert [v.string_value for v in values] == ['robot_description']
        status = _model_status(ros, name)
        assert status.level == DiagnosticStatus.WARN
        assert status.message == f'waiting for {topic}'
        _log_has(process, f'waiting for the robot description on {topic}')
        torque = ros.subscribe(JointState, f'/{name}/computed_torque')
        states = ros.publisher(JointState, 'joint_states')
        state = JointState(name=list(expected.coordinates), position=[0.1] * expected.size,
                           velocity=[0.0] * expected.size)
        assert torque.wait_for(lambda m: True, 1.5, action=lambda: states.publish(state)) \
            is None, 'outputs before any description'
        # -- the description arrives
        publisher = ros.publisher(String, topic, LATCHED)
        publisher.publish(String(data=UR5_XML))
        _check_efforts(ros, name, expected, seed=63)
        # -- an invalid one is refused; the model stays
        publisher.publish(String(data='<robot name="ur5"><link name="base_link">'))
        _log_has(process, 'reload failed, keeping the current model: refused the robot '
                          f'description on {topic}')
        assert 'invalid XML' in process.output()
        _check_efforts(ros, name, expected, seed=64)
        assert _model_status(ros, name).level == DiagnosticStatus.WARN
        # -- a different one is derived and swapped in
        publisher.publish(String(data=HEAVY_XML))
        heavy = _expected(HEAVY_XML)
        q = np.full(expected.size, 0.3)
        assert not np.allclose(heavy.mass_matrix(q), expected.mass_matrix(q))
        _check_efforts(ros, name, heavy, seed=65, timeout=BUILD_TIMEOUT)
        reloads = _describe(ros, name)['model']['reloads']
        assert reloads == 1, reloads
        # -- the same one again is ignored
        publisher.publish(String(data=HEAVY_XML))
        _log_has(process, f'ignored an unchanged robot description on {topic}')
        assert _describe(ros, name)['model']['reloads'] == reloads
    finally:
        if publisher is not None:
            ros.node.destroy_publisher(publisher)
        assert process.stop(signal.SIGINT) == 0, process.output()


def test_value_check_reads_no_file(tmp_path, monkeypatch):
    """
    The node's value check (System.with_values) works from any cwd and reads nothing.

    mobile_ur5.yaml names its URDF relative to the file; a re-validation of the document
    without its source used to resolve it against the working directory.
    """
    import builtins
    monkeypatch.chdir(tmp_path)
    _, system = load_description('package://serialdyn_ros/config/mobile_ur5.yaml')
    assert system.small_arm.joints[0].link.name == 'base_link'   # the 4 kg base, fixed

    def refuse(*args, **kwargs):
        raise AssertionError(f'a file was read: {args}')

    monkeypatch.setattr(builtins, 'open', refuse)
    checked = system.with_values({'m3': 70.0, 'L3': 0.5})
    assert checked.parameters['m3'] == 70.0 and checked.small_arm == system.small_arm
    with pytest.raises(DescriptionError, match=r'large_arm\.joints\[2\]\.link\.inertia: '
                                               r'must be positive semi-definite.* I3z = -1'):
        system.with_values({'I3z': -1.0})


@pytest.mark.integration
def test_node_builds_the_recursive_route(installed_prefix, work, ros, expected):
    """route = recursive: built in the child (no derivation); efforts and M = the core's."""
    process = _start(installed_prefix, work, 'recursive_node',
                     dict(system_file=str(MOBILE_UR5), route='recursive'))
    try:
        _wait_service(ros, process, 'recursive_node')
        ros_helpers.wait_until(lambda: _describe(ros, 'recursive_node') is not None,
                               BUILD_TIMEOUT, 'the recursive model', every=0.5)
        doc = _describe(ros, 'recursive_node')
        assert doc['model']['route'] == 'recursive', doc['model']
        assert doc['model']['derivation_seconds'] == 0.0
        _check_efforts(ros, 'recursive_node', expected, seed=67, timeout=BUILD_TIMEOUT)
        _log_has(process, 'route: recursive')
    finally:
        assert process.stop(signal.SIGINT) == 0, process.output()
