"""
Check the demo: its reference generator and tracker, and the closed loop it runs.

The generator is checked against finite differences of its own positions (velocities and
accelerations are analytic) and its amplitude bound; the tracker against
:func:`serialdyn_ros.core.control.sample_trajectory`.  The closed-loop runs start the
installed ``demo`` executable (dynamics_node + sim_node + reference_node as processes) for a
few simulated seconds and require the tracking RMS below the bounds stated here:

==============================  ======================  ===================================
Run                             Bound (RMS per joint)   Typically measured here (2 cores)
==============================  ======================  ===================================
macro_micro, lockstep           1 mrad                  0.03 to 0.09 mrad
mobile_manipulator, lockstep    0.1 mrad or mm          0.0002 to 0.003 mrad or mm
mobile_manipulator, free        0.2 rad or m (bounded)  0.1 to 0.6 mrad on an idle machine,
                                                        tens of mrad under load
==============================  ======================  ===================================

The lockstep runs are deterministic (the simulator steps once per answer), so their bounds
are tight.  The free-running loop (commands through ``~/commands``) depends on how fast the
machine schedules four Python processes, so that run only checks that it stays bounded.
"""

import json

import numpy as np
from numpy.testing import assert_allclose
import pytest

import ros_helpers
from serialdyn_ros.core.control import sample_trajectory
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.pipeline import build_model
from serialdyn_ros.ros.reference import ReferenceTracker, SineReference, TrajectoryError


def test_sine_reference_is_smooth_and_bounded():
    """Positions stay within the amplitude; velocity and acceleration are its derivatives."""
    ref = SineReference([0.5, -1.0, 2.0], [0.3, 0.2, 0.1], base_frequency=0.4, ramp_time=1.5)
    t = np.linspace(0.0, 12.0, 24001)
    pos, vel, acc = ref.sample(t)
    assert np.all(np.abs(pos - ref.center) <= ref.amplitude + 1e-12)
    h = t[1] - t[0]
    assert_allclose(np.gradient(pos, h, axis=0)[1:-1], vel[1:-1], atol=1e-5)
    assert_allclose(np.gradient(vel, h, axis=0)[1:-1], acc[1:-1], atol=1e-3)
    start = ref.sample([0.0, -1.0])
    for part, value in zip(start, (ref.center, 0.0, 0.0)):
        assert_allclose(part, np.broadcast_to(value, part.shape), atol=1e-15)


def test_tracker_merges_trajectories_by_joint():
    """A newer message takes over only the joints it names; others keep theirs or hold."""
    tracker = ReferenceTracker(['a', 'b', 'c'])
    tracker.hold_at([1.0, 2.0, 3.0])
    tracker.add(['b', 'a'], 10.0, [0.0, 1.0], [[0.0, 0.0], [1.0, 2.0]], [[], []], [[], []])
    tracker.add(['b'], 10.0, [0.0], [[5.0]], [[0.5]], [[]])
    pos, vel, acc = tracker.sample(10.5)
    assert_allclose(pos, [1.0, 5.0, 3.0])
    assert_allclose(vel, [2.0, 0.5, 0.0])
    expected = sample_trajectory(np.array([10.0, 11.0]), np.array([[0.0], [2.0]]), None,
                                 None, 10.5)
    assert_allclose(pos[0], expected[0][0])
    tracker.hold_at([0.0, 0.0, 0.0], forget=False)
    assert_allclose(tracker.sample(10.5)[0], [1.0, 5.0, 0.0])
    tracker.hold_at([0.0, 0.0, 0.0])
    assert not tracker.active


@pytest.mark.parametrize('names, points, match', [
    (['a', 'x'], [[0.0, 0.0]], 'not actuated'),
    (['a', 'a'], [[0.0, 0.0]], 'duplicates'),
    (['a'], [], 'no points'),
    (['a', 'b'], [[0.0]], 'every point needs 2 positions'),
    (['a'], [[float('nan')]], 'finite'),
])
def test_tracker_rejects_bad_messages(names, points, match):
    """Unknown or duplicate joints, no points, ragged or non-finite rows raise."""
    tracker = ReferenceTracker(['a', 'b'])
    with pytest.raises(TrajectoryError, match=match):
        tracker.add(names, 0.0, [0.1 * k for k in range(len(points))], points,
                    [[] for _ in points], [[] for _ in points])


def test_tracker_rejects_unordered_times():
    """time_from_start must increase."""
    tracker = ReferenceTracker(['a'])
    with pytest.raises(TrajectoryError, match='strictly increasing'):
        tracker.add(['a'], 0.0, [0.0, 0.0], [[0.0], [1.0]], [[], []], [[], []])


@pytest.fixture(scope='module')
def cache_home(tmp_path_factory):
    """Return a private XDG cache home with both configurations' models compiled."""
    home = tmp_path_factory.mktemp('demo-cache')
    for name in ('mobile_manipulator', 'macro_micro'):
        build_model(system_from_document(ros_helpers.document(name)),
                    cache_dir=str(home / 'serialdyn_ros'))
    return home


@pytest.mark.integration
@pytest.mark.parametrize('config, options, bound, whole_run', [
    ('macro_micro', [], 1e-3, 1e-3),
    ('mobile_manipulator', [], 1e-4, 1e-4),
    ('mobile_manipulator', ['--realtime'], 0.2, 0.2),
])
def test_closed_loop_demo_converges(installed_prefix, cache_home, tmp_path, config, options,
                                    bound, whole_run):
    """The demo tracks its reference with an RMS error below the bounds, and exits 0."""
    summary_file = tmp_path / 'summary.json'
    demo = ros_helpers.Process(
        ros_helpers.executable(installed_prefix, 'demo'),
        ['--config', config, '--duration', '3', '--max-rms', str(whole_run),
         '--json', str(summary_file), *options],
        ros_helpers.node_env(installed_prefix, cache_home), tmp_path / 'logs')
    code = demo.wait(150.0)
    output = demo.output()
    assert code == 0, output
    summary = json.loads(summary_file.read_text())
    rms = summary['rms']
    joints = [j.name for arm in ('large_arm', 'small_arm')
              for j in getattr(system_from_document(ros_helpers.document(config)), arm).joints]
    assert sorted(rms) == sorted(joints)
    assert all(np.isfinite(v) and v < whole_run for v in rms.values()), output
    last = summary['windows'][-1]['rms']
    assert len(last) == len(joints) and max(last) < bound, output
    assert summary['duration'] >= 3.0, output
    assert summary['samples'] > 300, output
    assert summary['dynamics_node']['compute_ms']['p50_ms'] > 0.0
    assert 'RMS error' in output and 'compute time per update' in output
