"""
Parse the ``serialdyn`` command line's numbers: states, number lists and ``--set`` values.

``--set NAME=VALUE`` overrides are checked against the description's rules at those values
(:func:`checked_settings`); description warnings go to stderr, one line each.

Numbers after ``--q``, ``--qd``, ``--qdd`` and ``--gravity`` may be given as separate words
(``--q 0 -1e-3 2``, which argparse alone would take for options) or comma separated
(``--q=0,-1e-3,2``); every number must be finite.  A bad value raises :class:`CliError`,
which the command prints as one line.
"""

from __future__ import annotations

import math
import sys
from typing import Dict, Iterable, List, Mapping, Optional, Sequence

import numpy as np

PROG = 'serialdyn'
NUMBER_LIST_OPTIONS = ('--q', '--qd', '--qdd', '--gravity')


class CliError(Exception):
    """Report a user error; the message becomes the one stderr line."""


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def join_number_lists(argv: Sequence[str]) -> List[str]:
    """
    Return ``argv`` with the words after a number-list option joined: ``--q=a,b,c``.

    argparse takes ``-1e-3`` for an option; here every word that parses as a number, or
    does not start with ``-``, belongs to the list.
    """
    out: List[str] = []
    k = 0
    while k < len(argv):
        word = argv[k]
        if word == '--':
            out.extend(argv[k:])
            break
        if word in NUMBER_LIST_OPTIONS:
            values = []
            k += 1
            while k < len(argv) and argv[k] != '--' and (
                    not argv[k].startswith('-') or _is_number(argv[k])):
                values.append(argv[k])
                k += 1
            out.append(f'{word}={",".join(values)}' if values else word)
            continue
        out.append(word)
        k += 1
    return out


def parse_numbers(words: Optional[Sequence[str]], option: str) -> Optional[List[float]]:
    """Return the finite numbers of ``words`` (each may hold comma-separated values)."""
    if words is None:
        return None
    values = []
    for word in words:
        for item in word.split(','):
            item = item.strip()
            values.append(_finite_number(item, f'{option}: {item!r}'))
    return values


def _finite_number(text: str, what: str) -> float:
    """Return ``text`` as a finite float; ``what`` starts the error message."""
    try:
        value = float(text)
    except ValueError:
        raise CliError(f'{what} is not a number') from None
    if not math.isfinite(value):
        raise CliError(f'{what} is not a finite number')
    return value


def state_vector(words: Optional[Sequence[str]], option: str,
                 coordinates: Sequence[str]) -> np.ndarray:
    """Return the state given after ``option``, zeros if omitted; check its length."""
    values = parse_numbers(words, option)
    n = len(coordinates)
    if values is None:
        return np.zeros(n)
    if len(values) != n:
        raise CliError(f'{option}: expected {n} values, one per coordinate '
                       f'({", ".join(coordinates)}), got {len(values)}')
    return np.asarray(values, dtype=float)


def parse_settings(items: Optional[Sequence[Sequence[str]]],
                   parameters: Mapping[str, float]) -> Dict[str, float]:
    """Return the ``NAME=VALUE`` overrides; names must be parameters of the system."""
    values: Dict[str, float] = {}
    for group in items or ():
        for item in group:
            name, sep, text = item.partition('=')
            name, text = name.strip(), text.strip()
            if not sep or not name or not text:
                raise CliError(f'--set: expected NAME=VALUE, got {item!r}')
            if name not in parameters:
                known = ', '.join(sorted(parameters)) or 'none'
                raise CliError(f'--set: unknown parameter {name!r} (parameters: {known})')
            values[name] = _finite_number(text, f'--set: {name}={text!r}')
    return values


def checked_settings(items: Optional[Sequence[Sequence[str]]], system) -> Dict[str, float]:
    """
    Return the ``--set`` overrides after the description's value checks at these values.

    The checks are the loader's (:meth:`~serialdyn_ros.core.schema.System.with_values`):
    a value that makes a mass negative or an inertia not positive semi-definite is
    refused naming the field.  With ``items``, the warnings at these values are printed
    (:func:`serialdyn_ros.cli_systems.load` prints the others).
    """
    from .core.description import DescriptionError
    overrides = parse_settings(items, system.parameters)
    try:
        checked = system.with_values(overrides)
    except DescriptionError as error:
        raise CliError(f'--set: {error}') from None
    if items:
        print_warnings(checked.warnings)     # load() left them to the values set here
    return overrides


def print_warnings(warnings: Iterable[str]) -> None:
    """Print description warnings to stderr, one line each."""
    for warning in warnings:
        print(f'{PROG}: warning: {one_line(warning)}', file=sys.stderr)


def one_line(message: object) -> str:
    """Return ``message`` as one line (whitespace runs become one space)."""
    return ' '.join(str(message).split())
