r"""
Describe a system of two serially connected arms as frozen, validated dataclasses.

A *system* is a large arm (L) carrying a small arm (S) on its tip.  The YAML contract
is ``shared/spec/system-description.md``; :func:`load_system` turns a parsed document
into these classes and refuses bad input with a :class:`DescriptionError` (a
``ValueError``) whose message starts with the path of the offending field, e.g.
``small_arm.joints[2].link.inertia.ixx: must be a number or parameter name, got 'foo'``.

Every scalar is a symengine expression built by :mod:`serialdyn_ros.core.expressions`
(never by ``eval``/``sympify``), so parameter names stay symbolic in the derived model.

==================  =========  ==================================================
Symbol              Shape      Meaning
==================  =========  ==================================================
``origin``          4x4        previous link frame -> joint frame (URDF xyz/rpy)
``axis``            3          unit joint axis in the joint frame
``mass``            scalar     rigid link mass
``com``             3          centre of mass in the link frame
``inertia``         3x3        inertia tensor about the COM, link axes
``tip``             4x4        last link frame -> mount frame of the arm
``gravity``         3          gravity acceleration in the world (large-arm base)
==================  =========  ==================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
import itertools
import keyword
import math
import os
import re
from types import MappingProxyType
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import symengine as se
import yaml

Expr = se.Basic
Vector3 = Tuple[Expr, Expr, Expr]

ZERO = se.Integer(0)
ONE = se.Integer(1)


class DescriptionError(ValueError):
    """Report a bad system description; the message starts with the field path."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f'{path}: {reason}' if path else reason)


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


ModeShape = Union[ClampedFree, Polynomial]


@dataclass(frozen=True)
class FlexibleLink:
    """Describe an Euler-Bernoulli beam along +x of the link frame (assumed modes)."""

    name: str
    length: Expr
    mass_per_length: Expr
    flexural_rigidity: Expr
    bending: str = 'y'
    modes: int = 1
    shape: ModeShape = field(default_factory=ClampedFree)
    tip_rotation: bool = True
    mode_names: Tuple[str, ...] = ()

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
    """Describe one joint and the link it moves."""

    name: str
    type: str
    axis: Vector3
    origin: Transform
    link: Link


@dataclass(frozen=True)
class Arm:
    """Describe a serial chain, base to tip, and its mount frame."""

    name: str
    joints: Tuple[Joint, ...]
    tip: Transform = field(default_factory=Transform)

    @property
    def joint_names(self) -> Tuple[str, ...]:
        """Return the joint coordinate names in order."""
        return tuple(j.name for j in self.joints)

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
    """Describe a large arm carrying a small arm, with gravity and parameter defaults."""

    name: str
    gravity: Vector3
    parameters: Mapping[str, float]
    large_arm: Arm
    small_arm: Arm
    source: Optional[str] = None

    def __post_init__(self) -> None:
        """Freeze the parameter mapping."""
        object.__setattr__(self, 'parameters', MappingProxyType(dict(self.parameters)))

    @property
    def coordinate_names(self) -> Tuple[str, ...]:
        """Return all coordinates: large joints, large modes, small joints (and modes)."""
        return self.large_arm.coordinate_names + self.small_arm.coordinate_names
