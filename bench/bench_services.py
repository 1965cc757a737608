"""
Answer time of ``dynamics_node``'s dynamics services while ``joint_states`` stream.

The node (mobile manipulator by default, private model cache) receives ``joint_states`` at
``--rate`` Hz (a smooth trajectory, every message stamped with its index) for two phases of
``--phase`` seconds each: first alone (the baseline), then while this process calls
``~/compute_dynamics`` (random state, all terms) and ``~/inverse_dynamics`` (``--points``
random points) back to back.  Every answer is checked against the core model built here from
the same description and cache (the same compiled kernels) and the node's law
(:class:`~serialdyn_ros.core.control.InverseDynamicsSolver`); the efforts the node publishes
(``~/computed_torque``, by stamp) are counted per phase.  Reported: the answer time of each
service (p50, p99, max: request sent to response received here, DDS included) next to the
states answered in both phases.

    python bench/bench_services.py                    # 1 kHz, 2 x 10 s, 1000 points
    python bench/bench_services.py --rate 1000 --phase 20 --points 100

test/test_node_services.py runs :func:`stream_with_calls` briefly and asserts the answers and
the states, never the times.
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
from bench.soak_node import _Publisher  # noqa: E402

COMMAND = 'python bench/bench_services.py'
NODE = 'services_bench_node'
CALL_TIMEOUT = 10.0


def _percentiles(values: List[float]) -> Dict[str, Optional[float]]:
    import numpy as np
    if not values:
        return {'count': 0, 'p50_ms': None, 'p99_ms': None, 'max_ms': None}
    arr = np.asarray(values) * 1e3
    return {'count': len(values), 'p50_ms': round(float(np.percentile(arr, 50)), 3),
            'p99_ms': round(float(np.percentile(arr, 99)), 3),
            'max_ms': round(float(arr.max()), 3)}


class _Caller(threading.Thread):
    """Call both services back to back and check every answer against the core."""

    def __init__(self, node: Any, model: Any, points: int, seed: int = 16) -> None:
        import numpy as np
        from serialdyn_interfaces.srv import ComputeDynamics, InverseDynamics

        from serialdyn_ros.core.control import actuated_indices, InverseDynamicsSolver
        super().__init__(name='services-caller', daemon=True)
        self.types = (ComputeDynamics, InverseDynamics)
        self.compute = node.create_client(ComputeDynamics, f'/{NODE}/compute_dynamics')
        self.inverse = node.create_client(InverseDynamics, f'/{NODE}/inverse_dynamics')
        self.model = model
        self.points = points
        self.rng = np.random.default_rng(seed)
        self.r = actuated_indices(model.coordinates, model.actuated)
        self.solver = InverseDynamicsSolver(model.size, self.r, model.input_matrix())
        self.stop_event = threading.Event()
        self.seconds: Dict[str, List[float]] = {'compute_dynamics': [], 'inverse_dynamics': []}
        self.failures: List[str] = []
        self.max_error = 0.0

    def _call(self, client, request, name: str):
        start = time.monotonic()
        future = client.call_async(request)
        while not future.done():
            if time.monotonic() - start > CALL_TIMEOUT:
                self.failures.append(f'{name}: no answer within {CALL_TIMEOUT} s')
                return None
            time.sleep(0.0005)
        self.seconds[name].append(time.monotonic() - start)
        response = future.result()
        if not response.success:
            self.failures.append(f'{name}: refused: {response.message}')
            return None
        return response

    def _error(self, got, expected) -> None:
        import numpy as np
        expected = np.asarray(expected, dtype=float)
        got = np.asarray(got, dtype=float).reshape(expected.shape)
        scale = 1.0 + np.abs(expected).max()
        self.max_error = max(self.max_error, float(np.abs(got - expected).max() / scale))

    def _compute_once(self) -> None:
        model = self.model
        q, qd, qdd = (self.rng.uniform(-1.0, 1.0, model.size) for _ in range(3))
        request = self.types[0].Request()
        request.state.name = list(model.coordinates)
        request.state.position, request.state.velocity = q.tolist(), qd.tolist()
        request.accelerations = qdd.tolist()
        response = self._call(self.compute, request, 'compute_dynamics')
        if response is None:
            return
        data = model.evaluate(q, qd, qdd)
        self._error(response.inertia.data, data.M)
        self._error(response.coriolis.data, data.C)
        self._error(response.gravity, data.G)
        self._error(response.generalized_forces, data.tau)

    def _inverse_once(self) -> None:
        from trajectory_msgs.msg import JointTrajectoryPoint
        model, r = self.model, self.r
        count = len(model.actuated)
        P = self.rng.uniform(-1.0, 1.0, (self.points, count))
        V = self.rng.uniform(-1.0, 1.0, (self.points, count))
        A = self.rng.uniform(-1.0, 1.0, (self.points, count))
        request = self.types[1].Request()
        request.trajectory.joint_names = list(model.actuated)
        request.trajectory.points = [
            JointTrajectoryPoint(positions=P[k].tolist(), velocities=V[k].tolist(),
                                 accelerations=A[k].tolist()) for k in range(self.points)]
        response = self._call(self.inverse, request, 'inverse_dynamics')
        if response is None:
            return
        import numpy as np
        for k in (0, self.points // 2, self.points - 1):
            q, qd = np.zeros(model.size), np.zeros(model.size)
            q[r], qd[r] = P[k], V[k]
            data = model.evaluate(q, qd)
            self._error(response.trajectory.points[k].effort,
                        self.solver.solve(data.M, data.tau, A[k]).tau)

    def run(self) -> None:
        for client in (self.compute, self.inverse):
            if not client.wait_for_service(timeout_sec=CALL_TIMEOUT):
                self.failures.append('services not available')
                return
        while not self.stop_event.is_set():
            self._compute_once()
            if self.stop_event.is_set():
                break
            self._inverse_once()


def stream_with_calls(executable: str, env: Dict[str, str], work: Path, rate: float = 1000.0,
                      phase: float = 10.0, points: int = 1000,
                      system_file: Optional[str] = None) -> Dict[str, Any]:
    """Run the two phases (see the module docstring) and return the figures."""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    import yaml

    from serialdyn_ros.core.description import load_system
    from serialdyn_ros.core.pipeline import build_model
    from serialdyn_ros.ros.common import make_executor

    work.mkdir(parents=True, exist_ok=True)
    system_file = system_file or str(common.CONFIG / 'mobile_manipulator.yaml')
    cache_dir = work / 'cache'
    model = build_model(load_system(system_file), cache_dir=str(cache_dir)).model
    params = {'system_file': system_file, 'cache_dir': str(cache_dir), 'qos_depth': 100,
              'state_timeout': 0.5, 'max_trajectory_points': max(points, 1)}
    params_file = work / 'services.params.yaml'
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    log_path = work / 'services_node.log'
    log = open(log_path, 'w')
    process = subprocess.Popen([executable, '--ros-args', '--params-file', str(params_file),
                                '-r', f'__node:={NODE}'], stdout=log,
                               stderr=subprocess.STDOUT, env=env)
    context = rclpy.Context()
    rclpy.init(context=context)
    client = rclpy.create_node('services_bench_client', context=context)
    # The caller's responses need the default executor (the EventsExecutor's client
    # futures are completed as well, but keep one well-trodden path for both).
    executor = make_executor('single_threaded', context)
    executor.add_node(client)
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    seen: List[int] = []
    qos = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE)

    def on_torque(raw: bytes) -> None:
        sec, nanosec = struct.unpack_from('<iI', raw, 4)     # CDR header, then the stamp
        seen.append((sec - 1) * 1000 + nanosec)

    client.create_subscription(JointState, f'/{NODE}/computed_torque', on_torque, qos,
                               raw=True)
    publisher = _Publisher(client, list(model.coordinates), rate)
    caller = _Caller(client, model, points)
    figures: Dict[str, Any] = {'rate_hz': rate, 'phase_s': phase, 'points': points}
    try:
        deadline = time.monotonic() + 60.0
        while not (caller.compute.service_is_ready() and caller.inverse.service_is_ready()
                   and publisher.pub.get_subscription_count() > 0):
            if process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError('dynamics_node did not start:\n'
                                   + log_path.read_text()[-3000:])
            time.sleep(0.05)
        publisher.start()
        time.sleep(phase)
        split = publisher.sent
        caller.start()
        time.sleep(phase)
        caller.stop_event.set()
        caller.join(CALL_TIMEOUT + 5.0)
        end = publisher.sent
        publisher.stop_event.set()
        publisher.join(5.0)
        time.sleep(1.0)              # let the last efforts arrive
        if process.poll() is not None:
            raise RuntimeError('dynamics_node exited:\n' + log_path.read_text()[-3000:])
        answered = set(seen)
        base = sum(1 for k in range(0, split) if k in answered)
        busy = sum(1 for k in range(split, end) if k in answered)
        elapsed = publisher.stopped_at - publisher.started_at
        figures.update({
            'achieved_rate_hz': round(publisher.sent / max(elapsed, 1e-9), 1),
            'baseline_sent': split, 'baseline_answered': base, 'baseline_lost': split - base,
            'calls_sent': end - split, 'calls_answered': busy,
            'calls_lost': end - split - busy,
            'compute_dynamics': _percentiles(caller.seconds['compute_dynamics']),
            'inverse_dynamics': _percentiles(caller.seconds['inverse_dynamics']),
            'failures': caller.failures, 'max_relative_error': caller.max_error,
            'alive': process.poll() is None})
    finally:
        caller.stop_event.set()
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


def table(figures: Dict[str, Any]) -> str:
    """Return the figures as a Markdown table."""
    def times(key: str) -> str:
        t = figures[key]
        return (f'{t["count"]} calls: p50 {t["p50_ms"]} ms, p99 {t["p99_ms"]} ms, '
                f'max {t["max_ms"]} ms')

    rows = [
        ('joint_states', f'{figures["rate_hz"]:.0f} Hz (achieved {figures["achieved_rate_hz"]}'
                         f' Hz), 2 phases of {figures["phase_s"]:g} s'),
        ('states answered, no calls', f'{figures["baseline_answered"]} of '
                                      f'{figures["baseline_sent"]} '
                                      f'({figures["baseline_lost"]} lost)'),
        ('states answered, calls back to back', f'{figures["calls_answered"]} of '
                                                f'{figures["calls_sent"]} '
                                                f'({figures["calls_lost"]} lost)'),
        ('~/compute_dynamics (all terms)', times('compute_dynamics')),
        (f'~/inverse_dynamics ({figures["points"]} points)', times('inverse_dynamics')),
        ('answers vs the core (max relative error)', f'{figures["max_relative_error"]:.2e}'
                                                     f', {len(figures["failures"])} '
                                                     'failures'),
    ]
    lines = ['| Figure | Value |', '|---|---|']
    lines += [f'| {name} | {value} |' for name, value in rows]
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    """Run the benchmark against the installed node and print the table."""
    from bench.bench_node_latency import installed_node, isolated_env
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--rate', type=float, default=1000.0, help='joint_states Hz (1000)')
    parser.add_argument('--phase', type=float, default=10.0, help='seconds per phase (10)')
    parser.add_argument('--points', type=int, default=1000,
                        help='points per inverse_dynamics request (1000)')
    parser.add_argument('--system-file', default=None,
                        help='description (default config/mobile_manipulator.yaml)')
    parser.add_argument('--json', action='store_true', help='also print the figures as JSON')
    parser.add_argument('--write', action='store_true',
                        help='write the section of docs/BENCHMARKS.md')
    args = parser.parse_args(argv)
    exe = installed_node()
    if exe is None:
        print('SKIP: the package is not built (no installed dynamics_node); run scripts/setup')
        return 0
    work = Path(tempfile.mkdtemp(prefix='serialdyn-services-'))
    load = os.getloadavg()[0]
    try:
        env = isolated_env(str(work / 'ros_log'))
        env['XDG_CACHE_HOME'] = str(work / 'xdg')
        os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                               'ROS_DOMAIN_ID', 'ROS_LOG_DIR')})
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        figures = stream_with_calls(str(exe), env, work, args.rate, args.phase, args.points,
                                    args.system_file)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(table(figures))
    if args.json:
        print(json.dumps(figures))
    if args.write:
        note = (f'The node runs its defaults on the mobile manipulator (model cache private). '
                f'Phase 1: joint_states alone; phase 2: the same stream while this process '
                f'calls ~/compute_dynamics (random state, all terms) and ~/inverse_dynamics '
                f'({args.points} random points) back to back, each answer checked against '
                'the core (same kernels). Answer time = request sent to response received '
                'here (DDS and this process included). States answered = stamps that came '
                'back on ~/computed_torque. The topic latency is in the section above. '
                f'Load average at the start: {load:.1f}.')
        common.write_section('services', common.section(
            'services', 'Dynamics services beside the state path', table(figures) + '\n\n'
            + note, COMMAND + (f' --points {args.points}' if args.points != 1000 else '')))
    return 0


if __name__ == '__main__':
    sys.exit(main())
