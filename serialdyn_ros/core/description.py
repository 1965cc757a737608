r"""
Describe a system of two serially connected arms as frozen, validated dataclasses.

A *system* is a large arm (L) carrying a small arm (S) on its tip.  The YAML contract
is ``shared/spec/system-description.md``; :func:`read_document` reads YAML (a file or
text) within resource limits, :func:`system_from_document` turns the parsed document
into these classes (:func:`load_system` does both) and refuses bad input with a
:class:`DescriptionError` (a ``ValueError``) whose message starts with the path of the
offending field, e.g.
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
    damping_ratio: Tuple[Expr, ...] = ()    # one per mode; the loader fills in zeros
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
    """Describe a large arm carrying a small arm, with gravity and parameter defaults."""

    name: str
    gravity: Vector3
    parameters: Mapping[str, float]
    large_arm: Arm
    small_arm: Arm
    source: Optional[str] = None
    strict_inertia: bool = False
    warnings: Tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        """Freeze the parameter mapping."""
        object.__setattr__(self, 'parameters', MappingProxyType(dict(self.parameters)))

    @property
    def coordinate_names(self) -> Tuple[str, ...]:
        """Return all coordinates: large joints, large modes, small joints (and modes)."""
        return self.large_arm.coordinate_names + self.small_arm.coordinate_names


# --------------------------------------------------------------------------------------
# Reading and validating YAML documents
# --------------------------------------------------------------------------------------

MAX_DOCUMENT_BYTES = 1 << 20
MAX_DOCUMENT_NODES = 100_000
MAX_DOCUMENT_DEPTH = 64
MAX_MODES = 10
MAX_POLYNOMIAL_TERMS = 16
AXIS_TOLERANCE = 1e-6
PSD_TOLERANCE = 1e-12
TRIANGLE_TOLERANCE = 1e-9
JOINT_TYPES = ('revolute', 'prismatic', 'fixed')
BENDING_DIRECTIONS = ('y', 'z')
RESERVED_NAMES = frozenset({'pi', 'sqrt', 'sin', 'cos'})
VELOCITY_SUFFIXES = ('_dot', '_ddot')

_IDENTIFIER = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
_SYSTEM_KEYS = ('name', 'gravity', 'parameters', 'large_arm', 'small_arm', 'strict_inertia')
_ARM_KEYS = ('name', 'joints', 'tip')
_JOINT_KEYS = ('name', 'type', 'axis', 'origin', 'link', 'armature', 'friction')
_FRICTION_KEYS = ('viscous',)
_TRANSFORM_KEYS = ('xyz', 'rpy')
_LINK_KEYS = ('name', 'mass', 'com', 'inertia', 'flexible')
_RIGID_KEYS = ('mass', 'com', 'inertia')
_INERTIA_KEYS = ('ixx', 'iyy', 'izz', 'ixy', 'ixz', 'iyz')
_FLEXIBLE_KEYS = ('length', 'mass_per_length', 'flexural_rigidity', 'bending', 'modes',
                  'shape', 'tip_rotation', 'mode_names', 'damping_ratio',
                  'geometric_stiffening')
_SHAPE_KEYS = ('polynomial', 'clamped_mass')
_CLAMPED_MASS_KEYS = ('tip_mass', 'tip_inertia')

Source = Union[str, 'os.PathLike[str]']


def read_document(source: Source, *, what: str = 'system') -> Dict[Any, Any]:
    """
    Read a YAML mapping from a file path or from YAML text, within resource limits.

    ``source`` is a path (``str`` or path-like) to an existing file, or YAML text: a
    ``str`` that contains a newline or ``':'`` and is not an existing path.  The text
    is at most :data:`MAX_DOCUMENT_BYTES`; it is loaded with ``yaml.SafeLoader`` (as
    ``yaml.safe_load`` does, counting nodes while composing) and the loaded object is
    walked with a budget of :data:`MAX_DOCUMENT_NODES` nodes (shared
    YAML aliases count each time they are reached, which defuses alias bombs) and a
    nesting depth of at most :data:`MAX_DOCUMENT_DEPTH`.  ``what`` names the document
    in error messages.  Every failure raises :class:`DescriptionError`.
    """
    text, path = _source_text(source)
    return _parse_document(text, path, what)


def load_system(source: Source) -> System:
    """Read a system description (file path or YAML text) and validate it."""
    text, path = _source_text(source)
    return system_from_document(_parse_document(text, path, 'system'), source=path)


def system_from_document(doc: Mapping[Any, Any], source: Optional[str] = None) -> System:
    """
    Validate a loaded system document and build the :class:`System`.

    Every scalar may use the names declared under ``parameters``; numeric checks
    (unit axes, non-negative masses, physical inertias, positive beam data) use the
    parameter defaults.  Raise :class:`DescriptionError` with the field path on any
    problem, including unknown keys and duplicate names.
    """
    if not isinstance(doc, Mapping):
        raise DescriptionError('', 'a system description must be a mapping, '
                                   f'got {describe_value(doc)}')
    from .urdf import expand_urdf_arms  # lazy: urdf.py imports this module
    doc = expand_urdf_arms(doc, os.path.dirname(os.path.abspath(source)) if source else None)
    _check_keys(doc, _SYSTEM_KEYS, '')
    name = _text(doc.get('name', 'system'), 'name')
    parameters = _parameters(doc.get('parameters'), 'parameters')
    for key in ('gravity', 'large_arm', 'small_arm'):
        if key not in doc:
            raise DescriptionError(key, 'is required')
    gravity = _vector3(doc['gravity'], parameters, 'gravity')
    strict = doc.get('strict_inertia', False)
    if not isinstance(strict, bool):
        raise DescriptionError('strict_inertia', 'must be true or false, '
                                                 f'got {describe_value(strict)}')
    registry = _Registry(parameters, strict)
    large_arm = _arm(doc['large_arm'], parameters, 'large_arm', registry)
    small_arm = _arm(doc['small_arm'], parameters, 'small_arm', registry)
    system = System(name=name, gravity=gravity, parameters=parameters,
                    large_arm=large_arm, small_arm=small_arm, source=source,
                    strict_inertia=strict, warnings=tuple(registry.warnings))
    return system


def arm_from_document(doc: Mapping[Any, Any], parameters: Mapping[str, float],
                      path: str) -> Arm:
    """
    Validate one arm mapping and build the :class:`Arm`.

    ``parameters`` maps the allowed parameter names to their default values and
    ``path`` prefixes error messages (``'small_arm'``).  Names are checked for
    uniqueness within this arm only; :func:`system_from_document` checks the system.
    """
    checked = _parameters(parameters, 'parameters')
    return _arm(doc, checked, path, _Registry(checked))


# -- sources -----------------------------------------------------------------------------


def _source_text(source: Any) -> Tuple[str, Optional[str]]:
    """Return ``(text, path)``; ``path`` is None when ``source`` is YAML text."""
    if isinstance(source, os.PathLike):
        path = os.fsdecode(os.fspath(source))
    elif isinstance(source, str):
        if ('\n' in source or ':' in source) and not _is_file(source):
            if len(source) > MAX_DOCUMENT_BYTES or \
                    len(source.encode('utf-8', 'surrogatepass')) > MAX_DOCUMENT_BYTES:
                raise DescriptionError('', 'the YAML text is larger than '
                                           f'{MAX_DOCUMENT_BYTES} bytes')
            return source, None
        path = source
    else:
        raise DescriptionError('', 'expected a file path or YAML text, '
                                   f'got {describe_value(source)}')
    try:
        with open(path, 'rb') as stream:
            data = stream.read(MAX_DOCUMENT_BYTES + 1)
    except OSError as error:
        reason = error.strerror or str(error)
        raise DescriptionError('', f'cannot read {path!r}: {reason}') from None
    except ValueError as error:
        raise DescriptionError('', f'cannot read {path!r}: {error}') from None
    if len(data) > MAX_DOCUMENT_BYTES:
        raise DescriptionError('', f'cannot read {path!r}: the file is larger than '
                                   f'{MAX_DOCUMENT_BYTES} bytes')
    try:
        text = data.decode('utf-8-sig')
    except UnicodeDecodeError as error:
        raise DescriptionError('', f'cannot read {path!r}: not UTF-8 text '
                                   f'({error.reason} at byte {error.start})') from None
    return text, path


def _is_file(text: str) -> bool:
    """Return True if ``text`` names an existing file."""
    try:
        return os.path.isfile(text)
    except (OSError, ValueError):
        return False


def _parse_document(text: str, path: Optional[str], what: str) -> Dict[Any, Any]:
    """Load YAML text with the safe loader and check it is a bounded mapping."""
    where = f' in {path!r}' if path else ''
    loader = None
    try:
        loader = _BoundedSafeLoader(text, where)
        doc = loader.get_single_data()
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        problem = error.problem or error.context or 'syntax error'
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        raise DescriptionError('', f'invalid YAML{where}{at}: {problem}') from None
    except DescriptionError:
        raise
    except yaml.YAMLError as error:
        detail = ' '.join(str(error).split())
        raise DescriptionError('', f'invalid YAML{where}: {detail}') from None
    except RecursionError:
        raise DescriptionError('', f'invalid YAML{where}: nested too deeply') from None
    except (ValueError, TypeError, OverflowError) as error:
        raise DescriptionError('', f'invalid YAML{where}: {error}') from None
    finally:
        if loader is not None:
            loader.dispose()
    if doc is None:
        raise DescriptionError('', f'the {what} description{where} is empty')
    if not isinstance(doc, dict):
        raise DescriptionError('', f'the {what} description{where} must be a mapping, '
                                   f'got {describe_value(doc)}')
    _check_budget(doc, where)
    return doc


_END = object()


class _BoundedSafeLoader(yaml.SafeLoader):
    """
    Load exactly like ``yaml.safe_load``, but stop early on too many or too deep nodes.

    Counting while composing bounds the parse time of a large document (the pure
    Python parser needs seconds per megabyte) and avoids deep recursion; aliases are
    counted once here and once per use by :func:`_check_budget`.
    """

    def __init__(self, text: str, where: str) -> None:
        super().__init__(text)
        self.where = where
        self.node_count = 0
        self.depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        """Compose one node within the node and depth budgets."""
        self.node_count += 1
        if self.node_count > MAX_DOCUMENT_NODES:
            raise _too_many_nodes(self.where)
        if self.depth >= MAX_DOCUMENT_DEPTH:
            raise _too_deep(self.where)
        self.depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def _too_many_nodes(where: str) -> DescriptionError:
    """Return the error for a document over the node budget."""
    return DescriptionError('', f'the document{where} has more than {MAX_DOCUMENT_NODES} '
                                'nodes (YAML aliases count every time they are used)')


def _too_deep(where: str) -> DescriptionError:
    """Return the error for a document nested too deeply."""
    return DescriptionError('', f'the document{where} is nested more than '
                                f'{MAX_DOCUMENT_DEPTH} levels deep')


def _check_budget(doc: Any, where: str) -> None:
    """Walk the loaded object, refusing too many nodes or too deep nesting."""
    count = 0
    stack: List[Iterator[Any]] = [iter((doc,))]
    while stack:
        node = next(stack[-1], _END)
        if node is _END:
            stack.pop()
            continue
        count += 1
        if count > MAX_DOCUMENT_NODES:
            raise _too_many_nodes(where)
        if len(stack) > MAX_DOCUMENT_DEPTH:
            raise _too_deep(where)
        if isinstance(node, dict):
            children: Iterator[Any] = itertools.chain.from_iterable(node.items())
        elif isinstance(node, (list, tuple)):
            children = iter(node)
        else:
            continue
        stack.append(children)



# -- small validators ----------------------------------------------------------------


def _expressions() -> Any:
    """Return the expressions module (imported lazily: it imports this module)."""
    from . import expressions
    return expressions


def describe_value(value: Any) -> str:
    """Return a short description of a wrongly typed value, for error messages."""
    if value is None:
        return 'nothing (null)'
    text = repr(value)
    if len(text) > 40:
        text = text[:37] + '...'
    return f'{type(value).__name__} {text}'


def _join(path: str, key: Any) -> str:
    """Return the path of a mapping entry."""
    return f'{path}.{key}' if path else str(key)


def _check_keys(doc: Mapping[Any, Any], allowed: Sequence[str], path: str) -> None:
    """Refuse keys outside ``allowed`` so that typos do not pass silently."""
    for key in doc:
        if not isinstance(key, str) or key not in allowed:
            raise DescriptionError(path, f'unknown key {key!r} '
                                         f"(allowed: {', '.join(allowed)})")


def _mapping(value: Any, path: str, what: str = 'a mapping') -> Mapping[Any, Any]:
    """Return ``value`` if it is a mapping."""
    if not isinstance(value, Mapping):
        raise DescriptionError(path, f'must be {what}, got {describe_value(value)}')
    return value


def _text(value: Any, path: str) -> str:
    """Return a non-empty string."""
    if not isinstance(value, str) or not value.strip():
        raise DescriptionError(path, f'must be a non-empty string, got {describe_value(value)}')
    return value


def _identifier(value: Any, path: str) -> str:
    """Return an identifier usable as a symbol name."""
    if not isinstance(value, str) or not _IDENTIFIER.fullmatch(value):
        raise DescriptionError(path, 'must be an identifier ([A-Za-z_][A-Za-z0-9_]*), '
                                     f'got {describe_value(value)}')
    if keyword.iskeyword(value):
        raise DescriptionError(path, f'{value!r} is a Python keyword')
    if value in RESERVED_NAMES:
        raise DescriptionError(path, f'{value!r} is reserved (pi, sqrt, sin, cos)')
    return value


def _parameters(value: Any, path: str) -> Dict[str, float]:
    """Validate the parameter defaults: identifier -> finite number."""
    if value is None:
        return {}
    _mapping(value, path, 'a mapping of parameter name -> number')
    result: Dict[str, float] = {}
    for key, number in value.items():
        key_path = _join(path, key)
        _identifier(key, key_path)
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


def _scalar(value: Any, parameters: Mapping[str, float], path: str) -> Expr:
    """Parse a scalar and check it evaluates finitely at the parameter defaults."""
    expr = _expressions().parse_scalar(value, parameters.keys(), path)
    _default(expr, parameters, path)
    return expr


def _default(expr: Expr, parameters: Mapping[str, float], path: str) -> float:
    """Return the value of ``expr`` at the parameter defaults."""
    try:
        return _expressions().evaluate(expr, parameters, path)
    except DescriptionError as error:
        raise DescriptionError(path, f'{error.reason} with the default parameters') \
            from None


def _vector3(value: Any, parameters: Mapping[str, float], path: str) -> Vector3:
    """Parse a list of exactly three scalars."""
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise DescriptionError(path, f'must be a list of 3 scalars, got {describe_value(value)}')
    x, y, z = (_scalar(item, parameters, f'{path}[{k}]') for k, item in enumerate(value))
    return (x, y, z)


def _transform(value: Any, parameters: Mapping[str, float], path: str) -> Transform:
    """Parse ``{xyz: [..], rpy: [..]}``; omitted entries are zero."""
    _mapping(value, path, 'a mapping with xyz and/or rpy')
    _check_keys(value, _TRANSFORM_KEYS, path)
    xyz = _vector3(value['xyz'], parameters, f'{path}.xyz') if 'xyz' in value \
        else (ZERO, ZERO, ZERO)
    rpy = _vector3(value['rpy'], parameters, f'{path}.rpy') if 'rpy' in value \
        else (ZERO, ZERO, ZERO)
    return Transform(xyz=xyz, rpy=rpy)


class _Registry:
    """Track coordinate and link names with their paths to refuse duplicates."""

    def __init__(self, parameters: Mapping[str, float], strict_inertia: bool = False) -> None:
        self.parameters = parameters
        self.strict_inertia = strict_inertia
        self.warnings: List[str] = []
        self.seen: Dict[str, Dict[str, str]] = {'coordinate': {}, 'link': {},
                                                'fixed joint': {}}

    def coordinate(self, name: Any, path: str, note: str = '') -> None:
        """Register a joint or modal coordinate name; ``note`` marks derived names."""
        try:
            _identifier(name, path)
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
        _text(name, path)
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


# -- arms, joints, links ---------------------------------------------------------------


def _arm(doc: Any, parameters: Mapping[str, float], path: str,
         registry: _Registry) -> Arm:
    """Build an arm, registering its names."""
    _mapping(doc, path)
    _check_keys(doc, _ARM_KEYS, path)
    name = _text(doc.get('name', path or 'arm'), _join(path, 'name'))
    if 'joints' not in doc:
        raise DescriptionError(_join(path, 'joints'), 'is required')
    joints_doc = doc['joints']
    joints_path = _join(path, 'joints')
    if not isinstance(joints_doc, (list, tuple)):
        raise DescriptionError(joints_path, 'must be a list of joints, '
                                            f'got {describe_value(joints_doc)}')
    if not joints_doc:
        raise DescriptionError(joints_path, 'must list at least one joint')
    joints = tuple(_joint(item, parameters, f'{joints_path}[{k}]', registry)
                   for k, item in enumerate(joints_doc))
    if all(joint.is_fixed for joint in joints):
        raise DescriptionError(joints_path, 'must list at least one joint that is not fixed')
    tip = _transform(doc['tip'], parameters, _join(path, 'tip')) if 'tip' in doc \
        else Transform()
    return Arm(name=name, joints=joints, tip=tip)


def _joint(doc: Any, parameters: Mapping[str, float], path: str,
           registry: _Registry) -> Joint:
    """Build one joint and its link."""
    _mapping(doc, path)
    _check_keys(doc, _JOINT_KEYS, path)
    for key in ('name', 'type'):
        if key not in doc:
            raise DescriptionError(f'{path}.{key}', 'is required')
    joint_type = doc['type']
    if not isinstance(joint_type, str) or joint_type not in JOINT_TYPES:
        raise DescriptionError(f'{path}.type', "must be 'revolute', 'prismatic' or "
                                               f"'fixed', got {describe_value(joint_type)}")
    name = doc['name']
    fixed = joint_type == 'fixed'
    if fixed:
        for key in ('axis', 'armature', 'friction'):
            if key in doc:
                raise DescriptionError(f'{path}.{key}', 'a fixed joint has no coordinate, '
                                                        f'so no {key}')
        registry.fixed_joint(name, f'{path}.name')
        axis = None
    else:
        if 'axis' not in doc:
            raise DescriptionError(f'{path}.axis', 'is required')
        registry.coordinate(name, f'{path}.name')
        axis = _axis(doc['axis'], parameters, f'{path}.axis')
    origin = _transform(doc['origin'], parameters, f'{path}.origin') if 'origin' in doc \
        else Transform()
    if 'link' in doc:
        link = _link(doc['link'], parameters, f'{path}.link', registry)
    else:
        link = RigidLink(name=f'{name}_link')
        registry.link(link.name, f'{path}.name', ' (default link name)')
    if fixed and isinstance(link, FlexibleLink):
        raise DescriptionError(f'{path}.link.flexible', 'a fixed joint carries a rigid link '
                                                        '(a flexible link needs a joint '
                                                        'that drives it)')
    armature = _nonnegative(doc, 'armature', parameters, path)
    viscous = ZERO
    if 'friction' in doc:
        friction_path = f'{path}.friction'
        friction = _mapping(doc['friction'], friction_path, 'a mapping {viscous: b}')
        _check_keys(friction, _FRICTION_KEYS, friction_path)
        viscous = _nonnegative(friction, 'viscous', parameters, friction_path)
    return Joint(name=name, type=joint_type, axis=axis, origin=origin, link=link,
                 armature=armature, viscous_friction=viscous)


def _axis(value: Any, parameters: Mapping[str, float], path: str) -> Vector3:
    """Parse a constant unit axis; it is not normalised silently."""
    axis = _vector3(value, parameters, path)
    for k, component in enumerate(axis):
        names = _expressions().free_names(component)
        if names:
            raise DescriptionError(f'{path}[{k}]', 'an axis must be constant, not depend '
                                                   f"on parameters ({', '.join(sorted(names))})")
    numbers = [_default(c, {}, path) for c in axis]
    norm = math.sqrt(sum(c * c for c in numbers))
    if norm == 0.0:
        raise DescriptionError(path, 'must not be the zero vector')
    if abs(norm - 1.0) > AXIS_TOLERANCE:
        raise DescriptionError(path, f'must be a unit vector, got length {norm:.9g}')
    return axis


def _link(doc: Any, parameters: Mapping[str, float], path: str,
          registry: _Registry) -> Link:
    """Build a rigid or flexible link."""
    _mapping(doc, path)
    _check_keys(doc, _LINK_KEYS, path)
    if 'name' not in doc:
        raise DescriptionError(f'{path}.name', 'is required')
    name = _text(doc['name'], f'{path}.name')
    registry.link(name, f'{path}.name')
    if 'flexible' in doc:
        both = [key for key in _RIGID_KEYS if key in doc]
        if both:
            raise DescriptionError(path, "give either 'flexible' or mass/com/inertia, "
                                         f"not both (found {', '.join(both)})")
        return _flexible(doc['flexible'], name, parameters, path, registry)
    return _rigid(doc, name, parameters, path, registry)


def _rigid(doc: Mapping[Any, Any], name: str, parameters: Mapping[str, float],
           path: str, registry: _Registry) -> RigidLink:
    """Build a rigid link and check its mass and inertia at the defaults."""
    mass = _scalar(doc['mass'], parameters, f'{path}.mass') if 'mass' in doc else ZERO
    com = _vector3(doc['com'], parameters, f'{path}.com') if 'com' in doc \
        else (ZERO, ZERO, ZERO)
    entries: Dict[str, Expr] = {}
    inertia_path = f'{path}.inertia'
    if 'inertia' in doc:
        inertia_doc = _mapping(doc['inertia'], inertia_path,
                               'a mapping of ixx, iyy, izz, ixy, ixz, iyz')
        _check_keys(inertia_doc, _INERTIA_KEYS, inertia_path)
        entries = {key: _scalar(inertia_doc[key], parameters, f'{inertia_path}.{key}')
                   for key in _INERTIA_KEYS if key in inertia_doc}
    inertia = Inertia(**entries)
    mass_value = _default(mass, parameters, f'{path}.mass')
    if mass_value < 0.0:
        raise DescriptionError(f'{path}.mass', f'must be >= 0, got {mass_value:.9g} '
                                               'with the default parameters')
    values = {key: _default(getattr(inertia, key), parameters, f'{inertia_path}.{key}')
              for key in _INERTIA_KEYS}
    warning = _check_inertia(values, mass_value, inertia_path, registry.strict_inertia)
    if warning:
        registry.warnings.append(warning)
    return RigidLink(name=name, mass=mass, com=com, inertia=inertia)


def _check_inertia(values: Mapping[str, float], mass: float, path: str,
                   strict: bool = False, context: str = 'with the default parameters') -> str:
    """
    Check that an inertia is positive semi-definite; return a warning or ''.

    A tensor that breaks the triangle inequality (a body lumped for planar motion) is
    accepted with a warning, or refused when ``strict`` (``strict_inertia: true``).
    """
    scale = max(abs(v) for v in values.values())
    if mass == 0.0:
        if scale > PSD_TOLERANCE:
            raise DescriptionError(path, 'a massless link must have zero inertia')
        return ''
    if scale == 0.0:
        return 
    matrix = np.array([[values['ixx'], values['ixy'], values['ixz']],
                       [values['ixy'], values['iyy'], values['iyz']],
                       [values['ixz'], values['iyz'], values['izz']]]) / scale
    moments = np.linalg.eigvalsh(matrix)
    if moments[0] < -PSD_TOLERANCE:
        shown = ', '.join(f'{m * scale:.6g}' for m in moments)
        raise DescriptionError(path, 'must be positive semi-definite, principal moments '
                                     f'are {shown} {context}')
    total = float(np.sum(moments))
    largest = float(moments[-1])
    if largest <= total - largest + TRIANGLE_TOLERANCE:
        return ''
    shown = ', '.join(f'{m * scale:.6g}' for m in moments)
    reason = ('violates the triangle inequality (each principal moment at most the sum of '
              f'the other two): principal moments are {shown} {context}')
    if strict:
        raise DescriptionError(path, f'{reason} (strict_inertia: true)')
    return (f'{path}: {reason}; accepted as a body lumped for planar motion '
            '(strict_inertia: true refuses it)')


def _nonnegative(doc: Mapping[Any, Any], key: str, parameters: Mapping[str, float],
                 path: str) -> Expr:
    """Parse an optional scalar (default 0) that must be >= 0 at the defaults."""
    key_path = _join(path, key)
    if key not in doc:
        return ZERO
    expr = _scalar(doc[key], parameters, key_path)
    value = _default(expr, parameters, key_path)
    if not value >= 0.0:
        raise DescriptionError(key_path, f'must be >= 0, got {value:.9g} '
                                         'with the default parameters')
    return expr


def _positive(doc: Mapping[Any, Any], key: str, parameters: Mapping[str, float],
              path: str) -> Expr:
    """Parse a required scalar that must be positive at the defaults."""
    key_path = f'{path}.{key}'
    if key not in doc:
        raise DescriptionError(key_path, 'is required')
    expr = _scalar(doc[key], parameters, key_path)
    value = _default(expr, parameters, key_path)
    if not value > 0.0:
        raise DescriptionError(key_path, f'must be positive, got {value:.9g} '
                                         'with the default parameters')
    return expr


def _flexible(doc: Any, name: str, parameters: Mapping[str, float], link_path: str,
              registry: _Registry) -> FlexibleLink:
    """Build a flexible (assumed-modes) link and register its modal coordinates."""
    path = f'{link_path}.flexible'
    _mapping(doc, path)
    _check_keys(doc, _FLEXIBLE_KEYS, path)
    length = _positive(doc, 'length', parameters, path)
    mass_per_length = _positive(doc, 'mass_per_length', parameters, path)
    rigidity = _positive(doc, 'flexural_rigidity', parameters, path)
    bending = doc.get('bending', 'y')
    if not isinstance(bending, str) or bending not in BENDING_DIRECTIONS:
        raise DescriptionError(f'{path}.bending', "must be 'y' or 'z', "
                                                  f'got {describe_value(bending)}')
    modes = doc.get('modes', 1)
    if isinstance(modes, bool) or not isinstance(modes, int):
        raise DescriptionError(f'{path}.modes', f'must be an integer, got {describe_value(modes)}')
    if not 1 <= modes <= MAX_MODES:
        raise DescriptionError(f'{path}.modes', f'must be between 1 and {MAX_MODES}, '
                                                f'got {modes}')
    shape = _shape(doc.get('shape', 'clamped_free'), modes, parameters, f'{path}.shape')
    tip_rotation = doc.get('tip_rotation', True)
    if not isinstance(tip_rotation, bool):
        raise DescriptionError(f'{path}.tip_rotation', 'must be true or false, '
                                                       f'got {describe_value(tip_rotation)}')
    if 'mode_names' in doc:
        names_path = f'{path}.mode_names'
        mode_names = doc['mode_names']
        if not isinstance(mode_names, (list, tuple)) or len(mode_names) != modes:
            raise DescriptionError(names_path, f'must be a list of {modes} name(s), one '
                                               f'per mode, got {describe_value(mode_names)}')
        for k, mode_name in enumerate(mode_names):
            registry.coordinate(mode_name, f'{names_path}[{k}]')
        names = tuple(mode_names)
    else:
        names = tuple(f'{name}_mode{k}' for k in range(1, modes + 1))
        for mode_name in names:
            registry.coordinate(mode_name, f'{link_path}.name',
                                ' (default mode name; give mode_names)')
    damping = _damping_ratio(doc, modes, parameters, path)
    stiffening = doc.get('geometric_stiffening', False)
    if not isinstance(stiffening, bool):
        raise DescriptionError(f'{path}.geometric_stiffening', 'must be true or false, '
                                                               f'got {describe_value(stiffening)}')
    return FlexibleLink(name=name, length=length, mass_per_length=mass_per_length,
                        flexural_rigidity=rigidity, bending=bending, modes=modes,
                        shape=shape, tip_rotation=tip_rotation, mode_names=names,
                        damping_ratio=damping, geometric_stiffening=stiffening)


def _damping_ratio(doc: Mapping[Any, Any], modes: int, parameters: Mapping[str, float],
                   path: str) -> Tuple[Expr, ...]:
    """Parse ``damping_ratio``: one scalar for every mode, or a list of one per mode."""
    key_path = f'{path}.damping_ratio'
    if 'damping_ratio' not in doc:
        return (ZERO,) * modes
    value = doc['damping_ratio']
    if isinstance(value, (list, tuple)):
        if len(value) != modes:
            raise DescriptionError(key_path, f'must be a scalar or a list of {modes} '
                                             f'scalar(s), one per mode, got {describe_value(value)}')
        items = [(item, f'{key_path}[{k}]') for k, item in enumerate(value)]
    else:
        items = [(value, key_path)] * modes
    ratios = []
    for item, item_path in items:
        expr = _scalar(item, parameters, item_path)
        number = _default(expr, parameters, item_path)
        if not number >= 0.0:
            raise DescriptionError(item_path, f'must be >= 0, got {number:.9g} '
                                              'with the default parameters')
        ratios.append(expr)
    return tuple(ratios)


def _shape(value: Any, modes: int, parameters: Mapping[str, float],
           path: str) -> ModeShape:
    """Parse ``clamped_free``, ``{polynomial: [[c2, ...], ...]}`` or ``{clamped_mass: ...}``."""
    if value == 'clamped_free' and isinstance(value, str):
        return ClampedFree()
    if not isinstance(value, Mapping):
        raise DescriptionError(path, "must be 'clamped_free', {polynomial: [[c2, c3, "
                                     '...], ...]} or {clamped_mass: {tip_mass: m, '
                                     f'tip_inertia: J}}}}, got {describe_value(value)}')
    _check_keys(value, _SHAPE_KEYS, path)
    if len(value) != 1:
        raise DescriptionError(path, 'give one mode family (polynomial or clamped_mass)')
    if 'clamped_mass' in value:
        return _clamped_mass(value['clamped_mass'], parameters, f'{path}.clamped_mass')
    rows = value['polynomial']
    rows_path = f'{path}.polynomial'
    if not isinstance(rows, (list, tuple)) or len(rows) != modes:
        raise DescriptionError(rows_path, f'must be a list of {modes} coefficient '
                                          f'list(s), one per mode, got {describe_value(rows)}')
    coefficients = []
    for k, row in enumerate(rows):
        row_path = f'{rows_path}[{k}]'
        if not isinstance(row, (list, tuple)) or not row:
            raise DescriptionError(row_path, 'must be a non-empty list of coefficients '
                                             f'[c2, c3, ...], got {describe_value(row)}')
        if len(row) > MAX_POLYNOMIAL_TERMS:
            raise DescriptionError(row_path, f'has more than {MAX_POLYNOMIAL_TERMS} '
                                             'coefficients')
        terms = tuple(_scalar(c, parameters, f'{row_path}[{n}]') for n, c in enumerate(row))
        if all(_default(c, parameters, row_path) == 0.0 for c in terms):
            raise DescriptionError(row_path, 'all coefficients are zero with the default '
                                             'parameters')
        coefficients.append(terms)
    return Polynomial(coefficients=tuple(coefficients))


def _clamped_mass(value: Any, parameters: Mapping[str, float], path: str) -> ClampedMass:
    """Parse ``{tip_mass: m, tip_inertia: J}``; an omitted entry defaults from the small arm."""
    if value is None:
        value = {}
    _mapping(value, path, 'a mapping {tip_mass: m, tip_inertia: J}')
    _check_keys(value, _CLAMPED_MASS_KEYS, path)
    entries = {key: _nonnegative(value, key, parameters, path) if value.get(key) is not None
               else None for key in _CLAMPED_MASS_KEYS}
    return ClampedMass(**entries)
