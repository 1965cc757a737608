"""
Measure what each optimisation level costs: compile time against per-state time (issue 15.3).

For each system the C source is generated once, then compiled at ``-O0``, ``-O1`` and
``-O2`` (the same translation units, :data:`~serialdyn_ros.core.compiler.JOBS` at a time);
each library is loaded, checked against the ``-O2`` one and timed on ``evaluate(out=)``
(M, C, G, K q, tau at one state) next to Pinocchio's crba + computeCoriolisMatrix +
computeGeneralizedGravity, interleaved in rounds.  The load average is printed next to the
figures.  This is what decides :data:`~serialdyn_ros.core.compiler.LADDER`.

    nice -n 10 python -m bench.bench_opt_levels --systems panda base_panda ur10_ur5
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time

import numpy as np

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common, scale_systems  # noqa: E402
from bench.bench_scale import pin_timers  # noqa: E402

COMMAND = 'nice -n 10 python -m bench.bench_opt_levels'
LEVELS = ('-O0', '-O1', '-O2')


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(name: str, rounds: int = 31, calls: int = 500, limit: float = 1800.0):
    """Return {level: (compile wall s, compile CPU s, per-state s)} and Pinocchio's s."""
    from serialdyn_ros.core import codegen, compiler, pipeline
    from serialdyn_ros.core.backends import c, load_compiled
    from serialdyn_ros.core.evaluate import NumericModel
    from serialdyn_ros.core.model_info import model_info, parameter_symbols

    system = scale_systems.load(name)
    symbolic = pipeline.symbolic_model(system)
    params, constants = parameter_symbols(symbolic)
    info = model_info(symbolic, params)
    source = codegen.generate(symbolic, params, constants)
    out = {}
    models = {}
    compiler.COMPILE_TIMEOUT = limit
    with tempfile.TemporaryDirectory(dir=c.private_dir()) as tmp:
        for level in LEVELS:
            target = os.path.join(tmp, f'm{level}.so')
            cpu, wall = _children_cpu(), time.perf_counter()
            compiler.compile_source(source.text, target, levels=(level,))
            wall, cpu = time.perf_counter() - wall, _children_cpu() - cpu
            with open(target, 'rb') as handle:
                models[level] = NumericModel(load_compiled(handle.read(), info), info, system)
            out[level] = [wall, cpu, None]
            print(f'{name} {level}: compile {wall:.1f} s wall, {cpu:.1f} s CPU '
                  f'(load {os.getloadavg()[0]:.1f})', flush=True)
    n = models['-O2'].size
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-1.5, 1.5, n), rng.normal(size=n), rng.normal(size=n)
    ref = models['-O2'].evaluate(q, qd, qdd)
    for level, model in models.items():
        got = model.evaluate(q, qd, qdd)
        np.testing.assert_allclose(got.tau, ref.tau, rtol=1e-10, atol=1e-10)
    mcg, _ = pin_timers(system, q, qd, qdd)
    datas = {k: m.create_data() for k, m in models.items()}
    timers = [common.per_call(mcg, calls)] + [
        common.per_call(lambda m=m, d=datas[k]: m.evaluate(q, qd, qdd, out=d), calls)
        for k, m in models.items()]
    best = common.best_of(rounds, *timers)
    for level, t in zip(models, best[1:]):
        out[level][2] = t
        print(f'{name} {level}: {t * 1e6:.2f} µs per state, Pinocchio MCG '
              f'{best[0] * 1e6:.2f} µs', flush=True)
    return out, best[0], n


def main(argv=None) -> int:
    """Measure, print the table and write the docs section."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--systems', nargs='+', default=['panda', 'base_panda', 'ur10_ur5'],
                        choices=list(scale_systems.SYSTEMS))
    args = parser.parse_args(argv)
    rows = []
    loads = [os.getloadavg()]
    for name in args.systems:
        figures, pin, n = measure(name, rounds=5 if args.quick else 31,
                                  calls=100 if args.quick else 500)
        loads.append(os.getloadavg())
        label = f'{scale_systems.SYSTEMS[name][0]} ({n} DOF)'
        for level in LEVELS:
            wall, cpu, t = figures[level]
            o2 = figures['-O2']
            rows.append((f'{label}: {level}', f'{wall:.1f} s ({cpu:.1f} s CPU)',
                         f'{common.fmt_time(t)} ({t / o2[2]:.2f}× -O2)',
                         f'{t / pin:.2f}', f'{loads[-1][0]:.1f}'))
    header = ('system: level', 'compile, wall (CPU)', 'per state `evaluate(out=)`',
              'ratio to Pinocchio MCG', 'load (1 min)')
    text = common.table(rows, header)
    print(text)
    body = (f'{text}\n\nOne generated source per system compiled at each level '
            '(three translation units, two compiler processes at a time), run niced '
            '(`nice -n 10`) on the shared machine; CPU = the compilers\' user + system '
            'time.  Pinocchio MCG = crba + computeCoriolisMatrix + '
            'computeGeneralizedGravity in the same process, interleaved in rounds.')
    common.publish(args, 'opt_levels', 'Optimisation levels: compile time against speed '
                   '(issue 15.3)', body, COMMAND + ' --systems ' + ' '.join(args.systems))
    return 0


if __name__ == '__main__':
    sys.exit(main())
