r"""
Linear parametrization of the generalized forces in chosen parameters: the regressor.

.. math::

    \tau = M(q)\,\ddot q + C(q, \dot q)\,\dot q + D \dot q + K q + G(q)
         = Y(q, \dot q, \ddot q)\,\pi + \tau_0(q, \dot q, \ddot q)

=====================  ==========  ===================================================
Symbol                 Shape       Meaning
=====================  ==========  ===================================================
``chosen``             n_c         the parameter symbols to identify (``m6``, ``L6c``)
``pi``                 P           the distinct monomials of ``chosen`` that occur in
                                   :math:`\tau` (``m6``, ``m6*L6c``, ``m6*L6c**2``)
``Y``                  N x P       their coefficients (free of ``chosen``)
``tau0``               N           :math:`\tau` with every chosen symbol set to 0
``base``               r           the identifiable combinations (base parameters)
=====================  ==========  ===================================================

The monomials are found symbolically from the derived terms (gravity and the beam constants
that depend on a chosen symbol substituted): :math:`\tau` is checked to be a polynomial in
the chosen symbols (each occurs only in sums, products and non-negative integer powers;
a chosen symbol inside a sine, a square root or a denominator is refused with
:class:`RegressorError` naming the expression), then its Taylor coefficients at
``chosen = 0`` are the columns of ``Y`` (exact, since :math:`\tau` is a polynomial).

Base parameters (:func:`base_parameters`): over seeded random states the stacked
regressor's columns that are identically zero are dropped, then the columns are taken in
order (lower degree first) and each one that is linearly dependent on those kept (SVD rank)
is folded into them: a dependent column :math:`y_d = \sum_k \beta_k y_k` makes the base
parameters :math:`\pi_k + \beta_k \pi_d` (for example ``I6z + m6*L6c**2``).

Numeric evaluation is batch-evaluable: symengine's ``Lambdify`` (LLVM backend when
symengine has it, else its ``lambda`` backend; :attr:`Regressor.backend` says which) of
``(q, qd, qdd, p)`` with ``p`` the numeric model's parameter vector (values, gravity, beam
constants), so other parameter values and gravity come from
:meth:`~serialdyn_ros.core.evaluate.NumericModel.with_values` without re-deriving.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import symengine as se

from .backends import available_backends
from .backends.lambdify import lambdify
from .expressions import as_expression
from .model import SystemModel
from .model_info import parameter_symbols

Exponents = Tuple[int, ...]


class RegressorError(ValueError):
    """The forces are not a polynomial in the chosen parameters (or a name is unknown)."""


def monomial_label(names: Sequence[str], exponents: Exponents) -> str:
    """Return ``m6*L6c**2`` for the exponents of ``names`` (``1`` for all zero)."""
    parts = [name if k == 1 else f'{name}**{k}' for name, k in zip(names, exponents) if k]
    return '*'.join(parts) or '1'


def _check_polynomial(expr: se.Basic, chosen: frozenset, where: str) -> None:
    """Raise RegressorError unless ``expr`` is a polynomial in the ``chosen`` symbols."""
    stack = [expr]
    while stack:
        e = stack.pop()
        if not (e.free_symbols & chosen):
            continue
        if isinstance(e, se.Symbol):
            continue
        if isinstance(e, (se.Add, se.Mul)):
            stack.extend(e.args)
            continue
        if isinstance(e, se.Pow):
            base, exponent = e.args
            if exponent.free_symbols & chosen:
                names = ', '.join(sorted(str(s) for s in exponent.free_symbols & chosen))
                raise RegressorError(f'{where} is not polynomial in {names}: it appears in '
                                     f'the exponent of {e}')
            if not (exponent.is_Integer and int(exponent) >= 0):
                names = ', '.join(sorted(str(s) for s in base.free_symbols & chosen))
                raise RegressorError(f'{where} is not polynomial in {names}: it appears in '
                                     f'{e} (power {exponent})')
            stack.append(base)
            continue
        names = ', '.join(sorted(str(s) for s in e.free_symbols & chosen))
        raise RegressorError(f'{where} is not polynomial in {names}: it appears inside {e}')


def _coefficients(expr: se.Basic, chosen: Sequence[se.Symbol]) -> Dict[Exponents, se.Basic]:
    """Return the Taylor coefficients of the polynomial ``expr`` at chosen = 0, by monomial."""
    zero = {s: se.Integer(0) for s in chosen}
    out: Dict[Exponents, se.Basic] = {}
    stack: List[Tuple[se.Basic, Exponents, int]] = [(expr, (0,) * len(chosen), 0)]
    while stack:
        e, exponents, start = stack.pop()
        value = e.subs(zero) if e.free_symbols & set(chosen) else e
        if value != 0:
            scale = math.prod(math.factorial(k) for k in exponents)
            out[exponents] = value / scale if scale != 1 else value
        for k in range(start, len(chosen)):
            if chosen[k] in e.free_symbols:
                d = e.diff(chosen[k])
                if d != 0:
                    stack.append((d, tuple(a + (j == k) for j, a in enumerate(exponents)), k))
    return out


@dataclass(frozen=True)
class BaseParameters:
    """
    The identifiable combinations of a regressor's columns.

    ``columns`` are the kept column indices (base parameter k is column ``columns[k]`` plus
    ``sum(beta[k, j] * pi[dependent[j]])``); ``zero`` the columns that vanish identically;
    ``dependent`` the columns folded into the kept ones; ``labels`` the base parameters as
    text; ``rank`` their number.
    """

    columns: Tuple[int, ...]
    dependent: Tuple[int, ...]
    zero: Tuple[int, ...]
    beta: np.ndarray
    labels: Tuple[str, ...]

    @property
    def rank(self) -> int:
        """Return the number of base parameters."""
        return len(self.columns)

    def values(self, pi: np.ndarray) -> np.ndarray:
        """Return the base parameters' values for full parameter values ``pi`` (P)."""
        pi = np.asarray(pi, dtype=float)
        return pi[list(self.columns)] + self.beta @ pi[list(self.dependent)]

    def pure(self, k: int) -> bool:
        """Return True when base parameter ``k`` is one monomial alone (nothing folded in)."""
        return not np.any(np.abs(self.beta[k]) > 0.0) if self.beta.size else True


def _number(value: float) -> str:
    rounded = round(value)
    if abs(value - rounded) < 1e-9 * max(1.0, abs(value)):
        return str(int(rounded))
    return f'{value:.6g}'


def base_parameters(stacked: np.ndarray, labels: Sequence[str],
                    tolerance: float = 1e-9) -> BaseParameters:
    """
    Return the base parameters of a stacked regressor (rows: forces of many states).

    A column is identically zero when its norm is at most ``tolerance`` times the largest
    column norm; a column is dependent when adding it does not raise the numerical rank
    (singular values below ``tolerance`` times the largest, columns scaled to unit norm).
    """
    W = np.asarray(stacked, dtype=float)
    norms = np.linalg.norm(W, axis=0)
    top = float(norms.max()) if norms.size else 0.0
    zero = tuple(int(j) for j in np.flatnonzero(norms <= tolerance * max(top, 1e-300)))
    scaled = W / np.where(norms > 0.0, norms, 1.0)
    kept: List[int] = []
    dependent: List[int] = []
    for j in range(W.shape[1]):
        if j in zero:
            continue
        trial = scaled[:, kept + [j]]
        s = np.linalg.svd(trial, compute_uv=False)
        if s[-1] > tolerance * s[0]:
            kept.append(j)
        else:
            dependent.append(j)
    if dependent:
        beta, *_ = np.linalg.lstsq(W[:, kept], W[:, dependent], rcond=None)
        beta[np.abs(beta) < 1e-12 * max(1.0, float(np.abs(beta).max()))] = 0.0
        rounded = np.round(beta)
        close = np.abs(beta - rounded) < 1e-9 * np.maximum(1.0, np.abs(beta))
        beta = np.where(close, rounded, beta)
    else:
        beta = np.zeros((len(kept), 0))
    text = []
    for k, j in enumerate(kept):
        terms = [labels[j]]
        for i, d in enumerate(dependent):
            b = float(beta[k, i])
            if b == 0.0:
                continue
            sign = '-' if b < 0 else '+'
            factor = '' if abs(b) == 1.0 else f'{_number(abs(b))}*'
            terms.append(f'{sign} {factor}{labels[d]}')
        text.append(' '.join(terms))
    return BaseParameters(tuple(kept), tuple(dependent), zero, beta, tuple(text))


class Regressor:
    r"""
    :math:`\tau = Y \pi + \tau_0` of a symbolic model for chosen parameter names.

    ``monomials`` (P exponent tuples over ``chosen``) and ``labels`` name the columns;
    ``Y_expressions`` (N x P) and ``tau0_expressions`` (N) are the symbolic terms;
    :meth:`evaluate` and :meth:`evaluate_batch` their values.
    """

    def __init__(self, model: SystemModel, chosen: Sequence[str],
                 backend: Optional[str] = None) -> None:
        """Find the monomials of ``chosen`` in the forces of ``model`` and compile them."""
        names = list(dict.fromkeys(str(c).strip() for c in chosen if str(c).strip()))
        if not names:
            raise RegressorError('no parameters chosen')
        unknown = [c for c in names if c not in model.system.parameters]
        if unknown:
            raise RegressorError(f'unknown parameter(s) {", ".join(unknown)} (parameters: '
                                 f'{", ".join(sorted(model.system.parameters))})')
        self.chosen: Tuple[str, ...] = tuple(names)
        self.coordinates: Tuple[str, ...] = model.coordinates
        self.actuated: Tuple[str, ...] = model.actuated
        self.size = n = model.size
        symbols = [se.Symbol(c) for c in names]
        chosen_set = frozenset(symbols)
        q = list(model.q)
        qd = list(model.qd)
        qdd = [se.Symbol(f'qdd_{c}') for c in model.coordinates]
        # Beam constants and gravity that depend on a chosen symbol are substituted.
        substitutions = {c: v for c, v in model.constants.items()
                         if as_expression(v).free_symbols & chosen_set}
        gravity = dict(zip(model.gravity_symbols, model.gravity))
        if any(as_expression(v).free_symbols & chosen_set for v in gravity.values()):
            substitutions.update(gravity)
        C = model.coriolis()
        D = model.D
        forces = []
        for i in range(n):
            expr = (sum((model.M[i, j] * qdd[j] + (C[i, j] + D[i, j]) * qd[j]
                         + model.K[i, j] * q[j] for j in range(n)), se.Integer(0))
                    + model.G[i])
            if substitutions:
                expr = expr.subs(substitutions)
            _check_polynomial(expr, chosen_set, f'the force on {model.coordinates[i]}')
            forces.append(expr)
        coefficients = [_coefficients(e, symbols) for e in forces]
        zero_key = (0,) * len(symbols)
        found = sorted({key for row in coefficients for key in row if key != zero_key},
                       key=lambda key: (sum(key), [-k for k in key]))
        if not found:
            raise RegressorError(f'the forces do not depend on {", ".join(names)}')
        self.monomials: Tuple[Exponents, ...] = tuple(found)
        self.labels: Tuple[str, ...] = tuple(monomial_label(names, key) for key in found)
        self.Y_expressions = [[row.get(key, se.Integer(0)) for key in found]
                              for row in coefficients]
        self.tau0_expressions = [row.get(zero_key, se.Integer(0)) for row in coefficients]
        params, _ = parameter_symbols(model)
        self.backend: str = backend or ('llvm' if 'llvm' in available_backends() else 'lambda')
        exprs = [e for row in self.Y_expressions for e in row] + self.tau0_expressions
        self._function = lambdify(q + qd + qdd + list(params), exprs, self.backend)
        self._parameter_count = len(params)

    @property
    def columns(self) -> int:
        """Return P, the number of monomials."""
        return len(self.monomials)

    def parameter_values(self, values: Dict[str, float]) -> np.ndarray:
        """Return :math:`\\pi` (P) for values of the chosen parameters (by name)."""
        missing = [c for c in self.chosen if c not in values]
        if missing:
            raise KeyError(f'missing value(s) for {", ".join(missing)}')
        x = np.array([float(values[c]) for c in self.chosen])
        return np.array([float(np.prod(x ** np.array(key))) for key in self.monomials])

    def evaluate_batch(self, numeric, Q, QD, QDD) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return ``(Y, tau0)`` at S states: S x N x P and S x N.

        ``numeric`` is the :class:`~serialdyn_ros.core.evaluate.NumericModel` whose
        parameter values (other than the chosen ones), gravity and beam constants are used.
        """
        n = self.size
        states = [np.atleast_2d(np.asarray(X, dtype=float)) for X in (Q, QD, QDD)]
        for name, X in zip(('Q', 'QD', 'QDD'), states):
            if X.ndim != 2 or X.shape[1] != n:
                raise ValueError(f'{name} must have shape (S, {n}), got {X.shape}')
        count = states[0].shape[0]
        if any(X.shape[0] != count for X in states):
            raise ValueError('Q, QD and QDD must have the same number of states')
        p = numeric.parameter_vector
        if p.shape[0] != self._parameter_count or tuple(numeric.coordinates) != \
                self.coordinates:
            raise ValueError('the numeric model is not of the regressor\'s system')
        args = np.hstack(states + [np.broadcast_to(p, (count, p.shape[0]))])
        raw = np.asarray(self._function(np.ascontiguousarray(args)), dtype=float)
        raw = raw.reshape(count, -1)
        P = self.columns
        Y = raw[:, :n * P].reshape(count, n, P)
        tau0 = raw[:, n * P:]
        return Y, tau0

    def evaluate(self, numeric, q, qd, qdd) -> Tuple[np.ndarray, np.ndarray]:
        """Return ``(Y, tau0)`` at one state: N x P and N."""
        Y, tau0 = self.evaluate_batch(numeric, [q], [qd], [qdd])
        return Y[0], tau0[0]

    def random_states(self, count: int, seed: int = 0) -> Tuple[np.ndarray, ...]:
        """Return seeded random ``(Q, QD, QDD)`` (uniform in [-1, 1]), S x N each."""
        rng = np.random.default_rng(seed)
        return tuple(rng.uniform(-1.0, 1.0, (count, self.size)) for _ in range(3))

    def base_parameters(self, numeric, count: int = 40, seed: int = 0) -> BaseParameters:
        """Return the base parameters over ``count`` seeded random states."""
        Y, _ = self.evaluate_batch(numeric, *self.random_states(count, seed))
        return base_parameters(Y.reshape(-1, self.columns), self.labels)
