r"""
Turn a system description into a ready numeric model: derive, compile, (cache), evaluate.

This is the one entry point the node, the CLI and the benchmarks use, in the spirit of
SymPyBotics' RobotDef -> Dynamics -> codegen pipeline:

.. math::

    \text{System} \xrightarrow{\text{derive}} \text{SystemModel}
    \xrightarrow{\text{compile}} \text{NumericModel}

==================  =============================================================
Name                Meaning
==================  =============================================================
``method``          ``composed`` (the paper's method) or ``direct`` (one chain)
``cache_dir``       where compiled models are kept (None: no cache), see
                    :func:`serialdyn_ros.core.cache.default_cache_dir`
``backend``         numeric backend (``auto``, ``c``, ``llvm``, ``lambda``), ``auto``
                    picks the fastest available
==================  =============================================================

With a cache directory and the ``c`` backend, a model is looked up by the content hash of
(description, method, backend, code version); a hit loads the verified compiled library
without deriving anything, a miss derives, generates C, compiles it and stores the entry.
A cache directory that cannot be written is not an error: the model is built in memory and
``NumericModel.cache_status`` / ``cache_note`` say so (the node logs them).

=================  ====================================================================
``cache_status``   Meaning
=================  ====================================================================
``disabled``       no cache directory given
``unsupported``    the backend is not ``c`` (nothing to store), or C generation failed
``hit``            loaded from the cache
``stored``         built and stored
``rebuilt``        an invalid or stale entry of ours was ignored, rebuilt and replaced
``kept``           built; another process stored the same entry meanwhile
``unwritable``     built in memory; the cache directory cannot be created or written
``untrusted``      built in memory; the entry or directory is not ours / not private
=================  ====================================================================
"""

from __future__ import annotations

from collections import OrderedDict
import threading
import time
from typing import Callable, Dict, Mapping, Optional, Tuple

from . import cache, codegen
from .arm import ArmModel, derive_arm
from .clamped_mass import tip_loads
from .compose import compose, compose_models
from .description import Arm, System
from .direct import derive_direct
from .evaluate import (available_backends, compile_in_memory, CompiledKernels, model_info,
                       ModelInfo, NumericModel, parameter_symbols, resolve_backend)
from .model import SystemModel

METHODS = ('composed', 'direct')


def derive(system: System, method: str = 'composed') -> SystemModel:
    """Derive the symbolic model of ``system`` by the given route."""
    if method == 'composed':
        return compose(system)
    if method == 'direct':
        return derive_direct(system)
    raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")


_ARM_MODELS: 'OrderedDict[str, ArmModel]' = OrderedDict()
_ARM_MODELS_LIMIT = 16
_ARM_LOCK = threading.Lock()


def arm_model(arm: Arm, loads: Optional[Mapping[str, Tuple[float, float]]] = None) -> ArmModel:
    """
    Return the derived model of one arm, reused while the arm's description is unchanged.

    ``loads`` (the ``(mu, j)`` of its ``clamped_mass`` links, from :func:`tip_loads`) is
    part of the key.
    """
    loads = {link: tuple(v) for link, v in (loads or {}).items()
             if link in {joint.link.name for joint in arm.joints}}
    key = cache.description_fingerprint(arm) + repr(sorted(loads.items()))
    with _ARM_LOCK:
        found = _ARM_MODELS.get(key)
        if found is not None:
            _ARM_MODELS.move_to_end(key)
            return found
    model = derive_arm(arm, loads)
    with _ARM_LOCK:
        _ARM_MODELS[key] = model
        while len(_ARM_MODELS) > _ARM_MODELS_LIMIT:
            _ARM_MODELS.popitem(last=False)
    return model


def derive_with_cache(system: System, method: str = 'composed') -> SystemModel:
    """
    Derive like :func:`derive`, composing from in-memory cached single-arm models.

    The composed route derives each arm once per process (per distinct arm description), so
    a reload that changes only one arm re-derives only that arm and the coupling.
    """
    if method != 'composed':
        return derive(system, method)
    start = time.perf_counter()
    loads = tip_loads(system)
    model = compose_models(system, arm_model(system.large_arm, loads),
                           arm_model(system.small_arm, loads))
    object.__setattr__(model, 'derivation_seconds', time.perf_counter() - start)
    return model


def _check_info(info: ModelInfo, system: System, method: str) -> None:
    if info.coordinates != tuple(system.coordinate_names):
        raise ValueError('cached coordinates differ from the description')
    if info.parameter_names != tuple(sorted(system.parameters)):
        raise ValueError('cached parameter names differ from the description')
    if info.method != method:
        raise ValueError('cached method differs')


def _from_cache(system: System, method: str, found: cache.Loaded) -> NumericModel:
    info = ModelInfo.from_json(found.manifest['info'])
    _check_info(info, system, method)
    kernels = CompiledKernels(found.library, info)
    return NumericModel(None, _kernels=kernels, _info=info, _system=system)


#: ``progress(stage, seconds)`` is told when a stage starts (``seconds`` None) and ends.
Progress = Callable[[str, Optional[float]], None]
STAGES = ('load', 'derive', 'generate', 'compile', 'store')


def _quiet(stage: str, seconds: Optional[float]) -> None:
    """Ignore progress."""


def load_model(system: System, *, method: str = 'composed', cache_dir: str,
               backend: str = 'c') -> Optional[NumericModel]:
    """
    Return the model of ``system`` from the cache if it holds a verified entry, else None.

    Never derives anything: this is what a process does after another one (see
    :mod:`serialdyn_ros.core.build_worker`) stored the entry.
    """
    backend = resolve_backend(backend)
    if backend != 'c':
        return None
    start = time.perf_counter()
    key = cache.cache_key(system, method, backend)
    found = cache.load(cache_dir, key)
    if found.status != 'hit':
        return None
    try:
        numeric = _from_cache(system, method, found)
    except (ValueError, KeyError, TypeError, OSError, codegen.CodegenError):
        return None
    numeric.cache_status, numeric.cache_note = 'hit', found.note
    numeric.build_seconds = {'load': time.perf_counter() - start,
                             'total': time.perf_counter() - start}
    return numeric


def build_model(system: System, *, method: str = 'composed', cache_dir: Optional[str] = None,
                backend: str = 'auto', progress: Optional[Progress] = None) -> NumericModel:
    """
    Return a compiled numeric model of ``system`` (derived, or loaded from the cache).

    ``progress`` (optional) is called at the start (``seconds`` None) and end of each of
    :data:`STAGES` that runs.
    """
    progress = progress or _quiet
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    backend = resolve_backend(backend)
    seconds: Dict[str, float] = {}
    start = time.perf_counter()
    if cache_dir is None or backend != 'c':
        progress('derive', None)
        model = derive_with_cache(system, method)
        seconds['derive'] = time.perf_counter() - start
        progress('derive', seconds['derive'])
        numeric = NumericModel(model, backend=backend)
        seconds['total'] = time.perf_counter() - start
        numeric.cache_status = 'disabled' if cache_dir is None else 'unsupported'
        numeric.cache_note = ('' if cache_dir is None
                              else f'backend {numeric.backend} has nothing to cache')
        numeric.build_seconds = seconds
        return numeric

    progress('load', None)
    key = cache.cache_key(system, method, backend)
    found = cache.load(cache_dir, key)
    note = found.note
    progress('load', time.perf_counter() - start)
    if found.status == 'hit':
        try:
            numeric = _from_cache(system, method, found)
        except (ValueError, KeyError, TypeError, OSError, codegen.CodegenError) as exc:
            found = cache.Loaded('invalid', f'entry {key[:12]} ignored: {exc}')
            note = found.note
        else:
            seconds['load'] = seconds['total'] = time.perf_counter() - start
            numeric.cache_status, numeric.cache_note = 'hit', note
            numeric.build_seconds = seconds
            return numeric

    mark = time.perf_counter()
    progress('derive', None)
    model = derive_with_cache(system, method)
    seconds['derive'] = time.perf_counter() - mark
    progress('derive', seconds['derive'])
    params, constant_syms = parameter_symbols(model)
    info = model_info(model, params)
    try:
        mark = time.perf_counter()
        progress('generate', None)
        source = codegen.generate(model, params, constant_syms)
        seconds['generate'] = time.perf_counter() - mark
        progress('generate', seconds['generate'])
        mark = time.perf_counter()
        progress('compile', None)
        library = compile_in_memory(source)
        seconds['compile'] = time.perf_counter() - mark
        progress('compile', seconds['compile'])
        kernels = CompiledKernels(library, info)
    except codegen.CodegenError as exc:
        fallback = next(b for b in available_backends() if b != 'c')
        numeric = NumericModel(model, backend=fallback)
        numeric.cache_status = 'unsupported'
        numeric.cache_note = f'C backend failed ({exc}); using {fallback}, nothing cached'
        seconds['total'] = time.perf_counter() - start
        numeric.build_seconds = seconds
        return numeric
    numeric = NumericModel(model, _kernels=kernels, _info=info, _system=system)
    meta = {'backend': 'c', 'info': info.to_json(), 'code_version': cache.code_version(),
            'seconds': {k: round(v, 4) for k, v in seconds.items()}}
    mark = time.perf_counter()
    progress('store', None)
    status, stored_note = cache.store(cache_dir, key, source, library, meta)
    progress('store', time.perf_counter() - mark)
    if status == 'stored' and found.status in ('invalid',):
        status = 'rebuilt'
    if found.status == 'untrusted':
        status = 'untrusted'
    numeric.cache_status = status
    numeric.cache_note = '; '.join(n for n in (note, stored_note) if n)
    seconds['total'] = time.perf_counter() - start
    numeric.build_seconds = seconds
    return numeric
