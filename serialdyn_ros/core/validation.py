r"""
Validate a loaded system document and build its frozen dataclasses (pure: no file I/O).

:func:`validate_document` takes a document whose URDF arms are already expanded (see
:mod:`.loader`), checks its structure (known keys, types, unique names, constant unit
axes, expressions within the safe grammar of :mod:`.expressions`), builds the
:mod:`.schema` classes and checks their numbers at the parameter defaults
(:func:`~.schema.check_values`).  A problem raises :class:`~.errors.DescriptionError`
whose message starts with the path of the field, e.g.
``small_arm.joints[2].link.inertia.ixx: must be a number or parameter name, got 'foo'``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Optional

from .errors import describe_value, DescriptionError, join_path
from .expressions import evaluate, free_names
from .fields import check_keys, mapping, optional_scalar, parameters_from, Registry, \
    text, transform, vector3
from .links import link_from
from .schema import (Arm, check_arm_values, check_values, FlexibleLink,
                     frozen_parameters, Joint, RigidLink, System, Transform, Vector3, ZERO)

AXIS_TOLERANCE = 1e-6
JOINT_TYPES = ('revolute', 'prismatic', 'fixed')

_SYSTEM_KEYS = ('name', 'gravity', 'parameters', 'large_arm', 'small_arm', 'strict_inertia')
_ARM_KEYS = ('name', 'joints', 'tip')
_JOINT_KEYS = ('name', 'type', 'axis', 'origin', 'link', 'armature', 'friction')
_FRICTION_KEYS = ('viscous',)


def validate_document(doc: Mapping[Any, Any], source: Optional[str] = None) -> System:
    """
    Validate a loaded system document (URDF arms already expanded) and build the System.

    Pure: no file is read.  Every scalar may use the names declared under
    ``parameters``; the numeric checks (:func:`~.schema.check_values`: non-negative
    masses, physical inertias, positive beam data) use the parameter defaults, and their
    warnings end up in ``System.warnings``.  Raise :class:`DescriptionError` with the
    field path on any problem, including unknown keys and duplicate names.
    """
    if not isinstance(doc, Mapping):
        raise DescriptionError('', 'a system description must be a mapping, '
                                   f'got {describe_value(doc)}')
    for key in ('large_arm', 'small_arm'):
        arm = doc.get(key)
        if isinstance(arm, Mapping) and ('urdf' in arm or 'urdf_xml' in arm):
            raise DescriptionError(key, 'is given by a URDF: load the document with '
                                        'loader.system_from_document, which expands it')
    check_keys(doc, _SYSTEM_KEYS, '')
    name = text(doc.get('name', 'system'), 'name')
    parameters = parameters_from(doc.get('parameters'), 'parameters')
    for key in ('gravity', 'large_arm', 'small_arm'):
        if key not in doc:
            raise DescriptionError(key, 'is required')
    gravity = vector3(doc['gravity'], parameters, 'gravity')
    strict = doc.get('strict_inertia', False)
    if not isinstance(strict, bool):
        raise DescriptionError('strict_inertia', 'must be true or false, '
                                                 f'got {describe_value(strict)}')
    registry = Registry(parameters)
    large_arm = _arm(doc['large_arm'], parameters, 'large_arm', registry)
    small_arm = _arm(doc['small_arm'], parameters, 'small_arm', registry)
    system = System(name=name, gravity=gravity, parameters=frozen_parameters(parameters),
                    large_arm=large_arm, small_arm=small_arm, source=source,
                    strict_inertia=strict)
    notes = check_values(system)
    return dataclasses.replace(system, warnings=notes)


def arm_from_document(doc: Mapping[Any, Any], parameters: Mapping[str, float],
                      path: str) -> Arm:
    """
    Validate one arm mapping and build the :class:`Arm`.

    ``parameters`` maps the allowed parameter names to their default values and
    ``path`` prefixes error messages (``'small_arm'``).  Names are checked for
    uniqueness within this arm only; :func:`validate_document` checks the system.
    The numbers are checked at the defaults (a triangle-inequality warning is dropped).
    """
    checked = parameters_from(parameters, 'parameters')
    arm = _arm(doc, checked, path, Registry(checked))
    check_arm_values(arm, checked, path)
    return arm


# -- arms, joints, links ---------------------------------------------------------------


def _arm(doc: Any, parameters: Mapping[str, float], path: str,
         registry: Registry) -> Arm:
    """Build an arm, registering its names."""
    mapping(doc, path)
    check_keys(doc, _ARM_KEYS, path)
    name = text(doc.get('name', path or 'arm'), join_path(path, 'name'))
    if 'joints' not in doc:
        raise DescriptionError(join_path(path, 'joints'), 'is required')
    joints_doc = doc['joints']
    joints_path = join_path(path, 'joints')
    if not isinstance(joints_doc, (list, tuple)):
        raise DescriptionError(joints_path, 'must be a list of joints, '
                                            f'got {describe_value(joints_doc)}')
    if not joints_doc:
        raise DescriptionError(joints_path, 'must list at least one joint')
    joints = tuple(_joint(item, parameters, f'{joints_path}[{k}]', registry)
                   for k, item in enumerate(joints_doc))
    if all(joint.is_fixed for joint in joints):
        raise DescriptionError(joints_path, 'must list at least one joint that is not fixed')
    tip = transform(doc['tip'], parameters, join_path(path, 'tip')) if 'tip' in doc \
        else Transform()
    return Arm(name=name, joints=joints, tip=tip)


def _joint(doc: Any, parameters: Mapping[str, float], path: str,
           registry: Registry) -> Joint:
    """Build one joint and its link."""
    mapping(doc, path)
    check_keys(doc, _JOINT_KEYS, path)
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
    origin = transform(doc['origin'], parameters, f'{path}.origin') if 'origin' in doc \
        else Transform()
    if 'link' in doc:
        link = link_from(doc['link'], parameters, f'{path}.link', registry)
    else:
        link = RigidLink(name=f'{name}_link')
        registry.link(link.name, f'{path}.name', ' (default link name)')
    if fixed and isinstance(link, FlexibleLink):
        raise DescriptionError(f'{path}.link.flexible', 'a fixed joint carries a rigid link '
                                                        '(a flexible link needs a joint '
                                                        'that drives it)')
    armature = optional_scalar(doc, 'armature', parameters, path)
    viscous = ZERO
    if 'friction' in doc:
        friction_path = f'{path}.friction'
        friction = mapping(doc['friction'], friction_path, 'a mapping {viscous: b}')
        check_keys(friction, _FRICTION_KEYS, friction_path)
        viscous = optional_scalar(friction, 'viscous', parameters, friction_path)
    return Joint(name=name, type=joint_type, axis=axis, origin=origin, link=link,
                 armature=armature, viscous_friction=viscous)


def _axis(value: Any, parameters: Mapping[str, float], path: str) -> Vector3:
    """Parse a constant unit axis; it is not normalised silently."""
    axis = vector3(value, parameters, path)
    for k, component in enumerate(axis):
        names = free_names(component)
        if names:
            raise DescriptionError(f'{path}[{k}]', 'an axis must be constant, not depend '
                                                   f"on parameters ({', '.join(sorted(names))})")
    numbers = [evaluate(c, {}, path) for c in axis]
    norm = math.sqrt(sum(c * c for c in numbers))
    if norm == 0.0:
        raise DescriptionError(path, 'must not be the zero vector')
    if abs(norm - 1.0) > AXIS_TOLERANCE:
        raise DescriptionError(path, f'must be a unit vector, got length {norm:.9g}')
    return axis
