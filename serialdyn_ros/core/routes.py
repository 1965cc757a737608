r"""
Choose the evaluation route of a system: the default ``auto`` rule, and ``recursive``.

=============  ==========================================================================
Route          Kernels
=============  ==========================================================================
``auto``       (the default) ``recursive`` for a rigid system of
               :data:`RECURSIVE_MIN_SIZE` or more coordinates with the C backend, else
               ``expanded``; decided from the description alone (nothing built twice), the
               reason in ``route_note``
``recursive``  straight-line C of the recursive rigid-body algorithms, nothing derived
               (:mod:`serialdyn_ros.core.recursive`); rigid chains and the C backend only,
               else ``expanded`` with the reason in ``route_note``
``measured``   ``recursive`` as ``auto`` does, else both ``expanded`` and ``composed``
               built and timed at build time (:mod:`serialdyn_ros.core.route_choice`)
=============  ==========================================================================

Why the threshold: the expanded closed form grows much faster than the chain (generated
code about as :math:`N^3`, cold builds about as :math:`N^5`, and worse where the geometry
is not DH-like, as the Panda's), while the recursive kernels grow as :math:`N^2`.  Measured
(``python -m bench.bench_recursive``, same run as Pinocchio's ``crba +
computeCoriolisMatrix + computeGeneralizedGravity``): the recursive kernels take 0.55x
Pinocchio's time on the 7-DOF Panda, where the expanded ones took 1.15x (#15); from 7 to 18
coordinates they took 0.07-0.57x Pinocchio's time and built in 6-64 s, where the expanded
closed form took 1.0-11x and 128-306 s, or did not build in 240 s (``python -m bench.run
--scale``, docs/BENCHMARKS.md).  Below 7 coordinates the two are even (case 5.1: 0.57x and
0.59x) and the expanded route keeps the symbolic model; flexible links need it.

The cache key carries the route built (``c`` for expanded, ``c-recursive``), whether asked
for or chosen by ``auto``, so ``auto`` and an explicit request share one entry; the report's
``route`` is the route built and ``route_note`` says why.
"""

from __future__ import annotations

from typing import Tuple

from .description import FlexibleLink, System
from .route_choice import route_refusal

RECURSIVE = 'recursive'
RECURSIVE_MIN_SIZE = 7
#: the route of build_model, the CLI and the node when none is given
DEFAULT_ROUTE = 'auto'


def rigid_problem(system: System) -> str:
    """Return why ``system`` cannot take the recursive route, or '' if it can."""
    for key in ('large_arm', 'small_arm'):
        for k, joint in enumerate(getattr(system, key).joints):
            if isinstance(joint.link, FlexibleLink):
                return (f'{key}.joints[{k}].link is flexible: the recursive route handles '
                        'rigid chains only')
            if not joint.is_fixed and joint.type not in ('revolute', 'prismatic'):
                return f'{key}.joints[{k}].type {joint.type!r} is not supported'
    return ''


def _recursive_problem(system: System, backend: str) -> str:
    problem = rigid_problem(system)
    if not problem and backend != 'c':
        problem = f'it needs the c backend (backend {backend})'
    return problem


def resolve_route(system: System, route: str, method: str, backend: str) -> Tuple[str, str]:
    """
    Return ``(route to build, note)`` for a requested ``route`` (already checked).

    ``recursive`` is refused (expanded, with the reason) for a flexible system or another
    backend than ``c``.  ``auto`` and ``measured`` become ``recursive`` for a rigid system
    of :data:`RECURSIVE_MIN_SIZE` or more coordinates with the ``c`` backend; otherwise
    ``auto`` is ``expanded`` (the note says why) and ``measured`` is left to
    :func:`serialdyn_ros.core.route_choice.build_route`.  Every other case is
    :func:`serialdyn_ros.core.route_choice.route_refusal`'s.
    """
    size = len(system.coordinate_names)
    if route == RECURSIVE:
        problem = _recursive_problem(system, backend)
        if problem:
            return 'expanded', f'route recursive refused: {problem}; using expanded'
        return RECURSIVE, ''
    if route in ('auto', 'measured'):
        problem = _recursive_problem(system, backend)
        if not problem and size >= RECURSIVE_MIN_SIZE:
            return RECURSIVE, (f'route recursive chosen: {size} rigid coordinates ({route} '
                               f'takes the recursive kernels from {RECURSIVE_MIN_SIZE})')
        if route == 'auto':
            why = problem or (f'{size} coordinates (auto takes the recursive kernels from '
                              f'{RECURSIVE_MIN_SIZE} rigid ones)')
            return 'expanded', f'route expanded chosen by auto: {why}'
    refusal = route_refusal(route, method, backend)
    return ('expanded', refusal) if refusal else (route, '')
