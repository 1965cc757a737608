r"""
Evaluate a derived model numerically: an immutable model and per-caller workspaces.

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + D \dot q + K q + G(q) = B \tau

==============================  ==========  ================================================
Method                          Shape       Meaning
==============================  ==========  ================================================
``create_data()``               -           a :class:`~serialdyn_ros.core.terms.Data`
                                            workspace for ``evaluate(out=)``
``evaluate(q, qd, qdd, out)``   -           M, C, G, K q, tau of one state, one call
                                            (tau includes :math:`D \dot q`)
``mass_matrix(q)``              N x N       :math:`M`
``coriolis_matrix(q, qd)``      N x N       :math:`C` (Christoffel form)
``gravity_vector(q)``           N           :math:`G = \partial V_g / \partial q`
``mass_and_gravity(q)``         -           ``(M, G)`` from one call
``stiffness_matrix()``          N x N       :math:`K`
``damping_matrix()``            N x N       :math:`D` (constant, diagonal), see
                                            :mod:`serialdyn_ros.core.damping`
``input_matrix()``              N x n_j     :math:`B`
``generalized_forces``          N           :math:`M \ddot q + C \dot q + D \dot q + K q + G`
``blocks(q)``                   -           ``M_L``, ``M_LS``, ``M_cp``, ``M_S``
``energies(q, qd)``             3           kinetic, gravity and elastic potential
``forward_dynamics``            N           :math:`\ddot q` for efforts :math:`\tau`
``evaluate_batch(Q, QD, QDD)``  S x ...     :class:`~serialdyn_ros.core.terms.BatchTerms`
``mass_matrix_batch(Q)``        S x N x N   also ``gravity_batch(Q)``, ``coriolis_batch``
``with_values(values, g)``      -           a new model with other parameter values
==============================  ==========  ================================================

A :class:`NumericModel` is immutable (Pinocchio's ``Model``): its kernels, its
:class:`~serialdyn_ros.core.model_info.ModelInfo`, its parameter values, gravity, ``K`` and
``B`` never change after construction, so any number of threads may use it at once.
:meth:`NumericModel.with_values` returns a new model that shares the compiled kernels.
``evaluate(..., out=data)`` writes into the caller's workspace (one per thread; no lock),
every other method allocates its results.

The Coriolis matrix is computed from the derivatives :math:`D_i = \partial M/\partial q_i`
contracted with :math:`\dot q` (see :mod:`serialdyn_ros.core.codegen`).  Parameters are
inputs of the compiled functions, so a mass or gravity changes without re-deriving; the
beam-mode constants are computed from them.  :func:`compile_model` makes a model from a
symbolic :class:`~serialdyn_ros.core.model.SystemModel` (backends in
:mod:`serialdyn_ros.core.backends`); :func:`serialdyn_ros.core.pipeline.build_model` adds
the cache.
"""

from __future__ import annotations

import os
import threading
from types import MappingProxyType
from typing import Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

from .backends import build_kernels, Kernels
from .damping import damping_matrix
from .description import System
from .model import SystemModel
from .model_info import ModelInfo
from .terms import BatchTerms, check_batch_out, Data, new_batch_terms


def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=float)
    array.flags.writeable = False
    return array


def _threads(threads: int) -> int:
    threads = int(threads)
    if threads < 0:
        raise ValueError(f'threads must be >= 0, got {threads}')
    return threads or (os.cpu_count() or 1)


class NumericModel:
    """Evaluate a compiled model at numeric states (immutable; see :meth:`with_values`)."""

    _sealed = False

    def __init__(self, kernels: Kernels, info: ModelInfo, system: System,
                 values: Optional[Mapping[str, float]] = None,
                 gravity: Optional[Sequence[float]] = None) -> None:
        """
        Use ``kernels`` (of a model described by ``info``) at the description's defaults.

        ``values`` override parameter defaults by name (unknown names raise KeyError,
        non-finite values ValueError); ``gravity`` overrides the description's gravity.
        """
        defaults = dict(zip(info.parameter_names, info.defaults))
        unknown = sorted(set(values or {}) - set(defaults))
        if unknown:
            raise KeyError(f'unknown parameter(s): {", ".join(unknown)}')
        for name, value in (values or {}).items():
            value = float(value)
            if not np.isfinite(value):
                raise ValueError(f'parameter {name!r} must be finite, got {value}')
            defaults[name] = value
        override = None
        if gravity is not None:
            override = np.asarray(gravity, dtype=float).reshape(3)
            if not np.all(np.isfinite(override)):
                raise ValueError('gravity must be finite')
            override = _read_only(override)
        names = info.parameter_names
        p = np.array(kernels.prepare(np.array([defaults[k] for k in names], dtype=float)),
                     dtype=float)
        count = len(names)
        if override is not None:
            p[count:count + 3] = override
        if not np.all(np.isfinite(p)):
            raise ValueError('the parameter values give non-finite gravity or beam constants')
        n = info.size
        constant = np.asarray(kernels.constant(p), dtype=float).ravel()
        self._kernels = kernels
        self.info = info
        self._system = system
        self.backend: str = kernels.backend
        self.vector_width: int = kernels.vector_width
        self.coordinates: Tuple[str, ...] = info.coordinates
        self.actuated: Tuple[str, ...] = info.actuated
        self.size: int = n
        self.parameter_names: Tuple[str, ...] = names
        self.values: Mapping[str, float] = MappingProxyType(defaults)
        self._p = _read_only(p)
        self.gravity: np.ndarray = _read_only(p[count:count + 3])
        self._gravity_override = override
        self._K = _read_only(constant[:n * n].reshape(n, n))
        self._B = _read_only(constant[n * n:].reshape(n, -1))
        self._D = _read_only(damping_matrix(system, info.coordinates, defaults))
        self._damping = _read_only(np.diag(self._D))
        self._damped = bool(np.any(self._damping))
        self._bound = kernels.bind(self._p, self._K)
        self._evaluate_into = self._bound.evaluate_into
        self._shape = (n,)
        self._block_shapes = tuple((k, r, c) for k, r, c in info.blocks)
        self._local = threading.local()     # per-thread scratch inputs (no lock)
        self._sealed = True

    def __setattr__(self, name: str, value) -> None:
        """Refuse changes after construction (use :meth:`with_values`)."""
        if self._sealed:
            raise AttributeError(f'NumericModel is immutable (cannot set {name!r}); '
                                 'use with_values() for other parameter values')
        super().__setattr__(name, value)

    @property
    def system(self) -> System:
        """Return the system description."""
        return self._system

    @property
    def parameter_vector(self) -> np.ndarray:
        """Return (a copy of) the kernels' parameter vector p = (values, gravity, constants)."""
        return self._p.copy()

    @property
    def kernels(self) -> Kernels:
        """Return the backend's kernels (shared with every :meth:`with_values` model)."""
        return self._kernels

    def with_values(self, values: Mapping[str, float],
                    gravity: Optional[Sequence[float]] = None) -> 'NumericModel':
        """
        Return a model with these parameter values (and gravity), sharing the kernels.

        ``values`` update this model's values by name; ``gravity`` replaces the gravity
        vector (by default this model's gravity override, if any, is kept).  Unknown
        names raise KeyError, non-finite numbers ValueError; this model is unchanged.
        """
        merged = dict(self.values)
        unknown = sorted(set(values) - set(merged))
        if unknown:
            raise KeyError(f'unknown parameter(s): {", ".join(unknown)}')
        merged.update(values)
        return NumericModel(self._kernels, self.info, self._system, merged,
                            self._gravity_override if gravity is None else gravity)

    # -- state checks -------------------------------------------------------------------------
    def _state(self, x, name: str) -> np.ndarray:
        arr = np.ascontiguousarray(x, dtype=float).reshape(-1)
        if arr.shape[0] != self.size:
            raise ValueError(f'{name} must have {self.size} values '
                             f'({", ".join(self.coordinates)}), got {arr.shape[0]}')
        return arr

    def _states(self, X, name: str) -> np.ndarray:
        arr = np.ascontiguousarray(X, dtype=float)
        if arr.ndim == 1:
            arr = arr.reshape(1, -1)
        if arr.ndim != 2 or arr.shape[1] != self.size:
            raise ValueError(f'{name} must have shape (S, {self.size}) '
                             f'({", ".join(self.coordinates)}), got {np.shape(X)}')
        return arr

    def _scratch(self) -> Data:
        """Return this thread's scratch workspace (allocated on first use)."""
        try:
            return self._local.data
        except AttributeError:
            self._local.data = Data(self.size)
            return self._local.data

    # -- one state --------------------------------------------------------------------------
    def create_data(self) -> Data:
        """Return a workspace to pass as ``out`` to :meth:`evaluate` (one per thread)."""
        return Data(self.size)

    def evaluate(self, q, qd, qdd=None, out: Optional[Data] = None) -> Data:
        """
        Return ``M``, ``C``, ``G``, ``K q`` and ``M qdd + C qd + K q + G`` at one state.

        One fused kernel call computes all five; ``qdd`` defaults to zero.  With ``out``
        (from :meth:`create_data`) the results are written into it and nothing is
        allocated; without it a new :class:`~serialdyn_ros.core.terms.Data` is returned.
        """
        shape = self._shape
        if type(q) is not np.ndarray or q.shape != shape:
            q = self._state(q, 'q')
        if type(qd) is not np.ndarray or qd.shape != shape:
            qd = self._state(qd, 'qd')
        if qdd is not None and (type(qdd) is not np.ndarray or qdd.shape != shape):
            qdd = self._state(qdd, 'qdd')
        if out is None:
            scratch = self._scratch()
            self._evaluate_into(q, qd, qdd, scratch)
            out = Data.results(scratch.buffer.copy(), self.size)
            if self._damped:
                out.tau[:] += self._damping * qd
            return out
        if type(out) is not Data or out.size != self.size:
            raise ValueError(f'out must be a Data of size {self.size} (from create_data())')
        if out.inputs is None:
            out.attach_inputs()
        self._evaluate_into(q, qd, qdd, out)
        if self._damped:
            out.tau[:] += self._damping * qd
        return out

    def mass_and_gravity(self, q) -> Tuple[np.ndarray, np.ndarray]:
        """Return ``(M, G)`` at ``q`` from one call."""
        return self._bound.mass_gravity(self._state(q, 'q'), self._scratch())

    def mass_matrix(self, q) -> np.ndarray:
        """Return the inertia matrix ``M(q)``."""
        return self.mass_and_gravity(q)[0]

    def gravity_vector(self, q) -> np.ndarray:
        """Return the gravity forces ``G(q)``."""
        return self.mass_and_gravity(q)[1]

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """Return the Coriolis matrix ``C(q, qd)``."""
        return self._bound.coriolis(self._state(q, 'q'), self._state(qd, 'qd'),
                                    self._scratch())

    def stiffness_matrix(self) -> np.ndarray:
        """Return ``K`` (a copy)."""
        return self._K.copy()

    def input_matrix(self) -> np.ndarray:
        """Return ``B`` (a copy)."""
        return self._B.copy()

    def damping_matrix(self) -> np.ndarray:
        """Return the constant damping matrix ``D`` (zero without damping or friction)."""
        return self._D.copy()

    def damping_forces(self, qd) -> np.ndarray:
        """Return ``D qd``."""
        return self._damping * self._state(qd, 'qd')

    def stiffness_forces(self, q) -> np.ndarray:
        """Return ``K q``."""
        return self._K @ self._state(q, 'q')

    def generalized_forces(self, q, qd, qdd=None) -> np.ndarray:
        """Return ``M qdd + C qd + D qd + K q + G`` (``qdd`` defaults to zero)."""
        return self.evaluate(q, qd, qdd).tau

    def blocks(self, q) -> Dict[str, np.ndarray]:
        """Return the composition blocks ``M_L``, ``M_LS``, ``M_cp``, ``M_S`` at ``q``."""
        flat = self._bound.blocks(self._state(q, 'q'))
        result, start = {}, 0
        for name, rows, cols in self._block_shapes:
            result[name] = flat[start:start + rows * cols].reshape(rows, cols)
            start += rows * cols
        return result

    def energies(self, q, qd) -> Tuple[float, float, float]:
        """Return (kinetic, gravity potential, elastic potential)."""
        q = self._state(q, 'q')
        kinetic, gravity_potential, elastic = self._bound.energy(q, self._state(qd, 'qd'))
        if not np.isfinite(elastic):
            elastic = float(0.5 * q @ self._K @ q)
        return kinetic, gravity_potential, elastic

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """Return ``qdd`` solving ``M qdd = B tau - C qd - D qd - K q - G``."""
        terms = self.evaluate(q, qd)
        rhs = self._B @ np.asarray(tau, dtype=float) - terms.tau
        return np.linalg.solve(terms.M, rhs)

    # -- many states --------------------------------------------------------------------------
    def new_batch_terms(self, count: int) -> BatchTerms:
        """Return uninitialised :class:`BatchTerms` to pass as ``out`` to evaluate_batch."""
        return new_batch_terms(count, self.size)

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
            check_batch_out(out, Q.shape[0], self.size)
        result = self._bound.terms_batch(Q, QD, QDD, _threads(threads), out)
        if self._damped:
            result.tau[...] += QD * self._damping
        return result

    def mass_matrix_batch(self, Q, threads: int = 1) -> np.ndarray:
        """Return ``M`` at S states (S x N x N)."""
        return self._bound.mass_gravity_batch(self._states(Q, 'Q'), _threads(threads))[0]

    def gravity_batch(self, Q, threads: int = 1) -> np.ndarray:
        """Return ``G`` at S states (S x N)."""
        return self._bound.mass_gravity_batch(self._states(Q, 'Q'), _threads(threads))[1]

    def coriolis_batch(self, Q, QD, threads: int = 1) -> np.ndarray:
        """Return ``C`` at S states (S x N x N)."""
        return self.evaluate_batch(Q, QD, threads=threads).C


def compile_model(model: SystemModel, backend: str = 'auto',
                  values: Optional[Mapping[str, float]] = None,
                  gravity: Optional[Sequence[float]] = None) -> NumericModel:
    """
    Return the numeric model of a symbolic ``model`` for ``backend`` (no cache).

    ``backend`` is 'auto' (the fastest available), 'c', 'llvm' or 'lambda'; a failing ``c``
    backend falls back to the fastest other one.  :func:`serialdyn_ros.core.pipeline.
    build_model` is the cached route from a description.
    """
    built = build_kernels(model, backend)
    return NumericModel(built.kernels, built.info, model.system, values, gravity)
