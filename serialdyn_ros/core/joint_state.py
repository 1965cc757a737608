r"""
Merge partial joint-state messages by name into one consistent state (ROS-free).

Every message names some coordinates; their positions (and velocities, when given) replace
the merged ones.  A message is refused whole, counted by reason, when it is not usable: no
names, array lengths that do not match, duplicate names, a non-finite value or one beyond
:data:`STATE_LIMIT`.  Names the model does not know are ignored (counted).

==================  ==========  ========================================================
Name                Shape       Meaning
==================  ==========  ========================================================
``q``, ``qd``       N           merged positions and velocities, model order (0 = never
                                received; a message without velocities gives 0)
``received``        N           the coordinate was received at least once
``last_rx``         N           monotonic time of its last update (``-inf`` = never)
``no_velocity``     N           its last message had no velocities
``sources``         N           id of the name set (publisher) that last set it
``switches``        N           times it was set by a different name set than before
==================  ==========  ========================================================

The state is *ready* once every required (actuated) coordinate has been received.  Two
publishers that set the same joint with different name sets (two drivers, a stray test
publisher) make the joint jump between their values: every change of source is counted
in ``switches`` so that the conflict can be reported.
"""

from __future__ import annotations

import math
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

#: |position| and |velocity| above this (m, rad, m/s, rad/s, modal units) are refused: no
#: robot gets there, and squares of such values overflow the terms to inf.
STATE_LIMIT = 1e6
#: Distinct name sets remembered (a publisher cycling names cannot grow memory).
NAME_CACHE_LIMIT = 64

#: :meth:`JointStateMerger.merge` outcomes.
INVALID = 'invalid'
IGNORED = 'ignored'
PARTIAL = 'partial'
READY = 'ready'
MERGED = 'merged'

_NEVER = -math.inf


def state_problem(positions: np.ndarray, velocities: np.ndarray) -> str:
    """Name why positions/velocities were refused (non-finite or beyond the limit)."""
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(velocities))):
        return 'NaN or infinite position/velocity'
    return f'position/velocity beyond +-{STATE_LIMIT:g}'


class JointStateMerger:
    """Hold the merged state of ``coordinates``; ready when ``required`` were all received."""

    def __init__(self, coordinates: Sequence[str], required: Sequence[str]) -> None:
        """Index ``coordinates`` (model order); ``required`` are the actuated ones."""
        self.coordinates = tuple(coordinates)
        self.index = {name: i for i, name in enumerate(self.coordinates)}
        n = len(self.coordinates)
        self.required = np.array([self.index[name] for name in required], dtype=int)
        self.required_sel = (slice(None) if np.array_equal(self.required, np.arange(n))
                             else self.required)
        self.q = np.zeros(n)
        self.qd = np.zeros(n)
        self.received = np.zeros(n, dtype=bool)
        self.last_rx = np.full(n, _NEVER)
        self.no_velocity = np.zeros(n, dtype=bool)
        self.sources = np.full(n, -1, dtype=int)
        self.switches = np.zeros(n, dtype=np.int64)
        self.ready = False
        #: refused messages per reason
        self.invalid: Dict[str, int] = {}
        #: ``no_velocity``, ``unknown_names`` (some names unknown), ``ignored_unknown``
        #: (every name unknown)
        self.counters: Dict[str, int] = {}
        self.last_problem = ''
        self._names: Dict[Tuple[str, ...], Tuple[object, object, int, int]] = {}
        self._next_source = 0

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def _refuse(self, reason: str) -> str:
        self.invalid[reason] = self.invalid.get(reason, 0) + 1
        self.last_problem = reason
        return INVALID

    @property
    def invalid_count(self) -> int:
        """Return the number of refused messages."""
        return sum(self.invalid.values())

    def _map(self, names: Tuple[str, ...]) -> Tuple[object, object, int, int]:
        """Return ``(message index, coordinate index, known count, source id)`` (cached)."""
        entry = self._names.get(names)
        if entry is None:
            if len(self._names) >= NAME_CACHE_LIMIT:
                self._names.clear()
            source = self._next_source
            self._next_source += 1
            if names == self.coordinates:
                entry = (slice(None), slice(None), len(names), source)
            else:
                src, dst = [], []
                for i, name in enumerate(names):
                    j = self.index.get(name)
                    if j is not None:
                        src.append(i)
                        dst.append(j)
                entry = (np.array(src, dtype=int), np.array(dst, dtype=int), len(dst), source)
            self._names[names] = entry
        return entry

    def merge(self, names: Sequence[str], positions: Sequence[float],
              velocities: Sequence[float], effort_count: int, now: float) -> str:
        """
        Merge one message received at monotonic time ``now``; return the outcome.

        :data:`INVALID` (refused, reason in ``last_problem``), :data:`IGNORED` (no known
        name), :data:`PARTIAL` (merged, not every required coordinate received yet),
        :data:`READY` (merged, the first complete state) or :data:`MERGED`.
        """
        count = len(names)
        if count == 0:
            return self._refuse('no names')
        pos = np.asarray(positions, dtype=float)
        vel = np.asarray(velocities, dtype=float)
        if pos.shape != (count,) or vel.shape not in ((0,), (count,)) or \
                effort_count not in (0, count):
            return self._refuse('mismatched array lengths')
        key = tuple(names)
        if key not in self._names and len(set(key)) != count:
            return self._refuse('duplicate names')
        # One comparison per array rejects NaN (compares false), inf and beyond-range values.
        if not np.abs(pos).max() <= STATE_LIMIT or \
                (vel.shape[0] and not np.abs(vel).max() <= STATE_LIMIT):
            return self._refuse(state_problem(pos, vel))
        src, dst, known, source = self._map(key)
        if not known:
            self._count('ignored_unknown')
            return IGNORED
        if known != count:
            self._count('unknown_names')
        self.q[dst] = pos[src]
        if vel.shape[0]:
            self.qd[dst] = vel[src]
            self.no_velocity[dst] = False
        else:
            self.qd[dst] = 0.0
            self.no_velocity[dst] = True
            self._count('no_velocity')
        previous = self.sources[dst]
        changed = previous != source
        if changed.any():
            self.switches[dst] += changed & (previous >= 0)
            self.sources[dst] = source
        self.last_rx[dst] = now
        self.received[dst] = True
        if self.ready:
            return MERGED
        if not self.received[self.required].all():
            return PARTIAL
        self.ready = True
        return READY

    def oldest_required(self) -> float:
        """Return the monotonic time of the least recently updated required coordinate."""
        return float(self.last_rx[self.required_sel].min()) if self.required.size else math.inf

    def carry_over(self, other: 'JointStateMerger') -> None:
        """Take the received coordinates and the counts of ``other`` (a previous model's)."""
        for name, j in self.index.items():
            i = other.index.get(name)
            if i is not None and other.received[i]:
                self.q[j], self.qd[j] = other.q[i], other.qd[i]
                self.received[j], self.last_rx[j] = True, other.last_rx[i]
                self.no_velocity[j] = other.no_velocity[i]
        self.ready = bool(self.received[self.required].all())
        self.invalid = dict(other.invalid)
        self.counters = dict(other.counters)

    def missing(self, required_only: bool = False) -> Tuple[str, ...]:
        """Return the coordinates never received (only the required ones if asked)."""
        if required_only:
            return tuple(self.coordinates[i] for i in self.required if not self.received[i])
        return tuple(n for n, ok in zip(self.coordinates, self.received) if not ok)

    def switched(self) -> Dict[str, int]:
        """Return the source switches of every coordinate set by more than one name set."""
        return {self.coordinates[i]: int(c) for i, c in enumerate(self.switches) if c}

    def stale(self, now: float, timeout: float) -> Tuple[str, ...]:
        """Return the required coordinates not updated for more than ``timeout`` s."""
        age = now - self.last_rx[self.required]
        return tuple(self.coordinates[i] for i, a in zip(self.required, age) if a > timeout)


def sample_problem(values: np.ndarray, limit: float) -> Optional[str]:
    """Return why ``values`` are unusable (non-finite or beyond ``limit``), else None."""
    values = np.asarray(values, dtype=float)
    if not values.size or np.abs(values).max() <= limit:
        return None
    if not np.all(np.isfinite(values)):
        return 'not finite'
    return f'beyond +-{limit:g}'
