"""
Benchmark the dynamics node's latency against a bare relay node (issue target 5).

Processes isolated from any other ROS graph (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
a ``ROS_DOMAIN_ID`` of their own, a temporary ``ROS_LOG_DIR``): the installed
``dynamics_node`` (case 5.1 by default), the relay of ``bench/relay_node.py`` and a source
that publishes ``joint_states`` at ``--rate`` Hz stamped with the wall clock, to the node
and to the relay in turn (segments node, relay, relay, node, ...; the idle one gets no
input), so each is measured without the other's load.  This process listens, raw CDR, to
the node's ``~/commands`` and ``~/computed_torque`` (which carries the input stamp; the
command published with it has the same efforts) and to the relay's ``~/commands`` (which
echoes the stamp); with terms on, also to the node's term topics so that it publishes them.
Latency = arrival time - stamp, same clock.  A message counts as lost when a stamp
published to a target during the window never comes back from it.

    python bench/bench_node_latency.py             # 60 s at 1 kHz, updates the docs
    python bench/bench_node_latency.py --quick     # 4 s smoke test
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
RELAY_SIZE = 36
DEPTH = 100
TOPICS = {'node': 'joint_states', 'relay': 'relay/joint_states'}
TERM_TOPICS = ('inertia', 'coriolis', 'gravity', 'stiffness_forces', 'coupling/inertia_load',
               'coupling/inertia_coupling')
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
def run_source(rate: float, names: List[str], segments: List[str], segment: float,
               stamps_file: Optional[str] = None, go_file: Optional[str] = None) -> int:
    """
    Publish joint_states at ``rate`` Hz; write the stamps of the measuring window at the end.

    Until ``go_file`` exists the source publishes (unrecorded) to every target in turn, so
    that discovery and start-up happen before the window.  Then it publishes for
    ``segment`` s to the topic of each entry of ``segments`` in order ('node':
    ``joint_states``, 'relay': ``relay/joint_states``), recording ``target stamp`` lines.
    """
    import rclpy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node('latency_source')
    pubs = {target: node.create_publisher(JointState, topic, 10)
            for target, topic in TOPICS.items()}
    msg = JointState()
    msg.name = names
    stamps: List[str] = []
    try:
        _publish_loop(pubs, msg, len(names), 1.0 / rate, segments, segment, stamps, go_file)
    except KeyboardInterrupt:
        pass
    if stamps_file:
        with open(stamps_file, 'w', encoding='utf-8') as handle:
            handle.write('\n'.join(stamps))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _publish_loop(pubs, msg, n, period, segments: List[str], segment: float,
                  stamps: List[str], go_file: Optional[str]) -> None:
    k = 0
    start = time.monotonic()
    window_start = None if go_file else start
    targets = list(pubs)
    while True:
        now_mono = time.monotonic()
        if window_start is None:
            if k % 50 == 0 and os.path.exists(go_file):
                window_start = now_mono
                continue
            target = targets[(k // 10) % len(targets)]
        else:
            index = int((now_mono - window_start) / segment)
            if index >= len(segments):
                break
            target = segments[index]
        delay = start + k * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        now = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
        # A 0.5 Hz motion plus a slow drift: no state repeats, so neither do the efforts
        # that match a command to its input (see Listener.node_stamps).
        phase = 2 * math.pi * 0.5 * k * period
        drift = 1e-7 * k
        msg.position = [0.3 * math.sin(phase + j) + drift for j in range(n)]
        msg.velocity = [0.3 * math.cos(phase + j) for j in range(n)]
        pubs[target].publish(msg)
        if window_start is not None:
            stamps.append(f'{target} {now}')
        k += 1


# -- measuring -----------------------------------------------------------------------------------
class Arrivals:
    """
    Keep arrival times and raw messages in two flat lists.

    Ints and bytes are not tracked by the garbage collector, so a long run does not make
    its full collections (which stall this process for tens of milliseconds, long enough
    for the node's reliable writers to drop samples) grow with the number of messages,
    as a list of ``(time, bytes)`` tuples would.
    """

    def __init__(self) -> None:
        """Start empty."""
        self.times: List[int] = []
        self.raws: List[bytes] = []

    def append(self, raw: bytes) -> None:
        """Record one message, received now."""
        self.times.append(time.time_ns())
        self.raws.append(raw)

    def clear(self) -> None:
        """Forget everything."""
        self.times.clear()
        self.raws.clear()

    def __len__(self) -> int:
        """Return the number of messages."""
        return len(self.times)

    def __iter__(self):
        """Yield ``(arrival ns, raw bytes)``."""
        return zip(self.times, self.raws)


class Listener:
    """
    Record arrival times and raw CDR bytes of the node's and the relay's outputs.

    The bytes are converted only after the run (:meth:`node_stamps`, :meth:`relay_stamps`),
    so the callbacks stay cheap.  The node's ``~/commands`` carry no stamp: each is matched
    to the ``~/computed_torque`` message published with it through their identical
    efforts.  ``terms`` also subscribes the node's term topics, so that the node publishes
    them (it skips topics nobody subscribes); they are only counted.
    """

    def __init__(self, node_name: str, relay_name: str, terms: bool) -> None:
        """Subscribe the topics."""
        import rclpy
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from serialdyn_ros.ros.common import make_executor

        rclpy.init()
        self.node = rclpy.create_node('latency_listener')
        qos = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.commands, self.torque, self.relay = Arrivals(), Arrivals(), Arrivals()
        self.term_messages = 0
        self.ambiguous = 0

        def on_term(raw: bytes) -> None:
            self.term_messages += 1

        sub = self.node.create_subscription
        sub(Float64MultiArray, f'/{node_name}/commands',
            self.commands.append, qos, raw=True)
        sub(JointState, f'/{node_name}/computed_torque',
            self.torque.append, qos, raw=True)
        sub(Float64MultiArray, f'/{relay_name}/commands',
            self.relay.append, qos, raw=True)
        if terms:
            for topic in TERM_TOPICS:
                sub(Float64MultiArray, f'/{node_name}/{topic}', on_term, qos, raw=True)
        self.executor = make_executor()
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def relay_stamps(self) -> List[tuple]:
        """Return ``(arrival, stamp)`` of the relay's answers (stamp in data[0:2])."""
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import Float64MultiArray
        out = []
        for arrival, raw in self.relay:
            data = deserialize_message(raw, Float64MultiArray).data
            out.append((arrival, int(data[0]) * 1_000_000_000 + int(data[1])))
        return out

    def node_stamps(self) -> List[tuple]:
        """Return ``(arrival, stamp)`` of the node's commands matched to their inputs."""
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        stamp_of: Dict[tuple, Optional[int]] = {}
        for _, raw in self.torque:
            msg = deserialize_message(raw, JointState)
            stamp = msg.header.stamp
            key = tuple(msg.effort)
            # Two inputs with the same efforts cannot be told apart: match neither.
            stamp_of[key] = None if key in stamp_of else stamp.sec * 1_000_000_000 + \
                stamp.nanosec
        self.ambiguous = sum(stamp is None for stamp in stamp_of.values())
        out = []
        for arrival, raw in self.commands:
            stamp = stamp_of.get(tuple(deserialize_message(raw, Float64MultiArray).data))
            if stamp is not None:
                out.append((arrival, stamp))
        return out

    def clear(self) -> None:
        """Forget everything received so far."""
        self.commands.clear()
        self.torque.clear()
        self.relay.clear()
        self.term_messages = 0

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


def cpu_seconds(pid: int) -> float:
    """Return the user + system CPU time of process ``pid`` and its threads (Linux)."""
    try:
        with open(f'/proc/{pid}/stat', encoding='utf-8') as handle:
            fields = handle.read().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def schedule(rounds: int) -> List[str]:
    """Return the segment order: node and relay alternating ABBA (drift cancels)."""
    order: List[str] = []
    for k in range(rounds):
        order += ['node', 'relay'] if k % 2 == 0 else ['relay', 'node']
    return order


def measure(duration: float, rate: float, system_file: Path, publish_terms: bool,
            rounds: int = 3, depth: int = DEPTH):
    """Run the processes and return the statistics (``duration`` s of input per target)."""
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
    segments = schedule(rounds)
    segment = duration / rounds
    procs = []
    listener = None
    try:
        procs.append(subprocess.Popen(
            [str(exe), '--ros-args', '-r', f'__node:={NODE}',
             '-p', f'system_file:={system_file}', '-p', f'cache_dir:={cache_dir}',
             '-p', f'publish_terms:={"true" if publish_terms else "false"}',
             '-p', f'qos_depth:={depth}'],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            start_new_session=True))
        procs.append(subprocess.Popen(
            [sys.executable, str(common.ROOT / 'bench' / 'relay_node.py'), '--ros-args',
             '-r', '__node:=relay', '-r', f'joint_states:=/{TOPICS["relay"]}',
             '-p', f'qos_depth:={depth}'], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        listener = Listener(NODE, 'relay', publish_terms)
        # One source for warm-up and window: publish until both answer (model build,
        # discovery), then open the measuring window with the go file.
        stamps_file = os.path.join(log_dir, 'stamps.txt')
        go_file = os.path.join(log_dir, 'go')
        source = subprocess.Popen(
            [sys.executable, __file__, '--role', 'source', '--rate', str(rate),
             '--segment', str(segment), '--segments', ','.join(segments),
             '--stamps', stamps_file, '--go', go_file, '--names', *names],
            env=env, stdout=subprocess.DEVNULL, start_new_session=True)
        procs.append(source)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (listener.commands and listener.relay and
                                                   (listener.term_messages or
                                                    not publish_terms)):
            time.sleep(0.2)
            if procs[0].poll() is not None:
                raise RuntimeError(f'{NODE} exited: {procs[0].stderr.read().decode()[-2000:]}')
        if not (listener.commands and listener.relay):
            raise RuntimeError('no answer from the node or the relay within 120 s')
        time.sleep(2.0)
        listener.clear()
        cpu = [cpu_seconds(proc.pid) for proc in procs[:2]]
        with open(go_file, 'w', encoding='utf-8'):
            pass
        source.wait(timeout=2 * duration + 60)
        cpu = [cpu_seconds(proc.pid) - before for proc, before in zip(procs[:2], cpu)]
        time.sleep(1.0)
        with open(stamps_file, encoding='utf-8') as handle:
            stamps = [line.split() for line in handle.read().splitlines() if line]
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
    sent = {'node': set(), 'relay': set()}
    for target, stamp in stamps:
        sent[target].add(int(stamp))
    node = [(arr, st) for arr, st in listener.node_stamps() if st in sent['node']]
    relay = [(arr, st) for arr, st in listener.relay_stamps() if st in sent['relay']]
    node_lat = [(arr - st) * 1e-9 for arr, st in node]
    relay_lat = [(arr - st) * 1e-9 for arr, st in relay]
    return {
        'sent_node': len(sent['node']), 'sent_relay': len(sent['relay']),
        'node_received': len({st for _, st in node}),
        'relay_received': len({st for _, st in relay}),
        'node_commands': len(listener.commands), 'term_messages': listener.term_messages,
        'ambiguous': listener.ambiguous,
        'node_p50': _percentile(node_lat, 50), 'node_p99': _percentile(node_lat, 99),
        'relay_p50': _percentile(relay_lat, 50), 'relay_p99': _percentile(relay_lat, 99),
        'segments': len(segments), 'segment': segment, 'names': names,
        'node_cpu': cpu[0] / max(1, len(sent['node'])),
        'relay_cpu': cpu[1] / max(1, len(sent['relay'])),
    }


def main(argv=None) -> int:
    """Run the benchmark (or, with --role source, the joint_states source)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--role', choices=['bench', 'source'], default='bench')
    parser.add_argument('--rate', type=float, default=1000.0, help='joint_states rate (Hz)')
    parser.add_argument('--duration', type=float, default=None,
                        help='seconds of input per target (default 60, 4 with --quick)')
    parser.add_argument('--rounds', type=int, default=None,
                        help='node/relay segment pairs (default 3, 1 with --quick)')
    parser.add_argument('--names', nargs='*', default=[])
    parser.add_argument('--segments', default='', help=argparse.SUPPRESS)
    parser.add_argument('--segment', type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument('--stamps', default=None, help=argparse.SUPPRESS)
    parser.add_argument('--go', default=None, help=argparse.SUPPRESS)
    parser.add_argument('--system-file', default=str(common.CONFIG / 'mobile_manipulator.yaml'))
    parser.add_argument('--qos-depth', type=int, default=DEPTH,
                        help=f'qos_depth of the node and the relay (default {DEPTH})')
    parser.add_argument('--no-terms', action='store_true',
                        help='start the node with publish_terms:=false')
    args = parser.parse_args(argv)
    if args.role == 'source':
        return run_source(args.rate, args.names, args.segments.split(','), args.segment,
                          args.stamps, args.go)
    duration = args.duration or (4.0 if args.quick else 60.0)
    rounds = args.rounds or (1 if args.quick else 3)
    exe = installed_node()
    if exe is None:
        print(f'SKIP: the package is not built (no installed {NODE}); run scripts/setup')
        return 0
    stats = measure(duration, args.rate, Path(args.system_file), not args.no_terms, rounds,
                    args.qos_depth)
    lost_node = stats['sent_node'] - stats['node_received']
    lost_relay = stats['sent_relay'] - stats['relay_received']
    ratio = stats['node_p50'] / stats['relay_p50']
    label = f'{Path(args.system_file).stem}, {args.rate:.0f} Hz for {duration:.0f} s'
    rows = [
        (f'{label}: joint_states -> ~/commands p50', common.fmt_time(stats['node_p50']),
         f'relay {common.fmt_time(stats["relay_p50"])}', f'{ratio:.2f}',
         f'≤ 1.2: {common.status(ratio <= 1.2)}'),
        (f'{label}: p99', common.fmt_time(stats['node_p99']),
         f'relay {common.fmt_time(stats["relay_p99"])}',
         f'{stats["node_p99"] / stats["relay_p99"]:.2f}', 'context'),
        (f'{label}: lost', f'{lost_node} of {stats["sent_node"]}'
         + (f' ({stats["ambiguous"]} ambiguous)' if stats['ambiguous'] else ''),
         f'relay {lost_relay} of {stats["sent_relay"]}', '-',
         f'0: {common.status(lost_node == 0)}'),
    ]
    rows.append((f'{label}: CPU time per input message', common.fmt_time(stats['node_cpu']),
                 f'relay {common.fmt_time(stats["relay_cpu"])}',
                 f'{stats["node_cpu"] / stats["relay_cpu"]:.2f}', 'context'))
    if not args.no_terms:
        rows.append((f'{label}: term messages received', str(stats['term_messages']),
                     f'{len(TERM_TOPICS)} per command', '-', 'context'))
    text = common.table(rows)
    print(text)
    terms = ('and publishes M, C, G, K q and the two coupling blocks for every message '
             '(the listener subscribes them)' if not args.no_terms else
             'and publishes only the efforts')
    body = (f'{text}\n\nThe node runs its defaults (`executor: events`, `qos_depth: 100`) '
            f'with an empty model cache {terms}.  The relay '
            '(`bench/relay_node.py`, default executor) subscribes JointState and '
            'publishes 36 doubles.  One source feeds them in turn, '
            f'{stats["segments"]} segments of {stats["segment"]:.0f} s in the order '
            'node, relay, relay, node, ... (each target idle while the other runs), so '
            'each is measured without the other one\'s load.  The listener takes raw '
            'CDR bytes (no conversion) with rclpy\'s EventsExecutor.  A command is '
            'matched to its input through the `~/computed_torque` message published '
            'with it (same efforts, carries the input stamp).  Lost = stamps published '
            'to the target that never came back on its `~/commands`; "ambiguous" counts '
            'effort vectors that two torque messages share (such as the zero command the '
            'state timeout sends between segments), which match no input.')
    common.publish(args, 'node', 'Node latency vs a bare relay (target 5)', body, COMMAND)
    return 0


if __name__ == '__main__':
    sys.exit(main())
