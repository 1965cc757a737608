r"""
Numeric backends: turn a symbolic model's terms into callable kernels.

==========  ==============================================  ==============================
Backend     Module                                          Needs
==========  ==============================================  ==============================
``c``       :mod:`serialdyn_ros.core.backends.c`            a C compiler (fastest; cached)
``llvm``    :mod:`serialdyn_ros.core.backends.lambdify`     symengine built with LLVM
``lambda``  :mod:`serialdyn_ros.core.backends.lambdify`     symengine only
==========  ==============================================  ==============================

Every backend's kernels have ``backend``, ``vector_width``, ``prepare(values) -> p``,
``constant(p) -> (K, B) flat`` and ``bind(p, K)``, whose result evaluates one state into a
:class:`~serialdyn_ros.core.terms.Data` (``evaluate_into``), allocates fresh results
(``mass_gravity``, ``coriolis``, ``blocks``, ``energy``) and evaluates batches
(``terms_batch``, ``mass_gravity_batch``).  ``auto`` picks the first backend that works
here, in the order above.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import time
from typing import Callable, Dict, Optional, Sequence, Tuple, Union

import symengine as se

from . import c, lambdify
from .. import codegen, compiler
from ..model import SystemModel
from ..model_info import model_info, ModelInfo, parameter_symbols

BACKENDS = ('c', 'llvm', 'lambda')
#: ``progress(stage, seconds)`` is told when a stage starts (``seconds`` None) and ends.
Progress = Callable[[str, Optional[float]], None]
Kernels = Union[c.CompiledKernels, lambdify.LambdifyKernels]

_available: Optional[Tuple[str, ...]] = None


def available_backends() -> Tuple[str, ...]:
    """Return the numeric backends usable here, fastest first (``c``, ``llvm``, ``lambda``)."""
    global _available
    if _available is None:
        out = []
        if c.compiler_works():
            out.append('c')
        x = se.Symbol('x')
        for name in ('llvm', 'lambda'):
            try:
                lambdify.lambdify([x], [x + 1], name)
                out.append(name)
            except (RuntimeError, ValueError, TypeError):
                continue
        _available = tuple(out)
    return _available


def resolve_backend(backend: str) -> str:
    """Return the concrete backend for ``backend`` ('auto' picks the fastest available)."""
    if backend == 'auto':
        return available_backends()[0]
    if backend not in BACKENDS:
        raise ValueError(f"backend must be 'auto' or one of {', '.join(BACKENDS)}, "
                         f'got {backend!r}')
    return backend


def fallback_backend() -> str:
    """Return the fastest backend that needs no compiler."""
    return next(b for b in available_backends() if b != 'c')


@dataclass(frozen=True)
class KernelBuild:
    """Hold kernels made from a symbolic model, and how they were made."""

    kernels: Kernels
    info: ModelInfo
    source: Optional[codegen.GeneratedSource] = None
    compiled: Optional[compiler.CompileResult] = None
    note: str = ''
    seconds: Dict[str, float] = field(default_factory=dict)

    @property
    def backend(self) -> str:
        """Return the backend the kernels belong to."""
        return self.kernels.backend


def _quiet(stage: str, seconds: Optional[float]) -> None:
    """Ignore progress."""


def build_kernels(model: SystemModel, backend: str = 'auto',
                  progress: Optional[Progress] = None) -> KernelBuild:
    """
    Return the kernels of ``model`` for ``backend`` ('auto', 'c', 'llvm', 'lambda').

    When the ``c`` backend fails (no usable compiler, an unprintable expression), the
    fastest other backend is used and ``note`` says why.  ``progress`` is told about the
    ``generate`` and ``compile`` stages.
    """
    progress = progress or _quiet
    backend = resolve_backend(backend)
    params, constant_symbols = parameter_symbols(model)
    info = model_info(model, params)
    seconds: Dict[str, float] = {}
    note = ''
    if backend == 'c':
        try:
            mark = time.perf_counter()
            progress('generate', None)
            source = codegen.generate(model, params, constant_symbols)
            seconds['generate'] = time.perf_counter() - mark
            progress('generate', seconds['generate'])
            mark = time.perf_counter()
            progress('compile', None)
            library, compiled = c.compile_library(source)
            seconds['compile'] = time.perf_counter() - mark
            progress('compile', seconds['compile'])
            return KernelBuild(c.CompiledKernels(library, info), info, source, compiled,
                               compiled.note, seconds)
        except codegen.CodegenError as exc:
            backend = fallback_backend()
            note = f'C backend failed ({exc}); using {backend}'
    mark = time.perf_counter()
    progress('compile', None)
    kernels = lambdify.LambdifyKernels(model, params, constant_symbols, backend)
    seconds['compile'] = time.perf_counter() - mark
    progress('compile', seconds['compile'])
    return KernelBuild(kernels, info, note=note, seconds=seconds)


def load_compiled(library_bytes: bytes, info: ModelInfo) -> c.CompiledKernels:
    """Return the kernels of verified library bytes (from the cache) for ``info``."""
    return c.CompiledKernels(c.load_library_bytes(library_bytes), info)


__all__: Sequence[str] = ('BACKENDS', 'KernelBuild', 'Kernels', 'Progress',
                          'available_backends',
                          'build_kernels', 'fallback_backend', 'load_compiled',
                          'resolve_backend')
