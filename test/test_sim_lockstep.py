"""
sim_node in lockstep: the plant waits, exactly still, for the efforts of its first state.

Found in a loaded CI run: the first timer tick stepped the plant one period with zero
efforts before any controller answered, so the controller met a plant already falling
(0.026 rad/s on case 5.1's shoulder), and the lockstep demo's reference, centred on a
state of that transient, was tracked with errors 100 times the usual ones.  Independent
check: the published states against the initial pose (zero, rigid case 5.1), and one
answered state against one RK4 period of :class:`serialdyn_ros.core.simulate.Plant`.
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest

import ros_helpers


@pytest.mark.integration
def test_lockstep_sim_holds_until_the_first_efforts_then_steps_one_period(
        installed_prefix, tmp_path, model_cache):
    from sensor_msgs.msg import JointState
    from serialdyn_ros.core.description import system_from_document
    from serialdyn_ros.core.pipeline import build_model
    from serialdyn_ros.core.simulate import Plant
    cache = model_cache(tmp_path / 'cache' / 'serialdyn_ros', 'mobile_manipulator')
    client = ros_helpers.RosClient('sim_lockstep_client')
    sim = ros_helpers.Process(
        ros_helpers.executable(installed_prefix, 'sim_node'),
        ['--ros-args', '-p',
         f'system_file:={ros_helpers.CONFIG / "mobile_manipulator.yaml"}',
         '-p', 'lockstep:=true', '-p', 'publish_clock:=false', '-p', 'rate:=1000.0',
         '-p', 'lockstep_timeout:=0.02'],
        ros_helpers.node_env(installed_prefix, tmp_path / 'cache'), tmp_path / 'logs')
    try:
        inbox = client.subscribe(JointState, '/joint_states')
        efforts = client.publisher(JointState, '/sim_node/efforts')
        assert inbox.wait_for(lambda msg: True, timeout=120.0) is not None, sim.output()
        start = inbox.mark()
        held = inbox.wait_for(lambda msg: True, timeout=30.0, since=start + 3)
        assert held is not None, sim.output()
        for msg in inbox.messages[:start + 4]:
            assert list(msg.position) == [0.0] * 6, msg
            assert list(msg.velocity) == [0.0] * 6, msg
            assert list(msg.effort) == [0.0] * 6, msg
        # answer the latest state with efforts that do not hold the arm: one period of RK4
        ros_helpers.wait_until(lambda: efforts.get_subscription_count() > 0, 30.0,
                               'the simulator to subscribe to ~/efforts')
        mark = inbox.mark()
        last = inbox.messages[mark - 1]
        tau = np.array([1.0, -2.0, 0.5, 0.3, 5.0, -1.0])
        answer = JointState(name=list(last.name), effort=tau.tolist())
        answer.header.stamp = last.header.stamp
        efforts.publish(answer)
        stepped = inbox.wait_for(lambda msg: msg.header.stamp != last.header.stamp,
                                 timeout=30.0, since=mark)
        assert stepped is not None, sim.output()
        dt = ((stepped.header.stamp.sec - last.header.stamp.sec)
              + (stepped.header.stamp.nanosec - last.header.stamp.nanosec) * 1e-9)
        assert_allclose(dt, 1e-3, atol=1e-6)     # stamps: float seconds near 1.8e9
        model = build_model(system_from_document(ros_helpers.document('mobile_manipulator')),
                            cache_dir=str(cache)).model
        plant = Plant(model, np.zeros(6), np.zeros(6), max_step=5e-4)
        plant.set_efforts(tau)
        plant.advance(1e-3)
        assert_allclose(stepped.position, plant.q, rtol=1e-9, atol=1e-15)
        assert_allclose(stepped.velocity, plant.qd, rtol=1e-9, atol=1e-15)
        assert_allclose(stepped.effort, tau)
    finally:
        sim.stop()
        client.close()
