"""
Check the one trajectory adapter (serialdyn_ros.ros.reference) used by the node and the demo.

A ``JointTrajectory`` is checked and converted by :func:`prepare_trajectory_message` without
touching the tracker (the node does it in its reference thread) and installed later; a zero
stamp starts at the clock, a message over ``max_points`` is refused before conversion and
values beyond the joint_states limit are refused like joint_states.
"""

from builtin_interfaces.msg import Duration, Time
import numpy as np
from numpy.testing import assert_allclose
import pytest
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from serialdyn_ros.core.joint_state import STATE_LIMIT
from serialdyn_ros.ros.reference import (
    add_trajectory_message, prepare_trajectory_message, ReferenceTracker, TrajectoryError)


def _message(positions, stamp=Time(), seconds=None):
    msg = JointTrajectory(joint_names=['a', 'b'])
    msg.header.stamp = stamp
    seconds = seconds or list(range(1, len(positions) + 1))
    msg.points = [JointTrajectoryPoint(positions=list(p), time_from_start=Duration(sec=s))
                  for p, s in zip(positions, seconds)]
    return msg


def test_prepare_leaves_the_tracker_until_installed():
    """The converted trajectory applies only once installed."""
    tracker = ReferenceTracker(['a', 'b'])
    tracker.hold_at([0.5, -0.5])
    entry = prepare_trajectory_message(tracker, _message([[1.0, 2.0]], Time(sec=10)),
                                       lambda: 0.0)
    assert not tracker.active
    assert_allclose(tracker.sample(11.0)[0], [0.5, -0.5])
    tracker.install(entry)
    assert tracker.active
    assert_allclose(tracker.sample(11.0)[0], [1.0, 2.0])


def test_a_zero_stamp_starts_at_the_clock():
    """header.stamp 0 means 'now' (the node's and the demo monitor's clock alike)."""
    tracker = ReferenceTracker(['a', 'b'])
    add_trajectory_message(tracker, _message([[0.0, 0.0], [2.0, 4.0]]), lambda: 100.0)
    # points at 101 s and 102 s: half way at 101.5 s
    assert_allclose(tracker.sample(101.5)[0], [1.0, 2.0])
    stamped = ReferenceTracker(['a', 'b'])
    add_trajectory_message(stamped, _message([[0.0, 0.0], [2.0, 4.0]], Time(sec=7)),
                           lambda: 100.0)
    assert_allclose(stamped.sample(8.5)[0], [1.0, 2.0])


def test_size_and_magnitude_limits():
    """More than max_points points, or a value beyond STATE_LIMIT, is refused."""
    tracker = ReferenceTracker(['a', 'b'])
    with pytest.raises(TrajectoryError, match='max_trajectory_points'):
        prepare_trajectory_message(tracker, _message([[0.0, 0.0]] * 4), lambda: 0.0, 3)
    prepare_trajectory_message(tracker, _message([[0.0, 0.0]] * 3), lambda: 0.0, 3)
    for value in (1e300, STATE_LIMIT * 1.000001, -np.inf):
        with pytest.raises(TrajectoryError):
            add_trajectory_message(tracker, _message([[0.0, value]]), lambda: 0.0)
    add_trajectory_message(tracker, _message([[0.0, STATE_LIMIT]]), lambda: 0.0)
    assert tracker.active and tracker.sample(5.0)[0][1] == STATE_LIMIT
