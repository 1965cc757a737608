"""
Measure the process-lifecycle figures of docs/RELIABILITY.md on the installed dynamics_node.

With the test suite's isolated ROS environment (test/conftest.py) and a private model
cache, on a 9-joint random rigid system whose build takes minutes:

* SIGINT and SIGTERM during the start-up build: seconds from the signal to the exit code;
* ``max_coordinates:=8``: the refusal line and exit code;
* a ``~/reload`` into that system with ``reload_timeout:=20`` while ``joint_states`` stream
  at 500 Hz: the commands received against the states sent during the reload, the
  ``~/describe`` calls answered meanwhile (slowest), the reload's answer, then a SIGINT.

    python bench/lifecycle_figures.py          # after scripts/setup; about 2 minutes

Figures, not assertions: test/test_node_lifecycle.py asserts the behaviour.
"""

import os
from pathlib import Path
import shutil
import signal
import sys
import tempfile
import threading
import time

TEST = Path(__file__).resolve().parent.parent / 'test'
sys.path.insert(0, str(TEST))

import conftest  # noqa: E402,F401 - the isolated ROS environment, before rclpy
import ros_helpers  # noqa: E402
from ros_helpers import RosClient, wait_until  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
import test_node_lifecycle as lifecycle  # noqa: E402

from serialdyn_ros.core.description import system_from_document  # noqa: E402
from serialdyn_ros.core.pipeline import build_model  # noqa: E402


def main() -> int:
    """Print the figures; return 0."""
    prefix = conftest.find_installed_prefix()
    if prefix is None:
        print('serialdyn_ros is not built: run scripts/setup', file=sys.stderr)
        return 1
    work = Path(tempfile.mkdtemp(prefix='serialdyn-lifecycle-'))
    build_model(system_from_document(ros_helpers.document('mobile_manipulator')),
                cache_dir=str(work / 'cache' / 'serialdyn_ros'))
    ros = RosClient('lifecycle_figures')
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            process = lifecycle._start(prefix, work, lifecycle._write_slow(work / 'slow.yaml'))
            wait_until(lambda: 'deriving the equations' in process.output(), 120.0,
                       'the start-up progress')
            start = time.monotonic()
            code = process.stop(sig, timeout=30.0)
            print(f'start-up, {sig.name}: exit {code} {time.monotonic() - start:.2f} s '
                  'after the signal')
        process = lifecycle._start(prefix, work, lifecycle._write_slow(work / 'big.yaml'),
                                   'max_coordinates:=8')
        code = process.wait(60.0)
        line = next(line for line in process.output().splitlines()
                    if 'max_coordinates' in line)
        print(f'max_coordinates:=8: exit {code}: {line}')
        system_file = work / 'reload.yaml'
        shutil.copy(ros_helpers.CONFIG / 'mobile_manipulator.yaml', system_file)
        process = lifecycle._start(prefix, work, system_file, 'reload_timeout:=20.0')
        ros_helpers.wait_for_service(ros, process, f'{lifecycle.NODE}/describe')
        commands = ros.subscribe(Float64MultiArray, f'{lifecycle.NODE}/commands')
        stream = lifecycle.Stream(ros, rate=500.0)
        commands.wait_for(lambda msg: True, timeout=30.0)
        lifecycle._write_slow(system_file)
        result = {}
        mark, sent, start = commands.mark(), stream.sent, time.monotonic()
        caller = threading.Thread(target=lambda: result.setdefault('reload', ros.call(
            Trigger, f'{lifecycle.NODE}/reload', timeout=120.0)))
        caller.start()
        answers = []
        while caller.is_alive():
            began = time.monotonic()
            ros.call(Trigger, f'{lifecycle.NODE}/describe', timeout=30.0)
            answers.append(time.monotonic() - began)
            time.sleep(0.5)
        elapsed = time.monotonic() - start
        received, sent = commands.mark() - mark, stream.sent - sent
        stream.stop()
        print(f'reload: {elapsed:.1f} s; {received} commands for {sent} states sent '
              f'({100.0 * received / max(sent, 1):.1f} %); {len(answers)} ~/describe '
              f'answered, slowest {max(answers):.2f} s')
        print(f'reload answer: {result["reload"].message}')
        start = time.monotonic()
        code = process.stop(signal.SIGINT)
        print(f'SIGINT after the reload: exit {code} in {time.monotonic() - start:.2f} s')
    finally:
        ros.close()
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == '__main__':
    os.environ.setdefault('PYTHONUNBUFFERED', '1')
    raise SystemExit(main())
