"""
The payload_estimator node on synthetic joint_states of case 5.1 with a 50 % heavier m6.

The test publishes the plant's states and efforts (``NumericModel.generalized_forces``,
not the regressor) 1 ms apart by their stamps; a stand-in ``dynamics_node`` in the test
process (named differently in each test, so that a stale participant of the other test
cannot answer) declares ``values.m6`` (and, in the first test, ``values.L6c``) so that
``apply`` can be checked through the real parameter service.
"""

import time

import numpy as np
import pytest

import ros_helpers
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.pipeline import symbolic_model
import systems
from test_identification import PLANT, trajectory


def states():
    numeric = compile_model(symbolic_model(systems.build('case51')), 'lambda')
    plant = numeric.with_values(PLANT)
    times = np.arange(0.0, 3.0, 1e-3)
    q, qd, qdd = trajectory(times, plant.size)
    tau = [plant.generalized_forces(a, b, c) for a, b, c in zip(q, qd, qdd)]
    return plant.coordinates, times, q, qd, np.array(tau)


def run(installed_prefix, tmp_path, declare_l6c, target_name):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    client = ros_helpers.RosClient('payload_estimator_test')
    target = rclpy.create_node(target_name, context=client.context)
    target.declare_parameter('values.m6', 2.5)
    if declare_l6c:
        target.declare_parameter('values.L6c', 0.2)
    client.executor.add_node(target)
    node = ros_helpers.Process(
        ros_helpers.executable(installed_prefix, 'payload_estimator'),
        ['--ros-args', '-p',
         f'system_file:={ros_helpers.CONFIG / "mobile_manipulator.yaml"}',
         '-p', 'apply:=true', '-p', 'apply_period:=0.2', '-p', 'publish_rate:=20.0',
         '-p', f'target_node:=/{target_name}'],
        ros_helpers.node_env(installed_prefix), tmp_path / 'logs')
    try:
        estimates = client.subscribe(Float64MultiArray, '/payload_estimator/estimate')
        diagnostics = client.subscribe(DiagnosticArray, '/diagnostics')
        assert estimates.wait_for(lambda m: True, timeout=120.0) is not None, node.output()
        from rclpy.qos import QoSProfile
        publisher = client.publisher(JointState, 'joint_states', QoSProfile(depth=1000))
        names, times, q, qd, tau = states()
        for k, t in enumerate(times):
            msg = JointState(name=list(names), position=q[k].tolist(),
                             velocity=qd[k].tolist(), effort=tau[k].tolist())
            msg.header.stamp.sec, nanos = divmod(int(round((50.0 + t) * 1e9)), 10 ** 9)
            msg.header.stamp.nanosec = nanos
            publisher.publish(msg)
            time.sleep(0.001)           # about real time: the node keeps up, nothing is lost
        def updates():
            for msg in reversed(diagnostics.messages):
                for status in msg.status:
                    if status.name == 'payload_estimator':
                        return int({v.key: v.value for v in status.values}['updates'])
            return -1

        def settled():
            # every state processed: the update count stops growing (not only the estimate,
            # which a busy node may not publish for a while)
            before = updates()
            time.sleep(1.0)
            return before > 0 and updates() == before
        ros_helpers.wait_until(settled, 90.0, 'the estimator to process every state')
        mark = estimates.mark()
        assert estimates.wait_for(lambda m: True, timeout=10.0, since=mark) is not None
        last = estimates.messages[-1]
        labels = last.layout.dim[0].label.split(', ')
        found = dict(zip(labels, last.data))
        return client, target, found, diagnostics, node
    except BaseException:
        node.stop()
        client.close()
        raise


@pytest.mark.integration
def test_payload_estimator_converges_and_applies(installed_prefix, tmp_path):
    client, target, found, diagnostics, node = run(installed_prefix, tmp_path, True, 'stand_in_dynamics')
    try:
        diag = [{v.key: v.value for v in st.values} for m in diagnostics.messages[-1:]
                for st in m.status]
        assert abs(found['m6'] - PLANT['m6']) < 0.01 * PLANT['m6'], (found, diag)
        assert abs(found['L6c'] - PLANT['L6c']) < 0.01 * PLANT['L6c'], (found, diag)
        ros_helpers.wait_until(
            lambda: abs(target.get_parameter('values.m6').value - PLANT['m6']) < 0.01 * 3.75,
            30.0, 'values.m6 applied on the target node')
        status = diagnostics.wait_for(
            lambda m: any(s.name == 'payload_estimator' and s.level == b'\x00'
                          for s in m.status), timeout=10.0)
        assert status is not None, node.output()
    finally:
        node.stop()
        client.close()


@pytest.mark.integration
def test_payload_estimator_reports_refused_values_once(installed_prefix, tmp_path):
    client, target, found, diagnostics, node = run(installed_prefix, tmp_path, False, 'stand_in_refusing')
    try:
        status = diagnostics.wait_for(
            lambda m: any(s.name == 'payload_estimator' and 'values refused' in s.message
                          for s in m.status), timeout=30.0)
        assert status is not None, node.output()
        assert node.output().count('not retried') == 1, node.output()
    finally:
        node.stop()
        client.close()
