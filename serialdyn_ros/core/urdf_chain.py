r"""
Walk a parsed URDF and emit the plain arm mapping of the chain ``root_link -> tip_link``.

The joints on the tree path become the arm, base to tip: ``revolute`` and ``continuous``
joints become revolute joints, ``prismatic`` joints stay prismatic, each named like its
URDF joint (the coordinate name in ``joint_states``).

**Fixed joints.**  A URDF's fixed joints after the first moving joint are merged, which
is exact (:mod:`.urdf_frames`): their origins fold into the origin of the next moving
joint (or into the arm's ``tip``), and every link held by fixed joints to the child link
of a moving joint, on the path or off it (also beyond ``tip_link``), is part of that
link's rigid body.  The links welded to ``root_link`` (before the first moving joint)
move with whatever carries the arm, not with its joints: they become one leading
``type: fixed`` joint named ``<root_link>_fixed`` whose link is their merged body, so that
a small arm's base (the UR5's 4 kg ``base_link``) rides on the large arm's tip and is in
``M``.  Subtrees behind moving joints off the path (gripper fingers) are left out.
``floating`` and ``planar`` joints and joints with ``<mimic>`` on the path are refused.
"""

from __future__ import annotations

import math
import re
from typing import Any, Collection, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from .errors import describe_value, DescriptionError, join_path
from .expressions import parse_scalar
from .urdf_frames import (clean, compose_origins, merge_bodies, numeric_pose, rotation_rpy,
                          subtract, transform)

MOVING_TYPES = {'revolute': 'revolute', 'continuous': 'revolute', 'prismatic': 'prismatic'}
REFUSED_TYPES = ('floating', 'planar')
AXIS_TOLERANCE = 1e-12

_IDENTIFIER = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
Matrix = np.ndarray


class ChainBuilder:
    """Walk a parsed URDF and emit the plain arm mapping of one chain."""

    def __init__(self, robot: Any, where: str, path: str, urdf_path: str,
                 names: Collection[str] = ()) -> None:
        self.robot = robot
        self.names = frozenset(names)
        self.where = where
        self.path = path
        self.urdf_path = urdf_path
        self.links: Dict[str, Any] = {}
        self.parent_joint: Dict[str, Any] = {}
        self.child_joints: Dict[str, List[Any]] = {}
        for link in robot.links:
            if link.name in self.links:
                self.fail(f'link {link.name!r} is defined twice')
            self.links[link.name] = link
        seen_joints = set()
        for joint in robot.joints:
            if joint.name in seen_joints:
                self.fail(f'joint {joint.name!r} is defined twice')
            seen_joints.add(joint.name)
            for role, link in (('parent', joint.parent), ('child', joint.child)):
                if link not in self.links:
                    self.fail(f'joint {joint.name!r}: its {role} link {link!r} is not '
                              'defined')
            if joint.child in self.parent_joint:
                self.fail(f'link {joint.child!r} is the child of two joints '
                          f'({self.parent_joint[joint.child].name!r} and {joint.name!r}); '
                          'a URDF must be a tree')
            self.parent_joint[joint.child] = joint
            self.child_joints.setdefault(joint.parent, []).append(joint)

    def fail(self, reason: str, path: Optional[str] = None) -> None:
        """Raise a :class:`DescriptionError` about the URDF."""
        raise DescriptionError(self.urdf_path if path is None else path,
                               f'{reason}{self.where}' if self.where else reason)

    # -- the chain -------------------------------------------------------------------

    def chain(self, root_link: str, tip_link: str) -> List[Any]:
        """Return the joints of the path root -> tip, checking the links and joints."""
        for key, link in (('root_link', root_link), ('tip_link', tip_link)):
            if link not in self.links:
                names = sorted(self.links)
                shown = ', '.join(names[:12]) + (', ...' if len(names) > 12 else '')
                self.fail(f'no link {link!r} in the URDF (links: {shown})',
                          join_path(self.path, key))
        if root_link == tip_link:
            self.fail(f'tip_link {tip_link!r} is root_link: the chain has no joint',
                      join_path(self.path, 'tip_link'))
        joints: List[Any] = []
        link = tip_link
        visited = [tip_link]
        while link != root_link:
            joint = self.parent_joint.get(link)
            if joint is None:
                shown = ' <- '.join(visited[:12]) + (' <- ...' if len(visited) > 12 else '')
                self.fail(f'tip_link {tip_link!r} is not a descendant of root_link '
                          f'{root_link!r} (going up from it: {shown})',
                          join_path(self.path, 'tip_link'))
            if joint.parent in visited:
                self.fail(f'the joints above link {link!r} form a loop')
            joints.append(joint)
            link = joint.parent
            visited.append(link)
        joints.reverse()
        for joint in joints:
            self.check_joint(joint)
        if not any(j.type in MOVING_TYPES for j in joints):
            self.fail(f'the chain {root_link!r} -> {tip_link!r} has no moving joint (only '
                      f"fixed joints: {', '.join(repr(j.name) for j in joints)})")
        return joints

    def check_joint(self, joint: Any) -> None:
        """Refuse joints that cannot be part of an arm."""
        kind = joint.type
        if kind in REFUSED_TYPES:
            self.fail(f'joint {joint.name!r} is a {kind} joint: only revolute, continuous, '
                      'prismatic and fixed joints can be part of an arm')
        if kind not in MOVING_TYPES and kind != 'fixed':
            self.fail(f'joint {joint.name!r} has the unsupported type {kind!r}')
        if joint.mimic is not None:
            self.fail(f'joint {joint.name!r} mimics joint {joint.mimic.joint!r}: mimic '
                      'joints are not supported (every joint of an arm is a coordinate)')
        if kind in MOVING_TYPES:
            if not isinstance(joint.name, str) or not _IDENTIFIER.fullmatch(joint.name):
                self.fail(f'joint {joint.name!r} cannot be a coordinate name: it must be '
                          'an identifier ([A-Za-z_][A-Za-z0-9_]*)')

    # -- frames and bodies ------------------------------------------------------------

    def origin(self, joint: Any) -> Tuple[List[float], List[float]]:
        """Return a joint origin's xyz and rpy, checked finite."""
        return self.pose(joint.origin, f'joint {joint.name!r}: origin')

    def pose(self, pose: Any, what: str) -> Tuple[List[float], List[float]]:
        """Return the xyz and rpy of a URDF pose; None is the identity."""
        xyz = [0.0, 0.0, 0.0] if pose is None or pose.xyz is None else list(pose.xyz)
        rpy = [0.0, 0.0, 0.0] if pose is None or pose.rpy is None else list(pose.rpy)
        return self.finite(xyz, f'{what} xyz'), self.finite(rpy, f'{what} rpy')

    def finite(self, values: Sequence[Any], what: str) -> List[float]:
        """Return the values as floats, refusing non-finite ones."""
        out = []
        for value in values:
            number = float(value)
            if not math.isfinite(number):
                self.fail(f'{what} must be finite, got {value!r}')
            out.append(number + 0.0)
        return out

    def rigid_group(self, link_name: str) -> List[Tuple[Any, Matrix]]:
        """Return the links fixed to ``link_name`` (itself first), with their poses."""
        group = []
        seen = set()
        stack = [(link_name, np.eye(4))]
        while stack:
            name, frame = stack.pop()
            if name in seen:
                self.fail(f'the fixed joints below link {link_name!r} form a loop')
            seen.add(name)
            group.append((self.links[name], frame))
            for joint in self.child_joints.get(name, ()):
                if joint.type == 'fixed':
                    stack.append((joint.child, frame @ transform(*self.origin(joint))))
        return group

    def body(self, group: Sequence[Tuple[Any, Matrix]]) -> List[Tuple[Any, ...]]:
        """Return ``(name, mass, com, inertia, exact)`` of a rigid group's massive links."""
        parts = []
        for link, frame in group:
            inertial = link.inertial
            if inertial is None:
                continue
            what = f'link {link.name!r}: inertial'
            (mass,) = self.finite([inertial.mass if inertial.mass is not None else 0.0],
                                  f'{what} mass')
            tensor = inertial.inertia
            entries = self.finite(
                [0.0 if tensor is None else getattr(tensor, key)
                 for key in ('ixx', 'ixy', 'ixz', 'iyy', 'iyz', 'izz')], f'{what} inertia')
            if mass < 0.0:
                self.fail(f'{what} mass must be >= 0, got {mass!r}')
            ixx, ixy, ixz, iyy, iyz, izz = entries
            inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            if mass == 0.0:
                if np.any(inertia != 0.0):
                    self.fail(f'{what} mass is 0 but its inertia is not zero')
                continue
            xyz, rpy = self.pose(inertial.origin, f'{what} origin')
            exact = not any(rpy) and np.array_equal(frame, np.eye(4))
            if not exact:
                rotation = frame[:3, :3] @ rotation_rpy(rpy, snap=True)
                inertia = rotation @ inertia @ rotation.T
                inertia = (inertia + inertia.T) / 2
            com = frame[:3, :3] @ np.array(xyz) + frame[:3, 3]
            parts.append((link.name, mass, com, inertia, exact))
        return parts

    # -- output -------------------------------------------------------------------------

    def build(self, root_link: Any, tip_link: Any, name: Optional[str],
              flexible: Optional[Mapping[Any, Any]], tip: Any,
              armature: Optional[Mapping[Any, Any]] = None) -> Dict[str, Any]:
        """Return the plain arm mapping of the chain."""
        root_link = chain_text(root_link, join_path(self.path, 'root_link'))
        tip_link = chain_text(tip_link, join_path(self.path, 'tip_link'))
        joints = self.chain(root_link, tip_link)
        moving = [j for j in joints if j.type in MOVING_TYPES]
        flexible = self.flexible(flexible, moving)
        armature = self.armature(armature, moving)
        out_joints = []
        root_body = self.link(root_link, {})
        if 'mass' in root_body:
            # The links welded to root_link ride on whatever carries the arm: a fixed joint.
            out_joints.append({'name': f'{root_link}_fixed', 'type': 'fixed',
                               'link': root_body})
        pending: List[Tuple[List[float], List[float]]] = []
        shift: Any = None
        for joint in joints:
            pending.append(self.origin(joint))
            if joint.type == 'fixed':
                continue
            xyz, rpy = compose_origins(pending, shift)
            pending = []
            item: Dict[str, Any] = {
                'name': joint.name, 'type': MOVING_TYPES[joint.type],
                'axis': self.axis(joint), 'origin': {'xyz': xyz, 'rpy': rpy},
                'link': self.link(joint.child, flexible),
            }
            if joint.name in armature:
                item['armature'] = armature[joint.name]
            out_joints.append(item)
            shift = self.lengths[joint.child] if joint.child in flexible else None
        arm: Dict[str, Any] = {
            'name': name if name is not None else (self.robot.name or self.path or 'arm'),
            'joints': out_joints,
        }
        tip_doc = self.tip(tip, pending, shift)
        if tip_doc is not None:
            arm['tip'] = tip_doc
        return arm

    def axis(self, joint: Any) -> List[float]:
        """Return the unit joint axis: the URDF default is x, and it is normalised."""
        axis = self.finite([1.0, 0.0, 0.0] if joint.axis is None else joint.axis,
                           f'joint {joint.name!r}: axis')
        norm = math.sqrt(sum(a * a for a in axis))
        if norm == 0.0:
            self.fail(f'joint {joint.name!r}: axis must not be the zero vector')
        if abs(norm - 1.0) > AXIS_TOLERANCE:
            axis = [a / norm for a in axis]
        return [clean(a, 1.0) for a in axis]

    def link(self, link_name: str, flexible: Mapping[str, Mapping[str, Any]]) -> Dict:
        """Return the link mapping of the body moved by one joint."""
        parts = self.body(self.rigid_group(link_name))
        if link_name in flexible:
            carried = [p[0] for p in parts if p[0] != link_name]
            if carried:
                self.fail(f'flexible link {link_name!r} carries the massive link(s) '
                          f"{', '.join(repr(n) for n in carried)} through fixed joints; a "
                          'flexible link can carry only massless fixed links',
                          join_path(join_path(self.path, 'flexible_links'), link_name))
            return {'name': link_name, 'flexible': dict(flexible[link_name])}
        if not parts:
            return {'name': link_name}
        mass, com, inertia = merge_bodies(parts)
        single = len(parts) == 1 and parts[0][4]
        com_scale = max(1e-300, max(float(np.abs(p[2]).max()) for p in parts))
        inertia_scale = max(1e-300, float(np.abs(inertia).max()))
        return {
            'name': link_name,
            'mass': mass,
            'com': [clean(c, com_scale, exact=single) for c in com],
            'inertia': {key: clean(inertia[r, c], inertia_scale, exact=single)
                        for key, (r, c) in _INERTIA_INDEX.items()},
        }

    def armature(self, armature: Any, moving: Sequence[Any]) -> Dict[str, Any]:
        """Check ``armature`` (joint name -> value) against the chain's moving joints."""
        path = join_path(self.path, 'armature')
        if armature is None:
            return {}
        if not isinstance(armature, Mapping):
            raise DescriptionError(path, 'must be a mapping of joint name -> armature, got '
                                         f'{describe_value(armature)}')
        names = [j.name for j in moving]
        for joint_name in armature:
            if joint_name not in names:
                raise DescriptionError(join_path(path, joint_name),
                                       'is not a moving joint of the chain (those are: '
                                       f"{', '.join(names)})")
        return dict(armature)

    def flexible(self, flexible: Any, moving: Sequence[Any]) -> Dict[str, Dict]:
        """Check ``flexible_links`` against the links moved by the chain's joints."""
        path = join_path(self.path, 'flexible_links')
        if flexible is None:
            return {}
        if not isinstance(flexible, Mapping):
            raise DescriptionError(path, 'must be a mapping of link name -> flexible '
                                         f'fields, got {describe_value(flexible)}')
        moved = [j.child for j in moving]
        out = {}
        self.lengths = {}
        for link_name, fields in flexible.items():
            link_path = join_path(path, link_name)
            if not isinstance(link_name, str) or link_name not in moved:
                raise DescriptionError(link_path, 'is not a link moved by a joint of the '
                                                  f"chain (those are: {', '.join(moved)})")
            if not isinstance(fields, Mapping):
                raise DescriptionError(link_path, 'must be a mapping of the flexible '
                                                  'fields (length, mass_per_length, ...), '
                                                  f'got {describe_value(fields)}')
            if 'length' not in fields:
                raise DescriptionError(join_path(link_path, 'length'), 'is required')
            length = fields['length']
            length_path = join_path(link_path, 'length')
            if isinstance(length, bool) or not isinstance(length, (int, float, str)):
                raise DescriptionError(length_path, 'must be a number or expression, got '
                                                    f'{describe_value(length)}')
            self.lengths[link_name] = length if isinstance(length, (int, float)) else \
                parse_scalar(length, self.names, length_path)
            out[link_name] = fields
        return out

    def tip(self, tip: Any, pending: List[Tuple[List[float], List[float]]],
            shift: Any) -> Optional[Dict[str, Any]]:
        """Return the mount frame: fixed joints after the last moving one, then ``tip``."""
        path = join_path(self.path, 'tip')
        user = None
        if tip is not None:
            if not isinstance(tip, Mapping):
                raise DescriptionError(path, f'must be a mapping with xyz and/or rpy, got '
                                             f'{describe_value(tip)}')
            for key in tip:
                if key not in ('xyz', 'rpy'):
                    raise DescriptionError(path, f'unknown key {key!r} (allowed: xyz, rpy)')
            user = {key: tip[key] for key in ('xyz', 'rpy') if key in tip}
        if user is not None and pending:
            numbers = numeric_pose(user)
            if numbers is None:
                raise DescriptionError(path, 'must be numeric (no parameters) when fixed '
                                             'joints lie between the last moving joint '
                                             'and tip_link')
            pending = pending + [numbers]
        if pending:
            xyz, rpy = compose_origins(pending, shift)
            return {'xyz': xyz, 'rpy': rpy}
        if user is not None:
            if shift is not None:
                xyz = user.get('xyz', [0.0, 0.0, 0.0])
                if not isinstance(xyz, (list, tuple)) or len(xyz) != 3:
                    raise DescriptionError(join_path(path, 'xyz'), 'must be a list of 3 scalars, '
                                                                   f'got {describe_value(xyz)}')
                xyz = list(xyz)
                first = xyz[0]
                if isinstance(first, str):
                    first = parse_scalar(first, self.names, join_path(path, 'xyz[0]'))
                xyz[0] = subtract(first, shift)
                user['xyz'] = xyz
            return user
        if shift is not None:
            return {'xyz': [subtract(0.0, shift), 0.0, 0.0]}
        return None


_INERTIA_INDEX = {'ixx': (0, 0), 'iyy': (1, 1), 'izz': (2, 2),
                  'ixy': (0, 1), 'ixz': (0, 2), 'iyz': (1, 2)}


def chain_text(value: Any, path: str) -> str:
    """Return a non-empty string."""
    if not isinstance(value, str) or not value.strip():
        raise DescriptionError(path, f'must be a non-empty string, got {describe_value(value)}')
    return value
