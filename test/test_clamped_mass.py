r"""
Check the ``clamped_mass`` mode family (a cantilever carrying a tip body) by independent routes.

.. math::

    f(\lambda) = 1 + \cos\lambda\cosh\lambda + \mu\lambda(\cos\lambda\sinh\lambda
    - \sin\lambda\cosh\lambda) - j\lambda^3(\sin\lambda\cosh\lambda + \cos\lambda\sinh\lambda)
    + \mu j\lambda^4(1 - \cos\lambda\cosh\lambda) = 0,\qquad
    \omega_k = \lambda_k^2 \sqrt{EI / (\rho A \ell^4)}

* the core's roots against this test's own: ``f`` written out here in mpmath, roots by a
  grid scan and bisection (:func:`reference_model.tip_body_roots`), and textbook values
  (:math:`\mu = 1, j = 0`: 1.24792; :math:`\mu = j = 0`: the cantilever table);
* :math:`\mu = j = 0` gives the clamped-free constants exactly;
* orthogonality with respect to the mass operator including the body,
  :math:`\int\phi_a\phi_b + \mu\phi_a(1)\phi_b(1) + j\phi_a'(1)\phi_b'(1) = 0` and
  :math:`\int \phi_a''\phi_b'' = 0` (a != b), by this test's Gauss-Legendre quadrature of the
  core's shapes, and the constants against that quadrature;
* the exact-basis case: a beam carrying one rigid body at its tip, both joints held, one mode
  per root: ``serialdyn modes`` gives :math:`\omega_1, \omega_2` within 1e-6 (relative);
* the default tip body against the sum over the reference model's points.

==================  ======  =========================================================
Symbol              Shape   Meaning
==================  ======  =========================================================
``mu``, ``j``       scalar  :math:`m/(\rho A\ell)`, :math:`J/(\rho A\ell^3)`
``lambda_k``        scalar  k-th root of f
``phi_k``           -       k-th shape, :math:`\int_0^1\phi_k^2 = 1`
==================  ======  =========================================================
"""

import contextlib
import io
import json
import math

import mpmath
import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

from reference_model import gauss_legendre, ReferenceModel, tip_body_roots
from serialdyn_ros import cli
from serialdyn_ros.core import clamped_mass
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.expressions import evaluate
from serialdyn_ros.core.modes import beam_constants
import systems
from test_modes import beam_arm, BETA

RATIOS = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.577, 0.0182), (5.0, 0.3), (100.0, 100.0))


def spec_function(lam, mu, j):
    """Return the specification's f(lambda), unscaled, in mpmath."""
    mu, j = mpmath.mpf(mu), mpmath.mpf(j)
    c, s, ch, sh = mpmath.cos(lam), mpmath.sin(lam), mpmath.cosh(lam), mpmath.sinh(lam)
    return (1 + c * ch + mu * lam * (c * sh - s * ch) - j * lam ** 3 * (s * ch + c * sh)
            + mu * j * lam ** 4 * (1 - c * ch))


@pytest.mark.parametrize('mu, j', RATIOS)
def test_roots_solve_the_frequency_equation(mu, j):
    """Check the core's first 6 roots: f = 0 (scaled), ascending, equal to a grid scan's."""
    roots = [clamped_mass.eigenvalue(k, mu, j) for k in range(1, 7)]
    scanned = tip_body_roots(6, mu, j)
    assert_allclose([float(r) for r in roots], scanned, rtol=1e-12)
    with mpmath.workdps(40):
        for root in roots:
            scale = mpmath.cosh(root) * (1 + mu * root + j * root ** 3 + mu * j * root ** 4)
            assert abs(spec_function(root, mu, j)) <= mpmath.mpf(10) ** -30 * scale
    assert all(a < b for a, b in zip(roots, roots[1:]))


def test_textbook_roots():
    """Check mu = j = 0 (the cantilever table) and a tip mass equal to the beam's (1.24792)."""
    for k, beta in enumerate(BETA, start=1):
        assert float(clamped_mass.eigenvalue(k, 0.0, 0.0)) == pytest.approx(beta, rel=1e-15)
    assert float(clamped_mass.eigenvalue(1, 1.0, 0.0)) == pytest.approx(1.24792, abs=1e-5)


def test_many_modes_are_found():
    """Check ten roots of a heavy tip body: two low body modes, then one per beam mode."""
    roots = [float(clamped_mass.eigenvalue(k, 100.0, 100.0)) for k in range(1, 11)]
    assert roots[0] < roots[1] < 1.0
    assert_allclose(roots, tip_body_roots(10, 100.0, 100.0), rtol=1e-12)


def test_zero_tip_body_is_clamped_free():
    """Check every constant of mu = j = 0 equals the clamped_free family's."""
    arm, values = beam_arm('clamped_free', 3)
    free = beam_constants(arm.joints[0].link)
    arm, _ = beam_arm('{clamped_mass: {tip_mass: 0, tip_inertia: 0}}', 3)
    tip = beam_constants(arm.joints[0].link, (0.0, 0.0))

    def number(expr, consts):
        return evaluate(expr.subs(consts.values), values)

    for name in ('tip', 'slope', 'integral', 'moment'):
        for a, b in zip(getattr(free, name), getattr(tip, name)):
            assert number(b, tip) == pytest.approx(number(a, free), rel=1e-14)
    for r in range(3):
        for c in range(3):
            assert number(tip.mass[r, c], tip) == pytest.approx(number(free.mass[r, c], free),
                                                                abs=1e-14)
            assert number(tip.stiffness[r, c], tip) == pytest.approx(
                number(free.stiffness[r, c], free), rel=1e-14, abs=1e-9)


@pytest.mark.parametrize('mu, j', [(0.577, 0.0182), (5.0, 0.3), (0.3, 2.0)])
def test_orthogonality_with_the_tip_body(mu, j):
    """Integrate the core's shapes here: orthogonal for the mass operator with the body."""
    n = 4
    shapes = [clamped_mass.shape(k, mu, j) for k in range(1, n + 1)]
    x, w = gauss_legendre(60)

    def sample(f):
        return np.array([float(f(mpmath.mpf(float(v)))) for v in x])

    phi = [sample(s[0]) for s in shapes]
    curvature = [sample(s[2]) for s in shapes]
    tip = np.array([float(s[0](1)) for s in shapes])
    slope = np.array([float(s[1](1)) for s in shapes])
    lam = np.array([float(s[3]) for s in shapes])
    gram = np.array([[np.sum(w * a * b) for b in phi] for a in phi])
    operator = gram + mu * np.outer(tip, tip) + j * np.outer(slope, slope)
    assert_allclose(np.diag(gram), 1.0, rtol=1e-13)
    assert_allclose(operator - np.diag(np.diag(operator)), 0, atol=1e-12)
    stiffness = np.array([[np.sum(w * a * b) for b in curvature] for a in curvature])
    assert_allclose(stiffness, np.diag(lam ** 4 * np.diag(operator)), rtol=1e-11,
                    atol=1e-10 * lam[-1] ** 4)
    for k, s in enumerate(shapes):
        assert float(s[0](0)) == 0 and abs(float(s[1](0))) < 1e-30
        # Tip conditions: phi'' = j lambda^4 phi', phi''' = -mu lambda^4 phi.
        assert float(s[2](1)) == pytest.approx(j * lam[k] ** 4 * slope[k], rel=1e-12, abs=1e-12)
    # The core's constants are these integrals.
    arm, values = beam_arm(f'{{clamped_mass: {{tip_mass: {mu}, tip_inertia: {j}}}}}', n)
    consts = beam_constants(arm.joints[0].link, (mu, j))

    def number(expr):
        return evaluate(expr.subs(consts.values), values)

    assert_allclose([number(e) for e in consts.tip], tip, rtol=1e-13)
    assert_allclose([number(e) for e in consts.slope], slope, rtol=1e-13)
    assert_allclose([number(e) for e in consts.integral], [np.sum(w * p) for p in phi],
                    rtol=1e-12)
    assert_allclose([number(e) for e in consts.moment], [np.sum(w * x * p) for p in phi],
                    rtol=1e-12)
    assert_allclose([[number(consts.mass[r, c]) for c in range(n)] for r in range(n)], gram,
                    atol=1e-13)
    assert_allclose([[number(consts.stiffness[r, c]) for c in range(n)] for r in range(n)],
                    stiffness, rtol=1e-11, atol=1e-10 * lam[-1] ** 4)


TIP_BODY = """
name: tip_body
gravity: [0, 0, -9.81]
parameters: {L: 1.3, rho: 2.0, EI: 400.0, m: 1.5, J: 0.08}
large_arm:
  name: boom
  joints:
    - name: hub
      type: revolute
      axis: [0, 0, 1]
      link:
        name: beam
        flexible: {length: L, mass_per_length: rho, flexural_rigidity: EI, bending: y,
                   modes: 2, shape: SHAPE}
small_arm:
  name: body
  joints:
    - name: wrist
      type: revolute
      axis: [0, 0, 1]
      link: {name: payload, mass: m, com: [0, 0, 0], inertia: {ixx: J, iyy: J, izz: J}}
"""


@pytest.mark.parametrize('shape', ['{clamped_mass: {tip_mass: m, tip_inertia: J}}',
                                   '{clamped_mass: {}}'])
def test_exact_basis_frequencies(tmp_path, shape):
    """Check serialdyn modes of a beam carrying one body (joints held) against f's roots."""
    path = tmp_path / 'tip_body.yaml'
    path.write_text(TIP_BODY.replace('SHAPE', shape))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main(['modes', str(path), '--hold', 'all', '--format', 'json',
                         '--no-cache']) == 0
    frequencies = [m['frequency_hz'] for m in json.loads(out.getvalue())['modes']]
    L, rho, EI, m, J = 1.3, 2.0, 400.0, 1.5, 0.08
    roots = tip_body_roots(2, m / (rho * L), J / (rho * L ** 3))
    expected = [lam ** 2 * math.sqrt(EI / (rho * L ** 4)) / (2 * math.pi) for lam in roots]
    assert_allclose(frequencies, expected, rtol=1e-6)
    # The clamped-free basis of the same size is visibly worse.
    path.write_text(TIP_BODY.replace('SHAPE', 'clamped_free'))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main(['modes', str(path), '--hold', 'all', '--format', 'json',
                         '--no-cache']) == 0
    free = [m['frequency_hz'] for m in json.loads(out.getvalue())['modes']]
    assert abs(free[1] / expected[1] - 1) > 1e-3


def test_default_tip_body_is_what_the_beam_carries():
    """Check the default (mu, j) against mass and inertia summed over the reference's points."""
    system = systems.system('clamped_mass')
    loads = clamped_mass.tip_loads(system)
    reference = ReferenceModel(system)
    values = reference.values
    q = np.zeros(reference.size)
    frames = reference.link_frames(q)
    tip = frames[0][:3, 3] + frames[0][:3, 0] * values['l1']
    beyond = np.concatenate([reference.positions(q)[32:]])       # link 1 has 32 points
    masses = reference.masses[32:]
    r = beyond - tip
    inertia = float(masses @ (r[:, 0] ** 2 + r[:, 1] ** 2))
    rho_l = values['rhoA1'] * values['l1']
    assert loads['ralf_link1'][0] == pytest.approx(masses.sum() / rho_l, rel=1e-14)
    assert loads['ralf_link1'][1] == pytest.approx(inertia / (rho_l * values['l1'] ** 2),
                                                   rel=1e-12)
    assert loads['ralf_link2'] == pytest.approx(
        ((values['m3'] + values['m4']) / (values['rhoA2'] * values['l2']),
         values['Jt'] / (values['rhoA2'] * values['l2'] ** 3)), rel=1e-14)


def test_an_arm_alone_needs_its_tip_load():
    """Check a clamped_mass link derived without its system's tip load is refused clearly."""
    from serialdyn_ros.core.arm import derive_arm
    arm = system_from_document(yaml.safe_load(
        TIP_BODY.replace('SHAPE', '{clamped_mass: {}}'))).large_arm
    with pytest.raises(ValueError, match='need the tip load'):
        derive_arm(arm)


def test_damping_of_stiffened_clamped_mass_links():
    """Check damping_ratio on clamped_mass links (with geometric stiffening) builds D."""
    from serialdyn_ros.core.pipeline import build_model
    doc = systems.clamped_mass()
    for joint in doc['large_arm']['joints']:
        joint['link']['flexible'].update(damping_ratio=0.02, geometric_stiffening=True)
    model = build_model(system_from_document(doc), backend='lambda').model
    values = {k: float(v) for k, v in doc['parameters'].items()}
    K, D = model.stiffness_matrix(), model.damping_matrix()
    rows = {c: k for k, c in enumerate(model.coordinates)}
    for link, rho, length in (('ralf_link1', 'rhoA1', 'l1'), ('ralf_link2', 'rhoA2', 'l2')):
        for name in [c for c in model.coordinates if c.startswith(link + '_mode')]:
            k = rows[name]
            # omega_k^2 = K_kk / M_kk of the link's own clamped block, M_kk = rhoA l.
            expected = 2 * 0.02 * math.sqrt(K[k, k] * values[rho] * values[length])
            assert D[k, k] == pytest.approx(expected, rel=1e-12)
