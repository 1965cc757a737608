"""
Validate the ``link`` section of a joint: a rigid body, or an assumed-modes beam.

A rigid link has ``mass``, ``com`` and ``inertia`` (about the COM, link axes); a flexible
link a ``flexible:`` mapping (beam data, ``modes``, ``shape``, ``tip_rotation``,
``mode_names``, ``damping_ratio``, ``geometric_stiffening``).  Values are parsed here and
checked on the built system (:func:`~.schema.check_values`).
"""

from __future__ import annotations

from typing import Any, Dict, Mapping, Tuple

from .errors import describe_value, DescriptionError
from .fields import check_keys, mapping, optional_scalar, Registry, required_scalar, \
    scalar, text, vector3
from .schema import (ClampedFree, ClampedMass, Expr, FlexibleLink, Inertia, Link, ModeShape,
                     Polynomial, RigidLink, ZERO)

MAX_MODES = 10
MAX_POLYNOMIAL_TERMS = 16
BENDING_DIRECTIONS = ('y', 'z')

_LINK_KEYS = ('name', 'mass', 'com', 'inertia', 'flexible')
_RIGID_KEYS = ('mass', 'com', 'inertia')
_INERTIA_KEYS = ('ixx', 'iyy', 'izz', 'ixy', 'ixz', 'iyz')
_FLEXIBLE_KEYS = ('length', 'mass_per_length', 'flexural_rigidity', 'bending', 'modes',
                  'shape', 'tip_rotation', 'mode_names', 'damping_ratio',
                  'geometric_stiffening')
_SHAPE_KEYS = ('polynomial', 'clamped_mass')
_CLAMPED_MASS_KEYS = ('tip_mass', 'tip_inertia')


def link_from(doc: Any, parameters: Mapping[str, float], path: str,
              registry: Registry) -> Link:
    """Build a rigid or flexible link."""
    mapping(doc, path)
    check_keys(doc, _LINK_KEYS, path)
    if 'name' not in doc:
        raise DescriptionError(f'{path}.name', 'is required')
    name = text(doc['name'], f'{path}.name')
    registry.link(name, f'{path}.name')
    if 'flexible' in doc:
        both = [key for key in _RIGID_KEYS if key in doc]
        if both:
            raise DescriptionError(path, "give either 'flexible' or mass/com/inertia, "
                                         f"not both (found {', '.join(both)})")
        return _flexible(doc['flexible'], name, parameters, path, registry)
    return _rigid(doc, name, parameters, path)


def _rigid(doc: Mapping[Any, Any], name: str, parameters: Mapping[str, float],
           path: str) -> RigidLink:
    """Build a rigid link (its mass and inertia are checked with the other values)."""
    mass = scalar(doc['mass'], parameters, f'{path}.mass') if 'mass' in doc else ZERO
    com = vector3(doc['com'], parameters, f'{path}.com') if 'com' in doc \
        else (ZERO, ZERO, ZERO)
    entries: Dict[str, Expr] = {}
    inertia_path = f'{path}.inertia'
    if 'inertia' in doc:
        inertia_doc = mapping(doc['inertia'], inertia_path,
                              'a mapping of ixx, iyy, izz, ixy, ixz, iyz')
        check_keys(inertia_doc, _INERTIA_KEYS, inertia_path)
        entries = {key: scalar(inertia_doc[key], parameters, f'{inertia_path}.{key}')
                   for key in _INERTIA_KEYS if key in inertia_doc}
    inertia = Inertia(**entries)
    return RigidLink(name=name, mass=mass, com=com, inertia=inertia)


def _flexible(doc: Any, name: str, parameters: Mapping[str, float], link_path: str,
              registry: Registry) -> FlexibleLink:
    """Build a flexible (assumed-modes) link and register its modal coordinates."""
    path = f'{link_path}.flexible'
    mapping(doc, path)
    check_keys(doc, _FLEXIBLE_KEYS, path)
    length = required_scalar(doc, 'length', parameters, path)
    mass_per_length = required_scalar(doc, 'mass_per_length', parameters, path)
    rigidity = required_scalar(doc, 'flexural_rigidity', parameters, path)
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
            raise DescriptionError(key_path, f'must be a scalar or a list of {modes} scalar(s), '
                                             f'one per mode, got {describe_value(value)}')
        items = [(item, f'{key_path}[{k}]') for k, item in enumerate(value)]
    else:
        items = [(value, key_path)] * modes
    return tuple(scalar(item, parameters, item_path) for item, item_path in items)


def _shape(value: Any, modes: int, parameters: Mapping[str, float],
           path: str) -> ModeShape:
    """Parse ``clamped_free``, ``{polynomial: [[c2, ...], ...]}`` or ``{clamped_mass: ...}``."""
    if value == 'clamped_free' and isinstance(value, str):
        return ClampedFree()
    if not isinstance(value, Mapping):
        raise DescriptionError(path, "must be 'clamped_free', {polynomial: [[c2, c3, "
                                     '...], ...]} or {clamped_mass: {tip_mass: m, '
                                     f'tip_inertia: J}}}}, got {describe_value(value)}')
    check_keys(value, _SHAPE_KEYS, path)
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
        coefficients.append(tuple(scalar(c, parameters, f'{row_path}[{n}]')
                                  for n, c in enumerate(row)))
    return Polynomial(coefficients=tuple(coefficients))


def _clamped_mass(value: Any, parameters: Mapping[str, float], path: str) -> ClampedMass:
    """Parse ``{tip_mass: m, tip_inertia: J}``; an omitted entry defaults from the small arm."""
    if value is None:
        value = {}
    mapping(value, path, 'a mapping {tip_mass: m, tip_inertia: J}')
    check_keys(value, _CLAMPED_MASS_KEYS, path)
    entries = {key: optional_scalar(value, key, parameters, path) if value.get(key) is not None
               else None for key in _CLAMPED_MASS_KEYS}
    return ClampedMass(**entries)
