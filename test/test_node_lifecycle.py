"""
Process lifecycle of the installed ``dynamics_node``: start-up, reloads, services, stops.

* Stops under traffic are quiet: SIGINT while ``joint_states`` stream and every output has
  a subscriber gives exit code 0 and no ``[ERROR]``/``[FATAL]`` line (callbacks and timers
  stop before the context goes).
* Start-up of a system that takes minutes to build logs its progress and stops at once on
  SIGINT/SIGTERM with exit code 0, the build process killed; a system beyond
  ``max_coordinates`` is refused before deriving, naming the limit.
* A slow ``~/reload`` (built in a child process) leaves the state path running: efforts
  keep coming, ``~/describe`` answers; ``reload_timeout`` stops it and keeps the old model;
  SIGINT during a reload stops the node at once.
* ``~/describe``, ``~/export`` and ``~/reload`` are services of the node itself (no helper
  node).
"""

import json
import os
import re
import shutil
import signal
import threading
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
import yaml

import ros_helpers
from ros_helpers import Process, RosClient, wait_until
from systems import random_rigid_text

pytestmark = pytest.mark.integration

NODE = '/dynamics_node'
JOINTS = ('base_x', 'base_y', 'base_yaw', 'shoulder_yaw', 'shoulder_pitch', 'elbow')
TERMS = ('inertia', 'coriolis', 'gravity', 'stiffness_forces', 'coupling/inertia_load',
         'coupling/inertia_coupling')
STOPS = int(os.environ.get('SERIALDYN_LIFECYCLE_STOPS', '6'))
#: Minutes of deriving and compiling (9 joints, random full inertias and axes).
SLOW = yaml.safe_load(random_rigid_text(7, large_joints=4, small_joints=5))
NOISE = re.compile(r'\[(ERROR|FATAL)\]|Traceback')


@pytest.fixture(scope='module')
def work(tmp_path_factory, model_cache):
    """Return a private directory with a model cache warmed for the mobile manipulator."""
    root = tmp_path_factory.mktemp('lifecycle')
    model_cache(root / 'cache' / 'serialdyn_ros', 'mobile_manipulator')
    return root


@pytest.fixture(scope='module')
def ros():
    """Return an rclpy client (own context, executor thread) for the module."""
    client = RosClient('lifecycle_test_client')
    yield client
    client.close()


def _start(prefix, work, system_file, *params):
    env = ros_helpers.node_env(prefix, work / 'cache')
    args = ['--ros-args', '-p', f'system_file:={system_file}', '-p', 'state_timeout:=0.5']
    for param in params:
        args += ['-p', param]
    return Process(ros_helpers.executable(prefix, 'dynamics_node'), args, env,
                   work / 'logs')


class Stream:
    """Publish joint_states of the mobile manipulator at ``rate`` Hz from a thread."""

    def __init__(self, ros, rate=500.0):
        self.publisher = ros.publisher(JointState, 'joint_states')
        self.period = 1.0 / rate
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        rng = np.random.default_rng(1)
        msg = JointState()
        msg.name = list(JOINTS)
        next_time = time.monotonic()
        while not self._stop.is_set():
            msg.position = [float(v) for v in 0.1 * rng.normal(size=6)]
            msg.velocity = [float(v) for v in 0.1 * rng.normal(size=6)]
            self.publisher.publish(msg)
            self.sent += 1
            next_time += self.period
            delay = next_time - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_time = time.monotonic()

    def stop(self):
        self._stop.set()
        self._thread.join(5.0)


def _assert_quiet(process, code):
    output = process.output()
    assert code == 0, output[-3000:]
    noisy = [line for line in output.splitlines() if NOISE.search(line)]
    assert not noisy, '\n'.join(noisy)


def test_stops_under_traffic_are_quiet(installed_prefix, work, ros):
    system_file = work / 'system.yaml'
    shutil.copy(ros_helpers.CONFIG / 'mobile_manipulator.yaml', system_file)
    commands = ros.subscribe(Float64MultiArray, f'{NODE}/commands')
    for topic in TERMS:
        ros.subscribe(Float64MultiArray, f'{NODE}/{topic}')
    stream = Stream(ros, rate=1000.0)
    try:
        for number in range(STOPS):
            process = _start(installed_prefix, work, system_file)
            ros_helpers.wait_for_service(ros, process, f'{NODE}/describe')
            mark = commands.mark()
            assert commands.wait_for(lambda msg: True, timeout=30.0, since=mark), \
                process.output()[-3000:]
            time.sleep(0.05 * number)          # stop at different points of the loop
            _assert_quiet(process, process.stop(signal.SIGINT))
    finally:
        stream.stop()


def _write_slow(path):
    path.write_text(yaml.safe_dump(SLOW, sort_keys=False))
    return path


def _child_pid(process, after=0):
    """Return the pid of the build process the node logged (the last one after ``after``)."""
    found = re.findall(r'child process \(pid (\d+)', process.output()[after:])
    assert found, process.output()[-3000:]
    return int(found[-1])


def _gone(pid, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f'/proc/{pid}/stat') as handle:
                if handle.read().split()[2] == 'Z':
                    return True
        except OSError:
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_long_startup_logs_progress_and_stops_at_once(installed_prefix, work, sig):
    # route expanded: the default (auto) builds a rigid 7+ coordinate system on the
    # recursive route, which derives nothing, so 'deriving the equations' would never come
    process = _start(installed_prefix, work, _write_slow(work / 'slow.yaml'), 'route:=expanded')
    wait_until(lambda: 'deriving the equations' in process.output() or not process.alive(),
               120.0, 'the start-up progress in the log')
    output = process.output()
    assert process.alive(), output
    assert re.search(r"building 'random_rigid_7' \(9 coordinates\) in a child process",
                     output), output
    pid = _child_pid(process)
    _assert_quiet(process, process.stop(sig, timeout=10.0))
    assert _gone(pid), f'build process {pid} outlived the node'


def test_a_system_beyond_max_coordinates_is_refused(installed_prefix, work):
    process = _start(installed_prefix, work, _write_slow(work / 'too_big.yaml'),
                     'max_coordinates:=8')
    assert process.wait(60.0) == 1, process.output()
    output = process.output()
    assert '9 coordinates' in output and 'max_coordinates = 8' in output, output
    assert 'child process' not in output and 'Traceback' not in output, output


def _describe(ros):
    response = ros.call(Trigger, f'{NODE}/describe', timeout=30.0)
    assert response.success, response.message
    return json.loads(response.message)


def test_a_slow_reload_keeps_the_loop_and_stops_at_its_time_limit(installed_prefix, work,
                                                                   ros):
    system_file = work / 'reload.yaml'
    shutil.copy(ros_helpers.CONFIG / 'mobile_manipulator.yaml', system_file)
    process = _start(installed_prefix, work, system_file, 'reload_timeout:=6.0',
                     'route:=expanded')      # the slow derivation (see above)
    ros_helpers.wait_for_service(ros, process, f'{NODE}/describe')
    commands = ros.subscribe(Float64MultiArray, f'{NODE}/commands')
    stream = Stream(ros, rate=200.0)
    try:
        assert commands.wait_for(lambda msg: True, timeout=30.0), process.output()[-3000:]
        _write_slow(system_file)
        result = {}
        mark, sent = commands.mark(), stream.sent
        caller = threading.Thread(target=lambda: result.setdefault(
            'reload', ros.call(Trigger, f'{NODE}/reload', timeout=120.0)))
        caller.start()
        wait_until(lambda: 'deriving the equations' in process.output(), 60.0,
                   'the reload to start building')
        during = _describe(ros)             # answered while the reload builds
        assert during['system'] == 'mobile_manipulator'
        caller.join(120.0)
        received, sent = commands.mark() - mark, stream.sent - sent
        response = result['reload']
        assert not response.success and 'reload_timeout' in response.message, response
        assert received >= 0.5 * sent, (received, sent)
        after = _describe(ros)
        assert after['system'] == 'mobile_manipulator'
        assert after['model']['reload_failures'] == 1
        assert commands.wait_for(lambda msg: True, timeout=10.0, since=commands.mark())
        # a SIGINT during a reload stops the node at once, the build process too
        length = len(process.output())
        caller = threading.Thread(target=lambda: result.setdefault(
            'second', ros.call(Trigger, f'{NODE}/reload', timeout=60.0)), daemon=True)
        caller.start()
        wait_until(lambda: 'child process' in process.output()[length:], 60.0,
                   'the second reload to start')
        pid = _child_pid(process, length)
        _assert_quiet_except_reload(process, process.stop(signal.SIGINT, timeout=10.0))
        assert _gone(pid), f'build process {pid} outlived the node'
    finally:
        stream.stop()
        if process.alive():
            process.stop(signal.SIGKILL)


def _assert_quiet_except_reload(process, code):
    """Exit 0; the only ERROR lines are the reload failures the test provoked."""
    output = process.output()
    assert code == 0, output[-3000:]
    noisy = [line for line in output.splitlines()
             if NOISE.search(line) and 'reload failed' not in line]
    assert not noisy, '\n'.join(noisy)


def test_the_services_are_the_nodes_own(installed_prefix, work, ros):
    system_file = work / 'services.yaml'
    shutil.copy(ros_helpers.CONFIG / 'mobile_manipulator.yaml', system_file)
    process = _start(installed_prefix, work, system_file)
    try:
        ros_helpers.wait_for_service(ros, process, f'{NODE}/describe')
        wanted = {f'{NODE}/{name}' for name in ('describe', 'export', 'reload')}

        def services():
            try:
                return set(dict(ros.node.get_service_names_and_types_by_node(
                    'dynamics_node', '/')))
            except Exception:  # noqa: B902 - rclpy's NodeNameNonExistentError: not seen yet
                return set()

        wait_until(lambda: wanted <= services(), 30.0, f'{wanted} on the node')
        assert not [n for n in ros.node.get_node_names() if n.endswith('_worker')]
        response = ros.call(Trigger, f'{NODE}/export', timeout=120.0)
        assert response.success and '"M"' in response.message, response.message[:300]
    finally:
        _assert_quiet(process, process.stop(signal.SIGINT))
