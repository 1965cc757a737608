"""Test loading and validating system descriptions (YAML contract and limits)."""

import copy
import dataclasses
import math
from pathlib import Path

from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import pytest
import symengine as se
import yaml

from serialdyn_ros.core.description import (
    arm_from_document, ClampedFree, DescriptionError, FlexibleLink, load_system,
    MAX_DOCUMENT_BYTES, Polynomial, read_document, RigidLink, System,
    system_from_document)
from serialdyn_ros.core.expressions import symbol

CONFIG = Path(__file__).resolve().parent.parent / 'config'
DELETE = object()


def base_doc() -> dict:
    """Return a small valid document: a flexible link, defaults, three small joints."""
    return {
        'name': 'test_system',
        'gravity': [0, 0, '-g0'],
        'parameters': {'g0': 9.81, 'm1': 2.0, 'len1': 1.5, 'rho': 3.0, 'EI': 100.0,
                       'a': 0.3, 'ix': 0.01},
        'large_arm': {
            'name': 'big',
            'joints': [
                {'name': 'j1', 'type': 'revolute', 'axis': [0, 0, 1],
                 'link': {'name': 'beam',
                          'flexible': {'length': 'len1', 'mass_per_length': 'rho',
                                       'flexural_rigidity': 'EI', 'modes': 2}}},
                {'name': 'j2', 'type': 'prismatic', 'axis': [1, 0, 0],
                 'origin': {'xyz': ['a', 0, 0]}},
            ],
            'tip': {'xyz': ['a', 0, 0]},
        },
        'small_arm': {
            'name': 'small',
            'joints': [
                {'name': 'j3', 'type': 'revolute', 'axis': [0, 0, 1],
                 'origin': {'rpy': ['pi/2', 0, 0]}, 'link': {'name': 'link3'}},
                {'name': 'j4', 'type': 'revolute', 'axis': [0, 'sqrt(2)/2', 'sqrt(2)/2'],
                 'link': {'name': 'link4', 'mass': 'm1', 'com': ['a/2', 0, 0],
                          'inertia': {'izz': '2*ix', 'iyy': '2*ix'}}},
                {'name': 'j5', 'type': 'revolute', 'axis': [0, 0, 1],
                 'origin': {'xyz': ['a', 0, 0], 'rpy': [0, 0, 0]},
                 'link': {'name': 'link5', 'mass': 1.5, 'com': [0.1, 0, 0],
                          'inertia': {'ixx': 'ix', 'iyy': 0.02, 'izz': 0.02}}},
            ],
        },
    }


def mutate(doc: dict, keys: tuple, value) -> dict:
    """Return a copy of ``doc`` with the entry at ``keys`` set (or deleted)."""
    doc = copy.deepcopy(doc)
    node = doc
    for key in keys[:-1]:
        node = node[key]
    if value is DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return doc


def _load_error(doc) -> DescriptionError:
    """Return the error raised when validating ``doc``."""
    with pytest.raises(DescriptionError) as caught:
        system_from_document(doc)
    return caught.value


L0 = ('large_arm', 'joints', 0)
L1 = ('large_arm', 'joints', 1)
S0 = ('small_arm', 'joints', 0)
S1 = ('small_arm', 'joints', 1)
S2 = ('small_arm', 'joints', 2)
FLEX = L0 + ('link', 'flexible')
S2_INERTIA = S2 + ('link', 'inertia')

# (id, keys, new value, expected path, expected substring of the reason)
CATALOGUE = [
    ('gravity_short', ('gravity',), [0, 0], 'gravity', 'must be a list of 3 scalars'),
    ('gravity_missing', ('gravity',), DELETE, 'gravity', 'is required'),
    ('large_arm_missing', ('large_arm',), DELETE, 'large_arm', 'is required'),
    ('small_arm_not_mapping', ('small_arm',), [1, 2], 'small_arm', 'must be a mapping'),
    ('unknown_top_key', ('gravty',), [0, 0, 0], '', "unknown key 'gravty'"),
    ('name_not_string', ('name',), 5, 'name', 'must be a non-empty string'),
    ('parameters_not_mapping', ('parameters',), [1, 2], 'parameters', 'mapping'),
    ('parameter_string', ('parameters', 'm1'), 'abc', 'parameters.m1',
     'must be a finite number'),
    ('parameter_yaml11_exponent', ('parameters', 'm1'), '2.0e4', 'parameters.m1',
     'write 2.0e+4'),
    ('parameter_nan', ('parameters', 'm1'), math.nan, 'parameters.m1', 'finite'),
    ('parameter_bool', ('parameters', 'm1'), True, 'parameters.m1', 'finite number'),
    ('parameter_reserved', ('parameters', 'pi'), 3.0, 'parameters.pi', 'reserved'),
    ('parameter_not_identifier', ('parameters', '2x'), 3.0, 'parameters.2x',
     'must be an identifier'),
    ('parameter_is_coordinate', ('parameters', 'j2'), 1.0, 'large_arm.joints[1].name',
     'also a parameter name'),
    ('parameter_is_velocity', ('parameters', 'j2_dot'), 1.0, 'large_arm.joints[1].name',
     'clashes with the velocity'),
    ('unknown_joint_type', L1 + ('type',), 'spherical', 'large_arm.joints[1].type',
     "must be 'revolute', 'prismatic' or 'fixed'"),
    ('joint_type_missing', L1 + ('type',), DELETE, 'large_arm.joints[1].type',
     'is required'),
    ('zero_axis', L1 + ('axis',), [0, 0, 0], 'large_arm.joints[1].axis',
     'must not be the zero vector'),
    ('non_unit_axis', L1 + ('axis',), [1, 1, 0], 'large_arm.joints[1].axis',
     'must be a unit vector'),
    ('axis_with_parameter', L1 + ('axis',), ['cos(a)', 'sin(a)', 0], 'large_arm.joints[1].axis[0]',
     'must be constant'),
    ('axis_wrong_type', L1 + ('axis',), 'z', 'large_arm.joints[1].axis',
     'must be a list of 3 scalars'),
    ('negative_mass', S2 + ('link', 'mass'), -1.0, 'small_arm.joints[2].link.mass',
     'must be >= 0'),
    ('negative_mass_expression', S2 + ('link', 'mass'), '1 - m1',
     'small_arm.joints[2].link.mass', 'must be >= 0'),
    ('infinite_mass', S2 + ('link', 'mass'), math.inf, 'small_arm.joints[2].link.mass',
     'must be finite'),
    ('mass_overflow_text', S2 + ('link', 'mass'), '1e999', 'small_arm.joints[2].link.mass',
     'must be finite'),
    ('non_psd_inertia', S2_INERTIA + ('ixy',), 0.1, 'small_arm.joints[2].link.inertia',
     'positive semi-definite'),
    ('negative_moment', S2_INERTIA + ('ixx',), -0.01, 'small_arm.joints[2].link.inertia',
     'positive semi-definite'),
    ('massless_with_inertia', S2 + ('link', 'mass'), 0, 'small_arm.joints[2].link.inertia',
     'massless link must have zero inertia'),
    ('inertia_unknown_name', S2_INERTIA + ('ixx',), 'foo',
     'small_arm.joints[2].link.inertia.ixx',
     "must be a number or parameter name, got 'foo'"),
    ('inertia_unknown_key', S2_INERTIA + ('ixxx',), 0.0, 'small_arm.joints[2].link.inertia',
     "unknown key 'ixxx'"),
    ('inertia_not_mapping', S2_INERTIA, [0.1, 0.1, 0.1], 'small_arm.joints[2].link.inertia',
     'must be a mapping'),
    ('duplicate_joint', S1 + ('name',), 'j1', 'small_arm.joints[1].name',
     "duplicate coordinate name 'j1' (also used at large_arm.joints[0].name)"),
    ('duplicate_in_arm', L1 + ('name',), 'j1', 'large_arm.joints[1].name',
     "duplicate coordinate name 'j1'"),
    ('duplicate_mode_and_joint', FLEX + ('mode_names',), ['j3', 'beam_m2'],
     'small_arm.joints[0].name',
     "duplicate coordinate name 'j3' (also used at "
     'large_arm.joints[0].link.flexible.mode_names[0]'),
    ('duplicate_default_mode', L1 + ('name',), 'beam_mode2', 'large_arm.joints[1].name',
     "duplicate coordinate name 'beam_mode2'"),
    ('duplicate_link', S1 + ('link', 'name'), 'beam', 'small_arm.joints[1].link.name',
     "duplicate link name 'beam'"),
    ('duplicate_default_link', S1 + ('link', 'name'), 'j2_link',
     'small_arm.joints[1].link.name', "duplicate link name 'j2_link'"),
    ('unknown_parameter_tip', ('large_arm', 'tip', 'xyz'), ['b', 0, 0],
     'large_arm.tip.xyz[0]', "unknown parameter 'b'"),
    ('unknown_parameter_in_expression', ('gravity',), [0, 0, '-g00*2'], 'gravity[2]',
     "unknown parameter 'g00'"),
    ('unsafe_import', S2 + ('link', 'mass'), "__import__('os').getpid()",
     'small_arm.joints[2].link.mass', 'attribute access is not allowed'),
    ('unsafe_call', S2 + ('link', 'mass'), "__import__('os')",
     'small_arm.joints[2].link.mass', "'__import__' is not an allowed function"),
    ('unsafe_lambda', S2 + ('link', 'com'), ['(lambda: 1)()', 0, 0],
     'small_arm.joints[2].link.com[0]', 'may be called'),
    ('exponent_bomb', S2 + ('link', 'mass'), '9**9**9', 'small_arm.joints[2].link.mass',
     'larger than 16'),
    ('complex_mass', S2 + ('link', 'mass'), 'sqrt(-m1)', 'small_arm.joints[2].link.mass',
     'does not evaluate to a finite real number (got'),
    ('division_by_zero', S2 + ('link', 'com'), ['a/0', 0, 0],
     'small_arm.joints[2].link.com[0]', 'division by zero'),
    ('com_short', S2 + ('link', 'com'), [0, 0], 'small_arm.joints[2].link.com',
     'must be a list of 3 scalars'),
    ('zero_modes', FLEX + ('modes',), 0, 'large_arm.joints[0].link.flexible.modes',
     'must be between 1 and 10'),
    ('too_many_modes', FLEX + ('modes',), 11, 'large_arm.joints[0].link.flexible.modes',
     'must be between 1 and 10'),
    ('bool_modes', FLEX + ('modes',), True, 'large_arm.joints[0].link.flexible.modes',
     'must be an integer'),
    ('float_modes', FLEX + ('modes',), 2.0, 'large_arm.joints[0].link.flexible.modes',
     'must be an integer'),
    ('zero_length', FLEX + ('length',), 'len1 - 1.5',
     'large_arm.joints[0].link.flexible.length', 'must be positive'),
    ('negative_rigidity', FLEX + ('flexural_rigidity',), '-EI',
     'large_arm.joints[0].link.flexible.flexural_rigidity', 'must be positive'),
    ('zero_mass_per_length', FLEX + ('mass_per_length',), 0,
     'large_arm.joints[0].link.flexible.mass_per_length', 'must be positive'),
    ('length_missing', FLEX + ('length',), DELETE,
     'large_arm.joints[0].link.flexible.length', 'is required'),
    ('bad_bending', FLEX + ('bending',), 'x', 'large_arm.joints[0].link.flexible.bending',
     "must be 'y' or 'z'"),
    ('bad_tip_rotation', FLEX + ('tip_rotation',), 'yes',
     'large_arm.joints[0].link.flexible.tip_rotation', 'must be true or false'),
    ('unknown_shape', FLEX + ('shape',), 'pinned', 'large_arm.joints[0].link.flexible.shape',
     "must be 'clamped_free'"),
    ('polynomial_wrong_count', FLEX + ('shape',), {'polynomial': [[1, 0]]},
     'large_arm.joints[0].link.flexible.shape.polynomial', 'must be a list of 2'),
    ('polynomial_empty_row', FLEX + ('shape',), {'polynomial': [[], [1]]},
     'large_arm.joints[0].link.flexible.shape.polynomial[0]', 'non-empty list'),
    ('polynomial_all_zero', FLEX + ('shape',), {'polynomial': [[1, 'a'], [0, '0*a']]},
     'large_arm.joints[0].link.flexible.shape.polynomial[1]', 'all coefficients are zero'),
    ('polynomial_not_list', FLEX + ('shape',), {'polynomial': 3},
     'large_arm.joints[0].link.flexible.shape.polynomial', 'must be a list of 2'),
    ('polynomial_unknown_key', FLEX + ('shape',), {'polynomials': [[1], [1]]},
     'large_arm.joints[0].link.flexible.shape', "unknown key 'polynomials'"),
    ('polynomial_bad_coefficient', FLEX + ('shape',), {'polynomial': [[1], ['c']]},
     'large_arm.joints[0].link.flexible.shape.polynomial[1][0]', "unknown parameter 'c'"),
    ('mode_names_wrong_length', FLEX + ('mode_names',), ['only_one'],
     'large_arm.joints[0].link.flexible.mode_names', 'must be a list of 2 name(s)'),
    ('mode_name_dot', FLEX + ('mode_names',), ['q_dot', 'q2'],
     'large_arm.joints[0].link.flexible.mode_names[0]', "must not end with '_dot'"),
    ('mode_name_not_identifier', FLEX + ('mode_names',), ['q 1', 'q2'],
     'large_arm.joints[0].link.flexible.mode_names[0]', 'must be an identifier'),
    ('flexible_and_mass', L0 + ('link', 'mass'), 3.0, 'large_arm.joints[0].link',
     'not both'),
    ('flexible_not_mapping', FLEX, 'yes', 'large_arm.joints[0].link.flexible',
     'must be a mapping'),
    ('flexible_unknown_key', FLEX + ('lenght',), 2.0, 'large_arm.joints[0].link.flexible',
     "unknown key 'lenght'"),
    ('empty_arm', ('small_arm', 'joints'), [], 'small_arm.joints',
     'must list at least one joint'),
    ('joints_not_list', ('small_arm', 'joints'), {'name': 'j'}, 'small_arm.joints',
     'must be a list of joints'),
    ('joints_missing', ('small_arm', 'joints'), DELETE, 'small_arm.joints', 'is required'),
    ('unknown_joint_key', L1 + ('axes',), [1, 0, 0], 'large_arm.joints[1]',
     "unknown key 'axes'"),
    ('unknown_arm_key', ('large_arm', 'tips'), {}, 'large_arm', "unknown key 'tips'"),
    ('unknown_link_key', S2 + ('link', 'masss'), 1.0, 'small_arm.joints[2].link',
     "unknown key 'masss'"),
    ('unknown_origin_key', L1 + ('origin', 'xyzz'), [0, 0, 0], 'large_arm.joints[1].origin',
     "unknown key 'xyzz'"),
    ('origin_not_mapping', L1 + ('origin',), [0, 0, 0], 'large_arm.joints[1].origin',
     'must be a mapping'),
    ('link_without_name', S2 + ('link', 'name'), DELETE, 'small_arm.joints[2].link.name',
     'is required'),
    ('joint_name_not_identifier', S0 + ('name',), 'j 3', 'small_arm.joints[0].name',
     'must be an identifier'),
    ('joint_name_velocity_suffix', S0 + ('name',), 'j3_dot', 'small_arm.joints[0].name',
     "must not end with '_dot'"),
    ('joint_name_reserved', S0 + ('name',), 'pi', 'small_arm.joints[0].name', 'reserved'),
    ('joint_name_number', S0 + ('name',), 3, 'small_arm.joints[0].name',
     'must be an identifier'),
    ('joint_not_mapping', S0, 'j3', 'small_arm.joints[0]', 'must be a mapping'),
    ('default_link_name_clash', S2 + ('link', 'name'), 'j2_link',
     'small_arm.joints[2].link.name',
     "duplicate link name 'j2_link' (also used at large_arm.joints[1].name "
     '(default link name))'),
    ('default_mode_name_not_identifier', L0 + ('link', 'name'), 'my beam',
     'large_arm.joints[0].link.name', 'must be an identifier'),
    ('parameter_huge_int', ('parameters', 'm1'), 10 ** 400, 'parameters.m1',
     'must be a finite number'),
    # Additions (second wave): fixed joints, armature, friction, damping, stiffening.
    ('fixed_with_axis', L1 + ('type',), 'fixed', 'large_arm.joints[1].axis',
     'a fixed joint has no coordinate, so no axis'),
    ('fixed_with_armature', S0, {'name': 'w', 'type': 'fixed', 'armature': 0.1},
     'small_arm.joints[0].armature', 'a fixed joint has no coordinate'),
    ('fixed_with_friction', S0, {'name': 'w', 'type': 'fixed', 'friction': {'viscous': 1}},
     'small_arm.joints[0].friction', 'a fixed joint has no coordinate'),
    ('fixed_name_clash', S0, {'name': 'j1', 'type': 'fixed'}, 'small_arm.joints[0].name',
     "duplicate joint name 'j1' (also used at large_arm.joints[0].name)"),
    ('fixed_name_empty', S0, {'name': '', 'type': 'fixed'}, 'small_arm.joints[0].name',
     'must be a non-empty string'),
    ('only_fixed_joints', ('small_arm', 'joints'), [{'name': 'w', 'type': 'fixed'}],
     'small_arm.joints', 'at least one joint that is not fixed'),
    ('negative_armature', S1 + ('armature',), '-a', 'small_arm.joints[1].armature',
     'must be >= 0'),
    ('armature_unknown_name', S1 + ('armature',), 'J9', 'small_arm.joints[1].armature',
     "unknown parameter 'J9'"),
    ('friction_not_mapping', S1 + ('friction',), 0.3, 'small_arm.joints[1].friction',
     'must be a mapping {viscous: b}'),
    ('friction_unknown_key', S1 + ('friction',), {'coulomb': 0.3},
     'small_arm.joints[1].friction', "unknown key 'coulomb' (allowed: viscous)"),
    ('friction_negative', S1 + ('friction',), {'viscous': -0.3},
     'small_arm.joints[1].friction.viscous', 'must be >= 0'),
    ('damping_wrong_count', FLEX + ('damping_ratio',), [0.01],
     'large_arm.joints[0].link.flexible.damping_ratio', 'a list of 2 scalar(s), one per mode'),
    ('damping_negative', FLEX + ('damping_ratio',), [0.01, '-a'],
     'large_arm.joints[0].link.flexible.damping_ratio[1]', 'must be >= 0'),
    ('damping_negative_scalar', FLEX + ('damping_ratio',), -0.01,
     'large_arm.joints[0].link.flexible.damping_ratio', 'must be >= 0'),
    ('stiffening_not_bool', FLEX + ('geometric_stiffening',), 'yes',
     'large_arm.joints[0].link.flexible.geometric_stiffening', 'must be true or false'),
    ('clamped_mass_unknown_key', FLEX + ('shape',), {'clamped_mass': {'mass': 1}},
     'large_arm.joints[0].link.flexible.shape.clamped_mass', "unknown key 'mass'"),
    ('clamped_mass_negative', FLEX + ('shape',), {'clamped_mass': {'tip_inertia': '-a'}},
     'large_arm.joints[0].link.flexible.shape.clamped_mass.tip_inertia', 'must be >= 0'),
    ('clamped_mass_not_mapping', FLEX + ('shape',), {'clamped_mass': 2.0},
     'large_arm.joints[0].link.flexible.shape.clamped_mass', 'must be a mapping'),
    ('two_mode_families', FLEX + ('shape',), {'clamped_mass': {}, 'polynomial': [[1], [1]]},
     'large_arm.joints[0].link.flexible.shape', 'give one mode family'),
    ('strict_inertia_not_bool', ('strict_inertia',), 1, 'strict_inertia',
     'must be true or false'),
]


@pytest.mark.parametrize('keys,value,path,reason', [c[1:] for c in CATALOGUE],
                         ids=[c[0] for c in CATALOGUE])
def test_malformed_catalogue(keys, value, path, reason):
    error = _load_error(mutate(base_doc(), keys, value))
    assert error.path == path, str(error)
    assert reason in error.reason, str(error)


def test_catalogue_is_large():
    assert len(CATALOGUE) >= 30


def test_base_document_is_valid():
    system = system_from_document(base_doc(), source='memory')
    assert isinstance(system, System)
    assert system.source == 'memory'
    assert system.coordinate_names == ('j1', 'j2', 'beam_mode1', 'beam_mode2',
                                       'j3', 'j4', 'j5')
    beam = system.large_arm.joints[0].link
    assert isinstance(beam, FlexibleLink)
    assert beam.modes == 2 and beam.bending == 'y' and beam.tip_rotation is True
    assert isinstance(beam.shape, ClampedFree)
    assert system.large_arm.joints[1].link == RigidLink(name='j2_link')
    assert system.small_arm.joints[0].origin.rpy[0] == se.pi / 2
    assert system.small_arm.joints[1].axis[1] == se.sqrt(2) / 2
    assert system.gravity == (0, 0, -symbol('g0'))
    assert system.parameters['g0'] == 9.81
    with pytest.raises(TypeError):
        system.parameters['g0'] = 1.0


def test_polynomial_shape_and_mode_names():
    doc = mutate(base_doc(), FLEX + ('shape',), {'polynomial': [[1, 'a'], [0, 1.5]]})
    doc = mutate(doc, FLEX + ('mode_names',), ['w1', 'w2'])
    doc = mutate(doc, FLEX + ('tip_rotation',), False)
    doc = mutate(doc, FLEX + ('bending',), 'z')
    beam = system_from_document(doc).large_arm.joints[0].link
    assert isinstance(beam.shape, Polynomial)
    assert beam.shape.coefficients == ((1, symbol('a')), (0, se.RealDouble(1.5)))
    assert beam.mode_names == ('w1', 'w2')
    assert beam.tip_rotation is False and beam.bending == 'z'


def test_top_level_must_be_a_mapping():
    error = _load_error([1, 2])
    assert error.path == '' and 'must be a mapping' in error.reason


def test_arm_from_document():
    parameters = {'a': 0.5, 'm1': 1.0, 'ix': 0.01}
    arm = arm_from_document(base_doc()['small_arm'], parameters, 'small_arm')
    assert arm.name == 'small'
    assert arm.coordinate_names == ('j3', 'j4', 'j5')
    with pytest.raises(DescriptionError) as caught:
        arm_from_document(base_doc()['small_arm'], {'a': 0.5}, 'small_arm')
    assert caught.value.path == 'small_arm.joints[1].link.mass'


# -- the shipped configurations -----------------------------------------------------


def test_mobile_manipulator_loads():
    path = CONFIG / 'mobile_manipulator.yaml'
    system = load_system(path)
    assert system.name == 'mobile_manipulator'
    assert system.source == str(path)
    assert system.coordinate_names == ('base_x', 'base_y', 'base_yaw', 'shoulder_yaw',
                                       'shoulder_pitch', 'elbow')
    assert system.gravity == (0, 0, -symbol('g0'))
    large, small = system.large_arm, system.small_arm
    assert [j.type for j in large.joints] == ['prismatic', 'prismatic', 'revolute']
    assert large.joints[2].link.mass == symbol('m3')
    assert large.joints[2].link.inertia.izz == symbol('I3z')
    assert large.tip.xyz == (symbol('L3'), 0, 0)
    assert small.joints[0].link.mass == 0
    assert small.joints[1].origin.rpy == (se.pi / 2, 0, 0)
    upper = small.joints[1].link
    assert (upper.mass, upper.com) == (symbol('m5'), (symbol('L5c'), 0, 0))
    assert (upper.inertia.ixx, upper.inertia.iyy, upper.inertia.izz) == (
        symbol('I5x'), symbol('I5y'), symbol('I5z'))
    assert small.joints[2].origin.xyz == (symbol('L5'), 0, 0)
    assert str(small.joints[2].link.com[0]) == 'L6c'
    assert all(j.axis == (0, 0, 1) for j in small.joints)


def test_macro_micro_loads():
    system = load_system(str(CONFIG / 'macro_micro.yaml'))
    assert system.coordinate_names == ('ralf_joint1', 'ralf_joint2', 'ralf_link1_mode1',
                                       'ralf_link2_mode1', 'sam_joint1', 'sam_joint2')
    assert system.gravity == (0, -symbol('g0'), 0)
    for joint, k in zip(system.large_arm.joints, (1, 2)):
        link = joint.link
        assert isinstance(link, FlexibleLink)
        assert link.length == symbol(f'l{k}')
        assert link.modes == 1 and link.bending == 'y' and link.tip_rotation
        assert isinstance(link.shape, ClampedFree)
        assert joint.origin.xyz == (0, 0, 0) and joint.origin.rpy == (0, 0, 0)
    link3 = system.small_arm.joints[0].link
    assert link3.inertia.izz == symbol('d3') - symbol('m3') * symbol('l3c') ** 2
    assert system.small_arm.joints[1].origin.xyz == (symbol('l3'), 0, 0)


def test_configs_read_as_text_too():
    for name in ('mobile_manipulator.yaml', 'macro_micro.yaml'):
        from_text = load_system((CONFIG / name).read_text())
        assert from_text.source is None
        assert from_text == dataclasses.replace(load_system(CONFIG / name), source=None)


# -- sources, YAML errors and resource limits ----------------------------------------


def test_read_document_from_text_and_path(tmp_path):
    assert read_document('a: 1\n') == {'a': 1}
    assert read_document('a: 1') == {'a': 1}
    target = tmp_path / 'with:colon.yaml'
    target.write_text('b: [1, 2]\n')
    assert read_document(str(target)) == {'b': [1, 2]}
    assert read_document(target) == {'b': [1, 2]}


def test_nonexistent_file():
    with pytest.raises(DescriptionError) as caught:
        load_system('no_such_dir/nope.yaml')
    assert caught.value.path == ''
    assert "cannot read 'no_such_dir/nope.yaml': No such file" in str(caught.value)
    with pytest.raises(DescriptionError, match='No such file'):
        read_document(Path('/nonexistent/system.yaml'))


def test_directory_is_not_a_file(tmp_path):
    with pytest.raises(DescriptionError, match='cannot read'):
        read_document(tmp_path)


def test_invalid_yaml_reports_line_and_column():
    with pytest.raises(DescriptionError) as caught:
        load_system('name: x\ngravity: [0, 0\nlarge_arm: {\n')
    assert 'invalid YAML' in caught.value.reason
    assert 'line' in caught.value.reason and 'column' in caught.value.reason
    with pytest.raises(DescriptionError, match=r'line 2, column 5'):
        read_document('a: 1\nb: c: d\n')


@pytest.mark.parametrize('text,reason', [
    ('- 1\n- 2\n', 'must be a mapping'),
    ('just text\n', 'must be a mapping'),
    ('\n', 'is empty'),
    ('# only a comment\n', 'is empty'),
    ('a: !!python/object:os.system {}\n', 'invalid YAML'),
    ('a: !!binary "not base64!"\n', 'invalid YAML'),
    ('a: 2020-13-45\n', 'invalid YAML'),
    ('? [1, 2]\n: x\n', 'invalid YAML'),
    ('b: ' + '[' * 70 + ']' * 70 + '\n', 'nested more than 64'),
    ('a: ' + '[' * 5000 + ']' * 5000 + '\n', 'nested more than 64'),
    ('a: &a [*a]\n', 'nested more than 64'),
    ('a: "\x1f"\n', 'invalid YAML'),
])
def test_bad_documents(text, reason):
    with pytest.raises(DescriptionError) as caught:
        read_document(text)
    assert reason in caught.value.reason


def test_wrong_source_type():
    with pytest.raises(DescriptionError, match='file path or YAML text'):
        read_document(42)


def alias_bomb(levels: int = 10) -> str:
    """Return a YAML billion-laughs document: ``10**levels`` nodes once expanded."""
    lines = ['a0: &a0 [x, x, x, x, x, x, x, x, x, x]']
    for k in range(1, levels):
        refs = ', '.join([f'*a{k - 1}'] * 10)
        lines.append(f'a{k}: &a{k} [{refs}]')
    return '\n'.join(lines) + '\n'


def test_yaml_alias_bomb_is_refused_by_the_node_count():
    # 10**10 nodes once expanded: refused by the loader's node count, before expanding it
    # (how fast: bench/bench_refusal.py)
    with pytest.raises(DescriptionError) as caught:
        load_system(alias_bomb())
    assert 'more than 100000 nodes' in caught.value.reason


def test_recursive_alias_is_refused():
    with pytest.raises(DescriptionError, match='nested more than'):
        read_document('a: &a [*a]\n')


def test_oversize_text_and_file(tmp_path):
    # refused by size, before parsing (how fast: bench/bench_refusal.py)
    text = 'a: 1\n' + '#' * MAX_DOCUMENT_BYTES
    with pytest.raises(DescriptionError, match='larger than'):
        read_document(text)
    big = tmp_path / 'big.yaml'
    big.write_text(text)
    with pytest.raises(DescriptionError, match='larger than'):
        load_system(big)


def test_non_utf8_file(tmp_path):
    target = tmp_path / 'latin.yaml'
    target.write_bytes(b'name: \xe9\xff\n')
    with pytest.raises(DescriptionError, match='not UTF-8'):
        read_document(target)


# -- property tests -----------------------------------------------------------------


def _entry_paths(node, prefix=()):
    """Yield the key paths of every entry of a nested document."""
    if isinstance(node, dict):
        items = node.items()
    elif isinstance(node, list):
        items = enumerate(node)
    else:
        return
    for key, child in items:
        yield prefix + (key,)
        yield from _entry_paths(child, prefix + (key,))


PATHS = list(_entry_paths(base_doc()))

SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-5, 5), st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.sampled_from(['pi', 'a', 'm1', '-1', 'foo', '1/0', 'sqrt(-1)', '9**9**9', 'y', 'z',
                     'revolute', 'prismatic', 'clamped_free', 'j1', 'beam', 'a*len1',
                     'beam_mode1', '__import__("os")', '']))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4),
    st.dictionaries(st.one_of(st.text(max_size=8), st.sampled_from(
        ['name', 'mass', 'xyz', 'rpy', 'polynomial', 'ixx', 'flexible', 'length'])),
        inner, max_size=4)), max_leaves=8)
MUTATION = st.tuples(st.sampled_from(PATHS), st.one_of(st.just(DELETE), VALUES))


def mutated_doc(mutations):
    """Return the base document with the applicable mutations applied (others skipped)."""
    doc = base_doc()
    for keys, value in mutations:
        try:
            doc = mutate(doc, keys, value)
        except (KeyError, IndexError, TypeError):
            continue
    return doc


@settings(max_examples=300, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(MUTATION, min_size=1, max_size=3))
def test_random_mutations_load_or_raise_description_error(mutations):
    doc = mutated_doc(mutations)
    try:
        system = system_from_document(doc)
    except DescriptionError as error:
        assert isinstance(error.reason, str) and error.reason
    else:
        assert isinstance(system, System)


@settings(max_examples=200, deadline=2000)
@given(st.text(max_size=200))
def test_random_yaml_text_loads_or_raises_description_error(text):
    try:
        load_system('\n' + text)
    except DescriptionError:
        pass


@settings(max_examples=100, deadline=2000)
@given(st.lists(MUTATION, min_size=1, max_size=2))
def test_mutated_yaml_round_trip(mutations):
    doc = mutated_doc(mutations)
    text = yaml.safe_dump(doc)
    try:
        load_system(text)
    except DescriptionError:
        pass


# -- Additions (second wave) ---------------------------------------------------------------


def test_new_fields_default_to_the_old_meaning():
    """A description without the new fields gets zeros, False and no fixed joints."""
    system = system_from_document(base_doc())
    assert system.strict_inertia is False and system.warnings == ()
    for arm in (system.large_arm, system.small_arm):
        assert arm.moving_joints == arm.joints
        for joint in arm.joints:
            assert not joint.is_fixed
            assert joint.armature == 0 and joint.viscous_friction == 0
    beam = system.large_arm.joints[0].link
    assert beam.damping_ratio == (0, 0) and beam.geometric_stiffening is False


def test_new_fields_are_parsed():
    """Armature, friction (zero), damping (zero), fixed joints and clamped_mass parse."""
    doc = base_doc()
    doc['parameters']['J4'] = 0.25
    doc['small_arm']['joints'][1]['armature'] = '2*J4'
    doc['small_arm']['joints'][1]['friction'] = {'viscous': 0}
    doc['large_arm']['joints'][0]['link']['flexible']['damping_ratio'] = [0, '0*a']
    doc['small_arm']['joints'].insert(0, {
        'name': 'tool-weld', 'type': 'fixed', 'origin': {'xyz': [0, 0, 'a']},
        'link': {'name': 'adapter', 'mass': 0.5,
                 'inertia': {'ixx': 1e-3, 'iyy': 1e-3, 'izz': 1e-3}}})
    system = system_from_document(doc)
    small = system.small_arm
    weld = small.joints[0]
    assert weld.is_fixed and weld.axis is None and weld.type == 'fixed'
    assert weld.origin.xyz[2] == symbol('a') and float(weld.link.mass) == 0.5
    assert small.joint_names == ('j3', 'j4', 'j5')
    assert [j.name for j in small.moving_joints] == ['j3', 'j4', 'j5']
    assert small.joints[2].armature == 2 * symbol('J4')
    assert system.coordinate_names == ('j1', 'j2', 'beam_mode1', 'beam_mode2',
                                       'j3', 'j4', 'j5')
    beam = system.large_arm.joints[0].link
    assert len(beam.damping_ratio) == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        weld.armature = 1


def test_fixed_joint_cannot_carry_a_flexible_link():
    doc = base_doc()
    del doc['large_arm']['joints'][0]['axis']
    doc['large_arm']['joints'][0]['type'] = 'fixed'
    error = _load_error(doc)
    assert error.path == 'large_arm.joints[0].link.flexible'
    assert 'a fixed joint carries a rigid link' in error.reason


def test_damping_ratio_scalar_applies_to_every_mode():
    from serialdyn_ros.core.description import ClampedMass
    doc = base_doc()
    flexible = doc['large_arm']['joints'][0]['link']['flexible']
    flexible['damping_ratio'] = '0*a'
    flexible['shape'] = {'clamped_mass': None}
    assert system_from_document(doc).large_arm.joints[0].link.shape == ClampedMass()
    arm = arm_from_document(doc['large_arm'], doc['parameters'], 'large_arm')
    beam = arm.joints[0].link
    assert beam.damping_ratio == (0, 0)
    assert beam.shape == ClampedMass(tip_mass=None, tip_inertia=None)
    flexible['shape'] = {'clamped_mass': {'tip_mass': 'm1', 'tip_inertia': 0.5}}
    beam = arm_from_document(doc['large_arm'], doc['parameters'], 'large_arm').joints[0].link
    assert beam.shape == ClampedMass(tip_mass=symbol('m1'), tip_inertia=se.RealDouble(0.5))


def _planar_doc() -> dict:
    """Return the base document with the spec's planar chassis inertia on link5."""
    doc = base_doc()
    doc['small_arm']['joints'][2]['link']['inertia'] = {'ixx': 0, 'iyy': 0, 'izz': 'ix'}
    return doc


def test_planar_inertia_is_accepted_with_one_warning():
    """A PSD inertia that breaks the triangle inequality loads, with one warning."""
    system = system_from_document(_planar_doc())
    assert len(system.warnings) == 1
    assert system.warnings[0].startswith('small_arm.joints[2].link.inertia: ')
    assert 'triangle inequality' in system.warnings[0]


def test_strict_inertia_refuses_a_planar_inertia():
    doc = _planar_doc()
    doc['strict_inertia'] = True
    error = _load_error(doc)
    assert error.path == 'small_arm.joints[2].link.inertia'
    assert 'triangle inequality' in error.reason and 'strict_inertia' in error.reason
    doc = base_doc()
    doc['strict_inertia'] = True
    assert system_from_document(doc).strict_inertia is True


def test_planar_inertia_not_psd_stays_refused():
    doc = _planar_doc()
    doc['small_arm']['joints'][2]['link']['inertia']['ixx'] = -0.001
    error = _load_error(doc)
    assert error.path == 'small_arm.joints[2].link.inertia'
    assert 'positive semi-definite' in error.reason


def test_fingerprint_changes_with_every_new_field():
    """The cache key (description fingerprint) sees each new field, not the warnings."""
    from serialdyn_ros.core.cache import description_fingerprint
    doc = base_doc()
    doc['parameters']['J4'] = 0.25
    base = description_fingerprint(system_from_document(doc))
    variants = {
        'armature': mutate(doc, S1 + ('armature',), 'J4'),
        'strict_inertia': mutate(doc, ('strict_inertia',), True),
        'fixed joint': mutate(doc, ('small_arm', 'joints'),
                              [{'name': 'w', 'type': 'fixed', 'origin': {'xyz': [0, 0, 1]}}]
                              + doc['small_arm']['joints']),
    }
    prints = {name: description_fingerprint(system_from_document(v))
              for name, v in variants.items()}
    assert base not in prints.values() and len(set(prints.values())) == len(prints)
    # Fields refused until their physics lands still reach the fingerprint.
    large = arm_from_document(doc['large_arm'], doc['parameters'], 'large_arm')
    system = system_from_document(doc)
    beam = large.joints[0].link
    changed = [dataclasses.replace(beam, damping_ratio=(symbol('a'), 0)),
               dataclasses.replace(beam, geometric_stiffening=True)]
    joint = dataclasses.replace(large.joints[1], viscous_friction=symbol('a'))
    systems = [dataclasses.replace(system, large_arm=dataclasses.replace(
        large, joints=(dataclasses.replace(large.joints[0], link=link), large.joints[1])))
        for link in changed]
    systems.append(dataclasses.replace(system, large_arm=dataclasses.replace(
        large, joints=(large.joints[0], joint))))
    seen = {description_fingerprint(s) for s in systems}
    assert len(seen) == 3 and base not in seen
    planar = system_from_document(_planar_doc())
    assert description_fingerprint(planar) == description_fingerprint(
        dataclasses.replace(planar, warnings=()))
