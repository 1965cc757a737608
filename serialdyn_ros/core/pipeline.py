r"""
Turn a system description into a ready numeric model: derive, compile, (cache), evaluate.

This is the one entry point the node, the CLI and the benchmarks use, in the spirit of
SymPyBotics' RobotDef -> Dynamics -> codegen pipeline:

.. math::

    \text{System} \xrightarrow{\text{symbolic\_model}} \text{SystemModel}
    \xrightarrow{\text{compile}} \text{NumericModel}

=======================================  ==============================================
Call                                     Returns
=======================================  ==============================================
``build_model(system, method=,          ``BuiltModel(model, report)``: a
cache_dir=, backend=)``                  :class:`~serialdyn_ros.core.evaluate.NumericModel`
                                         and its :class:`BuildReport`; unpack it as
                                         ``model, report = build_model(...)``
``symbolic_model(system, method)``       the symbolic :class:`SystemModel` (derived here,
                                         each arm's own model reused in memory)
``derive(system, method)``               the same, derived from scratch
``load_model(system, method=,           a ``BuiltModel`` from a verified cache entry, or
cache_dir=)``                            None; never derives (see
                                         :mod:`serialdyn_ros.core.build_worker`)
=======================================  ==============================================

``build_model(..., progress=)`` calls ``progress(stage, seconds)`` at the start (``seconds``
None) and end of each of :data:`STAGES` that runs.

==================  =============================================================
Name                Meaning
==================  =============================================================
``method``          ``composed`` (the paper's method) or ``direct`` (one chain)
``cache_dir``       where compiled models are kept (None: no cache), see
                    :func:`serialdyn_ros.core.cache.default_cache_dir`
``backend``         numeric backend (``auto``, ``c``, ``llvm``, ``lambda``), ``auto``
                    picks the fastest available
==================  =============================================================

A numeric model never derives anything by itself: the symbolic model is reached only by
calling :func:`symbolic_model`.  With a cache directory and the ``c`` backend, a model is
looked up by the content hash of (description, method, backend, code version, compiler,
optimisation level, target flags); a hit loads the verified compiled library without
deriving anything, a miss derives, generates C, compiles it and stores the entry.  A cache
directory that cannot be written is not an error: the model is built in memory and the
report's ``cache_status`` / ``cache_note`` say so (the node logs them).

When ``-O2`` does not finish within :data:`~serialdyn_ros.core.compiler.COMPILE_TIMEOUT`
the library is built at ``-O0``; the report says so (``optimisation``, ``cache_note``:
"built at -O0 because -O2 exceeded 120 s") and the library is stored under the ``-O0``
key, never under the ``-O2`` one (the levels tried are
:data:`~serialdyn_ros.core.compiler.LADDER`).  A look-up tries the ``-O2`` key first and
serves a degraded entry with the same note (``compile_note``);
``build_model(..., accept_fallback=False)`` ignores it and builds at ``-O2`` again, and a
successful ``-O2`` build replaces the degraded entries.  The node and ``serialdyn eval``
then start :func:`~serialdyn_ros.core.build_worker.start_upgrade`: a detached, niced
``-O2`` build with a long time limit that stores its entry atomically (the next load picks
it up).

=================  ====================================================================
``cache_status``   Meaning
=================  ====================================================================
``disabled``       no cache directory given
``unsupported``    the backend is not ``c`` (nothing to store), or C generation failed
``hit``            loaded from the cache
``stored``         built and stored
``rebuilt``        an invalid or stale entry of ours was ignored, rebuilt and replaced
``kept``           built; another process stored the same entry meanwhile
``unwritable``     built in memory; the cache directory (or an invalid entry in it)
                   cannot be created, written or replaced
``untrusted``      built in memory; the entry or directory is not ours / not private
=================  ====================================================================
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
import threading
import time
from types import MappingProxyType
from typing import Any, Dict, Mapping, NamedTuple, Optional, Tuple

from . import cache, codegen, compiler
from .arm import ArmModel, derive_arm
from .clamped_mass import tip_loads
from .backends import build_kernels, KernelBuild, load_compiled, Progress, resolve_backend
from .backends import recursive as recursive_backend
from .compose import compose, compose_models
from .description import Arm, System
from .direct import derive_direct
from .evaluate import NumericModel
from .model import SystemModel
from .model_info import info_mismatch, ModelInfo
from .route_choice import build_route, check_route
from .routes import DEFAULT_ROUTE, RECURSIVE, resolve_route

METHODS = ('composed', 'direct')
STAGES = ('load', 'derive', 'generate', 'compile', 'store')


@dataclass(frozen=True)
class BuildReport:
    """Say how :func:`build_model` got its model: cache, timings, backend, optimisation."""

    cache_status: str
    cache_note: str
    backend: str
    method: str
    seconds: Mapping[str, float]
    optimisation: str = ''
    target_flags: Tuple[str, ...] = ()
    cache_key: str = ''
    route: str = 'expanded'
    route_note: str = ''
    #: how the library was built when it was degraded ("built at -O0 because -O2 exceeded
    #: 120 s"), else ''
    compile_note: str = ''

    @property
    def derivation_seconds(self) -> float:
        """Return the seconds spent deriving the symbolic model (0 on a cache hit)."""
        return float(self.seconds.get('derive', 0.0))

    @property
    def degraded(self) -> bool:
        """Return True when the library was built below the requested optimisation."""
        return bool(self.optimisation) and self.optimisation != compiler.OPTIMISATION

    def to_json(self) -> Dict[str, Any]:
        """Return a JSON-ready dictionary."""
        return {'cache_status': self.cache_status, 'cache_note': self.cache_note,
                'backend': self.backend, 'method': self.method,
                'seconds': {k: float(v) for k, v in self.seconds.items()},
                'optimisation': self.optimisation, 'target_flags': list(self.target_flags),
                'cache_key': self.cache_key, 'route': self.route,
                'route_note': self.route_note, 'compile_note': self.compile_note}


class BuiltModel(NamedTuple):
    """The result of :func:`build_model`: the numeric model and how it was built."""

    model: NumericModel
    report: BuildReport


def derive(system: System, method: str = 'composed') -> SystemModel:
    """Derive the symbolic model of ``system`` by the given route, from scratch."""
    if method == 'composed':
        return compose(system)
    if method == 'direct':
        return derive_direct(system)
    raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")


_arm_models: 'OrderedDict[str, ArmModel]' = OrderedDict()
_ARM_MODELS_LIMIT = 16
_arm_lock = threading.Lock()


def arm_model(arm: Arm, loads: Optional[Mapping[str, Tuple[float, float]]] = None) -> ArmModel:
    """
    Return the derived model of one arm, reused while the arm's description is unchanged.

    ``loads`` (the ``(mu, j)`` of its ``clamped_mass`` links, from :func:`tip_loads`) is
    part of the key.
    """
    loads = {link: tuple(v) for link, v in (loads or {}).items()
             if link in {joint.link.name for joint in arm.joints}}
    key = cache.description_fingerprint(arm) + repr(sorted(loads.items()))
    with _arm_lock:
        found = _arm_models.get(key)
        if found is not None:
            _arm_models.move_to_end(key)
            return found
    model = derive_arm(arm, loads)
    with _arm_lock:
        _arm_models[key] = model
        while len(_arm_models) > _ARM_MODELS_LIMIT:
            _arm_models.popitem(last=False)
    return model


def symbolic_model(system: System, method: str = 'composed') -> SystemModel:
    """
    Return the symbolic model of ``system``: the explicit (and only) way to derive one.

    The composed route derives each arm once per process (per distinct arm description), so
    a reload that changes only one arm re-derives only that arm and the coupling.
    """
    if method != 'composed':
        return derive(system, method)
    loads = tip_loads(system)
    return compose_models(system, arm_model(system.large_arm, loads),
                          arm_model(system.small_arm, loads))


def _report(status: str, note: str, backend: str, method: str, seconds: Dict[str, float],
            compiled: Optional[compiler.CompileResult] = None, key: str = '',
            route: str = 'expanded', route_note: str = '') -> BuildReport:
    return BuildReport(
        cache_status=status, cache_note=note, backend=backend, method=method,
        seconds=MappingProxyType(dict(seconds)),
        optimisation=compiled.optimisation if compiled is not None else '',
        target_flags=compiled.flags if compiled is not None else (), cache_key=key,
        route=route, route_note=route_note,
        compile_note=compiled.note if compiled is not None else '')


def key_backend(route: str) -> str:
    """Return the backend part of the cache key of ``route`` (the expanded one is 'c')."""
    return 'c' if route == 'expanded' else f'c-{route}'


def _from_cache(system: System, method: str, found: cache.Loaded) -> NumericModel:
    info = ModelInfo.from_json(found.manifest['info'])
    field = info_mismatch(info, system, method)
    if field:
        raise ValueError(f'the manifest\'s {field} differs from the description')
    return NumericModel(load_compiled(found.library, info), info, system)


def _look_up(system: System, method: str, cache_dir: str, seconds: Dict[str, float],
             start: float, accept_fallback: bool = True, route: str = 'expanded',
             route_note: str = '') -> Tuple[Optional[BuiltModel], cache.Loaded, str]:
    """Try the keys of the ladder's levels in turn; return (built or None, the first look-up,
    note).

    ``route_note`` is why this request resolved to ``route`` (:func:`resolve_route`); it is
    reported on a hit instead of the note of the request that stored the entry, when set.
    """
    notes = []
    first: Optional[cache.Loaded] = None
    levels = (compiler.OPTIMISATION,) + compiler.DEGRADED_LEVELS
    for level in levels if accept_fallback else levels[:1]:
        key = cache.cache_key(system, method, key_backend(route), level)
        found = cache.load(cache_dir, key)
        if found.status == 'hit':
            try:
                numeric = _from_cache(system, method, found)
            except (ValueError, KeyError, TypeError, OSError, codegen.CodegenError) as exc:
                found = cache.Loaded('invalid', f'entry {key[:12]} ignored: {exc}')
            else:
                seconds['load'] = seconds['total'] = time.perf_counter() - start
                compiled = cache.compile_result(found.manifest)
                note = found.note
                if compiled.note:
                    note += f' ({compiled.note}; `serialdyn cache clear` retries '\
                            f'{compiler.OPTIMISATION})'
                chosen = str(found.manifest.get('route', route))
                why = route_note or str(found.manifest.get('route_note', ''))
                return (BuiltModel(numeric, _report('hit', note, 'c', method, seconds,
                                                    compiled, key, chosen, why)), found, '')
        if first is None:
            first = found
        if found.status != 'absent':
            notes.append(found.note)
    return None, first, '; '.join(notes)


def _quiet(stage: str, seconds: Optional[float]) -> None:
    """Ignore progress."""


def cache_keys(system: System, method: str = 'composed',
               route: str = DEFAULT_ROUTE) -> Tuple[str, ...]:
    """Return the keys (one per level of the compiler's ladder) a build is stored under."""
    route, _ = resolve_route(system, check_route(route), method, 'c')
    return tuple(cache.cache_key(system, method, key_backend(route), level)
                 for level in compiler.LADDER)


def load_model(system: System, *, method: str = 'composed', cache_dir: str,
               backend: str = 'c', route: str = DEFAULT_ROUTE) -> Optional[BuiltModel]:
    """
    Return the model of ``system`` from the cache if it holds a verified entry, else None.

    Never derives anything: this is what a process does after another one (see
    :mod:`serialdyn_ros.core.build_worker`) stored the entry.
    """
    if resolve_backend(backend) != 'c':
        return None
    route, why = resolve_route(system, check_route(route), method, 'c')
    built, _, _ = _look_up(system, method, cache_dir, {}, time.perf_counter(), route=route,
                           route_note=why)
    return built


def build_model(system: System, *, method: str = 'composed', cache_dir: Optional[str] = None,
                backend: str = 'auto', progress: Optional[Progress] = None,
                accept_fallback: bool = True, route: str = DEFAULT_ROUTE) -> BuiltModel:
    """
    Return a compiled numeric model of ``system`` and its :class:`BuildReport`.

    ``progress`` (optional) is called at the start (``seconds`` None) and end of each of
    :data:`STAGES` that runs.  ``accept_fallback`` False ignores a cached ``-O0`` entry and
    builds at ``-O2`` again (replacing that entry when it succeeds).  ``route`` is ``auto``
    (the default: recursive for a rigid system of 7 or more coordinates with the C backend,
    else expanded; :mod:`serialdyn_ros.core.routes`), ``expanded``, ``composed``,
    ``measured`` (:mod:`serialdyn_ros.core.route_choice`) or ``recursive``; the report's
    ``route`` and ``route_note`` say which one the model uses and why.
    """
    progress = progress or _quiet
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    backend = resolve_backend(backend)
    route, refusal = resolve_route(system, check_route(route), method, backend)
    seconds: Dict[str, float] = {}
    start = time.perf_counter()
    found: Optional[cache.Loaded] = None
    note = ''
    if cache_dir is not None and backend == 'c':
        progress('load', None)
        built, found, note = _look_up(system, method, cache_dir, seconds, start,
                                      accept_fallback, route, refusal)
        progress('load', time.perf_counter() - start)
        if built is not None:
            return built

    if route == RECURSIVE:      # nothing derived: straight-line recursive algorithms
        build = recursive_backend.build(system, method, progress)
        chosen, route_note = route, refusal
    else:
        mark = time.perf_counter()
        progress('derive', None)
        symbolic = symbolic_model(system, method)
        seconds['derive'] = time.perf_counter() - mark
        progress('derive', seconds['derive'])
        if route == 'expanded':
            build, chosen, route_note = build_kernels(symbolic, backend, progress), route, \
                refusal
        else:
            loads = tip_loads(system)
            routed = build_route(system, symbolic, arm_model(system.large_arm, loads),
                                 arm_model(system.small_arm, loads), backend, route, progress)
            build, chosen, route_note = routed.build, routed.route, routed.note
    seconds.update(build.seconds)
    numeric = NumericModel(build.kernels, build.info, system)
    if cache_dir is None or build.source is None:
        seconds['total'] = time.perf_counter() - start
        if cache_dir is None:
            status, note = 'disabled', build.note
        else:
            status = 'unsupported'
            note = (build.note + ', nothing cached' if build.note
                    else f'backend {build.backend} has nothing to cache')
        return BuiltModel(numeric, _report(status, note, build.backend, method, seconds,
                                           build.compiled, route=chosen,
                                           route_note=route_note))
    mark = time.perf_counter()
    progress('store', None)
    report = _store(system, method, cache_dir, build, found, note, seconds, start,
                    (route, chosen, route_note))
    progress('store', time.perf_counter() - mark)
    return BuiltModel(numeric, report)


def _store(system: System, method: str, cache_dir: str, build: KernelBuild,
           found: cache.Loaded, note: str, seconds: Dict[str, float],
           start: float, routes: Tuple[str, str, str] = ('expanded', 'expanded', '')
           ) -> BuildReport:
    """
    Store freshly built kernels under the key of the level they were built at.

    ``routes`` is (the requested route, the route built, why): the key follows the
    requested one, the manifest records the other two.
    """
    requested, chosen, route_note = routes
    compiled = build.compiled
    key = cache.cache_key(system, method, key_backend(requested), compiled.optimisation)
    meta = {'backend': 'c', 'info': build.info.to_json(),
            'code_version': cache.code_version(), 'compile': cache.compile_json(compiled),
            'seconds': {k: round(v, 4) for k, v in seconds.items()},
            'route': chosen, 'route_note': route_note}
    status, stored_note = cache.store(cache_dir, key, build.source,
                                      build.kernels.library.path, meta)
    if status == 'stored' and found.status == 'invalid':
        status = 'rebuilt'
    if found.status == 'untrusted':
        status = 'untrusted'
    if status in ('stored', 'rebuilt') and compiled.optimisation == compiler.OPTIMISATION:
        # A full -O2 build supersedes the degraded entries of the same description.
        for level in compiler.DEGRADED_LEVELS:
            cache.remove_entry(cache_dir, cache.cache_key(system, method,
                                                          key_backend(requested), level))
    notes = [n for n in (compiled.note, note, stored_note) if n]
    seconds['total'] = time.perf_counter() - start
    return _report(status, '; '.join(notes), 'c', method, seconds, compiled, key, chosen,
                   route_note)
