r"""
The ``llvm`` and ``lambda`` backends: symengine's ``Lambdify`` of the model's terms.

One function of :math:`(q, p)` returns the upper triangle of :math:`M`, :math:`G` and the
structurally nonzero entries of :math:`D_i = \partial M / \partial q_i`; the Coriolis
matrix is contracted from them with numpy,

.. math::

    C = \tfrac12\left(\dot M + W^T - W\right),\qquad
    \dot M = \sum_i D_i \dot q_i,\qquad W_{ab} = \sum_i (D_a)_{bi}\,\dot q_i .

These backends need no compiler; they are the fallback when the ``c`` backend is not
usable and they cache nothing.
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np
import symengine as se

from ..model import SystemModel
from ..symbolic import flatten
from ..terms import BatchTerms, Data


def lambdify(args: Sequence[se.Basic], exprs: Sequence[se.Basic], backend: str):
    """Return symengine's ``Lambdify`` of ``exprs`` for ``backend`` ('llvm' or 'lambda')."""
    if backend == 'llvm':
        return se.Lambdify(list(args), list(exprs), cse=True, backend='llvm', opt_level=2)
    return se.Lambdify(list(args), list(exprs), cse=True, backend='lambda')


class LambdifyKernels:
    """Evaluate a model with symengine's ``Lambdify`` (``llvm`` or ``lambda``) and numpy."""

    vector_width = 1

    def __init__(self, model: SystemModel, params: Sequence[se.Basic],
                 constant_symbols: Sequence[se.Basic], backend: str) -> None:
        """Compile M, G and the nonzero entries of dM/dq into one function."""
        self.backend = backend
        self._model = model
        n = model.size
        self.size = n
        q = list(model.q)
        self._params = list(params)
        self._q = q
        M = model.M
        upper = [(r, c) for r in range(n) for c in range(r, n)]
        exprs = [M[r, c] for r, c in upper] + flatten(model.G)
        derivative_index = []
        for i, x in enumerate(q):
            for r, c in upper:
                e = M[r, c].diff(x)
                if e != 0:
                    derivative_index.append((i, r, c))
                    exprs.append(e)
        self._upper = np.array(upper, dtype=int).reshape(-1, 2)
        self._upper_count = len(upper)
        self._derivative_index = np.array(derivative_index, dtype=int).reshape(-1, 3)
        self._terms = lambdify(q + self._params, exprs, backend)
        value_count = len(model.parameter_names)
        # Lambdify needs at least one argument: a description may have no parameters.
        self._value_args = self._params[:value_count] or [se.Dummy('no_parameters')]
        prepared = list(model.gravity) + [model.constants[c] for c in constant_symbols]
        self._prepare = lambdify(self._value_args, prepared, backend)
        self._constant = lambdify(self._params, flatten(model.K) + flatten(model.B), backend)
        # Compiled on first use: most callers never ask for them.
        self._blocks = None
        self._potential = None

    def prepare(self, values: np.ndarray) -> np.ndarray:
        """Return p for the parameter values."""
        values = np.asarray(values, dtype=float).ravel()
        args = values if values.size else np.zeros(1)
        extra = np.asarray(self._prepare(args), dtype=float).ravel()
        return np.concatenate([values, extra])

    def constant(self, p: np.ndarray) -> np.ndarray:
        """Return K and B, flat."""
        return np.asarray(self._constant(p), dtype=float).ravel()

    def _unpack(self, raw: np.ndarray, qd: Optional[np.ndarray]):
        """Return M (..., N, N), G, and C when ``qd`` is given, from raw rows (..., k)."""
        n, upper_count = self.size, self._upper_count
        lead = raw.shape[:-1]
        M = np.empty(lead + (n, n))
        r, c = self._upper[:, 0], self._upper[:, 1]
        M[..., r, c] = raw[..., :upper_count]
        M[..., c, r] = raw[..., :upper_count]
        G = raw[..., upper_count:upper_count + n]
        if qd is None:
            return M, G, None
        D = np.zeros(lead + (n, n, n))
        i, a, b = (self._derivative_index[:, 0], self._derivative_index[:, 1],
                   self._derivative_index[:, 2])
        entries = raw[..., upper_count + n:]
        D[..., i, a, b] = entries
        D[..., i, b, a] = entries
        M_dot = np.einsum('...ikj,...i->...kj', D, qd)
        W = np.einsum('...abi,...i->...ab', D, qd)
        C = 0.5 * (M_dot + np.swapaxes(W, -1, -2) - W)
        return M, G, C

    def evaluate(self, q: np.ndarray, qd: Optional[np.ndarray], p: np.ndarray):
        """Return M, G and (when qd is not None) C at one state or a batch of states."""
        q = np.asarray(q, dtype=float)
        args = np.concatenate([q, np.broadcast_to(p, q.shape[:-1] + p.shape)], axis=-1)
        raw = np.asarray(self._terms(args), dtype=float)
        return self._unpack(raw.reshape(q.shape[:-1] + (-1,)), qd)

    def blocks(self, q: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Return the blocks at ``q``, flat."""
        if self._blocks is None:
            self._blocks = lambdify(
                self._q + self._params,
                [e for v in self._model.blocks.values() for e in flatten(v)], self.backend)
        return np.asarray(self._blocks(np.concatenate([q, p])), dtype=float).ravel()

    def gravity_potential(self, q: np.ndarray, p: np.ndarray) -> float:
        """Return V_g at ``q``."""
        if self._potential is None:
            self._potential = lambdify(self._q + self._params,
                                       [self._model.gravity_potential], self.backend)
        return float(np.asarray(self._potential(np.concatenate([q, p]))).ravel()[0])

    def bind(self, p: np.ndarray, K: np.ndarray) -> 'BoundLambdify':
        """Return the kernels with the parameter vector ``p`` (and ``K``) fixed."""
        return BoundLambdify(self, p, K)


class BoundLambdify:
    """The kernels of :class:`LambdifyKernels` at one parameter vector."""

    def __init__(self, kernels: LambdifyKernels, p: np.ndarray, K: np.ndarray) -> None:
        """Keep ``p`` and ``K`` (read-only arrays owned by the model)."""
        self._kernels = kernels
        self._p = p
        self._K = K

    def evaluate_into(self, q: np.ndarray, qd: np.ndarray, qdd: Optional[np.ndarray],
                      data: Data) -> None:
        """Write M, C, G, K q and tau at one state into ``data``."""
        M, G, C = self._kernels.evaluate(q, qd, self._p)
        data.M[:] = M
        data.C[:] = C
        data.G[:] = G
        data.stiffness_forces[:] = self._K @ q
        tau = C @ qd + data.stiffness_forces + G
        if qdd is not None:
            tau = tau + M @ qdd
        data.tau[:] = tau

    def mass_gravity(self, q: np.ndarray, scratch: Data) -> Tuple[np.ndarray, np.ndarray]:
        """Return fresh (M, G) at ``q``."""
        M, G, _ = self._kernels.evaluate(q, None, self._p)
        return M, G.copy()

    def coriolis(self, q: np.ndarray, qd: np.ndarray, scratch: Data) -> np.ndarray:
        """Return a fresh C at ``(q, qd)``."""
        return self._kernels.evaluate(q, qd, self._p)[2]

    def blocks(self, q: np.ndarray) -> np.ndarray:
        """Return the blocks at ``q``, flat."""
        return self._kernels.blocks(q, self._p)

    def energy(self, q: np.ndarray, qd: np.ndarray) -> Tuple[float, float, float]:
        """Return (T, V_g, V_e), V_e from the constant K."""
        M = self._kernels.evaluate(q, None, self._p)[0]
        gravity_potential = self._kernels.gravity_potential(q, self._p)
        return float(0.5 * qd @ M @ qd), gravity_potential, float(0.5 * q @ self._K @ q)

    def terms_batch(self, Q: np.ndarray, QD: np.ndarray, QDD: Optional[np.ndarray],
                    threads: int, out: Optional[BatchTerms]) -> BatchTerms:
        """Return the terms of S states (``threads`` is ignored by this backend)."""
        M, G, C = self._kernels.evaluate(Q, QD, self._p)
        Kq = Q @ self._K.T
        tau = np.einsum('skj,sj->sk', C, QD) + Kq + G
        if QDD is not None:
            tau = tau + np.einsum('skj,sj->sk', M, QDD)
        result = BatchTerms(M, C, np.ascontiguousarray(G), Kq, tau)
        if out is None:
            return result
        out.M[...] = result.M
        out.C[...] = result.C
        out.G[...] = result.G
        out.stiffness_forces[...] = result.stiffness_forces
        out.tau[...] = result.tau
        return out

    def mass_gravity_batch(self, Q: np.ndarray, threads: int) -> Tuple[np.ndarray, np.ndarray]:
        """Return (M, G) of S states."""
        M, G, _ = self._kernels.evaluate(Q, None, self._p)
        return M, np.ascontiguousarray(G)
