"""
Report problems in a system description: the error type, value formatting, field paths.

Every refusal of the description front-end is a :class:`DescriptionError` (a
``ValueError``) whose message starts with the path of the offending field, e.g.
``small_arm.joints[2].link.inertia.ixx: must be a number or parameter name, got 'foo'``.
This module imports nothing of the package, so that every other module may use it.
"""

from __future__ import annotations

from typing import Any


class DescriptionError(ValueError):
    """Report a bad system description; the message starts with the field path."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f'{path}: {reason}' if path else reason)


def describe_value(value: Any) -> str:
    """Return a short description of a wrongly typed value, for error messages."""
    if value is None:
        return 'nothing (null)'
    text = repr(value)
    if len(text) > 40:
        text = text[:37] + '...'
    return f'{type(value).__name__} {text}'


def join_path(path: str, key: Any) -> str:
    """Return the path of a mapping entry: ``join_path('small_arm', 'tip')``."""
    return f'{path}.{key}' if path else str(key)
