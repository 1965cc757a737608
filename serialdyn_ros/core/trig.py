r"""
Reduce polynomials in sines and cosines: Pythagoras, angle sums, products to sums.

An expanded expression is a sum of terms ``number * rest * prod trig(form)``: ``rest`` holds
no sines or cosines and ``form`` is an integer vector over the angles (``sin(q3 + q4)`` has
the form ``(.., 1, 1, ..)``, maybe in another basis of angle sums, :class:`AngleBasis`).
Everything works on these tuples, symengine only for ``rest``, which makes it fast.

==========  ============================  ==============================================
Name        Type                          Meaning
==========  ============================  ==============================================
``Form``    tuple of N ints               integer combination of the N angles
``Factor``  ``('c' | 's', Form)``         a cosine or sine of a form
``Term``    ``(number, rest, factors)``   one product, factors sorted
poly        ``{exponents: coefficient}``  exponents ``(cos..., sin...)`` of basis angles
==========  ============================  ==============================================

:func:`reduce_sine_squares` is the package's one Pythagorean reduction
(:math:`\sin^2 b = 1 - \cos^2 b`, every sine left at most linear): :func:`reduce_pythagorean`
applies it to any sympy expression (sines and cosines of any arguments),
:func:`product_candidates` to trig polynomials in bases of angle sums, then pairs terms back
into angle sums (:math:`\sin q_3 \cos q_4 + \cos q_3 \sin q_4 \to \sin(q_3 + q_4)`, what
sympy's ``TR10i`` does, but by hashing); :func:`fourier_terms` turns products into sums.
"""

from __future__ import annotations

from fractions import Fraction
import functools
import math
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import symengine as se
import sympy

from .expressions import as_expression
from .symbolic import from_sympy, to_sympy

Expression = Union[se.Basic, sympy.Basic]

Form = Tuple[int, ...]
Factor = Tuple[str, Form]                       # ('c' | 's', form)
Term = Tuple[se.Basic, se.Basic, Tuple[Factor, ...]]   # (number, rest, sorted factors)


class NotTrigPolynomial(Exception):
    """Raised when an argument of sin/cos is not an integer combination of symbols."""


def _angles_of(expr: se.Basic) -> List[se.Symbol]:
    found: set = set()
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
                raise NotTrigPolynomial(str(arg))
            form.append(int(c))
        if arg.subs({a: 0 for a in angles}) != 0:
            raise NotTrigPolynomial(str(arg))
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
    """Return the terms of an expanded expression (raise NotTrigPolynomial)."""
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
                    raise NotTrigPolynomial(str(factor))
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
    size = len(coords)
    k = next((i for i, c in enumerate(coords) if c), None)
    if k is None:
        result = {(0,) * (2 * size): 1} if kind == 'c' else {}
    else:
        sign = 1 if coords[k] > 0 else -1
        rest = tuple(c - sign if i == k else c for i, c in enumerate(coords))
        cos_b = {tuple(1 if i == k else 0 for i in range(2 * size)): 1}
        sin_b = {tuple(1 if i == size + k else 0 for i in range(2 * size)): sign}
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


def reduce_sine_squares(poly: Dict[Form, Any], basis_size: int) -> Dict[Form, Any]:
    """
    Return ``poly`` with every ``sin(b)**2`` replaced by ``1 - cos(b)**2`` (Pythagoras).

    The coefficients may be integers or any expressions that add and multiply.
    """
    out: Dict[Form, Any] = {}
    for exponents, coefficient in poly.items():
        parts = {exponents: coefficient}
        for angle in range(basis_size):
            reduced: Dict[Form, Any] = {}
            for part, weight in parts.items():
                sine_pairs = part[basis_size + angle] // 2
                if sine_pairs == 0:
                    reduced[part] = reduced.get(part, 0) + weight
                    continue
                base = list(part)
                base[basis_size + angle] -= 2 * sine_pairs
                # sin^(2m) = (1 - cos^2)^m = sum_j comb(m, j) (-1)^j cos^(2j)
                for j in range(sine_pairs + 1):
                    term = list(base)
                    term[angle] += 2 * j
                    term = tuple(term)
                    reduced[term] = (reduced.get(term, 0)
                                     + weight * math.comb(sine_pairs, j) * (-1) ** j)
            parts = reduced
        for part, weight in parts.items():
            out[part] = out.get(part, 0) + weight
    return {e: c for e, c in out.items() if c != 0}


@functools.lru_cache(maxsize=None)
def unit_form(size: int, k: int) -> Form:
    """Return the form of the ``k``-th of ``size`` angles."""
    return tuple(1 if i == k else 0 for i in range(size))


def term_cost(terms: Sequence[Term]) -> int:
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
    basis_size = to_basis.size
    out: List[Term] = []
    for number, rest, factors in terms:
        if factors not in cache:
            poly: Dict[Form, int] = {(0,) * (2 * basis_size): 1}
            for kind, form in factors:
                poly = _poly_mul(poly, _expand_factor(kind, to_basis(form), memo))
            cache[factors] = reduce_sine_squares(poly, basis_size)
        for e, c in cache[factors].items():
            if e not in monomials:
                new_factors = []
                for k in range(basis_size):
                    new_factors += [('c', unit_form(basis_size, k))] * e[k]
                    new_factors += [('s', unit_form(basis_size, k))] * e[basis_size + k]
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


class AngleBasis:
    """Map forms over the angles to coordinates in a basis of angle combinations."""

    def __init__(self, vectors: Sequence[Form]) -> None:
        self.vectors = [tuple(v) for v in vectors]
        self.size = len(self.vectors)
        self._matrix = sympy.Matrix(self.vectors).T          # columns: basis vectors
        self._cache: Dict[Form, Form] = {}

    def __call__(self, form: Form) -> Form:
        if form not in self._cache:
            try:
                sol, free = self._matrix.gauss_jordan_solve(sympy.Matrix(form))
            except ValueError:
                raise NotTrigPolynomial(f'{form} is not in the span of the basis') from None
            if free.shape[0] or not all(s.is_Integer for s in sol):
                raise NotTrigPolynomial(f'{form} is not an integer combination')
            self._cache[form] = tuple(int(s) for s in sol)
        return self._cache[form]

    def angle_form(self, coords: Form) -> Form:
        n = len(self.vectors[0]) if self.vectors else 0
        return tuple(sum(c * v[i] for c, v in zip(coords, self.vectors)) for i in range(n))


def terms_expression(terms: Sequence[Term], angles: Sequence[se.Symbol],
                     basis: Optional[AngleBasis] = None) -> se.Basic:
    """Return the symengine expression of a sum of terms (forms in ``basis`` if given)."""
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
        for form in order + [unit_form(n, k) for k in range(n)]:
            if len(chosen) < n and sympy.Matrix(chosen + [form]).rank() == len(chosen) + 1:
                chosen.append(form)
        if any(sum(map(abs, f)) > 1 for f in chosen) and chosen not in bases:
            bases.append(chosen)
    return bases


def split_trig_polynomial(expr: Expression) -> Tuple[se.Basic, List[se.Symbol], Any]:
    """
    Return ``(expanded, angles, terms)``: ``terms`` None if not a trig polynomial.

    ``expr`` may be symengine or sympy; ``terms`` is ``[]`` without angles.
    """
    if isinstance(expr, sympy.Basic):
        expr = from_sympy(expr)
    expanded = se.expand(as_expression(expr))
    angles = _angles_of(expanded)
    if not angles:
        return expanded, angles, []
    try:
        return expanded, angles, _split_terms(expanded, angles)
    except NotTrigPolynomial:
        return expanded, angles, None


def product_candidates(angles: Sequence[se.Symbol],
                       terms: Sequence[Term]) -> List[Tuple[int, se.Basic]]:
    """
    Return ``(cost, expression)`` of the product forms: Pythagoras-reduced, sums recombined.

    The first is written in the angles themselves; the others in bases of the angle sums
    that occur after recombination (so that ``cos(q5)**2 + cos(q6)**2 - 2*cos(q5)*cos(q6)*
    cos(q5 + q6)`` becomes ``sin(q5 + q6)**2``).
    """
    n = len(angles)
    identity = AngleBasis([unit_form(n, k) for k in range(n)])
    first = _recombine_terms(_reduce_in_basis(terms, identity))
    out = [(term_cost(first), terms_expression(first, angles))]
    for vectors in _candidate_bases(first, n):
        basis = AngleBasis(vectors)
        try:
            other = _recombine_terms(_reduce_in_basis(terms, basis))
        except NotTrigPolynomial:      # not unimodular: some form is not integral
            continue
        out.append((term_cost(other), terms_expression(other, angles, basis)))
    return out


def fourier_terms(terms: Sequence[Term]) -> List[Term]:
    """Return the Fourier series of a sum of terms (products to sums, sympy's ``TR8``)."""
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


def reduce_pythagorean(expr: sympy.Expr) -> sympy.Expr:
    """
    Return ``expr`` expanded and reduced modulo ``sin(x)**2 + cos(x)**2 = 1``.

    Every sine of an argument ``x`` is left at most linear (:func:`reduce_sine_squares`,
    each distinct argument an angle of its own), which is a canonical form for polynomials
    in sines and cosines: two such expressions are equal iff their reductions are.
    """
    expr = sympy.expand(expr)
    trig = expr.atoms(sympy.sin, sympy.cos)
    args = sorted({t.args[0] for t in trig}, key=sympy.default_sort_key)
    if not args:
        return expr
    size = len(args)
    generators = ([sympy.Dummy(f'c{k}') for k in range(size)]
                  + [sympy.Dummy(f's{k}') for k in range(size)])
    position = {g: k for k, g in enumerate(generators)}
    forward = {**{sympy.cos(a): g for a, g in zip(args, generators[:size])},
               **{sympy.sin(a): g for a, g in zip(args, generators[size:])}}
    poly: Dict[Form, Any] = {}
    for term in sympy.Add.make_args(sympy.expand(expr.xreplace(forward))):
        exponents = [0] * (2 * size)
        rest = []
        for factor in sympy.Mul.make_args(term):
            base, power = factor.as_base_exp()
            if base in position and power.is_Integer and power > 0:
                exponents[position[base]] += int(power)
            else:
                rest.append(factor)
        key = tuple(exponents)
        poly[key] = poly.get(key, 0) + sympy.Mul(*rest)
    reduced = reduce_sine_squares(poly, size)
    polynomial = sympy.Add(*[coefficient * sympy.Mul(*[g ** e for g, e in
                                                       zip(generators, exponents) if e])
                             for exponents, coefficient in reduced.items()])
    back = {v: k for k, v in forward.items()}
    return sympy.expand(sympy.expand(polynomial).xreplace(back))


def reduce_matrix(M: se.DenseMatrix) -> se.DenseMatrix:
    """Return ``M`` with every entry reduced by :func:`reduce_pythagorean`."""
    return se.Matrix(M.rows, M.cols, [from_sympy(reduce_pythagorean(to_sympy(entry)))
                                      for entry in M])
