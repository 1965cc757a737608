"""
Check ``reference_node``'s window stamps, and the installed node on a simulated clock.

Each message covers ``[stamp, stamp + lead + horizon]`` with the stamp ``lead`` seconds in
the past; a clock still below ``lead`` (a simulated ``/clock`` that starts at 0) must give a
valid positive stamp instead of a negative time (which used to crash the node).  The
integration test runs the installed executable with ``use_sim_time`` and ``/clock`` at
0.1 s, streams ``joint_states`` and checks the trajectory it publishes.
"""

import pytest

import ros_helpers
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.ros.reference_node import EARLIEST_STAMP_NS, window_start_nanoseconds


@pytest.mark.parametrize('now_ns, lead_ns, expected', [
    (10_000_000_000, 250_000_000, 9_750_000_000),
    (250_000_001, 250_000_000, 1),
    (250_000_000, 250_000_000, EARLIEST_STAMP_NS),
    (100_000_000, 250_000_000, EARLIEST_STAMP_NS),
    (1, 250_000_000, EARLIEST_STAMP_NS),
    (5_000, 0, 5_000),
])
def test_window_start_is_lead_before_now_and_never_below_one_nanosecond(now_ns, lead_ns,
                                                                         expected):
    """The stamp is ``now - lead``, clamped to 1 ns (0 would mean "when received")."""
    assert EARLIEST_STAMP_NS == 1
    assert window_start_nanoseconds(now_ns, lead_ns) == expected


@pytest.mark.integration
def test_reference_node_streams_on_a_simulated_clock_below_its_lead(installed_prefix,
                                                                    tmp_path):
    """
    With ``/clock`` from 0.1 s, below ``lead``, the node keeps running and publishes.

    A timer on simulated time fires only when ``/clock`` advances, so the clock steps by
    0.05 s (the period at ``rate`` 20 Hz) every 0.1 s of wall time; ``lead`` is 30 s so that
    the clock stays below it for a minute however slowly the node starts.
    """
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    system = system_from_document(ros_helpers.document('mobile_manipulator'))
    joints = [j.name for arm in (system.large_arm, system.small_arm) for j in arm.joints]
    center = [0.1 * k for k in range(len(joints))]
    horizon, lead = 1.0, 30.0
    clock_ns = [100_000_000]
    ros = ros_helpers.RosClient('reference_node_test_client')
    node = None
    try:
        clock = ros.publisher(Clock, '/clock')
        states = ros.publisher(JointState, 'joint_states')
        inbox = ros.subscribe(JointTrajectory, '/reference_node/reference')
        node = ros_helpers.Process(
            ros_helpers.executable(installed_prefix, 'reference_node'),
            ['--ros-args', '-p', 'use_sim_time:=true', '-p', f'horizon:={horizon}',
             '-p', f'lead:={lead}', '-p', 'point_spacing:=0.05'],
            ros_helpers.node_env(installed_prefix), tmp_path / 'logs')

        def publish() -> None:
            assert node.alive(), node.output()
            now = Time(sec=clock_ns[0] // 1_000_000_000, nanosec=clock_ns[0] % 1_000_000_000)
            clock.publish(Clock(clock=now))
            msg = JointState(name=joints, position=center)
            msg.header.stamp = now
            states.publish(msg)
            clock_ns[0] += 50_000_000

        for _ in range(4):
            msg = inbox.wait_for(lambda m: True, timeout=60.0, since=inbox.mark(),
                                 action=publish)
            assert msg is not None, node.output()
            assert clock_ns[0] < lead * 1e9, 'the clock passed the lead: the test is void'
            assert list(msg.joint_names) == joints
            stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            assert stamp_ns == EARLIEST_STAMP_NS, node.output()
            # the window covers the clock's present and the horizon after it
            last = msg.points[-1].time_from_start
            end = stamp_ns * 1e-9 + last.sec + last.nanosec * 1e-9
            assert end >= clock_ns[0] * 1e-9 + horizon
            # centered on the measured positions before the motion starts
            assert msg.points[0].positions.tolist() == pytest.approx(center, abs=1e-12)
        assert node.alive(), node.output()
        assert 'Nanoseconds value must not be negative' not in node.output()
    finally:
        if node is not None:
            assert node.stop() == 0, node.output()
        ros.close()
