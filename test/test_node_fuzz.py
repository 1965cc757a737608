r"""
Fuzz the installed ``dynamics_node`` with 10,000 seeded, partly malformed ``joint_states``.

The node (mobile manipulator, every coordinate actuated) receives good messages (full
states in shuffled name order, partial ones, some without velocities, some with unknown
extra names, stamps out of order, large values up to the documented limit of 1e6) and bad
ones (NaN or infinite positions/velocities, finite values beyond 1e6 such as 1e300,
mismatched array lengths, duplicate names, empty messages).  This process replays the node's documented merge rules (coordinates by name,
bad messages skipped, no velocities = zero velocity) and evaluates the core
(:class:`~serialdyn_ros.core.evaluate.NumericModel` of the same description, the same
compiled kernel loaded from the node's cache, and :mod:`serialdyn_ros.core.control`) at
every merged state.  Checks:

* the node is alive afterwards and every value on ``~/inertia``, ``~/coriolis``,
  ``~/gravity``, ``~/commands`` and ``~/computed_torque`` is finite;
* each ``~/computed_torque`` (stamped with its input) equals the core's efforts
  :math:`\tau` at the state merged from the message with that stamp;
* the unstamped outputs, in arrival order, equal the core's terms at some state of the
  replayed sequence (in order: a subsequence match);
* after a final known-good state the outputs equal the core's result at it;
* the node's count of skipped messages (``~/describe``) equals the bad messages sent.

The node's subscription is best effort (sensor QoS) and this publisher reliable (a
compatible pair that is delivered best effort); ``qos_depth`` 10000 and a paced publisher
keep DDS from dropping.  Should messages be dropped anyway, the replay no longer applies
to partial messages: the strict per-stamp check then covers the full-state messages only.
"""

import json
import math
from pathlib import Path
import shutil
import signal
import time
from typing import Any, Dict, List, Optional, Tuple

from builtin_interfaces.msg import Time
import numpy as np
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
import yaml

import ros_helpers
from ros_helpers import Process, RosClient
from serialdyn_ros.core.control import (
    actuated_indices, InverseDynamicsSolver, reference_acceleration, SingularityError)
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.pipeline import build_model

pytestmark = pytest.mark.integration

SEED = 20261214
COUNT = 10_000
BATCH = 10                  # messages per burst
BURST_PAUSE = 0.004         # seconds between bursts (at most 2.5 kHz on average)
KP, KD = 100.0, 20.0
NODE = '/fuzz_dynamics_node'
TERMS = ('inertia', 'coriolis', 'gravity', 'commands')
DEPTH = 10_000
GOOD_STAMP = 1_000_000      # good stamps count up from here; out-of-order ones lie below
FINAL = Time(sec=3_000_000, nanosec=5)
STATE_LIMIT = 1e6           # the node's documented bound on |position| and |velocity|
EFFORT_LIMIT = 1e6          # its documented bound on |effort|: beyond, the update is refused
TERM_LIMIT = 1e12           # and on |M|, |C|, |h|: beyond, nothing is published
BAD_KINDS = ('nan position', 'inf velocity', '-inf position', 'short positions',
             'long velocities', 'bad efforts', 'duplicate names', 'empty message',
             'names without positions', 'huge positions', 'huge velocities')
GOOD_KINDS = ('full', 'full no velocity', 'partial', 'partial no velocity',
              'extra unknown names', 'unknown names only', 'out of order stamp',
              'zero stamp', 'large positions', 'large velocities')
WEIGHTS = {'full': 30, 'full no velocity': 4, 'partial': 10, 'partial no velocity': 3,
           'extra unknown names': 4, 'unknown names only': 3, 'out of order stamp': 6,
           'zero stamp': 1, 'large positions': 2, 'large velocities': 2,
           **{kind: 4 for kind in BAD_KINDS}}


# -- the messages ---------------------------------------------------------------------------

class Sent:
    """One fuzz message and what the replay expects from it."""

    def __init__(self, kind: str, msg: JointState) -> None:
        """Keep the message, its stamp and whether the node must skip it."""
        self.kind = kind
        self.msg = msg
        self.stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self.bad = kind in BAD_KINDS


def _random_state(rng: np.random.Generator, n: int) -> Tuple[np.ndarray, np.ndarray]:
    return rng.uniform(-2.0, 2.0, n), rng.uniform(-1.5, 1.5, n)


def make_messages(coordinates: List[str], seed: int = SEED,
                  count: int = COUNT) -> List[Sent]:
    """Return ``count`` seeded fuzz messages (see the module docstring)."""
    rng = np.random.default_rng(seed)
    kinds = list(WEIGHTS)
    p = np.array([WEIGHTS[k] for k in kinds], dtype=float)
    p /= p.sum()
    n = len(coordinates)
    out = []
    late = 1
    for i in range(count):
        kind = kinds[rng.choice(len(kinds), p=p)]
        q, qd = _random_state(rng, n)
        names = list(coordinates)
        order = rng.permutation(n)
        names = [names[j] for j in order]
        q, qd = q[order], qd[order]
        stamp = Time(sec=GOOD_STAMP + i, nanosec=int(rng.integers(0, 10 ** 9)))
        positions, velocities, efforts = list(q), list(qd), []
        if kind in ('full no velocity', 'partial no velocity'):
            velocities = []
        if kind.startswith('partial'):
            keep = int(rng.integers(1, n))
            names, positions = names[:keep], positions[:keep]
            velocities = velocities[:keep]
        if kind in ('extra unknown names', 'unknown names only'):
            extra = [f'ghost_{j}' for j in range(int(rng.integers(1, 4)))]
            if kind == 'unknown names only':
                names, positions, velocities = extra, [0.0] * len(extra), []
            else:
                names = names + extra
                positions = positions + list(rng.uniform(-9, 9, len(extra)))
                velocities = velocities + list(rng.uniform(-9, 9, len(extra)))
        if kind == 'out of order stamp':
            stamp = Time(sec=late, nanosec=0)
            late += 1
        if kind == 'zero stamp':
            stamp = Time()
        if kind == 'huge positions':
            j = int(rng.integers(0, n))
            positions[j] = float(rng.choice([1e300, -1e300, 1e154, 1e20, 1.0000001e6]))
        if kind == 'huge velocities':
            j = int(rng.integers(0, n))
            velocities[j] = float(rng.choice([1e300, -1e300, 1e154, 1e20, -1.0000001e6]))
        if kind == 'large positions':
            j = int(rng.integers(0, n))
            positions[j] = float(rng.choice([1e3, -1e5, 1e6, -1e6]))
        if kind == 'large velocities':
            j = int(rng.integers(0, n))
            velocities[j] = float(rng.choice([1e3, -1e5, 1e6, -1e6]))
        if kind == 'nan position':
            positions[int(rng.integers(0, n))] = math.nan
        if kind == 'inf velocity':
            velocities[int(rng.integers(0, n))] = math.inf
        if kind == '-inf position':
            positions[int(rng.integers(0, n))] = -math.inf
        if kind == 'short positions':
            positions = positions[:-1]
        if kind == 'long velocities':
            velocities = velocities + [0.0]
        if kind == 'bad efforts':
            efforts = [0.0] * (len(names) + 1)
        if kind == 'duplicate names':
            names[-1] = names[0]
        if kind == 'empty message':
            names, positions, velocities = [], [], []
        if kind == 'names without positions':
            positions, velocities = [], []
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = names
        msg.position = [float(v) for v in positions]
        msg.velocity = [float(v) for v in velocities]
        msg.effort = [float(v) for v in efforts]
        out.append(Sent(kind, msg))
    return out


# -- the replay -----------------------------------------------------------------------------

class Replay:
    """Merge joint states as the node documents it and evaluate the core at each state."""

    def __init__(self, model, coordinates: List[str], actuated: List[str]) -> None:
        """Start with nothing received; ``model`` is the core's numeric model."""
        self.model = model
        self.index = {name: i for i, name in enumerate(coordinates)}
        n = len(coordinates)
        self.q, self.qd = np.zeros(n), np.zeros(n)
        self.received = np.zeros(n, dtype=bool)
        self.r = actuated_indices(coordinates, actuated)
        self.solver = InverseDynamicsSolver(n, self.r, model.input_matrix())
        self.hold: Optional[np.ndarray] = None
        self.commanding = False

    def accept(self, msg: JointState) -> Optional[int]:
        """Merge ``msg``; return None if the node skips it, else how many names it knows."""
        names, count = list(msg.name), len(msg.name)
        pos, vel = np.asarray(msg.position, float), np.asarray(msg.velocity, float)
        if count == 0 or pos.size != count or vel.size not in (0, count) or \
                len(msg.effort) not in (0, count) or len(set(names)) != count:
            return None
        if not np.all(np.abs(pos) <= STATE_LIMIT) or not np.all(np.abs(vel) <= STATE_LIMIT):
            return None                     # NaN, inf or beyond the documented limit
        known = 0
        for i, name in enumerate(names):
            j = self.index.get(name)
            if j is None:
                continue
            self.q[j] = pos[i]
            self.qd[j] = vel[i] if vel.size else 0.0
            self.received[j] = True
            known += 1
        return known

    def outputs(self) -> Optional[Dict[str, Any]]:
        """Return the core's outputs at the merged state (None: the node publishes none)."""
        if not self.received[self.r].all():
            return None
        if self.hold is None:
            self.hold = self.q[self.r].copy()
        with np.errstate(all='ignore'):
            terms = self.model.evaluate(self.q, self.qd)
            if not np.abs(terms.buffer).max() <= TERM_LIMIT:
                return self._refused(None)
            a_r = reference_acceleration(self.q[self.r], self.qd[self.r], self.hold,
                                         np.zeros(self.r.size), np.zeros(self.r.size),
                                         np.full(self.r.size, KP), np.full(self.r.size, KD))
            try:
                tau = self.solver.solve(terms.M, terms.tau, a_r).tau.copy()
            except SingularityError:
                tau = None
            if tau is not None and not np.abs(tau).max() <= EFFORT_LIMIT:
                tau = None
        outputs = {'inertia': terms.M.copy(), 'coriolis': terms.C.copy(),
                   'gravity': terms.G.copy(), 'commands': tau, 'torque': tau}
        if tau is None:
            return self._refused(outputs)
        self.commanding = True
        return outputs

    def _refused(self, outputs: Optional[Dict[str, Any]]) -> Optional[Dict[str, Any]]:
        """A refused update: one zero command (stamped as the state) if it was commanding."""
        if self.commanding:
            self.commanding = False
            zero = np.zeros(self.r.size)
            if outputs is None:
                outputs = {'inertia': None, 'coriolis': None, 'gravity': None}
            outputs.update({'commands': zero, 'torque': zero})
        return outputs


# -- fixtures -------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def work(tmp_path_factory) -> Path:
    """Return a private directory; the model cache is warmed for the mobile manipulator."""
    root = tmp_path_factory.mktemp('fuzz')
    system_file = root / 'system.yaml'
    shutil.copy(ros_helpers.CONFIG / 'mobile_manipulator.yaml', system_file)
    return root


@pytest.fixture(scope='module')
def model(work, model_cache):
    """Return the core's numeric model (compiled once, the node loads it from the cache)."""
    system = system_from_document(ros_helpers.document('mobile_manipulator'))
    model_cache(work / 'cache', 'mobile_manipulator')
    return build_model(system, cache_dir=str(work / 'cache')).model


@pytest.fixture(scope='module')
def node(installed_prefix, work, model):
    """Start dynamics_node (qos_depth 10000, no state timeout) and stop it afterwards."""
    params = {'system_file': str(work / 'system.yaml'), 'cache_dir': str(work / 'cache'),
              'qos_depth': DEPTH, 'state_timeout': 0.0, 'kp': [KP], 'kd': [KD]}
    params_file = work / 'params.yaml'
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    env = ros_helpers.node_env(installed_prefix, work / 'xdg')
    process = Process(ros_helpers.executable(installed_prefix, 'dynamics_node'),
                      ['--ros-args', '--params-file', str(params_file),
                       '-r', f'__node:={NODE[1:]}'], env, work / 'logs')
    yield process
    if process.alive():
        process.stop(signal.SIGINT)


@pytest.fixture(scope='module')
def ros():
    """Return an rclpy client (own context and executor thread)."""
    client = RosClient('fuzz_client')
    yield client
    client.close()


def _values(msg: Any) -> np.ndarray:
    if isinstance(msg, JointState):
        return np.asarray(msg.effort, dtype=float)
    dims = msg.layout.dim
    data = np.asarray(msg.data, dtype=float)
    return data.reshape(dims[0].size, dims[1].size) if len(dims) == 2 else data


def _close(value: np.ndarray, expected: Optional[np.ndarray]) -> bool:
    if expected is None or value.shape != expected.shape:
        return False
    scale = max(1.0, float(np.max(np.abs(expected))))
    return bool(np.allclose(value, expected, rtol=1e-9, atol=1e-9 * scale))


def _describe(ros: RosClient) -> Dict[str, Any]:
    response = ros.call(Trigger, f'{NODE}/describe', timeout=10.0)
    assert response.success, response.message
    return json.loads(response.message)


def _subsequence_misses(received: List[np.ndarray], expected: List[np.ndarray]) -> int:
    """
    Match ``received`` in order against ``expected``; return how many found no match.

    Leading copies of the first and trailing copies of the last expected value are
    skipped (those states are published until the node answers).
    """
    while received and _close(received[0], expected[0]):
        received = received[1:]
    while received and _close(received[-1], expected[-1]):
        received = received[:-1]
    misses, k = 0, 1
    for value in received:
        j = k
        while j < len(expected) and not _close(value, expected[j]):
            j += 1
        if j == len(expected):
            misses += 1
        else:
            k = j + 1
    return misses


def test_fuzzed_joint_states(node, ros, model):
    """10,000 fuzzed joint states: alive, all finite, every output the core's value."""
    started = time.monotonic()
    reliable = QoSProfile(depth=DEPTH, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE)
    inbox = {key: ros.subscribe(Float64MultiArray, f'{NODE}/{key}', reliable)
             for key in TERMS}
    inbox['torque'] = ros.subscribe(JointState, f'{NODE}/computed_torque', reliable)
    pub = ros.publisher(JointState, 'joint_states', reliable)
    coordinates = list(model.coordinates)
    actuated = list(model.actuated)
    replay = Replay(model, coordinates, actuated)

    # a first full state: the node holds it as its reference
    rng = np.random.default_rng(SEED - 1)
    q0, qd0 = _random_state(rng, len(coordinates))
    first = JointState(name=coordinates, position=list(q0), velocity=list(qd0))
    first.header.stamp = Time(sec=GOOD_STAMP - 1)
    replay.accept(first)
    initial = replay.outputs()
    ros_helpers.wait_until(lambda: pub.get_subscription_count() > 0, 30.0,
                           f'the node subscribing joint_states (log {node.log})')
    for key in ('torque',) + TERMS:
        got = inbox[key].wait_for(lambda m: True, 30.0, action=lambda: pub.publish(first),
                                  every=0.2)
        assert got is not None, f'no {key} output:\n{node.output()[-3000:]}'
    time.sleep(0.5)
    marks = {key: box.mark() for key, box in inbox.items()}
    before = _describe(ros)['statistics']

    messages = make_messages(coordinates)
    expected_seq: Dict[str, List[np.ndarray]] = {key: [initial[key]] for key in TERMS}
    by_stamp: Dict[Tuple[int, int], Tuple[Optional[np.ndarray], bool]] = {}
    send_start = time.monotonic()
    for i, sent in enumerate(messages):
        pub.publish(sent.msg)
        if i % BATCH == BATCH - 1:
            time.sleep(BURST_PAUSE)
    send_seconds = time.monotonic() - send_start
    for sent in messages:
        known = replay.accept(sent.msg)
        assert (known is None) == sent.bad, sent.kind
        if not known:
            continue
        outputs = replay.outputs()
        full_state = known == len(coordinates)
        if outputs is None:
            continue
        if sent.stamp != (0, 0):
            by_stamp[sent.stamp] = (outputs['torque'], full_state)
        for key in TERMS:
            if outputs[key] is not None:
                expected_seq[key].append(outputs[key])

    # the final known-good state
    q1, qd1 = _random_state(rng, len(coordinates))
    final = JointState(name=coordinates, position=list(q1), velocity=list(qd1))
    final.header.stamp = FINAL
    replay.accept(final)
    last = replay.outputs()
    got = inbox['torque'].wait_for(
        lambda m: (m.header.stamp.sec, m.header.stamp.nanosec) == (FINAL.sec, FINAL.nanosec),
        20.0, since=marks['torque'], action=lambda: pub.publish(final), every=0.5)
    assert got is not None, f'no output for the final state:\n{node.output()[-3000:]}'
    np.testing.assert_allclose(_values(got), last['torque'], rtol=1e-9, atol=1e-9)
    for key in TERMS:
        ros_helpers.wait_until(
            lambda: inbox[key].messages and _close(_values(inbox[key].messages[-1]),
                                                   last[key]),
            10.0, f'{key} equal to the core at the final state')
    assert node.alive(), node.output()[-3000:]
    after = _describe(ros)['statistics']

    # every output finite; the stamped efforts equal the core's at their state
    received = {key: [_values(m) for m in box.messages[marks[key]:]]
                for key, box in inbox.items()}
    for key, values in received.items():
        bad = [v for v in values if not np.all(np.isfinite(v))]
        assert not bad, f'{len(bad)} non-finite {key} messages'
    rejected = sum(after['invalid_messages'].values()) - sum(
        before['invalid_messages'].values())
    bad_sent = sum(s.bad for s in messages)
    repeats = sum((m.header.stamp.sec, m.header.stamp.nanosec) in (
        (FINAL.sec, FINAL.nanosec), (GOOD_STAMP - 1, 0))
        for m in inbox['torque'].messages[marks['torque']:])
    updates = after['updates'] - before['updates'] - repeats
    expected_updates = len(expected_seq['inertia']) - 1
    dropped = updates != expected_updates or rejected != bad_sent
    wrong_full, wrong_partial, unknown_stamps, checked = 0, 0, 0, 0
    for msg in inbox['torque'].messages[marks['torque']:]:
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if stamp in ((0, 0), (FINAL.sec, FINAL.nanosec), (GOOD_STAMP - 1, 0)):
            continue
        if stamp not in by_stamp:
            unknown_stamps += 1
            continue
        tau, full = by_stamp[stamp]
        checked += 1
        if not _close(_values(msg), tau):
            if full:
                wrong_full += 1
            else:
                wrong_partial += 1
    misses = {key: _subsequence_misses(received[key], expected_seq[key] + [last[key]])
              for key in TERMS}
    figures = {'sent': len(messages), 'bad': bad_sent, 'good': len(messages) - bad_sent,
               'send_seconds': round(send_seconds, 2), 'rejected': rejected,
               'node_updates': updates, 'expected_updates': expected_updates,
               'torque_checked_by_stamp': checked, 'torque_wrong_full': wrong_full,
               'torque_wrong_partial': wrong_partial, 'unknown_stamps': unknown_stamps,
               'received': {k: len(v) for k, v in received.items()},
               'unmatched': misses,
               'ignored_unknown': after['counters'].get('ignored_unknown', 0)
               - before['counters'].get('ignored_unknown', 0),
               'non_finite_skipped': after['counters'].get('non_finite', 0)
               - before['counters'].get('non_finite', 0),
               'seconds': round(time.monotonic() - started, 1)}
    print('fuzz figures:', json.dumps(figures))
    assert unknown_stamps == 0, figures
    assert wrong_full == 0, figures
    assert checked >= 0.5 * sum(1 for s in messages if s.kind == 'full'), figures
    assert bad_sent >= 0.2 * len(messages) and rejected <= bad_sent, figures
    assert rejected >= 0.95 * bad_sent, figures
    if not dropped:
        assert wrong_partial == 0, figures
        assert rejected == bad_sent, figures
        assert all(m == 0 for m in misses.values()), figures
        assert figures['ignored_unknown'] == sum(
            s.kind == 'unknown names only' for s in messages), figures


def test_message_mix_is_seeded():
    """The fuzz sequence is reproducible and covers every kind."""
    names = ['a', 'b', 'c']
    one, two = make_messages(names, count=2000), make_messages(names, count=2000)
    assert [s.kind for s in one] == [s.kind for s in two]
    assert {s.kind for s in one} == set(WEIGHTS)
