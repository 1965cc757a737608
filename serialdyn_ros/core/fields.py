"""
Read the typed fields of a system document: keys, names, numbers, scalars, frames.

The small readers :mod:`.validation` and :mod:`.links` share.  Each returns the value or
raises :class:`~.errors.DescriptionError` naming the field; scalars are parsed by the
safe grammar of :mod:`.expressions` (their values are checked later, on the built
system, by :func:`~.schema.check_values`).  :class:`Registry` refuses duplicate names.
"""

from __future__ import annotations

import keyword
import math
import re
from typing import Any, Dict, Mapping, Sequence

from .errors import describe_value, DescriptionError, join_path
from .expressions import parse_scalar, RESERVED_NAMES
from .schema import Expr, Transform, Vector3, ZERO

VELOCITY_SUFFIXES = ('_dot', '_ddot')
TRANSFORM_KEYS = ('xyz', 'rpy')

_IDENTIFIER = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


def check_keys(doc: Mapping[Any, Any], allowed: Sequence[str], path: str) -> None:
    """Refuse keys outside ``allowed`` so that typos do not pass silently."""
    for key in doc:
        if not isinstance(key, str) or key not in allowed:
            raise DescriptionError(path, f'unknown key {key!r} '
                                         f"(allowed: {', '.join(allowed)})")


def mapping(value: Any, path: str, what: str = 'a mapping') -> Mapping[Any, Any]:
    """Return ``value`` if it is a mapping."""
    if not isinstance(value, Mapping):
        raise DescriptionError(path, f'must be {what}, got {describe_value(value)}')
    return value


def text(value: Any, path: str) -> str:
    """Return a non-empty string."""
    if not isinstance(value, str) or not value.strip():
        raise DescriptionError(path, f'must be a non-empty string, got {describe_value(value)}')
    return value


def identifier(value: Any, path: str) -> str:
    """Return an identifier usable as a symbol name."""
    if not isinstance(value, str) or not _IDENTIFIER.fullmatch(value):
        raise DescriptionError(path, 'must be an identifier ([A-Za-z_][A-Za-z0-9_]*), '
                                     f'got {describe_value(value)}')
    if keyword.iskeyword(value):
        raise DescriptionError(path, f'{value!r} is a Python keyword')
    if value in RESERVED_NAMES:
        raise DescriptionError(path, f'{value!r} is reserved (pi, sqrt, sin, cos)')
    return value


def parameters_from(value: Any, path: str) -> Dict[str, float]:
    """Validate the parameter defaults: identifier -> finite number."""
    if value is None:
        return {}
    mapping(value, path, 'a mapping of parameter name -> number')
    result: Dict[str, float] = {}
    for key, number in value.items():
        key_path = join_path(path, key)
        identifier(key, key_path)
        if isinstance(number, bool) or not isinstance(number, (int, float)):
            hint = ''
            if isinstance(number, str) and _looks_numeric(number):
                hint = ' (YAML 1.1 reads 2.0e4 as text: write 2.0e+4 or 20000.0)'
            raise DescriptionError(key_path, 'must be a finite number, '
                                             f'got {describe_value(number)}{hint}')
        try:
            converted = float(number)
        except OverflowError:
            converted = math.inf
        if not math.isfinite(converted):
            raise DescriptionError(key_path, f'must be a finite number, '
                                             f'got {describe_value(number)}')
        result[key] = converted
    return result


def _looks_numeric(text: str) -> bool:
    """Return True if ``text`` is a plain decimal number that YAML 1.1 left as text."""
    try:
        float(text)
    except ValueError:
        return False
    return len(text) < 64


def scalar(value: Any, parameters: Mapping[str, float], path: str) -> Expr:
    """Parse a scalar that may use the parameter names (its value is checked later)."""
    return parse_scalar(value, parameters.keys(), path)


def vector3(value: Any, parameters: Mapping[str, float], path: str) -> Vector3:
    """Parse a list of exactly three scalars."""
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise DescriptionError(path, f'must be a list of 3 scalars, got {describe_value(value)}')
    x, y, z = (scalar(item, parameters, f'{path}[{k}]') for k, item in enumerate(value))
    return (x, y, z)


def transform(value: Any, parameters: Mapping[str, float], path: str) -> Transform:
    """Parse ``{xyz: [..], rpy: [..]}``; omitted entries are zero."""
    mapping(value, path, 'a mapping with xyz and/or rpy')
    check_keys(value, TRANSFORM_KEYS, path)
    xyz = vector3(value['xyz'], parameters, f'{path}.xyz') if 'xyz' in value \
        else (ZERO, ZERO, ZERO)
    rpy = vector3(value['rpy'], parameters, f'{path}.rpy') if 'rpy' in value \
        else (ZERO, ZERO, ZERO)
    return Transform(xyz=xyz, rpy=rpy)


class Registry:
    """Track coordinate and link names with their paths to refuse duplicates."""

    def __init__(self, parameters: Mapping[str, float]) -> None:
        self.parameters = parameters
        self.seen: Dict[str, Dict[str, str]] = {'coordinate': {}, 'link': {},
                                                'fixed joint': {}}

    def coordinate(self, name: Any, path: str, note: str = '') -> None:
        """Register a joint or modal coordinate name; ``note`` marks derived names."""
        try:
            identifier(name, path)
        except DescriptionError as error:
            raise DescriptionError(path, f'{error.reason}{note}') from None
        for suffix in VELOCITY_SUFFIXES:
            if name.endswith(suffix):
                raise DescriptionError(path, f'coordinate name {name!r}{note} must not end '
                                             f'with {suffix!r} (reserved for velocities)')
        if name in self.parameters:
            raise DescriptionError(path, f'coordinate name {name!r}{note} is also a '
                                         f'parameter name (parameters.{name})')
        for suffix in VELOCITY_SUFFIXES:
            if name + suffix in self.parameters:
                raise DescriptionError(path, f'parameter {name + suffix!r} clashes with '
                                             f'the velocity of coordinate {name!r}{note}')
        if name in self.seen['fixed joint']:
            raise DescriptionError(path, f'duplicate joint name {name!r}{note} (also used at '
                                         f"{self.seen['fixed joint'][name]})")
        self._add('coordinate', name, path, note)

    def fixed_joint(self, name: Any, path: str) -> None:
        """Register the name of a fixed joint: any text, unique among the joint names."""
        text(name, path)
        if name in self.seen['coordinate']:
            raise DescriptionError(path, f'duplicate joint name {name!r} (also used at '
                                         f"{self.seen['coordinate'][name]})")
        self._add('fixed joint', name, path, '')

    def link(self, name: str, path: str, note: str = '') -> None:
        """Register a link name."""
        self._add('link', name, path, note)

    def _add(self, kind: str, name: str, path: str, note: str) -> None:
        """Record ``name`` or refuse it if it is already used."""
        seen = self.seen[kind]
        if name in seen:
            raise DescriptionError(path, f'duplicate {kind} name {name!r}{note} '
                                         f'(also used at {seen[name]})')
        seen[name] = path + note


def optional_scalar(doc: Mapping[Any, Any], key: str, parameters: Mapping[str, float],
                    path: str) -> Expr:
    """Parse an optional scalar (default 0)."""
    return scalar(doc[key], parameters, join_path(path, key)) if key in doc else ZERO


def required_scalar(doc: Mapping[Any, Any], key: str, parameters: Mapping[str, float],
                    path: str) -> Expr:
    """Parse a required scalar."""
    key_path = join_path(path, key)
    if key not in doc:
        raise DescriptionError(key_path, 'is required')
    return scalar(doc[key], parameters, key_path)
