r"""
Compare the two evaluation routes of a composed model with each other and with Pinocchio.

    python -m bench.bench_composed [--quick] [--output FILE] [--systems case51,ur5,...]

For each system, in one process: the cold build time of each route (derive + generate +
compile, no cache), then the per-state time of ``evaluate(q, qd, qdd, out=)`` by the
``expanded`` route (the closed form of the whole chain), by the ``composed`` route (each
arm's own kernel, the coupling assembled at evaluation time,
:mod:`serialdyn_ros.core.compose_numeric`) and of Pinocchio's
``crba + computeCoriolisMatrix + computeGeneralizedGravity`` on the same states,
interleaved in rounds, each side's best round kept.  Agreement is checked first (relative
to the largest entry): composed against expanded, and against Pinocchio for rigid systems.

Systems: ``case52`` (flexible macro_micro, no Pinocchio) and every name of
:data:`bench.scale_systems.SYSTEMS` (``case51``, ``mobile_ur5``, ``ur10_ur5``,
``base_panda``, ... built from example-robot-data with the conventions documented there).

:func:`compare` is the function other benchmarks call (``compare(system)`` returns a dict
of figures).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Dict, Sequence

import numpy as np

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

LABELS = {'case52': 'case 5.2 (flexible)'}


def load_system(name: str):
    """Return ``case52`` (macro_micro) or a system of :data:`bench.scale_systems.SYSTEMS`."""
    from bench import scale_systems

    if name == 'case52':
        return common.load('case52')[0]
    return scale_systems.load(name)


def label(name: str) -> str:
    """Return the table label of a system."""
    from bench import scale_systems

    return LABELS.get(name) or scale_systems.SYSTEMS.get(name, (name,))[0]


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def compare(system, states: int = 200, rounds: int = 5, seed: int = 0,
            pinocchio: bool = True,
            routes: Sequence[str] = ('composed', 'expanded')) -> Dict[str, object]:
    """
    Return the figures of both routes (and Pinocchio) for ``system``.

    Keys: ``size``, ``build_seconds`` (per route: derive, generate, compile, total),
    ``per_state`` (seconds per state: ``expanded``, ``composed``, ``pinocchio`` when rigid),
    ``agreement`` (largest relative difference, composed vs expanded and vs Pinocchio).
    ``routes`` may leave out ``expanded`` (a long cold build), never ``composed``.
    """
    from serialdyn_ros.core.pipeline import build_model
    from serialdyn_ros.core.route_choice import time_per_state

    models, build = {}, {}
    for route in routes:
        start = time.perf_counter()
        model, report = build_model(system, cache_dir=None, backend='c', route=route)
        build[route] = dict(report.seconds, total=time.perf_counter() - start,
                            optimisation=report.optimisation)
        models[route] = model
    n = models['composed'].size
    rng = np.random.default_rng(seed)
    batch = rng.normal(size=(states, 3, n)) * 0.5
    agreement = {'composed_vs_expanded': 0.0 if 'expanded' in models else float('nan')}
    for q, qd, qdd in batch[:20] if 'expanded' in models else ():
        a, b = (models[r].evaluate(q, qd, qdd) for r in ('composed', 'expanded'))
        for term in ('M', 'C', 'G', 'tau'):
            agreement['composed_vs_expanded'] = max(agreement['composed_vs_expanded'],
                                                    _relative(getattr(a, term),
                                                              getattr(b, term)))
    timers = {route: (lambda m=m: time_per_state(m, batch)) for route, m in models.items()}
    if pinocchio:
        reference = _pinocchio_timer(system, models['composed'], batch, agreement)
        if reference is not None:
            timers['pinocchio'] = reference
    best = {name: float('inf') for name in timers}
    for _ in range(rounds):
        for name, timer in timers.items():
            best[name] = min(best[name], timer())
    return {'size': n, 'build_seconds': build, 'per_state': best, 'agreement': agreement}


def _pinocchio_timer(system, model, batch, agreement):
    """Return a per-state timer of Pinocchio's MCG (checking agreement first), or None."""
    try:
        import pinocchio as pin
        from bench.pin_reference import pinocchio_model, terms
        pmodel, pdata = pinocchio_model(system)
    except (ImportError, ValueError):
        return None
    if pmodel.nq != model.size:
        return None
    worst = 0.0
    for q, qd, _ in batch[:20]:
        M, C, G = terms(pmodel, pdata, q, qd)
        ours = model.evaluate(q, qd)
        worst = max(worst, _relative(ours.M, M), _relative(ours.C, C), _relative(ours.G, G))
    agreement['composed_vs_pinocchio'] = worst

    def run() -> float:
        start = time.perf_counter()
        for q, qd, _ in batch:
            pin.crba(pmodel, pdata, q)
            pin.computeCoriolisMatrix(pmodel, pdata, q, qd)
            pin.computeGeneralizedGravity(pmodel, pdata, q)
        return (time.perf_counter() - start) / len(batch)
    return run


def rows(names: Sequence[str], quick: bool, composed_only: Sequence[str] = ()) -> list:
    """Return the table rows of the systems ``names`` (``composed_only``: no expanded)."""
    out = []
    for name in names:
        routes = ('composed',) if name in composed_only else ('composed', 'expanded')
        figures = compare(load_system(name), states=30 if quick else 200,
                          rounds=2 if quick else 5, routes=routes)
        per, build = figures['per_state'], figures['build_seconds']
        pin_time = per.get('pinocchio')

        def ratio(route: str) -> str:
            return f'{per[route] / pin_time:.2f}' if pin_time and route in per else '-'
        agree = figures['agreement']
        out.append((label(name), figures['size'],
                    _us(per, 'expanded'), _us(per, 'composed'),
                    f'{pin_time * 1e6:.2f}' if pin_time else '-',
                    ratio('expanded'), ratio('composed'),
                    _build_text(build.get('expanded')), _build_text(build['composed']),
                    _agreement(agree, 'composed_vs_expanded'),
                    _agreement(agree, 'composed_vs_pinocchio')))
        print(out[-1], flush=True)
    return out


def _us(per: Dict[str, float], route: str) -> str:
    return f'{per[route] * 1e6:.2f}' if route in per else 'not built'


def _agreement(agree: Dict[str, float], key: str) -> str:
    value = agree.get(key, float('nan'))
    return '-' if value != value else f'{value:.1e}'


def _build_text(build) -> str:
    if build is None:
        return 'not built'
    text = f"{build['total']:.1f}"
    level = build.get('optimisation')
    return text if level in ('', '-O2') else f'{text} ({level})'


HEADER = ('system', 'N', 'expanded [us]', 'composed [us]', 'Pinocchio MCG [us]',
          'expanded / Pinocchio', 'composed / Pinocchio', 'cold build expanded [s]',
          'cold build composed [s]', 'composed vs expanded', 'composed vs Pinocchio')


def main(argv=None) -> int:
    """Measure and write the section ``composed`` of docs/BENCHMARKS.md."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--systems', default='case51,case52,mobile_ur5,ur10_ur5',
                        help='comma-separated: case52 or names of bench/scale_systems.py')
    parser.add_argument('--composed-only', default='',
                        help='comma-separated systems whose expanded route is not built')
    args = parser.parse_args(argv)
    names = [s for s in args.systems.split(',') if s]
    table = common.table(rows(names, args.quick, args.composed_only.split(',')), HEADER)
    load = os.getloadavg()
    body = (table + f'\n\nPer state: `evaluate(q, qd, qdd, out=)` (M, C, G, K q, tau), '
            f'Pinocchio: crba + computeCoriolisMatrix + computeGeneralizedGravity; cold '
            f'build: derive + generate + compile without cache (-O2 unless the build fell '
            f'back).  Load average {load[0]:.1f} / {load[1]:.1f}.')
    print(body)
    common.publish(args, 'composed', 'Evaluation routes: expanded vs composed at evaluation '
                   'time', body, 'python -m bench.bench_composed --systems ' + args.systems
                   + (f' --composed-only {args.composed_only}' if args.composed_only else ''))
    return 0


if __name__ == '__main__':
    sys.exit(main())
