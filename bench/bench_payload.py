"""
Benchmark payload identification on the closed-loop demo (case 5.1, ``--payload-error``).

The installed ``demo`` runs in lockstep for ``--duration`` simulated seconds each (isolated
ROS environment, private model cache):

==============  =================================================================
run             what
==============  =================================================================
exact           the reference: the model knows the plant (a copy of the description
                whose last small-arm link has the plant's mass)
estimate        ``--payload-error 0.5 --estimate --mcap``: the plant 50 % heavier
                than the model, payload_estimator applied half-way
noisy estimate  the same with ``--noise 1e-4`` (rad, on the published positions)
==============  =================================================================

Reported against the targets of issue #14: ``serialdyn identify`` on the two recordings
(the plant is 50 % heavier than the description all along; ``--effort-delay`` half a
period, since the lockstep loop's efforts are those held over the period before each state)
recovers the mass and mass times centre of mass within 1 % (noise-free) and 5 % (noise);
the estimator is within 1 % (5 % with noise) within 10 s of its first update; the tracking
RMS after applying (from 2 s after the first application, see
``serialdyn_ros.ros.demo_payload.SETTLE``) is within 2x of the exact run over the same
span, worst joint.  Before applying, the estimate run is the "model 50 % light" run.

    python bench/bench_payload.py                  # 20 s runs, updates docs/BENCHMARKS.md
    python bench/bench_payload.py --quick          # 4 s, no recordings, prints
    python bench/bench_payload.py --keep DIR       # keeps the recordings and summaries
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
from typing import Any, Dict, List, Optional, Sequence

import yaml

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

COMMAND = 'python bench/bench_payload.py'
ERROR = 0.5
NOISE = 1e-4
RATE = 1000.0


def exact_description(work: Path) -> Path:
    """Write the default description with the plant's payload mass; return its path."""
    from serialdyn_ros.core.description import load_system
    from serialdyn_ros.ros.demo_payload import payload_of
    source = common.CONFIG / 'mobile_manipulator.yaml'
    payload = payload_of(load_system(str(source)), ERROR)
    document = yaml.safe_load(source.read_text())
    document['parameters'][payload.mass] = payload.plant[payload.mass]
    path = work / 'exact.yaml'
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def warm_cache(cache_dir: Path, descriptions: Sequence[Path]) -> None:
    """Build the runs' models into the private cache before the nodes start."""
    from serialdyn_ros.core.description import load_system
    from serialdyn_ros.core.pipeline import build_model
    for path in descriptions:
        build_model(load_system(str(path)), cache_dir=str(cache_dir))


def run_demo(demo: Path, env: Dict[str, str], work: Path, name: str, options: List[str],
             duration: float) -> Dict[str, Any]:
    """Run the demo once; return its JSON summary with the tracking record's samples."""
    summary, record = work / f'{name}.json', work / f'{name}.tracking.json'
    # the wall limit is a hang guard: on a loaded machine the lockstep loop runs slower
    args = [str(demo), '--duration', str(duration), '--rate', str(RATE), '--wall-limit',
            str(60.0 * duration + 300.0), '--json', str(summary), '--record-tracking',
            str(record), *options]
    # cwd: not the repository, whose serialdyn_ros/ a child started with -m would import
    result = subprocess.run(args, env=env, capture_output=True, text=True, cwd=str(work),
                            timeout=600 + 60 * duration, check=False)
    if not summary.is_file() or not record.is_file():
        raise RuntimeError(f'demo run {name!r} failed ({result.returncode}): '
                           f'{(result.stdout + result.stderr)[-3000:]}')
    figures = json.loads(summary.read_text())
    figures['exit_code'] = result.returncode
    figures['record'] = json.loads(record.read_text())
    figures['output'] = result.stdout
    return figures


def span_rms(figures: Dict[str, Any], start: float, end: float) -> List[float]:
    """Return the tracking RMS per joint over [start, end) s of tracking."""
    import numpy as np
    record = figures['record']
    t = np.asarray(record['time'])
    keep = (t >= start) & (t < end)
    error = np.asarray(record['measured'])[keep] - np.asarray(record['desired'])[keep]
    return [float(v) for v in np.sqrt(np.mean(error ** 2, axis=0))]


def identify(mcap: Path, parameters: Sequence[str], env: Dict[str, str]) -> Dict[str, Any]:
    """Run ``serialdyn identify`` on a recording; return its JSON output."""
    command = [sys.executable, '-m', 'serialdyn_ros', 'identify', 'mobile_manipulator',
               '--input', str(mcap), '--parameters', ','.join(parameters),
               '--effort-delay', repr(0.5 / RATE), '--format', 'json']
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900,
                            cwd=str(mcap.parent), check=False)
    if result.returncode:
        raise RuntimeError(f'identify failed: {result.stderr.strip()[-500:]}')
    return json.loads(result.stdout)


def _percent(value: float) -> str:
    return f'{value:+.4%}'


def rows(runs: Dict[str, Dict[str, Any]], found: Dict[str, Dict[str, Any]]):
    """Return the summary table's rows and the per-joint table's text."""
    table: List[tuple] = []
    for name, label, bound in (('estimate', 'noise-free', 0.01),
                               ('noisy estimate', f'noise {NOISE:g} rad', 0.05)):
        if name not in found:
            continue
        base = {b['name']: b['estimate'] for b in found[name]['base_parameters']}
        targets = runs['estimate']['payload']['targets']
        worst = max(abs(base[k] / v - 1.0) for k, v in targets.items())
        text = ', '.join(f'{k} {base[k]:.6g}' for k in targets)
        table.append((f'serialdyn identify on the 20 s recording, {label}: {text}',
                      f'{worst:.2e}', ', '.join(f'{k} {v:g}' for k, v in targets.items()),
                      'worst relative error', f'≤ {bound:.0%}: {common.status(worst <= bound)}'))
    for name, label, bound in (('estimate', 'noise-free', 0.01),
                               ('noisy estimate', f'noise {NOISE:g} rad', 0.05)):
        if name not in runs:
            continue
        payload = runs[name]['payload']
        since = payload.get('convergence', {}).get('since_first_update')
        errors = payload.get('final_error', {})
        worst = max(abs(v) for v in errors.values()) if errors else math.inf
        table.append((f'payload_estimator, {label}: time from its first update to within '
                      f'1 % for good (tracking time {payload["first_update"]:.2f} s at the '
                      'first update)',
                      '-' if since is None else f'{since:.2f} s', 'demo time 10 s',
                      '-' if since is None else f'{since / 10.0:.3f}',
                      f'≤ 10 s: {common.status(since is not None and since <= 10.0)}'))
        table.append((f'payload_estimator, {label}: final estimate ' + ', '.join(
            f'{k} {payload["final"][k]:.6g}' for k in payload['targets']),
            f'{worst:.2e}', 'the plant', 'worst relative error',
            f'≤ {bound:.0%}: {common.status(worst <= bound)}'))
    joints = list(runs['exact']['rms'])
    estimate = runs['estimate']['payload']
    start = estimate['spans']['after'][0]
    end = runs['estimate']['duration']
    before_end = estimate['spans']['before'][1]
    per_joint = [('exact model', runs['exact']), ('estimate', runs['estimate'])]
    ratios = []
    lines = ['| run | span | ' + ' | '.join(joints) + ' |',
             '|' + '---|' * (2 + len(joints))]
    for label, figures in per_joint:
        if figures is None:
            continue
        for span, (a, b) in (('before', (0.0, before_end)), ('after', (start, end))):
            rms = span_rms(figures, a, b)
            lines.append(f'| {label} | {span} ({a:.1f} to {b:.1f} s) | '
                         + ' | '.join(f'{v * 1e3:.3g}' for v in rms) + ' |')
            if label == 'estimate' and span == 'after':
                exact = span_rms(runs['exact'], a, b)
                ratios = [r / e for r, e in zip(rms, exact)]
    worst = int(max(range(len(ratios)), key=lambda k: ratios[k]))
    unit = 'm' + runs['exact']['record']['units'][worst]
    table.append((f'tracking RMS with the estimate applied ({start:.1f} to {end:.1f} s), '
                  f'worst joint ({joints[worst]}) against the exact model over the same span',
                  f'{span_rms(runs["estimate"], start, end)[worst] * 1e3:.3g} {unit}',
                  f'{span_rms(runs["exact"], start, end)[worst] * 1e3:.3g} {unit}',
                  f'{ratios[worst]:.2f}', f'≤ 2: {common.status(ratios[worst] <= 2.0)}'))
    return table, '\n'.join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the benchmark, print the tables and update the docs."""
    from bench.bench_node_latency import installed_node, isolated_env
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated seconds per run (20; 4 with --quick)')
    parser.add_argument('--keep', metavar='DIR', default=None,
                        help='keep the runs (summaries, tracking records, recordings) in DIR')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID of the runs (default: one derived from the pid)')
    args = parser.parse_args(argv)
    node = installed_node()
    if node is None:
        print('SKIP: the package is not built (no installed demo); run scripts/setup')
        return 0
    duration = args.duration or (4.0 if args.quick else 20.0)
    work = Path(args.keep) if args.keep else Path(
        tempfile.mkdtemp(prefix='serialdyn-bench-payload-'))
    work.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()[0]
    demo = node.parent / 'demo'
    try:
        env = isolated_env(str(work / 'ros_log'))
        if args.domain_id is not None:
            env['ROS_DOMAIN_ID'] = str(args.domain_id)
        env['XDG_CACHE_HOME'] = str(work / 'xdg')
        env['PYTHONUNBUFFERED'] = '1'
        exact = exact_description(work)
        warm_cache(work / 'xdg' / 'serialdyn_ros', [common.CONFIG / 'mobile_manipulator.yaml',
                                                   exact])
        error = ['--payload-error', str(ERROR)]
        noise = ['--noise', str(NOISE)]
        record = [] if args.quick else ['--mcap-no-terms']
        plan = [('exact', ['--config', str(exact)]),
                ('estimate', [*error, '--estimate', *record]),
                ('noisy estimate', [*error, *noise, '--estimate', *record])]
        runs = {}
        for name, options in plan:
            if record and name != 'exact':
                options += ['--mcap', str(work / f'{name.replace(" ", "-")}.mcap')]
            runs[name] = run_demo(demo, env, work, name.replace(' ', '-'), options, duration)
            print(f'{name}: {runs[name]["duration"]:.1f} s simulated in '
                  f'{runs[name]["wall_seconds"]:.0f} s', flush=True)
        payload = runs['estimate']['payload']
        chosen = list(payload['model'])
        found = {name: identify(work / f'{name.replace(" ", "-")}.mcap', chosen, env)
                 for name in ('estimate', 'noisy estimate') if record}
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    load = f'load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after the runs'
    table, per_joint = rows(runs, found)
    text = common.table(table)
    print(text)
    print(per_joint)
    print(load)
    body = (f'{text}\n\nTracking RMS per joint (mm for base_x, base_y; mrad for the '
            f'others), {duration:g} s lockstep runs at {RATE:g} Hz, plant {ERROR:.0%} '
            'heavier on the last small-arm link than the model (exact: the model knows '
            'it); "before" and "after" are the spans of the estimate run (before the first '
            'application; from 2 s after it):\n\n'
            f'{per_joint}\n\nMeasured with a {load}.  The lockstep loop is deterministic '
            'up to the moment the estimator\'s values arrive, so the figures hardly depend '
            'on the load.')
    common.publish(args, 'payload', 'Payload identification on the demo', body, COMMAND)
    return 0


if __name__ == '__main__':
    sys.exit(main())
