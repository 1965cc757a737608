r"""
Check the assumed-mode constants of :mod:`serialdyn_ros.core.modes` by independent routes.

For ``clamped_free`` modes :math:`\phi_k(\xi) = \cosh b\xi - \cos b\xi - s_k(\sinh b\xi -
\sin b\xi)`, :math:`\cos b \cosh b = -1`:

.. math::

    \int_0^1 \phi_i\phi_j\,d\xi = \delta_{ij},\quad \phi_k(1) = 2(-1)^{k+1},\quad
    \int_0^1 \phi_i''\phi_j''\,d\xi = \beta_i^4\delta_{ij},\quad
    K_{kk} = EI\,\beta_k^4/\ell^3

with :math:`\beta_k` from tables (1.875104068711961, 4.694091132974175, 7.854757438237613),
integrals by this test's own Gauss-Legendre quadrature (of the core's shape functions and
of the reference model's own closed form).  Polynomial modes :math:`\phi = \sum c_n \xi^n`
are integrated exactly with :class:`fractions.Fraction` and by quadrature.

==================  ======  ===========================================================
Symbol              Shape   Meaning
==================  ======  ===========================================================
``phi_k``           -       k-th mode shape in :math:`\xi = x/\ell`
``beta_k``          scalar  k-th cantilever eigenvalue
``K``               n x n   modal stiffness of the link, :math:`EI/\ell^3 \int\phi''\phi''`
==================  ======  ===========================================================
"""

from fractions import Fraction
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
import symengine as se
import yaml

from reference_model import cantilever_mode, gauss_legendre, polynomial_mode
from serialdyn_ros.core.arm import derive_arm
from serialdyn_ros.core.description import arm_from_document
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.expressions import evaluate
from serialdyn_ros.core.modes import (beam_constants, clamped_free_eigenvalue,
                                      clamped_free_shape)
import systems

BETA = (1.875104068711961, 4.694091132974175, 7.854757438237613)
NODES = 40


def beam_arm(shape, modes: int, parameters=None):
    """Return an arm (built from YAML text) of one revolute joint carrying one beam."""
    text = f"""
    name: beam_arm
    joints:
      - name: joint
        type: revolute
        axis: [0, 0, 1]
        link:
          name: beam
          flexible: {{length: ell, mass_per_length: rho, flexural_rigidity: EI,
                      bending: y, modes: {modes}, shape: {shape}}}
    """
    values = {'ell': 1.7, 'rho': 2.0, 'EI': 350.0}
    values.update(parameters or {})
    return arm_from_document(yaml.safe_load(text), values, 'arm'), values


def constant_values(constants, values):
    """Return the constants' values (expressions of the parameters) as floats."""
    return {str(k): evaluate(v, values) for k, v in constants.values.items()}


def quadrature(f):
    """Return the Gauss-Legendre integral of ``f`` over [0, 1]."""
    x, w = gauss_legendre(NODES)
    return float(np.sum(w * f(x)))


def test_clamped_free_eigenvalues_match_tables():
    """Check the core's roots against tables and the residual of cos b cosh b = -1."""
    for k, beta in enumerate(BETA, start=1):
        root = float(clamped_free_eigenvalue(k))
        assert root == pytest.approx(beta, rel=1e-15)
    for k in range(1, 11):
        root = float(clamped_free_eigenvalue(k))
        assert (k - 1) * math.pi < root < k * math.pi
        # cos b + 1/cosh b = 0 to the rounding of b itself.
        assert abs(math.cos(root) + 1.0 / math.cosh(root)) <= 2 * math.ulp(root)
        if k > 3:
            assert root == pytest.approx((2 * k - 1) * math.pi / 2, rel=1e-3)


def test_core_shapes_are_orthonormal():
    """Integrate the core's shape functions with our own quadrature."""
    shapes = [clamped_free_shape(k) for k in (1, 2, 3)]

    def vectorised(f):
        return lambda x: np.array([float(f(float(v))) for v in x])

    gram = np.array([[quadrature(lambda x, a=a, b=b: vectorised(a[0])(x) * vectorised(b[0])(x))
                      for b in shapes] for a in shapes])
    assert_allclose(gram, np.eye(3), atol=1e-13)
    curvature = np.array([[quadrature(lambda x, a=a, b=b: vectorised(a[2])(x)
                                      * vectorised(b[2])(x)) for b in shapes] for a in shapes])
    assert_allclose(curvature, np.diag(np.array(BETA) ** 4), rtol=1e-12, atol=1e-9)
    for k, (phi, dphi, _) in enumerate(shapes, start=1):
        assert float(phi(0)) == pytest.approx(0.0, abs=1e-15)
        assert float(dphi(0)) == pytest.approx(0.0, abs=1e-15)
        assert float(phi(1)) == pytest.approx(2.0 * (-1) ** (k + 1), rel=1e-14)


def test_reference_closed_form_is_orthonormal():
    """Check the reference model's own closed form (double precision) the same way."""
    modes = [cantilever_mode(k) for k in (1, 2, 3)]
    gram = np.array([[quadrature(lambda x, a=a, b=b: a.value(x) * b.value(x))
                      for b in modes] for a in modes])
    assert_allclose(gram, np.eye(3), atol=1e-12)
    for k, mode in enumerate(modes, start=1):
        assert mode.value(np.array([1.0]))[0] == pytest.approx(2.0 * (-1) ** (k + 1), rel=1e-12)


def test_clamped_free_constants():
    """Check tip, slope, integrals, mass and stiffness constants of 3 cantilever modes."""
    arm, values = beam_arm('clamped_free', 3)
    link = arm.joints[0].link
    consts = beam_constants(link)
    numbers = constant_values(consts, values)
    modes = [cantilever_mode(k) for k in (1, 2, 3)]
    for k, mode in enumerate(modes):
        assert evaluate(consts.tip[k].subs(consts.values), values) == \
            pytest.approx(2.0 * (-1) ** k, rel=1e-14)
        assert evaluate(consts.slope[k].subs(consts.values), values) == \
            pytest.approx(mode.slope(np.array([1.0]))[0], rel=1e-11)
        assert evaluate(consts.integral[k].subs(consts.values), values) == \
            pytest.approx(quadrature(mode.value), rel=1e-11)
        assert evaluate(consts.moment[k].subs(consts.values), values) == \
            pytest.approx(quadrature(lambda x, m=mode: x * m.value(x)), rel=1e-11)
        assert consts.root_slope[k] == 0
    mass = np.array([[evaluate(se.sympify(consts.mass[i, j]).subs(consts.values), values)
                      for j in range(3)] for i in range(3)])
    assert_allclose(mass, np.eye(3), atol=0)
    stiffness = np.array([[evaluate(se.sympify(consts.stiffness[i, j]).subs(consts.values),
                                    values) for j in range(3)] for i in range(3)])
    assert_allclose(stiffness, np.diag(np.array(BETA) ** 4), rtol=1e-14, atol=0)
    assert len(numbers) >= 3 * 5


def test_derived_stiffness_is_ei_beta4_over_length3():
    """Check the arm model's K: EI beta_k^4 / ell^3 on the diagonal, 0 elsewhere."""
    arm, values = beam_arm('clamped_free', 3)
    model = derive_arm(arm)
    assert model.coordinates == ('joint', 'beam_mode1', 'beam_mode2', 'beam_mode3')
    K = np.array([[evaluate(se.sympify(model.K[i, j]).subs(model.constants), values)
                   for j in range(4)] for i in range(4)])
    expected = np.zeros((4, 4))
    expected[1:, 1:] = np.diag(values['EI'] * np.array(BETA) ** 4 / values['ell'] ** 3)
    assert_allclose(K, expected, rtol=1e-14, atol=0)
    B = np.array([[evaluate(se.sympify(model.B[i, j]).subs(model.constants), values)
                   for j in range(1)] for i in range(4)])
    assert_allclose(B, [[1], [0], [0], [0]], atol=0)


def test_system_stiffness_follows_parameter_changes():
    """Check the numeric model's K of 5.2 with 2 modes per link after changing EI and length."""
    values = {'EI1': 1.5e4, 'l1': 2.5, 'EI2': 3e4, 'l2': 3.5}
    fresh = compile_model(systems.composed('two_modes'), values=values, backend='lambda')
    K = fresh.stiffness_matrix()
    rows = {c: k for k, c in enumerate(fresh.coordinates)}
    for link, ei, ell in ((1, 'EI1', 'l1'), (2, 'EI2', 'l2')):
        for k in (1, 2):
            r = rows[f'ralf_link{link}_mode{k}']
            assert K[r, r] == pytest.approx(values[ei] * BETA[k - 1] ** 4 / values[ell] ** 3,
                                            rel=1e-13)
    off = K - np.diag(np.diag(K))
    assert_allclose(off, 0, atol=0)


def _fraction_integral(poly):
    """Return the exact integral over [0, 1] of ``{power: coefficient}``."""
    return sum((c / (p + 1) for p, c in poly.items()), Fraction(0))


def _times(a, b):
    out = {}
    for pa, ca in a.items():
        for pb, cb in b.items():
            out[pa + pb] = out.get(pa + pb, Fraction(0)) + ca * cb
    return out


def _derivative(a):
    return {p - 1: p * c for p, c in a.items() if p > 0}


def test_polynomial_constants_exact():
    """Check polynomial-mode constants against Fraction arithmetic and quadrature."""
    rows = [['3/2', '-1/2'], [0, 1, '-2/3', '1/5'], [2, -3, 1]]
    lists = ', '.join('[' + ', '.join(str(c) for c in r) + ']' for r in rows)
    shape = '{polynomial: [' + lists + ']}'
    arm, values = beam_arm(shape, 3)
    consts = beam_constants(arm.joints[0].link)
    polys = [{n: Fraction(str(c)) for n, c in enumerate(r, start=2)} for r in rows]
    modes = [polynomial_mode([float(Fraction(str(c))) for c in r]) for r in rows]

    def exact(sym):
        value = se.sympify(sym).subs(consts.values)
        assert value.is_Number and not value.is_Float, value
        return Fraction(str(value))

    for k, (poly, mode) in enumerate(zip(polys, modes)):
        assert exact(consts.tip[k]) == sum(poly.values())
        assert exact(consts.slope[k]) == sum(_derivative(poly).values())
        assert exact(consts.integral[k]) == _fraction_integral(poly)
        assert exact(consts.moment[k]) == _fraction_integral(_times({1: Fraction(1)}, poly))
        assert float(exact(consts.integral[k])) == pytest.approx(quadrature(mode.value),
                                                                 rel=1e-14)
        for j, (other, other_mode) in enumerate(zip(polys, modes)):
            m = _fraction_integral(_times(poly, other))
            s = _fraction_integral(_times(_derivative(_derivative(poly)),
                                          _derivative(_derivative(other))))
            assert exact(consts.mass[k, j]) == m
            assert exact(consts.stiffness[k, j]) == s
            assert float(m) == pytest.approx(
                quadrature(lambda x: mode.value(x) * other_mode.value(x)), rel=1e-13)
            assert float(s) == pytest.approx(
                quadrature(lambda x: mode.curvature(x) * other_mode.curvature(x)),
                rel=1e-13, abs=1e-13)


def test_polynomial_constants_with_parameters():
    """Check polynomial coefficients given as parameters evaluate like the numbers."""
    arm, values = beam_arm('{polynomial: [[c2, c3]]}', 1, {'c2': 1.25, 'c3': -0.4})
    consts = beam_constants(arm.joints[0].link)
    mode = polynomial_mode([1.25, -0.4])
    assert evaluate(se.sympify(consts.mass[0, 0]).subs(consts.values), values) == \
        pytest.approx(quadrature(lambda x: mode.value(x) ** 2), rel=1e-14)
    assert evaluate(se.sympify(consts.stiffness[0, 0]).subs(consts.values), values) == \
        pytest.approx(quadrature(lambda x: mode.curvature(x) ** 2), rel=1e-14)
    assert evaluate(consts.tip[0].subs(consts.values), values) == pytest.approx(0.85)
    assert evaluate(consts.slope[0].subs(consts.values), values) == pytest.approx(1.3)
