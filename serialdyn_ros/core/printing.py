r"""
Print the closed-form terms of a derived model as text, LaTeX, Python or JSON.

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + D \dot q + K q + G(q) = B \tau,\qquad
    M = \begin{bmatrix} M_L + M_{L/S} & M_{cp} \\ M_{cp}^T & M_S \end{bmatrix}

==========  ==========  ============================================================
Term        Shape       Meaning
==========  ==========  ============================================================
``M_cp``    nL x nS     coupling inertia, paper eq. (38)
``M_LS``    nL x nL     inertia of the small arm carried by the large arm, eq. (37)
``M_L``     nL x nL     the large arm's own inertia matrix
``M_S``     nS x nS     the small arm's own inertia matrix (on the moving mount)
``M``       N x N       the coupled inertia matrix, eq. (36)
``C``       N x N       Christoffel-form Coriolis matrix
``G``       N x 1       gravity forces, the system's gravity substituted
``K``       N x N       modal stiffness
``D``       N x N       damping (structural and joint friction, constant)
``B``       N x n_j     input matrix (columns: the actuated joints)
==========  ==========  ============================================================

Simplification levels (:func:`simplify_expr`): ``none`` is the derived expression expanded
by symengine.  ``fast`` works on the expanded terms as trig polynomials (integer angle
combinations, symengine coefficients): it reduces :math:`\sin^2 x = 1 - \cos^2 x`, pairs
terms back into angle sums (:math:`\sin q_3 \cos q_4 + \cos q_3 \sin q_4 \to \sin(q_3 + q_4)`,
what sympy's ``TR10i`` does, but by hashing, so it scales to the flexible case), retries in
bases of the angle sums that occur (so that
:math:`\cos^2 q_5 + \cos^2 q_6 - 2\cos q_5 \cos q_6 \cos(q_5 + q_6) \to \sin^2(q_5 + q_6)`),
also forms the Fourier series (products to sums, sympy's ``TR8``), keeps the shortest
candidate and pulls out common factors.  ``full`` runs ``sympy.simplify`` on the ``fast``
form.  Every entry gets a time budget in a worker process (two workers, entries in
parallel); when the budget runs out the less simplified form is kept (and reported), so
printing never hangs.

Formats: ``text`` renames the coordinates ``q1..qN`` (model order), velocities ``qd1..qdN``
and writes ``cos(q5) -> C5``, ``sin(q3 + q4) -> S34`` and powers as ``^``, as the paper does;
``latex`` gives a matrix of entry names and one ``align*`` line per entry; ``python`` gives a
module of functions ``term(q, qd=None, p=None) -> rows``; ``json`` gives
``{"coordinates", "velocities", "parameters", "parameter_values", "constants", "gravity",
"terms": {name: rows of sympy ``str`` expressions}}`` (every term is a list of rows, so the
vector ``G`` is a list of 1-element rows).  The expressions use the original names and can
be read back with ``sympy.parse_expr`` (pass ``local_dict`` with a ``Symbol`` for every listed
name); nothing in this package parses them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
import functools
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import re
import threading
import time
from typing import Dict, Iterable, List, Optional, Sequence, Tuple, Union

import symengine as se
import sympy
from sympy.printing.pycode import pycode

from .expressions import as_expression
from .model import SystemModel
from .symbolic import from_sympy, to_sympy

TERM_NAMES = ('M_cp', 'M_LS', 'M_L', 'M_S', 'M', 'C', 'G', 'K', 'D', 'B')
DEFAULT_TERMS = ('M_cp', 'M_LS', 'M', 'C', 'G', 'K', 'D', 'B')
SYMMETRIC_TERMS = frozenset({'M_LS', 'M_L', 'M_S', 'M', 'K', 'D'})
SIMPLIFY_LEVELS = ('none', 'fast', 'full')
FORMATS = ('text', 'latex', 'python', 'json')
DEFAULT_TIMEOUT_S = 10.0
FULL_MAX_OPS = 1500
FAST_MAX_TERMS = 50000
FACTOR_MAX_TERMS = 200

_TEXT_LABELS = {'M_cp': 'M_CP', 'M_LS': 'M_LS', 'M_L': 'M_L', 'M_S': 'M_S', 'M': 'M',
                'C': 'C', 'G': 'G', 'K': 'K', 'D': 'D', 'B': 'B'}
_LATEX_LABELS = {'M_cp': ('M', 'cp'), 'M_LS': ('M', 'L/S'), 'M_L': ('M', 'L'),
                 'M_S': ('M', 'S'), 'M': ('M', ''), 'C': ('C', ''), 'G': ('G', ''),
                 'K': ('K', ''), 'D': ('D', ''), 'B': ('B', '')}
_SHORT_NAME = re.compile(r'(q|qd|C|S)\d[\d_]*')
_RESERVED_PYTHON = frozenset({'math', '_q', '_qd', '_p', 'PARAMETERS', 'COORDINATES',
                              'VELOCITIES', 'ACTUATED'})

Expression = Union[se.Basic, sympy.Basic]


# -- terms --------------------------------------------------------------------------------

def term_names(text: str) -> Tuple[str, ...]:
    """Return the term names listed in ``text`` (comma separated, case-insensitive)."""
    lookup = {name.lower(): name for name in TERM_NAMES}
    names = []
    for item in text.split(','):
        item = item.strip()
        if not item:
            continue
        if item.lower() not in lookup:
            raise ValueError(f'unknown term {item!r} (choose from {", ".join(TERM_NAMES)})')
        if lookup[item.lower()] not in names:
            names.append(lookup[item.lower()])
    if not names:
        raise ValueError(f'no terms given (choose from {", ".join(TERM_NAMES)})')
    return tuple(names)


def term_matrix(model: SystemModel, name: str) -> se.DenseMatrix:
    """Return the symbolic matrix of the term ``name`` (``G`` as an N x 1 column)."""
    if name in model.blocks:
        return model.blocks[name]
    if name == 'M':
        return model.M
    if name == 'C':
        return model.coriolis()
    if name == 'G':
        out = se.zeros(model.G.rows, 1)
        for r in range(model.G.rows):
            out[r, 0] = model.with_gravity(model.G[r, 0])
        return out
    if name == 'K':
        return model.K
    if name == 'D':
        return model.D
    if name == 'B':
        return model.B
    raise ValueError(f'unknown term {name!r} (choose from {", ".join(TERM_NAMES)})')


# -- simplification --------------------------------------------------------------------

def _ops(expr: sympy.Expr) -> int:
    return int(sympy.count_ops(expr))


# -- trig polynomials: the fast simplification engine ---------------------------------
#
# An expanded expression is a sum of terms ``number * rest * prod trig(form)``, where
# ``rest`` holds no sines or cosines and ``form`` is an integer vector over the angles
# (sin(q3 + q4) has the form (.., 1, 1, ..)).  Forms may be written in another basis of
# angle combinations; everything below works on these tuples, with symengine only for the
# ``rest`` factors, which is what makes it fast.

Form = Tuple[int, ...]
Factor = Tuple[str, Form]                       # ('c' | 's', form)
Term = Tuple[se.Basic, se.Basic, Tuple[Factor, ...]]   # (number, rest, sorted factors)


class _NotTrigPolynomial(Exception):
    """Raised when an argument of sin/cos is not an integer combination of symbols."""


def _angles_of(expr: se.Basic) -> List[se.Symbol]:
    found = set()
    for atom in expr.atoms(se.sin, se.cos):
        found |= atom.args[0].free_symbols
    return sorted(found, key=str)


def _form_of(arg: se.Basic, angles: Sequence[se.Symbol],
             cache: Dict[se.Basic, Form]) -> Form:
    if arg not in cache:
        form = []
        for angle in angles:
            c = arg.diff(angle)
            if not isinstance(c, se.Integer):
                raise _NotTrigPolynomial(str(arg))
            form.append(int(c))
        if arg.subs({a: 0 for a in angles}) != 0:
            raise _NotTrigPolynomial(str(arg))
        cache[arg] = tuple(form)
    return cache[arg]


def _canonical_factor(kind: str, form: Form) -> Tuple[int, Optional[Factor]]:
    """Return ``(sign, factor)`` with the first non-zero entry of the form positive."""
    for c in form:
        if c != 0:
            if c < 0:
                return (-1 if kind == 's' else 1), (kind, tuple(-x for x in form))
            return 1, (kind, form)
    return (1, None) if kind == 'c' else (0, None)      # cos(0) = 1, sin(0) = 0


def _split_terms(expr: se.Basic, angles: Sequence[se.Symbol]) -> List[Term]:
    """Return the terms of an expanded expression (raise _NotTrigPolynomial)."""
    cache: Dict[se.Basic, Form] = {}
    terms: List[Term] = []
    for term in (expr.args if isinstance(expr, se.Add) else (expr,)):
        number: se.Basic = se.Integer(1)
        rest: List[se.Basic] = []
        factors: List[Factor] = []
        for factor in (term.args if isinstance(term, se.Mul) else (term,)):
            base, power = factor, 1
            if isinstance(factor, se.Pow) and isinstance(factor.args[1], se.Integer) \
                    and int(factor.args[1]) > 0:
                base, power = factor.args[0], int(factor.args[1])
            if isinstance(base, (se.sin, se.cos)):
                sign, canon = _canonical_factor('s' if isinstance(base, se.sin) else 'c',
                                                _form_of(base.args[0], angles, cache))
                number = number * sign ** power
                if canon is not None:
                    factors.extend([canon] * power)
            elif isinstance(factor, se.Number):
                number = number * factor
            else:
                if factor.atoms(se.sin, se.cos):
                    raise _NotTrigPolynomial(str(factor))
                rest.append(factor)
        if number != 0:
            terms.append((number, se.Mul(*rest) if rest else se.Integer(1),
                          tuple(sorted(factors))))
    return terms


def _merge(terms: Iterable[Term]) -> List[Term]:
    """Add up the numbers of equal ``(rest, factors)`` and drop zeros."""
    total: Dict[Tuple[se.Basic, Tuple[Factor, ...]], se.Basic] = {}
    for number, rest, factors in terms:
        key = (rest, factors)
        total[key] = total[key] + number if key in total else number
    return [(n, r, f) for (r, f), n in total.items() if n != 0]


# Polynomials in the sines and cosines of the basis angles: {exponents: integer}, where
# exponents = (cos exponents..., sin exponents...).

def _poly_mul(a: Dict[Form, int], b: Dict[Form, int]) -> Dict[Form, int]:
    out: Dict[Form, int] = {}
    for ea, ca in a.items():
        for eb, cb in b.items():
            e = tuple(x + y for x, y in zip(ea, eb))
            out[e] = out.get(e, 0) + ca * cb
    return {e: c for e, c in out.items() if c}


def _expand_factor(kind: str, coords: Form, memo: Dict) -> Dict[Form, int]:
    """Return sin/cos of ``sum coords[k] * b_k`` as a polynomial in the basis trig."""
    key = (kind, coords)
    if key in memo:
        return memo[key]
    nb = len(coords)
    k = next((i for i, c in enumerate(coords) if c), None)
    if k is None:
        result = {(0,) * (2 * nb): 1} if kind == 'c' else {}
    else:
        sign = 1 if coords[k] > 0 else -1
        rest = tuple(c - sign if i == k else c for i, c in enumerate(coords))
        cos_b = {tuple(1 if i == k else 0 for i in range(2 * nb)): 1}
        sin_b = {tuple(1 if i == nb + k else 0 for i in range(2 * nb)): sign}
        cos_a, sin_a = _expand_factor('c', rest, memo), _expand_factor('s', rest, memo)
        if kind == 'c':        # cos(a + s b) = cos a cos b - s sin a sin b (s in sin_b)
            first, second, minus = _poly_mul(cos_a, cos_b), _poly_mul(sin_a, sin_b), True
        else:                  # sin(a + s b) = sin a cos b + s cos a sin b
            first, second, minus = _poly_mul(sin_a, cos_b), _poly_mul(cos_a, sin_b), False
        result = dict(first)
        for e, c in second.items():
            result[e] = result.get(e, 0) + (-c if minus else c)
        result = {e: c for e, c in result.items() if c}
    memo[key] = result
    return result


def _pythagoras(poly: Dict[Form, int], nb: int) -> Dict[Form, int]:
    """Return ``poly`` with every ``sin(b)**2`` replaced by ``1 - cos(b)**2``."""
    out: Dict[Form, int] = {}
    for e, c in poly.items():
        parts = {e: c}
        for k in range(nb):
            new: Dict[Form, int] = {}
            for ee, cc in parts.items():
                m = ee[nb + k] // 2
                if m == 0:
                    new[ee] = new.get(ee, 0) + cc
                    continue
                base = list(ee)
                base[nb + k] -= 2 * m
                for j in range(m + 1):
                    e2 = list(base)
                    e2[k] += 2 * j
                    e2 = tuple(e2)
                    new[e2] = new.get(e2, 0) + cc * math.comb(m, j) * (-1) ** j
            parts = new
        for ee, cc in parts.items():
            out[ee] = out.get(ee, 0) + cc
    return {e: c for e, c in out.items() if c}


@functools.lru_cache(maxsize=None)
def _unit(nb: int, k: int) -> Form:
    return tuple(1 if i == k else 0 for i in range(nb))


def _size(terms: Sequence[Term]) -> int:
    """Return a cheap operation count of a sum of terms (what the candidates compete on)."""
    total = max(len(terms) - 1, 0)
    for number, rest, factors in terms:
        total += len(factors) + (len(rest.args) if isinstance(rest, se.Mul) else 1) \
            + (0 if number == 1 or number == -1 else 1)
    return total


def _reduce_in_basis(terms: Sequence[Term], to_basis) -> List[Term]:
    """Write every factor in basis angles, expand and reduce by Pythagoras."""
    memo: Dict = {}
    cache: Dict[Tuple[Factor, ...], Dict[Form, int]] = {}
    monomials: Dict[Form, Tuple[Factor, ...]] = {}
    nb = to_basis.nb
    out: List[Term] = []
    for number, rest, factors in terms:
        if factors not in cache:
            poly: Dict[Form, int] = {(0,) * (2 * nb): 1}
            for kind, form in factors:
                poly = _poly_mul(poly, _expand_factor(kind, to_basis(form), memo))
            cache[factors] = _pythagoras(poly, nb)
        for e, c in cache[factors].items():
            if e not in monomials:
                new_factors = []
                for k in range(nb):
                    new_factors += [('c', _unit(nb, k))] * e[k]
                    new_factors += [('s', _unit(nb, k))] * e[nb + k]
                monomials[e] = tuple(sorted(new_factors))
            out.append((number * c, rest, monomials[e]))
    return _merge(out)


def _recombine_pass(terms: List[Term]) -> Tuple[List[Term], bool]:
    """
    Combine pairs ``cos u cos v -+ sin u sin v`` and ``sin u cos v +- cos u sin v``.

    Two terms pair when they have the same ``rest`` and other factors and numbers of equal
    size; the pair becomes one term in ``cos(u +- v)`` or ``sin(u +- v)``.
    """
    slots: Dict[Tuple, List[Tuple[int, str, se.Basic]]] = {}
    for index, (number, rest, factors) in enumerate(terms):
        seen = set()
        for p in range(len(factors)):
            for q in range(p + 1, len(factors)):
                (k1, u), (k2, v) = factors[p], factors[q]
                if u == v or (factors[p], factors[q]) in seen:
                    continue
                seen.add((factors[p], factors[q]))
                others = factors[:p] + factors[p + 1:q] + factors[q + 1:]
                pair = (u, v) if u < v else (v, u)
                if k1 == k2:
                    role = 'cc' if k1 == 'c' else 'ss'
                    key = ('cos', rest, others, pair)
                else:
                    sin_form = u if k1 == 's' else v
                    role = 'sin_first' if sin_form == pair[0] else 'sin_second'
                    key = ('sin', rest, others, pair)
                slots.setdefault(key, []).append((index, role, number))
    used = set()
    new_terms: List[Term] = []
    for (family, rest, others, (u, v)), entries in slots.items():
        if len(entries) < 2:
            continue
        roles = ('cc', 'ss') if family == 'cos' else ('sin_first', 'sin_second')
        firsts = [e for e in entries if e[1] == roles[0] and e[0] not in used]
        seconds = [e for e in entries if e[1] == roles[1] and e[0] not in used]
        for i, _, a in firsts:
            if i in used:
                continue
            for j, _, b in seconds:
                if j in used:
                    continue
                if b == a:
                    combined = ('c', tuple(x - y for x, y in zip(u, v))) if family == 'cos' \
                        else ('s', tuple(x + y for x, y in zip(u, v)))
                elif b == -a:
                    combined = ('c', tuple(x + y for x, y in zip(u, v))) if family == 'cos' \
                        else ('s', tuple(x - y for x, y in zip(u, v)))
                else:
                    continue
                sign, canon = _canonical_factor(*combined)
                used.update((i, j))
                if sign:
                    extra = (canon,) if canon is not None else ()
                    new_terms.append((a * sign, rest, tuple(sorted(others + extra))))
                break
    if not used:
        return terms, False
    kept = [t for k, t in enumerate(terms) if k not in used]
    return _merge(kept + new_terms), True


def _sine_squares(terms: List[Term]) -> List[Term]:
    """Write ``a - a*cos(x)**2`` (same other factors) as ``a*sin(x)**2``."""
    index = {(rest, factors): k for k, (_, rest, factors) in enumerate(terms)}
    used = set()
    out: List[Term] = []
    for k, (number, rest, factors) in enumerate(terms):
        if k in used:
            continue
        for p in range(len(factors) - 1):
            kind, form = factors[p]
            if kind != 'c' or factors[p + 1] != factors[p]:
                continue
            others = factors[:p] + factors[p + 2:]
            j = index.get((rest, others))
            if j is None or j in used or j == k or terms[j][0] != -number:
                continue
            used.update((k, j))
            out.append((-number, rest, tuple(sorted(others + (('s', form), ('s', form))))))
            break
    return out + [t for k, t in enumerate(terms) if k not in used]


def _recombine_terms(terms: List[Term], max_passes: int = 12) -> List[Term]:
    for _ in range(max_passes):
        terms, changed = _recombine_pass(terms)
        if not changed:
            break
    return _sine_squares(terms)


class _Basis:
    """Map forms over the angles to coordinates in a basis of angle combinations."""

    def __init__(self, vectors: Sequence[Form]) -> None:
        self.vectors = [tuple(v) for v in vectors]
        self.nb = len(self.vectors)
        matrix = sympy.Matrix(self.vectors).T          # columns: basis vectors
        self._matrix = matrix
        self._cache: Dict[Form, Form] = {}

    def __call__(self, form: Form) -> Form:
        if form not in self._cache:
            try:
                sol, free = self._matrix.gauss_jordan_solve(sympy.Matrix(form))
            except ValueError:
                raise _NotTrigPolynomial(f'{form} is not in the span of the basis') from None
            if free.shape[0] or not all(s.is_Integer for s in sol):
                raise _NotTrigPolynomial(f'{form} is not an integer combination')
            self._cache[form] = tuple(int(s) for s in sol)
        return self._cache[form]

    def angle_form(self, coords: Form) -> Form:
        n = len(self.vectors[0]) if self.vectors else 0
        return tuple(sum(c * v[i] for c, v in zip(coords, self.vectors)) for i in range(n))


def _terms_expression(terms: Sequence[Term], angles: Sequence[se.Symbol],
                      basis: Optional[_Basis] = None) -> se.Basic:
    out = []
    for number, rest, factors in terms:
        value = number * rest
        for kind, form in factors:
            if basis is not None:
                form = basis.angle_form(form)
            arg = se.Add(*[c * a for c, a in zip(form, angles) if c])
            value = value * (se.sin(arg) if kind == 's' else se.cos(arg))
        out.append(value)
    return se.Add(*out) if out else se.Integer(0)


def _candidate_bases(terms: Sequence[Term], n: int) -> List[List[Form]]:
    """Return bases of angle combinations to try, from the forms that occur in ``terms``."""
    counts: Dict[Form, int] = {}
    for _, _, factors in terms:
        for _, form in factors:
            counts[form] = counts.get(form, 0) + 1
    bases = []
    for longest_first in (False, True):
        if longest_first:
            order = sorted(counts, key=lambda f: (-sum(map(abs, f)), -counts[f], f))
        else:
            order = sorted(counts, key=lambda f: (-counts[f], -sum(map(abs, f)), f))
        chosen: List[Form] = []
        for form in order + [_unit(n, k) for k in range(n)]:
            if len(chosen) < n and sympy.Matrix(chosen + [form]).rank() == len(chosen) + 1:
                chosen.append(form)
        if any(sum(map(abs, f)) > 1 for f in chosen) and chosen not in bases:
            bases.append(chosen)
    return bases


def _product_candidates(expr: se.Basic, angles: Sequence[se.Symbol],
                        terms: Sequence[Term]) -> List[Tuple[int, se.Basic]]:
    """Return ``(size, expression)`` of the product forms (see :func:`product_forms`)."""
    n = len(angles)
    identity = _Basis([_unit(n, k) for k in range(n)])
    first = _recombine_terms(_reduce_in_basis(terms, identity))
    out = [(_size(first), _terms_expression(first, angles))]
    for vectors in _candidate_bases(first, n):
        basis = _Basis(vectors)
        try:
            other = _recombine_terms(_reduce_in_basis(terms, basis))
        except _NotTrigPolynomial:      # not unimodular: some form is not integral
            continue
        out.append((_size(other), _terms_expression(other, angles, basis)))
    return out


def product_forms(expr: Expression) -> List[se.Basic]:
    """
    Return product forms of ``expr``: Pythagoras-reduced with angle sums recombined.

    The first is written in the angles themselves; the others in bases of the angle sums
    that occur after recombination (so that ``cos(q5)**2 + cos(q6)**2 - 2*cos(q5)*cos(q6)*
    cos(q5 + q6)`` becomes ``sin(q5 + q6)**2``).  Return ``[]`` when a trig argument is not
    an integer combination of symbols.
    """
    if isinstance(expr, sympy.Basic):
        expr = from_sympy(expr)
    expr = se.expand(as_expression(expr))
    angles = _angles_of(expr)
    if not angles:
        return [expr]
    try:
        terms = _split_terms(expr, angles)
    except _NotTrigPolynomial:
        return []
    return [e for _, e in _product_candidates(expr, angles, terms)]


def fourier_form(expr: Expression) -> Optional[se.Basic]:
    r"""
    Return ``expr`` as a sum of :math:`a_n \cos(n\cdot q) + b_n \sin(n\cdot q)`, or None.

    Every product of sines and cosines becomes a sum over angle combinations (what sympy's
    ``TR8`` does, here on symengine terms, which is fast and canonical).  Return None when
    a trig argument is not an integer combination of symbols.
    """
    if isinstance(expr, sympy.Basic):
        expr = from_sympy(expr)
    expr = se.expand(as_expression(expr))
    angles = _angles_of(expr)
    if not angles:
        return expr
    try:
        terms = _split_terms(expr, angles)
    except _NotTrigPolynomial:
        return None
    return _terms_expression(_fourier_terms(terms), angles)


def _fourier_terms(terms: Sequence[Term]) -> List[Term]:
    """Return the Fourier series of a sum of terms (products turned into sums)."""
    cache: Dict[Tuple[Factor, ...], Dict[Optional[Factor], Fraction]] = {}
    out: List[Term] = []
    half = Fraction(1, 2)
    for number, rest, factors in terms:
        if factors not in cache:
            series: Dict[Optional[Factor], Fraction] = {None: Fraction(1)}
            for kind2, b in factors:
                new: Dict[Optional[Factor], Fraction] = {}
                for head, w in series.items():
                    if head is None:
                        parts = [((kind2, b), w)]
                    else:
                        kind1, a = head
                        plus = tuple(x + y for x, y in zip(a, b))
                        minus = tuple(x - y for x, y in zip(a, b))
                        if kind1 == 'c' and kind2 == 'c':
                            parts = [(('c', minus), w * half), (('c', plus), w * half)]
                        elif kind1 == 's' and kind2 == 's':
                            parts = [(('c', minus), w * half), (('c', plus), -w * half)]
                        elif kind1 == 's':
                            parts = [(('s', plus), w * half), (('s', minus), w * half)]
                        else:
                            parts = [(('s', plus), w * half), (('s', minus), -w * half)]
                    for (kind, form), weight in parts:
                        sign, canon = _canonical_factor(kind, form)
                        if sign:
                            new[canon] = new.get(canon, Fraction(0)) + sign * weight
                series = {k: v for k, v in new.items() if v}
            cache[factors] = series
        for head, weight in cache[factors].items():
            out.append((number * se.Rational(weight.numerator, weight.denominator), rest,
                        (head,) if head is not None else ()))
    return _merge(out)


def fast_simplify(expr: Expression) -> sympy.Expr:
    """
    Return the ``fast`` form of ``expr`` (no time limit; see :func:`simplify_expr`).

    The candidates are the product forms (:func:`product_forms`) and the Fourier form
    (:func:`fourier_form`), each with common factors pulled out; the one with the fewest
    operations wins (a product form on ties).
    """
    if isinstance(expr, sympy.Basic):
        expr = from_sympy(expr)
    expanded = se.expand(as_expression(expr))
    angles = _angles_of(expanded)
    if not angles:
        return sympy.factor_terms(to_sympy(expanded))
    try:
        terms = _split_terms(expanded, angles)
    except _NotTrigPolynomial:
        return to_sympy(expanded)
    candidates = _product_candidates(expanded, angles, terms)
    series = _fourier_terms(terms)
    candidates.append((_size(series), _terms_expression(series, angles)))
    best = min(candidates, key=lambda c: c[0])[1]     # the first (a product form) on ties
    best = to_sympy(best)
    if len(sympy.Add.make_args(best)) > FACTOR_MAX_TERMS:
        return best
    return sympy.factor_terms(best)


def full_simplify(expr: Expression) -> sympy.Expr:
    """Return the ``full`` form: ``sympy.simplify`` of the ``fast`` form, if shorter."""
    fast = fast_simplify(expr)
    if _ops(fast) > FULL_MAX_OPS:
        return fast
    full = sympy.simplify(fast)
    return full if _ops(full) < _ops(fast) else fast


def _worker_main(conn) -> None:
    """Serve simplification requests ``(level, expr)`` until the pipe closes."""
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        level, expr = message
        try:
            fast = fast_simplify(expr)
            conn.send(('fast', fast))
            if level == 'full':
                if _ops(fast) > FULL_MAX_OPS:
                    conn.send(('skip', f'larger than {FULL_MAX_OPS} operations'))
                    continue
                full = sympy.simplify(fast)
                conn.send(('full', full if _ops(full) < _ops(fast) else fast))
        except Exception as error:  # noqa: B902 - report any failure, keep serving
            conn.send(('error', f'{type(error).__name__}: {error}'))


def _context():
    """Return the start method: fork (cheap) unless other threads run (then spawn)."""
    methods = multiprocessing.get_all_start_methods()
    if 'fork' in methods and threading.active_count() == 1:
        return multiprocessing.get_context('fork')
    return multiprocessing.get_context('spawn')


class _Worker:
    """One worker process and the request it is busy with."""

    def __init__(self) -> None:
        ctx = _context()
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child,), daemon=True,
                                   name='serialdyn-simplify')
        self.process.start()
        child.close()
        self.job: Optional[int] = None
        self.deadline = 0.0

    def stop(self, kill: bool = False) -> None:
        if not kill:
            try:
                self.conn.send(None)
            except (OSError, ValueError):
                kill = True
        self.conn.close()
        if not kill:
            self.process.join(timeout=1.0)
        if self.process.is_alive():
            self.process.kill()
        self.process.join()


def default_workers() -> int:
    """Return the number of worker processes used by default (at most 2)."""
    return max(1, min(2, os.cpu_count() or 1))


class Simplifier:
    """
    Simplify expressions in worker processes, each entry within ``timeout_s`` seconds.

    ``fallbacks`` records ``(label, level used, reason)`` for every entry that was kept less
    simplified than asked.  Use as a context manager (or call :meth:`close`).
    """

    def __init__(self, level: str = 'fast', timeout_s: float = DEFAULT_TIMEOUT_S,
                 workers: Optional[int] = None) -> None:
        """Check the arguments; the workers start at the first request."""
        if level not in SIMPLIFY_LEVELS:
            raise ValueError(f'simplify level must be one of {", ".join(SIMPLIFY_LEVELS)}, '
                             f'got {level!r}')
        if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) \
                or not math.isfinite(timeout_s) or timeout_s <= 0:
            raise ValueError(f'timeout must be a positive number of seconds, got {timeout_s!r}')
        self.level = level
        self.timeout_s = float(timeout_s)
        self.workers = default_workers() if workers is None else max(1, int(workers))
        self.fallbacks: List[Tuple[str, str, str]] = []
        self._pool: List[_Worker] = []

    def __enter__(self) -> 'Simplifier':
        """Return self."""
        return self

    def __exit__(self, *exc) -> None:
        """Stop the workers."""
        self.close()

    def close(self) -> None:
        """Stop the worker processes."""
        for worker in self._pool:
            worker.stop()
        self._pool = []

    def simplify(self, expr: Expression, label: str = '') -> sympy.Expr:
        """Return ``expr`` simplified to the level, or less if the budget runs out."""
        return self.simplify_all([(label, expr)])[0]

    def simplify_all(self, items: Sequence[Tuple[str, Expression]]) -> List[sympy.Expr]:
        """Return the simplified expressions of ``(label, expr)`` items, in order."""
        exprs = [from_sympy(e) if isinstance(e, sympy.Basic) else as_expression(e)
                 for _, e in items]
        results: List[Optional[sympy.Expr]] = [None] * len(items)
        best: Dict[int, Tuple[str, sympy.Expr]] = {}
        pending = []
        for index, expr in enumerate(exprs):
            if self.level == 'none' or not expr.free_symbols:
                results[index] = to_sympy(se.expand(expr))
            else:
                pending.append(index)
        pending.reverse()

        def finish(index: int, reason: Optional[str]) -> None:
            used, value = best.pop(index, ('none', None))
            if value is None:
                value = to_sympy(se.expand(exprs[index]))
            if reason is not None or used != self.level:
                self.fallbacks.append((items[index][0], used, reason or 'not reached'))
            results[index] = value

        while pending or any(w.job is not None for w in self._pool):
            for worker in list(self._pool):                # hand out work
                if worker.job is None and pending:
                    index = pending.pop()
                    try:
                        worker.conn.send((self.level, exprs[index]))
                    except (OSError, ValueError) as error:
                        self._pool.remove(worker)
                        worker.stop(kill=True)
                        finish(index, f'the worker stopped ({error})')
                        continue
                    worker.job, worker.deadline = index, time.monotonic() + self.timeout_s
            if pending and len(self._pool) < self.workers:
                self._pool.append(_Worker())
                continue
            busy = [w for w in self._pool if w.job is not None]
            if not busy:
                continue
            wait = max(0.0, min(w.deadline for w in busy) - time.monotonic())
            ready = multiprocessing.connection.wait([w.conn for w in busy], timeout=wait)
            for worker in busy:
                if worker.conn in ready:
                    try:
                        tag, value = worker.conn.recv()
                    except (EOFError, OSError) as error:
                        self._pool.remove(worker)
                        worker.stop(kill=True)
                        finish(worker.job, f'the worker stopped ({error or "EOF"})')
                        continue
                    if tag in ('error', 'skip'):
                        finish(worker.job, value)
                        worker.job = None
                        continue
                    best[worker.job] = (tag, value)
                    if tag == self.level:
                        finish(worker.job, None)
                        worker.job = None
                elif time.monotonic() >= worker.deadline:
                    self._pool.remove(worker)
                    worker.stop(kill=True)
                    finish(worker.job, f'over the {self.timeout_s:g} s budget')
        return results  # type: ignore[return-value]


def simplify_expr(expr: Expression, level: str = 'fast',
                  timeout_s: float = DEFAULT_TIMEOUT_S) -> sympy.Expr:
    """
    Return ``expr`` (symengine or sympy) simplified to ``level``, as a sympy expression.

    ``level`` is ``none``, ``fast`` or ``full`` (see the module docstring).  The work runs
    in a worker process and is abandoned after ``timeout_s`` seconds, keeping the less
    simplified form.
    """
    with Simplifier(level, timeout_s, workers=1) as simplifier:
        return simplifier.simplify(expr)


# -- the closed form ------------------------------------------------------------------

@dataclass
class ClosedForm:
    """Hold the simplified terms of a model, ready for the printers."""

    model: SystemModel
    level: str
    terms: Dict[str, List[List[sympy.Expr]]]
    fallbacks: List[Tuple[str, str, str]] = field(default_factory=list)

    @property
    def coordinates(self) -> Tuple[str, ...]:
        """Return the coordinate names in model order."""
        return self.model.coordinates

    @property
    def velocities(self) -> Tuple[str, ...]:
        """Return the velocity symbol names in model order."""
        return tuple(str(v) for v in self.model.qd)


def closed_form(model: SystemModel, names: Iterable[str] = DEFAULT_TERMS,
                level: str = 'fast', timeout_s: float = DEFAULT_TIMEOUT_S,
                workers: Optional[int] = None) -> ClosedForm:
    """Return the terms ``names`` of ``model`` simplified to ``level`` (entry by entry)."""
    names = list(names)
    matrices = {name: term_matrix(model, name) for name in names}
    items: List[Tuple[str, se.Basic]] = []
    where: List[Tuple[str, int, int]] = []
    for name, matrix in matrices.items():
        for r in range(matrix.rows):
            for c in range(matrix.cols):
                if name in SYMMETRIC_TERMS and c < r:
                    continue
                items.append((_index_label(name, r, c), matrix[r, c]))
                where.append((name, r, c))
    with Simplifier(level, timeout_s, workers) as simplifier:
        values = simplifier.simplify_all(items)
        fallbacks = list(simplifier.fallbacks)
    terms: Dict[str, List[List[sympy.Expr]]] = {
        name: [[sympy.Integer(0)] * m.cols for _ in range(m.rows)]
        for name, m in matrices.items()}
    for (name, r, c), value in zip(where, values):
        terms[name][r][c] = value
        if name in SYMMETRIC_TERMS:
            terms[name][c][r] = value
    return ClosedForm(model=model, level=level, terms=terms, fallbacks=fallbacks)


def _index_label(name: str, r: int, c: int) -> str:
    return f'{name}[{r + 1},{c + 1}]'


def _parameter_values(model: SystemModel) -> Dict[str, float]:
    return {k: float(v) for k, v in sorted(model.system.parameters.items())}


def _constant_items(model: SystemModel) -> List[Tuple[str, se.Basic]]:
    return sorted(((str(k), v) for k, v in model.constants.items()), key=lambda kv: kv[0])


def _number_or_text(value: se.Basic) -> Union[float, str]:
    value = as_expression(value)
    if value.is_Number:
        return float(value)
    return sympy.sstr(to_sympy(value))


_CONSTANT_MEANINGS = (
    (re.compile(r'(.+)_fs_(\w+)$'), "foreshortening integral {k} of {link}: h_ab(xi) = "
                                   "int_0^xi phi_a' phi_b' (serialdyn_ros.core.foreshortening)"),
    (re.compile(r'(.+)_tip(\d+)$'), 'phi_{k}(1) = psi_{k}(length) of {link} '
                                    "(the paper's she[i])"),
    (re.compile(r'(.+)_slope(\d+)$'), "phi_{k}'(1) = length * psi_{k}'(length) of {link}"),
    (re.compile(r'(.+)_xint(\d+)$'), 'integral of xi * phi_{k} over [0, 1], {link}'),
    (re.compile(r'(.+)_int(\d+)$'), 'integral of phi_{k} over [0, 1], {link}'),
    (re.compile(r'(.+)_mass(\d)(\d)$'), 'integral of phi_{k} * phi_{j} over [0, 1], {link}'),
    (re.compile(r'(.+)_stiff(\d)(\d)$'), "integral of phi_{k}'' * phi_{j}'' over [0, 1], "
                                         '{link}'),
)


def describe_constant(name: str) -> str:
    """Return what a beam-mode constant symbol stands for."""
    for pattern, text in _CONSTANT_MEANINGS:
        match = pattern.match(name)
        if match:
            groups = match.groups()
            j = groups[2] if len(groups) > 2 else groups[1]
            return text.format(link=groups[0], k=groups[1], j=j)
    return 'beam-mode constant'


# -- text -----------------------------------------------------------------------------

class _TextNames:
    """Map coordinates to q1..qN, velocities to qd1..qdN and trig functions to C5, S34."""

    def __init__(self, model: SystemModel) -> None:
        n = model.size
        used = set(model.system.parameters) | {str(k) for k in model.constants}
        self.short = not any(_SHORT_NAME.fullmatch(name) for name in used)
        self.index = {}
        self.symbols = {}
        for k, (qs, vs) in enumerate(zip(model.q, model.qd), start=1):
            q, v = sympy.Symbol(str(qs)), sympy.Symbol(str(vs))
            if self.short:
                self.symbols[q] = sympy.Symbol(f'q{k}')
                self.symbols[v] = sympy.Symbol(f'qd{k}')
            self.index[self.symbols.get(q, q)] = k
        self.separator = '' if n <= 9 else '_'

    def trig_name(self, func: sympy.Expr) -> Optional[str]:
        """Return the short name of ``sin``/``cos`` of a sum of distinct coordinates."""
        arg = func.args[0]
        terms = arg.args if isinstance(arg, sympy.Add) else (arg,)
        indices = []
        for t in terms:
            if t not in self.index:
                return None
            indices.append(self.index[t])
        if len(set(indices)) != len(indices):
            return None
        letter = 'S' if isinstance(func, sympy.sin) else 'C'
        return letter + self.separator.join(str(i) for i in sorted(indices))

    def render(self, expr: sympy.Expr) -> str:
        """Return the paper-style text of ``expr``."""
        expr = expr.xreplace(self.symbols)
        if self.short:
            subs = {}
            for func in expr.atoms(sympy.sin, sympy.cos):
                name = self.trig_name(func)
                if name is not None:
                    subs[func] = sympy.Symbol(name)
            expr = expr.xreplace(subs)
        return sympy.sstr(expr).replace('**', '^')


def _text_label(name: str, r: int, c: int, cols: int, big: bool) -> str:
    label = _TEXT_LABELS[name]
    if cols == 1 and name == 'G':
        return f'{label}{r + 1}' if not big else f'{label}({r + 1})'
    if big:
        return f'{label}({r + 1},{c + 1})'
    return f'{label}{r + 1}{c + 1}'


def _header_lines(form: ClosedForm, prefix: str, names: Optional[_TextNames] = None,
                  latex: bool = False) -> List[str]:
    model = form.model
    lines = [f'{prefix}{model.system.name}: closed-form terms derived by serialdyn '
             f'({model.method} route, simplify={form.level})']
    if names is not None and names.short:
        lines.append(prefix + 'coordinates: ' + ', '.join(
            f'q{k} = {c}' for k, c in enumerate(model.coordinates, start=1)))
        lines.append(prefix + 'velocities: qd<k> = d(q<k>)/dt')
        sep = names.separator
        lines.append(prefix + f'short forms: C5 = cos(q5), S{3}{sep}{4} = sin(q3 + q4), '
                     f'C{5}{sep}{6} = cos(q5 + q6); powers are written ^')
    elif latex:
        lines.append(prefix + 'coordinates: ' + ', '.join(
            f'q_{k} = {c}' for k, c in enumerate(model.coordinates, start=1)))
        lines.append(prefix + r'velocities: \dot{q}_k = d(q_k)/dt')
    else:
        lines.append(prefix + 'coordinates: ' + ', '.join(model.coordinates))
        lines.append(prefix + 'velocities: <coordinate>_dot')
    lines.append(prefix + 'actuated joints (columns of B): ' + ', '.join(model.actuated))
    gravity = ', '.join(sympy.sstr(to_sympy(as_expression(g))) for g in model.gravity)
    lines.append(prefix + f'gravity: [{gravity}] (substituted in G)')
    values = _parameter_values(model)
    lines.append(prefix + 'parameters: ' + ', '.join(f'{k} = {v!r}' for k, v in values.items()))
    for cname, value in _constant_items(model):
        shown = _number_or_text(value)
        shown = repr(shown) if isinstance(shown, float) else shown
        lines.append(prefix + f'constant {cname} = {shown}: {describe_constant(cname)}')
    for label, used, reason in form.fallbacks:
        lines.append(prefix + f'note: {label} kept at simplify={used} ({reason})')
    return lines


def format_text(form: ClosedForm) -> str:
    """Return the terms as the paper prints them: ``M_CP11 = -(C5*L5c*m5 + ...)*S34``."""
    names = _TextNames(form.model)
    lines = _header_lines(form, '# ', names)
    big = form.model.size > 9
    for name, rows in form.terms.items():
        n_rows, n_cols = len(rows), len(rows[0]) if rows else 0
        lines.append('')
        note = ' (symmetric; the entries below the diagonal are not repeated)' \
            if name in SYMMETRIC_TERMS else ''
        lines.append(f'# {_TEXT_LABELS[name]} ({n_rows} x {n_cols}){note}')
        for r in range(n_rows):
            for c in range(n_cols):
                if name in SYMMETRIC_TERMS and c < r:
                    continue
                label = _text_label(name, r, c, n_cols, big)
                lines.append(f'{label} = {names.render(rows[r][c])}')
    return '\n'.join(lines) + '\n'


# -- LaTeX -------------------------------------------------------------------------------

def _latex_symbol_names(model: SystemModel) -> Dict[sympy.Symbol, str]:
    names: Dict[sympy.Symbol, str] = {}
    for k, (qs, vs) in enumerate(zip(model.q, model.qd), start=1):
        names[sympy.Symbol(str(qs))] = f'q_{{{k}}}'
        names[sympy.Symbol(str(vs))] = rf'\dot{{q}}_{{{k}}}'
    others = list(model.system.parameters) + [str(k) for k in model.constants]
    for name in others:
        if '_' in name:
            names[sympy.Symbol(name)] = r'\mathrm{' + name.replace('_', r'\_') + '}'
    return names


def format_latex(form: ClosedForm) -> str:
    """Return the terms in LaTeX: a ``bmatrix`` per term and an ``align*`` of its entries."""
    model = form.model
    symbol_names = _latex_symbol_names(model)
    lines = _header_lines(form, '% ', latex=True)
    for name, rows in form.terms.items():
        letter, sub = _LATEX_LABELS[name]
        label = f'{letter}_{{{sub}}}' if sub else letter
        cells, entries = [], []
        for r, row in enumerate(rows):
            cell_row = []
            for c, expr in enumerate(row):
                text = sympy.latex(expr, symbol_names=symbol_names)
                sep = ',' if model.size > 9 else ''
                i, j = (c, r) if name in SYMMETRIC_TERMS and c < r else (r, c)
                index = f'{i + 1}' if name == 'G' else f'{i + 1}{sep}{j + 1}'
                entry = f'{letter}_{{{sub},{index}}}' if sub else f'{letter}_{{{index}}}'
                if len(text) <= 24:
                    cell_row.append(text)
                else:
                    cell_row.append(entry)
                    if not (name in SYMMETRIC_TERMS and c < r):
                        entries.append(rf'{entry} &= {text}')
            cells.append(' & '.join(cell_row))
        lines.append('')
        lines.append(r'\[')
        lines.append(f'{label} = \\begin{{bmatrix}}')
        lines.append(' \\\\\n'.join(cells))
        lines.append(r'\end{bmatrix}')
        lines.append(r'\]')
        if entries:
            lines.append(r'\begin{align*}')
            lines.append(' \\\\\n'.join(entries))
            lines.append(r'\end{align*}')
    return '\n'.join(lines) + '\n'


# -- Python -----------------------------------------------------------------------------

def format_python(form: ClosedForm) -> str:
    """Return a Python module with one function ``term(q, qd=None, p=None)`` per term."""
    model = form.model
    params = _parameter_values(model)
    constants = _constant_items(model)
    clash = sorted(_RESERVED_PYTHON & (set(params) | set(model.coordinates)
                                       | {c for c, _ in constants}))
    if clash:
        raise ValueError(f'name(s) {", ".join(clash)} clash with the generated Python '
                         'module; use another format')
    coordinates = list(model.coordinates)
    velocities = [str(v) for v in model.qd]
    n = model.size
    lines = ['"""', f'Closed-form terms of {model.system.name}, generated by serialdyn derive '
             f'({model.method} route, simplify={form.level}).', '',
             'Each function takes q and qd (sequences in COORDINATES order; qd defaults to '
             'zeros) and',
             'p (parameter name -> value, default PARAMETERS) and returns the term as a list '
             'of rows.', '"""', '', 'import math', '',
             f'COORDINATES = {tuple(coordinates)!r}',
             f'VELOCITIES = {tuple(velocities)!r}',
             f'ACTUATED = {tuple(model.actuated)!r}',
             f'PARAMETERS = {params!r}']
    for label, used, reason in form.fallbacks:
        lines.append(f'# note: {label} kept at simplify={used} ({reason})')
    constant_code = {}
    for c, v in constants:
        v = as_expression(v)
        constant_code[c] = repr(float(v)) if v.is_Number else \
            pycode(to_sympy(v), fully_qualified_modules=True)
    constant_deps = {c: {str(s) for s in as_expression(v).free_symbols} for c, v in constants}
    for name, rows in form.terms.items():
        used = set()
        for row in rows:
            for expr in row:
                used |= {str(s) for s in expr.free_symbols}
        used_constants = [c for c, _ in constants if c in used]
        for c in used_constants:
            used |= constant_deps[c]
        lines += ['', '', f'def {name}(_q, _qd=None, _p=None):',
                  f'    """Return {name} ({len(rows)} x {len(rows[0]) if rows else 0})."""',
                  '    _p = PARAMETERS if _p is None else _p',
                  f'    _qd = (0.0,) * {n} if _qd is None else _qd']
        lines.append(f'    ({", ".join(coordinates)},) = _q')
        lines.append(f'    ({", ".join(velocities)},) = _qd')
        for p in sorted(set(params) & used):
            lines.append(f'    {p} = _p[{p!r}]')
        for c in used_constants:
            lines.append(f'    {c} = {constant_code[c]}')
        lines.append('    return [')
        for row in rows:
            lines.append('        [' + ', '.join(pycode(e, fully_qualified_modules=True)
                                                 for e in row) + '],')
        lines.append('    ]')
    return '\n'.join(lines) + '\n'


# -- JSON -------------------------------------------------------------------------------

def closed_form_document(form: ClosedForm) -> Dict[str, object]:
    """Return the JSON document of the closed form (see the module docstring)."""
    model = form.model
    return {
        'format': 'serialdyn-closed-form',
        'version': 1,
        'system': model.system.name,
        'method': model.method,
        'simplify': form.level,
        'coordinates': list(model.coordinates),
        'velocities': list(form.velocities),
        'actuated': list(model.actuated),
        'parameters': sorted(model.system.parameters),
        'parameter_values': _parameter_values(model),
        'constants': {c: _number_or_text(v) for c, v in _constant_items(model)},
        'gravity': [sympy.sstr(to_sympy(as_expression(g))) for g in model.gravity],
        'terms': {name: [[sympy.sstr(e) for e in row] for row in rows]
                  for name, rows in form.terms.items()},
        'fallbacks': [{'entry': label, 'simplify': used, 'reason': reason}
                      for label, used, reason in form.fallbacks],
    }


def format_json(form: ClosedForm) -> str:
    """Return the closed form as JSON text."""
    return json.dumps(closed_form_document(form), indent=1, allow_nan=False) + '\n'


_FORMATTERS = {'text': format_text, 'latex': format_latex, 'python': format_python,
               'json': format_json}


def format_closed_form(form: ClosedForm, fmt: str) -> str:
    """Return ``form`` printed in the format ``fmt`` (text, latex, python or json)."""
    if fmt not in _FORMATTERS:
        raise ValueError(f'format must be one of {", ".join(FORMATS)}, got {fmt!r}')
    return _FORMATTERS[fmt](form)


def render(model: SystemModel, names: Iterable[str] = DEFAULT_TERMS, fmt: str = 'text',
           level: str = 'fast', timeout_s: float = DEFAULT_TIMEOUT_S) -> str:
    """Return the terms ``names`` of ``model`` printed in the format ``fmt``."""
    if fmt not in _FORMATTERS:
        raise ValueError(f'format must be one of {", ".join(FORMATS)}, got {fmt!r}')
    return format_closed_form(closed_form(model, names, level, timeout_s), fmt)
