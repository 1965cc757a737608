r"""
Check geometric stiffening: a spinning cantilever stiffens (Southwell), a spin-up is bounded.

A beam on a hub held at the rate :math:`\Omega` (zero hub radius, no gravity): linearising
the model's modal rows :math:`(C\dot q + Kq + G)_f` about :math:`q_f = 0`,
:math:`\dot\theta = \Omega` (by central differences of the model's own C, K, G) gives the
stiffness :math:`K_\Omega`; :math:`\omega^2(\Omega)` are the eigenvalues of
:math:`M_{ff}^{-1}K_\Omega`, and the Southwell coefficient is
:math:`S = (\omega_1^2(\Omega) - \omega_1^2(0))/\Omega^2` at :math:`\Omega = \omega_1(0)/2`.
The expectation is computed here from the beam integrals of the reference model's
cantilever modes (Gauss-Legendre):

.. math::

    K_\Omega = K + \Omega^2 (K_g - M_{ff})\ \text{(in plane)},\qquad
    K_\Omega = K + \Omega^2 K_g\ \text{(out of plane)},\qquad
    (K_g)_{ab} = \rho A\,\ell \int_0^1 \frac{1 - \xi^2}{2}\,\phi_a'\phi_b'\,d\xi

which gives :math:`S \approx 0.19` in plane and :math:`\approx 1.19` out of plane; the linear
model (no foreshortening) softens, :math:`S = -1` in plane, and does not stiffen out of
plane, :math:`S = 0`.  The spin-up of Kane, Ryan and Banerjee (:mod:`bench.spin_up`)
diverges without geometric stiffening and stays bounded with it.

==================  ======  ==========================================================
Symbol              Shape   Meaning
==================  ======  ==========================================================
``M_ff``            n x n   modal block of M at q = 0
``K_Omega``         n x n   linearised modal stiffness at the hub rate Omega
``S``               scalar  Southwell coefficient of the first mode
==================  ======  ==========================================================
"""

import dataclasses

import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

from bench import spin_up
from reference_model import cantilever_mode, gauss_legendre
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.pipeline import build_model

MODES = 4
L, RHO, EI = 2.0, 1.5, 300.0
BEAM = f"""
name: spinning_beam
gravity: [0, 0, 0]
parameters: {{L: {L}, rho: {RHO}, EI: {EI}}}
large_arm:
  name: hub
  joints:
    - name: hub
      type: revolute
      axis: [0, 0, 1]
      link:
        name: beam
        flexible: {{length: L, mass_per_length: rho, flexural_rigidity: EI, bending: BEND,
                   modes: {MODES}, geometric_stiffening: STIFF}}
small_arm:
  name: end
  joints:
    - name: end_joint
      type: revolute
      axis: [0, 0, 1]
      link: {{name: massless, mass: 0, com: [0, 0, 0], inertia: {{ixx: 0, iyy: 0, izz: 0}}}}
"""


def model_of(bending: str, stiffening: bool):
    """Return the numeric model of the spinning beam."""
    text = BEAM.replace('BEND', bending).replace('STIFF', str(stiffening).lower())
    return build_model(system_from_document(yaml.safe_load(text)), backend='lambda').model


def linearised(model, rate: float, h: float = 1e-6):
    """Return (M_ff, K_Omega, gyroscopic block) of the modal rows at hub rate ``rate``."""
    n = len(model.coordinates)
    modal = [k for k, c in enumerate(model.coordinates) if c.startswith('beam_mode')]
    K = model.stiffness_matrix()

    def forces(q, qd):
        return (model.coriolis_matrix(q, qd) @ qd + K @ q + model.gravity_vector(q))[modal]

    qd0 = np.zeros(n)
    qd0[0] = rate
    stiffness = np.empty((len(modal), len(modal)))
    gyroscopic = np.empty_like(stiffness)
    for j, k in enumerate(modal):
        e = np.zeros(n)
        e[k] = h
        stiffness[:, j] = (forces(e, qd0) - forces(-e, qd0)) / (2 * h)
        gyroscopic[:, j] = (forces(np.zeros(n), qd0 + e) - forces(np.zeros(n), qd0 - e)) / (2 * h)
    M = model.mass_matrix(np.zeros(n))[np.ix_(modal, modal)]
    return M, stiffness, gyroscopic


def first_omega2(M, K):
    """Return the lowest eigenvalue of M^-1 K."""
    return float(np.min(np.linalg.eigvals(np.linalg.solve(M, K)).real))


def expected_southwell(in_plane: bool) -> float:
    """Return S at Omega = omega_0 / 2 from this test's own beam integrals."""
    x, w = gauss_legendre(48)
    modes = [cantilever_mode(k) for k in range(1, MODES + 1)]
    M = RHO * L * np.array([[np.sum(w * a.value(x) * b.value(x)) for b in modes] for a in modes])
    K = EI / L ** 3 * np.array([[np.sum(w * a.curvature(x) * b.curvature(x)) for b in modes]
                                for a in modes])
    Kg = RHO * L * np.array([[np.sum(w * (1 - x ** 2) / 2 * a.slope(x) * b.slope(x))
                              for b in modes] for a in modes])
    omega0 = first_omega2(M, K)
    rate2 = omega0 / 4
    return (first_omega2(M, K + rate2 * (Kg - (M if in_plane else 0))) - omega0) / rate2


@pytest.mark.parametrize('bending, in_plane, literature', [('y', True, 0.19),
                                                          ('z', False, 1.19)])
def test_southwell_coefficients(bending, in_plane, literature):
    """Check S of the stiffened model (4 modes) against the beam integrals and ~0.19/~1.19."""
    model = model_of(bending, True)
    M, K0, _ = linearised(model, 0.0)
    omega0 = first_omega2(M, K0)
    rate = np.sqrt(omega0) / 2
    M, K, gyroscopic = linearised(model, rate)
    southwell = (first_omega2(M, K) - omega0) / rate ** 2
    expected = expected_southwell(in_plane)
    assert southwell == pytest.approx(expected, rel=1e-6)
    assert southwell == pytest.approx(literature, rel=0.01)
    # No gyroscopic coupling among the modes of one bending plane (to first order).
    assert np.max(np.abs(gyroscopic)) <= 1e-8 * rate * np.max(np.abs(M))
    assert_allclose(K, K.T, atol=1e-7 * np.max(np.abs(K)))


@pytest.mark.parametrize('bending, expected', [('y', -1.0), ('z', 0.0)])
def test_linear_model_softens(bending, expected):
    """Check the linear model's S: -1 in plane (centrifugal softening only), 0 out of plane."""
    model = model_of(bending, False)
    M, K0, _ = linearised(model, 0.0)
    omega0 = first_omega2(M, K0)
    rate = np.sqrt(omega0) / 2
    M, K, _ = linearised(model, rate)
    assert (first_omega2(M, K) - omega0) / rate ** 2 == pytest.approx(expected, abs=1e-6)


def test_spin_up_diverges_without_stiffening_and_stays_bounded_with_it():
    """Check the Kane-Ryan-Banerjee spin-up (6 rad/s in 15 s, 1 mode, 5 ms steps)."""
    linear = spin_up.simulate(1, False, 6.0, 20.0, limit=10.0, step=5e-3)
    stiff = spin_up.simulate(1, True, 6.0, 20.0, limit=10.0, step=5e-3)
    # The linear model's first mode is unstable above 3.80 rad/s: |tip| passes 10 m.
    assert abs(linear['tip'][-1]) >= 10.0 and linear['t'][-1] < 15.0
    assert stiff['t'][-1] == pytest.approx(20.0)
    assert max(abs(v) for v in stiff['tip']) < 1.0
    # After the spin-up the beam settles near its (small) steady deflection.
    assert max(abs(v) for v, t in zip(stiff['tip'], stiff['t']) if t > 16.0) < 0.05


def _integrals_by_quadrature(modes, nodes=40):
    """Return this test's foreshortening integrals {kind: {...}} of ``ModeShape`` modes."""
    x, w = gauss_legendre(nodes)
    t, v = gauss_legendre(nodes)

    def h(a, b, end):
        s = t * end
        return end * np.sum(v * modes[a].slope(s) * modes[b].slope(s))

    n = len(modes)
    pairs = [(a, b) for a in range(n) for b in range(a, n)]
    hx = {p: np.array([h(*p, e) for e in x]) for p in pairs}
    return pairs, {
        'tip': [h(*p, 1.0) for p in pairs],
        'int': [np.sum(w * hx[p]) for p in pairs],
        'xint': [np.sum(w * x * hx[p]) for p in pairs],
        'phi': [[np.sum(w * modes[k].value(x) * hx[p]) for p in pairs] for k in range(n)],
        'gram': [[np.sum(w * hx[p] * hx[r]) for r in pairs] for p in pairs]}


@pytest.mark.parametrize('shape', ['clamped_free', '{polynomial: [[1, 0], [0, 1, -0.5]]}'])
def test_foreshortening_integrals(shape):
    """Check the core's foreshortening integrals against nested Gauss-Legendre sums here."""
    from reference_model import polynomial_mode
    from serialdyn_ros.core.expressions import evaluate
    from serialdyn_ros.core.modes import beam_constants
    from test_modes import beam_arm
    arm, values = beam_arm(shape, 2)
    link = arm.joints[0].link
    stiffened = dataclasses.replace(link, geometric_stiffening=True)
    consts = beam_constants(stiffened)
    fs = consts.foreshortening
    modes = ([cantilever_mode(k) for k in (1, 2)] if shape == 'clamped_free'
             else [polynomial_mode([1, 0]), polynomial_mode([0, 1, -0.5])])
    pairs, expected = _integrals_by_quadrature(modes)
    assert list(fs.pairs) == pairs

    def number(expr):
        return evaluate(expr.subs(consts.values), values)

    for kind in ('tip', 'int', 'xint'):
        assert_allclose([number(e) for e in getattr(fs, {'tip': 'tip', 'int': 'integral',
                                                         'xint': 'moment'}[kind])],
                        expected[kind], rtol=1e-12, atol=1e-13)
    assert_allclose([[number(e) for e in row] for row in fs.modal], expected['phi'],
                    rtol=1e-12, atol=1e-13)
    assert_allclose([[number(e) for e in row] for row in fs.gram], expected['gram'],
                    rtol=1e-12, atol=1e-13)
