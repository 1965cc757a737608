r"""
The ``c`` backend: generated C compiled in memory and called through ctypes.

A :class:`SharedLibrary` is one loaded library file in this process's private temporary
directory (``$TMPDIR/serialdyn-<pid>-*``, mode 0700).  It is shared by every model that
uses the same library (a model and its :meth:`~serialdyn_ros.core.evaluate.NumericModel.
with_values` siblings, or two loads of the same cache entry) and unloaded (``dlclose``),
its file removed, when the last of them is gone, so rebuilding a model again and again
keeps the number of mapped libraries and temporary files bounded.  Directories left by
processes that died without cleaning up are removed when the next process creates its own.

==========================  =================================================
Kernel (C, see codegen)     Python
==========================  =================================================
``sd_terms``                :meth:`BoundCompiled.evaluate_into` (GIL kept)
``sd_mass_gravity``         :meth:`BoundCompiled.mass_gravity`
``sd_blocks``, ``sd_energy``  :meth:`BoundCompiled.blocks`, ``energy``
``sd_*_batch``              batch methods (GIL released, POSIX threads)
==========================  =================================================
"""

from __future__ import annotations

import _ctypes
import atexit
import ctypes
import hashlib
import os
import shutil
import stat
import tempfile
import threading
from typing import Optional, Tuple
import weakref

import numpy as np

from .. import codegen, compiler
from ..cache_files import process_alive
from ..model_info import ModelInfo
from ..terms import BatchTerms, Data, new_batch_terms, pointer

PRIVATE_PREFIX = 'serialdyn-'

_private_lock = threading.Lock()
_private_dir: Optional[str] = None
_private_pid: Optional[int] = None


def remove_stale_private_dirs(root: Optional[str] = None) -> int:
    """
    Remove ``serialdyn-<pid>-*`` directories of ours whose process is gone; return how many.

    Only directories owned by this user, not symbolic links, whose name carries the pid of a
    process that no longer exists are removed.
    """
    root = root or tempfile.gettempdir()
    removed = 0
    try:
        names = os.listdir(root)
    except OSError:
        return 0
    for name in names:
        if not name.startswith(PRIVATE_PREFIX):
            continue
        pid_text = name[len(PRIVATE_PREFIX):].split('-', 1)[0]
        if not pid_text.isdigit() or int(pid_text) == os.getpid():
            continue
        path = os.path.join(root, name)
        try:
            st = os.lstat(path)
        except OSError:
            continue
        if (not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid()
                or process_alive(int(pid_text))):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed += not os.path.lexists(path)
    return removed


def private_dir() -> str:
    """Return this process's private directory for libraries (created on first use)."""
    global _private_dir, _private_pid
    with _private_lock:
        if (_private_dir is None or _private_pid != os.getpid()
                or not os.path.isdir(_private_dir)):
            remove_stale_private_dirs()
            _private_dir = tempfile.mkdtemp(prefix=f'{PRIVATE_PREFIX}{os.getpid()}-')
            _private_pid = os.getpid()
            atexit.register(shutil.rmtree, _private_dir, ignore_errors=True)
        return _private_dir


def _unload(handles: Tuple[int, ...], path: Optional[str]) -> None:
    for handle in handles:
        try:
            _ctypes.dlclose(handle)
        except OSError:
            pass
    if path is not None:
        try:
            os.unlink(path)
        except OSError:
            pass


class SharedLibrary:
    """One loaded library: unloaded and its private file removed when no longer used."""

    def __init__(self, path: str, owned: bool) -> None:
        """Load ``path`` (``owned``: a private file to remove when unloaded)."""
        self.path = path
        self.compile_result: Optional[compiler.CompileResult] = None
        # PyDLL keeps the GIL during the (short) per-state calls; CDLL releases it for batches.
        self.per_state = ctypes.PyDLL(path)
        self.batch = ctypes.CDLL(path)
        self._finalizer = weakref.finalize(
            self, _unload, (self.per_state._handle, self.batch._handle),
            path if owned else None)
        # Not at interpreter exit: a thread may still be inside a kernel; the private
        # directory is removed then anyway.
        self._finalizer.atexit = False


_compiled: 'weakref.WeakValueDictionary[str, SharedLibrary]' = weakref.WeakValueDictionary()
_loaded: 'weakref.WeakValueDictionary[str, SharedLibrary]' = weakref.WeakValueDictionary()
_library_lock = threading.Lock()


def compile_library(source: codegen.GeneratedSource
                    ) -> Tuple[SharedLibrary, compiler.CompileResult]:
    """
    Compile ``source`` into the private directory and load it (shared while it is in use).

    Return the library and how it was compiled (level, flags, a note when degraded).
    """
    digest = source.sha256
    with _library_lock:
        library = _compiled.get(digest)
        if library is not None:
            return library, library.compile_result
        fd, path = tempfile.mkstemp(prefix=f'{digest[:16]}-', suffix='.so', dir=private_dir())
        os.close(fd)
        try:
            result = compiler.compile_source(source.text, path)
            library = SharedLibrary(path, owned=True)
        except BaseException:
            _unload((), path)
            raise
        library.compile_result = result
        if not result.degraded:     # a degraded build is never handed out again
            _compiled[digest] = library
        return library, result


def load_library_bytes(data: bytes) -> SharedLibrary:
    """Load verified library bytes from a private copy (shared while it is in use)."""
    digest = hashlib.sha256(data).hexdigest()
    with _library_lock:
        library = _loaded.get(digest)
        if library is not None:
            return library
        fd, path = tempfile.mkstemp(prefix=f'{digest[:16]}-', suffix='.so', dir=private_dir())
        try:
            with os.fdopen(fd, 'wb') as handle:
                handle.write(data)
            library = SharedLibrary(path, owned=True)
        except BaseException:
            _unload((), path)
            raise
        _loaded[digest] = library
        return library


def compiler_works() -> bool:
    """Return True when a C library compiles, loads and computes right here."""
    source = codegen.GeneratedSource(
        '#include <math.h>\n#if !defined(SD_PART) || SD_PART <= 1\n'
        'void sd_probe(const double *x, double *y)'
        '{ y[0] = sin(x[0]) + sqrt(x[1]); }\n#endif\n', None)
    try:
        library, _ = compile_library(source)
        x = np.array([0.0, 4.0])
        y = np.zeros(1)
        library.batch.sd_probe(pointer(x), pointer(y))
    except (codegen.CodegenError, OSError):
        return False
    return abs(y[0] - 2.0) < 1e-15


class CompiledKernels:
    """Call the kernels of a shared library made by :mod:`serialdyn_ros.core.codegen`."""

    backend = 'c'

    def __init__(self, library: SharedLibrary, info: ModelInfo) -> None:
        """Use ``library`` (verified by the caller) for a model described by ``info``."""
        self.library = library
        per_state, batch = library.per_state, library.batch
        for name in ('sd_prepare', 'sd_constant', 'sd_mass_gravity', 'sd_terms', 'sd_blocks',
                     'sd_energy', 'sd_layout'):
            getattr(per_state, name).restype = None
        for name in ('sd_mass_gravity_batch', 'sd_terms_batch'):
            getattr(batch, name).restype = ctypes.c_int
        per_state.sd_vector_width.restype = ctypes.c_int
        n = info.size
        layout = (ctypes.c_long * 6)()
        per_state.sd_layout(layout)
        expected = (n, len(info.actuated), info.parameters, len(info.parameter_names),
                    sum(r * c for _, r, c in info.blocks), int(codegen.CODEGEN_VERSION))
        if tuple(layout) != expected:
            raise codegen.CodegenError(f'library {library.path} has layout {tuple(layout)}, '
                                       f'expected {expected}')
        self.size = n
        self.info = info
        self.vector_width = int(per_state.sd_vector_width())
        self.terms_function = per_state.sd_terms
        self.mass_gravity_function = per_state.sd_mass_gravity
        self.blocks_function = per_state.sd_blocks
        self.energy_function = per_state.sd_energy
        self.terms_batch_function = batch.sd_terms_batch
        self.mass_gravity_batch_function = batch.sd_mass_gravity_batch
        self._prepare = per_state.sd_prepare
        self._constant = per_state.sd_constant

    def prepare(self, values: np.ndarray) -> np.ndarray:
        """Return p for the parameter values."""
        values = np.ascontiguousarray(values, dtype=float)
        p = np.zeros(self.info.parameters)
        self._prepare(pointer(values), pointer(p))
        return p

    def constant(self, p: np.ndarray) -> np.ndarray:
        """Return K and B, flat."""
        out = np.zeros(self.size * self.size + self.size * len(self.info.actuated))
        self._constant(pointer(p), pointer(out))
        return out

    def bind(self, p: np.ndarray, K: np.ndarray) -> 'BoundCompiled':
        """Return the kernels with the parameter vector ``p`` fixed (``K`` is in the C)."""
        return BoundCompiled(self, p)


class BoundCompiled:
    """The kernels of :class:`CompiledKernels` at one parameter vector (no shared state)."""

    def __init__(self, kernels: CompiledKernels, p: np.ndarray) -> None:
        """Keep ``p`` (a read-only array owned by the model) and its address."""
        self.kernels = kernels
        self._p = p
        self._p_pointer = pointer(p)
        n = kernels.size
        self._size = n
        self._block_total = sum(r * c for _, r, c in kernels.info.blocks)
        self._terms = kernels.terms_function
        self._mass_gravity = kernels.mass_gravity_function

    def evaluate_into(self, q: np.ndarray, qd: np.ndarray, qdd: Optional[np.ndarray],
                      data: Data) -> None:
        """Write M, C, G, K q and tau at one state into ``data`` (one kernel call)."""
        if qdd is None:
            np.concatenate((q, qd), out=data.state_pair)
            self._terms(data.q_pointer, data.qd_pointer, None, self._p_pointer,
                        data.buffer_pointer)
        else:
            np.concatenate((q, qd, qdd), out=data.state_triple)
            self._terms(data.q_pointer, data.qd_pointer, data.qdd_pointer, self._p_pointer,
                        data.buffer_pointer)

    def mass_gravity(self, q: np.ndarray, scratch: Data) -> Tuple[np.ndarray, np.ndarray]:
        """Return fresh (M, G) at ``q`` (``scratch``: the calling thread's workspace)."""
        n = self._size
        scratch.inputs[0] = q
        self._mass_gravity(scratch.q_pointer, self._p_pointer, scratch.buffer_pointer)
        out = scratch.buffer[:n * n + n].copy()
        return out[:n * n].reshape(n, n), out[n * n:]

    def coriolis(self, q: np.ndarray, qd: np.ndarray, scratch: Data) -> np.ndarray:
        """Return a fresh C at ``(q, qd)`` (``scratch``: the calling thread's workspace)."""
        self.evaluate_into(q, qd, None, scratch)
        return scratch.C.copy()

    def blocks(self, q: np.ndarray) -> np.ndarray:
        """Return the blocks at ``q``, flat."""
        q = np.ascontiguousarray(q, dtype=float)
        out = np.zeros(max(self._block_total, 1))
        self.kernels.blocks_function(pointer(q), self._p_pointer, pointer(out))
        return out[:self._block_total]

    def energy(self, q: np.ndarray, qd: np.ndarray) -> Tuple[float, float, float]:
        """Return (T, V_g, V_e)."""
        q = np.ascontiguousarray(q, dtype=float)
        qd = np.ascontiguousarray(qd, dtype=float)
        out = np.zeros(3)
        self.kernels.energy_function(pointer(q), pointer(qd), self._p_pointer, pointer(out))
        return float(out[0]), float(out[1]), float(out[2])

    def terms_batch(self, Q: np.ndarray, QD: np.ndarray, QDD: Optional[np.ndarray],
                    threads: int, out: Optional[BatchTerms]) -> BatchTerms:
        """Return the terms of S states (into ``out`` when given, already checked)."""
        S = Q.shape[0]
        if out is None:
            out = new_batch_terms(S, self._size)
        self.kernels.terms_batch_function(
            ctypes.c_long(S), ctypes.c_int(threads), pointer(Q), pointer(QD),
            None if QDD is None else pointer(QDD), self._p_pointer,
            pointer(out.M), pointer(out.C), pointer(out.G), pointer(out.stiffness_forces),
            pointer(out.tau))
        return out

    def mass_gravity_batch(self, Q: np.ndarray, threads: int) -> Tuple[np.ndarray, np.ndarray]:
        """Return (M, G) of S states."""
        S, n = Q.shape[0], self._size
        M = np.empty((S, n, n))
        G = np.empty((S, n))
        self.kernels.mass_gravity_batch_function(ctypes.c_long(S), ctypes.c_int(threads),
                                                 pointer(Q), self._p_pointer, pointer(M),
                                                 pointer(G))
        return M, G
