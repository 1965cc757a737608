r"""
Keep the desired motion of the actuated joints from streamed ``JointTrajectory`` messages.

Each accepted message covers some actuated joints from then on (a newer message takes over
the joints it names); joints never named hold :meth:`ReferenceTracker.hold_at`'s
configuration.  Sampling at time ``t`` (seconds, the clock of the message stamps) uses
:func:`serialdyn_ros.core.control.sample_trajectory`:

==================  ==========  ========================================================
Name                Shape       Meaning
==================  ==========  ========================================================
``times``           P           ``header.stamp + time_from_start`` of each point
``positions``       P x J       desired positions of the message's J joints
``velocities``      P x J       desired velocities (or none: linear interpolation)
``accelerations``   P x J       desired accelerations (or none)
==================  ==========  ========================================================
"""

from __future__ import annotations

from collections import deque
import math
from typing import Any, Callable, Deque, Dict, Optional, Sequence, Tuple

import numpy as np

from serialdyn_ros.core.control import sample_trajectory
from serialdyn_ros.core.joint_state import STATE_LIMIT


class TrajectoryError(ValueError):
    """Report a trajectory message that cannot be used (the reason is the message)."""


class ReferenceTracker:
    """Hold the desired positions, velocities and accelerations of the actuated joints."""

    def __init__(self, joints: Sequence[str]) -> None:
        """Track ``joints`` (the actuated joints, model order); hold zeros until told."""
        self.joints = tuple(joints)
        self.index = {name: i for i, name in enumerate(self.joints)}
        size = len(self.joints)
        self.hold = np.zeros(size)
        self._entries: Dict[int, Tuple[np.ndarray, np.ndarray, np.ndarray,
                                       Optional[np.ndarray], Optional[np.ndarray]]] = {}
        #: per joint, the order of the entry it follows (-1: it holds)
        self._source = np.full(size, -1, dtype=int)
        self._next_id = 0
        self._zero = np.zeros(size)
        #: entries prepared in another thread: (order, entry, note), see :meth:`offer`
        self._offers: Deque[Tuple[int, Tuple[Any, ...], Any]] = deque()

    @property
    def active(self) -> bool:
        """Return True if some joint follows a received trajectory."""
        return bool(self._entries)

    def hold_at(self, positions: Sequence[float], forget: bool = True) -> None:
        """
        Hold ``positions`` (all joints) with zero velocity where no trajectory applies.

        With ``forget`` every received trajectory is dropped, so all joints hold.
        """
        self.hold = np.array(positions, dtype=float).reshape(len(self.joints))
        if forget:
            self._entries.clear()
            self._source[:] = -1

    def add(self, joint_names: Sequence[str], start: float, times_from_start: Sequence[float],
            positions: Sequence[Sequence[float]],
            velocities: Sequence[Sequence[float]],
            accelerations: Sequence[Sequence[float]]) -> None:
        """
        Accept a trajectory for ``joint_names`` starting at ``start`` seconds.

        ``positions`` has one row per point; ``velocities``/``accelerations`` have one row
        per point, every row empty (not given) or every row full.  Raise
        :class:`TrajectoryError` with the reason when the message is unusable.
        """
        self.install(self.prepare(joint_names, start, times_from_start, positions,
                                  velocities, accelerations))

    def prepare(self, joint_names: Sequence[str], start: float,
                times_from_start: Sequence[float], positions: Sequence[Sequence[float]],
                velocities: Sequence[Sequence[float]],
                accelerations: Sequence[Sequence[float]]) -> Tuple[Any, ...]:
        """
        Check and convert a trajectory (as :meth:`add`) without changing the tracker.

        Safe to call from another thread; :meth:`install` the result where the tracker
        is sampled.
        """
        names = list(joint_names)
        if not names:
            raise TrajectoryError('joint_names is empty')
        if len(set(names)) != len(names):
            raise TrajectoryError('joint_names has duplicates')
        unknown = [n for n in names if n not in self.index]
        if unknown:
            raise TrajectoryError(f'joint(s) {", ".join(unknown)} are not actuated joints of '
                                  f'the model ({", ".join(self.joints)})')
        count = len(positions)
        if count == 0:
            raise TrajectoryError('the trajectory has no points')
        width = len(names)
        pos = _rows(positions, count, width, 'positions', required=True)
        vel = _rows(velocities, count, width, 'velocities', required=False)
        acc = _rows(accelerations, count, width, 'accelerations', required=False)
        times = np.asarray(times_from_start, dtype=float).reshape(-1)
        if times.size != count or not np.all(np.isfinite(times)):
            raise TrajectoryError('time_from_start must be finite, one per point')
        if count > 1 and not np.all(np.diff(times) > 0.0):
            raise TrajectoryError('time_from_start must be strictly increasing')
        if not math.isfinite(start):
            raise TrajectoryError('the start time is not finite')
        idx = np.array([self.index[n] for n in names], dtype=int)
        return (idx, start + times, pos, vel, acc)

    def install(self, entry: Tuple[Any, ...], order: Optional[int] = None) -> None:
        """
        Take over the joints of a trajectory from :meth:`prepare` (cheap: no conversion).

        ``order`` is the trajectory's place in the order of receipt (default: after every
        one installed so far).  A joint follows the entry of the highest order that names
        it, so an entry installed late never takes a joint from a newer one.
        """
        idx = entry[0]
        if order is None:
            order = self._next_id
        self._next_id = max(self._next_id, order + 1)
        mine = self._source[idx] < order
        if not mine.any():
            return
        self._entries[order] = entry
        self._source[idx[mine]] = order
        live = set(self._source.tolist())
        for old in [k for k in self._entries if k not in live]:
            del self._entries[old]

    def offer(self, entry: Tuple[Any, ...], order: int, note: Any = None) -> None:
        """
        Queue an entry prepared in another thread; :meth:`take_offers` installs it.

        Safe from any thread (one ``deque.append``); ``note`` comes back from
        :meth:`take_offers`.
        """
        self._offers.append((order, entry, note))

    def take_offers(self) -> Sequence[Any]:
        """
        Install the offered entries (the sampling thread; cheap); return their notes.

        Each is installed with its ``order`` (see :meth:`install`).
        """
        offers = self._offers
        if not offers:
            return ()
        notes = []
        while offers:
            order, entry, note = offers.popleft()
            self.install(entry, order)
            notes.append(note)
        return notes

    def sample(self, t: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return desired ``(positions, velocities, accelerations)`` at time ``t``."""
        pos = self.hold.copy()
        vel = self._zero.copy()
        acc = self._zero.copy()
        for entry_id, (idx, times, p, v, a) in self._entries.items():
            own = self._source[idx] == entry_id
            sp, sv, sa = sample_trajectory(times, p, v, a, t)
            if own.all():
                pos[idx], vel[idx], acc[idx] = sp, sv, sa
            else:
                pos[idx[own]], vel[idx[own]], acc[idx[own]] = sp[own], sv[own], sa[own]
        return pos, vel, acc


def add_trajectory_message(tracker: ReferenceTracker, msg: Any, now: Callable[[], float],
                           max_points: Optional[int] = None) -> None:
    """
    Add a ``trajectory_msgs/JointTrajectory`` to ``tracker`` (the one message adapter).

    The trajectory starts at ``header.stamp``, or at ``now()`` (seconds, the node clock)
    when the stamp is zero.  A message with more than ``max_points`` points is refused
    before anything is converted.  Raise :class:`TrajectoryError` with the reason.
    """
    tracker.install(prepare_trajectory_message(tracker, msg, now, max_points))


def prepare_trajectory_message(tracker: ReferenceTracker, msg: Any, now: Callable[[], float],
                               max_points: Optional[int] = None) -> Tuple[Any, ...]:
    """Check and convert a trajectory message as :func:`add_trajectory_message` (no change)."""
    points = msg.points
    if max_points is not None and len(points) > max_points:
        raise TrajectoryError(f'the trajectory has {len(points)} points, more than '
                              f'max_trajectory_points ({max_points})')
    stamp = msg.header.stamp
    start = stamp.sec + stamp.nanosec * 1e-9
    if start == 0.0:
        start = now()
    try:
        return tracker.prepare(
            msg.joint_names, start,
            [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in points],
            [p.positions for p in points], [p.velocities for p in points],
            [p.accelerations for p in points])
    except (ValueError, TypeError) as error:
        if isinstance(error, TrajectoryError):
            raise
        raise TrajectoryError(str(error)) from None


def _rows(rows: Sequence[Sequence[float]], count: int, width: int, what: str,
          required: bool) -> Optional[np.ndarray]:
    if isinstance(rows, np.ndarray) and rows.ndim == 2:      # decoded: one array
        lengths = {rows.shape[1]} if len(rows) else set()
    else:
        lengths = {len(r) for r in rows}
    if not required and lengths == {0}:
        return None
    if lengths != {width}:
        raise TrajectoryError(f'every point needs {width} {what}'
                              + ('' if required else ' (or none at all)'))
    if isinstance(rows, np.ndarray):
        arr = rows.astype(float, copy=False).reshape(count, width)
    else:
        arr = np.array([np.asarray(r, dtype=float) for r in rows]).reshape(count, width)
    if not np.all(np.isfinite(arr)):
        raise TrajectoryError(f'{what} must be finite')
    if not np.abs(arr).max() <= STATE_LIMIT:
        raise TrajectoryError(f'{what} beyond +-{STATE_LIMIT:g} (the joint_states limit)')
    return arr


#: Relative frequencies and weights of the three sines of each joint (weights sum to 1).
HARMONICS = ((1.0, 0.5), (1.618, 0.3), (2.414, 0.2))


class SineReference:
    r"""
    Generate a smooth, bounded test trajectory: a sum of sines under a quintic ramp.

    .. math::

        q_{d,j}(t) = c_j + A_j\, s(t) \sum_k w_k \sin(\omega_{jk} t + \varphi_{jk}),\qquad
        |q_{d,j} - c_j| \le A_j,

    with :math:`s` the quintic smoothstep from 0 to 1 over ``ramp_time`` (so position,
    velocity and acceleration start at ``c``, 0, 0), :math:`\omega_{jk} = 2\pi f_0 r_k
    (1 + 0.1 j)` and fixed phases.  ``t`` is the time since the start.
    """

    def __init__(self, center: Sequence[float], amplitude: Sequence[float],
                 base_frequency: float = 0.2, ramp_time: float = 2.0) -> None:
        """Set the center ``c`` and amplitude bound ``A`` per joint, ``f_0`` in Hz."""
        self.center = np.asarray(center, dtype=float).reshape(-1)
        self.amplitude = np.asarray(amplitude, dtype=float).reshape(-1)
        if self.amplitude.size == 1:
            self.amplitude = np.full(self.center.size, self.amplitude[0])
        if self.amplitude.size != self.center.size:
            raise ValueError(f'amplitude must have 1 or {self.center.size} values')
        if not (base_frequency > 0.0 and ramp_time >= 0.0):
            raise ValueError('base_frequency must be > 0 and ramp_time >= 0')
        joints = np.arange(self.center.size)
        self.omega = np.array([[2.0 * math.pi * base_frequency * ratio * (1.0 + 0.1 * j)
                                for ratio, _ in HARMONICS] for j in joints])
        self.phase = np.array([[0.7 * j + 1.3 * k for k in range(len(HARMONICS))]
                               for j in joints])
        self.weight = np.array([w for _, w in HARMONICS])
        self.ramp_time = float(ramp_time)

    def _ramp(self, t: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.ramp_time == 0.0:
            one = np.where(t >= 0.0, 1.0, 0.0)
            return one, np.zeros_like(t), np.zeros_like(t)
        T = self.ramp_time
        x = np.clip(t / T, 0.0, 1.0)
        s = x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)
        ds = 30.0 * x * x * (1.0 - x) ** 2 / T
        dds = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / (T * T)
        return s, ds, dds

    def sample(self, times: Sequence[float]) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return positions, velocities, accelerations (len(times) x joints)."""
        t = np.asarray(times, dtype=float).reshape(-1, 1, 1)
        arg = self.omega[None] * t + self.phase[None]
        w = self.weight[None, None]
        S = np.sum(w * np.sin(arg), axis=2)
        dS = np.sum(w * self.omega[None] * np.cos(arg), axis=2)
        ddS = -np.sum(w * self.omega[None] ** 2 * np.sin(arg), axis=2)
        s, ds, dds = (v.reshape(-1, 1) for v in self._ramp(t.reshape(-1)))
        A = self.amplitude[None]
        pos = self.center[None] + A * s * S
        vel = A * (ds * S + s * dS)
        acc = A * (dds * S + 2.0 * ds * dS + s * ddS)
        return pos, vel, acc
