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

Systems: ``case51`` (paper 5.1), ``case52`` (flexible macro_micro, no Pinocchio),
``ur5`` (mobile UR5), ``ur10_ur5`` (UR10 carrying a UR5), ``base_panda`` (the planar base
carrying a Panda), ``ur10_panda``, ``base_ur10``; the URDF chains come from
example-robot-data (``base_link`` -> ``tool0`` for the URs, ``panda_link0`` ->
``panda_link8`` for the Panda, no hand or fingers), the small arm's joints and links
prefixed with ``s_`` so that names stay unique.

:func:`compare` is the function other benchmarks call (``compare(system)`` returns a dict
of figures); :func:`chain_system` builds the URDF chains.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import re
import sys
import tempfile
import time
from typing import Dict, Optional, Sequence

import numpy as np

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

URDF_URIS = {
    'ur5': ('package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf',
            'base_link', 'tool0'),
    'ur10': ('package://example-robot-data/robots/ur_description/urdf/ur10_robot.urdf',
             'base_link', 'tool0'),
    'panda': ('package://example-robot-data/robots/panda_description/urdf/panda.urdf',
              'panda_link0', 'panda_link8'),
}
VEHICLE = {
    'name': 'vehicle',
    'joints': [
        {'name': 'base_x', 'type': 'prismatic', 'axis': [1, 0, 0], 'link': {'name': 'bx'}},
        {'name': 'base_y', 'type': 'prismatic', 'axis': [0, 1, 0], 'link': {'name': 'by'}},
        {'name': 'base_yaw', 'type': 'revolute', 'axis': [0, 0, 1],
         'link': {'name': 'chassis', 'mass': 60.0, 'com': [0, 0, 0],
                  'inertia': {'ixx': 2.6, 'iyy': 5.8, 'izz': 6.8}}}],
    'tip': {'xyz': [0.4, 0, 0], 'rpy': [0, 0, 0]},
}
CHAINS = {'ur10_ur5': ('ur10', 'ur5'), 'base_panda': ('base', 'panda'),
          'ur10_panda': ('ur10', 'panda'), 'base_ur10': ('base', 'ur10')}
LABELS = {'case51': 'case 5.1', 'case52': 'case 5.2 (flexible)', 'ur5': 'mobile UR5',
          'ur10_ur5': 'UR10 + UR5', 'base_panda': 'base + Panda',
          'ur10_panda': 'UR10 + Panda', 'base_ur10': 'base + UR10'}


def _urdf_arm(kind: str, prefix: str, workdir: Path) -> Dict:
    """Return a URDF arm section; with ``prefix`` a renamed copy of the file is written."""
    from serialdyn_ros.core import urdf

    uri, root, tip = URDF_URIS[kind]
    path = urdf.resolve_package_uri(uri)
    if prefix:
        text = Path(path).read_text(encoding='utf-8')
        text = re.sub(r'<(joint|link) name="([^"]+)"', rf'<\1 name="{prefix}\2"', text)
        text = re.sub(r' link="([^"]+)"', rf' link="{prefix}\1"', text)
        path = workdir / f'{prefix}{kind}.urdf'
        path.write_text(text, encoding='utf-8')
        root, tip = prefix + root, prefix + tip
    return {'name': f'{prefix}{kind}', 'urdf': str(path), 'root_link': root, 'tip_link': tip}


def chain_system(name: str, workdir: Optional[str] = None):
    """Return the system ``name`` of :data:`CHAINS` (a large arm carrying a small one)."""
    from serialdyn_ros.core import description, urdf

    large, small = CHAINS[name]
    work = Path(workdir or tempfile.mkdtemp(prefix='serialdyn-chains-'))
    arms = []
    for kind, prefix in ((large, ''), (small, 's_')):
        arms.append(dict(VEHICLE) if kind == 'base' else _urdf_arm(kind, prefix, work))
    doc = {'name': name, 'gravity': [0, 0, -9.81], 'parameters': {},
           'large_arm': arms[0], 'small_arm': arms[1]}
    return description.system_from_document(urdf.expand_urdf_arms(doc, str(work)))


def load_system(name: str):
    """Return an embedded-config system (``case51``, ``case52``, ``ur5``) or a chain."""
    if name in CHAINS:
        return chain_system(name)
    return common.load(name)[0]


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def compare(system, states: int = 200, rounds: int = 5, seed: int = 0,
            pinocchio: bool = True) -> Dict[str, object]:
    """
    Return the figures of both routes (and Pinocchio) for ``system``.

    Keys: ``size``, ``build_seconds`` (per route: derive, generate, compile, total),
    ``per_state`` (seconds per state: ``expanded``, ``composed``, ``pinocchio`` when rigid),
    ``agreement`` (largest relative difference, composed vs expanded and vs Pinocchio).
    """
    from serialdyn_ros.core.pipeline import build_model
    from serialdyn_ros.core.route_choice import time_per_state

    models, build = {}, {}
    for route in ('composed', 'expanded'):
        start = time.perf_counter()
        model, report = build_model(system, cache_dir=None, backend='c', route=route)
        build[route] = dict(report.seconds, total=time.perf_counter() - start)
        models[route] = model
    n = models['composed'].size
    rng = np.random.default_rng(seed)
    batch = rng.normal(size=(states, 3, n)) * 0.5
    agreement = {'composed_vs_expanded': 0.0}
    for q, qd, qdd in batch[:20]:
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


def rows(names: Sequence[str], quick: bool) -> list:
    """Return the table rows of the systems ``names``."""
    out = []
    for name in names:
        figures = compare(load_system(name), states=30 if quick else 200,
                          rounds=2 if quick else 5)
        per, build = figures['per_state'], figures['build_seconds']
        pin_time = per.get('pinocchio')

        def ratio(route: str) -> str:
            return f'{per[route] / pin_time:.2f}' if pin_time else '-'
        agree = figures['agreement']
        out.append((LABELS.get(name, name), figures['size'],
                    f"{per['expanded'] * 1e6:.2f}", f"{per['composed'] * 1e6:.2f}",
                    f'{pin_time * 1e6:.2f}' if pin_time else '-',
                    ratio('expanded'), ratio('composed'),
                    f"{build['expanded']['total']:.1f}", f"{build['composed']['total']:.1f}",
                    f"{agree['composed_vs_expanded']:.1e}",
                    f"{agree.get('composed_vs_pinocchio', float('nan')):.1e}"))
        print(out[-1], flush=True)
    return out


HEADER = ('system', 'N', 'expanded [us]', 'composed [us]', 'Pinocchio MCG [us]',
          'expanded / Pinocchio', 'composed / Pinocchio', 'cold build expanded [s]',
          'cold build composed [s]', 'composed vs expanded', 'composed vs Pinocchio')


def main(argv=None) -> int:
    """Measure and write the section ``composed`` of docs/BENCHMARKS.md."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--systems', default='case51,case52,ur5,ur10_ur5',
                        help='comma-separated: case51, case52, ur5, ' + ', '.join(CHAINS))
    args = parser.parse_args(argv)
    names = [s for s in args.systems.split(',') if s]
    table = common.table(rows(names, args.quick), HEADER)
    load = os.getloadavg()
    body = (table + f'\n\nPer state: `evaluate(q, qd, qdd, out=)` (M, C, G, K q, tau), '
            f'Pinocchio: crba + computeCoriolisMatrix + computeGeneralizedGravity; cold '
            f'build: derive + generate + compile without cache (-O2 unless the build fell '
            f'back).  Load average {load[0]:.1f} / {load[1]:.1f}.')
    print(body)
    common.publish(args, 'composed', 'Evaluation routes: expanded vs composed at evaluation '
                   'time', body, 'python -m bench.bench_composed --systems ' + args.systems)
    return 0


if __name__ == '__main__':
    sys.exit(main())
