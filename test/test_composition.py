r"""
Check that the composed model (paper section 4) equals the direct single-chain derivation.

.. math::

    M^{comp}(q) = M^{dir}(q),\quad G^{comp} = G^{dir},\quad V_g^{comp} = V_g^{dir},\quad
    C^{comp}(q, \dot q) = C^{dir}(q, \dot q),\quad K, B \text{ identical}

Symbolically, every entry of :math:`M^{comp} - M^{dir}`, :math:`G^{comp} - G^{dir}` (in the
gravity symbols) and of the potential difference is reduced to a canonical form modulo
:math:`\sin^2 + \cos^2 = 1` and must be exactly zero:

* fully symbolic (all parameters and beam-mode constants kept as symbols) for the paper's
  cases 5.1 and 5.2 (with and without tip rotation), with the core's
  :func:`serialdyn_ros.core.trig.reduce_pythagorean`, and for C of case 5.1;
* for every variant of :mod:`systems`, with the coordinates symbolic but the parameters and
  beam constants replaced by random rationals and every constant angle (rpy, parameter
  angles) by a random rational point :math:`((1-t^2)/(1+t^2), 2t/(1+t^2))` of the unit
  circle, reduced by this module's own :func:`trig_reduce` (independent of the core).

Numerically, M, C, G, K, B and the blocks ``M_L``, ``M_LS``, ``M_cp``, ``M_S`` of both routes
are compared at 20 seeded random states per variant, and both routes' M must be assembled
from their blocks as in eq. (36).

==================  =========  ====================================================
Symbol              Shape      Meaning
==================  =========  ====================================================
``M``, ``C``        N x N      inertia and Coriolis matrices
``G``               N          gravity forces
``V_g``             scalar     gravity potential
``t``               scalar     rational parameter of a point on the unit circle
==================  =========  ====================================================
"""

import random
from typing import Dict

import numpy as np
from numpy.testing import assert_allclose
import pytest
import symengine as se
import sympy

from serialdyn_ros.core.symbolic import to_sympy
from serialdyn_ros.core.trig import reduce_pythagorean
import systems

VARIANTS = tuple(systems.VARIANTS)
STATES = 20


# -- an independent canonical form for trigonometric polynomials ----------------------------


def trig_reduce(expr: se.Basic) -> se.Basic:
    r"""
    Return ``expr`` expanded and reduced modulo :math:`\sin^2 a + \cos^2 a = 1`.

    Every ``sin(a)``, ``cos(a)`` becomes a polynomial variable ``s_a``, ``c_a``, and every
    power :math:`s_a^{2k+e}` is rewritten :math:`s_a^e (1 - c_a^2)^k`.  Monomials with
    ``s``-degree at most 1 in every angle are linearly independent functions, so the result
    is zero exactly when ``expr`` is identically zero (for algebraically independent
    angles; a dependent pair could only make an identity look non-zero, never the reverse).
    """
    expr = se.expand(expr)
    if expr == 0:
        return expr
    args = sorted({atom.args[0] for atom in expr.atoms(se.sin, se.cos)}, key=str)
    if not args:
        return expr
    forward: Dict[se.Basic, se.Symbol] = {}
    cosine_of: Dict[se.Symbol, se.Symbol] = {}
    for k, arg in enumerate(args):
        s, c = se.Symbol(f'trig_reduce_s{k}'), se.Symbol(f'trig_reduce_c{k}')
        forward[se.sin(arg)] = s
        forward[se.cos(arg)] = c
        cosine_of[s] = c
    poly = se.expand(expr.subs(forward))
    if poly == 0:
        return poly
    terms = []
    for monomial, coefficient in poly.as_coefficients_dict().items():
        term = coefficient
        for base, exponent in monomial.as_powers_dict().items():
            if base in cosine_of and int(exponent) >= 2:
                e = int(exponent)
                term = term * base ** (e % 2) * (1 - cosine_of[base] ** 2) ** (e // 2)
            else:
                term = term * base ** exponent
        terms.append(term)
    reduced = se.expand(se.Add(*terms))
    return reduced.subs({v: k for k, v in forward.items()}) if reduced != 0 else reduced


class Specialiser:
    """Replace parameters, beam constants and constant angles by random exact numbers."""

    def __init__(self, model, seed: int) -> None:
        """Draw the random rationals for ``model``'s parameters and constants."""
        self.rng = random.Random(seed)
        self.coordinates = set(model.q)
        self.subs = {se.Symbol(p): self.rational() for p in model.system.parameters}
        self.subs.update({c: self.rational() for c in model.constants})
        self.circle: Dict[se.Basic, tuple] = {}

    def rational(self) -> se.Basic:
        """Return a random positive rational."""
        return se.Rational(self.rng.randint(1, 97), self.rng.randint(1, 97))

    def __call__(self, expr: se.Basic) -> se.Basic:
        """Return ``expr`` with every non-coordinate symbol and angle replaced."""
        expr = se.sympify(expr).subs(self.subs)
        angles = {}
        for atom in expr.atoms(se.sin, se.cos):
            arg = atom.args[0]
            if arg.free_symbols & self.coordinates:
                continue
            if arg not in self.circle:
                t = self.rational()
                self.circle[arg] = ((1 - t ** 2) / (1 + t ** 2), 2 * t / (1 + t ** 2))
            angles[se.cos(arg)], angles[se.sin(arg)] = self.circle[arg]
        return expr.subs(angles) if angles else expr


def entry_pairs(composed, direct):
    """Yield ``(label, composed entry, direct entry)`` for M (upper triangle), G and V_g."""
    n = composed.size
    for r in range(n):
        for c in range(r, n):
            yield f'M[{r},{c}]', composed.M[r, c], direct.M[r, c]
    for r in range(n):
        yield f'G[{r}]', composed.G[r, 0], direct.G[r, 0]
    yield 'V_g', composed.gravity_potential, direct.gravity_potential


# -- the canonical form itself -----------------------------------------------------------------


def test_trig_reduce_is_a_canonical_form():
    """Check identities reduce to 0, non-identities do not, and agreement with the core."""
    x, y, a = se.symbols('x y a')
    assert trig_reduce(se.sin(x) ** 2 + se.cos(x) ** 2 - 1) == 0
    assert trig_reduce(se.sin(x) ** 4 - se.cos(x) ** 4 - se.sin(x) ** 2 + se.cos(x) ** 2) == 0
    expr = (a * se.sin(x + 0) * se.cos(y)) ** 3 - a ** 3 * se.sin(x) * (1 - se.cos(x) ** 2) \
        * se.cos(y) ** 3
    assert trig_reduce(expr) == 0
    assert trig_reduce(se.sin(x) * se.cos(x)) != 0
    assert trig_reduce(se.sin(x) ** 2 - se.cos(y) ** 2) != 0
    # Same verdict and same canonical polynomial as the core's sympy implementation.
    messy = se.expand((se.sin(x) + 2 * se.cos(y) * se.sin(y)) ** 4 * a - se.cos(x) ** 2)
    ours = to_sympy(trig_reduce(messy))
    core = reduce_pythagorean(to_sympy(messy))
    assert sympy.expand(ours - core) == 0


# -- symbolic equality ------------------------------------------------------------------------


@pytest.mark.parametrize('name', ['case51', 'case52', 'case52_flat'])
def test_paper_cases_fully_symbolic(name):
    """Check composed == direct for M, G, V_g with every parameter and constant symbolic."""
    composed, direct = systems.composed(name), systems.direct(name)
    bad = []
    for label, a, b in entry_pairs(composed, direct):
        diff = se.expand(a - b)
        if diff != 0 and reduce_pythagorean(to_sympy(diff)) != 0:
            bad.append(label)
    assert not bad, f'{name}: composed and direct differ in {bad}'


def test_case51_coriolis_fully_symbolic():
    """Check composed == direct for every entry of C(q, qd) of case 5.1, all symbolic."""
    C_comp = systems.composed('case51').coriolis()
    C_dir = systems.direct('case51').coriolis()
    bad = [(r, c) for r in range(C_comp.rows) for c in range(C_comp.cols)
           if trig_reduce(C_comp[r, c] - C_dir[r, c]) != 0]
    assert not bad


@pytest.mark.parametrize('name', VARIANTS)
def test_variants_symbolic(name):
    """Check composed == direct for M, G, V_g, coordinates symbolic, constants specialised."""
    composed, direct = systems.composed(name), systems.direct(name)
    specialise = Specialiser(composed, seed=sum(map(ord, name)))
    bad = [label for label, a, b in entry_pairs(composed, direct)
           if trig_reduce(specialise(a) - specialise(b)) != 0]
    assert not bad, f'{name}: composed and direct differ in {bad}'


@pytest.mark.parametrize('name', VARIANTS)
def test_constant_terms_symbolic(name):
    """Check both routes give the same K and B, and the same coordinates and constants."""
    composed, direct = systems.composed(name), systems.direct(name)
    assert composed.coordinates == direct.coordinates == systems.system(name).coordinate_names
    assert composed.actuated == direct.actuated
    assert composed.large_coordinates == direct.large_coordinates
    for term in ('K', 'B'):
        a, b = getattr(composed, term), getattr(direct, term)
        assert (a.rows, a.cols) == (b.rows, b.cols)
        assert all(se.expand(a[r, c] - b[r, c]) == 0
                   for r in range(a.rows) for c in range(a.cols)), term
    assert set(composed.constants) == set(direct.constants)
    for sym, value in composed.constants.items():
        assert se.expand(se.sympify(value) - se.sympify(direct.constants[sym])) == 0


# -- numeric equality ----------------------------------------------------------------------------


@pytest.mark.parametrize('name', VARIANTS)
def test_variants_symbolic_coriolis_numeric(name):
    """
    Check the composed symbolic C (coupling Christoffel terms by structure) against direct.

    The direct route applies the Christoffel operator to the whole chain's M; the composed
    one assembles the coupling block's derivatives from the mount's and the moments'
    derivatives, skipping the factors that vanish identically.  Both are evaluated with every
    symbol (coordinates, velocities, parameters) replaced by seeded random numbers.  (The
    numeric backends contract dM/dq themselves, so this is the check of ``coriolis()``,
    which ``serialdyn derive`` and ``~/export`` print.)
    """
    C_comp, C_dir = systems.composed(name).coriolis(), systems.direct(name).coriolis()
    names = sorted({str(x) for e in list(C_comp) + list(C_dir) for x in e.free_symbols})
    symbols = [se.Symbol(x) for x in names]
    # each matrix evaluated in double precision as an expression tree (symengine's lambda
    # backend, common subexpressions shared): what subs() with RealDouble values computes,
    # without rebuilding the tens of MB of expressions once per state
    evaluate = {label: se.Lambdify(symbols, list(C), backend='lambda', cse=True)
                for label, C in (('composed', C_comp), ('direct', C_dir))}
    rng = np.random.default_rng(sum(map(ord, name)))
    for _ in range(3):
        values = [float(rng.uniform(-1.0, 1.0)) for _ in names]
        a = np.asarray(evaluate['composed'](values), dtype=float).reshape(C_comp.shape)
        b = np.asarray(evaluate['direct'](values), dtype=float).reshape(C_dir.shape)
        assert np.all(np.isfinite(a)) and np.any(a != 0.0), name
        assert_same(a, b, f'{name}: symbolic C')


def assert_same(actual, desired, label, rtol=1e-10):
    """Assert equality relative to the largest entry of ``desired``."""
    scale = max(float(np.max(np.abs(desired))), 1e-12)
    assert_allclose(actual, desired, rtol=rtol, atol=rtol * scale, err_msg=label)


@pytest.mark.parametrize('name', VARIANTS)
def test_variants_numeric(name):
    """Check M, C, G, K, B and the blocks of both routes at 20 random states."""
    comp = systems.numeric(name, 'composed', 'lambda')
    dirc = systems.numeric(name, 'direct', 'lambda')
    rng = np.random.default_rng(sum(map(ord, name)))
    assert_same(comp.stiffness_matrix(), dirc.stiffness_matrix(), 'K')
    assert_same(comp.input_matrix(), dirc.input_matrix(), 'B')
    assert_allclose(comp.gravity, dirc.gravity)
    n_large = len(comp.info.large_coordinates)
    for _ in range(STATES):
        q, qd = systems.random_state(comp, rng)
        M, G = comp.mass_and_gravity(q)
        assert_same(M, dirc.mass_matrix(q), f'M at {q}')
        assert_same(G, dirc.gravity_vector(q), f'G at {q}')
        C = comp.coriolis_matrix(q, qd)
        assert_same(C, dirc.coriolis_matrix(q, qd), f'C at {q}, {qd}')
        assert_same(comp.energies(q, qd), dirc.energies(q, qd), 'energies')
        blocks_comp, blocks_dir = comp.blocks(q), dirc.blocks(q)
        assert set(blocks_comp) == set(blocks_dir) == {'M_L', 'M_LS', 'M_cp', 'M_S'}
        for key in blocks_comp:
            assert_same(blocks_comp[key], blocks_dir[key], f'{key} at {q}')
        for blocks in (blocks_comp, blocks_dir):
            # Eq. (36): M = [[M_L + M_LS, M_cp], [M_cp^T, M_S]].
            assembled = np.block([[blocks['M_L'] + blocks['M_LS'], blocks['M_cp']],
                                  [blocks['M_cp'].T, blocks['M_S']]])
            assert assembled.shape == (comp.size, comp.size)
            assert_same(assembled, M, 'assembled blocks')
            assert blocks['M_L'].shape == (n_large, n_large)
