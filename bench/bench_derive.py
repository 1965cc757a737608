"""
Benchmark derivation and start-up: composed vs direct, cold vs warm (issue targets 3, 4).

Derivation (same process, interleaved, best of R rounds; symbolic M, C and G, no
simplification on either side): ``derive_direct(system)`` + ``coriolis()`` vs
``compose_models(system, L, S)`` + ``coriolis()`` with the arm models L, S derived once
before (cached), and vs ``compose(system)`` (from scratch).

Start-up (each in a fresh process): ``build_model(system, cache_dir=...)`` with an empty
cache directory (cold: derive + generate C + compile) and again with the entry present
(warm: verify + load), next to the previous design's start (symengine LLVM ``Lambdify``
of M, G and of the symbolic Christoffel C).

    python bench/bench_derive.py            # full run, updates docs/BENCHMARKS.md
    python bench/bench_derive.py --quick    # smoke test, prints the table only
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

COMMAND = 'python bench/bench_derive.py'
COLD_TARGET = {'case51': 5.0, 'case52': 15.0, 'ur5': 30.0}

_CHILD = r"""
import json, sys, time
start = time.perf_counter()
from serialdyn_ros.core.description import load_system
from serialdyn_ros.core.pipeline import build_model
imported = time.perf_counter()
system = load_system(sys.argv[1])
loaded = time.perf_counter()
if sys.argv[3] == 'old':
    import symengine as se
    from serialdyn_ros.core.pipeline import derive
    from serialdyn_ros.core.model_info import parameter_symbols
    from serialdyn_ros.core.symbolic import flatten
    model = derive(system, 'composed')
    p, _ = parameter_symbols(model)
    q, qd = list(model.q), list(model.qd)
    se.Lambdify(q + p, flatten(model.M) + flatten(model.G), backend='llvm', cse=True)
    se.Lambdify(q + qd + p, flatten(model.coriolis()), backend='llvm', cse=True)
    status, seconds = 'old', {}
else:
    report = build_model(system, cache_dir=sys.argv[2]).report
    status, seconds = report.cache_status, dict(report.seconds)
done = time.perf_counter()
print(json.dumps({'import': imported - start, 'build': done - loaded, 'status': status,
                  'seconds': seconds}))
"""


def _child(path, cache_dir, mode):
    env = dict(os.environ)
    env['PYTHONPATH'] = str(common.ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    start = time.perf_counter()
    out = subprocess.run([sys.executable, '-c', _CHILD, str(path), cache_dir, mode],
                         capture_output=True, text=True, env=env, check=True, timeout=900)
    wall = time.perf_counter() - start
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    doc['wall'] = wall
    return doc


def derivation_rows(names, rounds):
    """Return rows comparing the derivation routes."""
    from serialdyn_ros.core.arm import derive_arm
    from serialdyn_ros.core.clamped_mass import tip_loads
    from serialdyn_ros.core.compose import compose, compose_models
    from serialdyn_ros.core.direct import derive_direct
    from serialdyn_ros.core.symbolic import christoffel

    rows, profile = [], []
    for name in names:
        system, _ = common.load(name)
        label = common.LABELS[name]
        large = derive_arm(system.large_arm, tip_loads(system))
        small = derive_arm(system.small_arm, tip_loads(system))

        def direct():
            start = time.perf_counter()
            model = derive_direct(system)
            model.coriolis()
            return time.perf_counter() - start

        def cached():
            start = time.perf_counter()
            compose_models(system, large, small).coriolis()
            return time.perf_counter() - start

        def scratch():
            start = time.perf_counter()
            compose(system).coriolis()
            return time.perf_counter() - start

        def arm_c():
            start = time.perf_counter()
            christoffel(large.M, large.q, large.qd)
            christoffel(small.M, small.q, small.qd)
            return time.perf_counter() - start

        def direct_c():
            model = derive_direct(system)
            start = time.perf_counter()
            model.coriolis()
            return time.perf_counter() - start

        t_direct, t_cached, t_scratch, t_arm_c, t_direct_c = common.best_of(
            rounds, direct, cached, scratch, arm_c, direct_c)
        rows.append((f'{label}: compose_models from cached arm models (M, C, G)',
                     common.fmt_time(t_cached), f'direct {common.fmt_time(t_direct)}',
                     f'{t_direct / t_cached:.2f}× faster',
                     f'≥ 3×: {common.status(t_direct / t_cached >= 3)}'))
        rows.append((f'{label}: compose from scratch (arms + coupling, M, C, G)',
                     common.fmt_time(t_scratch), f'direct {common.fmt_time(t_direct)}',
                     f'{t_direct / t_scratch:.2f}× faster', 'context'))
        profile.append(
            f'- {label}: direct = {common.fmt_time(t_direct)} of which its Christoffel C '
            f'{common.fmt_time(t_direct_c)}; cached compose = {common.fmt_time(t_cached)} '
            f'(the arms\' own C_L and C_S, {common.fmt_time(t_arm_c)} to derive, the small '
            f'arm\'s mass moments and the large arm\'s mount-frame derivatives are computed '
            f'once per arm model and kept on it, so they are not part of it).')
    return rows, profile


def startup_rows(names):
    """Return rows for cold and warm starts (fresh processes)."""
    rows = []
    for name in names:
        system, path = common.load(name)
        label = common.LABELS[name]
        with tempfile.TemporaryDirectory(prefix='serialdyn-bench-cache-') as tmp:
            cache_dir = os.path.join(tmp, 'cache')
            cold = _child(path, cache_dir, 'new')
            warm = _child(path, cache_dir, 'new')
            old = _child(path, cache_dir, 'old')
        s = cold['seconds']
        parts = ', '.join(f'{k} {v:.2f} s' for k, v in s.items() if k != 'total')
        target = COLD_TARGET[name]
        rows.append((f'{label}: cold start, build_model ({cold["status"]}: {parts})',
                     common.fmt_time(cold['build']),
                     f'old design {common.fmt_time(old["build"])}',
                     f'{cold["build"] / old["build"]:.2f}',
                     f'≤ {target:.0f} s: {common.status(cold["build"] <= target)}'))
        rows.append((f'{label}: warm start, build_model ({warm["status"]})',
                     common.fmt_time(warm['build']),
                     f'cold {common.fmt_time(cold["build"])}',
                     f'{warm["build"] / cold["build"]:.3f}',
                     f'≤ 1 s: {common.status(warm["build"] <= 1.0)}'))
        rows.append((f'{label}: importing the pipeline (fresh process)',
                     common.fmt_time(warm['import']), '-', '-', 'context'))
    return rows


def main(argv=None) -> int:
    """Run the benchmark, print the table and update the docs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--systems', nargs='+', default=['case51', 'case52', 'ur5'],
                        choices=['case51', 'case52', 'ur5'])
    args = parser.parse_args(argv)
    rounds = 2 if args.quick else 7
    names = tuple(args.systems)
    rows, profile = derivation_rows(names, rounds)
    start_names = names[:1] if args.quick else names
    rows += startup_rows(start_names)
    text = common.table(rows)
    print(text)
    print('\n'.join(profile))
    body = (f'{text}\n\nWhere the derivation time goes:\n' + '\n'.join(profile)
            + '\n\n"Old design" is the previous start: symengine LLVM `Lambdify` of M, G and '
            'of the symbolic Christoffel C (no cache).  Cold start = derive + generate C '
            '(with CSE) + compile (gcc); warm = hash-verify + load the cached library.')
    common.publish(args, 'derive', 'Derivation and start-up (targets 3, 4)', body, COMMAND)
    return 0


if __name__ == '__main__':
    sys.exit(main())
