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
mobile_manipulator, free        none (load-dependent,   0.1 to 0.6 mrad on an idle machine,
                                bench/bench_demo.py)    1.5 rad at load average 15
==============================  ======================  ===================================

The lockstep runs are deterministic (the simulator steps once per answer), so their bounds
are tight.  The free-running loop (commands through ``~/commands``) depends on how fast the
machine schedules four Python processes, so that run only checks that the loop runs and
reports; how many states per second it gets through, and so how well it tracks, is a
benchmark (``python bench/bench_demo.py``), never asserted here.

One more lockstep run writes a tracking record and an MCAP file (``--record-tracking``,
``--mcap``); the file is read back with mcap-ros2-support's decoder and compared with the
record and with rclpy's deserialization of the same bytes.
"""

import json

import numpy as np
from numpy.testing import assert_allclose
import pytest

import ros_helpers
from serialdyn_ros.core.control import sample_trajectory
from serialdyn_ros.core.description import system_from_document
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
def cache_home(tmp_path_factory, model_cache):
    """Return a private XDG cache home with both configurations' models compiled."""
    home = tmp_path_factory.mktemp('demo-cache')
    model_cache(home / 'serialdyn_ros', 'mobile_manipulator', 'macro_micro')
    return home


#: Wall seconds a demo run may take for its simulated time (under a load average of 14 the
#: lockstep loop ran 25 times slower than real time): a hang guard, not a speed limit.
WALL_LIMIT = 900.0


def _run_demo(installed_prefix, cache_home, tmp_path, config, options):
    """Run the installed demo for 3 simulated seconds; return (exit code, output, summary)."""
    summary_file = tmp_path / 'summary.json'
    demo = ros_helpers.Process(
        ros_helpers.executable(installed_prefix, 'demo'),
        ['--config', config, '--duration', '3', '--wall-limit', str(WALL_LIMIT), '--json',
         str(summary_file), *options],
        ros_helpers.node_env(installed_prefix, cache_home), tmp_path / 'logs')
    code = demo.wait(WALL_LIMIT + 300.0)
    output = demo.output()
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else None
    return code, output, summary


def _joints(config):
    system = system_from_document(ros_helpers.document(config))
    return [j.name for arm in (system.large_arm, system.small_arm) for j in arm.joints]


@pytest.mark.integration
@pytest.mark.parametrize('config, bound, whole_run', [
    ('macro_micro', 1e-3, 1e-3),
    ('mobile_manipulator', 1e-4, 1e-4),
])
def test_closed_loop_demo_converges(installed_prefix, cache_home, tmp_path, config, bound,
                                    whole_run):
    """The lockstep demo tracks its reference with an RMS error below the bounds, exits 0."""
    code, output, summary = _run_demo(installed_prefix, cache_home, tmp_path, config,
                                      ['--max-rms', str(whole_run)])
    assert code == 0, output
    rms = summary['rms']
    joints = _joints(config)
    assert sorted(rms) == sorted(joints)
    assert all(np.isfinite(v) and v < whole_run for v in rms.values()), output
    last = summary['windows'][-1]['rms']
    assert len(last) == len(joints) and max(last) < bound, output
    assert summary['duration'] >= 3.0, output
    # the simulated steps (3000 at 1 kHz); the monitor may miss some
    assert summary['samples'] > 300, output
    assert summary['dynamics_node']['compute_ms']['p50_ms'] > 0.0
    assert 'RMS error' in output and 'compute time per update' in output


@pytest.mark.integration
def test_free_running_demo_runs_and_reports(installed_prefix, cache_home, tmp_path):
    """
    The free-running demo (``--realtime``) runs its loop over ``~/commands`` and reports.

    How well it tracks depends on how many states per second the loaded machine lets four
    Python processes handle: 0.1 to 0.6 mrad at about 1 kHz on an idle machine, 1.5 rad at
    2 updates/s under a load average of 15.  That is a benchmark (``python
    bench/bench_demo.py`` reports the rates and the RMS against the 0.2 rad bound this test
    used to assert); here: the demo ran, tracked states, the dynamics node updated, and the
    summary is complete and finite: exit code 0, 2 if the RMS was over ``--max-rms``, or 3
    if a starved loop diverged and the demo stopped it (then before the simulated time).
    """
    code, output, summary = _run_demo(installed_prefix, cache_home, tmp_path,
                                      'mobile_manipulator', ['--realtime', '--max-rms', '0.2'])
    assert code in (0, 2, 3), output
    joints = _joints('mobile_manipulator')
    assert sorted(summary['rms']) == sorted(joints)
    assert all(np.isfinite(v) for v in summary['rms'].values()), output
    assert summary['samples'] > 0, output
    assert code == 3 or summary['duration'] >= 3.0, output
    assert summary['dynamics_node']['updates'] > 0, output
    assert summary['dynamics_node']['compute_ms']['p50_ms'] > 0.0
    assert 'RMS error' in output and 'compute time per update' in output


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


RECORDED = {'config': 'macro_micro', 'duration': 2.0, 'rate': 1000.0}


@pytest.fixture(scope='module')
def recorded_run(installed_prefix, cache_home, tmp_path_factory):
    """Run the demo once (lockstep) with --json, --record-tracking and --mcap."""
    pytest.importorskip('mcap')
    pytest.importorskip('mcap_ros2')
    folder = tmp_path_factory.mktemp('recorded-run')
    files = {'summary': folder / 'summary.json', 'record': folder / 'tracking.json',
             'mcap': folder / 'run.mcap'}
    demo = ros_helpers.Process(
        ros_helpers.executable(installed_prefix, 'demo'),
        ['--config', RECORDED['config'], '--duration', str(RECORDED['duration']),
         '--wall-limit', str(WALL_LIMIT), '--json', str(files['summary']), '--record-tracking', str(files['record']),
         '--mcap', str(files['mcap'])],
        ros_helpers.node_env(installed_prefix, cache_home), folder / 'logs')
    code = demo.wait(WALL_LIMIT + 300.0)
    output = demo.output()
    assert code == 0, output
    assert 'tracking record of ' in output and f'to {files["mcap"]}' in output, output
    return {**files, 'output': output, 'folder': folder}


@pytest.mark.integration
def test_demo_tracking_record_matches_its_summary_and_plots(recorded_run, capsys):
    """
    The tracking record holds every tracked sample; ``serialdyn plot`` draws it.

    Its RMS per joint, computed here from the record, equals the summary's (accumulated
    sample by sample by the monitor).
    """
    from serialdyn_ros.core.plotting import read_tracking_record
    config, duration, rate = RECORDED['config'], RECORDED['duration'], RECORDED['rate']
    output = recorded_run['output']
    summary = json.loads(recorded_run['summary'].read_text())
    tracked = read_tracking_record(recorded_run['record'])
    system = system_from_document(ros_helpers.document(config))
    joints = [j.name for arm in (system.large_arm, system.small_arm) for j in arm.joints]
    assert list(tracked.joints) == joints and tracked.units == ('rad',) * len(joints)
    # every sample the monitor tracked (it may miss some of its best-effort joint_states)
    assert len(tracked.time) == summary['samples'] > 0.25 * duration * rate, output
    assert tracked.time[0] == 0.0 and tracked.time[-1] >= duration, output
    rms = np.sqrt(np.mean(tracked.error ** 2, axis=0))
    assert_allclose(rms, [summary['rms'][j] for j in joints], rtol=1e-9)

    pytest.importorskip('matplotlib')
    from serialdyn_ros import cli
    png = recorded_run['folder'] / 'tracking.png'
    status = cli.main(['plot', config, '--what', 'tracking', '--input',
                       str(recorded_run['record']), '--output', str(png)])
    assert status == 0, capsys.readouterr()
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.mark.integration
def test_demo_mcap_holds_the_run_for_an_independent_decoder(recorded_run):
    """
    The MCAP file, read with mcap's reader and mcap-ros2-support's decoder (not rclpy's).

    Every recorded channel has its schema; the joint_states stamps lie on the simulator's
    period grid, at most one per period; each tracked sample's measured positions are the
    decoded positions of the joint_states message of the same stamp (for the samples the
    best-effort recorder kept), which rclpy deserializes from the same bytes to the same
    values; the recorded mass matrices are symmetric positive definite.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from serialdyn_ros.core.plotting import read_tracking_record
    from serialdyn_ros.ros.demo import CLOCK_TOPIC, RECORDED_TOPICS

    config, rate = RECORDED['config'], RECORDED['rate']
    tracked = read_tracking_record(recorded_run['record'])
    origin = json.loads(recorded_run['record'].read_text())['stamp_origin']
    system = system_from_document(ros_helpers.document(config))
    joints = list(tracked.joints)

    with open(recorded_run['mcap'], 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        mcap_summary = reader.get_summary()
        channels = {c.topic: c for c in mcap_summary.channels.values()}
        expected = {topic: t for topic, t, _ in RECORDED_TOPICS + (CLOCK_TOPIC,)}
        assert set(channels) == set(expected)
        for topic, channel in channels.items():
            schema = mcap_summary.schemas[channel.schema_id]
            package = expected[topic].__module__.split('.')[0]
            assert schema.name == f'{package}/msg/{expected[topic].__name__}', topic
            assert (schema.encoding, channel.message_encoding) == ('ros2msg', 'cdr'), topic
        counts = {topic: mcap_summary.statistics.channel_message_counts.get(c.id, 0)
                  for topic, c in channels.items()}
        for topic in ('/joint_states', '/dynamics_node/commands',
                      '/dynamics_node/computed_torque', '/dynamics_node/inertia',
                      '/dynamics_node/reference', '/diagnostics', '/clock',
                      '/dynamics_node/coordinates'):
            assert counts[topic] > 0, (topic, counts)
        states, inertia, coordinates = [], [], None
        for _, channel, message, decoded in reader.iter_decoded_messages(
                topics=['/joint_states', '/dynamics_node/inertia',
                        '/dynamics_node/coordinates']):
            if channel.topic == '/joint_states':
                states.append((message.data, decoded))
            elif channel.topic == '/dynamics_node/inertia':
                inertia.append(decoded)
            else:
                coordinates = json.loads(decoded.data)
    assert len(states) == counts['/joint_states']

    # joint_states on the simulator's period grid, at most one per period over the tracked
    # span (lockstep); how many of them the best-effort recorder keeps depends on the
    # machine's load (reported by bench/bench_demo.py), so only some are required
    stamps = np.array([_stamp(d) for _, d in states])
    span = stamps[(stamps >= origin - 1e-6) & (stamps <= origin + tracked.time[-1] + 1e-6)]
    steps = tracked.time[-1] * rate + 1
    periods = (span - origin) * rate          # the origin is a joint_states stamp
    assert_allclose(periods, np.round(periods), rtol=0.0, atol=1e-2)
    unique = len(np.unique(np.round(periods)))
    assert 0 < unique <= steps + 1, (unique, steps, counts)

    # the tracked samples are the recorded messages of the same stamps
    wanted = origin + tracked.time
    order = np.argsort(stamps, kind='stable')
    after = np.clip(np.searchsorted(stamps[order], wanted), 1, len(stamps) - 1)
    nearer = np.where(np.abs(stamps[order][after - 1] - wanted)
                      < np.abs(stamps[order][after] - wanted), after - 1, after)
    found = order[nearer]
    hit = np.abs(stamps[found] - wanted) < 1e-5
    assert hit.any(), (hit.mean(), counts)
    names = list(states[0][1].name)
    index = [names.index(j) for j in joints]
    decoded_q = np.array([np.asarray(states[k][1].position)[index] for k in found[hit]])
    assert np.all(np.isfinite(decoded_q))
    assert_allclose(decoded_q, tracked.measured[hit], rtol=0.0, atol=0.0)
    for data, decoded in states[::50]:
        ours = deserialize_message(data, JointState)
        assert list(ours.name) == list(decoded.name)
        assert_allclose(np.asarray(decoded.position), np.asarray(ours.position), rtol=0,
                        atol=0)
        assert_allclose(np.asarray(decoded.velocity), np.asarray(ours.velocity), rtol=0,
                        atol=0)

    # the recorded mass matrices are symmetric positive definite, N x N as labelled
    assert coordinates['coordinates'] == list(system.coordinate_names)
    size = len(system.coordinate_names)
    for msg in inertia[::100]:
        rows, cols = (d.size for d in msg.layout.dim)
        assert rows == cols == size
        M = np.asarray(msg.data).reshape(rows, cols)
        assert_allclose(M, M.T, rtol=1e-12, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0.0


@pytest.mark.integration
def test_free_running_macro_micro_stays_bounded(installed_prefix, cache_home, tmp_path):
    """
    Free-running on the flexible macro/micro system, the demo picks the collocated law.

    ``--damping`` then turns on the swing damping of the collocated law (not the inertial
    damping, which destabilises a delayed collocated loop: test_collocated.py).

    It used to diverge within seconds (the exact law pumps the modes in proportion to the
    delay; test_collocated.py shows the cause and the fix in the core).  Here: the demo
    says which law it runs, and the run is bounded: exit code 0 with every joint's RMS
    under the divergence bound, unless the machine starved the loop (the dynamics node
    then updated fewer than 100 times per second; no law holds a loop it does not run).
    """
    code, output, summary = _run_demo(installed_prefix, cache_home, tmp_path, 'macro_micro',
                                      ['--realtime', '--rate', '500', '--damping'])
    assert 'collocated law, swing_damping:=2.0' in output, output
    assert code in (0, 1, 3), output
    assert summary is not None, output
    if code != 0:
        assert summary['dynamics_node']['update_rate_hz'] < 100.0, output
        return
    assert summary['duration'] >= 3.0, output
    assert all(0.0 <= v < 0.5 for v in summary['rms'].values()), output
    assert np.isfinite(summary['max_modal']) and summary['max_modal'] < 1.0, output

