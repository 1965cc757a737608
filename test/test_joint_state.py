"""
Check the joint-state merger (serialdyn_ros.core.joint_state), the node's input stage.

Messages are merged by name into the model order; bad ones are refused whole and counted
by reason; a joint set by two different name sets (two publishers) counts source switches.
"""

import math

import numpy as np
from numpy.testing import assert_allclose

from serialdyn_ros.core.joint_state import (
    IGNORED, INVALID, JointStateMerger, MERGED, PARTIAL, READY, STATE_LIMIT)

COORDINATES = ('a', 'b', 'mode')
ACTUATED = ('a', 'b')


def test_partial_messages_merge_by_name_until_ready():
    """Two partial messages in any order give the full state; modal ones are optional."""
    merger = JointStateMerger(COORDINATES, ACTUATED)
    assert merger.merge(['b'], [2.0], [0.2], 0, 1.0) == PARTIAL
    assert not merger.ready
    assert merger.merge(['a', 'ghost'], [1.0, 9.0], [0.1, 9.0], 0, 2.0) == READY
    assert merger.ready
    assert_allclose(merger.q, [1.0, 2.0, 0.0])
    assert_allclose(merger.qd, [0.1, 0.2, 0.0])
    assert merger.missing() == ('mode',)
    assert merger.counters == {'unknown_names': 1}
    assert merger.merge(['mode', 'a', 'b'], [3.0, 4.0, 5.0], [], 0, 3.0) == MERGED
    assert_allclose(merger.q, [4.0, 5.0, 3.0])
    assert_allclose(merger.qd, 0.0)
    assert merger.no_velocity.all() and merger.counters['no_velocity'] == 1
    assert merger.oldest_required() == 3.0
    assert merger.stale(3.4, 0.5) == () and merger.stale(3.6, 0.5) == ('a', 'b')


def test_bad_messages_are_refused_whole_and_counted():
    """Every refusal leaves the state as it was and names its reason."""
    merger = JointStateMerger(COORDINATES, ACTUATED)
    merger.merge(['a', 'b'], [1.0, 2.0], [0.0, 0.0], 0, 1.0)
    cases = [([], [], [], 0, 'no names'),
             (['a'], [1.0, 2.0], [], 0, 'mismatched array lengths'),
             (['a'], [1.0], [1.0, 2.0], 0, 'mismatched array lengths'),
             (['a'], [1.0], [], 3, 'mismatched array lengths'),
             (['a', 'a'], [1.0, 2.0], [], 0, 'duplicate names'),
             (['a'], [math.nan], [], 0, 'NaN or infinite position/velocity'),
             (['a'], [0.0], [math.inf], 0, 'NaN or infinite position/velocity'),
             (['a'], [STATE_LIMIT * 1.01], [], 0, f'position/velocity beyond +-{STATE_LIMIT:g}')]
    for names, pos, vel, efforts, reason in cases:
        assert merger.merge(names, pos, vel, efforts, 5.0) == INVALID
        assert merger.last_problem == reason
    assert_allclose(merger.q, [1.0, 2.0, 0.0])
    assert merger.oldest_required() == 1.0
    assert merger.invalid_count == len(cases)
    assert merger.invalid['mismatched array lengths'] == 3
    assert merger.merge(['ghost'], [0.0], [], 0, 5.0) == IGNORED
    assert merger.counters['ignored_unknown'] == 1
    # exactly the limit is accepted
    assert merger.merge(['a'], [STATE_LIMIT], [-STATE_LIMIT], 0, 6.0) == MERGED


def test_conflicting_publishers_count_source_switches():
    """A joint set alternately by two name sets counts a switch per change of source."""
    merger = JointStateMerger(COORDINATES, ACTUATED)
    full = ['a', 'b', 'mode']
    merger.merge(full, [1.0, 2.0, 3.0], [], 0, 1.0)
    merger.merge(['mode'], [0.5], [], 0, 1.1)         # a separate modal estimator: no conflict
    merger.merge(full, [1.0, 2.0, 3.0], [], 0, 1.2)
    assert merger.switched() == {'mode': 2}
    merger = JointStateMerger(COORDINATES, ACTUATED)
    merger.merge(['a', 'b'], [1.0, 2.0], [], 0, 1.0)
    merger.merge(['mode'], [0.5], [], 0, 1.0)
    for k in range(5):                                 # a stray publisher of joint b
        merger.merge(['b'], [-7.0], [], 0, 2.0 + k)
        merger.merge(['a', 'b'], [1.0, 2.0], [], 0, 2.5 + k)
    assert merger.switched() == {'b': 10}
    assert merger.switches[0] == 0 and merger.switches[2] == 0


def test_carry_over_keeps_the_received_state_by_name():
    """A new model's merger takes the old one's received coordinates and counters."""
    old = JointStateMerger(COORDINATES, ACTUATED)
    old.merge(['a', 'b'], [1.0, 2.0], [0.1, 0.2], 0, 1.0)
    old.merge([], [], [], 0, 1.0)
    new = JointStateMerger(('b', 'a', 'c'), ('a', 'b', 'c'))
    new.carry_over(old)
    assert_allclose(new.q, [2.0, 1.0, 0.0])
    assert_allclose(new.qd, [0.2, 0.1, 0.0])
    assert list(new.received) == [True, True, False] and not new.ready
    assert new.invalid == {'no names': 1}
    assert np.isneginf(new.last_rx[2])
