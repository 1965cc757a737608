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

import ros_helpers
from ros_helpers import Process, RosClient
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.pipeline import build_model

pytestmark = pytest.mark.integration

NODE = '/dynamics_node'
JOINTS = ('base_x', 'base_y', 'base_yaw', 'shoulder_yaw', 'shoulder_pitch', 'elbow')
TERMS = ('inertia', 'coriolis', 'gravity', 'stiffness_forces', 'coupling/inertia_load',
         'coupling/inertia_coupling')
STOPS = int(os.environ.get('SERIALDYN_LIFECYCLE_STOPS', '6'))
NOISE = re.compile(r'\[(ERROR|FATAL)\]|Traceback')


@pytest.fixture(scope='module')
def work(tmp_path_factory):
    """Return a private directory with a model cache warmed for the mobile manipulator."""
    root = tmp_path_factory.mktemp('lifecycle')
    cache = root / 'cache' / 'serialdyn_ros'
    build_model(system_from_document(ros_helpers.document('mobile_manipulator')),
                cache_dir=str(cache))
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

