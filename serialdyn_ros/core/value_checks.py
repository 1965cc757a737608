r"""
Check parameter values and gravity of a numeric model before they are used (ROS-free).

A run-time change of the description parameters (``values.*``) or of gravity is accepted
only if the model stays physical and usable at the current state :math:`q`:

* every value finite and within :data:`VALUE_LIMIT`, gravity within :data:`GRAVITY_LIMIT`;
* the description still valid with these values (non-negative masses, physical inertias,
  positive beam data);
* :math:`M(q)` finite, symmetric positive definite, with a condition number (largest over
  smallest eigenvalue) at most ``max_condition``;
* :math:`K` positive semi-definite;
* the gravity forces :math:`G(q)` within :data:`FORCE_LIMIT`.

==================  ==========  ========================================================
Symbol              Shape       Meaning
==================  ==========  ========================================================
``values``          --          symbol name -> value (the changed ones)
``gravity``         3           m/s^2, or None (from the description's expressions)
``q``               N           the state at which ``M`` and ``G`` are checked
==================  ==========  ========================================================
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence, Set, Tuple

import numpy as np
import symengine as se

from serialdyn_ros.core.description import DescriptionError, System
from serialdyn_ros.core.evaluate import NumericModel
from serialdyn_ros.core.expressions import evaluate, free_names

#: Largest |value| of a description parameter (a Young's modulus of steel is 2.1e11 Pa).
VALUE_LIMIT = 1e12
#: Largest |component| of gravity in m/s^2 (100 g).
GRAVITY_LIMIT = 1e3
#: Largest |G(q)| entry (N, N m) accepted with new values: the holding efforts would exceed
#: what the controller may send (see :data:`serialdyn_ros.core.control.EFFORT_LIMIT`).
FORCE_LIMIT = 1e6


class ValueCheckError(ValueError):
    """Report values the model cannot use (the message says why)."""


def check_number(value: Any, name: str, limit: Optional[float] = None) -> float:
    """Return ``value`` as a float; refuse non-numbers, non-finite and beyond ``limit``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueCheckError(f'{name} must be a number, got {value!r}')
    number = float(value)
    if not np.isfinite(number):
        raise ValueCheckError(f'{name} must be finite, got {number}')
    if limit is not None and abs(number) > limit:
        raise ValueCheckError(f'{name} = {number:g} is beyond +-{limit:g}')
    return number


def check_gravity(value: Optional[Sequence[float]]) -> Optional[np.ndarray]:
    """Return gravity as 3 numbers within :data:`GRAVITY_LIMIT`, or None for an empty list."""
    items = [] if value is None else list(value)
    if not items:
        return None
    if len(items) != 3:
        raise ValueCheckError(f'gravity must have 3 values (or none), got {len(items)}')
    return np.array([check_number(v, f'gravity[{i}]', GRAVITY_LIMIT)
                     for i, v in enumerate(items)])


def gravity_for(system: System, values: Mapping[str, float],
                override: Optional[np.ndarray]) -> np.ndarray:
    """Return ``override``, else the description's gravity evaluated with ``values``."""
    if override is not None:
        return np.asarray(override, dtype=float)
    gravity = np.array([evaluate(g, dict(values), f'gravity[{i}]')
                        for i, g in enumerate(system.gravity)])
    for i, g in enumerate(gravity):
        check_number(g, f'gravity[{i}] (from the description)', GRAVITY_LIMIT)
    return gravity


def used_parameters(system: System) -> Tuple[str, ...]:
    """
    Return the parameters the system's expressions use (sorted).

    A description may declare parameters its arms do not use (an inline or URDF small arm
    replacing the file's one); changing those would change nothing.
    """
    names: Set[str] = set()
    seen: Set[int] = set()

    def walk(value: Any) -> None:
        if isinstance(value, se.Basic):
            names.update(free_names(value))
        elif isinstance(value, (str, bytes, int, float, bool)) or value is None:
            return
        elif id(value) in seen:
            return
        elif dataclasses.is_dataclass(value):
            seen.add(id(value))
            for item in dataclasses.fields(value):
                if item.name != 'parameters':
                    walk(getattr(value, item.name))
        elif isinstance(value, Mapping):
            seen.add(id(value))
            for item in value.values():
                walk(item)
        elif isinstance(value, (tuple, list)):
            seen.add(id(value))
            for item in value:
                walk(item)

    walk(system)
    return tuple(sorted(names & set(system.parameters)))


def model_problem(model, q: np.ndarray, max_condition: float) -> str:
    """Return why ``model`` (its current values) is unusable at ``q``, or ''."""
    with np.errstate(all='ignore'):
        M = np.asarray(model.mass_matrix(q), dtype=float)
        if not np.all(np.isfinite(M)):
            return 'M would not be finite at the current state (values too large)'
        scale = np.abs(M).max()
        try:
            eig = np.linalg.eigvalsh(M / scale) * scale if scale > 0.0 else np.zeros(1)
        except np.linalg.LinAlgError:
            return 'M would not be usable at the current state (its eigenvalues cannot be ' \
                   'computed: values too large or too small)'
        if not eig[0] > 0.0:
            return 'M would not be positive definite at the current state'
        condition = eig[-1] / eig[0]
        if not condition <= max_condition:
            return (f'M would be near-singular at the current state (condition number '
                    f'{condition:.3g} > max_condition {max_condition:.3g})')
        K = np.asarray(model.stiffness_matrix(), dtype=float)
        if not np.all(np.isfinite(K)):
            return 'the stiffness matrix K would not be finite'
        if K.size:
            try:
                K_eig = np.linalg.eigvalsh(0.5 * (K + K.T))
            except np.linalg.LinAlgError:
                return 'the stiffness matrix K would not be usable'
            if K_eig.size and K_eig[0] < -1e-9 * max(1.0, abs(K_eig[-1])):
                return 'the stiffness matrix K would not be positive semi-definite'
        G = np.asarray(model.gravity_vector(q), dtype=float)
        peak = np.abs(G).max() if G.size else 0.0
        if not peak <= FORCE_LIMIT:
            return (f'the gravity forces would be {peak:.3g} at the current state, beyond '
                    f'+-{FORCE_LIMIT:g}')
    return ''


@dataclass(frozen=True)
class CheckedValues:
    """Hold the outcome of :func:`check_values`: the new model, or why there is none."""

    #: the model with the values and gravity (None when refused)
    model: Optional[NumericModel]
    #: the description at these values (its ``warnings`` are those at the new values)
    system: Optional[System]
    #: '' or the reason of the refusal
    reason: str


def check_values(model: NumericModel, system: System, values: Mapping[str, float],
                 gravity: Optional[np.ndarray], q: np.ndarray,
                 max_condition: float) -> CheckedValues:
    """
    Return ``model`` with ``values`` and ``gravity`` if they pass the checks, or why not.

    ``values`` update the model's running values by name; ``gravity`` None means the
    description's gravity evaluated with the values.  ``system`` is the loaded description
    (its defaults): a refusal names the values that differ from them.  ``model`` is left
    as it is (it is immutable).
    """
    try:
        for name, value in values.items():
            check_number(value, f'values.{name}', VALUE_LIMIT)
        running = {n: v for n, v in model.values.items() if n in system.parameters}
        running.update(values)
        checked = system.with_values(running)          # reads no file
        g = gravity_for(system, {**model.values, **values}, gravity)
        candidate = model.with_values(values, gravity=g)
        reason = model_problem(candidate, q, max_condition)
    except (DescriptionError, ValueError, KeyError, ArithmeticError) as error:
        return CheckedValues(None, None, f'invalid value: {error}')
    if reason:
        return CheckedValues(None, None, reason)
    return CheckedValues(candidate, checked, '')
