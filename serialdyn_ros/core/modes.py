r"""
Compute the assumed-mode constants of an Euler-Bernoulli beam (paper section 2).

A flexible link of length :math:`\ell` deflects by :math:`u(x, t) = \sum_k \psi_k(x) q_{fk}(t)`
with :math:`\psi_k(x) = \phi_k(\xi)`, :math:`\xi = x / \ell`.  Everything the dynamics needs from
the shapes reduces to a handful of dimensionless numbers, which enter the derived model as
symbols (so the closed form reads like the paper's ``she[i]``) with values attached:

=====================  ======================================================  ==========
Symbol                 Value                                                   Shape
=====================  ======================================================  ==========
``<link>_tip<k>``      :math:`\phi_k(1)` (the paper's ``she[k]``)               scalar
``<link>_slope<k>``    :math:`\phi_k'(1)`, so :math:`\psi_k'(\ell)=\phi_k'(1)/\ell`  scalar
``<link>_int<k>``      :math:`\int_0^1 \phi_k\,d\xi`                            scalar
``<link>_xint<k>``     :math:`\int_0^1 \xi\,\phi_k\,d\xi`                       scalar
``<link>_mass<i><j>``  :math:`\int_0^1 \phi_i \phi_j\,d\xi`                     n x n
``<link>_stiff<i><j>`` :math:`\int_0^1 \phi_i'' \phi_j''\,d\xi`                 n x n
``root slope``         :math:`\phi_k'(0)` (0 for clamped modes; enters B)       scalar
=====================  ======================================================  ==========

``clamped_free`` uses the cantilever eigenfunctions
:math:`\phi_k = \cosh b\xi - \cos b\xi - s_k(\sinh b\xi - \sin b\xi)` with
:math:`\cos b \cosh b = -1`, which are orthonormal (:math:`\int \phi_i\phi_j = \delta_{ij}`,
:math:`\int \phi_i''\phi_j'' = b_i^4 \delta_{ij}`, tip value :math:`\pm 2`); the exact zeros and
ones stay exact, the transcendental numbers become symbols with 17-digit values.
``polynomial`` modes :math:`\phi_k = \sum_{n\ge 2} c_{kn} \xi^n` are integrated exactly.
``clamped_mass`` modes (:mod:`serialdyn_ros.core.clamped_mass`) are the eigenfunctions of a
cantilever carrying a tip body, for the ratios :math:`(\mu, j)` that
:func:`serialdyn_ros.core.clamped_mass.tip_loads` gives at the parameters' defaults: the
shapes are a basis chosen once per derivation (changing a mass at run time keeps them, and
the model stays an exact Ritz model of the beam; the body's own dynamics always come from
the links that carry it).  Their mass integrals are not the identity
(:math:`\int\phi_a\phi_b = -\mu\phi_a(1)\phi_b(1) - j\phi_a'(1)\phi_b'(1)`, a != b) and
their stiffness integrals are diagonal.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Dict, List, Optional, Tuple

import mpmath
import symengine as se

from . import clamped_mass, foreshortening
from .description import ClampedFree, ClampedMass, FlexibleLink, Polynomial
from .expressions import symbol


@dataclass(frozen=True)
class BeamConstants:
    """Hold the dimensionless mode integrals of one beam, symbolic, with their values."""

    tip: Tuple[se.Basic, ...]
    slope: Tuple[se.Basic, ...]
    root_slope: Tuple[se.Basic, ...]
    integral: Tuple[se.Basic, ...]
    moment: Tuple[se.Basic, ...]
    mass: se.DenseMatrix
    stiffness: se.DenseMatrix
    values: Dict[se.Symbol, se.Basic]
    foreshortening: Optional[foreshortening.Foreshortening] = None


def clamped_free_eigenvalue(k: int) -> mpmath.mpf:
    """Return the k-th root (k from 1) of ``cos b cosh b = -1`` to 30 digits."""
    with mpmath.workdps(40):
        guess = (2 * k - 1) * mpmath.pi / 2
        return mpmath.findroot(lambda b: mpmath.cos(b) * mpmath.cosh(b) + 1, guess)


def clamped_free_shape(k: int):
    """Return ``(phi, dphi, ddphi)`` of the k-th cantilever mode as mpmath callables."""
    b = clamped_free_eigenvalue(k)
    s = (mpmath.cosh(b) + mpmath.cos(b)) / (mpmath.sinh(b) + mpmath.sin(b))

    def phi(xi):
        return (mpmath.cosh(b * xi) - mpmath.cos(b * xi)
                - s * (mpmath.sinh(b * xi) - mpmath.sin(b * xi)))

    def dphi(xi):
        return b * (mpmath.sinh(b * xi) + mpmath.sin(b * xi)
                    - s * (mpmath.cosh(b * xi) - mpmath.cos(b * xi)))

    def ddphi(xi):
        return b ** 2 * (mpmath.cosh(b * xi) + mpmath.cos(b * xi)
                         - s * (mpmath.sinh(b * xi) + mpmath.sin(b * xi)))

    return phi, dphi, ddphi


def _named(values: Dict[se.Symbol, se.Basic], name: str, value) -> se.Basic:
    """Return a symbol called ``name`` and record its value."""
    sym = symbol(name)
    values[sym] = value
    return sym


def _clamped_free(link: FlexibleLink) -> BeamConstants:
    n = link.modes
    values: Dict[se.Symbol, se.Basic] = {}
    tip, slope, integral, moment = [], [], [], []
    stiffness = se.zeros(n, n)
    with mpmath.workdps(40):
        for k in range(1, n + 1):
            phi, dphi, _ = clamped_free_shape(k)
            b = clamped_free_eigenvalue(k)
            tip.append(_named(values, f'{link.name}_tip{k}', se.Float(str(phi(1)), 53)))
            slope.append(_named(values, f'{link.name}_slope{k}', se.Float(str(dphi(1)), 53)))
            integral.append(_named(values, f'{link.name}_int{k}',
                                   se.Float(str(mpmath.quad(phi, [0, 1])), 53)))
            moment.append(_named(values, f'{link.name}_xint{k}',
                                 se.Float(str(mpmath.quad(lambda x: x * phi(x), [0, 1])), 53)))
            stiffness[k - 1, k - 1] = _named(values, f'{link.name}_stiff{k}{k}',
                                             se.Float(str(b ** 4), 53))
    return BeamConstants(tuple(tip), tuple(slope), tuple(se.Integer(0) for _ in range(n)),
                         tuple(integral), tuple(moment), se.eye(n), stiffness, values)


def _polynomial(link: FlexibleLink, shape: Polynomial) -> BeamConstants:
    n = link.modes
    values: Dict[se.Symbol, se.Basic] = {}
    coeffs: List[Dict[int, se.Basic]] = [
        {power: c for power, c in enumerate(row, start=2)} for row in shape.coefficients]

    def integral_of(poly: Dict[int, se.Basic]) -> se.Basic:
        return se.expand(sum((c / se.Integer(p + 1) for p, c in poly.items()), se.Integer(0)))

    def times(a: Dict[int, se.Basic], b: Dict[int, se.Basic]) -> Dict[int, se.Basic]:
        out: Dict[int, se.Basic] = {}
        for pa, ca in a.items():
            for pb, cb in b.items():
                out[pa + pb] = out.get(pa + pb, se.Integer(0)) + ca * cb
        return out

    def derivative(a: Dict[int, se.Basic]) -> Dict[int, se.Basic]:
        return {p - 1: p * c for p, c in a.items() if p > 0}

    tip, slope, integral, moment = [], [], [], []
    mass = se.zeros(n, n)
    stiffness = se.zeros(n, n)
    for k, poly in enumerate(coeffs, start=1):
        tip.append(_named(values, f'{link.name}_tip{k}',
                          se.expand(sum(poly.values(), se.Integer(0)))))
        slope.append(_named(values, f'{link.name}_slope{k}',
                            se.expand(sum(derivative(poly).values(), se.Integer(0)))))
        integral.append(_named(values, f'{link.name}_int{k}', integral_of(poly)))
        moment.append(_named(values, f'{link.name}_xint{k}', integral_of(times({1: 1}, poly))))
    for i in range(n):
        for j in range(i, n):
            mij = _named(values, f'{link.name}_mass{i + 1}{j + 1}',
                         integral_of(times(coeffs[i], coeffs[j])))
            kij = _named(values, f'{link.name}_stiff{i + 1}{j + 1}',
                         integral_of(times(derivative(derivative(coeffs[i])),
                                           derivative(derivative(coeffs[j])))))
            mass[i, j] = mass[j, i] = mij
            stiffness[i, j] = stiffness[j, i] = kij
    # Every mode starts at xi**2, so the root slope (and the modal rows of B) is exactly zero.
    return BeamConstants(tuple(tip), tuple(slope), tuple(se.Integer(0) for _ in range(n)),
                         tuple(integral), tuple(moment), mass, stiffness, values)


def _float(value) -> se.Basic:
    return se.Float(mpmath.nstr(value, 25), 53)


def _clamped_mass(link: FlexibleLink, tip_load: Optional[Tuple[float, float]]) -> BeamConstants:
    if tip_load is None:
        raise ValueError(f'link {link.name!r}: the clamped_mass modes need the tip load '
                         '(derive the arm through its system: serialdyn_ros.core.'
                         'clamped_mass.tip_loads)')
    n = link.modes
    numbers = clamped_mass.shape_numbers(n, *tip_load)
    values: Dict[se.Symbol, se.Basic] = {}
    lists = {key: [_named(values, f'{link.name}_{name}{k + 1}', _float(v))
                   for k, v in enumerate(numbers[key])]
             for key, name in (('tip', 'tip'), ('slope', 'slope'), ('integral', 'int'),
                               ('moment', 'xint'))}
    mass = se.zeros(n, n)
    stiffness = se.zeros(n, n)
    for a in range(n):
        mass[a, a] = se.Integer(1)
        stiffness[a, a] = _named(values, f'{link.name}_stiff{a + 1}{a + 1}',
                                 _float(numbers['stiffness'][a][a]))
        for b in range(a + 1, n):
            mass[a, b] = mass[b, a] = _named(values, f'{link.name}_mass{a + 1}{b + 1}',
                                             _float(numbers['mass'][a][b]))
    return BeamConstants(tuple(lists['tip']), tuple(lists['slope']),
                         tuple(se.Integer(0) for _ in range(n)), tuple(lists['integral']),
                         tuple(lists['moment']), mass, stiffness, values)


def beam_constants(link: FlexibleLink,
                   tip_load: Optional[Tuple[float, float]] = None) -> BeamConstants:
    """
    Return the symbolic mode constants of a flexible link, with their values.

    ``tip_load`` is the ``(mu, j)`` of a ``clamped_mass`` link (see
    :func:`serialdyn_ros.core.clamped_mass.tip_loads`), ignored by the other families.
    """
    if isinstance(link.shape, ClampedFree):
        consts = _clamped_free(link)
    elif isinstance(link.shape, Polynomial):
        consts = _polynomial(link, link.shape)
    elif isinstance(link.shape, ClampedMass):
        consts = _clamped_mass(link, tip_load)
    else:
        raise TypeError(f'unsupported mode shape {link.shape!r}')
    if not link.geometric_stiffening:
        return consts
    values = dict(consts.values)
    if isinstance(link.shape, Polynomial):
        coefficients = [{power: c for power, c in enumerate(row, start=2)}
                        for row in link.shape.coefficients]
        extra = foreshortening.polynomial(link.name, coefficients, values)
    elif isinstance(link.shape, ClampedFree):
        extra = foreshortening.numeric(
            link.name, [clamped_free_shape(k)[:2] for k in range(1, link.modes + 1)], values)
    else:
        shapes = clamped_mass.shape_numbers(link.modes, *tip_load)['shapes']
        extra = foreshortening.numeric(link.name, [s[:2] for s in shapes], values)
    return replace(consts, values=values, foreshortening=extra)
