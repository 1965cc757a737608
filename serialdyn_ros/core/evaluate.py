r"""
Evaluate a derived model numerically: compiled functions of the state and the parameters.

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + D \dot q + K q + G(q) = B \tau

==============================  ==========  ================================================
Method                          Shape       Meaning
==============================  ==========  ================================================
``mass_matrix(q)``              N x N       :math:`M`
``coriolis_matrix(q, qd)``      N x N       :math:`C` (Christoffel form)
``gravity_vector(q)``           N           :math:`G = \partial V_g / \partial q`
``stiffness_matrix()``          N x N       :math:`K`
``damping_matrix()``            N x N       :math:`D` (constant, diagonal), see
                                            :mod:`serialdyn_ros.core.damping`
``input_matrix()``              N x n_j     :math:`B`
``generalized_forces``          N           :math:`M \ddot q + C \dot q + D \dot q + K q + G`
``evaluate(q, qd, qdd, out)``   -           :class:`Terms`: M, C, G, K q, tau, one call
                                            (tau includes :math:`D \dot q`)
``evaluate_batch(Q, QD, QDD)``  S x ...     :class:`BatchTerms` of S states, one call
``mass_matrix_batch(Q)``        S x N x N   also ``gravity_batch(Q)``, ``coriolis_batch``
``blocks(q)``                   -           ``M_L``, ``M_LS``, ``M_cp``, ``M_S``
==============================  ==========  ================================================

``new_terms()`` / ``new_batch_terms(S)`` make output buffers that ``out=`` fills without
allocating.  A model may be shared between threads (a lock serialises the per-state calls;
batch calls release the GIL).

The Coriolis matrix is computed from the derivatives :math:`D_i = \partial M/\partial q_i`
(generated once, with shared subexpressions) contracted with :math:`\dot q` numerically,

.. math::

    C = \tfrac12\left(\dot M + W^T - W\right),\qquad
    \dot M = \sum_i D_i \dot q_i,\qquad W_{ab} = \sum_i (D_a)_{bi}\,\dot q_i,

which is the Christoffel form :math:`C_{kj} = \tfrac12 \sum_i (D_{i,kj} + D_{j,ki} -
D_{k,ij})\dot q_i` without ever forming its expanded closed form.

Backends (``NumericModel.backend``): ``c`` (generated C compiled with the system compiler
and called through ctypes, :mod:`serialdyn_ros.core.codegen`), ``llvm`` (symengine's LLVM
``Lambdify``) and ``lambda`` (symengine's interpreted ``Lambdify``); ``auto`` picks the
first that works here.  Parameters (``values``) are inputs of the compiled functions, so a
user can change a mass or gravity at run time without re-deriving; the beam-mode
constants are computed from them.
"""

from __future__ import annotations

import atexit
import ctypes
from dataclasses import dataclass
import os
import shutil
import tempfile
import threading
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import symengine as se

from . import codegen
from .damping import damping_matrix
from .expressions import symbol
from .model import SystemModel
from .symbolic import flatten

BACKENDS = ('c', 'llvm', 'lambda')


# -- results ----------------------------------------------------------------------------------
class Terms:
    """
    Hold the terms of one state: ``M``, ``C``, ``G``, ``stiffness_forces`` (K q) and ``tau``.

    All five are views into one flat ``buffer``; :meth:`NumericModel.evaluate` with
    ``out=terms`` overwrites them in place (no allocation).
    """

    __slots__ = ('_buffer', '_views', '_pointer', '_size')

    def __init__(self, size: int, buffer: Optional[np.ndarray] = None) -> None:
        """Wrap ``buffer`` (a fresh zero buffer by default) for ``size`` coordinates."""
        n = int(size)
        length = 2 * n * n + 3 * n
        if buffer is None:
            buffer = np.zeros(length)
        elif (not isinstance(buffer, np.ndarray) or buffer.dtype != np.float64
              or buffer.shape != (length,) or not buffer.flags.c_contiguous):
            raise ValueError(f'buffer must be a contiguous float64 array of {length}')
        self._buffer = buffer
        self._size = n
        self._pointer = _ptr(buffer) if buffer.flags.writeable else None
        self._views = None

    @classmethod
    def _wrap(cls, buffer: np.ndarray, size: int) -> 'Terms':
        """Wrap a buffer known to be right, without checks (the fast path)."""
        self = cls.__new__(cls)
        self._buffer = buffer
        self._size = size
        self._pointer = None
        self._views = None
        return self

    def _make_views(self):
        n, buffer = self._size, self._buffer
        nn = n * n
        self._views = (buffer[:nn].reshape(n, n), buffer[nn:2 * nn].reshape(n, n),
                       buffer[2 * nn:2 * nn + n], buffer[2 * nn + n:2 * nn + 2 * n],
                       buffer[2 * nn + 2 * n:])
        return self._views

    @property
    def buffer(self) -> np.ndarray:
        """Return the flat buffer: M, C (row-major), G, K q, tau."""
        return self._buffer

    @property
    def M(self) -> np.ndarray:
        """Return the inertia matrix (N x N view)."""
        return (self._views or self._make_views())[0]

    @property
    def C(self) -> np.ndarray:
        """Return the Coriolis matrix (N x N view)."""
        return (self._views or self._make_views())[1]

    @property
    def G(self) -> np.ndarray:
        """Return the gravity forces (N view)."""
        return (self._views or self._make_views())[2]

    @property
    def stiffness_forces(self) -> np.ndarray:
        """Return K q (N view)."""
        return (self._views or self._make_views())[3]

    @property
    def tau(self) -> np.ndarray:
        """Return M qdd + C qd + K q + G (N view)."""
        return (self._views or self._make_views())[4]

    def copy(self) -> 'Terms':
        """Return an independent copy."""
        return Terms(self._size, self._buffer.copy())


@dataclass(frozen=True)
class BatchTerms:
    """
    Hold the terms of S states (row k of each array belongs to state k).

    ``M`` and ``C`` are S x N x N; ``G``, ``stiffness_forces`` and ``tau`` are S x N.
    """

    M: np.ndarray
    C: np.ndarray
    G: np.ndarray
    stiffness_forces: np.ndarray
    tau: np.ndarray


def new_batch_terms(count: int, size: int) -> BatchTerms:
    """Return uninitialised :class:`BatchTerms` for ``count`` states of ``size`` coordinates."""
    S, n = int(count), int(size)
    return BatchTerms(np.empty((S, n, n)), np.empty((S, n, n)), np.empty((S, n)),
                      np.empty((S, n)), np.empty((S, n)))


def _check_batch_out(out: BatchTerms, S: int, n: int) -> None:
    shapes = {'M': (S, n, n), 'C': (S, n, n), 'G': (S, n), 'stiffness_forces': (S, n),
              'tau': (S, n)}
    if not isinstance(out, BatchTerms):
        raise ValueError('out must be a BatchTerms (from new_batch_terms)')
    for name, shape in shapes.items():
        a = getattr(out, name)
        if (not isinstance(a, np.ndarray) or a.dtype != np.float64 or a.shape != shape
                or not a.flags.c_contiguous or not a.flags.writeable):
            raise ValueError(f'out.{name} must be a writable C-contiguous float64 array '
                             f'of shape {shape}')


@dataclass(frozen=True)
class ModelInfo:
    """Describe a compiled model without its expressions (what a cache entry records)."""

    name: str
    method: str
    coordinates: Tuple[str, ...]
    actuated: Tuple[str, ...]
    large_coordinates: Tuple[str, ...]
    parameter_names: Tuple[str, ...]
    defaults: Tuple[float, ...]
    blocks: Tuple[Tuple[str, int, int], ...]
    parameters: int

    @property
    def size(self) -> int:
        """Return N."""
        return len(self.coordinates)

    def to_json(self) -> dict:
        """Return a JSON-ready dictionary."""
        return {'name': self.name, 'method': self.method,
                'coordinates': list(self.coordinates), 'actuated': list(self.actuated),
                'large_coordinates': list(self.large_coordinates),
                'parameter_names': list(self.parameter_names),
                'defaults': [float(v) for v in self.defaults],
                'blocks': [[b, int(r), int(c)] for b, r, c in self.blocks],
                'parameters': int(self.parameters)}

    @classmethod
    def from_json(cls, doc: Mapping) -> 'ModelInfo':
        """Return the info read back from :meth:`to_json` output (types checked)."""
        def names(key):
            value = doc[key]
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ValueError(f'{key} must be a list of strings')
            return tuple(value)
        defaults = doc['defaults']
        if (not isinstance(defaults, list)
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           for v in defaults)):
            raise ValueError('defaults must be a list of numbers')
        blocks = []
        for item in doc['blocks']:
            if (not isinstance(item, list) or len(item) != 3 or not isinstance(item[0], str)
                    or not all(isinstance(v, int) and v >= 0 for v in item[1:])):
                raise ValueError('blocks must be [name, rows, cols] lists')
            blocks.append((item[0], item[1], item[2]))
        info = cls(name=str(doc['name']), method=str(doc['method']),
                   coordinates=names('coordinates'), actuated=names('actuated'),
                   large_coordinates=names('large_coordinates'),
                   parameter_names=names('parameter_names'),
                   defaults=tuple(float(v) for v in defaults), blocks=tuple(blocks),
                   parameters=int(doc['parameters']))
        if len(info.defaults) != len(info.parameter_names):
            raise ValueError('defaults and parameter_names differ in length')
        return info


def model_info(model: SystemModel, parameter_symbols: Sequence[se.Basic]) -> ModelInfo:
    """Return the :class:`ModelInfo` of a derived model."""
    names = model.parameter_names
    return ModelInfo(
        name=model.system.name, method=model.method, coordinates=tuple(model.coordinates),
        actuated=tuple(model.actuated), large_coordinates=tuple(model.large_coordinates),
        parameter_names=tuple(names),
        defaults=tuple(float(model.system.parameters[k]) for k in names),
        blocks=tuple((k, v.rows, v.cols) for k, v in model.blocks.items()),
        parameters=len(parameter_symbols))


def parameter_symbols(model: SystemModel) -> Tuple[List[se.Basic], List[se.Basic]]:
    """Return (p's symbols: parameters, gravity, beam constants; the constant symbols)."""
    constant_syms = sorted(model.constants, key=str)
    syms = ([symbol(p) for p in model.parameter_names] + list(model.gravity_symbols)
            + constant_syms)
    return syms, constant_syms


# -- kernels: compiled C ------------------------------------------------------------------------


def _ptr(array: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(array.ctypes.data)


class CompiledKernels:
    """Call the kernels of a shared library made by :mod:`serialdyn_ros.core.codegen`."""

    backend = 'c'

    def __init__(self, path: str, info: ModelInfo) -> None:
        """Load ``path`` (already verified by the caller) for a model described by ``info``."""
        self.path = path
        # PyDLL keeps the GIL during the (short) per-state calls; CDLL releases it for batches.
        self._lib = ctypes.PyDLL(path)
        self._batch_lib = ctypes.CDLL(path)
        for name in ('sd_prepare', 'sd_constant', 'sd_mass_gravity', 'sd_terms', 'sd_blocks',
                     'sd_energy'):
            getattr(self._lib, name).restype = None
        for name in ('sd_mass_gravity_batch', 'sd_terms_batch'):
            getattr(self._batch_lib, name).restype = ctypes.c_int
        self._terms = self._lib.sd_terms
        self._mass_gravity = self._lib.sd_mass_gravity
        n = info.size
        layout = (ctypes.c_long * 6)()
        self._lib.sd_layout.restype = None
        self._lib.sd_layout(layout)
        expected = (n, len(info.actuated), info.parameters, len(info.parameter_names),
                    sum(r * c for _, r, c in info.blocks), int(codegen.CODEGEN_VERSION))
        if tuple(layout) != expected:
            raise codegen.CodegenError(f'library {path} has layout {tuple(layout)}, '
                                       f'expected {expected}')
        self.n = n
        self.info = info
        self.nterms = 2 * n * n + 3 * n
        self.nconst = n * n + n * len(info.actuated)
        self._lib.sd_vector_width.restype = ctypes.c_int
        self.vector_width = int(self._lib.sd_vector_width())

    def prepare(self, values: np.ndarray) -> np.ndarray:
        """Return p for the parameter values."""
        values = np.ascontiguousarray(values, dtype=float)
        p = np.zeros(self.info.parameters)
        self._lib.sd_prepare(_ptr(values), _ptr(p))
        return p

    def constant(self, p: np.ndarray) -> np.ndarray:
        """Return K and B, flat."""
        out = np.zeros(self.nconst)
        self._lib.sd_constant(_ptr(p), _ptr(out))
        return out

    def blocks(self, q: np.ndarray, p: np.ndarray, total: int) -> np.ndarray:
        """Return the blocks, flat."""
        q = np.ascontiguousarray(q, dtype=float)
        out = np.zeros(total)
        self._lib.sd_blocks(_ptr(q), _ptr(p), _ptr(out))
        return out

    def energy(self, q: np.ndarray, qd: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Return (T, V_g, V_e)."""
        q = np.ascontiguousarray(q, dtype=float)
        qd = np.ascontiguousarray(qd, dtype=float)
        out = np.zeros(3)
        self._lib.sd_energy(_ptr(q), _ptr(qd), _ptr(p), _ptr(out))
        return out

    def mass_gravity_batch(self, Q: np.ndarray, p: np.ndarray, threads: int = 1):
        """Return (M, G) of S states."""
        S, n = Q.shape[0], self.n
        M = np.empty((S, n, n))
        G = np.empty((S, n))
        self._batch_lib.sd_mass_gravity_batch(ctypes.c_long(S), ctypes.c_int(threads), _ptr(Q),
                                              _ptr(p), _ptr(M), _ptr(G))
        return M, G

    def terms_batch(self, Q, QD, QDD, p, threads: int = 1,
                    out: Optional[BatchTerms] = None) -> BatchTerms:
        """Return the terms of S states (into ``out`` when given, already checked)."""
        S, n = Q.shape[0], self.n
        if out is None:
            out = new_batch_terms(S, n)
        self._batch_lib.sd_terms_batch(
            ctypes.c_long(S), ctypes.c_int(threads), _ptr(Q), _ptr(QD),
            None if QDD is None else _ptr(QDD), _ptr(p),
            _ptr(out.M), _ptr(out.C), _ptr(out.G), _ptr(out.stiffness_forces), _ptr(out.tau))
        return out


_LIBRARY_DIR: Optional[str] = None
_LIBRARIES: Dict[str, str] = {}
_LIBRARY_LOCK = threading.Lock()


def _library_dir() -> str:
    global _LIBRARY_DIR
    if _LIBRARY_DIR is None:
        _LIBRARY_DIR = tempfile.mkdtemp(prefix='serialdyn-lib-')
        atexit.register(shutil.rmtree, _LIBRARY_DIR, ignore_errors=True)
    return _LIBRARY_DIR


def compile_in_memory(source: codegen.GeneratedSource) -> str:
    """Compile ``source`` into this process's private temporary directory (memoised)."""
    digest = source.sha256
    with _LIBRARY_LOCK:
        path = _LIBRARIES.get(digest)
        if path is None or not os.path.exists(path):
            path = os.path.join(_library_dir(), f'{digest[:32]}.so')
            codegen.compile_source(source.text, path)
            _LIBRARIES[digest] = path
    return path


# -- kernels: symengine Lambdify ----------------------------------------------------------------
def _lambdify(args: Sequence[se.Basic], exprs: Sequence[se.Basic], backend: str):
    if backend == 'llvm':
        return se.Lambdify(list(args), list(exprs), cse=True, backend='llvm', opt_level=2)
    return se.Lambdify(list(args), list(exprs), cse=True, backend='lambda')


class LambdifyKernels:
    """Evaluate a model with symengine's ``Lambdify`` (``llvm`` or ``lambda``) and numpy."""

    def __init__(self, model: SystemModel, params: Sequence[se.Basic],
                 constant_syms: Sequence[se.Basic], backend: str) -> None:
        """Compile M, G and the nonzero entries of dM/dq into one function."""
        self.backend = backend
        self.model = model
        n = model.size
        self.n = n
        q, qd = list(model.q), list(model.qd)
        self._params = list(params)
        self._q = q
        self._qd = qd
        M = model.M
        upper = [(r, c) for r in range(n) for c in range(r, n)]
        exprs = [M[r, c] for r, c in upper] + flatten(model.G)
        d_index = []
        for i, x in enumerate(q):
            for r, c in upper:
                e = M[r, c].diff(x)
                if e != 0:
                    d_index.append((i, r, c))
                    exprs.append(e)
        self._upper = np.array(upper, dtype=int).reshape(-1, 2)
        self._nu = len(upper)
        self._d = np.array(d_index, dtype=int).reshape(-1, 3)
        self._f = _lambdify(q + self._params, exprs, backend)
        nv = len(model.parameter_names)
        # Lambdify needs at least one argument: a description may have no parameters.
        self._values_args = self._params[:nv] or [se.Dummy('no_parameters')]
        prep = list(model.gravity) + [model.constants[c] for c in constant_syms]
        self._f_prepare = _lambdify(self._values_args, prep, backend)
        self._f_const = _lambdify(self._params, flatten(model.K) + flatten(model.B), backend)
        self._f_blocks = None
        self._f_potential = None

    def prepare(self, values: np.ndarray) -> np.ndarray:
        """Return p for the parameter values."""
        values = np.asarray(values, dtype=float).ravel()
        args = values if values.size else np.zeros(1)
        extra = np.asarray(self._f_prepare(args), dtype=float).ravel()
        return np.concatenate([values, extra])

    def constant(self, p: np.ndarray) -> np.ndarray:
        """Return K and B, flat."""
        return np.asarray(self._f_const(p), dtype=float).ravel()

    def _unpack(self, raw: np.ndarray, qd: Optional[np.ndarray]):
        """Return M (..., N, N), G, and C when ``qd`` is given, from raw rows (..., k)."""
        n, nu = self.n, self._nu
        lead = raw.shape[:-1]
        M = np.empty(lead + (n, n))
        r, c = self._upper[:, 0], self._upper[:, 1]
        M[..., r, c] = raw[..., :nu]
        M[..., c, r] = raw[..., :nu]
        G = raw[..., nu:nu + n]
        if qd is None:
            return M, G, None
        D = np.zeros(lead + (n, n, n))
        i, a, b = self._d[:, 0], self._d[:, 1], self._d[:, 2]
        vals = raw[..., nu + n:]
        D[..., i, a, b] = vals
        D[..., i, b, a] = vals
        Mdot = np.einsum('...ikj,...i->...kj', D, qd)
        W = np.einsum('...abi,...i->...ab', D, qd)
        C = 0.5 * (Mdot + np.swapaxes(W, -1, -2) - W)
        return M, G, C

    def evaluate(self, q, qd, p):
        """Return M, G and (when qd is not None) C at one state or a batch of states."""
        q = np.asarray(q, dtype=float)
        args = np.concatenate([q, np.broadcast_to(p, q.shape[:-1] + p.shape)], axis=-1)
        raw = np.asarray(self._f(args), dtype=float)
        return self._unpack(raw.reshape(q.shape[:-1] + (-1,)), qd)

    def blocks(self, q: np.ndarray, p: np.ndarray, total: int) -> np.ndarray:
        """Return the blocks, flat."""
        if self._f_blocks is None:
            self._f_blocks = _lambdify(
                self._q + self._params,
                [e for v in self.model.blocks.values() for e in flatten(v)], self.backend)
        return np.asarray(self._f_blocks(np.concatenate([q, p])), dtype=float).ravel()

    def energy(self, q: np.ndarray, qd: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Return (T, V_g, V_e) (V_e from the constant K, done by the caller)."""
        if self._f_potential is None:
            self._f_potential = _lambdify(self._q + self._params,
                                          [self.model.gravity_potential], self.backend)
        M = self.evaluate(q, None, p)[0]
        vg = float(np.asarray(self._f_potential(np.concatenate([q, p]))).ravel()[0])
        return np.array([0.5 * qd @ M @ qd, vg, np.nan])


# -- backend selection ---------------------------------------------------------------------------
_AVAILABLE: Optional[Tuple[str, ...]] = None


def _compiler_works() -> bool:
    try:
        source = codegen.GeneratedSource(
            '#include <math.h>\n#if !defined(SD_PART) || SD_PART != 2\n'
            'void sd_probe(const double *x, double *y)'
            '{ y[0] = sin(x[0]) + sqrt(x[1]); }\n#endif\n', None)
        path = compile_in_memory(source)
        lib = ctypes.CDLL(path)
        x = np.array([0.0, 4.0])
        y = np.zeros(1)
        lib.sd_probe(_ptr(x), _ptr(y))
        return abs(y[0] - 2.0) < 1e-15
    except (codegen.CodegenError, OSError):
        return False


def available_backends() -> Tuple[str, ...]:
    """Return the numeric backends usable here, fastest first (``c``, ``llvm``, ``lambda``)."""
    global _AVAILABLE
    if _AVAILABLE is None:
        out = []
        if _compiler_works():
            out.append('c')
        x = se.Symbol('x')
        for name in ('llvm', 'lambda'):
            try:
                _lambdify([x], [x + 1], name)
                out.append(name)
            except (RuntimeError, ValueError, TypeError):
                continue
        _AVAILABLE = tuple(out)
    return _AVAILABLE


def resolve_backend(backend: str) -> str:
    """Return the concrete backend for ``backend`` ('auto' picks the fastest available)."""
    if backend == 'auto':
        return available_backends()[0]
    if backend not in BACKENDS:
        raise ValueError(f"backend must be 'auto' or one of {', '.join(BACKENDS)}, "
                         f'got {backend!r}')
    return backend


def _threads(threads: int) -> int:
    threads = int(threads)
    if threads < 0:
        raise ValueError(f'threads must be >= 0, got {threads}')
    return threads or (os.cpu_count() or 1)


# -- the numeric model ---------------------------------------------------------------------
class NumericModel:
    """Evaluate a :class:`SystemModel` at numeric states; parameters can change at run time."""

    def __init__(self, model: Optional[SystemModel],
                 values: Optional[Mapping[str, float]] = None,
                 gravity: Optional[Sequence[float]] = None, backend: str = 'auto', *,
                 _kernels=None, _info: Optional[ModelInfo] = None, _system=None) -> None:
        """Compile the model's terms for the chosen backend ('auto', 'c', 'llvm', 'lambda')."""
        self._model = model
        if _kernels is None:
            params, constant_syms = parameter_symbols(model)
            info = model_info(model, params)
            backend = resolve_backend(backend)
            if backend == 'c':
                try:
                    source = codegen.generate(model, params, constant_syms)
                    _kernels = CompiledKernels(compile_in_memory(source), info)
                except codegen.CodegenError:
                    # No usable compiler or an unprintable expression: fall back.
                    backend = next(b for b in available_backends() if b != 'c')
            if _kernels is None:
                _kernels = LambdifyKernels(model, params, constant_syms, backend)
            self._system = model.system
        else:
            info = _info
            self._system = _system
        self._kernels = _kernels
        self.info = info
        self.backend: str = _kernels.backend
        self.coordinates: Tuple[str, ...] = info.coordinates
        self.actuated: Tuple[str, ...] = info.actuated
        self.size: int = info.size
        self.parameter_names: Tuple[str, ...] = info.parameter_names
        self.values: Dict[str, float] = dict(zip(info.parameter_names, info.defaults))
        self.cache_status: str = 'disabled'
        self.build_seconds: Dict[str, float] = {}
        self.cache_note: str = ''
        self._n = info.size
        self._block_shapes = {k: (r, c) for k, r, c in info.blocks}
        self._block_total = sum(r * c for _, r, c in info.blocks)
        self._gravity_override: Optional[np.ndarray] = None
        self._lock = threading.Lock()
        n = self._n
        self._in = np.zeros((3, n))
        self._qin, self._qdin, self._qddin = self._in[0], self._in[1], self._in[2]
        self._tbuf = np.zeros(2 * n * n + 3 * n)
        self._mgbuf = np.zeros(n * n + n)
        self._p = np.zeros(info.parameters)
        self._in2 = self._in.reshape(-1)[:2 * n]
        self._in3 = self._in.reshape(-1)
        self._shape = (n,)
        self._compiled = self.backend == 'c'
        if self._compiled:
            self._c_terms = _kernels._terms
            self._c_mass_gravity = _kernels._mass_gravity
            self._c_blocks = _kernels._lib.sd_blocks
            self._blockbuf = np.zeros(max(self._block_total, 1))
            self._pblockbuf = _ptr(self._blockbuf)
            self._pq, self._pqd, self._pqdd = (_ptr(self._qin), _ptr(self._qdin),
                                               _ptr(self._qddin))
            self._pp = _ptr(self._p)
            self._ptbuf = _ptr(self._tbuf)
            self._pmgbuf = _ptr(self._mgbuf)
        self.set_values(values or {}, gravity)

    @property
    def model(self) -> SystemModel:
        """Return the symbolic SystemModel, derived on first use when loaded from a cache."""
        if self._model is None:
            from .pipeline import derive
            self._model = derive(self._system, self.info.method)
        return self._model

    @property
    def system(self):
        """Return the system description."""
        return self._system

    # -- parameters -------------------------------------------------------------------------
    def set_values(self, values: Mapping[str, float],
                   gravity: Optional[Sequence[float]] = None) -> None:
        """Override parameter values (and optionally gravity) without re-deriving."""
        unknown = sorted(set(values) - set(self.values))
        if unknown:
            raise KeyError(f'unknown parameter(s): {", ".join(unknown)}')
        new = dict(self.values)
        for k, v in values.items():
            v = float(v)
            if not np.isfinite(v):
                raise ValueError(f'parameter {k!r} must be finite, got {v}')
            new[k] = v
        override = self._gravity_override
        if gravity is not None:
            g = np.asarray(gravity, dtype=float).reshape(3)
            if not np.all(np.isfinite(g)):
                raise ValueError('gravity must be finite')
            override = g
        vector = np.array([new[k] for k in self.parameter_names], dtype=float)
        p = np.asarray(self._kernels.prepare(vector), dtype=float)
        nv = len(self.parameter_names)
        if override is not None:
            p[nv:nv + 3] = override
        if not np.all(np.isfinite(p)):
            raise ValueError('the parameter values give non-finite gravity or beam constants')
        n = self._n
        out = np.asarray(self._kernels.constant(p), dtype=float).ravel()
        damping = (damping_matrix(self._system, self.coordinates, new)
                   if self._system is not None else np.zeros((n, n)))
        with self._lock:
            self._gravity_override = override
            self.values = new
            self._p[:] = p
            self.gravity = p[nv:nv + 3].copy()
            self._K = out[:n * n].reshape(n, n).copy()
            self._B = out[n * n:].reshape(n, -1).copy()
            self._D = damping
            self._d = np.diag(damping).copy()
            self._damped = bool(np.any(self._d))

    # -- state checks -------------------------------------------------------------------------
    def _state(self, x, name: str) -> np.ndarray:
        arr = np.asarray(x, dtype=float).reshape(-1)
        if arr.shape[0] != self._n:
            raise ValueError(f'{name} must have {self._n} values ({", ".join(self.coordinates)})'
                             f', got {arr.shape[0]}')
        return arr

    def _states(self, X, name: str) -> np.ndarray:
        arr = np.ascontiguousarray(X, dtype=float)
        if arr.ndim == 1:
            arr = arr.reshape(1, -1)
        if arr.ndim != 2 or arr.shape[1] != self._n:
            raise ValueError(f'{name} must have shape (S, {self._n}) '
                             f'({", ".join(self.coordinates)}), got {np.shape(X)}')
        return arr

    # -- one state --------------------------------------------------------------------------
    def new_terms(self) -> Terms:
        """Return a zeroed :class:`Terms` to pass as ``out`` to :meth:`evaluate`."""
        return Terms(self._n)

    def evaluate(self, q, qd, qdd=None, out: Optional[Terms] = None) -> Terms:
        """
        Return ``M``, ``C``, ``G``, ``K q`` and ``M qdd + C qd + K q + G`` at one state.

        One fused kernel call computes all five; ``qdd`` defaults to zero.  With ``out`` (from
        :meth:`new_terms`) the results are written into it and no array is allocated.
        """
        shape = self._shape
        if type(q) is not np.ndarray or q.shape != shape:
            q = self._state(q, 'q')
        if type(qd) is not np.ndarray or qd.shape != shape:
            qd = self._state(qd, 'qd')
        if qdd is not None and (type(qdd) is not np.ndarray or qdd.shape != shape):
            qdd = self._state(qdd, 'qdd')
        if self._compiled:
            target = self._ptbuf
            if out is not None:
                if type(out) is not Terms or out._size != self._n or out._pointer is None:
                    raise ValueError(f'out must be a writable Terms of size {self._n} '
                                     '(from new_terms())')
                target = out._pointer
            with self._lock:
                if qdd is None:
                    np.concatenate((q, qd), out=self._in2)
                    self._c_terms(self._pq, self._pqd, None, self._pp, target)
                else:
                    np.concatenate((q, qd, qdd), out=self._in3)
                    self._c_terms(self._pq, self._pqd, self._pqdd, self._pp, target)
                if out is None:
                    out = Terms._wrap(self._tbuf.copy(), self._n)
            if self._damped:
                out.tau[:] += self._d * qd
            return out
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        M, G, C = self._kernels.evaluate(q, qd, self._p)
        result = out if out is not None else Terms(self._n)
        result.M[:] = M
        result.C[:] = C
        result.G[:] = G
        result.stiffness_forces[:] = self._K @ q
        tau = C @ qd + result.stiffness_forces + G
        if qdd is not None:
            tau = tau + M @ qdd
        if self._damped:
            tau = tau + self._d * qd
        result.tau[:] = tau
        return result

    def mass_and_gravity(self, q) -> Tuple[np.ndarray, np.ndarray]:
        """Return ``(M, G)`` at ``q`` from one call."""
        if type(q) is not np.ndarray or q.shape != self._shape:
            q = self._state(q, 'q')
        n = self._n
        if self._compiled:
            with self._lock:
                self._qin[:] = q
                self._c_mass_gravity(self._pq, self._pp, self._pmgbuf)
                out = self._mgbuf.copy()
            return out[:n * n].reshape(n, n), out[n * n:]
        M, G, _ = self._kernels.evaluate(q, None, self._p)
        return M, G.copy()

    def mass_matrix(self, q) -> np.ndarray:
        """Return the inertia matrix ``M(q)``."""
        return self.mass_and_gravity(q)[0]

    def gravity_vector(self, q) -> np.ndarray:
        """Return the gravity forces ``G(q)``."""
        return self.mass_and_gravity(q)[1]

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """Return the Coriolis matrix ``C(q, qd)``."""
        if not self._compiled:
            return self.evaluate(q, qd).C
        shape = self._shape
        if type(q) is not np.ndarray or q.shape != shape:
            q = self._state(q, 'q')
        if type(qd) is not np.ndarray or qd.shape != shape:
            qd = self._state(qd, 'qd')
        n = self._n
        with self._lock:
            np.concatenate((q, qd), out=self._in2)
            self._c_terms(self._pq, self._pqd, None, self._pp, self._ptbuf)
            return self._tbuf[n * n:2 * n * n].reshape(n, n).copy()

    def stiffness_matrix(self) -> np.ndarray:
        """Return ``K``."""
        return self._K.copy()

    def input_matrix(self) -> np.ndarray:
        """Return ``B``."""
        return self._B.copy()

    def damping_matrix(self) -> np.ndarray:
        """Return the constant damping matrix ``D`` (zero without damping or friction)."""
        return self._D.copy()

    def damping_forces(self, qd) -> np.ndarray:
        """Return ``D qd``."""
        return self._d * self._state(qd, 'qd')

    def stiffness_forces(self, q) -> np.ndarray:
        """Return ``K q``."""
        return self._K @ self._state(q, 'q')

    def generalized_forces(self, q, qd, qdd=None) -> np.ndarray:
        """Return ``M qdd + C qd + D qd + K q + G`` (``qdd`` defaults to zero)."""
        return self.evaluate(q, qd, qdd).tau

    def blocks(self, q) -> Dict[str, np.ndarray]:
        """Return the composition blocks ``M_L``, ``M_LS``, ``M_cp``, ``M_S`` at ``q``."""
        if self._compiled:
            if type(q) is not np.ndarray or q.shape != self._shape:
                q = self._state(q, 'q')
            with self._lock:
                self._qin[:] = q
                self._c_blocks(self._pq, self._pp, self._pblockbuf)
                out = self._blockbuf.copy()
        else:
            out = self._kernels.blocks(self._state(q, 'q'), self._p.copy(), self._block_total)
        result, start = {}, 0
        for name, (r, c) in self._block_shapes.items():
            result[name] = out[start:start + r * c].reshape(r, c)
            start += r * c
        return result

    def energies(self, q, qd) -> Tuple[float, float, float]:
        """Return (kinetic, gravity potential, elastic potential)."""
        q = self._state(q, 'q')
        qd = self._state(qd, 'qd')
        t, vg, ve = self._kernels.energy(q, qd, self._p.copy())
        if not np.isfinite(ve):
            ve = 0.5 * q @ self._K @ q
        return float(t), float(vg), float(ve)

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """Return ``qdd`` solving ``M qdd = B tau - C qd - D qd - K q - G``."""
        terms = self.evaluate(q, qd)
        rhs = self._B @ np.asarray(tau, dtype=float) - terms.tau
        return np.linalg.solve(terms.M, rhs)

    # -- many states --------------------------------------------------------------------------
    def new_batch_terms(self, count: int) -> BatchTerms:
        """Return uninitialised :class:`BatchTerms` to pass as ``out`` to evaluate_batch."""
        return new_batch_terms(count, self._n)

    def evaluate_batch(self, Q, QD, QDD=None, threads: int = 1,
                       out: Optional[BatchTerms] = None) -> BatchTerms:
        """
        Return the terms of S states (rows of ``Q``, ``QD``, ``QDD``), one kernel call.

        ``threads`` > 1 splits the states over that many threads (``c`` backend; ignored
        by the others); 0 means one per CPU.  ``out`` (from :meth:`new_batch_terms`)
        receives the results without allocating.
        """
        Q = self._states(Q, 'Q')
        QD = self._states(QD, 'QD')
        if QD.shape != Q.shape:
            raise ValueError(f'QD must have the shape of Q {Q.shape}, got {QD.shape}')
        if QDD is not None:
            QDD = self._states(QDD, 'QDD')
            if QDD.shape != Q.shape:
                raise ValueError(f'QDD must have the shape of Q {Q.shape}, got {QDD.shape}')
        if out is not None:
            _check_batch_out(out, Q.shape[0], self._n)
        if self.backend == 'c':
            result = self._kernels.terms_batch(Q, QD, QDD, self._p.copy(), _threads(threads),
                                               out)
            if self._damped:
                result.tau[...] += QD * self._d
            return result
        M, G, C = self._kernels.evaluate(Q, QD, self._p)
        Kq = Q @ self._K.T
        tau = np.einsum('skj,sj->sk', C, QD) + Kq + G
        if QDD is not None:
            tau = tau + np.einsum('skj,sj->sk', M, QDD)
        if self._damped:
            tau = tau + QD * self._d
        result = BatchTerms(M, C, np.ascontiguousarray(G), Kq, tau)
        if out is None:
            return result
        for name in ('M', 'C', 'G', 'stiffness_forces', 'tau'):
            getattr(out, name)[...] = getattr(result, name)
        return out

    def mass_matrix_batch(self, Q, threads: int = 1) -> np.ndarray:
        """Return ``M`` at S states (S x N x N)."""
        return self._mass_gravity_batch(Q, threads)[0]

    def gravity_batch(self, Q, threads: int = 1) -> np.ndarray:
        """Return ``G`` at S states (S x N)."""
        return self._mass_gravity_batch(Q, threads)[1]

    def coriolis_batch(self, Q, QD, threads: int = 1) -> np.ndarray:
        """Return ``C`` at S states (S x N x N)."""
        return self.evaluate_batch(Q, QD, threads=threads).C

    def _mass_gravity_batch(self, Q, threads: int):
        Q = self._states(Q, 'Q')
        if self.backend == 'c':
            return self._kernels.mass_gravity_batch(Q, self._p.copy(), _threads(threads))
        M, G, _ = self._kernels.evaluate(Q, None, self._p)
        return M, np.ascontiguousarray(G)
