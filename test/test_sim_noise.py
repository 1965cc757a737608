"""
sim_node's ``noise`` (published positions only) and ``values.*`` (the plant's own payload).

The plant is held still at zero (``hold_until_command``, rigid case 5.1): the published
positions are then pure noise of the requested standard deviation, the velocities exactly
zero; the published efforts of a held plant are zero whatever the payload, so the
plant's ``values.m6`` is checked through the parameter it reports.
"""

import numpy as np
import pytest

import ros_helpers


@pytest.mark.integration
def test_sim_node_adds_seeded_noise_to_the_published_positions(installed_prefix, tmp_path):
    from rcl_interfaces.srv import GetParameters
    from sensor_msgs.msg import JointState
    client = ros_helpers.RosClient('sim_noise_client')
    sim = ros_helpers.Process(
        ros_helpers.executable(installed_prefix, 'sim_node'),
        ['--ros-args', '-p',
         f'system_file:={ros_helpers.CONFIG / "mobile_manipulator.yaml"}',
         '-p', 'noise:=0.001', '-p', 'noise_seed:=5', '-p', 'values.m6:=3.75'],
        ros_helpers.node_env(installed_prefix), tmp_path / 'logs')
    try:
        inbox = client.subscribe(JointState, '/joint_states')
        first = inbox.wait_for(lambda msg: True, timeout=120.0)
        assert first is not None, sim.output()
        start = inbox.mark()
        assert inbox.wait_for(lambda msg: True, timeout=30.0, since=start + 400) is not None
        messages = inbox.messages[start:start + 400]
        position = np.array([m.position for m in messages])
        velocity = np.array([m.velocity for m in messages])
        assert position.shape == (400, 6)
        assert np.all(velocity == 0.0)
        assert abs(position.std() - 0.001) < 0.1 * 0.001
        assert abs(position.mean()) < 0.1 * 0.001
        # Independent samples: no two messages repeat the same noise.
        assert len({tuple(p) for p in position}) == 400
        get = client.node.create_client(GetParameters, '/sim_node/get_parameters')
        assert get.wait_for_service(timeout_sec=30.0)
        future = get.call_async(GetParameters.Request(names=['values.m6', 'noise']))
        ros_helpers.wait_until(future.done, 30.0, 'the parameters of sim_node')
        values = [v.double_value for v in future.result().values]
        assert values == [3.75, 0.001]
    finally:
        sim.stop()
        client.close()


@pytest.mark.integration
def test_sim_node_refuses_negative_noise(installed_prefix, tmp_path):
    sim = ros_helpers.Process(
        ros_helpers.executable(installed_prefix, 'sim_node'),
        ['--ros-args', '-p',
         f'system_file:={ros_helpers.CONFIG / "mobile_manipulator.yaml"}',
         '-p', 'noise:=-0.1'],
        ros_helpers.node_env(installed_prefix), tmp_path / 'logs')
    code = sim.popen.wait(120.0)
    assert code == 1, sim.output()
    assert 'noise must be a finite number >= 0' in sim.output()
