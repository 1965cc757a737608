r"""
Compare the derived model with an independent numpy implementation (:mod:`reference_model`).

The reference evaluates the description's kinematics with 4x4 numpy matrices, replaces rigid
links by six equivalent point masses and beams by Gauss-Legendre points, and gets

.. math::

    M = \sum_p m_p J_p^T J_p,\quad G = \partial V_g/\partial q,\quad
    V_g = -g\cdot\sum_p m_p r_p,\quad V_e = \tfrac12\sum EI\int (u'')^2 dx,\quad
    T = \tfrac12 \sum_p m_p |\dot r_p|^2

with complex-step Jacobians.  The derived :class:`NumericModel` must agree: M, G and the
energies to ~1e-12 (both are exact up to rounding), G also against central differences of
the reference potential (~1e-7), K q against central differences of the reference elastic
potential, K and B against the reference's own.  States are seeded random; the paper
cases use the default backend, the variants the fast-compiling ``lambda`` backend.

==================  ========  ====================================================
Symbol              Shape     Meaning
==================  ========  ====================================================
``q``, ``qd``       N         random state (modal coordinates scaled by 0.2)
``M``, ``K``        N x N     inertia, stiffness
``G``               N         gravity forces
``B``               N x n_j   input matrix
==================  ========  ====================================================
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest

from reference_model import (cantilever_root, equivalent_points, ReferenceModel,
                             rodrigues, rotation_rpy)
from serialdyn_ros.core.evaluate import compile_model, NumericModel
import systems
from systems import assert_same

PAPER_CASES = ('case51', 'case52', 'case52_flat')
STATES = 10
EXACT = 1e-11
DIFFERENCES = 1e-7


def central_gradient(f, q, step=1e-6):
    """Return the gradient of the scalar ``f`` at ``q`` by 4th-order central differences."""
    out = np.empty(len(q))
    for k in range(len(q)):
        e = np.zeros(len(q))
        e[k] = step
        out[k] = (-f(q + 2 * e) + 8 * f(q + e) - 8 * f(q - e) + f(q - 2 * e)) / (12 * step)
    return out


def compare(numeric: NumericModel, reference: ReferenceModel, rng) -> None:
    """Compare every term of ``numeric`` with ``reference`` at random states."""
    assert numeric.coordinates == reference.coordinates
    assert numeric.actuated == reference.actuated
    assert_allclose(numeric.gravity, reference.gravity, rtol=1e-15, atol=0)
    assert_same(numeric.stiffness_matrix(), reference.stiffness_matrix(), EXACT, 'K')
    assert_same(numeric.input_matrix(), reference.input_matrix(), EXACT, 'B')
    for _ in range(STATES):
        q, qd = systems.random_state(numeric, rng)
        M, G = numeric.mass_and_gravity(q)
        assert_same(M, reference.mass_matrix(q), EXACT, f'M at {q}')
        assert_same(G, reference.gravity_vector(q), EXACT, f'G at {q}')
        assert_same(G, central_gradient(reference.gravity_potential, q), DIFFERENCES,
                    f'G vs dV/dq at {q}')
        assert_same(numeric.stiffness_forces(q),
                    central_gradient(reference.elastic_potential, q), DIFFERENCES,
                    f'K q vs dVe/dq at {q}')
        kinetic, gravity, elastic = numeric.energies(q, qd)
        scale = abs(kinetic) + abs(gravity) + abs(elastic)
        assert kinetic == pytest.approx(reference.kinetic_energy(q, qd), rel=EXACT)
        assert gravity == pytest.approx(reference.gravity_potential(q), abs=EXACT * scale)
        assert elastic == pytest.approx(reference.elastic_potential(q), abs=EXACT * scale)


# -- the reference's own building blocks ------------------------------------------------------


def test_equivalent_points_reproduce_the_rigid_body():
    """Check six points have the mass, COM and inertia (about the COM) they stand for."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        mass = rng.uniform(0.1, 10)
        com = rng.normal(size=3)
        axis = rng.normal(size=3)
        rot = rodrigues(axis / np.linalg.norm(axis), rng.uniform(0, 6))
        moments = rng.uniform(0.2, 1.0, size=3)
        moments[2] = rng.uniform(abs(moments[0] - moments[1]), moments[0] + moments[1])
        inertia = rot @ np.diag(moments) @ rot.T
        points, masses = equivalent_points(mass, com, inertia)
        assert masses.sum() == pytest.approx(mass)
        assert_allclose(masses @ points / mass, com, rtol=1e-13, atol=1e-13)
        s = points - com
        about_com = sum(m * (v @ v * np.eye(3) - np.outer(v, v)) for m, v in zip(masses, s))
        assert_allclose(about_com, inertia, rtol=1e-12, atol=1e-14)


def test_cantilever_roots():
    """Check the bisection roots against the tabulated cantilever eigenvalues."""
    table = (1.875104068711961, 4.694091132974175, 7.854757438237613, 10.995540734875467)
    for k, beta in enumerate(table, start=1):
        assert cantilever_root(k) == pytest.approx(beta, rel=1e-14)
        assert abs(np.cos(beta) + 1 / np.cosh(beta)) < 1e-15


def test_rpy_and_rodrigues_conventions():
    """Check URDF rpy is Rz Ry Rx and Rodrigues turns about the axis by the right hand."""
    assert_allclose(rotation_rpy(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    assert_allclose(rotation_rpy(np.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    assert_allclose(rotation_rpy(0, np.pi / 2, 0) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    r, p, y = 0.3, -0.7, 1.1
    assert_allclose(rotation_rpy(r, p, y),
                    rodrigues(np.array([0, 0, 1.0]), y) @ rodrigues(np.array([0, 1.0, 0]), p)
                    @ rodrigues(np.array([1.0, 0, 0]), r), atol=1e-15)


def test_beam_tip_frame_is_tangent_to_the_deflected_beam():
    """Check the tip frame's x axis is the tangent of the deflected centre line (both ways)."""
    for name in ('case52', 'bending_z'):
        ref = ReferenceModel(systems.system(name))
        beam_joint = ref.joints[0]
        q = np.zeros(ref.size)
        q[beam_joint.link.rows[0]] = 0.1
        frame = ref.link_frames(q)[0]
        tip = frame @ ref._tip(beam_joint.link, q)
        mode = beam_joint.link.modes[0]
        length = beam_joint.link.length
        tangent = np.zeros(3)
        tangent[0] = 1.0
        tangent[beam_joint.link.bending] = mode.slope(np.array([1.0]))[0] / length * 0.1
        assert_allclose(tip[:3, 0], frame[:3, :3] @ tangent, atol=1e-15)
        # The tip origin is the deflected end of the centre line.
        end = np.zeros(3)
        end[0] = length
        end[beam_joint.link.bending] = mode.value(np.array([1.0]))[0] * 0.1
        assert_allclose(tip[:3, 3], frame[:3, :3] @ end + frame[:3, 3], atol=1e-14)


# -- the derived model against the reference ----------------------------------------------------


@pytest.mark.parametrize('name', PAPER_CASES)
def test_paper_cases_match_reference(name):
    """Check M, G, dV/dq, K q, K, B and the energies of 5.1 and 5.2 (default backend)."""
    compare(systems.numeric(name), ReferenceModel(systems.system(name)),
            np.random.default_rng(sum(map(ord, name))))


@pytest.mark.parametrize('name', PAPER_CASES)
def test_paper_cases_match_reference_direct_route(name):
    """Check the direct route's numeric model against the reference too."""
    compare(systems.numeric(name, 'direct', 'lambda'), ReferenceModel(systems.system(name)),
            np.random.default_rng(7 + sum(map(ord, name))))


@pytest.mark.parametrize('name', [n for n in systems.VARIANTS if n not in PAPER_CASES])
def test_variants_match_reference(name):
    """Check every variant (bending z, polynomial and 2-mode beams, rotated mounts, ...)."""
    compare(systems.numeric(name, 'composed', 'lambda'), ReferenceModel(systems.system(name)),
            np.random.default_rng(sum(map(ord, name))))


@pytest.mark.parametrize('name', ['case51', 'case52', 'polynomial'])
def test_changed_parameters_and_gravity_match_reference(name):
    """Check values and gravity overridden at run time (no re-derivation) still agree."""
    model = systems.composed(name)
    rng = np.random.default_rng(3)
    values = {k: float(v) * rng.uniform(0.97, 1.03) for k, v in model.system.parameters.items()}
    gravity = rng.normal(size=3) * 5.0
    numeric = compile_model(model, values=values, gravity=gravity, backend='lambda')
    reference = ReferenceModel(model.system, values=values)
    reference.gravity = gravity
    compare(numeric, reference, rng)
    # with_values on an existing model gives the same as a fresh one.
    other = compile_model(model, backend='lambda').with_values(values, gravity=gravity)
    q, _ = systems.random_state(model, rng)
    assert_same(other.mass_matrix(q), reference.mass_matrix(q), EXACT, 'M after with_values')
    assert_same(other.gravity_vector(q), reference.gravity_vector(q), EXACT,
                'G after with_values')
    assert_same(other.stiffness_matrix(), reference.stiffness_matrix(), EXACT,
                'K after with_values')
