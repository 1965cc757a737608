r"""
Choose how a composed model is evaluated: fully expanded, or composed at evaluation time.

Both routes compute the same :math:`M, C, G, Kq, \tau` (tested to 1e-12): ``expanded``
compiles the closed form of every entry of the whole chain
(:func:`serialdyn_ros.core.codegen.generate`), ``composed`` compiles each arm's own terms
and assembles the coupling from them (:mod:`serialdyn_ros.core.compose_numeric`).  Small
systems are usually faster expanded, long chains composed; ``measured`` builds both, times
them on the same random states (interleaved rounds, best round per route) and keeps the
faster one.

==============  ==================================================================
``route``       Meaning
==============  ==================================================================
``auto``        the default: ``recursive`` for a rigid system of 7 or more
                coordinates, else ``expanded``, decided from the description
                (:mod:`.routes`)
``expanded``    the closed form of the whole chain
``composed``    each arm's own kernel plus the coupling assembled numerically (needs
                the ``c`` backend and ``method='composed'``; otherwise ``expanded``
                with a note)
``measured``    both, measured at build time; the faster one is kept and the
                measurement is in the report's ``route_note`` (a rigid system of 7
                or more coordinates takes ``recursive``, :mod:`.routes`)
``recursive``   the recursive rigid-body algorithms as straight-line C, nothing
                derived (:mod:`serialdyn_ros.core.routes`, rigid chains)
==============  ==================================================================
"""

from __future__ import annotations

from dataclasses import dataclass
import time
from typing import Dict, Optional, Tuple

import numpy as np

from . import codegen
from .backends import build_kernels, KernelBuild, Progress
from .backends.composed import build_composed_kernels
from .description import System
from .evaluate import NumericModel
from .model import SystemModel

ROUTES = ('auto', 'expanded', 'composed', 'measured', 'recursive')
#: evaluations per round and rounds of the build-time measurement of ``measured``
MEASURE_STATES = 60
MEASURE_ROUNDS = 5


@dataclass(frozen=True)
class RouteBuild:
    """Hold the kernels of the chosen route and why it was chosen."""

    build: KernelBuild
    route: str
    note: str = ''
    per_state: Optional[Dict[str, float]] = None


def check_route(route: str) -> str:
    """Return ``route`` if it is one of :data:`ROUTES`, else raise ValueError."""
    if route not in ROUTES:
        raise ValueError(f"route must be one of {', '.join(ROUTES)}, got {route!r}")
    return route


def route_refusal(route: str, method: str, backend: str) -> str:
    """Return why ``route`` cannot be used with this method and backend ('' if it can)."""
    if route == 'expanded':
        return ''
    if method != 'composed':
        return f'route {route} needs method composed (method {method} is one chain)'
    if backend != 'c':
        return f'route {route} needs the c backend (backend {backend})'
    return ''


def time_per_state(model: NumericModel, states: np.ndarray) -> float:
    """Return the seconds per ``evaluate(q, qd, qdd, out=)`` over the rows of ``states``."""
    data = model.create_data()
    evaluate = model.evaluate
    start = time.perf_counter()
    for q, qd, qdd in states:
        evaluate(q, qd, qdd, out=data)
    return (time.perf_counter() - start) / len(states)


def compare_routes(models: Dict[str, NumericModel], count: int = MEASURE_STATES,
                   rounds: int = MEASURE_ROUNDS, seed: int = 0) -> Dict[str, float]:
    """Return the best per-state seconds of each model, rounds interleaved, same states."""
    size = next(iter(models.values())).size
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(count, 3, size)) * 0.5
    best = {name: float('inf') for name in models}
    for _ in range(rounds):
        for name, model in models.items():
            best[name] = min(best[name], time_per_state(model, states))
    return best


def build_route(system: System, symbolic: SystemModel, large, small, backend: str,
                route: str, progress: Optional[Progress] = None) -> RouteBuild:
    """Return the kernels of ``route`` (``measured``: both built, the faster kept)."""
    refusal = route_refusal(route, symbolic.method, backend)
    if refusal:
        return RouteBuild(build_kernels(symbolic, backend, progress), 'expanded',
                          refusal + '; using expanded')
    if route == 'expanded':
        return RouteBuild(build_kernels(symbolic, backend, progress), 'expanded')
    try:
        composed = build_composed_kernels(symbolic, large, small, progress)
    except codegen.CodegenError as exc:
        return RouteBuild(build_kernels(symbolic, backend, progress), 'expanded',
                          f'composed route failed ({exc}); using expanded')
    if route == 'composed':
        return RouteBuild(composed, 'composed')
    expanded = build_kernels(symbolic, backend, progress)
    if expanded.backend != 'c':
        return RouteBuild(composed, 'composed', f'expanded fell back to {expanded.backend}')
    builds = {'composed': composed, 'expanded': expanded}
    models = {name: NumericModel(b.kernels, b.info, system) for name, b in builds.items()}
    per_state = compare_routes(models)
    chosen, other = _choice(per_state)
    note = (f'route {chosen} chosen: {per_state[chosen] * 1e6:.2f} us per state against '
            f'{per_state[other] * 1e6:.2f} us ({other}), measured at build time')
    seconds = dict(builds[chosen].seconds)
    for name, value in builds[other].seconds.items():
        seconds[f'{other}_{name}'] = value
    chosen_build = builds[chosen]
    kept = KernelBuild(chosen_build.kernels, chosen_build.info, chosen_build.source,
                       chosen_build.compiled, chosen_build.note, seconds)
    return RouteBuild(kept, chosen, note, per_state)


def _choice(per_state: Dict[str, float]) -> Tuple[str, str]:
    """Return (faster, other); the expanded route wins a tie."""
    if per_state['composed'] < per_state['expanded']:
        return 'composed', 'expanded'
    return 'expanded', 'composed'
