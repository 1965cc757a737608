"""Test the safe scalar-expression parser of the system description."""

import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest
import symengine as se

from serialdyn_ros.core.description import DescriptionError
from serialdyn_ros.core.expressions import evaluate, free_names, parse_scalar, symbol

NAMES = ('L3', 'm5', 'alpha', 'x_1')

# (text, independent computation with the math module)
VALID = [
    ('L3', lambda p: p['L3']),
    ('-L3', lambda p: -p['L3']),
    ('+m5', lambda p: p['m5']),
    ('2*L3 + 0.4', lambda p: 2 * p['L3'] + 0.4),
    ('L3 - m5/3', lambda p: p['L3'] - p['m5'] / 3),
    ('m5*L3**2', lambda p: p['m5'] * p['L3'] ** 2),
    ('(L3 + m5)**3', lambda p: (p['L3'] + p['m5']) ** 3),
    ('L3**-2', lambda p: p['L3'] ** -2),
    ('L3**0.5', lambda p: p['L3'] ** 0.5),
    ('sqrt(alpha)', lambda p: math.sqrt(p['alpha'])),
    ('sin(alpha) + cos(x_1)', lambda p: math.sin(p['alpha']) + math.cos(p['x_1'])),
    ('pi/2', lambda p: math.pi / 2),
    ('-pi*L3', lambda p: -math.pi * p['L3']),
    ('sqrt(2)/2', lambda p: math.sqrt(2) / 2),
    ('sin(pi/6)', lambda p: 0.5),
    ('cos(sin(alpha)*2)', lambda p: math.cos(math.sin(p['alpha']) * 2)),
    ('1/3', lambda p: 1 / 3),
    ('2**-16', lambda p: 2.0 ** -16),
    ('0.5**16', lambda p: 0.5 ** 16),
    ('1e-3*m5', lambda p: 1e-3 * p['m5']),
    ('  L3 * ( m5 - alpha )  ', lambda p: p['L3'] * (p['m5'] - p['alpha'])),
    ('((L3))', lambda p: p['L3']),
    ('--L3', lambda p: p['L3']),
    ('m5 - m5', lambda p: 0.0),
    ('2**3**2', lambda p: 2.0 ** 9),
    ('L3**(1/2)', lambda p: math.sqrt(p['L3'])),
    ('x_1**pi', lambda p: p['x_1'] ** math.pi),
]

# (text, expected substring of the reason)
REJECTED = [
    ('foo', "unknown parameter 'foo'"),
    ('2*foo + L3', "unknown parameter 'foo'"),
    ('__import__("os")', "'__import__' is not an allowed function"),
    ('exp(L3)', "'exp' is not an allowed function"),
    ('L3.real', 'attribute access is not allowed'),
    ('math.pi', 'attribute access is not allowed'),
    ('().__class__', 'attribute access is not allowed'),
    ('L3[0]', 'subscripts are not allowed'),
    ('lambda: 1', 'lambdas are not allowed'),
    ('[x for x in (1, 2)]', 'comprehensions are not allowed'),
    ('(x for x in (1,))', 'comprehensions are not allowed'),
    ('{x: 1 for x in (1,)}', 'comprehensions are not allowed'),
    ('"abc"', 'strings are not allowed'),
    ("f'{L3}'", 'strings are not allowed'),
    ('sin(x=1)', 'no keyword arguments'),
    ('sin(1, 2)', 'exactly one argument'),
    ('sqrt()', 'exactly one argument'),
    ('sin(*L3)', 'exactly one argument'),
    ('(lambda: 1)()', 'only sqrt, sin and cos may be called'),
    ('sin(1)(2)', 'only sqrt, sin and cos may be called'),
    ('sqrt', "'sqrt' is a function"),
    ('L3 if m5 else 1', 'conditional expressions are not allowed'),
    ('L3 < 1', 'comparisons are not allowed'),
    ('L3 and m5', "'and'/'or' are not allowed"),
    ('(y := 1)', 'assignment expressions are not allowed'),
    ('[1, 2]', 'lists are not allowed'),
    ('(1, 2)', 'tuples are not allowed'),
    ('{1: 2}', 'dicts are not allowed'),
    ('{1}', 'sets are not allowed'),
    ('L3 // 2', "operator '//' is not allowed"),
    ('L3 % 2', "operator '%' is not allowed"),
    ('L3 ^ 2', 'use ** for powers'),
    ('L3 @ m5', "operator '@' is not allowed"),
    ('L3 << 1', "operator '<<' is not allowed"),
    ('~L3', "operator '~' is not allowed"),
    ('not L3', "operator 'not' is not allowed"),
    ('True', 'True is not allowed'),
    ('None', 'None is not allowed'),
    ('...', 'Ellipsis is not allowed'),
    ('1j', 'complex numbers are not allowed'),
    ('L3**m5', 'exponent must be a numeric constant'),
    ('9**9**9', 'larger than 16'),
    ('2**17', 'larger than 16'),
    ('L3**16.5', 'larger than 16'),
    ('(L3**16)**16', 'exponent limit'),
    ('((7**16)**16)**16', 'too large a number'),
    ('1e999', 'must be finite'),
    ('1e308*10', 'not finite'),
    ('1/0', 'division by zero'),
    ('L3/0', 'division by zero'),
    ('0**-1', 'division by zero'),
    ('0.0**-1', 'division by zero'),
    ('sqrt(-4)', 'not a real number'),
    ('sqrt(-1e-30)', 'not a real number'),
    ('(99**16)**16', 'not finite'),
    ('(-8)**(1/3)', 'not a real number'),
    ('L3 +', 'invalid expression'),
    ('import os', 'invalid expression'),
    ('1; 2', 'invalid expression'),
    ('1\x00', 'invalid expression'),
    ('', 'empty string'),
    ('   ', 'empty string'),
    ('L3 + ' * 60 + 'L3', 'longer than 256 characters'),
    ('-' * 240 + '1', 'more than 200 parts'),
    ('(' * 40 + 'L3' + ')' * 40 + '+' + '-(' * 34 + '1' + ')' * 34, 'nested more than'),
]


def _parameter_values(rng: random.Random) -> dict:
    """Return random positive parameter values."""
    return {name: rng.uniform(0.1, 3.0) for name in NAMES}


@pytest.mark.parametrize('text,reference', VALID, ids=[t for t, _ in VALID])
def test_valid_expressions_match_an_independent_computation(text, reference):
    rng = random.Random(1234)
    expr = parse_scalar(text, NAMES, 'x')
    assert isinstance(expr, se.Basic)
    for _ in range(20):
        values = _parameter_values(rng)
        assert evaluate(expr, values) == pytest.approx(reference(values), rel=1e-12,
                                                       abs=1e-12)


@pytest.mark.parametrize('text,reason', REJECTED, ids=[repr(t)[:30] for t, _ in REJECTED])
def test_rejected_constructs(text, reason):
    with pytest.raises(DescriptionError) as caught:
        parse_scalar(text, NAMES, 'small_arm.joints[2].link.mass')
    assert caught.value.path == 'small_arm.joints[2].link.mass'
    assert reason in caught.value.reason
    assert str(caught.value).startswith('small_arm.joints[2].link.mass: ')


@pytest.mark.parametrize('value', [None, True, False, [1], {'a': 1}, b'1', 1j, (1, 2)])
def test_wrong_python_types(value):
    with pytest.raises(DescriptionError) as caught:
        parse_scalar(value, NAMES, 'a.b')
    assert 'must be a number or parameter name' in caught.value.reason


@pytest.mark.parametrize('value', [math.inf, -math.inf, math.nan, 10 ** 400])
def test_non_finite_numbers(value):
    with pytest.raises(DescriptionError):
        parse_scalar(value, NAMES, 'a')


def test_bare_unknown_name_message():
    with pytest.raises(DescriptionError) as caught:
        parse_scalar('foo', NAMES, 'small_arm.joints[2].link.inertia.ixx')
    assert str(caught.value) == ("small_arm.joints[2].link.inertia.ixx: must be a number "
                                 "or parameter name, got 'foo' (unknown parameter 'foo')")


def test_number_handling_and_printing():
    assert parse_scalar(3, NAMES, 'a') == se.Integer(3)
    assert isinstance(parse_scalar(3, NAMES, 'a'), se.Integer)
    assert isinstance(parse_scalar('3', NAMES, 'a'), se.Integer)
    assert parse_scalar(1.0, NAMES, 'a') == se.Integer(1)
    assert isinstance(parse_scalar(1.0, NAMES, 'a'), se.Integer)
    assert isinstance(parse_scalar(0.4, NAMES, 'a'), se.RealDouble)
    assert str(parse_scalar(0.4, NAMES, 'a')) == '0.4'
    assert str(parse_scalar('0.4', NAMES, 'a')) == '0.4'
    assert str(parse_scalar('L3', NAMES, 'a')) == 'L3'
    assert parse_scalar('L3', NAMES, 'a') == symbol('L3')
    assert parse_scalar('1/3', NAMES, 'a') == se.Rational(1, 3)
    assert parse_scalar('pi/2', NAMES, 'a') == se.pi / 2
    assert parse_scalar('sin(pi/4)**2', NAMES, 'a') == se.Rational(1, 2)
    assert str(parse_scalar('2*L3 + 0.4', NAMES, 'a')) in ('0.4 + 2*L3', '2*L3 + 0.4')


EXPONENT_BOMBS = ('9**9**9', '9**9**9**9', '((2**16)**16)**16', '(9**16)**16**16')


@pytest.mark.parametrize('text', EXPONENT_BOMBS)
def test_exponent_bomb_is_refused_by_the_exponent_limits(text):
    # refused by the exponent limits, before the power is computed (how fast:
    # bench/bench_refusal.py)
    with pytest.raises(DescriptionError, match='exponent'):
        parse_scalar(text, NAMES, 'a')


def test_free_names_and_symbol():
    expr = parse_scalar('m5*sin(alpha) + pi + 2', NAMES, 'a')
    assert free_names(expr) == {'m5', 'alpha'}
    assert free_names(parse_scalar('pi/3', NAMES, 'a')) == set()
    assert symbol('q1') == se.Symbol('q1')
    with pytest.raises(ValueError):
        symbol('')


def test_evaluate_missing_and_non_real():
    expr = parse_scalar('L3 + m5', NAMES, 'a')
    with pytest.raises(ValueError, match="no value for parameter 'm5'"):
        evaluate(expr, {'L3': 1.0})
    with pytest.raises(DescriptionError):
        evaluate(parse_scalar('sqrt(L3)', NAMES, 'a'), {'L3': -1.0})
    with pytest.raises(DescriptionError):
        evaluate(parse_scalar('1/L3', NAMES, 'a'), {'L3': 0.0})
    assert evaluate(se.Integer(2), {}) == 2.0
    assert evaluate(parse_scalar('L3', NAMES, 'a'), {'L3': 2, 'unused': 5.0}) == 2.0


def test_only_declared_names_are_allowed():
    assert parse_scalar('a1 + b2', {'a1', 'b2'}, 'p') == symbol('a1') + symbol('b2')
    with pytest.raises(DescriptionError, match="unknown parameter 'L3'"):
        parse_scalar('L3', (), 'p')


TOKENS = ['L3', 'm5', 'foo', 'pi', 'sqrt', 'sin', 'cos', 'exp', '(', ')', '+', '-', '*',
          '/', '**', '9', '0', '1.5', '1e999', '.', ',', '[', ']', 'lambda', ':', '"',
          '__import__', ' ', 'if', 'else', '=', 'x']


@settings(max_examples=400, deadline=500)
@given(st.text(max_size=300))
def test_arbitrary_text_parses_or_raises_description_error(text):
    try:
        result = parse_scalar(text, NAMES, 'p')
    except DescriptionError as error:
        assert error.path == 'p'
        assert error.reason
    else:
        assert isinstance(result, se.Basic)


@settings(max_examples=400, deadline=500)
@given(st.lists(st.sampled_from(TOKENS), max_size=60))
def test_token_soup_parses_or_raises_description_error(tokens):
    text = ''.join(tokens)
    try:
        result = parse_scalar(text, NAMES, 'p')
    except DescriptionError:
        return
    assert isinstance(result, se.Basic)
    assert free_names(result) <= set(NAMES)
