"""
Soak the installed ``dynamics_node``: joint states at a fixed rate for minutes.

The node (mobile manipulator by default, its model cache private) receives ``joint_states``
at ``--rate`` Hz (a smooth trajectory, every message stamped with a counter) for
``--duration`` seconds.  This process records the node's resident memory (``VmRSS``),
thread count (``Threads``, both from ``/proc/<pid>/status``) and open file descriptors
(``/proc/<pid>/fd``) once a second, calls ``~/describe`` every few seconds (its answer time
is recorded) and counts the ``~/commands`` and ``~/computed_torque`` messages that come back
(the latter by stamp).  The figures compare the end of the run with the state after the
warm-up (5 s by default).

    python bench/soak_node.py                          # 5 minutes at 1 kHz
    python bench/soak_node.py --duration 60 --rate 1000

test/test_node_soak.py runs :func:`soak` for 30 s with the test suite's isolated ROS
environment.
"""

from __future__ import annotations

import argparse
import json
import math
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

COMMAND = 'python bench/soak_node.py'
NODE = 'soak_dynamics_node'
DESCRIBE_EVERY = 5.0


def proc_figures(pid: int) -> Dict[str, float]:
    """Return ``rss_mb``, ``threads`` and ``fds`` of process ``pid`` from /proc."""
    figures: Dict[str, float] = {}
    with open(f'/proc/{pid}/status', encoding='utf-8') as handle:
        for line in handle:
            key, _, value = line.partition(':')
            if key == 'VmRSS':
                figures['rss_mb'] = int(value.split()[0]) / 1024.0
            elif key == 'Threads':
                figures['threads'] = int(value)
    figures['fds'] = len(os.listdir(f'/proc/{pid}/fd'))
    return figures


class _Publisher(threading.Thread):
    """Publish joint states at a fixed rate (absolute schedule) until stopped."""

    def __init__(self, node: Any, names: List[str], rate: float) -> None:
        from sensor_msgs.msg import JointState
        super().__init__(name='soak-publisher', daemon=True)
        self.pub = node.create_publisher(JointState, 'joint_states', 100)
        self.msg = JointState()
        self.msg.name = list(names)
        self.rate = rate
        self.sent = 0
        self.sent_since_mark = 0
        self.stop_event = threading.Event()
        self.started_at = 0.0
        self.stopped_at = 0.0

    def run(self) -> None:
        period = 1.0 / self.rate
        n = len(self.msg.name)
        self.started_at = start = time.monotonic()
        k = 0
        while not self.stop_event.is_set():
            delay = start + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            phase = 2.0 * math.pi * 0.5 * k * period
            self.msg.header.stamp.sec, self.msg.header.stamp.nanosec = 1 + k // 1000, k % 1000
            self.msg.position = [0.3 * math.sin(phase + j) for j in range(n)]
            self.msg.velocity = [0.3 * math.cos(phase + j) for j in range(n)]
            self.pub.publish(self.msg)
            k += 1
            self.sent = k
        self.stopped_at = time.monotonic()


def soak(executable: str, env: Dict[str, str], work: Path, duration: float = 30.0,
         rate: float = 1000.0, warmup: float = 5.0,
         system_file: Optional[str] = None,
         count_commands: bool = False) -> Dict[str, Any]:
    """
    Run the soak and return its figures (see the module docstring).

    The efforts are counted on ``~/computed_torque`` (published with each ``~/commands``
    message, and stamped); ``count_commands`` also subscribes ``~/commands`` (more load on
    this process, which shares the machine with the node).

    ``executable`` is the installed ``dynamics_node``; ``env`` its environment (which
    this process's rclpy also uses: the caller isolates ``ROS_DOMAIN_ID``).
    """
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger
    import yaml

    from serialdyn_ros.core.description import load_system
    from serialdyn_ros.core.pipeline import build_model
    from serialdyn_ros.ros.common import make_executor

    work.mkdir(parents=True, exist_ok=True)
    system_file = system_file or str(common.CONFIG / 'mobile_manipulator.yaml')
    cache_dir = work / 'cache'
    model = build_model(load_system(system_file), cache_dir=str(cache_dir)).model
    # state_timeout beyond the 0.5 s in which the last outputs are counted after the stream
    # stops: the stale-state zero command is stamped with the node's clock, not with a sent
    # stamp, and landing inside that window it counted as an unknown stamp (1 in 15,007, in
    # one run of three).
    params = {'system_file': system_file, 'cache_dir': str(cache_dir),
              'qos_depth': 100, 'state_timeout': 5.0}
    params_file = work / 'soak.params.yaml'
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    log = open(work / 'soak_node.log', 'w')
    process = subprocess.Popen([executable, '--ros-args', '--params-file', str(params_file),
                                '-r', f'__node:={NODE}'], stdout=log,
                               stderr=subprocess.STDOUT, env=env)
    context = rclpy.Context()
    rclpy.init(context=context)
    client = rclpy.create_node('soak_client', context=context)
    executor = make_executor('events', context)
    executor.add_node(client)
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    counts = {'commands': 0, 'torque': 0}
    stamps_seen = set()
    qos = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE)

    def on_commands(raw: bytes) -> None:
        counts['commands'] += 1

    def on_torque(raw: bytes) -> None:
        # Raw CDR (no message conversion: this process also publishes at the soak rate):
        # a 4-byte encapsulation header, then header.stamp (int32 sec, uint32 nanosec).
        counts['torque'] += 1
        sec, nanosec = struct.unpack_from('<iI', raw, 4)
        stamps_seen.add((sec - 1) * 1000 + nanosec)

    if count_commands:
        client.create_subscription(Float64MultiArray, f'/{NODE}/commands', on_commands, qos,
                                   raw=True)
    client.create_subscription(JointState, f'/{NODE}/computed_torque', on_torque, qos,
                               raw=True)
    describe = client.create_client(Trigger, f'/{NODE}/describe')
    publisher = _Publisher(client, list(model.coordinates), rate)
    samples: List[Dict[str, float]] = []
    describe_seconds: List[float] = []
    describe_failures = 0
    figures: Dict[str, Any] = {}
    try:
        deadline = time.monotonic() + 60.0
        while not describe.service_is_ready():
            if process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError('dynamics_node did not start:\n'
                                   + (work / 'soak_node.log').read_text()[-3000:])
            time.sleep(0.05)
        while publisher.pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise RuntimeError('dynamics_node did not subscribe joint_states')
            time.sleep(0.05)
        publisher.start()
        start = time.monotonic()
        next_sample = start + 1.0
        next_describe = start + 2.0
        warm: Optional[Dict[str, float]] = None
        warm_sent = warm_received = 0
        while time.monotonic() - start < duration:
            now = time.monotonic()
            if process.poll() is not None:
                raise RuntimeError('dynamics_node exited during the soak:\n'
                                   + (work / 'soak_node.log').read_text()[-3000:])
            if now >= next_sample:
                sample = proc_figures(process.pid)
                sample['t'] = now - start
                samples.append(sample)
                if warm is None and now - start >= warmup:
                    warm = sample
                    warm_sent, warm_received = publisher.sent, counts['torque']
                next_sample += 1.0
            if now >= next_describe:
                t0 = time.monotonic()
                future = describe.call_async(Trigger.Request())
                while not future.done() and time.monotonic() - t0 < 10.0:
                    time.sleep(0.002)
                if future.done() and future.result().success:
                    describe_seconds.append(time.monotonic() - t0)
                    json.loads(future.result().message)
                else:
                    describe_failures += 1
                next_describe += DESCRIBE_EVERY
            time.sleep(0.01)
        end = proc_figures(process.pid)
        publisher.stop_event.set()
        publisher.join(5.0)
        time.sleep(0.5)          # let the last outputs arrive
        sent = publisher.sent
        t0 = time.monotonic()
        future = describe.call_async(Trigger.Request())
        while not future.done() and time.monotonic() - t0 < 10.0:
            time.sleep(0.002)
        stats = (json.loads(future.result().message)['statistics']
                 if future.done() and future.result().success else {})
        elapsed = publisher.stopped_at - publisher.started_at
        warm = warm or samples[0]
        figures = {
            'duration_s': round(elapsed, 1), 'rate_hz': rate,
            'achieved_rate_hz': round(sent / elapsed, 1), 'sent': sent,
            'node_updates': stats.get('updates'),
            'node_invalid': sum(stats.get('invalid_messages', {}).values()),
            'node_fraction': (stats.get('updates') or 0) / max(sent, 1),
            'commands_received': counts['commands'] if count_commands else None,
            'torque_received': counts['torque'],
            'lost': sent - len(stamps_seen),
            'unknown_stamps': sum(1 for stamp in stamps_seen if not 0 <= stamp < sent),
            'received_fraction': len(stamps_seen) / max(sent, 1),
            'received_after_warmup_fraction': (counts['torque'] - warm_received)
            / max(sent - warm_sent, 1),
            'rss_warm_mb': round(warm['rss_mb'], 2), 'rss_end_mb': round(end['rss_mb'], 2),
            'rss_growth_mb': round(end['rss_mb'] - warm['rss_mb'], 2),
            'rss_max_mb': round(max(s['rss_mb'] for s in samples + [end]), 2),
            'fds_warm': int(warm['fds']), 'fds_end': int(end['fds']),
            'threads_warm': int(warm['threads']), 'threads_end': int(end['threads']),
            'describe_calls': len(describe_seconds) + describe_failures,
            'describe_failures': describe_failures,
            'describe_max_s': round(max(describe_seconds), 3) if describe_seconds else None,
            'alive': process.poll() is None,
        }
    finally:
        publisher.stop_event.set()
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                figures['exit_code'] = process.wait(15.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
                figures['exit_code'] = 'killed'
        log.close()
        spinning.clear()
        spinner.join(2.0)
        executor.shutdown()
        client.destroy_node()
        context.try_shutdown()
    return figures


#: What a soak should reach on a machine that keeps up (reported, not asserted by the tests:
#: rates, delivery and answer times depend on the machine's load).
TARGETS = {'node_fraction': 0.9, 'received_fraction': 0.9,
           'received_after_warmup_fraction': 0.9, 'describe_max_s': 2.0}


def targets(figures: Dict[str, Any]) -> str:
    """Return the load-dependent figures against :data:`TARGETS` (met / NOT met)."""
    parts = []
    for key, target in TARGETS.items():
        value = figures.get(key)
        if key.endswith('_s'):
            met = value is not None and value <= target
            parts.append(f'{key} {value} s (≤ {target:g} s: {common.status(met)})')
        else:
            met = value is not None and value >= target
            parts.append(f'{key} {100 * (value or 0):.2f} % (≥ {100 * target:.0f} %: '
                         f'{common.status(met)})')
    rate_met = figures['achieved_rate_hz'] >= 0.99 * figures['rate_hz']
    parts.append(f'publisher {figures["achieved_rate_hz"]} Hz of {figures["rate_hz"]:.0f} '
                 f'Hz ({common.status(rate_met)})')
    return '; '.join(parts)


def table(figures: Dict[str, Any]) -> str:
    """Return the figures as a Markdown table."""
    rows = [
        ('duration / rate', f'{figures["duration_s"]} s at {figures["rate_hz"]:.0f} Hz '
                            f'(achieved {figures["achieved_rate_hz"]} Hz)'),
        ('joint_states sent', str(figures['sent'])),
        ('states processed by the node (~/describe updates)',
         f'{figures["node_updates"]} ({100 * figures["node_fraction"]:.2f} %), '
         f'{figures["node_invalid"]} skipped as invalid'),
        ('efforts received here (~/computed_torque, by stamp)',
         f'{figures["torque_received"]} ({100 * figures["received_fraction"]:.2f} %, '
         f'{figures["lost"]} lost)'),
        ('RSS after warm-up -> end (max)', f'{figures["rss_warm_mb"]} -> '
                                           f'{figures["rss_end_mb"]} MB '
                                           f'({figures["rss_max_mb"]} MB); growth '
                                           f'{figures["rss_growth_mb"]} MB'),
        ('open fds after warm-up -> end', f'{figures["fds_warm"]} -> {figures["fds_end"]}'),
        ('threads after warm-up -> end', f'{figures["threads_warm"]} -> '
                                         f'{figures["threads_end"]}'),
        ('~/describe while busy', f'{figures["describe_calls"]} calls, '
                                  f'{figures["describe_failures"]} failed, slowest '
                                  f'{figures["describe_max_s"]} s'),
        ('node alive at the end / exit code', f'{figures["alive"]} / '
                                              f'{figures.get("exit_code")}'),
        ('targets (load-dependent)', targets(figures)),
    ]
    lines = ['| Figure | Value |', '|---|---|']
    lines += [f'| {name} | {value} |' for name, value in rows]
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    """Run the soak against the installed node and print the table."""
    from bench.bench_node_latency import installed_node, isolated_env
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--duration', type=float, default=300.0, help='seconds (300)')
    parser.add_argument('--rate', type=float, default=1000.0, help='joint_states Hz (1000)')
    parser.add_argument('--warmup', type=float, default=5.0, help='seconds (5)')
    parser.add_argument('--system-file', default=None,
                        help='description (default config/mobile_manipulator.yaml)')
    parser.add_argument('--json', action='store_true', help='also print the figures as JSON')
    parser.add_argument('--count-commands', action='store_true',
                        help='also subscribe ~/commands (more load on this process)')
    args = parser.parse_args(argv)
    exe = installed_node()
    if exe is None:
        print('SKIP: the package is not built (no installed dynamics_node); run scripts/setup')
        return 0
    work = Path(tempfile.mkdtemp(prefix='serialdyn-soak-'))
    try:
        env = isolated_env(str(work / 'ros_log'))
        env['XDG_CACHE_HOME'] = str(work / 'xdg')
        os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                               'ROS_DOMAIN_ID', 'ROS_LOG_DIR')})
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        figures = soak(str(exe), env, work, args.duration, args.rate, args.warmup,
                       args.system_file, args.count_commands)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(table(figures))
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
