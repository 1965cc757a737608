"""
Build the test systems from YAML text, the way a user writes them.

The two embedded case studies are read from ``config/``; every variant is a YAML document
(edited as a mapping, or written out in full) that goes through the public loader
:func:`serialdyn_ros.core.description.system_from_document`, so the tests exercise the
same path as the CLI and the node.

:func:`system` (and the cached :func:`composed`, :func:`direct`, :func:`numeric` built on
it) writes every decimal literal of a document as an exact fraction first (:func:`exact`),
so that the two derivation routes can be compared symbolically without rounding noise;
:func:`build` gives either form, and :func:`random_rigid_text` writes random rigid systems.

==========================  ===============================================================
Name                        System
==========================  ===============================================================
``case51``                  paper 5.1, mobile manipulator (rigid)
``case52``                  paper 5.2, macro/micro, flexible links with tip rotation, without
                            the config's structural damping (conservative)
``case52_damped``           5.2 with structural damping and viscous friction on sam_joint2
``case52_flat``             paper 5.2 as printed (``tip_rotation: false``)
``polynomial``              5.2 with polynomial modes (2 on link 1, a symbolic one on link 2)
``two_modes``               5.2 with 2 clamped-free modes per link
``bending_z``               spatial: beams bending along z, a pitch joint, a 3D small arm
``rotated_mount``           5.2 large arm, small arm on a mount offset and rotated (rpy)
``prismatic_small``         5.2 large arm, small arm with a prismatic joint
``rigid_large``             rigid spatial large arm, small arm with a rotated origin
``flexible_small``          rigid large arm, small arm with a flexible link
``stiffening``              5.2 with geometric stiffening: 2 clamped-free modes on link 1,
                            a symbolic polynomial mode on link 2
``stiffening_z``            ``bending_z`` with geometric stiffening (spatial)
``stiffening_small``        ``flexible_small`` with a stiffened clamped_mass beam (1 mode) in
                            the small arm
``clamped_mass``            5.2 with tip-body modes: 2 on link 1 (default tip body: link 2
                            and SAM), 1 on link 2 (tip mass and inertia given)
``fixed_joints``            rigid_large with fixed joints (a payload mid-chain, a massive
                            small-arm base on the mount, a tool) and joint armatures
``fixed_flexible``          5.2 with a massive small-arm base fixed to the flexible tip,
                            a welded tool and armatures
==========================  ===============================================================
"""

import copy
from fractions import Fraction
import functools
from pathlib import Path
from typing import Any, Callable, Dict, Mapping

import numpy as np
from numpy.testing import assert_allclose
import yaml

from serialdyn_ros.core.compose import compose
from serialdyn_ros.core.description import read_document, System, system_from_document
from serialdyn_ros.core.direct import derive_direct
from serialdyn_ros.core.evaluate import compile_model, NumericModel
from serialdyn_ros.core.model import SystemModel

CONFIG = Path(__file__).resolve().parent.parent / 'config'


def document(name: str) -> Dict[str, Any]:
    """Return the parsed YAML document of the configuration file ``config/<name>.yaml``."""
    return read_document(str(CONFIG / f'{name}.yaml'))


def from_text(text: str) -> System:
    """Build a system from YAML text (``yaml.safe_load``, then the public validator)."""
    return system_from_document(yaml.safe_load(text))


def case51() -> Dict[str, Any]:
    """Return paper case 5.1 (``config/mobile_manipulator.yaml``)."""
    return copy.deepcopy(document('mobile_manipulator'))


def _macro_micro(tip_rotation: bool = True, damped: bool = False) -> Dict[str, Any]:
    doc = copy.deepcopy(document('macro_micro'))
    for joint in doc['large_arm']['joints']:
        joint['link']['flexible']['tip_rotation'] = tip_rotation
        if not damped:
            joint['link']['flexible'].pop('damping_ratio', None)
    if damped:
        doc['large_arm']['joints'][0]['link']['flexible']['damping_ratio'] = 0.02
        doc['small_arm']['joints'][1]['friction'] = {'viscous': 0.05}
    return doc


def case52(tip_rotation: bool = True) -> Dict[str, Any]:
    """Return paper case 5.2 (``config/macro_micro.yaml``) with the given tip rotation."""
    return _macro_micro(tip_rotation)


def case52_flat() -> Dict[str, Any]:
    """Return paper case 5.2 as printed, without the tip slope rotation."""
    return _macro_micro(False)


def case52_damped() -> Dict[str, Any]:
    """Return 5.2 with structural damping (0.02 on link 1, the config's on link 2) and
    viscous friction on sam_joint2."""
    return _macro_micro(True, damped=True)


def polynomial() -> Dict[str, Any]:
    """Return 5.2 with polynomial modes: xi^2 and xi^3 - xi^4/2 on link 1, c2 xi^2 + c3 xi^3."""
    doc = _macro_micro(True)
    beam1 = doc['large_arm']['joints'][0]['link']['flexible']
    beam1.update(modes=2, shape={'polynomial': [[1, 0], [0, 1, '-1/2']]})
    beam2 = doc['large_arm']['joints'][1]['link']['flexible']
    beam2.update(shape={'polynomial': [['c2', 'c3']]}, mode_names=['w2'])
    doc['parameters'].update(c2=1.5, c3=-0.5)
    return doc


def two_modes() -> Dict[str, Any]:
    """Return 5.2 with two clamped-free modes on each link."""
    doc = _macro_micro(True)
    for joint in doc['large_arm']['joints']:
        joint['link']['flexible']['modes'] = 2
    return doc


def rotated_mount() -> Dict[str, Any]:
    """Return the 5.2 large arm with a 3D small arm on an offset, rotated mount."""
    doc = _macro_micro(True)
    doc['large_arm']['tip'] = {'xyz': [0.1, 'dy', -0.05], 'rpy': [0.3, '-pi/7', 0.5]}
    doc['parameters']['dy'] = 0.07
    doc['small_arm']['joints'][0]['axis'] = [0, 1, 0]
    doc['small_arm']['joints'][1]['axis'] = [0.6, 0, 0.8]
    doc['small_arm']['joints'][1]['origin'] = {'xyz': ['l3', 0, 0.02], 'rpy': [0, 0.4, 0]}
    return doc


def prismatic_small() -> Dict[str, Any]:
    """Return the 5.2 large arm carrying a small arm whose second joint is prismatic."""
    doc = _macro_micro(True)
    joint = doc['small_arm']['joints'][1]
    joint['type'] = 'prismatic'
    joint['axis'] = [0.8, 0.6, 0]
    joint['origin'] = {'xyz': ['l3', 0, 0], 'rpy': [0.2, 0, -0.3]}
    return doc


BENDING_Z = """
name: bending_z
gravity: [0.4, -0.3, -g0]
parameters: {g0: 9.81, L1: 1.2, L2: 0.9, rho: 2.5, EI1: 900.0, EI2: 500.0,
             m5: 1.5, m6: 0.8, c5: 0.12, c6: 0.1, a5: 0.25}
large_arm:
  name: boom
  joints:
    - name: yaw
      type: revolute
      axis: [0, 0, 1]
      link:
        name: beam1
        flexible: {length: L1, mass_per_length: rho, flexural_rigidity: EI1,
                   bending: z, modes: 1, shape: clamped_free, tip_rotation: true}
    - name: pitch
      type: revolute
      axis: [0, 1, 0]
      origin: {xyz: [0, 0, 0.05], rpy: [0.1, 0, 0]}
      link:
        name: beam2
        flexible: {length: L2, mass_per_length: rho, flexural_rigidity: EI2,
                   bending: z, modes: 1, shape: clamped_free, tip_rotation: true}
  tip: {xyz: [0, 0, 0.02], rpy: [0, 0.3, 0]}
small_arm:
  name: wrist
  joints:
    - name: roll
      type: revolute
      axis: [1, 0, 0]
      link:
        name: wrist1
        mass: m5
        com: [c5, 0.02, -0.01]
        inertia: {ixx: 0.004, iyy: 0.006, izz: 0.007, ixy: 0.0005, ixz: -0.0003,
                  iyz: 0.0002}
    - name: flex
      type: revolute
      axis: [0, 0, 1]
      origin: {xyz: [a5, 0, 0], rpy: [pi/2, 0, 0.2]}
      link:
        name: wrist2
        mass: m6
        com: [c6, 0, 0.01]
        inertia: {ixx: 0.002, iyy: 0.003, izz: 0.003, ixy: 0.0002}
"""


def bending_z() -> Dict[str, Any]:
    """Return a spatial system whose beams bend along z, with a pitch joint between them."""
    return yaml.safe_load(BENDING_Z)


RIGID_LARGE = """
name: rigid_large
gravity: [0, 0, -g0]
parameters: {g0: 9.81, m1: 8.0, m2: 4.0, a1: 0.5, a2: 0.4, m3: 1.2, m4: 0.7}
large_arm:
  name: rigid
  joints:
    - name: j1
      type: revolute
      axis: [0, 0, 1]
      link:
        name: link1
        mass: m1
        com: [0.2, 0.01, 0.1]
        inertia: {ixx: 0.05, iyy: 0.2, izz: 0.22, ixy: 0.01, ixz: 0.02, iyz: -0.005}
    - name: j2
      type: revolute
      axis: [0, 0.6, 0.8]
      origin: {xyz: [a1, 0, 0.2], rpy: [0.3, -0.2, 0.1]}
      link:
        name: link2
        mass: m2
        com: [0.15, 0, 0.02]
        inertia: {ixx: 0.02, iyy: 0.06, izz: 0.07, ixz: 0.004}
  tip: {xyz: [a2, 0.03, 0], rpy: [0, 0, 0]}
small_arm:
  name: small
  joints:
    - name: j3
      type: revolute
      axis: [1, 0, 0]
      origin: {xyz: [0.02, 0, 0], rpy: [pi/3, 0.25, -0.4]}
      link:
        name: link3
        mass: m3
        com: [0.1, 0.02, 0]
        inertia: {ixx: 0.003, iyy: 0.008, izz: 0.009, iyz: 0.001}
    - name: j4
      type: revolute
      axis: [0, 0, 1]
      origin: {xyz: [0.2, 0, 0], rpy: [pi/2, 0, 0]}
      link:
        name: link4
        mass: m4
        com: [0.08, 0, 0.01]
        inertia: {ixx: 0.001, iyy: 0.004, izz: 0.004}
"""


def prismatic_flexible() -> Dict[str, Any]:
    """
    Return the 5.2 arms with prismatic large-arm joints (x, then y), one tip rotation.

    Only the second beam rotates its tip frame, so the mount rotation is ``1 + [theta]x``
    of that beam's slope, linear in its modal coordinate and in nothing else:
    ``dR_m/dq`` is non-zero while every second derivative of the mount (rotation and
    origin) along that coordinate vanishes.
    """
    doc = _macro_micro(True)
    for joint, axis in zip(doc['large_arm']['joints'], ([1, 0, 0], [0, 1, 0])):
        joint['type'] = 'prismatic'
        joint['axis'] = axis
    doc['large_arm']['joints'][0]['link']['flexible']['tip_rotation'] = False
    return doc


def rigid_large() -> Dict[str, Any]:
    """Return a rigid spatial large arm carrying a small arm mounted with a rotated origin."""
    return yaml.safe_load(RIGID_LARGE)


def flexible_small() -> Dict[str, Any]:
    """Return the rigid large arm of :func:`rigid_large` carrying a small flexible arm."""
    doc = yaml.safe_load(RIGID_LARGE)
    doc['parameters'].update(L4=0.5, rho4=1.5, EI4=60.0)
    doc['small_arm']['joints'][1]['link'] = {
        'name': 'link4',
        'flexible': {'length': 'L4', 'mass_per_length': 'rho4', 'flexural_rigidity': 'EI4',
                     'bending': 'y', 'modes': 2, 'tip_rotation': True}}
    doc['small_arm']['tip'] = {'xyz': [0, 0, 0], 'rpy': [0, 0, 0]}
    return doc


def clamped_mass() -> Dict[str, Any]:
    """Return 5.2 with ``clamped_mass`` modes, one link with the default tip body."""
    doc = _macro_micro(True)
    beam1 = doc['large_arm']['joints'][0]['link']['flexible']
    beam1.update(modes=2, shape={'clamped_mass': {}})
    beam2 = doc['large_arm']['joints'][1]['link']['flexible']
    beam2.update(shape={'clamped_mass': {'tip_mass': 'm3 + m4', 'tip_inertia': 'Jt'}})
    doc['parameters'].update(Jt=0.9)
    return doc


def stiffening() -> Dict[str, Any]:
    """Return 5.2 with geometric stiffening on both beams (2 + 1 modes, two families)."""
    doc = polynomial()
    beam1 = doc['large_arm']['joints'][0]['link']['flexible']
    beam1.update(modes=2, shape='clamped_free', geometric_stiffening=True)
    doc['large_arm']['joints'][1]['link']['flexible']['geometric_stiffening'] = True
    return doc


def stiffening_z() -> Dict[str, Any]:
    """Return :func:`bending_z` with geometric stiffening on both beams."""
    doc = bending_z()
    for joint in doc['large_arm']['joints']:
        joint['link']['flexible']['geometric_stiffening'] = True
    return doc


def stiffening_small() -> Dict[str, Any]:
    """Return :func:`flexible_small` with a stiffened clamped_mass beam in the small arm."""
    doc = flexible_small()
    doc['small_arm']['joints'][1]['link']['flexible'].update(
        modes=1, geometric_stiffening=True,
        shape={'clamped_mass': {'tip_mass': 0.3, 'tip_inertia': 0.01}})
    return doc


def fixed_joints() -> Dict[str, Any]:
    """
    Return :func:`rigid_large` with fixed joints and armatures.

    A payload welded to link1 (between j1 and j2, so j2's origin is then taken from the
    payload frame), a massive base welded to the mount as the small arm's first joint,
    a tool welded after link4, and an armature on j1 (a parameter) and j4.
    """
    doc = yaml.safe_load(RIGID_LARGE)
    doc['parameters'].update(J1=0.3, mp=0.9)
    large = doc['large_arm']['joints']
    large[0]['armature'] = 'J1'
    j2 = large[1]
    payload = {'name': 'payload_weld', 'type': 'fixed',
               'origin': {'xyz': [0.25, 0, 0.1], 'rpy': [0, 0.2, 0]},
               'link': {'name': 'payload', 'mass': 'mp', 'com': [0.01, 0.02, -0.03],
                        'inertia': {'ixx': 0.004, 'iyy': 0.005, 'izz': 0.006, 'ixy': 0.001}}}
    j2['origin'] = {'xyz': [0.25, 0, 0.1], 'rpy': [0.3, -0.4, 0.1]}
    large.insert(1, payload)
    small = doc['small_arm']['joints']
    small.insert(0, {'name': 'small_base_weld', 'type': 'fixed',
                     'origin': {'xyz': [0, 0, 0.05], 'rpy': [0, 0, 0.5]},
                     'link': {'name': 'small_base', 'mass': 2.0, 'com': [0, 0.01, 0.02],
                              'inertia': {'ixx': 0.01, 'iyy': 0.01, 'izz': 0.015}}})
    small[-1]['armature'] = 0.05
    small.append({'name': 'tool_weld', 'type': 'fixed',
                  'origin': {'xyz': [0.15, 0, 0], 'rpy': [0, 'pi/2', 0]},
                  'link': {'name': 'tool', 'mass': 0.3, 'com': [0, 0, 0.04],
                           'inertia': {'ixx': 0.0004, 'iyy': 0.0004, 'izz': 0.0002}}})
    return doc


def fixed_flexible() -> Dict[str, Any]:
    """Return 5.2 with a massive small-arm base fixed to the flexible tip, and armatures."""
    doc = _macro_micro(True)
    doc['parameters']['Jm'] = 0.02
    doc['large_arm']['joints'][1]['armature'] = 'Jm'
    small = doc['small_arm']['joints']
    small[0]['armature'] = 0.01
    small.insert(0, {'name': 'sam_base_weld', 'type': 'fixed',
                     'origin': {'xyz': [0.05, 0.02, 0]},
                     'link': {'name': 'sam_base', 'mass': 1.5, 'com': [0.01, 0, 0],
                              'inertia': {'ixx': 0.002, 'iyy': 0.0025, 'izz': 0.004}}})
    small.append({'name': 'sam_tool_weld', 'type': 'fixed', 'origin': {'xyz': ['l4', 0, 0]},
                  'link': {'name': 'sam_tool', 'mass': 0.2, 'com': [0.02, 0, 0],
                           'inertia': {'ixx': 0.00005, 'iyy': 0.00006, 'izz': 0.0001}}})
    return doc


VARIANTS: Mapping[str, Callable[[], Dict[str, Any]]] = {
    'case51': case51,
    'case52': case52,
    'case52_flat': case52_flat,
    'case52_damped': case52_damped,
    'polynomial': polynomial,
    'two_modes': two_modes,
    'bending_z': bending_z,
    'rotated_mount': rotated_mount,
    'prismatic_small': prismatic_small,
    'prismatic_flexible': prismatic_flexible,
    'rigid_large': rigid_large,
    'flexible_small': flexible_small,
    'clamped_mass': clamped_mass,
    'stiffening': stiffening,
    'stiffening_z': stiffening_z,
    'stiffening_small': stiffening_small,
    'fixed_joints': fixed_joints,
    'fixed_flexible': fixed_flexible,
}


def exact(doc: Any) -> Any:
    """
    Return a copy of a document with every float literal written as an exact fraction.

    ``0.05`` becomes the text ``'1/20'``, which the loader parses into an exact rational,
    so derived expressions hold no floating-point numbers and two routes that are equal
    algebraically give an exactly zero difference.  Parameter defaults stay numbers.
    """
    if isinstance(doc, dict):
        return {k: (v if k == 'parameters' else exact(v)) for k, v in doc.items()}
    if isinstance(doc, list):
        return [exact(v) for v in doc]
    if isinstance(doc, float):
        fraction = Fraction(doc).limit_denominator(10 ** 6)
        if float(fraction) != doc:
            raise ValueError(f'{doc!r} has no short exact fraction')
        return f'{fraction.numerator}/{fraction.denominator}'
    return doc


def build(name: str, exact_numbers: bool = False) -> System:
    """Return the variant ``name`` of :data:`VARIANTS` as a validated system."""
    doc = VARIANTS[name]()
    return system_from_document(exact(doc) if exact_numbers else doc)


@functools.lru_cache(maxsize=None)
def system(name: str) -> System:
    """Return the variant ``name`` with exact numbers (cached: systems are immutable)."""
    return build(name, exact_numbers=True)


@functools.lru_cache(maxsize=None)
def composed(name: str) -> SystemModel:
    """Return the composed model of variant ``name`` (cached)."""
    return compose(system(name))


@functools.lru_cache(maxsize=None)
def direct(name: str) -> SystemModel:
    """Return the single-chain model (direct route) of variant ``name`` (cached)."""
    return derive_direct(system(name))


@functools.lru_cache(maxsize=None)
def numeric(name: str, route: str = 'composed', backend: str = 'auto') -> NumericModel:
    """
    Return the compiled model of variant ``name`` by ``route`` ('composed' or 'direct').

    ``backend`` is passed to :func:`compile_model`; 'auto' is what users get, 'lambda'
    compiles fastest (the symbolic-to-numeric step is the same for every backend).
    """
    return compile_model(composed(name) if route == 'composed' else direct(name),
                        backend=backend)


def random_state(model, rng: np.random.Generator, modal_scale: float = 0.2,
                 velocity_scale: float = 1.0):
    """Return a random state: joints ~ N(0, 1), modal coordinates ~ N(0, modal_scale**2)."""
    modal = set(model.system.large_arm.modal_names + model.system.small_arm.modal_names)
    scale = np.array([modal_scale if c in modal else 1.0 for c in model.coordinates])
    q = scale * rng.normal(size=len(scale))
    qd = velocity_scale * scale * rng.normal(size=len(scale))
    return q, qd


def random_rigid_text(seed: int, large_joints: int = 2, small_joints: int = 3,
                      prismatic: Mapping[str, int] = None) -> str:
    """
    Return the YAML text of a random rigid system with full inertias and rpy origins.

    Axes are random unit vectors, origins random translations and roll-pitch-yaw angles,
    masses, centres of mass and inertia tensors (``R diag(a) R^T`` with ``a`` satisfying
    the triangle inequality) random; ``prismatic`` maps an arm key (``'large_arm'``) to
    the index of its joint that is prismatic (default: joint 1 of the small arm).
    """
    rng = np.random.default_rng(seed)
    prismatic = {'small_arm': 1} if prismatic is None else prismatic

    def unit() -> list:
        v = rng.normal(size=3)
        return [float(x) for x in v / np.linalg.norm(v)]

    def inertia(mass: float) -> Dict[str, float]:
        a = rng.uniform(0.2, 1.0, size=3)
        a[2] = rng.uniform(abs(a[0] - a[1]) + 0.05, a[0] + a[1] - 0.05)
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        tensor = 0.05 * mass * q @ np.diag(a) @ q.T
        return {'ixx': float(tensor[0, 0]), 'iyy': float(tensor[1, 1]),
                'izz': float(tensor[2, 2]), 'ixy': float(tensor[0, 1]),
                'ixz': float(tensor[0, 2]), 'iyz': float(tensor[1, 2])}

    def arm(key: str, prefix: str, count: int) -> Dict[str, Any]:
        joints = []
        for k in range(count):
            mass = float(rng.uniform(0.5, 5.0))
            joints.append({
                'name': f'{prefix}{k}',
                'type': 'prismatic' if prismatic.get(key) == k else 'revolute',
                'axis': unit(),
                'origin': {'xyz': [float(x) for x in rng.uniform(-0.4, 0.4, size=3)],
                           'rpy': [float(x) for x in rng.uniform(-np.pi, np.pi, size=3)]},
                'link': {'name': f'{prefix}link{k}', 'mass': mass,
                         'com': [float(x) for x in rng.uniform(-0.2, 0.2, size=3)],
                         'inertia': inertia(mass)}})
        return {'name': prefix, 'joints': joints,
                'tip': {'xyz': [float(x) for x in rng.uniform(-0.3, 0.3, size=3)],
                        'rpy': [float(x) for x in rng.uniform(-np.pi, np.pi, size=3)]}}

    gravity = rng.normal(size=3)
    doc = {'name': f'random_rigid_{seed}',
           'gravity': [float(x) for x in 9.81 * gravity / np.linalg.norm(gravity)],
           'parameters': {},
           'large_arm': arm('large_arm', 'a', large_joints),
           'small_arm': arm('small_arm', 'b', small_joints)}
    return yaml.safe_dump(doc, sort_keys=False)


def assert_same(actual, desired, rtol, label=''):
    """Assert equality relative to the largest entry of ``desired``."""
    desired = np.asarray(desired, dtype=float)
    scale = max(float(np.max(np.abs(desired))), 1e-12)
    assert_allclose(actual, desired, rtol=rtol, atol=rtol * scale, err_msg=label)
