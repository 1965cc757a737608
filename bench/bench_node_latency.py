"""
Benchmark the dynamics node's latency against a bare relay node (issue target 5).

Three processes, isolated from any other ROS graph (``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST``, a ``ROS_DOMAIN_ID`` of its own, a temporary ``ROS_LOG_DIR``): the installed
``dynamics_node`` (case 5.1 by default), the relay of ``bench/relay_node.py`` and a source
that publishes ``joint_states`` at ``--rate`` Hz stamped with the wall clock.  This process
listens to the node's ``~/commands`` and ``~/computed_torque`` (which carries the input
stamp; the k-th command is published with the k-th torque message, so commands are matched
to their input through it) and to the relay's ``~/commands`` (which echoes the stamp).
Latency = arrival time - stamp, same clock.  A message counts as lost when a
``joint_states`` stamp published during the window never comes back.

    python bench/bench_node_latency.py             # 60 s at 1 kHz, updates the docs
    python bench/bench_node_latency.py --quick     # 3 s smoke test
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

COMMAND = 'python bench/bench_node_latency.py'
NODE = 'dynamics_node'
PACKAGE = 'serialdyn_ros'


def installed_node() -> Optional[Path]:
    """Return the installed dynamics_node executable, or None."""
    marker = Path('share', 'ament_index', 'resource_index', 'packages', PACKAGE)
    candidates = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                  if p]
    candidates.append(common.ROOT / 'install' / PACKAGE)
    for prefix in candidates:
        exe = prefix / 'lib' / PACKAGE / NODE
        if (prefix / marker).is_file() and exe.is_file():
            return exe
    return None


def isolated_env(log_dir: str) -> Dict[str, str]:
    """Return the environment of the benchmark's ROS processes."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(1 + (os.getpid() * 7 + 13) % 100)
    env['ROS_LOG_DIR'] = log_dir
    env.pop('ROS_LOCALHOST_ONLY', None)
    env['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'
    prefix = common.ROOT / 'install' / PACKAGE
    if prefix.is_dir():
        ament = env.get('AMENT_PREFIX_PATH', '')
        venv = os.environ.get('VIRTUAL_ENV', sys.prefix)
        parts = [str(prefix)] + [p for p in ament.split(os.pathsep) if p] + [venv]
        env['AMENT_PREFIX_PATH'] = os.pathsep.join(dict.fromkeys(parts))
        sites = sorted(str(p) for p in prefix.glob('lib/python*/site-packages'))
        paths = sites + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]
        env['PYTHONPATH'] = os.pathsep.join(dict.fromkeys(paths))
    return env


# -- the source process -----------------------------------------------------------------------
def run_source(rate: float, names: List[str], duration: float,
               stamps_file: Optional[str] = None, go_file: Optional[str] = None) -> int:
    """
    Publish joint_states at ``rate`` Hz; write the stamps of the measuring window at the end.

    With ``go_file`` the source publishes (unrecorded) until that file exists, then records
    for ``duration`` s, so that discovery and start-up happen before the window.
    """
    import rclpy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node('latency_source')
    pub = node.create_publisher(JointState, 'joint_states', 10)
    msg = JointState()
    msg.name = names
    n = len(names)
    period = 1.0 / rate
    start = time.monotonic()
    stamps: List[int] = []
    try:
        _publish_loop(pub, msg, n, period, start, duration, stamps, go_file)
    except KeyboardInterrupt:
        pass
    if stamps_file:
        with open(stamps_file, 'w', encoding='utf-8') as handle:
            handle.write('\n'.join(str(s) for s in stamps))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _publish_loop(pub, msg, n, period, start, duration, stamps: List[int],
                  go_file: Optional[str]) -> None:
    k = 0
    window_start = None if go_file else start
    while window_start is None or time.monotonic() - window_start < duration:
        target = start + k * period
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if window_start is None and k % 50 == 0 and os.path.exists(go_file):
            window_start = time.monotonic()
        now = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
        phase = 2 * math.pi * 0.5 * k * period
        msg.position = [0.3 * math.sin(phase + j) for j in range(n)]
        msg.velocity = [0.3 * math.cos(phase + j) for j in range(n)]
        pub.publish(msg)
        if window_start is not None:
            stamps.append(now)
        k += 1


# -- measuring -----------------------------------------------------------------------------------
class Listener:
    """Record arrival times of the node's and the relay's outputs."""

    def __init__(self, node_name: str, relay_name: str) -> None:
        """Subscribe the three topics."""
        import rclpy
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        rclpy.init()
        self.node = rclpy.create_node('latency_listener')
        qos = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.commands: List[tuple] = []
        self.torque: List[int] = []
        self.relay: List[tuple] = []
        self.node.create_subscription(
            Float64MultiArray, f'/{node_name}/commands',
            lambda m: self.commands.append((time.time_ns(), tuple(m.data))), qos)
        self.node.create_subscription(
            JointState, f'/{node_name}/computed_torque',
            lambda m: self.torque.append(
                (time.time_ns(), m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                 tuple(m.effort))), qos)
        self.node.create_subscription(
            Float64MultiArray, f'/{relay_name}/commands',
            lambda m: self.relay.append(
                (time.time_ns(), int(m.data[0]) * 1_000_000_000 + int(m.data[1]))), qos)

        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def spin_for(self, seconds: float) -> None:
        """Let the spinning thread process callbacks for ``seconds``."""
        time.sleep(seconds)

    def close(self) -> None:
        """Stop spinning and shut down."""
        import rclpy
        self._stop.set()
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


def _percentile(values, q):
    import numpy as np
    return float(np.percentile(np.asarray(values, dtype=float), q)) if values else float('nan')


def measure(duration: float, rate: float, system_file: Path, publish_terms: bool):
    """Run the three processes and return the statistics."""
    exe = installed_node()
    if exe is None:
        raise RuntimeError('the package is not built: run scripts/setup (no installed '
                           f'{NODE} under AMENT_PREFIX_PATH or install/)')
    from serialdyn_ros.core.description import load_system
    system = load_system(str(system_file))
    names = list(system.large_arm.joint_names + system.small_arm.joint_names)
    log_dir = tempfile.mkdtemp(prefix='serialdyn-bench-log-')
    cache_dir = tempfile.mkdtemp(prefix='serialdyn-bench-cache-')
    env = isolated_env(log_dir)
    for key in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'ROS_LOG_DIR'):
        os.environ[key] = env[key]
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    procs = []
    listener = None
    try:
        procs.append(subprocess.Popen(
            [str(exe), '--ros-args', '-r', f'__node:={NODE}',
             '-p', f'system_file:={system_file}', '-p', f'cache_dir:={cache_dir}',
             '-p', f'publish_terms:={"true" if publish_terms else "false"}'],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            start_new_session=True))
        procs.append(subprocess.Popen(
            [sys.executable, str(common.ROOT / 'bench' / 'relay_node.py'), '--ros-args',
             '-r', '__node:=relay'], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, start_new_session=True))
        listener = Listener(NODE, 'relay')
        # One source for warm-up and window: publish until both answer (model build,
        # discovery), then open the measuring window with the go file.
        stamps_file = os.path.join(log_dir, 'stamps.txt')
        go_file = os.path.join(log_dir, 'go')
        source = subprocess.Popen(
            [sys.executable, __file__, '--role', 'source', '--rate', str(rate), '--duration',
             str(duration), '--stamps', stamps_file, '--go', go_file, '--names', *names],
            env=env, stdout=subprocess.DEVNULL, start_new_session=True)
        procs.append(source)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (listener.commands and listener.relay):
            listener.spin_for(0.2)
            if procs[0].poll() is not None:
                raise RuntimeError(f'{NODE} exited: {procs[0].stderr.read().decode()[-2000:]}')
        if not (listener.commands and listener.relay):
            raise RuntimeError('no answer from the node or the relay within 120 s')
        listener.spin_for(2.0)
        listener.commands.clear()
        listener.torque.clear()
        listener.relay.clear()
        with open(go_file, 'w', encoding='utf-8'):
            pass
        source.wait(timeout=duration + 60)
        listener.spin_for(1.0)
        with open(stamps_file, encoding='utf-8') as handle:
            stamps = handle.read()
    finally:
        if listener is not None:
            listener.close()
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for proc in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        shutil.rmtree(log_dir, ignore_errors=True)
        shutil.rmtree(cache_dir, ignore_errors=True)
    sent = [int(line) for line in stamps.split()]
    sent_set = set(sent)
    # A command is matched to its input through the torque message with the same efforts
    # (published together, ~/commands unclamped in the default joint order).
    stamp_of = {effort: st for _, st, effort in listener.torque if st in sent_set}
    node = [(arr, stamp_of[data]) for arr, data in listener.commands if data in stamp_of]
    node_source = '~/commands'
    if not node:
        node = [(arr, st) for arr, st, _ in listener.torque if st in sent_set]
        node_source = '~/computed_torque (commands not matched)'
    relay = [(arr, st) for arr, st in listener.relay if st in sent_set]
    node_lat = [(arr - st) * 1e-9 for arr, st in node]
    relay_lat = [(arr - st) * 1e-9 for arr, st in relay]
    return {
        'sent': len(sent), 'node_received': len({st for _, st in node}),
        'relay_received': len({st for _, st in relay}),
        'node_commands': len(listener.commands),
        'node_p50': _percentile(node_lat, 50), 'node_p99': _percentile(node_lat, 99),
        'relay_p50': _percentile(relay_lat, 50), 'relay_p99': _percentile(relay_lat, 99),
        'node_source': node_source, 'names': names,
    }


def main(argv=None) -> int:
    """Run the benchmark (or, with --role source, the joint_states source)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--role', choices=['bench', 'source'], default='bench')
    parser.add_argument('--rate', type=float, default=1000.0, help='joint_states rate (Hz)')
    parser.add_argument('--duration', type=float, default=None,
                        help='measuring window in s (default 60, 3 with --quick)')
    parser.add_argument('--names', nargs='*', default=[])
    parser.add_argument('--stamps', default=None, help=argparse.SUPPRESS)
    parser.add_argument('--go', default=None, help=argparse.SUPPRESS)
    parser.add_argument('--system-file', default=str(common.CONFIG / 'mobile_manipulator.yaml'))
    parser.add_argument('--no-terms', action='store_true',
                        help='start the node with publish_terms:=false')
    args = parser.parse_args(argv)
    duration = args.duration or (3.0 if args.quick else 60.0)
    if args.role == 'source':
        return run_source(args.rate, args.names, duration, args.stamps, args.go)
    exe = installed_node()
    if exe is None:
        print(f'SKIP: the package is not built (no installed {NODE}); run scripts/setup')
        return 0
    stats = measure(duration, args.rate, Path(args.system_file), not args.no_terms)
    lost_node = stats['sent'] - stats['node_received']
    lost_relay = stats['sent'] - stats['relay_received']
    ratio = stats['node_p50'] / stats['relay_p50']
    label = f'{Path(args.system_file).stem}, {args.rate:.0f} Hz for {duration:.0f} s'
    rows = [
        (f'{label}: joint_states -> {stats["node_source"]} p50',
         common.fmt_time(stats['node_p50']), f'relay {common.fmt_time(stats["relay_p50"])}',
         f'{ratio:.2f}', f'≤ 1.2: {common.status(ratio <= 1.2)}'),
        (f'{label}: p99', common.fmt_time(stats['node_p99']),
         f'relay {common.fmt_time(stats["relay_p99"])}',
         f'{stats["node_p99"] / stats["relay_p99"]:.2f}', 'context'),
        (f'{label}: lost of {stats["sent"]} sent', str(lost_node), f'relay {lost_relay}', '-',
         f'0: {common.status(lost_node == 0)}'),
    ]
    text = common.table(rows)
    print(text)
    output = common.output_path(args)
    if output:
        body = (f'{text}\n\nThe node runs with `publish_terms:={str(not args.no_terms).lower()}`'
                ' (it also publishes M, C, G, K q and the coupling blocks for every message) '
                'and an empty model cache.  The relay (`bench/relay_node.py`) subscribes '
                'JointState and publishes 36 doubles.  The source, the node, the relay and '
                'the listener are all rclpy processes sharing the machine: messages lost by '
                'the relay too mean the machine or the harness was saturated at this rate. '
                'A command is matched to its input through the `~/computed_torque` message '
                'with the same efforts (which carries the input stamp).')
        common.write_section('node', common.section(
            'node', 'Node latency vs a bare relay (target 5)', body,
            COMMAND + (' --quick' if args.quick else '')), output)
    return 0


if __name__ == '__main__':
    sys.exit(main())
