r"""
Benchmark the recursive route (#15 item 2) against Pinocchio, per state and cold build.

For each system: build by the recursive route (no cache: derive nothing, generate the
straight-line C of :mod:`serialdyn_ros.core.recursive`, compile), check it against
Pinocchio (:mod:`bench.pin_reference`, the same description) at a random state, then time
``NumericModel.evaluate(q, qd, qdd, out=data)`` (M, C, G, K q, tau in one kernel call)
against Pinocchio's ``crba + computeCoriolisMatrix + computeGeneralizedGravity``,
interleaved rounds, best round each (:func:`bench.common.best_of`).

The chains come from example-robot-data's URDFs (``panda``: ``panda_link0`` to
``panda_hand_tcp``, hand and TCP merged into link 7, fingers off the chain; ``ur5``,
``ur10``: ``base_link`` to ``tool0``); each arm's names get a prefix (``a_``, ``b_``, ...)
so that two copies can share a system; an arm made of two robots mounts the second's
``base_link`` on the first's tip through a massless fixed joint.

==================  ===  ============================================================
System              N    Chain
==================  ===  ============================================================
``panda``           7    the Panda alone (large arm: joints 1-3, small arm: 4-7)
``base_panda``      10   the planar vehicle of ``mobile_ur5`` carrying a Panda
``ur10_ur5``        12   UR10 carrying a UR5
``ur10_panda``      13   UR10 carrying a Panda
``panda_panda``     14   Panda carrying a Panda
``ur10_ur5_ur5``    18   UR10 + UR5 (one large arm) carrying a UR5
==================  ===  ============================================================

Another benchmark may call :func:`rows` (``bench.bench_scale``, behind ``python -m
bench.run --scale``, times the route itself through ``build_model(route='recursive')``):
one dict per system with ``system``, ``size``, ``build_seconds`` (generate, compile, total
wall time; ``cpu``: CPU seconds of the build, compilers included, which the load of a
shared machine does not inflate), ``ours_seconds``, ``pinocchio_seconds``, ``ratio``,
``max_relative_error``.

    nice -n 10 python -m bench.bench_recursive                   # every system
    nice -n 10 python -m bench.bench_recursive panda base_panda  # some
"""

from __future__ import annotations

import copy
import json
import os
import resource
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

ROBOTS = {
    'panda': ('package://example-robot-data/robots/panda_description/urdf/panda.urdf',
              'panda_link0', 'panda_hand_tcp'),
    'ur5': ('package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf',
            'base_link', 'tool0'),
    'ur10': ('package://example-robot-data/robots/ur_description/urdf/ur10_robot.urdf',
             'base_link', 'tool0'),
}
VEHICLE = [
    {'name': 'base_x', 'type': 'prismatic', 'axis': [1, 0, 0], 'link': {'name': 'base_x_link'}},
    {'name': 'base_y', 'type': 'prismatic', 'axis': [0, 1, 0], 'link': {'name': 'base_y_link'}},
    {'name': 'base_yaw', 'type': 'revolute', 'axis': [0, 0, 1],
     'link': {'name': 'chassis', 'mass': 60.0, 'com': [0, 0, 0],
              'inertia': {'ixx': 2.6, 'iyy': 5.8, 'izz': 6.8}}},
]


def robot_arm(robot: str, prefix: str, root: str = '', tip: str = '') -> Dict[str, Any]:
    """Return the plain arm mapping of a URDF robot, every name prefixed with ``prefix``."""
    from serialdyn_ros.core import urdf

    uri, default_root, default_tip = ROBOTS[robot]
    doc = urdf.urdf_arm_document(uri, root or default_root, tip or default_tip)
    doc = copy.deepcopy(doc)
    doc['name'] = prefix + robot
    for joint in doc['joints']:
        joint['name'] = prefix + joint['name']
        joint['link']['name'] = prefix + joint['link']['name']
    return doc


def chain_arms(name: str, arms: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    """Return one arm: each arm mounted on the previous one's tip (massless fixed joint)."""
    joints = list(arms[0]['joints'])
    for k, arm in enumerate(arms[1:], 1):
        tip = arms[k - 1].get('tip') or {}
        joints.append({'name': f'{name}_mount{k}', 'type': 'fixed',
                       'origin': {'xyz': list(tip.get('xyz', [0, 0, 0])),
                                  'rpy': list(tip.get('rpy', [0, 0, 0]))},
                       'link': {'name': f'{name}_mount{k}_link'}})
        joints += arm['joints']
    return {'name': name, 'joints': joints, 'tip': arms[-1].get('tip') or {}}


def document(name: str) -> Dict[str, Any]:
    """Return the system document of one of the benchmark systems (see the module table)."""
    if name == 'panda':
        large = robot_arm('panda', 'a_', tip='panda_link3')
        small = robot_arm('panda', 'a_', root='panda_link3')
        small['name'] = 'a_panda_wrist'
        small['joints'] = small['joints'][1:]      # link 3 is the large arm's last link
    elif name == 'base_panda':
        large = {'name': 'vehicle', 'joints': copy.deepcopy(VEHICLE),
                 'tip': {'xyz': [0.4, 0, 0], 'rpy': [0, 0, 0]}}
        small = robot_arm('panda', 'a_')
    else:
        parts = name.split('_')
        arms = [robot_arm(robot, f'{"abcdefgh"[k]}_') for k, robot in enumerate(parts)]
        large = chain_arms('large', arms[:-1]) if len(arms) > 2 else arms[0]
        small = arms[-1]
    return {'name': name, 'gravity': [0, 0, '-g0'], 'parameters': {'g0': 9.81},
            'large_arm': large, 'small_arm': small}


SYSTEMS = ('panda', 'base_panda', 'ur10_ur5', 'ur10_panda', 'panda_panda', 'ur10_ur5_ur5')


def system(name: str):
    """Return the validated :class:`~serialdyn_ros.core.description.System` of ``name``."""
    from serialdyn_ros.core.description import system_from_document

    return system_from_document(document(name))


def _pin_calls(pin, model, data) -> Callable[[np.ndarray, np.ndarray], None]:
    crba, coriolis, gravity = pin.crba, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity

    def one(q, qd):
        crba(model, data, q)
        coriolis(model, data, q, qd)
        gravity(model, data, q)
    return one


def measure(name: str, calls: int = 5000, rounds: int = 7) -> Dict[str, Any]:
    """Return the figures of one system (see :func:`rows`)."""
    import pinocchio as pin

    from bench.pin_reference import pinocchio_model, terms as pin_terms
    from serialdyn_ros.core.backends import recursive
    from serialdyn_ros.core.evaluate import NumericModel

    sys_ = system(name)
    start = time.perf_counter()
    cpu = _cpu_seconds()
    build = recursive.build(sys_)
    total = time.perf_counter() - start
    cpu = _cpu_seconds() - cpu
    model = NumericModel(build.kernels, build.info, sys_)
    pmodel, pdata = pinocchio_model(sys_)
    n = model.size
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-1.5, 1.5, n), rng.normal(size=n), rng.normal(size=n)
    M, C, G = pin_terms(pmodel, pdata, q, qd)
    out = model.create_data()
    model.evaluate(q, qd, qdd, out=out)
    error = max(float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))
                for a, b in ((out.M, M), (out.C, C), (out.G, G)))
    one = _pin_calls(pin, pmodel, pdata)
    t_ours, t_pin = common.best_of(
        rounds, common.per_call(lambda: model.evaluate(q, qd, qdd, out=out), calls),
        common.per_call(lambda: one(q, qd), calls))
    return {'system': name, 'size': n, 'route': 'recursive',
            'build_seconds': {'generate': build.seconds['generate'],
                              'compile': build.seconds['compile'], 'total': total,
                              'cpu': cpu},
            'optimisation': build.compiled.optimisation,
            'ours_seconds': t_ours, 'pinocchio_seconds': t_pin, 'ratio': t_ours / t_pin,
            'max_relative_error': error, 'load': os.getloadavg()[0]}


def _cpu_seconds() -> float:
    """Return the CPU seconds of this process and its finished children (the compilers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def rows(names: Optional[Sequence[str]] = None, calls: int = 5000,
         rounds: int = 7) -> List[Dict[str, Any]]:
    """Return one dict of figures per system (all of :data:`SYSTEMS` by default)."""
    return [measure(name, calls, rounds) for name in (names or SYSTEMS)]


def markdown(figures: Sequence[Dict[str, Any]]) -> str:
    """Return the figures as a Markdown table."""
    body = [(f['system'], str(f['size']), common.fmt_time(f['ours_seconds']),
             common.fmt_time(f['pinocchio_seconds']), f'{f["ratio"]:.2f}',
             f'{f["build_seconds"]["total"]:.1f} s ({f["build_seconds"]["generate"]:.1f} '
             f'+ {f["build_seconds"]["compile"]:.1f}, {f["optimisation"]})',
             f'{f["build_seconds"]["cpu"]:.1f} s',
             f'{f["max_relative_error"]:.1e}', f'{f["load"]:.1f}')
            for f in figures]
    return common.table(body, header=('system', 'N', 'ours (recursive)', 'Pinocchio MCG',
                                      'ratio', 'cold build (generate + compile)', 'its CPU',
                                      'rel. error', 'load'))


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Print the table (and the raw figures as JSON with ``--json``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    as_json = '--json' in argv
    names = [a for a in argv if not a.startswith('--')] or list(SYSTEMS)
    figures = []
    for name in names:
        figures.append(measure(name))
        print(markdown(figures[-1:]).splitlines()[-1], flush=True)
    print(markdown(figures))
    if as_json:
        print(json.dumps(figures, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
