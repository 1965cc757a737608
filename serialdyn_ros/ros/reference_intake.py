r"""
Take ``~/reference`` messages off the state path: receive them raw, convert them in a thread.

A trajectory of ``P`` points costs :math:`O(P)` to deserialize and convert (about 0.2 s for
10,000 points), which must not hold up the ``joint_states`` callbacks of the same executor.
So the node subscribes to ``~/reference`` *raw* (the CDR bytes: no deserialization on the
state thread) and its callback only calls :meth:`ReferenceIntake.submit`, which is
:math:`O(1)`: it notes the receipt (the clock time, which is the start of a trajectory
stamped 0, and a sequence number) and wakes the intake's thread.  That thread

1. reads the point count from the CDR bytes (:func:`serialdyn_ros.ros.trajectory_cdr.
   point_count`) and refuses a message over ``max_trajectory_points`` before decoding it,
2. decodes it (:func:`serialdyn_ros.ros.trajectory_cdr.decode_trajectory`, which, unlike
   rclpy's deserializer, lets the state thread run meanwhile) and converts it
   (:meth:`serialdyn_ros.ros.reference.ReferenceTracker.prepare`, a zero stamp starting
   at the receipt), and
3. offers the converted arrays to the runtime's tracker
   (:meth:`serialdyn_ros.ros.reference.ReferenceTracker.offer`), which the state path
   installs before it next samples the reference (a few array assignments, no lock).

The messages are converted one at a time in the order of receipt, and each is installed
with its sequence number, so an older one never takes a joint from a newer one.  At most
:data:`MAX_WAITING` messages wait for the thread; when a new one arrives beyond that, the
oldest waiting one is dropped (and counted).

=====================  =================================================================
Name                   Meaning
=====================  =================================================================
``sequence``           receipt order of a message (0, 1, ...)
``received``           node clock at receipt [s] (the start of a zero-stamped trajectory)
``received_monotonic`` ``time.monotonic()`` at receipt [s]
``updates``            the node's update count at receipt
=====================  =================================================================
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import threading
import time
from typing import Any, Callable, Deque, Optional, Tuple

from rclpy.serialization import deserialize_message
from trajectory_msgs.msg import JointTrajectory

from serialdyn_ros.ros.reference import (
    prepare_trajectory_message, ReferenceTracker, TrajectoryError)
from serialdyn_ros.ros.trajectory_cdr import decode_trajectory, point_count

#: Most messages waiting for conversion; a new one beyond it drops the oldest waiting one.
MAX_WAITING = 16
JOIN_TIMEOUT = 5.0        # s: the longest stop() waits for a conversion to finish


@dataclass
class Receipt:
    """One received message and when it arrived (see the module docstring)."""

    sequence: int
    data: bytes
    received: float
    received_monotonic: float
    updates: int


class ReferenceIntake:
    """Convert submitted messages in a daemon thread, one at a time in receipt order."""

    def __init__(self, convert: Callable[[Receipt], None],
                 name: str = 'serialdyn-reference') -> None:
        """Call ``convert(receipt)`` in the thread for every submitted message."""
        self._convert = convert
        self._waiting: Deque[Receipt] = deque()
        self._wake = threading.Condition(threading.Lock())
        self._next = 0
        self._stopped = False
        self.dropped = 0
        self.errors = 0
        self.converting: Optional[Receipt] = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def thread(self) -> threading.Thread:
        """Return the converting thread."""
        return self._thread

    @property
    def received(self) -> int:
        """Return the number of messages submitted so far."""
        return self._next

    @property
    def pending(self) -> int:
        """Return the number of messages received and not yet converted."""
        return len(self._waiting) + (self.converting is not None)

    def submit(self, data: bytes, received: float, updates: int) -> Optional[Receipt]:
        """
        Queue ``data`` (the state thread; O(1)); return the oldest waiting one if dropped.

        ``received`` is the node clock now, ``updates`` the node's update count.
        """
        receipt = Receipt(self._next, data, received, time.monotonic(), updates)
        self._next += 1
        dropped = None
        with self._wake:
            if len(self._waiting) >= MAX_WAITING:
                dropped = self._waiting.popleft()
                self.dropped += 1
            self._waiting.append(receipt)
            self._wake.notify()
        return dropped

    def _run(self) -> None:
        while True:
            with self._wake:
                while not self._waiting and not self._stopped:
                    self._wake.wait()
                if self._stopped:
                    return
                receipt = self._waiting.popleft()
                self.converting = receipt
            try:
                self._convert(receipt)
            except Exception:  # noqa: B902 - the converter reports; the thread goes on
                self.errors += 1
            finally:
                self.converting = None

    def stop(self) -> None:
        """Stop the thread after the conversion in progress; forget the waiting ones."""
        with self._wake:
            self._stopped = True
            self._waiting.clear()
            self._wake.notify()
        if self._thread is not threading.current_thread():
            self._thread.join(JOIN_TIMEOUT)



def convert_receipt(tracker: ReferenceTracker, receipt: Receipt,
                    max_points: int) -> Tuple[Tuple[Any, ...], int]:
    """
    Check and convert a received message for ``tracker``; return (entry, point count).

    A message over ``max_points`` points is refused before it is decoded; a zero stamp
    starts the trajectory at ``receipt.received``.  The message is read by
    :func:`serialdyn_ros.ros.trajectory_cdr.decode_trajectory` (rclpy's deserializer only
    for another encoding).  Raise :class:`TrajectoryError` with the reason.  The tracker is
    not changed (:meth:`ReferenceTracker.offer` the entry).
    """
    count = point_count(receipt.data)
    if count is not None and count > max_points:
        raise TrajectoryError(f'the trajectory has {count} points, more than '
                              f'max_trajectory_points ({max_points})')
    decoded = decode_trajectory(receipt.data)
    if decoded is None:
        try:
            msg = deserialize_message(receipt.data, JointTrajectory)
        except Exception as error:  # noqa: B902 - rclpy raises several kinds
            raise TrajectoryError(f'cannot deserialize it: {error}') from None
        entry = prepare_trajectory_message(tracker, msg, lambda: receipt.received,
                                           max_points)
        return entry, len(msg.points)
    start = decoded.stamp if decoded.stamp != 0.0 else receipt.received
    try:
        entry = tracker.prepare(decoded.joint_names, start, decoded.times_from_start,
                                decoded.positions, decoded.velocities, decoded.accelerations)
    except (ValueError, TypeError) as error:
        if isinstance(error, TrajectoryError):
            raise
        raise TrajectoryError(str(error)) from None
    return entry, len(decoded.times_from_start)
