r"""
Hold a system of two serially connected arms as frozen dataclasses, and check its values.

A *system* is a large arm (L) carrying a small arm (S) on its tip; the YAML contract is
``shared/spec/system-description.md`` (:mod:`.validation` builds these classes from a
document, :mod:`.loader` from a file).  Every scalar is a symengine expression, so
parameter names stay symbolic in the derived model.  :func:`check_values` checks the
numbers of a built system at given parameter values (non-negative masses, physical
inertias, positive beam data, ...) without any document: the loader calls it with the
defaults, :meth:`System.with_values` with run-time values.

==================  =========  ==================================================
Symbol              Shape      Meaning
==================  =========  ==================================================
``origin``          4x4        previous link frame -> joint frame (URDF xyz/rpy)
``axis``            3          unit joint axis in the joint frame (None: fixed)
``armature``        scalar     reflected rotor inertia on the joint's coordinate
``mass``            scalar     rigid link mass
``com``             3          centre of mass in the link frame
``inertia``         3x3        inertia tensor about the COM, link axes
``tip``             4x4        last link frame -> mount frame of the arm
``gravity``         3          gravity acceleration in the world (large-arm base)
==================  =========  ==================================================
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
from types import MappingProxyType
from typing import Collection, List, Mapping, Optional, Tuple, Union

import numpy as np
import symengine as se

from .errors import DescriptionError
from .expressions import evaluate, free_names

Expr = se.Basic
Vector3 = Tuple[Expr, Expr, Expr]

ZERO = se.Integer(0)
ONE = se.Integer(1)
PSD_TOLERANCE = 1e-12
TRIANGLE_TOLERANCE = 1e-9
DEFAULTS = 'with the default parameters'
_INERTIA_KEYS = ('ixx', 'iyy', 'izz', 'ixy', 'ixz', 'iyz')


@dataclass(frozen=True)
class Transform:
    """Hold a rigid transform given URDF style: translation then ``Rz(y) Ry(p) Rx(r)``."""

    xyz: Vector3 = (ZERO, ZERO, ZERO)
    rpy: Vector3 = (ZERO, ZERO, ZERO)


@dataclass(frozen=True)
class Inertia:
    """Hold a symmetric inertia tensor about the centre of mass, in link axes."""

    ixx: Expr = ZERO
    iyy: Expr = ZERO
    izz: Expr = ZERO
    ixy: Expr = ZERO
    ixz: Expr = ZERO
    iyz: Expr = ZERO

    def matrix(self) -> se.DenseMatrix:
        """Return the 3x3 tensor."""
        return se.Matrix([[self.ixx, self.ixy, self.ixz],
                          [self.ixy, self.iyy, self.iyz],
                          [self.ixz, self.iyz, self.izz]])


@dataclass(frozen=True)
class RigidLink:
    """Describe a rigid link; a link with zero mass is massless."""

    name: str
    mass: Expr = ZERO
    com: Vector3 = (ZERO, ZERO, ZERO)
    inertia: Inertia = field(default_factory=Inertia)

    @property
    def is_flexible(self) -> bool:
        """Return False: rigid links have no modal coordinates."""
        return False

    @property
    def coordinate_names(self) -> Tuple[str, ...]:
        """Return the names of the modal coordinates (none)."""
        return ()


@dataclass(frozen=True)
class ClampedFree:
    """Select the cantilever eigenfunctions, normalised to unit mean square."""


@dataclass(frozen=True)
class Polynomial:
    """Select polynomial modes ``psi_k(x) = sum_n c_kn (x/length)**n``, n starting at 2."""

    coefficients: Tuple[Tuple[Expr, ...], ...]


@dataclass(frozen=True)
class ClampedMass:
    """
    Select the eigenfunctions of a cantilever carrying a rigid body at its tip.

    ``tip_mass`` and ``tip_inertia`` (about the tip, in the bending plane) are expressions;
    None means "the small arm's total mass / its inertia about the tip at home".
    """

    tip_mass: Optional[Expr] = None
    tip_inertia: Optional[Expr] = None


ModeShape = Union[ClampedFree, Polynomial, ClampedMass]


@dataclass(frozen=True)
class FlexibleLink:
    """
    Describe an Euler-Bernoulli beam along +x of the link frame (assumed modes).

    ``damping_ratio`` holds one modal damping ratio per mode (the loader fills in zeros).
    """

    name: str
    length: Expr
    mass_per_length: Expr
    flexural_rigidity: Expr
    bending: str = 'y'
    modes: int = 1
    shape: ModeShape = field(default_factory=ClampedFree)
    tip_rotation: bool = True
    mode_names: Tuple[str, ...] = ()
    damping_ratio: Tuple[Expr, ...] = ()
    geometric_stiffening: bool = False

    @property
    def is_flexible(self) -> bool:
        """Return True: this link adds modal coordinates."""
        return True

    @property
    def coordinate_names(self) -> Tuple[str, ...]:
        """Return the names of the modal coordinates of this link."""
        return self.mode_names


Link = Union[RigidLink, FlexibleLink]


@dataclass(frozen=True)
class Joint:
    """
    Describe one joint and the link it moves.

    A ``fixed`` joint welds its link to the previous one through ``origin``: it has no
    coordinate, ``axis`` is None and ``armature``/``viscous_friction`` are zero.
    """

    name: str
    type: str
    axis: Optional[Vector3]
    origin: Transform
    link: Link
    armature: Expr = ZERO
    viscous_friction: Expr = ZERO

    @property
    def is_fixed(self) -> bool:
        """Return True for a fixed joint (no coordinate)."""
        return self.type == 'fixed'


@dataclass(frozen=True)
class Arm:
    """Describe a serial chain, base to tip, and its mount frame."""

    name: str
    joints: Tuple[Joint, ...]
    tip: Transform = field(default_factory=Transform)

    @property
    def moving_joints(self) -> Tuple[Joint, ...]:
        """Return the joints that have a coordinate (all but the fixed ones), in order."""
        return tuple(j for j in self.joints if not j.is_fixed)

    @property
    def joint_names(self) -> Tuple[str, ...]:
        """Return the joint coordinate names in order (fixed joints have none)."""
        return tuple(j.name for j in self.moving_joints)

    @property
    def modal_names(self) -> Tuple[str, ...]:
        """Return the modal coordinate names in link order."""
        return tuple(n for j in self.joints for n in j.link.coordinate_names)

    @property
    def coordinate_names(self) -> Tuple[str, ...]:
        """Return joint coordinates, then modal coordinates (the paper's order)."""
        return self.joint_names + self.modal_names


@dataclass(frozen=True)
class System:
    """
    Describe a large arm carrying a small arm, with gravity and parameter defaults.

    ``parameters`` is a read-only mapping (:func:`frozen_parameters`); ``warnings`` holds
    the notes of the last value check (one line each, starting with the field path), for
    the CLI to print and the node to log.
    """

    name: str
    gravity: Vector3
    parameters: Mapping[str, float]
    large_arm: Arm
    small_arm: Arm
    source: Optional[str] = None
    strict_inertia: bool = False
    warnings: Tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        """Refuse a parameter mapping that could change afterwards."""
        if not isinstance(self.parameters, MappingProxyType):
            raise TypeError('System.parameters must be read-only: pass '
                            'frozen_parameters(mapping)')

    @property
    def coordinate_names(self) -> Tuple[str, ...]:
        """Return all coordinates: large joints, large modes, small joints (and modes)."""
        return self.large_arm.coordinate_names + self.small_arm.coordinate_names

    def with_values(self, values: Mapping[str, float]) -> 'System':
        """
        Return this system with the parameter defaults replaced by ``values``.

        Every value check of the loader runs again at the new values (no document, no file
        is read); a refusal names the field and the values that broke it, e.g.
        ``small_arm.joints[2].link.inertia: ... with I5x = -0.5``.  ``warnings`` of the
        result are those at the new values.
        """
        updated = dict(self.parameters)
        for name, value in values.items():
            if name not in updated:
                known = ', '.join(sorted(updated)) or 'none'
                raise DescriptionError(f'parameters.{name}', f'is not a parameter of this '
                                                             f'system (parameters: {known})')
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not math.isfinite(float(value)):
                raise DescriptionError(f'parameters.{name}', f'must be a finite number, got '
                                                             f'{value!r}')
            updated[name] = float(value)
        changed = [name for name in values if updated[name] != self.parameters[name]]
        notes = check_values(self, updated, overridden=changed)
        return dataclasses.replace(self, parameters=frozen_parameters(updated),
                                   warnings=notes)


def frozen_parameters(values: Mapping[str, float]) -> Mapping[str, float]:
    """Return a read-only copy of a parameter mapping."""
    return MappingProxyType(dict(values))


# --------------------------------------------------------------------------------------
# Value checks (no document: the built system and the parameter values)
# --------------------------------------------------------------------------------------


class _Values:
    """Evaluate expressions at parameter values, naming the values in refusals."""

    def __init__(self, values: Mapping[str, float], overridden: Collection[str]) -> None:
        self.values = values
        self.overridden = frozenset(overridden)

    def context(self, exprs: Collection[Expr]) -> str:
        """Return 'with the default parameters' or 'with I5x = -0.5' for these exprs."""
        names = set()
        for expr in exprs:
            names.update(free_names(expr) & self.overridden)
        if not names:
            return DEFAULTS
        return 'with ' + ', '.join(f'{n} = {self.values[n]:.9g}' for n in sorted(names))

    def number(self, expr: Expr, path: str) -> float:
        """Return the value of ``expr``; a non-finite or complex one is refused."""
        try:
            return evaluate(expr, self.values, path)
        except DescriptionError as error:
            raise DescriptionError(path, f'{error.reason} {self.context([expr])}') from None

    def bounded(self, expr: Expr, path: str, positive: bool = False) -> float:
        """Return the value of ``expr``, refused unless >= 0 (or > 0 with ``positive``)."""
        value = self.number(expr, path)
        if positive and not value > 0.0:
            raise DescriptionError(path, f'must be positive, got {value:.9g} '
                                         f'{self.context([expr])}')
        if not value >= 0.0:
            raise DescriptionError(path, f'must be >= 0, got {value:.9g} '
                                         f'{self.context([expr])}')
        return value


def check_values(system: System, values: Optional[Mapping[str, float]] = None,
                 overridden: Collection[str] = ()) -> Tuple[str, ...]:
    """
    Check every number of ``system`` at ``values`` (the defaults if None).

    Refuse (:class:`~.errors.DescriptionError` with the field path) non-finite values,
    negative masses, armatures, friction and damping, non-positive beam data, all-zero
    polynomial modes and inertias that are not positive semi-definite (or break the
    triangle inequality with ``strict_inertia``).  Return the warnings: one line per
    inertia that breaks the triangle inequality (a body lumped for planar motion).
    ``overridden`` names the values that differ from the defaults, for the messages.
    """
    check = _Values(system.parameters if values is None else values, overridden)
    for k, g in enumerate(system.gravity):
        check.number(g, f'gravity[{k}]')
    return tuple(note for key in ('large_arm', 'small_arm')
                 for note in _check_arm(check, getattr(system, key), key,
                                        system.strict_inertia))


def check_arm_values(arm: Arm, values: Mapping[str, float], path: str,
                     strict_inertia: bool = False) -> Tuple[str, ...]:
    """Check the numbers of one arm (see :func:`check_values`); return the warnings."""
    return tuple(_check_arm(_Values(values, ()), arm, path, strict_inertia))


def _check_arm(check: _Values, arm: Arm, arm_path: str, strict: bool) -> List[str]:
    """Check the joints, links and tip of one arm; return the warnings."""
    notes: List[str] = []
    for k, joint in enumerate(arm.joints):
        path = f'{arm_path}.joints[{k}]'
        _check_transform(check, joint.origin, f'{path}.origin')
        check.bounded(joint.armature, f'{path}.armature')
        check.bounded(joint.viscous_friction, f'{path}.friction.viscous')
        if isinstance(joint.link, FlexibleLink):
            _check_flexible(check, joint.link, f'{path}.link.flexible')
        else:
            note = _check_rigid(check, joint.link, f'{path}.link', strict)
            if note:
                notes.append(note)
    _check_transform(check, arm.tip, f'{arm_path}.tip')
    return notes


def _check_transform(check: _Values, transform: Transform, path: str) -> None:
    """Check that an origin or tip evaluates."""
    for key in ('xyz', 'rpy'):
        for k, expr in enumerate(getattr(transform, key)):
            check.number(expr, f'{path}.{key}[{k}]')


def _check_rigid(check: _Values, link: RigidLink, path: str, strict: bool) -> str:
    """Check a rigid link's mass, COM and inertia; return a warning or ''."""
    mass = check.bounded(link.mass, f'{path}.mass')
    for k, expr in enumerate(link.com):
        check.number(expr, f'{path}.com[{k}]')
    inertia_path = f'{path}.inertia'
    exprs = [getattr(link.inertia, key) for key in _INERTIA_KEYS]
    values = {key: check.number(expr, f'{inertia_path}.{key}')
              for key, expr in zip(_INERTIA_KEYS, exprs)}
    return check_inertia(values, mass, inertia_path, strict,
                         check.context(exprs + [link.mass]))


def check_inertia(values: Mapping[str, float], mass: float, path: str,
                  strict: bool = False, context: str = DEFAULTS) -> str:
    """
    Check that an inertia (``ixx`` ... ``iyz``) is positive semi-definite; return a warning.

    A tensor that breaks the triangle inequality (each principal moment at most the sum
    of the other two), as a body lumped for planar motion (only ``izz``) does, is
    accepted with a warning line (returned; '' if none), or refused when ``strict``.
    """
    scale = max(abs(v) for v in values.values())
    if mass == 0.0:
        if scale > PSD_TOLERANCE:
            raise DescriptionError(path, 'a massless link must have zero inertia')
        return ''
    if scale == 0.0:
        return ''
    matrix = np.array([[values['ixx'], values['ixy'], values['ixz']],
                       [values['ixy'], values['iyy'], values['iyz']],
                       [values['ixz'], values['iyz'], values['izz']]]) / scale
    try:
        moments = np.linalg.eigvalsh(matrix)
    except np.linalg.LinAlgError:
        raise DescriptionError(path, f'has no principal moments {context} (the entries '
                                     'are too far apart in size)') from None
    shown = ', '.join(f'{m * scale:.6g}' for m in moments)
    if moments[0] < -PSD_TOLERANCE:
        raise DescriptionError(path, 'must be positive semi-definite, principal moments '
                                     f'are {shown} {context}')
    total = float(np.sum(moments))
    largest = float(moments[-1])
    if largest <= total - largest + TRIANGLE_TOLERANCE:
        return ''
    reason = ('violates the triangle inequality (each principal moment at most the sum of '
              f'the other two): principal moments are {shown} {context}')
    if strict:
        raise DescriptionError(path, f'{reason} (strict_inertia: true)')
    return (f'{path}: {reason}; accepted as a body lumped for planar motion '
            '(strict_inertia: true refuses it)')


def _check_flexible(check: _Values, link: FlexibleLink, path: str) -> None:
    """Check a beam's data, damping ratios and mode family."""
    for key in ('length', 'mass_per_length', 'flexural_rigidity'):
        check.bounded(getattr(link, key), f'{path}.{key}', positive=True)
    one = len(set(link.damping_ratio)) <= 1     # given as one scalar for every mode
    for k, ratio in enumerate(link.damping_ratio):
        check.bounded(ratio, f'{path}.damping_ratio' if one else
                      f'{path}.damping_ratio[{k}]')
    shape = link.shape
    if isinstance(shape, Polynomial):
        for k, row in enumerate(shape.coefficients):
            row_path = f'{path}.shape.polynomial[{k}]'
            numbers = [check.number(c, f'{row_path}[{n}]') for n, c in enumerate(row)]
            if all(value == 0.0 for value in numbers):
                raise DescriptionError(row_path, 'all coefficients are zero '
                                                 f'{check.context(row)}')
    elif isinstance(shape, ClampedMass):
        for key in ('tip_mass', 'tip_inertia'):
            expr = getattr(shape, key)
            if expr is not None:
                check.bounded(expr, f'{path}.shape.clamped_mass.{key}')
