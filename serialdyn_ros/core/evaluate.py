r"""
Evaluate a derived model numerically: compiled functions of the state and the parameters.

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + K q + G(q) = B \tau

==========================  ==========  ================================================
Method                      Shape       Meaning
==========================  ==========  ================================================
``mass_matrix(q)``          N x N       :math:`M`
``coriolis_matrix(q, qd)``  N x N       :math:`C` (Christoffel form)
``gravity_vector(q)``       N           :math:`G = \partial V_g / \partial q`
``stiffness_matrix()``      N x N       :math:`K`
``input_matrix()``          N x n_j     :math:`B`
``generalized_forces``      N           :math:`M \ddot q + C \dot q + K q + G`
``blocks(q)``               -           ``M_L``, ``M_LS``, ``M_cp``, ``M_S``
==========================  ==========  ================================================

Parameters (``values``) are inputs of the compiled functions, so a user can change a mass or
gravity at run time without re-deriving.  The beam-mode constants are computed from them.
"""

from __future__ import annotations

from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import symengine as se

from .expressions import symbol
from .model import SystemModel
from .symbolic import flatten


def _lambdify(args: Sequence[se.Basic], exprs: Sequence[se.Basic], backend: str):
    if backend == 'llvm':
        return se.Lambdify(list(args), list(exprs), cse=True, backend='llvm', opt_level=2)
    return se.Lambdify(list(args), list(exprs), cse=True, backend='lambda')


def available_backends() -> Tuple[str, ...]:
    """Return the symengine Lambdify backends usable here, fastest first."""
    x = se.Symbol('x')
    out = []
    for name in ('llvm', 'lambda'):
        try:
            _lambdify([x], [x + 1], name)
            out.append(name)
        except (RuntimeError, ValueError, TypeError):
            continue
    return tuple(out)


class NumericModel:
    """Evaluate a :class:`SystemModel` at numeric states; parameters can change at run time."""

    def __init__(self, model: SystemModel, values: Optional[Mapping[str, float]] = None,
                 gravity: Optional[Sequence[float]] = None, backend: str = 'auto') -> None:
        """Compile the model's terms for the chosen backend ('auto', 'llvm' or 'lambda')."""
        self.model = model
        self.coordinates: Tuple[str, ...] = model.coordinates
        self.actuated: Tuple[str, ...] = model.actuated
        self.size = model.size
        if backend == 'auto':
            backend = available_backends()[0]
        self.backend = backend
        self.parameter_names: Tuple[str, ...] = model.parameter_names
        constant_syms = sorted(model.constants, key=str)
        self._param_syms: List[se.Basic] = ([symbol(p) for p in self.parameter_names]
                                            + list(model.gravity_symbols) + constant_syms)
        self._constant_syms = constant_syms
        self.values: Dict[str, float] = {k: float(v) for k, v in model.system.parameters.items()}
        self._gravity_override: Optional[np.ndarray] = None
        n = self.size
        q, qd = list(model.q), list(model.qd)
        p = self._param_syms
        blocks = model.blocks
        self._block_shapes = {k: (v.rows, v.cols) for k, v in blocks.items()}
        self._f_q = _lambdify(q + p, flatten(model.M) + flatten(model.G), backend)
        self._f_qd = _lambdify(q + qd + p, flatten(model.coriolis()), backend)
        self._f_blocks = _lambdify(q + p, [e for v in blocks.values() for e in flatten(v)],
                                   backend)
        self._f_const = _lambdify(p, flatten(model.K) + flatten(model.B), backend)
        self._f_energy = _lambdify(q + qd + p, [model.kinetic_energy(),
                                                model.gravity_potential,
                                                model.elastic_potential()], backend)
        self._n = n
        self.set_values(values or {}, gravity)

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
        subs = {symbol(k): se.Float(v) for k, v in new.items()}
        if gravity is not None:
            g = np.asarray(gravity, dtype=float).reshape(3)
            if not np.all(np.isfinite(g)):
                raise ValueError('gravity must be finite')
            self._gravity_override = g
        if self._gravity_override is not None:
            g = self._gravity_override
        else:
            g = np.array([float(se.sympify(e).subs(subs)) for e in self.model.gravity])
        consts = [float(se.sympify(self.model.constants[c]).subs(subs))
                  for c in self._constant_syms]
        pvec = np.array([new[k] for k in self.parameter_names] + list(g) + consts, dtype=float)
        self.values = new
        self.gravity = g
        self._p = pvec
        n = self._n
        out = np.asarray(self._f_const(pvec), dtype=float).ravel()
        self._K = out[:n * n].reshape(n, n)
        self._B = out[n * n:].reshape(n, -1)

    # -- state checks -------------------------------------------------------------------------
    def _state(self, x, name: str) -> np.ndarray:
        arr = np.asarray(x, dtype=float).reshape(-1)
        if arr.shape[0] != self._n:
            raise ValueError(f'{name} must have {self._n} values ({", ".join(self.coordinates)})'
                             f', got {arr.shape[0]}')
        return arr

    # -- terms ---------------------------------------------------------------------------------
    def mass_and_gravity(self, q) -> Tuple[np.ndarray, np.ndarray]:
        """Return ``(M, G)`` at ``q`` from one call."""
        n = self._n
        out = np.asarray(self._f_q(np.concatenate([self._state(q, 'q'), self._p])),
                         dtype=float).ravel()
        return out[:n * n].reshape(n, n), out[n * n:]

    def mass_matrix(self, q) -> np.ndarray:
        """Return the inertia matrix ``M(q)``."""
        return self.mass_and_gravity(q)[0]

    def gravity_vector(self, q) -> np.ndarray:
        """Return the gravity forces ``G(q)``."""
        return self.mass_and_gravity(q)[1]

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """Return the Coriolis matrix ``C(q, qd)``."""
        args = np.concatenate([self._state(q, 'q'), self._state(qd, 'qd'), self._p])
        return np.asarray(self._f_qd(args), dtype=float).reshape(self._n, self._n)

    def stiffness_matrix(self) -> np.ndarray:
        """Return ``K``."""
        return self._K.copy()

    def input_matrix(self) -> np.ndarray:
        """Return ``B``."""
        return self._B.copy()

    def stiffness_forces(self, q) -> np.ndarray:
        """Return ``K q``."""
        return self._K @ self._state(q, 'q')

    def generalized_forces(self, q, qd, qdd=None) -> np.ndarray:
        """Return ``M qdd + C qd + K q + G`` (``qdd`` defaults to zero)."""
        q = self._state(q, 'q')
        qd = self._state(qd, 'qd')
        M, G = self.mass_and_gravity(q)
        out = self.coriolis_matrix(q, qd) @ qd + self._K @ q + G
        if qdd is not None:
            out = out + M @ self._state(qdd, 'qdd')
        return out

    def blocks(self, q) -> Dict[str, np.ndarray]:
        """Return the composition blocks ``M_L``, ``M_LS``, ``M_cp``, ``M_S`` at ``q``."""
        out = np.asarray(self._f_blocks(np.concatenate([self._state(q, 'q'), self._p])),
                         dtype=float).ravel()
        result, start = {}, 0
        for name, (r, c) in self._block_shapes.items():
            result[name] = out[start:start + r * c].reshape(r, c)
            start += r * c
        return result

    def energies(self, q, qd) -> Tuple[float, float, float]:
        """Return (kinetic, gravity potential, elastic potential)."""
        args = np.concatenate([self._state(q, 'q'), self._state(qd, 'qd'), self._p])
        t, vg, ve = np.asarray(self._f_energy(args), dtype=float).ravel()
        return float(t), float(vg), float(ve)

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """Return ``qdd`` solving ``M qdd = B tau - C qd - K q - G``."""
        q = self._state(q, 'q')
        qd = self._state(qd, 'qd')
        M, G = self.mass_and_gravity(q)
        rhs = self._B @ np.asarray(tau, dtype=float) - self.coriolis_matrix(q, qd) @ qd
        return np.linalg.solve(M, rhs - self._K @ q - G)
