r"""
Compute the foreshortening integrals of a beam with ``geometric_stiffening`` (Kane et al. 1987).

A point at :math:`x` of a bent inextensible beam moves back along the axis by
:math:`s(x) = \tfrac12\int_0^x (w')^2\,dx'`.  With :math:`w = \sum_k \phi_k(x/\ell) q_k`,

.. math::

    s(x) = \frac{1}{2\ell} \sum_{a,b} q_a q_b\,h_{ab}(\xi),\qquad
    h_{ab}(\xi) = \int_0^\xi \phi_a'\phi_b'\,d\xi',

so the beam's points are :math:`r = o + (x - s(x))\,e_x + w\,e_b`: per pair
:math:`a \le b` one more material function :math:`h_{ab}` with the coefficient vector
:math:`-m_{ab} q_a q_b\,e_x / (2\ell)` (:math:`m_{ab}` = 1 if a = b, else 2).  The Gram
matrix of the body (:mod:`serialdyn_ros.core.arm`) then needs, per pair p = (a, b):

==========================  =================================================  ============
Symbol                      Value                                              Shape
==========================  =================================================  ============
``<link>_fs_tip<a>_<b>``    :math:`h_{ab}(1)` (the tip moves back by            P
                            :math:`\sum m_{ab} q_a q_b h_{ab}(1) / 2\ell`)
``<link>_fs_int<a>_<b>``    :math:`\int_0^1 h_{ab}\,d\xi`                       P
``<link>_fs_xint<a>_<b>``   :math:`\int_0^1 \xi\,h_{ab}\,d\xi`                  P
``<link>_fs_phi<k>_<a>_<b>``  :math:`\int_0^1 \phi_k\,h_{ab}\,d\xi`            n x P
``<link>_fs_gram<p>_<r>``   :math:`\int_0^1 h_p h_r\,d\xi` (p, r as a_b)        P x P
==========================  =================================================  ============

Polynomial modes are integrated exactly (the values are expressions of the coefficients);
the transcendental families are interpolated by Chebyshev series of degree
:data:`DEGREE` (from 40-digit samples of the shapes), multiplied and integrated as series.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, List, Sequence, Tuple

import mpmath
import numpy as np
from numpy.polynomial import chebyshev
import symengine as se

from .expressions import symbol

DEGREE = 96


@dataclass(frozen=True)
class Foreshortening:
    """Hold a beam's foreshortening integrals (symbols), pairs ``(a, b)`` with a <= b."""

    pairs: Tuple[Tuple[int, int], ...]
    tip: Tuple[se.Basic, ...]
    integral: Tuple[se.Basic, ...]
    moment: Tuple[se.Basic, ...]
    modal: Tuple[Tuple[se.Basic, ...], ...]          # [k][p]
    gram: Tuple[Tuple[se.Basic, ...], ...]           # [p][r]

    @staticmethod
    def multiplicity(pair: Tuple[int, int]) -> int:
        """Return 1 for a diagonal pair, 2 for an off-diagonal one."""
        return 1 if pair[0] == pair[1] else 2


def pairs_of(n: int) -> Tuple[Tuple[int, int], ...]:
    """Return the pairs ``(a, b)``, 0 <= a <= b < n."""
    return tuple((a, b) for a in range(n) for b in range(a, n))


def _build(name: str, n: int, values: Dict[se.Symbol, se.Basic],
           integrals: Callable[[str, Tuple], se.Basic]) -> Foreshortening:
    """Name every integral ``integrals(kind, index)`` as a symbol and record its value."""
    pairs = pairs_of(n)

    def named(label: str, value: se.Basic) -> se.Symbol:
        sym = symbol(f'{name}_fs_{label}')
        values[sym] = value
        return sym

    def tag(p) -> str:
        return f'{p[0] + 1}_{p[1] + 1}'

    tip = tuple(named(f'tip{tag(p)}', integrals('tip', p)) for p in pairs)
    integral = tuple(named(f'int{tag(p)}', integrals('int', p)) for p in pairs)
    moment = tuple(named(f'xint{tag(p)}', integrals('xint', p)) for p in pairs)
    modal = tuple(tuple(named(f'phi{k + 1}_{tag(p)}', integrals('phi', (k, p)))
                        for p in pairs) for k in range(n))
    gram: List[List[se.Basic]] = [[se.Integer(0)] * len(pairs) for _ in pairs]
    for i, p in enumerate(pairs):
        for j in range(i, len(pairs)):
            gram[i][j] = gram[j][i] = named(f'gram{tag(p)}_{tag(pairs[j])}',
                                            integrals('gram', (p, pairs[j])))
    return Foreshortening(pairs, tip, integral, moment, modal, tuple(map(tuple, gram)))


# -- polynomial modes: exact ------------------------------------------------------------------

Poly = Dict[int, se.Basic]


def _times(a: Poly, b: Poly) -> Poly:
    out: Poly = {}
    for pa, ca in a.items():
        for pb, cb in b.items():
            out[pa + pb] = out.get(pa + pb, se.Integer(0)) + ca * cb
    return out


def _derivative(a: Poly) -> Poly:
    return {p - 1: p * c for p, c in a.items() if p > 0}


def _antiderivative(a: Poly) -> Poly:
    return {p + 1: c / se.Integer(p + 1) for p, c in a.items()}


def _definite(a: Poly) -> se.Basic:
    return se.expand(sum((c / se.Integer(p + 1) for p, c in a.items()), se.Integer(0)))


def polynomial(name: str, coefficients: Sequence[Poly],
               values: Dict[se.Symbol, se.Basic]) -> Foreshortening:
    """Return the integrals of polynomial modes ``{power: coefficient}``, exactly."""
    slopes = [_derivative(c) for c in coefficients]
    h = {p: _antiderivative(_times(slopes[p[0]], slopes[p[1]]))
         for p in pairs_of(len(coefficients))}

    def integrals(kind: str, index) -> se.Basic:
        if kind == 'tip':
            return se.expand(sum(h[index].values(), se.Integer(0)))
        if kind == 'int':
            return _definite(h[index])
        if kind == 'xint':
            return _definite(_times({1: se.Integer(1)}, h[index]))
        if kind == 'phi':
            k, p = index
            return _definite(_times(coefficients[k], h[p]))
        p, r = index
        return _definite(_times(h[p], h[r]))

    return _build(name, len(coefficients), values, integrals)


# -- transcendental modes: Chebyshev series ------------------------------------------------------


def _series(f: Callable) -> chebyshev.Chebyshev:
    """Return the Chebyshev interpolant on [0, 1] of the mpmath callable ``f``."""
    with mpmath.workdps(40):
        coefficients = chebyshev.chebinterpolate(
            lambda t: np.array([float(f((mpmath.mpf(float(v)) + 1) / 2)) for v in t]), DEGREE)
    return chebyshev.Chebyshev(coefficients, domain=[0, 1])


def _integral(series: chebyshev.Chebyshev) -> float:
    return float(series.integ(lbnd=0)(1.0))


def numeric(name: str, shapes: Sequence[Tuple[Callable, Callable]],
            values: Dict[se.Symbol, se.Basic]) -> Foreshortening:
    """Return the integrals of modes given as ``(phi, dphi)`` mpmath callables on [0, 1]."""
    phi = [_series(s[0]) for s in shapes]
    slope = [_series(s[1]) for s in shapes]
    h = {p: (slope[p[0]] * slope[p[1]]).integ(lbnd=0) for p in pairs_of(len(shapes))}
    xi = chebyshev.Chebyshev([0.5, 0.5], domain=[0, 1])

    def integrals(kind: str, index) -> se.Basic:
        if kind == 'tip':
            value = float(h[index](1.0))
        elif kind == 'int':
            value = _integral(h[index])
        elif kind == 'xint':
            value = _integral(xi * h[index])
        elif kind == 'phi':
            k, p = index
            value = _integral(phi[k] * h[p])
        else:
            p, r = index
            value = _integral(h[p] * h[r])
        return se.RealDouble(value)

    return _build(name, len(shapes), values, integrals)
