r"""
Parse the scalar expressions of a system description safely into symengine.

A scalar in the YAML description is a number, a parameter name or a small arithmetic
expression.  :func:`parse_scalar` turns it into a symengine expression with a
whitelisting walk over :func:`ast.parse` output; the text is never evaluated, compiled
to code or handed to ``sympify``.

Grammar (everything else is refused with a :class:`DescriptionError`)::

    expr   := number | name | 'pi' | expr op expr | ('+' | '-') expr | '(' expr ')'
            | ('sqrt' | 'sin' | 'cos') '(' expr ')'
    op     := '+' | '-' | '*' | '/' | '**'

Number handling (chosen so that derived expressions print the way the paper writes
them):

* ``int`` values and integer literals stay exact (:class:`symengine.Integer`), and
  ``/`` between exact numbers gives exact rationals (``pi/2``, ``1/3``).
* ``float`` values and decimal literals become :class:`symengine.RealDouble` and print
  as typed (``0.4``), except that an integral float (``1.0``, ``-2.0``) becomes the
  exact integer, so that an axis written ``[0, 0, 1.0]`` does not put ``1.0*`` factors
  into derived closed forms.

Resource guards: the text is at most :data:`MAX_TEXT_LENGTH` characters, the syntax
tree has at most :data:`MAX_NODES` nodes and depth :data:`MAX_DEPTH`, an exponent must
be a constant (no parameters) with ``|value| <= MAX_EXPONENT``, an exact number may
not grow beyond :data:`MAX_EXACT_BITS` bits, and every number (literal, intermediate
or result) must be finite and real.  So ``9**9**9`` is refused at once.

==================  ================================================================
Name                Meaning
==================  ================================================================
``names``           the parameter names an expression may use
``path``            field path used in error messages (``large_arm.tip.xyz[0]``)
``values``          parameter name -> float, for :func:`evaluate`
==================  ================================================================
"""

from __future__ import annotations

import ast
import cmath
import keyword
import math
from typing import Any, Collection, Mapping, Set, Union
import warnings

import symengine as se

from .errors import describe_value, DescriptionError

MAX_TEXT_LENGTH = 256
MAX_NODES = 200
MAX_DEPTH = 32
MAX_EXPONENT = 16
MAX_RESULT_EXPONENT = 64
MAX_EXACT_BITS = 2048

FUNCTIONS = {'sqrt': se.sqrt, 'sin': se.sin, 'cos': se.cos}
CONSTANTS = {'pi': se.pi}
RESERVED_NAMES = frozenset(FUNCTIONS) | frozenset(CONSTANTS)

_NON_FINITE = (type(se.oo), type(-se.oo), type(se.zoo), type(se.nan))
_COMPLEX_INFINITY = type(se.zoo)

_BINARY = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
}

_OPERATOR_TEXT = {
    ast.FloorDiv: '//', ast.Mod: '%', ast.MatMult: '@', ast.BitXor: '^',
    ast.BitAnd: '&', ast.BitOr: '|', ast.LShift: '<<', ast.RShift: '>>',
    ast.Invert: '~', ast.Not: 'not',
}

_CONSTRUCT_TEXT = {
    ast.Attribute: 'attribute access is not allowed',
    ast.Subscript: 'subscripts are not allowed',
    ast.Lambda: 'lambdas are not allowed',
    ast.ListComp: 'comprehensions are not allowed',
    ast.SetComp: 'comprehensions are not allowed',
    ast.DictComp: 'comprehensions are not allowed',
    ast.GeneratorExp: 'comprehensions are not allowed',
    ast.Compare: 'comparisons are not allowed',
    ast.BoolOp: "'and'/'or' are not allowed",
    ast.IfExp: 'conditional expressions are not allowed',
    ast.NamedExpr: 'assignment expressions are not allowed',
    ast.JoinedStr: 'strings are not allowed',
    ast.FormattedValue: 'strings are not allowed',
    ast.Tuple: 'tuples are not allowed',
    ast.List: 'lists are not allowed',
    ast.Dict: 'dicts are not allowed',
    ast.Set: 'sets are not allowed',
    ast.Starred: 'starred expressions are not allowed',
    ast.Await: "'await' is not allowed",
    ast.Yield: "'yield' is not allowed",
    ast.YieldFrom: "'yield' is not allowed",
    ast.Slice: 'slices are not allowed',
}


def symbol(name: str) -> se.Symbol:
    """Return the symengine symbol for a parameter or coordinate name."""
    if not isinstance(name, str) or not name:
        raise ValueError(f'symbol names must be non-empty strings, got {name!r}')
    return se.Symbol(name)


def as_expression(value: Any) -> se.Basic:
    """
    Return a number or an expression object as a symengine expression; refuse text.

    The one place that calls ``symengine.sympify``: text (``str``/``bytes``) is refused
    with a ``TypeError``, so no document string can reach the conversion (descriptions go
    through :func:`parse_scalar`).
    """
    if isinstance(value, (str, bytes, bytearray)):
        raise TypeError(f'as_expression converts numbers and expression objects, not text: '
                        f'{str(value)[:40]!r}')
    return se.sympify(value)


def free_names(expr: se.Basic) -> Set[str]:
    """Return the names of the free symbols of an expression."""
    return {str(s) for s in as_expression(expr).free_symbols}


def evaluate(expr: se.Basic, values: Mapping[str, float], path: str = '') -> float:
    """
    Substitute parameter values into an expression and return it as a float.

    Raise :class:`DescriptionError` (a ``ValueError``) naming the missing parameters
    when ``values`` lacks one, and when the result is not a finite real number.
    """
    expr = as_expression(expr)
    names = free_names(expr)
    missing = sorted(names.difference(values))
    if missing:
        listed = ', '.join(repr(n) for n in missing)
        raise DescriptionError(path, f'no value for parameter {listed} in {expr}')
    numeric = expr
    if names:
        numeric = expr.subs({symbol(n): se.RealDouble(float(values[n])) for n in names})
    value = _complex_value(numeric)
    if value is None or not _is_real(value):
        got = 'not finite' if value is None else f'got {value:.6g}'
        raise DescriptionError(path, f'{expr} does not evaluate to a finite real number '
                                     f'({got})')
    return float(value.real)


def parse_scalar(value: Union[int, float, str], names: Collection[str],
                 path: str) -> se.Basic:
    """
    Parse a number or an expression text into a symengine expression.

    ``names`` are the parameter names the expression may use; they become symbols via
    :func:`symbol`.  Anything outside the grammar of this module raises
    :class:`DescriptionError` with ``path`` and a specific reason.  A symengine
    expression (built by the package, e.g. from a URDF's numbers; YAML cannot hold one)
    is taken as it is after the same checks of its names and its value.
    """
    if isinstance(value, se.Basic):
        unknown = sorted(free_names(value).difference(names))
        if unknown:
            raise DescriptionError(path, f'unknown parameter {unknown[0]!r}')
        _check_result(value, path)
        return value
    if isinstance(value, bool):
        raise DescriptionError(path, f'must be a number or parameter name, got {value!r}')
    if isinstance(value, (int, float)):
        return number(value, path)
    if not isinstance(value, str):
        raise DescriptionError(
            path, f'must be a number or parameter name, got {describe_value(value)}')
    text = value.strip()
    if not text:
        raise DescriptionError(path, 'must be a number or parameter name, got an empty string')
    if len(text) > MAX_TEXT_LENGTH:
        raise DescriptionError(
            path, f'expression is longer than {MAX_TEXT_LENGTH} characters')
    if (text.isidentifier() and not keyword.iskeyword(text) and text not in names
            and text not in RESERVED_NAMES):
        raise DescriptionError(
            path, f'must be a number or parameter name, got {text!r} '
                  f'(unknown parameter {text!r})')
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            tree = ast.parse(text, mode='eval')
    except (SyntaxError, ValueError, MemoryError, RecursionError) as error:
        detail = getattr(error, 'msg', None) or str(error)
        raise DescriptionError(path, f'invalid expression {text!r}: {detail}') from None
    count = 0
    for _ in ast.walk(tree):
        count += 1
        if count > MAX_NODES:
            raise DescriptionError(path, f'expression has more than {MAX_NODES} parts')
    walker = _Walker(frozenset(names), path)
    result = walker.build(tree.body, 0)
    _check_result(result, path)
    return result


def number(value: Union[int, float], path: str = '') -> se.Basic:
    """Convert a Python number into an exact integer or a double."""
    if isinstance(value, int):
        try:
            finite = math.isfinite(float(value))
        except OverflowError:
            finite = False
        if not finite:
            raise DescriptionError(path, f'integer of {value.bit_length()} bits is out '
                                         'of range')
        return se.Integer(value)
    if not math.isfinite(value):
        raise DescriptionError(path, f'number must be finite, got {value!r}')
    if value.is_integer() and abs(value) < 2.0 ** 53:
        return se.Integer(int(value))
    return se.RealDouble(value)


def _complex_value(expr: se.Basic) -> Union[complex, None]:
    """Return the numeric value of a constant expression, None if not finite."""
    try:
        value = complex(expr)
    except (RuntimeError, TypeError, ValueError, OverflowError):
        return None
    if not cmath.isfinite(value):
        return None
    return value


def _is_real(value: complex) -> bool:
    """Return True if a numeric value is real up to rounding."""
    return abs(value.imag) <= 1e-12 * abs(value)


def _check_result(expr: se.Basic, path: str) -> None:
    """Refuse non-finite, complex or overly high-powered results."""
    stack = [expr]
    while stack:
        node = stack.pop()
        if isinstance(node, _NON_FINITE):
            raise DescriptionError(path, f'expression is not finite ({expr})')
        if isinstance(node, se.RealDouble) and not math.isfinite(float(node)):
            raise DescriptionError(path, f'expression is not finite ({expr})')
        if isinstance(node, se.Pow):
            exponent = node.args[1]
            value = _complex_value(exponent) if not exponent.free_symbols else None
            if value is None or abs(value) > MAX_RESULT_EXPONENT:
                raise DescriptionError(
                    path, f'power {node} exceeds the exponent limit {MAX_RESULT_EXPONENT}')
        stack.extend(node.args)
    if not expr.free_symbols:
        value = _complex_value(expr)
        if value is None:
            raise DescriptionError(path, f'expression is not finite ({expr})')
        if not _is_real(value):
            raise DescriptionError(path, f'expression is not a real number ({expr})')


class _Walker:
    """Build a symengine expression from a whitelisted syntax tree."""

    def __init__(self, names: frozenset, path: str) -> None:
        self.names = names
        self.path = path

    def fail(self, reason: str) -> DescriptionError:
        """Return an error for this expression's path."""
        return DescriptionError(self.path, reason)

    def build(self, node: ast.AST, depth: int) -> se.Basic:
        """Translate one node (recursively) or refuse it."""
        if depth > MAX_DEPTH:
            raise self.fail(f'expression is nested more than {MAX_DEPTH} levels deep')
        if isinstance(node, ast.Constant):
            return self.constant(node.value)
        if isinstance(node, ast.Name):
            return self.name(node.id)
        if isinstance(node, ast.BinOp):
            return self.binary(node, depth)
        if isinstance(node, ast.UnaryOp):
            operand = self.build(node.operand, depth + 1)
            if isinstance(node.op, ast.USub):
                return -operand
            if isinstance(node.op, ast.UAdd):
                return operand
            raise self.fail(f"operator {_OPERATOR_TEXT.get(type(node.op), '?')!r} "
                            'is not allowed')
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        reason = _CONSTRUCT_TEXT.get(type(node))
        raise self.fail(reason or f'{type(node).__name__} is not allowed')

    def constant(self, value: object) -> se.Basic:
        """Translate a literal: only real numbers are allowed."""
        if isinstance(value, bool) or value is None or value is Ellipsis:
            raise self.fail(f'{value!r} is not allowed')
        if isinstance(value, (int, float)):
            return number(value, self.path)
        if isinstance(value, complex):
            raise self.fail('complex numbers are not allowed')
        if isinstance(value, (str, bytes)):
            raise self.fail('strings are not allowed')
        raise self.fail(f'literal {value!r} is not allowed')

    def name(self, name: str) -> se.Basic:
        """Translate a parameter name or ``pi``."""
        if name in CONSTANTS:
            return CONSTANTS[name]
        if name in FUNCTIONS:
            raise self.fail(f"'{name}' is a function; call it as {name}(x)")
        if name not in self.names:
            raise self.fail(f'unknown parameter {name!r}')
        return symbol(name)

    def binary(self, node: ast.BinOp, depth: int) -> se.Basic:
        """Translate ``+ - * / **``; exponents must be small constants."""
        op_type = type(node.op)
        if op_type is ast.Pow:
            return self.power(node, depth)
        if op_type not in _BINARY:
            text = _OPERATOR_TEXT.get(op_type, op_type.__name__)
            hint = ' (use ** for powers)' if op_type is ast.BitXor else ''
            raise self.fail(f'operator {text!r} is not allowed{hint}')
        left = self.build(node.left, depth + 1)
        right = self.build(node.right, depth + 1)
        result = _BINARY[op_type](left, right)
        self.check_size(result)
        return result

    def power(self, node: ast.BinOp, depth: int) -> se.Basic:
        """Translate ``base ** exponent`` after checking the exponent and the size."""
        exponent = self.build(node.right, depth + 1)
        if exponent.free_symbols:
            raise self.fail('an exponent must be a numeric constant, '
                            f'not depend on parameters ({exponent})')
        value = _complex_value(exponent)
        if value is None or not _is_real(value):
            raise self.fail(f'exponent {exponent} is not a finite real number')
        if abs(value.real) > MAX_EXPONENT:
            raise self.fail(f'exponent {exponent} is larger than {MAX_EXPONENT} in size')
        base = self.build(node.left, depth + 1)
        if isinstance(base, se.Rational):
            numerator, denominator = base.get_num_den()
            bits = int(numerator).bit_length() + int(denominator).bit_length()
            if bits * math.ceil(abs(value.real)) > MAX_EXACT_BITS:
                raise self.fail(f'power with exponent {exponent} gives too large a number')
        if isinstance(base, se.RealDouble) and float(base) == 0.0 and value.real < 0:
            raise self.fail('division by zero')
        result = base ** exponent
        self.check_size(result)
        return result

    def call(self, node: ast.Call, depth: int) -> se.Basic:
        """Translate ``sqrt(x)``, ``sin(x)`` or ``cos(x)``."""
        func = node.func
        if isinstance(func, ast.Attribute):
            raise self.fail('attribute access is not allowed')
        if not isinstance(func, ast.Name):
            raise self.fail('only sqrt, sin and cos may be called')
        if func.id not in FUNCTIONS:
            raise self.fail(f'{func.id!r} is not an allowed function '
                            '(use sqrt, sin or cos)')
        if node.keywords:
            raise self.fail(f'{func.id}() takes no keyword arguments')
        if len(node.args) != 1 or isinstance(node.args[0], ast.Starred):
            raise self.fail(f'{func.id}() takes exactly one argument')
        argument = self.build(node.args[0], depth + 1)
        result = FUNCTIONS[func.id](argument)
        self.check_size(result)
        return result

    def check_size(self, result: se.Basic) -> None:
        """Refuse exact numbers that grow beyond the bit budget or are not finite."""
        if isinstance(result, _NON_FINITE):
            raise self.fail('division by zero' if isinstance(result, _COMPLEX_INFINITY)
                            else f'expression is not finite ({result})')
        if isinstance(result, se.RealDouble) and not math.isfinite(float(result)):
            raise self.fail('number out of range (not finite)')
        if isinstance(result, se.Rational):
            numerator, denominator = result.get_num_den()
            bits = int(numerator).bit_length() + int(denominator).bit_length()
            if bits > MAX_EXACT_BITS:
                raise self.fail('number out of range (too many digits)')
