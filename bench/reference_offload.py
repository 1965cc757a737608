"""
Measure what long ``~/reference`` messages cost the state path of the installed node.

The node (mobile manipulator, private cache) receives ``joint_states`` at ``--rate`` Hz
(stamped with a counter, as in bench/soak_node.py) for a baseline window with no reference,
then ``--references`` trajectories of ``--points`` points each (pre-serialized here, one a
second, zero stamp).  The answers on ``~/computed_torque`` are matched by stamp.  Per window
(the baseline is the reference of the same run): states sent, answered, lost, and the
longest run of consecutive unanswered states.  At the end, the node's own figures from
``~/describe`` (``statistics.reference``: conversion time, receipt to install, states
answered between the last reference's receipt and its install).

    python bench/reference_offload.py                    # 3 x 10,000 points at 1 kHz
    python bench/reference_offload.py --prefix OTHER/install/serialdyn_ros   # another build

``ROS_DOMAIN_ID`` is taken from the environment when set (hand runs), else a private one.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Dict, List, Optional

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

COMMAND = 'python bench/reference_offload.py'
NODE = 'offload_dynamics_node'


def _environment(prefix: Path, log_dir: str) -> Dict[str, str]:
    from bench.bench_node_latency import isolated_env
    domain = os.environ.get('ROS_DOMAIN_ID')
    env = isolated_env(log_dir)
    if domain:
        env['ROS_DOMAIN_ID'] = domain
    sites = sorted(str(p) for p in prefix.glob('lib/python*/site-packages'))
    env['PYTHONPATH'] = os.pathsep.join(sites + [env.get('PYTHONPATH', '')])
    return env


def _trajectory(names: List[str], points: int, offset: float) -> bytes:
    from builtin_interfaces.msg import Duration
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    msg = JointTrajectory(joint_names=list(names))
    zeros = [0.0] * len(names)
    msg.points = [JointTrajectoryPoint(
        positions=[offset + 0.1 * j for j in range(len(names))], velocities=zeros,
        accelerations=zeros,
        time_from_start=Duration(sec=k // 1000, nanosec=(k % 1000) * 1_000_000))
        for k in range(points)]
    return serialize_message(msg)


def _gaps(answered: set, first: int, last: int) -> int:
    longest = run = 0
    for k in range(first, last):
        run = 0 if k in answered else run + 1
        longest = max(longest, run)
    return longest


def measure(prefix: Path, work: Path, rate: float, points: int, references: int,
            baseline: float) -> Dict[str, Any]:
    """Run the node of ``prefix`` and return the figures (see the module docstring)."""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory
    import yaml

    from bench.soak_node import _Publisher
    from serialdyn_ros.core.description import load_system
    from serialdyn_ros.core.pipeline import build_model
    from serialdyn_ros.ros.common import make_executor

    system_file = str(common.CONFIG / 'mobile_manipulator.yaml')
    cache_dir = work / 'cache'
    model = build_model(load_system(system_file), cache_dir=str(cache_dir)).model
    params = {'system_file': system_file, 'cache_dir': str(cache_dir), 'qos_depth': 100,
              'state_timeout': 5.0}
    params_file = work / 'offload.params.yaml'
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    env = _environment(prefix, str(work / 'ros_log'))
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID',
                                           'ROS_LOG_DIR')})
    log = open(work / 'node.log', 'w')
    process = subprocess.Popen(
        [str(prefix / 'lib' / 'serialdyn_ros' / 'dynamics_node'), '--ros-args',
         '--params-file', str(params_file), '-r', f'__node:={NODE}'],
        stdout=log, stderr=subprocess.STDOUT, env=env)
    context = rclpy.Context()
    rclpy.init(context=context)
    client = rclpy.create_node('offload_client', context=context)
    executor = make_executor('events', context)
    executor.add_node(client)
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.05)

    threading.Thread(target=spin, daemon=True).start()
    answered = set()

    def on_torque(raw: bytes) -> None:
        sec, nanosec = struct.unpack_from('<iI', raw, 4)
        answered.add((sec - 1) * 1000 + nanosec)

    qos = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE)
    client.create_subscription(JointState, f'/{NODE}/computed_torque', on_torque, qos,
                               raw=True)
    reference = client.create_publisher(JointTrajectory, f'/{NODE}/reference', qos)
    describe = client.create_client(Trigger, f'/{NODE}/describe')
    payloads = [_trajectory(list(model.actuated), points, 0.01 * (i + 1))
                for i in range(references)]
    publisher = _Publisher(client, list(model.coordinates), rate)
    try:
        deadline = time.monotonic() + 120.0
        while not (describe.service_is_ready() and reference.get_subscription_count()
                   and publisher.pub.get_subscription_count()):
            if process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError('dynamics_node did not start:\n'
                                   + (work / 'node.log').read_text()[-3000:])
            time.sleep(0.05)
        publisher.start()
        time.sleep(baseline)
        marks = [publisher.sent]
        for payload in payloads:
            reference.publish(payload)
            time.sleep(1.0)
            marks.append(publisher.sent)
        publisher.stop_event.set()
        publisher.join(5.0)
        time.sleep(0.5)
        future = describe.call_async(Trigger.Request())
        t0 = time.monotonic()
        while not future.done() and time.monotonic() - t0 < 10.0:
            time.sleep(0.01)
        stats = (json.loads(future.result().message)['statistics']
                 if future.done() and future.result().success else {})
    finally:
        publisher.stop_event.set()
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(15.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        log.close()
        spinning.clear()
        time.sleep(0.1)
        executor.shutdown()
        client.destroy_node()
        context.try_shutdown()
    windows = [('baseline (no reference)', 0, marks[0])]
    windows += [(f'reference {i + 1} sent, 1 s', marks[i], marks[i + 1])
                for i in range(references)]
    rows = []
    for name, first, last in windows:
        got = sum(1 for k in range(first, last) if k in answered)
        rows.append({'window': name, 'sent': last - first, 'answered': got,
                     'lost': last - first - got, 'longest_gap': _gaps(answered, first, last)})
    return {'prefix': str(prefix), 'rate_hz': rate, 'points': points, 'windows': rows,
            'reference': stats.get('reference'),
            'counters': stats.get('counters', {})}


def table(figures: Dict[str, Any]) -> str:
    """Return the windows as a Markdown table."""
    lines = [f'{figures["points"]}-point references, joint_states at '
             f'{figures["rate_hz"]:.0f} Hz ({figures["prefix"]})', '',
             '| window | states sent | answered | lost | longest run unanswered |',
             '|---|---|---|---|---|']
    lines += [f'| {r["window"]} | {r["sent"]} | {r["answered"]} | {r["lost"]} | '
              f'{r["longest_gap"]} |' for r in figures['windows']]
    lines += ['', f'node: reference {json.dumps(figures["reference"])}']
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    """Run the measurement against an installed node and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--prefix', type=Path,
                        default=common.ROOT / 'install' / 'serialdyn_ros',
                        help='install prefix of serialdyn_ros (default: this checkout)')
    parser.add_argument('--rate', type=float, default=1000.0, help='joint_states Hz (1000)')
    parser.add_argument('--points', type=int, default=10_000, help='points (10000)')
    parser.add_argument('--references', type=int, default=3, help='how many (3)')
    parser.add_argument('--baseline', type=float, default=3.0, help='seconds (3)')
    args = parser.parse_args(argv)
    if not (args.prefix / 'lib' / 'serialdyn_ros' / 'dynamics_node').is_file():
        print(f'SKIP: no dynamics_node under {args.prefix}; run scripts/setup')
        return 0
    work = Path(tempfile.mkdtemp(prefix='serialdyn-offload-'))
    try:
        figures = measure(args.prefix.resolve(), work, args.rate, args.points,
                          args.references, args.baseline)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(table(figures))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
