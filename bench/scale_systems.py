"""
The systems of issue 15's scale table, built from example-robot-data's UR5, UR10 and Panda.

Conventions (the same as ``config/mobile_ur5.yaml`` and ``test/test_urdf.py``):

- a UR arm is the chain ``base_link -> tool0`` of ``ur_description/urdf/ur{5,10}_robot.urdf``
  (``base_link`` welded to whatever carries the arm: a leading fixed joint; ``tool0`` and
  ``ee_link`` are massless and merged into ``wrist_3_link``);
- a Panda is ``panda_link0 -> panda_hand_tcp`` of ``panda_description/urdf/panda.urdf``
  (link8, the hand and the TCP merged into link7; the two finger joints are off the chain
  and left out, so the fingers' 0.015 kg each are not in M);
- the planar base is the vehicle of the paper's case 5.1 (``base_x``, ``base_y`` prismatic,
  ``base_yaw`` revolute, a 60 kg chassis) with the arm mounted 0.4 m ahead of the yaw axis;
- where one arm of the pair is itself a chain of two robots (base + UR10, UR10 + UR5), one
  URDF is generated: each robot's links and joints prefixed (``a_``, ``b_``, ...), visuals,
  collisions and transmissions dropped, the next robot's root link welded to the previous
  one's tip link by a fixed joint at the identity;
- "Panda alone" is one Panda split at ``panda_link4``: the large arm is joints 1-4, the
  small arm joints 5-7 with the hand (a two-arm system of the same 7-DOF chain; the
  small arm's root link ``panda_link4`` is massless there, its body is the large arm's).

Every name is prefixed when two robots of one system would share joint names.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple
import xml.etree.ElementTree as ElementTree

ROOT = Path(__file__).resolve().parent.parent
UR5 = 'package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf'
UR10 = 'package://example-robot-data/robots/ur_description/urdf/ur10_robot.urdf'
PANDA = 'package://example-robot-data/robots/panda_description/urdf/panda.urdf'
ROBOTS = {'ur5': (UR5, 'base_link', 'tool0'), 'ur10': (UR10, 'base_link', 'tool0'),
          'panda': (PANDA, 'panda_link0', 'panda_hand_tcp')}
VEHICLE = {'m3': 60.0, 'I3x': 2.6, 'I3y': 5.8, 'I3z': 6.8, 'L3': 0.4}

#: name -> (label, what the arms are); in the order of the issue's table
SYSTEMS: Dict[str, Tuple[str, str]] = {
    'case51': ('case 5.1', 'config/mobile_manipulator.yaml'),
    'mobile_ur5': ('mobile UR5', 'config/mobile_ur5.yaml'),
    'panda': ('Panda alone', 'Panda joints 1-4 | joints 5-7 + hand'),
    'base_panda': ('planar base + Panda', 'vehicle | Panda'),
    'ur10_ur5': ('UR10 carrying UR5', 'UR10 | UR5'),
    'ur10_ur10': ('UR10 + UR10', 'UR10 | UR10'),
    'ur10_panda': ('UR10 + Panda', 'UR10 | Panda'),
    'panda_panda': ('Panda + Panda', 'Panda | Panda'),
    'base_ur10_ur5': ('base + UR10 + UR5', 'vehicle + UR10 (one URDF) | UR5'),
    'ur10_ur5_ur5': ('UR10 + UR5 + UR5', 'UR10 + UR5 (one URDF) | UR5'),
}


def _file(uri: str) -> str:
    from serialdyn_ros.core import urdf

    return urdf.resolve_package_uri(uri)


def _robot(name: str, prefix: str) -> Tuple[List[Any], List[Any], str, str]:
    """Return (links, joints, root, tip) of robot ``name`` with every name prefixed."""
    uri, root, tip = ROBOTS[name]
    tree = ElementTree.parse(_file(uri)).getroot()
    links, joints = [], []
    for element in tree:
        if element.tag == 'link':
            link = copy.deepcopy(element)
            for child in list(link):
                if child.tag in ('visual', 'collision'):
                    link.remove(child)
            link.set('name', prefix + link.get('name'))
            links.append(link)
        elif element.tag == 'joint':
            joint = copy.deepcopy(element)
            joint.set('name', prefix + joint.get('name'))
            for tag in ('parent', 'child'):
                joint.find(tag).set('link', prefix + joint.find(tag).get('link'))
            mimic = joint.find('mimic')
            if mimic is not None:
                mimic.set('joint', prefix + mimic.get('joint'))
            joints.append(joint)
    # Drop what carries the robot's root link (the UR files' ``world`` and its joint).
    above = {j.find('parent').get('link') for j in joints
             if j.find('child').get('link') == prefix + root}
    joints = [j for j in joints if j.find('child').get('link') != prefix + root]
    links = [k for k in links if k.get('name') not in above]
    return links, joints, prefix + root, prefix + tip


def _vehicle(prefix: str) -> Tuple[List[Any], List[Any], str, str]:
    """Return the planar base as URDF elements (the same numbers as case 5.1's vehicle)."""
    text = f"""<robot name="vehicle">
  <link name="{prefix}world"/>
  <link name="{prefix}base_x_link"/>
  <link name="{prefix}base_y_link"/>
  <link name="{prefix}chassis"><inertial><origin xyz="0 0 0" rpy="0 0 0"/>
    <mass value="{VEHICLE['m3']}"/><inertia ixx="{VEHICLE['I3x']}" iyy="{VEHICLE['I3y']}"
    izz="{VEHICLE['I3z']}" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="{prefix}mount"/>
  <joint name="{prefix}base_x" type="prismatic"><parent link="{prefix}world"/>
    <child link="{prefix}base_x_link"/><axis xyz="1 0 0"/>
    <limit lower="-10" upper="10" effort="1000" velocity="1"/></joint>
  <joint name="{prefix}base_y" type="prismatic"><parent link="{prefix}base_x_link"/>
    <child link="{prefix}base_y_link"/><axis xyz="0 1 0"/>
    <limit lower="-10" upper="10" effort="1000" velocity="1"/></joint>
  <joint name="{prefix}base_yaw" type="continuous"><parent link="{prefix}base_y_link"/>
    <child link="{prefix}chassis"/><axis xyz="0 0 1"/></joint>
  <joint name="{prefix}mount_joint" type="fixed"><parent link="{prefix}chassis"/>
    <child link="{prefix}mount"/><origin xyz="{VEHICLE['L3']} 0 0" rpy="0 0 0"/></joint>
</robot>"""
    tree = ElementTree.fromstring(text)
    return ([e for e in tree if e.tag == 'link'], [e for e in tree if e.tag == 'joint'],
            f'{prefix}world', f'{prefix}mount')


def chain_urdf(parts: Sequence[Tuple[str, str]], name: str = 'chain') -> Tuple[str, str, str]:
    """
    Return ``(urdf_text, root_link, tip_link)`` of robots welded tip to root.

    ``parts`` are ``(robot, prefix)`` with robot one of ``ur5``, ``ur10``, ``panda`` or
    ``vehicle``.
    """
    robot = ElementTree.Element('robot', name=name)
    root = tip = ''
    for index, (kind, prefix) in enumerate(parts):
        links, joints, first, last = _vehicle(prefix) if kind == 'vehicle' \
            else _robot(kind, prefix)
        robot.extend(links)
        robot.extend(joints)
        if index == 0:
            root = first
        else:
            weld = ElementTree.SubElement(robot, 'joint', name=f'{prefix}weld', type='fixed')
            ElementTree.SubElement(weld, 'parent', link=tip)
            ElementTree.SubElement(weld, 'child', link=first)
            ElementTree.SubElement(weld, 'origin', xyz='0 0 0', rpy='0 0 0')
        tip = last
    return ElementTree.tostring(robot, encoding='unicode'), root, tip


def _arm(name: str, parts: Sequence[Tuple[str, str]], root: str = '', tip: str = ''):
    text, first, last = chain_urdf(parts, name)
    if root:
        # The chain starts inside the robot: its root body belongs to the arm before it.
        tree = ElementTree.fromstring(text)
        for link in tree.iter('link'):
            if link.get('name') == root and link.find('inertial') is not None:
                link.remove(link.find('inertial'))
        text = ElementTree.tostring(tree, encoding='unicode')
    return {'name': name, 'urdf_xml': text, 'root_link': root or first,
            'tip_link': tip or last}


def _vehicle_arm() -> Dict[str, Any]:
    return {'name': 'vehicle', 'joints': [
        {'name': 'base_x', 'type': 'prismatic', 'axis': [1, 0, 0],
         'link': {'name': 'base_x_link'}},
        {'name': 'base_y', 'type': 'prismatic', 'axis': [0, 1, 0],
         'link': {'name': 'base_y_link'}},
        {'name': 'base_yaw', 'type': 'revolute', 'axis': [0, 0, 1],
         'link': {'name': 'chassis', 'mass': 'm3', 'com': [0, 0, 0],
                  'inertia': {'ixx': 'I3x', 'iyy': 'I3y', 'izz': 'I3z',
                              'ixy': 0, 'ixz': 0, 'iyz': 0}}}],
        'tip': {'xyz': ['L3', 0, 0], 'rpy': [0, 0, 0]}}


def document(name: str) -> Dict[str, Any]:
    """Return the description document of system ``name`` (URDF arms as ``urdf_xml``)."""
    doc: Dict[str, Any] = {'name': f'scale_{name}', 'gravity': [0, 0, '-g0'],
                           'parameters': {'g0': 9.81}}
    if name == 'panda':
        doc['large_arm'] = _arm('panda_a', [('panda', 'a_')], tip='a_panda_link4')
        doc['small_arm'] = _arm('panda_b', [('panda', 'b_')], root='b_panda_link4')
    elif name == 'base_panda':
        doc['parameters'].update(VEHICLE)
        doc['large_arm'] = _vehicle_arm()
        doc['small_arm'] = _arm('panda', [('panda', '')])
    elif name == 'base_ur10_ur5':
        doc['large_arm'] = _arm('vehicle_ur10', [('vehicle', 'v_'), ('ur10', 'a_')])
        doc['small_arm'] = _arm('ur5', [('ur5', 'b_')])
    elif name == 'ur10_ur5_ur5':
        doc['large_arm'] = _arm('ur10_ur5', [('ur10', 'a_'), ('ur5', 'b_')])
        doc['small_arm'] = _arm('ur5', [('ur5', 'c_')])
    else:
        large, small = name.split('_')
        doc['large_arm'] = _arm(large, [(large, 'a_')])
        doc['small_arm'] = _arm(small, [(small, 'b_')])
    return doc


def load(name: str):
    """Return the :class:`~serialdyn_ros.core.description.System` of ``name``."""
    from serialdyn_ros.core import description, urdf

    if name not in SYSTEMS:
        raise ValueError(f'unknown system {name!r}; one of {", ".join(SYSTEMS)}')
    if name in ('case51', 'mobile_ur5'):
        return description.load_system(str(ROOT / SYSTEMS[name][1]))
    doc = urdf.expand_urdf_arms(document(name), str(ROOT / 'config'))
    return description.system_from_document(doc)
