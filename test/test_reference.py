"""
Check the one trajectory adapter (serialdyn_ros.ros.reference) used by the node and the demo.

A ``JointTrajectory`` is checked and converted by :func:`prepare_trajectory_message` without
touching the tracker (the node does it in its reference thread) and installed later; a zero
stamp starts at the clock, a message over ``max_points`` is refused before conversion and
values beyond the joint_states limit are refused like joint_states.

The node's hand-off (serialdyn_ros.ros.reference_intake): the state thread's part
(``submit``, ``take_offers``) never waits for a conversion in progress (a converter held on
a gate shows it by the order of events), the messages are installed in receipt order even
when an older one is installed late, a zero stamp starts at the receipt (not at the later
conversion), a message over the size bound is refused from its CDR header before it is
decoded, and a refused one leaves the reference as it was.  The CDR reader equals rclpy's
deserialization (random messages), and rclpy's route (for another encoding) converts alike.
"""

import threading

from builtin_interfaces.msg import Duration, Time
import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.serialization import serialize_message
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from serialdyn_ros.core.joint_state import STATE_LIMIT
from serialdyn_ros.ros import reference_intake
from serialdyn_ros.ros.reference import (
    add_trajectory_message, prepare_trajectory_message, ReferenceTracker, TrajectoryError)
from serialdyn_ros.ros.reference_intake import convert_receipt, MAX_WAITING, ReferenceIntake
from serialdyn_ros.ros.trajectory_cdr import decode_trajectory, point_count

GATE_TIMEOUT = 60.0       # s: a hang guard for the threads below, never reached when right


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


# -- the node's hand-off (reference_intake) -------------------------------------------------

def _random_trajectory(rng, ragged=False):
    names = [''.join('xyz_'[k] for k in rng.integers(0, 4, rng.integers(0, 9)))
             for _ in range(rng.integers(0, 5))]
    msg = JointTrajectory(joint_names=names)
    msg.header.frame_id = 'f' * int(rng.integers(0, 7))
    msg.header.stamp = Time(sec=int(rng.integers(0, 2**31)), nanosec=int(rng.integers(0, 10**9)))
    widths = rng.integers(0, 4, 4)
    for _ in range(int(rng.integers(0, 40))):
        if ragged:
            widths = rng.integers(0, 4, 4)
        pos, vel, acc, eff = (rng.normal(size=int(w)).tolist() for w in widths)
        msg.points.append(JointTrajectoryPoint(
            positions=pos, velocities=vel, accelerations=acc, effort=eff,
            time_from_start=Duration(sec=int(rng.integers(0, 2**31)),
                                     nanosec=int(rng.integers(0, 10**9)))))
    return msg


def test_the_cdr_reader_equals_rclpys_deserialization():
    """point_count and decode_trajectory give what rclpy decodes, for random messages."""
    rng = np.random.default_rng(3)
    for case in range(120):
        msg = _random_trajectory(rng, ragged=case % 3 == 0)
        data = serialize_message(msg)
        assert point_count(data) == len(msg.points), msg
        got = decode_trajectory(data)
        stamp = msg.header.stamp
        assert got.stamp == stamp.sec + stamp.nanosec * 1e-9
        assert got.joint_names == list(msg.joint_names)
        assert_allclose(got.times_from_start, [p.time_from_start.sec
                                               + p.time_from_start.nanosec * 1e-9
                                               for p in msg.points], rtol=0, atol=0)
        for field in ('positions', 'velocities', 'accelerations'):
            rows = getattr(got, field)
            assert len(rows) == len(msg.points)
            for row, point in zip(rows, msg.points):
                assert_allclose(row, np.asarray(getattr(point, field)), rtol=0, atol=0)
    assert point_count(b'\x00\x07\x00\x00' + data[4:]) is None     # unknown encoding
    assert decode_trajectory(b'\x00\x07\x00\x00' + data[4:]) is None
    assert point_count(data[:14]) is None and decode_trajectory(data[:30]) is None


def test_an_older_trajectory_installed_late_never_takes_a_newer_ones_joint():
    """A joint follows the highest receipt order naming it, whatever the install order."""
    tracker = ReferenceTracker(['a', 'b', 'c'])
    tracker.hold_at([0.0, 0.0, 0.0])
    newer = tracker.prepare(['b'], 0.0, [0.0], [[2.0]], [[]], [[]])
    older = tracker.prepare(['a', 'b'], 0.0, [0.0], [[1.0, 1.0]], [[]], [[]])
    tracker.install(newer, order=5)
    tracker.install(older, order=4)
    assert_allclose(tracker.sample(1.0)[0], [1.0, 2.0, 0.0])
    oldest = tracker.prepare(['b'], 0.0, [0.0], [[9.0]], [[]], [[]])
    tracker.install(oldest, order=1)                 # takes nothing: both joints are newer
    assert_allclose(tracker.sample(1.0)[0], [1.0, 2.0, 0.0])
    tracker.add(['a'], 0.0, [0.0], [[3.0]], [[]], [[]])    # default: after all of them
    assert_allclose(tracker.sample(1.0)[0], [3.0, 2.0, 0.0])


def _raw(positions, stamp=Time(), points=1):
    return serialize_message(_message([positions] * points, stamp))


class _GatedNode:
    """The node's part around a ReferenceIntake, with a converter held on a gate."""

    def __init__(self, max_points=10_000):
        self.tracker = ReferenceTracker(['a', 'b'])
        self.tracker.hold_at([0.0, 0.0])
        self.events = []
        self.gate = threading.Event()
        self.started = threading.Event()
        self.rejected = []
        self.max_points = max_points
        self.intake = ReferenceIntake(self.convert)

    def convert(self, receipt):
        self.events.append(('converting', receipt.sequence))
        self.started.set()
        assert self.gate.wait(GATE_TIMEOUT)
        try:
            entry, _ = convert_receipt(self.tracker, receipt, self.max_points)
        except TrajectoryError as error:
            self.rejected.append((receipt.sequence, str(error)))
        else:
            self.tracker.offer(entry, receipt.sequence, receipt.sequence)
        self.events.append(('converted', receipt.sequence))

    def submit(self, data, now):
        self.intake.submit(data, now, 0)
        self.events.append(('submitted', self.intake.received - 1))

    def drain(self):
        """Install what is offered, until nothing is pending (state thread's part)."""
        installed = []
        deadline = threading.Event()
        for _ in range(int(GATE_TIMEOUT / 0.01)):
            installed += self.tracker.take_offers()
            if self.intake.pending == 0 and not self.tracker._offers:
                return installed
            deadline.wait(0.01)
        raise AssertionError('the conversions did not finish')


def test_the_state_thread_never_waits_for_a_conversion():
    """submit and take_offers return while a conversion is held; installs come in order."""
    node = _GatedNode()
    try:
        node.submit(_raw([1.0, 1.0], Time(sec=5)), 0.0)
        assert node.started.wait(GATE_TIMEOUT)           # message 0 is being converted
        for k in range(1, 4):                            # the state thread goes on
            node.submit(_raw([1.0 + k, -k], Time(sec=5)), 0.0)
            assert node.tracker.take_offers() == ()
            assert_allclose(node.tracker.sample(6.0)[0], [0.0, 0.0])   # still the old one
        assert ('converted', 0) not in node.events and node.intake.pending == 4
        node.gate.set()
        assert node.drain() == [0, 1, 2, 3]
        assert_allclose(node.tracker.sample(6.0)[0], [4.0, -3.0])     # the newest
        submitted_while_converting = [e for e in node.events[node.events.index(
            ('converting', 0)):node.events.index(('converted', 0))] if e[0] == 'submitted']
        assert submitted_while_converting == [('submitted', 1), ('submitted', 2),
                                              ('submitted', 3)]
    finally:
        node.gate.set()
        node.intake.stop()


def test_a_zero_stamp_starts_at_receipt_not_at_conversion():
    """The start of a zero-stamped trajectory is the clock at submit, however late converted."""
    node = _GatedNode()
    try:
        msg = _message([[0.0, 0.0], [2.0, 4.0]])         # zero stamp; points at +1 s, +2 s
        node.submit(serialize_message(msg), 100.0)       # received at 100 s
        assert node.started.wait(GATE_TIMEOUT)
        node.gate.set()                                  # converted "later"
        node.drain()
        assert_allclose(node.tracker.sample(101.5)[0], [1.0, 2.0])
    finally:
        node.gate.set()
        node.intake.stop()


def test_a_refused_reference_keeps_the_old_one(monkeypatch):
    """Over the size bound: refused from the CDR header, never decoded; bad values too."""
    node = _GatedNode(max_points=3)
    node.gate.set()
    try:
        node.submit(_raw([1.0, 2.0], Time(sec=5)), 0.0)
        node.drain()
        assert_allclose(node.tracker.sample(6.0)[0], [1.0, 2.0])

        def no_decoding(*args):
            raise AssertionError('decoded a message over the size bound')

        with monkeypatch.context() as patch:
            patch.setattr(reference_intake, 'decode_trajectory', no_decoding)
            patch.setattr(reference_intake, 'deserialize_message', no_decoding)
            node.submit(_raw([5.0, 5.0], Time(sec=5), points=4), 0.0)
            node.drain()
        node.submit(_raw([float('nan'), 5.0], Time(sec=5)), 0.0)
        node.submit(b'\x00\x01\x00\x00garbage', 0.0)
        node.drain()
        assert [s for s, _ in node.rejected] == [1, 2, 3]
        assert 'max_trajectory_points (3)' in node.rejected[0][1]
        assert 'finite' in node.rejected[1][1]
        assert_allclose(node.tracker.sample(6.0)[0], [1.0, 2.0])
    finally:
        node.intake.stop()


def test_the_waiting_queue_is_bounded():
    """Beyond MAX_WAITING waiting messages the oldest waiting one is dropped and returned."""
    node = _GatedNode()
    try:
        node.submit(_raw([0.0, 0.0]), 0.0)
        assert node.started.wait(GATE_TIMEOUT)           # 0 is converting, not waiting
        dropped = [node.intake.submit(_raw([float(k), 0.0]), 0.0, 0)
                   for k in range(1, MAX_WAITING + 3)]
        assert dropped[:MAX_WAITING] == [None] * MAX_WAITING
        assert [d.sequence for d in dropped[MAX_WAITING:]] == [1, 2]
        assert node.intake.dropped == 2 and node.intake.pending == MAX_WAITING + 1
        node.gate.set()
        assert node.drain() == [0] + list(range(3, MAX_WAITING + 3))
    finally:
        node.gate.set()
        node.intake.stop()


def test_rclpys_route_converts_like_the_cdr_reader(monkeypatch):
    """With decode_trajectory unable (another encoding), rclpy deserializes: same entry."""
    rng = np.random.default_rng(8)
    msg = _message(rng.uniform(-1.0, 1.0, (5, 2)).tolist(), Time(sec=3))
    for p in msg.points:
        p.velocities = rng.uniform(-1.0, 1.0, 2).tolist()
    receipt = reference_intake.Receipt(0, serialize_message(msg), 50.0, 0.0, 0)
    ours, count = convert_receipt(ReferenceTracker(['a', 'b']), receipt, 10)
    monkeypatch.setattr(reference_intake, 'decode_trajectory', lambda data: None)
    theirs, count_rclpy = convert_receipt(ReferenceTracker(['a', 'b']), receipt, 10)
    assert count == count_rclpy == 5
    for mine, other in zip(ours, theirs):
        assert (mine is None and other is None) or np.array_equal(mine, other)
