"""
Benchmark the closed-loop demo's throughput: how many states per second the loop handles.

The installed ``demo`` runs (isolated ROS environment, private model cache) first in
lockstep, then free-running (``--realtime``), each for ``--duration`` simulated seconds at
the simulator's ``--rate``; this script reads the demo's ``--json`` summary.  Reported:

- free-running: the states tracked per second of wall time at the monitor and the dynamics
  node's updates per second while tracking, against the simulator's rate (the reference:
  a loop that keeps up handles every state), and whether its worst RMS error stays within
  :data:`FREE_RUNNING_BOUND`;
- lockstep: wall seconds per simulated second (the reference: 1, real time) and, when
  mcap-ros2-support is installed (the run then adds ``--mcap`` and ``--record-tracking``),
  the share of the simulator's steps in the tracked span whose ``joint_states`` the
  best-effort recorder kept (the reference: every step).

test/test_demo.py checks that the same runs converge (RMS bounds); it asserts no rate,
since the figures depend on the machine's load.

    python bench/bench_demo.py              # 10 s each, updates docs/BENCHMARKS.md
    python bench/bench_demo.py --quick      # 2 s free-running only, prints the table
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import shutil
import struct
import subprocess
import sys
import tempfile
from typing import Any, Dict, List

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

COMMAND = 'python bench/bench_demo.py'
#: The RMS bound (rad or m) of the free-running loop that test/test_demo.py used to assert.
FREE_RUNNING_BOUND = 0.2


def mcap_available() -> bool:
    """Return True if the demo can record MCAP files here."""
    try:
        import mcap  # noqa: F401
        import mcap_ros2  # noqa: F401
    except ImportError:
        return False
    return True


def recorded_steps(mcap_file: Path, record_file: Path, rate: float) -> Dict[str, int]:
    """Return the simulator steps of the tracked span and how many the MCAP file holds."""
    from mcap.reader import make_reader

    record = json.loads(record_file.read_text())
    origin, end = record['stamp_origin'], record['stamp_origin'] + record['time'][-1]
    seen = set()
    with open(mcap_file, 'rb') as stream:
        for _, _, message in make_reader(stream).iter_messages(topics=['/joint_states']):
            # raw CDR: a 4-byte encapsulation header, then header.stamp (int32, uint32)
            sec, nanosec = struct.unpack_from('<iI', message.data, 4)
            stamp = sec + nanosec * 1e-9
            if origin - 1e-6 <= stamp <= end + 1e-6:
                seen.add(round(stamp * rate))
    return {'steps': int(round((end - origin) * rate)) + 1, 'recorded': len(seen)}


def run_demo(demo: Path, env: Dict[str, str], work: Path, config: str, duration: float,
             rate: float, realtime: bool) -> Dict[str, Any]:
    """Run the installed demo once and return its JSON summary (and MCAP figures)."""
    name = f'{config}-{"realtime" if realtime else "lockstep"}'
    summary = work / f'{name}.json'
    args = [str(demo), '--config', config, '--duration', str(duration), '--rate', str(rate),
            '--json', str(summary)] + (['--realtime'] if realtime else [])
    record = not realtime and mcap_available()
    if record:
        args += ['--mcap', str(work / f'{name}.mcap'),
                 '--record-tracking', str(work / f'{name}.tracking.json')]
    result = subprocess.run(args, env=env, capture_output=True, text=True,
                            timeout=120 + 10 * duration, check=False)
    if not summary.is_file():
        errors = [line for line in (result.stdout + result.stderr).splitlines()
                  if 'error' in line.lower() or 'FATAL' in line]
        return {'config': config, 'failed': result.returncode,
                'reason': errors[-1] if errors else f'exit code {result.returncode}'}
    figures = json.loads(summary.read_text())
    figures['exit_code'] = result.returncode      # 3: the demo stopped a diverging loop
    if record:
        figures['mcap'] = recorded_steps(work / f'{name}.mcap',
                                         work / f'{name}.tracking.json', rate)
    return figures


def rows(summaries: List[Dict[str, Any]], rate: float):
    """Return the table rows of the demo runs."""
    result = []
    for realtime, summary in summaries:
        if 'failed' in summary:
            mode = 'free-running' if realtime else 'lockstep'
            reason = summary['reason'].replace('|', '/')[:200]
            result.append((f'{summary["config"]}, {mode}: the run failed ({reason})',
                           'failed', f'simulator {rate:.0f} Hz', '-', 'context'))
            continue
        label = f'{summary["config"]}, {summary["duration"]:.1f} s simulated'
        if summary.get('exit_code'):
            label += f' (demo exit code {summary["exit_code"]})'
        worst = max(summary['rms'].values())
        if realtime:
            monitor = summary['monitor_rate_hz']
            result.append((f'{label}, free-running: states tracked per wall second '
                           f'(worst RMS {worst:.3g})', f'{monitor:.0f} Hz',
                           f'simulator {rate:.0f} Hz', f'{monitor / rate:.3f}',
                           f'RMS ≤ {FREE_RUNNING_BOUND:g}: '
                           f'{common.status(worst <= FREE_RUNNING_BOUND)}'))
            updates = summary.get('update_rate_hz')
            if updates is not None:
                result.append((f'{label}, free-running: dynamics_node updates per wall '
                               'second', f'{updates:.0f} Hz', f'simulator {rate:.0f} Hz',
                               f'{updates / rate:.3f}', 'context'))
        else:
            per_second = summary['wall_seconds'] / max(summary['duration'], 1e-9)
            result.append((f'{label}, lockstep: wall seconds per simulated second '
                           f'(worst RMS {worst:.3g})', f'{per_second:.2f} s',
                           'real time 1 s', f'{per_second:.2f}', 'context'))
            if 'mcap' in summary:
                kept, steps = summary['mcap']['recorded'], summary['mcap']['steps']
                result.append((f'{label}, lockstep with --mcap: joint_states steps of the '
                               'tracked span kept by the best-effort recorder',
                               f'{kept}', f'simulator steps {steps}',
                               f'{kept / steps:.3f}', 'context'))
    return result


def main(argv=None) -> int:
    """Run the benchmark, print the table and update the docs."""
    from bench.bench_node_latency import installed_node, isolated_env
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--config', default='mobile_manipulator',
                        help='embedded configuration (default mobile_manipulator)')
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated seconds per run (10; 2 with --quick)')
    parser.add_argument('--rate', type=float, default=1000.0,
                        help="the simulator's joint_states rate in Hz (1000)")
    args = parser.parse_args(argv)
    node = installed_node()
    if node is None:
        print('SKIP: the package is not built (no installed demo); run scripts/setup')
        return 0
    duration = args.duration or (2.0 if args.quick else 10.0)
    modes = (True,) if args.quick else (False, True)
    work = Path(tempfile.mkdtemp(prefix='serialdyn-bench-demo-'))
    load_before = os.getloadavg()[0]
    try:
        env = isolated_env(str(work / 'ros_log'))
        env['XDG_CACHE_HOME'] = str(work / 'xdg')
        env['PYTHONUNBUFFERED'] = '1'
        summaries = [(realtime, run_demo(node.parent / 'demo', env, work, args.config,
                                         duration, args.rate, realtime))
                     for realtime in modes]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load = f'load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after the runs'
    text = common.table(rows(summaries, args.rate))
    print(text)
    print(load)
    body = (f'{text}\n\nMeasured with a {load} (the figures depend on it).  The '
            'free-running loop is four Python processes (simulator, dynamics node, reference '
            'node, monitor) on the machine\'s cores: on a loaded 2-core machine it handles a '
            'fraction of the 1 kHz stream (and may lose track), which is why '
            'test/test_demo.py asserts only that it converges, in lockstep tightly.')
    common.publish(args, 'demo', 'Closed-loop demo throughput', body, COMMAND)
    return 0


if __name__ == '__main__':
    sys.exit(main())
