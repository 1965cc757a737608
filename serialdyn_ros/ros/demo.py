r"""
Run the closed-loop demo: ``dynamics_node`` + ``sim_node`` + ``reference_node``.

The three installed executables run as separate processes (each has its own interpreter,
so the 1 kHz loop does not share a GIL), connected by remapping:

.. code-block:: text

    reference_node ~/reference --> /dynamics_node/reference
    sim_node joint_states ------> dynamics_node (computed torque) --> /dynamics_node/commands
    /dynamics_node/commands ----> sim_node ~/commands (RK4 plant, free-running)
    /dynamics_node/computed_torque --> sim_node ~/efforts (RK4 plant, lockstep)

By default the simulator runs in lockstep (one period of RK4 per answer, paired with its
state by the stamp of ``~/computed_torque``, so the sampled loop is deterministic even on
a busy machine; its simulated time is published on
``/clock`` and the reference node follows it with ``use_sim_time``) and the dynamics node
evaluates the law half a period ahead (``prediction_time``), which compensates the
zero-order hold: without it the exact inverse dynamics of the undamped flexible arm
slowly destabilises its modes at 1 kHz.  ``--realtime`` runs the simulator on the wall
clock instead (commands act when they arrive).  ``--duration`` is simulated time.

The reference node streams windows of :data:`REFERENCE_HORIZON` seconds at
:data:`REFERENCE_RATE` Hz: a starved reference node (a loaded machine) must not leave the
loop past the end of its last window, where a trajectory holds its last point.  With its
defaults (1 s windows at 20 Hz) that happened in lockstep runs under load: the dynamics node
held while the reference moved, and the error jumped when the next window came (those runs
received 51 windows over the run where good ones got 57-66).

This process monitors the loop: it samples the reference it sees at every ``joint_states``
stamp, prints the tracking error once a second and, at the end, a summary (RMS error per
joint, update rate, compute time p50/p99 from ``/dynamics_node/describe``).  Exit code 0 on
success (also when interrupted: Ctrl-C ends the run early with the summary so far), 1 if a
process failed (also when ``sim_node`` stops because its state left its physical bound),
2 if ``--max-rms`` was exceeded or for bad arguments (one error line), 3 if the tracking
diverged (``--diverged``).  ``--damping``, ``--impulse`` and the divergence check are
described in :mod:`serialdyn_ros.ros.demo_vibration`, ``--payload-error``, ``--estimate`` and
``--noise`` in :mod:`serialdyn_ros.ros.demo_payload`; the tracking record then also holds
the modal coordinates (``modal``: names and positions per sample) and the applied efforts
of the joints (``efforts``, from ``joint_states``).

``--record-tracking FILE.json`` writes every tracked sample as a tracking record
(:mod:`serialdyn_ros.core.plotting`: time since the start of tracking, desired and measured
position of every actuated joint, in rad or m; ``stamp_origin`` is the ``joint_states``
stamp of time 0), which ``serialdyn plot SYSTEM --what tracking --input FILE.json`` draws.
``--mcap FILE.mcap`` records the run's topics (:data:`RECORDED_TOPICS`, and ``/clock`` in
lockstep) with their message definitions to an MCAP file (:mod:`serialdyn_ros.ros.record`,
needs ``pip install 'serialdyn_ros[record]'``) that Foxglove and PlotJuggler open; the log
time of a message is the wall-clock time it was received, its header stamp the simulated
time.  Subscribing to the term topics makes the dynamics node compute and publish them:
the lockstep loop then takes 1.3 to 2 times the wall time in runs here, and with
``--realtime`` the extra load acts on the loop; ``--mcap-no-terms`` leaves them out.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Callable, Dict, List, Optional, Sequence

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rcl_interfaces.msg import Log
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from serialdyn_ros.core.description import DescriptionError
from serialdyn_ros.ros import demo_payload
from serialdyn_ros.ros.common import (
    config_path, CONFIGS, load_description, time_to_seconds)
from serialdyn_ros.ros.demo_arguments import parse_args
from serialdyn_ros.ros.demo_processes import first_failure, start_process, stop_processes
from serialdyn_ros.ros.demo_report import close_recording, summary
from serialdyn_ros.ros.demo_vibration import (
    damping_arguments, diverged, DIVERGED_EXIT, IMPULSE_DURATION, ImpulseSender)
from serialdyn_ros.ros.record import (
    DefinitionError, RecordingUnavailable, require_mcap, TopicRecorder)
from serialdyn_ros.ros.reference import (
    add_trajectory_message, ReferenceTracker, TrajectoryError)

#: Gains and simulation settings per embedded configuration (natural frequency sqrt(kp),
#: critically damped kd = 2 sqrt(kp)).  ``max_step`` is the simulator's RK4 substep in
#: lockstep; free-running (``--realtime``) it is ``realtime_max_step``, so that the Python
#: plant keeps real time on a shared machine: macro_micro's fastest mode (163 rad/s with
#: the joints free) is then at h w = 0.16, and 2 s of free motion differ from a 0.1 ms
#: integration by 5e-4 rad (3.5e-5 at 0.5 ms), at half the CPU.
PRESETS: Dict[str, Dict[str, float]] = {
    'mobile_manipulator': {'kp': 100.0, 'kd': 20.0, 'max_step': 5e-4,
                           'realtime_max_step': 1e-3},
    'macro_micro': {'kp': 400.0, 'kd': 40.0, 'max_step': 5e-4, 'realtime_max_step': 1e-3},
}
DEFAULT_PRESET = {'kp': 100.0, 'kd': 20.0, 'max_step': 5e-4, 'realtime_max_step': 5e-4}
STARTUP_TIMEOUT = 120.0
#: Seconds ahead covered by each reference window, and windows per second (simulated
#: seconds in lockstep): a stall of the reference node up to about 4.8 s stays covered.
REFERENCE_HORIZON = 5.0
REFERENCE_RATE = 5.0
#: Free-running, the monitor samples the newest state at most this often (s): taking every
#: state of a 1 kHz simulator cost it 40 % of a core, which the simulator and the
#: controller it measures need on a 2-core machine.  The statistics are over the samples.
REALTIME_SAMPLE_PERIOD = 0.004
#: QoS of the recorded topics: the 1 kHz streams best effort with a deep queue (no
#: acknowledgements that could slow the loop), the rest reliable, ~/coordinates latched.
_STREAM = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.BEST_EFFORT)
_EVENTS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE)
_LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Topics written by ``--mcap``: (topic, message type, QoS of the recorder).
RECORDED_TOPICS = (
    ('/joint_states', JointState, _STREAM),
    ('/dynamics_node/reference', JointTrajectory, _EVENTS),
    ('/dynamics_node/commands', Float64MultiArray, _STREAM),
    ('/dynamics_node/computed_torque', JointState, _STREAM),
    ('/dynamics_node/inertia', Float64MultiArray, _STREAM),
    ('/dynamics_node/coriolis', Float64MultiArray, _STREAM),
    ('/dynamics_node/gravity', Float64MultiArray, _STREAM),
    ('/dynamics_node/stiffness_forces', Float64MultiArray, _STREAM),
    ('/dynamics_node/damping_forces', Float64MultiArray, _STREAM),
    ('/dynamics_node/coupling/inertia_load', Float64MultiArray, _STREAM),
    ('/dynamics_node/coupling/inertia_coupling', Float64MultiArray, _STREAM),
    ('/dynamics_node/coordinates', String, _LATCHED),
    ('/diagnostics', DiagnosticArray, _EVENTS),
    ('/rosout', Log, _EVENTS),
)
CLOCK_TOPIC = ('/clock', Clock, _STREAM)
#: The dynamics node's term topics, left out by ``--mcap-no-terms``.
TERM_TOPICS = frozenset(
    f'/dynamics_node/{name}' for name in (
        'inertia', 'coriolis', 'gravity', 'stiffness_forces', 'damping_forces',
        'coupling/inertia_load',
        'coupling/inertia_coupling'))


def executable_dir() -> Path:
    """Return the directory of the installed executables (lib/serialdyn_ros)."""
    here = Path(sys.argv[0]).resolve().parent
    if (here / 'dynamics_node').exists():
        return here
    from ament_index_python.packages import get_package_prefix
    return Path(get_package_prefix('serialdyn_ros')) / 'lib' / 'serialdyn_ros'


class Monitor(Node):
    """Measure the tracking error of the actuated joints against the streamed reference."""

    def __init__(self, joints: Sequence[str], sample_period: float = 0.0) -> None:
        """
        Subscribe to joint_states, the reference and /diagnostics.

        ``sample_period`` > 0 (free-running): keep only the newest state (best effort,
        depth 1) and take one at most every ``sample_period`` seconds (see
        :data:`REALTIME_SAMPLE_PERIOD`); 0: every state.
        """
        super().__init__('demo_monitor')
        self.sample_period = float(sample_period)
        self.joints = tuple(joints)
        #: (stamp, desired, measured) of every tracked sample, after :meth:`keep_samples`
        self.samples: Optional[List[tuple]] = None
        self.record_title: Optional[str] = None
        self.record_units: Optional[List[str]] = None
        self.tracker = ReferenceTracker(self.joints)
        self.reference_seen = False
        self.frozen = False
        self.states = 0
        self.sum_sq = np.zeros(len(self.joints))
        self.count = 0
        self.window_sq = np.zeros(len(self.joints))
        self.window_max = np.zeros(len(self.joints))
        self.window_count = 0
        self.max_modal = 0.0
        self.first_stamp: Optional[float] = None
        self.updates_at_start = 0
        self.windows: List[Dict[str, object]] = []
        self.started: Optional[float] = None
        self.units: List[tuple] = []
        self.last_stamp = 0.0
        self.diagnostics: Dict[str, Dict[str, str]] = {}
        self._index: Optional[np.ndarray] = None
        self._modal: Optional[np.ndarray] = None
        self.modal_names: List[str] = []
        self.impulse: Optional[ImpulseSender] = None
        self.payload = self.payload_watch = None    # demo_payload.attach
        states_qos = qos_profile_sensor_data if not self.sample_period else QoSProfile(
            depth=1, history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.BEST_EFFORT)
        self.create_subscription(JointState, 'joint_states', self.joint_states_callback,
                                 states_qos)
        self.create_subscription(JointTrajectory, '/dynamics_node/reference',
                                 self.reference_callback, 10)
        self.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics_callback,
                                 10)
        self.describe_client = self.create_client(Trigger, '/dynamics_node/describe')

    def keep_samples(self, title: str, units: Sequence[str]) -> None:
        """Keep every tracked sample for a tracking record with this title and units."""
        self.samples = []
        self.record_title = title
        self.record_units = list(units)

    def reference_callback(self, msg: JointTrajectory) -> None:
        """Keep the reference exactly as the dynamics node receives it."""
        try:
            add_trajectory_message(self.tracker, msg,
                                   lambda: self.get_clock().now().nanoseconds * 1e-9)
            self.reference_seen = True
        except TrajectoryError as error:
            self.get_logger().warning(f'unusable reference: {error}')

    def joint_states_callback(self, msg: JointState) -> None:
        """Accumulate the squared error at the state's stamp."""
        self.states += 1
        if self._index is None:
            names = list(msg.name)
            if not all(j in names for j in self.joints):
                return
            self._index = np.array([names.index(j) for j in self.joints])
            self._modal = np.array([i for i, n in enumerate(names) if n not in self.joints],
                                   dtype=int)
            self.modal_names = [names[i] for i in self._modal]
        if not self.reference_seen or self.frozen:
            return
        q = np.asarray(msg.position, dtype=float)
        stamp = time_to_seconds(msg.header.stamp)
        if self.first_stamp is None:
            self.first_stamp = stamp
        elif stamp <= self.last_stamp:
            return
        self.last_stamp = stamp
        desired = self.tracker.sample(stamp)[0]
        measured = q[self._index]
        error = measured - desired
        if self.samples is not None:
            effort = np.asarray(msg.effort, dtype=float)
            applied = effort[self._index] if effort.size == q.size else np.zeros(measured.size)
            self.samples.append((stamp, desired, measured, q[self._modal], applied))
        self.sum_sq += error * error
        self.window_sq += error * error
        self.window_max = np.maximum(self.window_max, np.abs(error))
        self.count += 1
        self.window_count += 1
        if self._modal.size:
            self.max_modal = max(self.max_modal, float(np.max(np.abs(q[self._modal]))))

    def diagnostics_callback(self, msg: DiagnosticArray) -> None:
        """Keep the latest key/values of the dynamics node's statuses."""
        for status in msg.status:
            if status.name.startswith('dynamics_node'):
                key = status.name.split(': ', 1)[-1]
                self.diagnostics[key] = {kv.key: kv.value for kv in status.values}
                self.diagnostics[key]['_message'] = status.message

    def take_window(self) -> tuple:
        """Return (RMS, max) per joint since the last call and reset the window."""
        count = max(self.window_count, 1)
        rms = np.sqrt(self.window_sq / count)
        peak = self.window_max.copy()
        self.window_sq[:] = 0.0
        self.window_max[:] = 0.0
        self.window_count = 0
        return rms, peak

    def rms(self) -> np.ndarray:
        """Return the RMS error per joint over the whole run."""
        return np.sqrt(self.sum_sq / max(self.count, 1))


def _unit(joint_type: str) -> tuple:
    return ('mm', 1e3) if joint_type == 'prismatic' else ('mrad', 1e3)


def _check_outputs(args: argparse.Namespace) -> Optional[str]:
    """Return why an output option cannot be honoured, before anything starts, or None."""
    if args.mcap is not None:
        try:
            require_mcap()
        except RecordingUnavailable as error:
            return f'--mcap: {error}'
    for option, value in (('--record-tracking', args.record_tracking), ('--mcap', args.mcap)):
        if value is None:
            continue
        folder = Path(value).resolve().parent
        if Path(value).is_dir():
            return f'{option}: {value!r} is a directory'
        if not folder.is_dir():
            return f'{option}: the folder of {value!r} does not exist'
    return None


def run(args: argparse.Namespace) -> int:
    """Start the three nodes, monitor the loop for ``args.duration`` s, print a summary."""
    problem = _check_outputs(args)
    if problem:
        print(f'[demo] error: {problem}', file=sys.stderr)
        return 1
    config = args.config
    preset = PRESETS.get(config, DEFAULT_PRESET)
    system_file = config_path(config) if config in CONFIGS else os.path.abspath(config)
    try:
        _, system = load_description(system_file)
    except DescriptionError as error:
        print(f'demo: error: --config {config}: {error} (see demo --help)', file=sys.stderr)
        return 2
    moving = system.large_arm.moving_joints + system.small_arm.moving_joints
    joints = [j.name for j in moving]
    types = {j.name: j.type for j in moving}
    kp = args.kp if args.kp is not None else preset['kp']
    kd = args.kd if args.kd is not None else preset['kd']
    bindir = executable_dir()
    for name in ('dynamics_node', 'sim_node', 'reference_node', 'payload_estimator'):
        if not (bindir / name).exists():
            print(f'[demo] error: {bindir / name} is missing; build with colcon first',
                  file=sys.stderr)
            return 1
    log_dir = Path(tempfile.mkdtemp(prefix='serialdyn-demo-'))
    common = ['-p', f'system_file:={system_file}']
    reference_args = ['--ros-args', *common, '-r', '~/reference:=/dynamics_node/reference',
                      '-p', f'use_sim_time:={"false" if args.realtime else "true"}',
                      '-p', f'horizon:={REFERENCE_HORIZON}', '-p', f'rate:={REFERENCE_RATE}']
    if args.amplitude is not None:
        reference_args += ['-p', f'amplitude:=[{float(args.amplitude)}]']
    elif args.impulse is not None:
        reference_args += ['-p', 'amplitude:=[0.0]']     # hold the initial pose
    prediction = args.prediction
    if prediction is None:
        # the zero-order hold acts on average half a period after the state; free-running,
        # the node also predicts over the state's age (latency_compensation)
        prediction = 0.5 / args.rate
    flexible = bool(system.large_arm.modal_names + system.small_arm.modal_names)
    law = args.law
    if law == 'auto':
        law = 'collocated' if args.realtime and flexible else 'exact'
    commands = {
        'dynamics_node': ['--ros-args', *common, '-p', f'kp:=[{float(kp)}]',
                          '-p', f'control_law:={law}',
                          '-p', f'kd:=[{float(kd)}]',
                          '-p', f'prediction_time:={float(prediction)}',
                          # free-running: predict over each state's age, and a state that
                          # waited behind a newer one is useless
                          *(['-p', 'latency_compensation:=true', '-p', 'qos_depth:=1']
                            if args.realtime else []),
                          *(damping_arguments(law=law) if args.damping else [])],
        'sim_node': ['--ros-args', *common, '-p', f'rate:={float(args.rate)}',
                     '-p', 'max_step:='
                     f'{preset["realtime_max_step" if args.realtime else "max_step"]}',
                     '-p', f'disturbance_duration:={IMPULSE_DURATION}',
                     '-p', f'lockstep:={"false" if args.realtime else "true"}',
                     '-p', f'publish_clock:={"false" if args.realtime else "true"}',
                     '-r', '~/commands:=/dynamics_node/commands',
                     '-r', '~/efforts:=/dynamics_node/computed_torque'],
        'reference_node': reference_args,
    }
    try:
        payload = demo_payload.configure(args, system, system_file, commands, not args.realtime)
    except ValueError as error:
        print(f'demo: error: --config {config}: {error}', file=sys.stderr)
        return 2
    mode = 'free-running' if args.realtime else 'lockstep'
    if args.realtime and law == 'exact' and flexible:
        print('[demo] warning: free-running with flexible links and control_law exact: the '
              'cancellation of the measured modal forces pumps energy into the modes in '
              'proportion to the transport delay (see serialdyn_ros.core.collocated); use '
              '--law collocated', file=sys.stderr)
    damping = ''
    if args.damping:
        damping = ', ' + ' '.join(damping_arguments(law=law)[1::2])
    print(f'[demo] {system.name}: joints {", ".join(joints)}; kp={kp:g} kd={kd:g}, '
          f'{law} law{damping}, prediction {prediction * 1e3:g} ms; sim {args.rate:g} Hz '
          f'{mode}; logs in {log_dir}', flush=True)
    processes: Dict[str, subprocess.Popen] = {}
    if args.domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    rclpy.init()
    monitor = Monitor(joints, REALTIME_SAMPLE_PERIOD if args.realtime else 0.0)
    if args.record_tracking is not None:
        monitor.keep_samples(
            f'{system.name}: demo tracking, {mode}, kp={kp:g} kd={kd:g}, sim {args.rate:g} Hz',
            ['m' if types[j] == 'prismatic' else 'rad' for j in joints])
    if args.impulse is not None:
        monitor.impulse = ImpulseSender(monitor, args.impulse)
    demo_payload.attach(monitor, payload, args)
    executor = SingleThreadedExecutor()
    executor.add_node(monitor)
    recorder: Optional[TopicRecorder] = None
    code = 0
    try:
        if args.mcap is not None:
            topics = [t for t in RECORDED_TOPICS
                      if not (args.mcap_no_terms and t[0] in TERM_TOPICS)]
            topics += [] if args.realtime else [CLOCK_TOPIC]
            try:
                recorder = TopicRecorder(args.mcap, topics, node_name='demo_recorder',
                                         library='serialdyn_ros demo')
            except (OSError, DefinitionError) as error:
                print(f'[demo] error: --mcap: cannot record to {args.mcap!r}: '
                      f'{getattr(error, "strerror", None) or error}', file=sys.stderr)
                return 1
            print(f'[demo] recording {len(recorder.topics)} topics to {args.mcap}',
                  flush=True)
        for name in [n for n in commands if n != 'reference_node']:
            processes[name] = start_process(bindir / name, commands[name], log_dir, args.verbose)
        code = _wait_commanding(monitor, executor, processes, log_dir)
        if code == 0:
            processes['reference_node'] = start_process(
                bindir / 'reference_node', commands['reference_node'], log_dir, args.verbose)
            code = _monitor(args, monitor, executor, processes, joints, types, log_dir)
    except (KeyboardInterrupt, ExternalShutdownException):
        print('[demo] interrupted', flush=True)
        code = 0
        if monitor.started is not None and monitor.count:
            summary(args, monitor, None, joints, monitor.units,
                    time.monotonic() - monitor.started, _describe)
    finally:
        if recorder is not None:
            code = close_recording(recorder, args.mcap) or code
        codes = stop_processes(processes)
        bad = {n: c for n, c in codes.items() if c not in (0, None)}
        if bad and code == 0:
            print(f'[demo] error: processes exited with {bad}; logs in {log_dir}',
                  file=sys.stderr)
            code = 1
        executor.shutdown()
        monitor.destroy_node()
        rclpy.try_shutdown()
    return code


def _describe(monitor: Monitor, executor, timeout: float = 5.0) -> Optional[dict]:
    """Return the ``/dynamics_node/describe`` document, or None."""
    if not monitor.describe_client.service_is_ready():
        return None
    future = monitor.describe_client.call_async(Trigger.Request())
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    result = future.result() if future.done() else None
    if result is None or not result.success:
        return None
    return json.loads(result.message)


def _wait_for(condition: Callable[[], bool], what: str, executor, processes, log_dir,
              period: float) -> int:
    """Spin until ``condition()`` holds (0), a process fails or ``what`` times out (1)."""
    deadline = time.monotonic() + STARTUP_TIMEOUT
    while True:
        executor.spin_once(timeout_sec=period)
        failure = first_failure(processes, log_dir)
        if failure:
            print(f'[demo] error: {failure}', file=sys.stderr)
            return 1
        if condition():
            return 0
        if time.monotonic() > deadline:
            print(f'[demo] error: {what} within {STARTUP_TIMEOUT:.0f} s; logs in {log_dir}',
                  file=sys.stderr)
            return 1


def _wait_commanding(monitor: Monitor, executor, processes, log_dir) -> int:
    """Wait until the simulator publishes and the dynamics node commands it."""
    def commanding() -> bool:
        if not monitor.states:
            return False
        described = _describe(monitor, executor)
        return bool(described and described['statistics'].get('commanding')) and \
            demo_payload.ready(monitor)

    return _wait_for(commanding, 'the dynamics node did not start commanding', executor,
                     processes, log_dir, 0.2)


def _monitor(args, monitor: Monitor, executor, processes, joints, types, log_dir) -> int:
    if _wait_for(lambda: monitor.reference_seen and monitor.count > 0,
                 'the loop did not start', executor, processes, log_dir, 0.1):
        return 1
    monitor.sum_sq[:] = 0.0
    monitor.count = 0
    monitor.first_stamp = None
    if monitor.samples is not None:
        monitor.samples.clear()
    monitor.take_window()
    described = _describe(monitor, executor) or {}
    monitor.updates_at_start = described.get('statistics', {}).get('updates', 0)
    start = time.monotonic()
    wall_limit = start + (args.wall_limit if args.wall_limit is not None
                          else 3.0 * args.duration + 60.0)
    next_print = start + 1.0
    units = [_unit(types[j]) for j in joints]
    monitor.started, monitor.units = start, units
    print('[demo] tracking; error per second (RMS / max):', flush=True)
    while True:
        now = time.monotonic()
        simulated = monitor.last_stamp - (monitor.first_stamp or monitor.last_stamp)
        if simulated >= args.duration:
            break
        if now > wall_limit:
            print(f'[demo] warning: stopped after {now - start:.0f} s of wall time '
                  f'({simulated:.1f} s simulated)', file=sys.stderr)
            break
        executor.spin_once(timeout_sec=max(0.0, min(next_print - now, 0.1)))
        if monitor.sample_period:
            time.sleep(monitor.sample_period)
        failure = first_failure(processes, log_dir)
        if failure:
            print(f'[demo] error: {failure}', file=sys.stderr)
            summary(args, monitor, executor, joints, units, time.monotonic() - start,
                    _describe)
            return 1
        demo_payload.step(monitor, simulated)
        sender = monitor.impulse
        if sender is not None and sender.sent_at is None and monitor.first_stamp is not None \
                and sender.ready():
            at = sender.send(monitor.first_stamp)
            print(f'[demo] impulse {sender.impulse[1:]} N (tip frame) for '
                  f'{IMPULSE_DURATION * 1e3:g} ms at stamp {at:.3f} s', flush=True)
        if time.monotonic() >= next_print:
            next_print += 1.0
            rms, peak = monitor.take_window()
            controller = monitor.diagnostics.get('controller', {})
            parts = [f'{j} {r * s:.3g}/{p * s:.3g} {u}'
                     for j, r, p, (u, s) in zip(joints, rms, peak, units)]
            simulated = monitor.last_stamp - (monitor.first_stamp or monitor.last_stamp)
            monitor.windows.append({'t': simulated, 'rms': [float(v) for v in rms],
                                    'max': [float(v) for v in peak]})
            print(f'[demo] t={simulated:5.1f} s  ' + '  '.join(parts)
                  + f'  | {controller.get("update_rate_hz", "?")} Hz, compute p50 '
                  f'{controller.get("compute_ms_p50", "?")} ms', flush=True)
            problem = diverged(rms, args.diverged, joints)
            if problem:
                print(f'[demo] error: {problem}', file=sys.stderr)
                summary(args, monitor, executor, joints, units, time.monotonic() - start,
                        _describe)
                return DIVERGED_EXIT
    return summary(args, monitor, executor, joints, units, time.monotonic() - start,
                   _describe)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the demo (see ``demo --help``)."""
    args = parse_args(argv if argv is not None else sys.argv[1:])
    return run(args)


if __name__ == '__main__':
    raise SystemExit(main())
