"""
Test the bounded simplifier and the trig reduction it uses.

The ``fast`` level's results are compared with the expected closed forms, the ``full`` one
with the ``fast`` one; an entry over its time budget must come back less simplified (and
reported) with the same value.  :func:`serialdyn_ros.core.trig.reduce_sine_squares` is
checked on a polynomial whose reduction is known by hand.
"""

import math

import sympy

from serialdyn_ros.core.simplify import fast_simplify, simplify_expr, Simplifier
from serialdyn_ros.core.trig import reduce_pythagorean, reduce_sine_squares

a, b, c = sympy.symbols('a b c')


def test_fast_simplify_recombines_angle_sums():
    """sin(a)cos(b) + cos(a)sin(b) becomes sin(a + b); products keep their factors."""
    expr = sympy.sin(a) * sympy.cos(b) + sympy.cos(a) * sympy.sin(b)
    assert fast_simplify(expr) == sympy.sin(a + b)
    expr = c * (sympy.cos(a) * sympy.cos(b) - sympy.sin(a) * sympy.sin(b)) * sympy.sin(a)
    assert fast_simplify(expr) == c * sympy.sin(a) * sympy.cos(a + b)


def test_fast_simplify_finds_squares_of_angle_sums():
    """cos(a)^2 + cos(b)^2 - 2 cos(a) cos(b) cos(a + b) is sin(a + b)^2."""
    expr = (sympy.cos(a) ** 2 + sympy.cos(b) ** 2
            - 2 * sympy.cos(a) * sympy.cos(b) * sympy.cos(a + b))
    assert fast_simplify(expr) == sympy.sin(a + b) ** 2


def test_simplify_falls_back_when_over_budget():
    """An entry over its time budget is kept less simplified (and reported), never hangs."""
    expr = sympy.expand((sympy.sin(a) + sympy.cos(b) + c) ** 6)
    with Simplifier('full', timeout_s=1e-3, workers=1) as simplifier:
        result = simplifier.simplify(expr, 'X[1,1]')
        assert [f[0] for f in simplifier.fallbacks] == ['X[1,1]']
    point = {a: 0.3, b: -1.1, c: 0.7}
    assert math.isclose(float(result.subs(point)), float(expr.subs(point)), rel_tol=1e-12)


def test_simplify_full_is_not_longer_than_fast():
    """'full' returns a form at most as long as 'fast', equal in value."""
    expr = sympy.expand((sympy.sin(a) ** 2 + sympy.cos(a) ** 2) * (c + 1) ** 2)
    full = simplify_expr(expr, 'full', timeout_s=60)
    fast = simplify_expr(expr, 'fast', timeout_s=60)
    assert sympy.count_ops(full) <= sympy.count_ops(fast)
    assert sympy.expand(full - (c + 1) ** 2) == 0


def test_reduce_sine_squares_leaves_every_sine_at_most_linear():
    """sin^3 b0 cos b1 * x = x sin b0 cos b1 - x sin b0 cos^2 b0 cos b1 (exponents cos, sin)."""
    x = sympy.Symbol('x')
    poly = {(0, 1, 3, 0): x, (2, 0, 0, 2): 1}
    reduced = reduce_sine_squares(poly, 2)
    assert reduced == {(0, 1, 1, 0): x, (2, 1, 1, 0): -x, (2, 0, 0, 0): 1, (2, 2, 0, 0): -1}


def test_reduce_pythagorean_is_canonical():
    """Equal trig polynomials reduce to the same expression; sin^2 + cos^2 - 1 to zero."""
    assert reduce_pythagorean(sympy.sin(a) ** 2 + sympy.cos(a) ** 2 - 1) == 0
    left = c * sympy.sin(a) ** 3 + sympy.sin(b) ** 2
    right = c * sympy.sin(a) * (1 - sympy.cos(a) ** 2) + 1 - sympy.cos(b) ** 2
    assert reduce_pythagorean(left) == reduce_pythagorean(right)
    assert reduce_pythagorean(sympy.sin(a) * sympy.cos(a)) != 0
