r"""
Read a serialized ``trajectory_msgs/JointTrajectory`` (plain CDR) without rclpy's deserializer.

rclpy's ``deserialize_message`` builds one Python object per point while holding the GIL for
tens of milliseconds at a time (10,000 points: about 0.3 s with gaps of 50 ms in which no
other thread of the process runs), so the node's state thread would stall even though the
conversion runs in another thread.  This reader walks the points with ``struct`` (a Python
loop, which the interpreter interrupts every switch interval, 5 ms, for a thread waiting for
the GIL), keeps the offsets of the numbers and gathers them with numpy.

The layout (plain little-endian CDR, encapsulation 0x0001, which the ROS 2 middlewares
produce on little-endian machines; alignment is relative to the body after the 4-byte
encapsulation header; a ``float64`` sequence aligns its numbers to 8 bytes when it has
any):

==========================================  =========================================
Field                                       Encoding
==========================================  =========================================
``header.stamp``                            int32 sec, uint32 nanosec
``header.frame_id``                         uint32 length (with the NUL), the bytes
``joint_names``                             uint32 count, then each as a string
``points``                                  uint32 count, then each point:
``positions``, ``velocities``,              uint32 count, the float64 numbers
``accelerations``, ``effort``
``time_from_start``                         int32 sec, uint32 nanosec
==========================================  =========================================

:func:`decode_trajectory` returns None for anything else (another encoding, bytes that end
early): the caller then deserializes with rclpy.  ``test/test_reference.py`` compares it
with rclpy's deserialization on random messages.
"""

from __future__ import annotations

import struct
from typing import List, NamedTuple, Optional, Sequence, Union

import numpy as np

#: CDR encapsulation identifiers read here (plain little-endian CDR) and struct prefixes
ENDIANNESS = {b'\x00\x01': '<'}
BODY = 4                  # bytes of the encapsulation header

Rows = Union[np.ndarray, List[np.ndarray]]


class Trajectory(NamedTuple):
    """A decoded ``JointTrajectory``: what the reference tracker uses."""

    stamp: float                      # header.stamp [s]
    joint_names: List[str]
    times_from_start: np.ndarray      # P
    positions: Rows                   # P x J (a list of rows when they differ in length)
    velocities: Rows
    accelerations: Rows


class _Reader:
    def __init__(self, data: bytes, endian: str) -> None:
        self.data = data
        self.word = struct.Struct(endian + 'I')
        self.pair = struct.Struct(endian + 'iI')
        self.offset = BODY

    def align(self, size: int) -> None:
        self.offset += -(self.offset - BODY) % size

    def count(self) -> int:
        self.align(4)
        value = self.word.unpack_from(self.data, self.offset)[0]
        self.offset += 4
        if value > len(self.data):
            raise struct.error('a length beyond the message')
        return value

    def seconds(self) -> float:
        self.align(4)
        sec, nanosec = self.pair.unpack_from(self.data, self.offset)
        self.offset += 8
        return sec + nanosec * 1e-9

    def string(self) -> str:
        length = self.count()
        raw = self.data[self.offset:self.offset + length]
        self.offset += length
        if len(raw) != length:
            raise struct.error('a string beyond the message')
        return bytes(raw).rstrip(b'\x00').decode('utf-8')

    def numbers(self) -> tuple:
        """Skip a float64 sequence; return (index of its first number, count)."""
        count = self.count()
        if not count:
            return 0, 0
        self.align(8)
        first = (self.offset - BODY) // 8
        self.offset += 8 * count
        return first, count


def point_count(data: bytes) -> Optional[int]:
    """Return the number of points from the bytes before them, or None (see the module)."""
    endian = ENDIANNESS.get(bytes(data[:2]))
    if endian is None:
        return None
    reader = _Reader(data, endian)
    try:
        reader.seconds()
        reader.string()
        for _ in range(reader.count()):
            reader.string()
        return reader.count()
    except (struct.error, UnicodeDecodeError):
        return None


def decode_trajectory(data: bytes) -> Optional[Trajectory]:
    """Decode a serialized ``JointTrajectory``, or return None (see the module docstring)."""
    endian = ENDIANNESS.get(bytes(data[:2]))
    if endian is None:
        return None
    reader = _Reader(data, endian)
    try:
        stamp = reader.seconds()
        reader.string()
        names = [reader.string() for _ in range(reader.count())]
        count = reader.count()
        starts = np.zeros((4, count), dtype=np.int64)
        sizes = np.zeros((4, count), dtype=np.int64)
        times = np.zeros(count)
        for k in range(count):
            for field in range(4):
                starts[field, k], sizes[field, k] = reader.numbers()
            times[k] = reader.seconds()
        if reader.offset > len(data):
            return None
    except (struct.error, UnicodeDecodeError):
        return None
    numbers = np.frombuffer(data, dtype=endian + 'f8', offset=BODY,
                            count=(len(data) - BODY) // 8)
    rows = [_gather(numbers, starts[f], sizes[f]) for f in range(3)]
    return Trajectory(stamp, names, times, *rows)


def _gather(numbers: np.ndarray, starts: np.ndarray, sizes: Sequence[int]) -> Rows:
    """Return the rows of one field: a P x J array if every row has J numbers."""
    sizes = np.asarray(sizes)
    if sizes.size and np.all(sizes == sizes[0]):
        width = int(sizes[0])
        if width == 0:
            return np.zeros((sizes.size, 0))
        return numbers[starts[:, None] + np.arange(width)[None, :]].astype(float)
    return [numbers[s:s + n].astype(float) for s, n in zip(starts.tolist(), sizes.tolist())]
