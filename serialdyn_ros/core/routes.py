r"""
Choose the recursive route (rigid chains) before the other routes of :mod:`.route_choice`.

=============  ==========================================================================
Route          Kernels
=============  ==========================================================================
``recursive``  straight-line C of the recursive rigid-body algorithms, nothing derived
               (:mod:`serialdyn_ros.core.recursive`); rigid chains and the C backend only,
               else ``expanded`` with the reason in ``route_note``
``auto``       ``recursive`` for a rigid system of :data:`RECURSIVE_MIN_SIZE` or more
               coordinates with the C backend, else the measured choice between
               ``expanded`` and ``composed`` of :mod:`serialdyn_ros.core.route_choice`
=============  ==========================================================================

Why the threshold: the expanded closed form grows much faster than the chain (generated
code about as :math:`N^3`, cold builds about as :math:`N^5`, and worse where the geometry
is not DH-like, as the Panda's), while the recursive kernels grow as :math:`N^2`.  Measured
(``python -m bench.bench_recursive``, same run as Pinocchio's ``crba +
computeCoriolisMatrix + computeGeneralizedGravity``): the recursive kernels take 0.55x
Pinocchio's time on the 7-DOF Panda, where the expanded ones took 1.15x (#15).

The cache key carries the route built (``c-recursive``, whether asked for or chosen by
``auto``); the report's ``route`` is ``recursive`` and ``route_note`` says why.
"""

from __future__ import annotations

from typing import Tuple

from .description import FlexibleLink, System
from .route_choice import route_refusal

RECURSIVE = 'recursive'
RECURSIVE_MIN_SIZE = 7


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


def resolve_route(system: System, route: str, method: str, backend: str) -> Tuple[str, str]:
    """
    Return ``(route to build, note)`` for a requested ``route`` (already checked).

    ``recursive`` is refused (expanded, with the reason) for a flexible system or another
    backend than ``c``; ``auto`` becomes ``recursive`` for a rigid system of
    :data:`RECURSIVE_MIN_SIZE` or more coordinates with the ``c`` backend.  Every other
    case is :func:`serialdyn_ros.core.route_choice.route_refusal`'s.
    """
    size = len(system.coordinate_names)
    if route == RECURSIVE:
        problem = rigid_problem(system)
        if not problem and backend != 'c':
            problem = f'it needs the c backend (backend {backend})'
        if problem:
            return 'expanded', f'route recursive refused: {problem}; using expanded'
        return RECURSIVE, ''
    if route == 'auto' and backend == 'c' and size >= RECURSIVE_MIN_SIZE \
            and not rigid_problem(system):
        return RECURSIVE, (f'route recursive chosen: {size} rigid coordinates (auto takes '
                           f'the recursive kernels from {RECURSIVE_MIN_SIZE})')
    refusal = route_refusal(route, method, backend)
    return ('expanded', refusal) if refusal else (route, '')
