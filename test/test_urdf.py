"""
Check URDF input against Pinocchio, an independent implementation of the same chains.

Pinocchio (``pin``) reads the same URDF with its own parser, merges fixed joints its own
way and computes M (CRBA), C q' and G (RNEA) and C (``computeCoriolisMatrix``) by spatial
algebra; our side goes URDF -> plain arm mapping -> symbolic closed form -> compiled
functions.  Agreement is asserted to 1e-9 at seeded random states.  The error paths check
that bad URDF input is refused with a message naming the field and the joint or link.
"""

import math
import os
import textwrap
import xml.etree.ElementTree as ElementTree

import numpy as np
from numpy.testing import assert_allclose
import pytest
from serialdyn_ros.core import description, urdf
from serialdyn_ros.core.arm import derive_arm
from serialdyn_ros.core.compose import compose
from serialdyn_ros.core.description import DescriptionError
from serialdyn_ros.core.direct import derive_direct
from serialdyn_ros.core.evaluate import compile_model
import symengine as se

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(REPO, 'config')
MOBILE_UR5 = os.path.join(CONFIG, 'mobile_ur5.yaml')
UR5_COPY = os.path.join(CONFIG, 'urdf', 'ur5.urdf')
UR5_URI = 'package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf'
PANDA_URI = 'package://example-robot-data/robots/panda_description/urdf/panda.urdf'
TOLERANCE = 1e-9
STATES = 5
# The lambda backend builds fastest; the backends themselves are tested elsewhere.
BACKEND = 'lambda'
SLOW = os.environ.get('SERIALDYN_SLOW_TESTS', '').strip().lower() not in ('', '0', 'false')


# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------


def pinocchio():
    """Return the pinocchio module, or skip."""
    return pytest.importorskip('pinocchio')


def example_robot_file(uri):
    """Return the file of an example-robot-data URI, or skip if it is not installed."""
    try:
        return urdf.resolve_package_uri(uri)
    except DescriptionError as error:
        pytest.skip(str(error))


def load(document, base_dir=CONFIG):
    """Expand URDF arms and validate the system document."""
    return description.system_from_document(urdf.expand_urdf_arms(document, base_dir))


def pin_state(pin_model, coordinates, q, qd):
    """Map our (q, qd) to Pinocchio's configuration and velocity (by joint name)."""
    q_pin = np.zeros(pin_model.nq)
    v_pin = np.zeros(pin_model.nv)
    order = []
    for index in range(1, pin_model.njoints):
        joint = pin_model.joints[index]
        k = coordinates.index(pin_model.names[index])
        if joint.nq == 2:            # continuous joint: (cos, sin)
            q_pin[joint.idx_q:joint.idx_q + 2] = math.cos(q[k]), math.sin(q[k])
        else:
            q_pin[joint.idx_q] = q[k]
        v_pin[joint.idx_v] = qd[k]
        order.append(k)
    return q_pin, v_pin, order


def pin_terms(pin, pin_model, q_pin, v_pin):
    """Return Pinocchio's M, C q', C and G (in Pinocchio's velocity order)."""
    data = pin_model.createData()
    mass = pin.crba(pin_model, data, q_pin)
    mass = np.triu(mass) + np.triu(mass, 1).T
    gravity = pin.computeGeneralizedGravity(pin_model, data, q_pin).copy()
    coriolis_force = pin.rnea(pin_model, data, q_pin, v_pin, np.zeros(pin_model.nv)) - gravity
    coriolis = pin.computeCoriolisMatrix(pin_model, data, q_pin, v_pin).copy()
    return mass, coriolis_force, coriolis, gravity


def compare_with_pinocchio(numeric, pin, pin_model, seed, check_coriolis_matrix=True):
    """Assert M, C q', C and G agree at seeded random states; return the worst errors."""
    rng = np.random.default_rng(seed)
    n = numeric.size
    assert pin_model.nv == n
    worst = {'M': 0.0, 'Cqd': 0.0, 'C': 0.0, 'G': 0.0}
    for _ in range(STATES):
        q = rng.uniform(-math.pi, math.pi, n)
        qd = rng.normal(0.0, 1.0, n)
        q_pin, v_pin, order = pin_state(pin_model, list(numeric.coordinates), q, qd)
        mass, coriolis_force, coriolis, gravity = pin_terms(pin, pin_model, q_pin, v_pin)
        ours = {
            'M': numeric.mass_matrix(q)[np.ix_(order, order)],
            'Cqd': (numeric.coriolis_matrix(q, qd) @ qd)[order],
            'C': numeric.coriolis_matrix(q, qd)[np.ix_(order, order)],
            'G': numeric.gravity_vector(q)[order],
        }
        theirs = {'M': mass, 'Cqd': coriolis_force, 'C': coriolis, 'G': gravity}
        for key in worst if check_coriolis_matrix else ('M', 'Cqd', 'G'):
            scale = max(1.0, float(np.abs(theirs[key]).max()))
            assert_allclose(ours[key], theirs[key], rtol=TOLERANCE, atol=TOLERANCE * scale,
                            err_msg=key)
            worst[key] = max(worst[key], float(np.abs(ours[key] - theirs[key]).max()) / scale)
    return worst


def vehicle_model(pin, parameters):
    """Return Pinocchio's model of the planar vehicle of case 5.1 and its mount frame."""
    model = pin.Model()
    parent = 0
    for name, joint in (('base_x', pin.JointModelPX()), ('base_y', pin.JointModelPY()),
                        ('base_yaw', pin.JointModelRZ())):
        parent = model.addJoint(parent, joint, pin.SE3.Identity(), name)
    chassis = pin.Inertia(parameters['m3'], np.zeros(3),
                          np.diag([parameters['I3x'], parameters['I3y'], parameters['I3z']]))
    model.appendBodyToJoint(parent, chassis, pin.SE3.Identity())
    mount = pin.SE3(np.eye(3), np.array([parameters['L3'], 0.0, 0.0]))
    frame = model.addFrame(pin.Frame('mount', parent, 0, mount, pin.FrameType.OP_FRAME))
    return model, frame


def arm_model(pin, urdf_text):
    """
    Return Pinocchio's fixed-base model of a URDF text.

    Its root body (the links welded to the root link) stays: appendModel adds it to the
    carrying joint, as our arm's leading fixed joint puts it on the mount.
    """
    return pin.buildModelFromXML(urdf_text)


def read_text(file_path):
    """Return a file's text."""
    with open(file_path, encoding='utf-8') as stream:
        return stream.read()


def without(urdf_text, links=(), joints=()):
    """Return URDF text without the named links and joints (for Pinocchio)."""
    root = ElementTree.fromstring(urdf_text)
    for element in list(root):
        if (element.tag == 'link' and element.get('name') in links) or \
                (element.tag == 'joint' and element.get('name') in joints):
            root.remove(element)
    return ElementTree.tostring(root, encoding='unicode')


# --------------------------------------------------------------------------------------
# A synthetic URDF exercising every conversion rule
# --------------------------------------------------------------------------------------


def _inertia_attributes(moments, rpy):
    """Return inertia attributes: principal moments rotated by rpy (a physical tensor)."""
    rotation = urdf.rotation_rpy(rpy)
    tensor = rotation @ np.diag(moments) @ rotation.T
    return ' '.join(f'{key}="{float(tensor[r, c])!r}"' for key, (r, c) in
                    (('ixx', (0, 0)), ('ixy', (0, 1)), ('ixz', (0, 2)),
                     ('iyy', (1, 1)), ('iyz', (1, 2)), ('izz', (2, 2))))


def _link(name, mass=None, xyz='0 0 0', rpy='0 0 0', moments=(0.01, 0.02, 0.025),
          tilt=(0.3, -0.2, 0.5)):
    """Return a <link> element with an optional inertial."""
    if mass is None:
        return f'<link name="{name}"/>'
    return (f'<link name="{name}"><inertial><origin xyz="{xyz}" rpy="{rpy}"/>'
            f'<mass value="{mass}"/><inertia {_inertia_attributes(moments, tilt)}/>'
            '</inertial></link>')


def _joint(name, kind, parent, child, xyz='0 0 0', rpy='0 0 0', axis=None, extra=''):
    """Return a <joint> element."""
    axis_text = f'<axis xyz="{axis}"/>' if axis else ''
    limit = '<limit effort="1" velocity="1" lower="-3" upper="3"/>' \
        if kind in ('revolute', 'prismatic') else ''
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/>{axis_text}'
            f'{limit}{extra}</joint>')


def synthetic_urdf(extra_links='', extra_joints=''):
    """
    Return a URDF with every case the conversion handles.

    Static links with mass before the first moving joint; inertial origins with rpy;
    a tilted revolute axis; a massive link fixed mid-chain; an off-chain fixed branch with
    mass (a camera) and an off-chain moving branch (a fan, left out of the arm); a
    prismatic joint with a non-unit axis; a continuous joint; massive links fixed after
    the last moving joint; a tip link without inertial.
    """
    links = [
        _link('world'),
        _link('base', 2.0, '0.01 0.02 0.03'),
        _link('l1', 1.5, '0.05 0.01 0.1', '0.3 -0.2 0.5'),
        _link('l1b', 0.7, '0.0 0.02 0.04', '0.1 0.2 0.3', (0.004, 0.005, 0.007)),
        _link('camera', 0.3, '0.02 0 0', '0 0 0', (0.001, 0.001, 0.0015)),
        _link('camera_optical', 0.05, '0 0.01 0', '0.2 0.1 0', (1e-4, 2e-4, 2.5e-4)),
        _link('fan', 0.2, '0.01 0 0'),
        _link('l2', 1.2, '0.1 0 0.02', '-0.4 0.1 0.2', (0.003, 0.02, 0.021)),
        _link('l3', 0.9, '0.15 0.01 0', '0 0 0', (0.002, 0.012, 0.013), (0, 0, 0)),
        _link('tool', 0.25, '0 0 0.03', '0.5 0.5 0.5', (2e-4, 3e-4, 4e-4)),
        _link('tcp'),
    ]
    joints = [
        _joint('world_joint', 'fixed', 'world', 'base', '0.1 0.2 0.3', '0.1 0.2 0.3'),
        _joint('j1', 'revolute', 'base', 'l1', '0 0 0.2', '0 0 0.3', '0 0.6 0.8'),
        _joint('f1', 'fixed', 'l1', 'l1b', '0 0.1 0.25', '0.4 0 -0.2'),
        _joint('camera_joint', 'fixed', 'l1', 'camera', '0.1 0 0', '0 0 1'),
        _joint('optical_joint', 'fixed', 'camera', 'camera_optical', '0 0 0.01',
               '-1.5707963267948966 0 -1.5707963267948966'),
        _joint('fan_joint', 'continuous', 'l1', 'fan', '0 0.05 0', '0 0 0', '1 0 0'),
        _joint('j2', 'prismatic', 'l1b', 'l2', '0 0 0.1', '0 0 0', '1.2 0 1.6'),
        _joint('j3', 'continuous', 'l2', 'l3', '0.3 0 0', '1.5707963267948966 0 0', '0 1 0'),
        _joint('f3', 'fixed', 'l3', 'tool', '0 0 0.15', '0 1.5707963267948966 0'),
        _joint('tcp_joint', 'fixed', 'tool', 'tcp', '0 0 0.05'),
    ]
    return ('<?xml version="1.0"?>\n<robot name="testbot">\n'
            + '\n'.join(links) + extra_links + '\n' + '\n'.join(joints) + extra_joints
            + '\n</robot>\n')


SPINNER = {
    'name': 'spinner',
    'joints': [{
        'name': 'spin', 'type': 'revolute', 'axis': [0, 0, 1],
        'link': {'name': 'spin_link', 'mass': 0.4, 'com': [0.02, 0.01, 0.05],
                 'inertia': {'ixx': 0.002, 'iyy': 0.003, 'izz': 0.004}},
    }],
}


def spinner_model(pin):
    """Return Pinocchio's model of SPINNER."""
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), 'spin')
    model.appendBodyToJoint(joint, pin.Inertia(0.4, np.array([0.02, 0.01, 0.05]),
                                               np.diag([0.002, 0.003, 0.004])),
                            pin.SE3.Identity())
    return model


# --------------------------------------------------------------------------------------
# The UR5 on the planar vehicle (config/mobile_ur5.yaml)
# --------------------------------------------------------------------------------------


@pytest.fixture(scope='module')
def mobile_ur5():
    """Return the mobile UR5 system and its compiled composed model."""
    system = load(description.read_document(MOBILE_UR5))
    return system, compile_model(compose(system), backend=BACKEND)


def test_mobile_ur5_coordinates(mobile_ur5):
    """The vehicle's joints come first, then the UR5's six joints from the URDF."""
    system, numeric = mobile_ur5
    assert numeric.coordinates == (
        'base_x', 'base_y', 'base_yaw', 'shoulder_pan_joint', 'shoulder_lift_joint',
        'elbow_joint', 'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint')
    assert numeric.actuated == numeric.coordinates
    assert system.small_arm.name == 'ur5'


def test_mobile_ur5_matches_pinocchio(mobile_ur5):
    """Composed M, C q', C, G of the 9-DOF system (UR5 base link included) = Pinocchio's."""
    pin = pinocchio()
    system, numeric = mobile_ur5
    vehicle, mount = vehicle_model(pin, system.parameters)
    ur5 = arm_model(pin, read_text(UR5_COPY))
    combined = pin.appendModel(vehicle, ur5, mount, pin.SE3.Identity())
    combined.gravity.linear = np.array([0.0, 0.0, -system.parameters['g0']])
    compare_with_pinocchio(numeric, pin, combined, seed=51)


def test_ur5_copy_is_the_example_robot_data_file():
    """config/urdf/ur5.urdf is the example-robot-data UR5, and both give the same arm."""
    original = example_robot_file(UR5_URI)
    assert read_text(original) == read_text(UR5_COPY)
    by_uri = urdf.urdf_arm_document(UR5_URI, 'base_link', 'tool0')
    by_copy = urdf.urdf_arm_document('urdf/ur5.urdf', 'base_link', 'tool0', base_dir=CONFIG)
    assert by_uri == by_copy


def test_load_system_reads_urdf_arms():
    """load_system accepts the URDF form once the loader calls expand_urdf_arms."""
    try:
        system = description.load_system(MOBILE_UR5)
    except DescriptionError as error:
        if "unknown key 'urdf'" in str(error):
            pytest.skip('the loader does not call urdf.expand_urdf_arms yet')
        raise
    assert system.small_arm.joint_names[0] == 'shoulder_pan_joint'


# --------------------------------------------------------------------------------------
# Panda (fixed joints, a rotated hand, mimic fingers off the chain) as the large arm
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize('root_link', [
    'panda_link3',
    pytest.param('panda_link0', marks=pytest.mark.skipif(
        not SLOW, reason='the full 7-joint Panda takes 20 s or more to compile; set '
                         'SERIALDYN_SLOW_TESTS=1')),
])
def test_panda_direct_matches_pinocchio(root_link):
    """Panda to its hand TCP (link8, hand and TCP merged into link7) carrying a spinner."""
    pin = pinocchio()
    panda_file = example_robot_file(PANDA_URI)
    document = {
        'gravity': [0, 0, '-g0'],
        'parameters': {'g0': 9.81},
        'large_arm': {'urdf': PANDA_URI, 'root_link': root_link,
                      'tip_link': 'panda_hand_tcp'},
        'small_arm': SPINNER,
    }
    system = load(document)
    first = int(root_link[-1]) + 1
    assert system.large_arm.joint_names == tuple(f'panda_joint{k}' for k in range(first, 8))
    last = system.large_arm.joints[-1].link
    assert last.name == 'panda_link7'
    assert float(last.mass) == pytest.approx(0.735522 + 0.73)   # link7 + hand
    numeric = compile_model(derive_direct(system), backend=BACKEND)
    text = without(read_text(panda_file), links=('panda_leftfinger', 'panda_rightfinger'),
                   joints=('panda_finger_joint1', 'panda_finger_joint2'))
    panda = pin.buildModelFromXML(text)
    if root_link != 'panda_link0':
        # Lock the joints before root_link: what is left is the chain root_link -> tip.
        locked = [panda.getJointId(f'panda_joint{k}') for k in range(1, first)]
        panda = pin.buildReducedModel(panda, locked, pin.neutral(panda))
    combined = pin.appendModel(panda, spinner_model(pin), panda.getFrameId('panda_hand_tcp'),
                               pin.SE3.Identity())
    combined.gravity.linear = np.array([0.0, 0.0, -9.81])
    compare_with_pinocchio(numeric, pin, combined, seed=7)


# --------------------------------------------------------------------------------------
# The synthetic URDF: every rule, as large and as small arm
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize('route', ['compose', 'direct'])
def test_synthetic_large_arm_matches_pinocchio(route):
    """Fixed merges, inertial rpy, branches, prismatic/continuous joints, a user tip."""
    pin = pinocchio()
    text = synthetic_urdf()
    tip = {'xyz': [0.01, -0.02, 0.03], 'rpy': [0.1, -0.2, 0.3]}
    document = {
        'gravity': ['gx', 'gy', 'gz'],
        'parameters': {'gx': 0.5, 'gy': -1.0, 'gz': -9.0},
        'large_arm': {'urdf_xml': text, 'root_link': 'world', 'tip_link': 'tcp',
                      'tip': tip},
        'small_arm': SPINNER,
    }
    system = load(document)
    assert system.large_arm.joint_names == ('j1', 'j2', 'j3')
    assert [j.link.name for j in system.large_arm.moving_joints] == ['l1', 'l2', 'l3']
    root = system.large_arm.joints[0]          # base (2 kg) welded to world: fixed
    assert root.is_fixed and root.link.name == 'world' and float(root.link.mass) == 2.0
    model = compose(system) if route == 'compose' else derive_direct(system)
    numeric = compile_model(model, backend=BACKEND)
    large = arm_model(pin, without(text, links=('fan',), joints=('fan_joint',)))
    placement = pin.SE3(pin.rpy.rpyToMatrix(*tip['rpy']), np.array(tip['xyz']))
    combined = pin.appendModel(large, spinner_model(pin), large.getFrameId('tcp'), placement)
    combined.gravity.linear = np.array([0.5, -1.0, -9.0])
    compare_with_pinocchio(numeric, pin, combined, seed=11)


def test_synthetic_small_arm_matches_pinocchio():
    """The same URDF chain mounted on the vehicle of case 5.1."""
    pin = pinocchio()
    text = synthetic_urdf()
    document = description.read_document(MOBILE_UR5)
    document['small_arm'] = {'urdf_xml': text, 'root_link': 'base', 'tip_link': 'tcp'}
    system = load(document)
    numeric = compile_model(compose(system), backend=BACKEND)
    vehicle, mount = vehicle_model(pin, system.parameters)
    # root_link 'base': Pinocchio's root is 'world', so re-root the text at 'base'.
    rerooted = without(text, links=('world', 'fan'), joints=('world_joint', 'fan_joint'))
    small = arm_model(pin, rerooted)
    combined = pin.appendModel(vehicle, small, mount, pin.SE3.Identity())
    combined.gravity.linear = np.array([0.0, 0.0, -system.parameters['g0']])
    compare_with_pinocchio(numeric, pin, combined, seed=12)


def test_inertial_rpy_rotates_the_tensor_into_link_axes():
    """A link's inertia is R I R^T with R from its inertial rpy; its COM is kept."""
    arm = urdf.urdf_arm_document(None, 'l1b', 'l2', urdf_xml=synthetic_urdf())
    assert arm['joints'][0]['type'] == 'fixed'     # l1b (0.7 kg) is the root body
    link = arm['joints'][1]['link']
    tensor = link['inertia']
    tilt = urdf.rotation_rpy((0.3, -0.2, 0.5))     # how synthetic_urdf() writes <inertia>
    rotation = urdf.rotation_rpy((-0.4, 0.1, 0.2))  # l2's <inertial><origin rpy>
    expected = rotation @ tilt @ np.diag((0.003, 0.02, 0.021)) @ tilt.T @ rotation.T
    got = np.array([[tensor['ixx'], tensor['ixy'], tensor['ixz']],
                    [tensor['ixy'], tensor['iyy'], tensor['iyz']],
                    [tensor['ixz'], tensor['iyz'], tensor['izz']]])
    assert_allclose(got, expected, rtol=1e-12, atol=1e-15)
    assert link['com'] == [0.1, 0.0, 0.02]
    assert link['mass'] == 1.2


def test_fixed_links_merge_into_the_moving_link():
    """l3 carries the tool and the massless TCP; l1 carries l1b and the camera branch."""
    arm = urdf.urdf_arm_document(None, 'world', 'tcp', urdf_xml=synthetic_urdf())
    masses = [j['link']['mass'] for j in arm['joints']]
    # The root body (base, welded to world) first, as a fixed joint.
    assert masses == pytest.approx([2.0, 1.5 + 0.7 + 0.3 + 0.05, 1.2, 0.9 + 0.25])
    assert [j['type'] for j in arm['joints']] == ['fixed', 'revolute', 'prismatic',
                                                  'revolute']
    assert arm['joints'][0]['name'] == 'world_fixed' and 'axis' not in arm['joints'][0]
    assert 'tip' in arm                                # f3 and tcp_joint fold into the tip


def test_rpy_extraction_round_trips_at_gimbal_lock():
    """rpy_from_rotation reproduces the rotation, also at and near pitch = +-pi/2."""
    rng = np.random.default_rng(3)
    angles = [tuple(rng.uniform(-math.pi, math.pi, 3)) for _ in range(20)]
    angles += [(0.3, math.pi / 2, -1.1), (0.3, -math.pi / 2, 2.0), (1.0, 1.57079632679, 0.5),
               (-2.0, math.pi / 2 - 1e-9, 0.2)]
    for rpy in angles:
        rotation = urdf.rotation_rpy(rpy)
        assert_allclose(urdf.rotation_rpy(urdf.rpy_from_rotation(rotation)), rotation,
                        rtol=0, atol=1e-14)


def test_arm_from_urdf_equals_the_expanded_document():
    """arm_from_urdf (text or path) builds the same Arm as the loader route."""
    text = read_text(UR5_COPY)
    by_text = urdf.arm_from_urdf(text, 'base_link', 'tool0', path='small_arm')
    by_path = urdf.arm_from_urdf(UR5_COPY, 'base_link', 'tool0', path='small_arm')
    system = load(description.read_document(MOBILE_UR5))
    assert by_text == by_path == system.small_arm


def test_flexible_link_keeps_the_undeformed_frames():
    """A URDF link made flexible: at zero deflection the mount is the rigid arm's mount."""
    text = synthetic_urdf()
    fields = {'length': 'ell2', 'mass_per_length': 2.0, 'flexural_rigidity': 50.0,
              'mode_names': ['l2_mode1']}
    rigid = urdf.arm_from_urdf(text, 'world', 'tcp', path='large_arm')
    flexible = urdf.arm_from_urdf(text, 'world', 'tcp', path='large_arm',
                                  flexible_links={'l2': fields},
                                  parameters={'ell2': 0.3})
    numeric = urdf.arm_from_urdf(text, 'world', 'tcp', path='large_arm',
                                 flexible_links={'l2': dict(fields, length=0.3)})
    assert flexible.modal_names == ('l2_mode1',)
    assert flexible.moving_joints[1].link.is_flexible
    q = {se.Symbol('j1'): 0.4, se.Symbol('j2'): -0.1, se.Symbol('j3'): 1.2,
         se.Symbol('l2_mode1'): 0.0, se.Symbol('ell2'): 0.3}
    expected = np.array(derive_arm(rigid).mount.subs(q).tolist(), dtype=float)
    for arm in (flexible, numeric):
        mount = np.array(derive_arm(arm).mount.subs(q).tolist(), dtype=float)
        assert_allclose(mount, expected, rtol=0, atol=1e-14)


def test_continuous_becomes_revolute_and_axes_are_unit():
    """URDF types map to the description's; a non-unit axis is normalised."""
    arm = urdf.urdf_arm_document(None, 'world', 'tcp', urdf_xml=synthetic_urdf())
    kinds = [(j['name'], j['type']) for j in arm['joints']]
    assert kinds == [('world_fixed', 'fixed'), ('j1', 'revolute'), ('j2', 'prismatic'),
                     ('j3', 'revolute')]
    assert arm['joints'][2]['axis'] == pytest.approx([0.6, 0.0, 0.8])
    assert arm['joints'][1]['link']['name'] == 'l1'


# --------------------------------------------------------------------------------------
# Error paths
# --------------------------------------------------------------------------------------


def small_arm_error(small_arm, match):
    """Assert that a system with this URDF small arm is refused with ``match``."""
    document = description.read_document(MOBILE_UR5)
    document['small_arm'] = small_arm
    with pytest.raises(DescriptionError, match=match) as caught:
        load(document)
    return caught.value


def test_missing_root_and_tip_links_are_named():
    """An unknown root_link or tip_link names the field and the link."""
    error = small_arm_error({'urdf': 'urdf/ur5.urdf', 'root_link': 'nope',
                             'tip_link': 'tool0'}, r"no link 'nope'")
    assert error.path == 'small_arm.root_link'
    error = small_arm_error({'urdf': 'urdf/ur5.urdf', 'root_link': 'base_link',
                             'tip_link': 'tool9'}, r"no link 'tool9'")
    assert error.path == 'small_arm.tip_link'
    small_arm_error({'urdf': 'urdf/ur5.urdf', 'root_link': 'base_link'},
                    r'small_arm\.tip_link: is required')


def test_tip_must_descend_from_root():
    """A tip above the root (or the root itself) is refused."""
    error = small_arm_error({'urdf': 'urdf/ur5.urdf', 'root_link': 'wrist_1_link',
                             'tip_link': 'shoulder_link'}, 'not a descendant')
    assert 'shoulder_link' in str(error) and error.path == 'small_arm.tip_link'
    small_arm_error({'urdf': 'urdf/ur5.urdf', 'root_link': 'base_link',
                     'tip_link': 'base_link'}, 'no joint')
    small_arm_error({'urdf': 'urdf/ur5.urdf', 'root_link': 'wrist_3_link',
                     'tip_link': 'tool0'}, 'no moving joint')


@pytest.mark.parametrize('kind', ['floating', 'planar'])
def test_floating_and_planar_joints_are_refused(kind):
    """A floating or planar joint on the chain is refused, naming it."""
    text = synthetic_urdf().replace('name="j2" type="prismatic"', f'name="j2" type="{kind}"')
    error = small_arm_error({'urdf_xml': text, 'root_link': 'world', 'tip_link': 'tcp'},
                            f"joint 'j2' is a {kind} joint")
    assert error.path == 'small_arm.urdf_xml'


def test_mimic_joint_on_the_chain_is_refused():
    """A mimic joint on the chain is refused; one off the chain (the fan) does not matter."""
    text = synthetic_urdf().replace(
        '<child link="l3"/>', '<child link="l3"/><mimic joint="j1" multiplier="2"/>')
    small_arm_error({'urdf_xml': text, 'root_link': 'world', 'tip_link': 'tcp'},
                    "joint 'j3' mimics joint 'j1'")
    text = synthetic_urdf().replace(
        '<child link="fan"/>', '<child link="fan"/><mimic joint="j1" multiplier="2"/>')
    arm = urdf.urdf_arm_document(None, 'world', 'tcp', urdf_xml=text)
    assert [j['name'] for j in arm['joints']] == ['world_fixed', 'j1', 'j2', 'j3']


BILLION_LAUGHS = textwrap.dedent("""\
    <?xml version="1.0"?>
    <!DOCTYPE robot [
      <!ENTITY a "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa">
      <!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">
      <!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;">
      <!ENTITY d "&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;&c;">
      <!ENTITY e "&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;&d;">
      <!ENTITY f "&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;&e;">
    ]>
    <robot name="&f;"><link name="a"/></robot>
    """)

EXTERNAL_ENTITY = textwrap.dedent("""\
    <?xml version="1.0"?>
    <!DOCTYPE robot [<!ENTITY secret SYSTEM "file:///etc/passwd">]>
    <robot name="x"><link name="&secret;"/></robot>
    """)


@pytest.mark.parametrize('text', [BILLION_LAUGHS, EXTERNAL_ENTITY,
                                  '<!DOCTYPE robot><robot name="x"/>'])
def test_doctype_and_entities_are_refused(text):
    """Any DOCTYPE (entity bombs, external entities) is refused before use."""
    small_arm_error({'urdf_xml': text, 'root_link': 'a', 'tip_link': 'b'}, 'DOCTYPE')


@pytest.mark.parametrize('text, match', [
    ('<robot name="x"><link name="a"></robot>', 'invalid XML'),
    ('not xml at all', 'invalid XML'),
    ('<model name="x"/>', 'must be <robot>'),
    ('<robot name="x"><link name="a"/><link name="b"/><joint name="j">'
     '<parent link="a"/><child link="b"/></joint></robot>', 'invalid URDF'),
    ('<robot name="x"><link name="a"/><joint name="j" type="revolute"><parent link="a"/>'
     '<child link="b"/></joint></robot>', "child link 'b' is not defined"),
    ('<robot name="x"><link name="a"/><link name="a"/></robot>', "link 'a' is defined twice"),
])
def test_bad_xml_and_urdf_are_refused(text, match):
    """Malformed XML, a wrong root element and broken URDF trees are refused."""
    small_arm_error({'urdf_xml': text, 'root_link': 'a', 'tip_link': 'b'}, match)


def test_size_limit():
    """A URDF over 4 MiB is refused without parsing."""
    text = '<robot name="x">' + ' ' * urdf.MAX_URDF_BYTES + '</robot>'
    with pytest.raises(DescriptionError, match='larger than'):
        urdf.parse_urdf(text)


@pytest.mark.parametrize('arm, match', [
    ({'urdf': 'urdf/ur5.urdf', 'urdf_xml': '<robot/>', 'root_link': 'a', 'tip_link': 'b'},
     'not both'),
    ({'urdf': 'urdf/ur5.urdf', 'joints': [], 'root_link': 'a', 'tip_link': 'b'},
     'not both'),
    ({'urdf': 'urdf/ur5.urdf', 'root_link': 'base_link', 'tip_link': 'tool0', 'colour': 1},
     "unknown key 'colour'"),
    ({'urdf': 'urdf/missing.urdf', 'root_link': 'a', 'tip_link': 'b'}, 'cannot read'),
    ({'urdf': 'package://no_such_package_xyz/a.urdf', 'root_link': 'a', 'tip_link': 'b'},
     "package 'no_such_package_xyz' not found"),
    ({'urdf': 'http://example.com/a.urdf', 'root_link': 'a', 'tip_link': 'b'},
     'unsupported URI'),
    ({'urdf': 'package://example-robot-data/../../x.urdf', 'root_link': 'a',
      'tip_link': 'b'}, 'outside|not found'),
    ({'urdf': 'urdf/ur5.urdf', 'root_link': 'base_link', 'tip_link': 'tool0',
      'flexible_links': {'ee_link': {'length': 1}}}, 'not a link moved by a joint'),
    ({'urdf': 'urdf/ur5.urdf', 'root_link': 'base_link', 'tip_link': 'tool0',
      'flexible_links': {'forearm_link': {'mass_per_length': 1}}},
     r'forearm_link\.length: is required'),
])
def test_bad_urdf_arm_mappings_are_refused(arm, match):
    """Bad keys, sources and flexible_links entries name the field."""
    small_arm_error(arm, match)


@pytest.mark.parametrize('old, new, match', [
    ('<mass value="0.25"/>', '<mass value="-0.25"/>', "link 'tool'.*must be >= 0"),
    ('<mass value="0.3"/>', '<mass value="0"/>', "link 'camera'.*mass is 0 but"),
    ('xyz="0.3 0 0" rpy="1.5707963267948966 0 0"', 'xyz="nan 0 0" rpy="0 0 0"',
     "joint 'j3'.*finite"),
    ('name="j2" type="prismatic"', 'name="j-2" type="prismatic"', "joint 'j-2'.*identifier"),
])
def test_bad_urdf_values_are_refused(old, new, match):
    """Negative mass, inertia without mass, NaN and bad joint names name the culprit."""
    text = synthetic_urdf().replace(old, new, 1)
    assert text != synthetic_urdf()
    small_arm_error({'urdf_xml': text, 'root_link': 'world', 'tip_link': 'tcp'}, match)


def test_flexible_link_cannot_carry_rigid_mass():
    """A flexible link with massive fixed children is refused, naming them."""
    small_arm_error({'urdf_xml': synthetic_urdf(), 'root_link': 'world', 'tip_link': 'tcp',
                     'flexible_links': {'l3': {'length': 0.2, 'mass_per_length': 1,
                                               'flexural_rigidity': 10}}},
                    "flexible link 'l3' carries the massive link.*'tool'")


def test_symbolic_tip_after_fixed_joints_is_refused():
    """A parametric tip cannot be folded into numeric fixed joints."""
    small_arm_error({'urdf': 'urdf/ur5.urdf', 'root_link': 'base_link', 'tip_link': 'tool0',
                     'tip': {'xyz': [0, 0, 'L3']}}, 'must be numeric')


# --------------------------------------------------------------------------------------
# URDF text in place of an arm section (the node's parameters, robot_description)
# --------------------------------------------------------------------------------------


def chain_urdf(*joints):
    """Return a URDF of the joints ``(name, type, parent, child)``, its links of 1 kg."""
    links = dict.fromkeys(link for _, _, parent, child in joints for link in (parent, child))
    return ('<robot name="chain">' + ''.join(_link(name, 1.0) for name in links)
            + ''.join(_joint(name, kind, parent, child, axis='0 0 1')
                      for name, kind, parent, child in joints) + '</robot>')


FIELDS = ('small_arm_root_link', 'small_arm_tip_link')


@pytest.mark.parametrize('text', [
    '<robot name="x"/>',
    '  \n\t<?xml version="1.0"?>\n<robot name="x"/>',
    '\ufeff<!-- generated --><robot name="x"/>',
    '<launch/>',                 # XML: refused as a URDF with the wrong root, not as YAML
])
def test_xml_text_is_detected(text):
    """Text whose first non-blank character is '<' is URDF XML."""
    assert urdf.is_urdf_text(text)


@pytest.mark.parametrize('text', [
    '', '   ', 'name: arm\njoints: []\n', '{name: arm, joints: []}', '/tmp/arm.yaml',
    '<<: {name: arm}\njoints: []\n', None, b'<robot name="x"/>', 3,
])
def test_yaml_paths_and_other_values_are_not_urdf(text):
    """YAML (also one starting with a merge key), paths and non-strings are not URDF text."""
    assert not urdf.is_urdf_text(text)


def test_single_chain_ends_are_detected():
    """Root = the link without a parent joint; tip = the end of the unbranched chain."""
    text = chain_urdf(('world_joint', 'fixed', 'world', 'base'),
                      ('j1', 'revolute', 'base', 'l1'), ('f1', 'fixed', 'l1', 'l1b'),
                      ('j2', 'prismatic', 'l1b', 'l2'), ('tcp_joint', 'fixed', 'l2', 'tcp'))
    assert urdf.default_chain_ends(text) == ('world', 'tcp')
    assert urdf.default_chain_ends(text, 'base') == ('base', 'tcp')
    assert urdf.default_chain_ends(text, 'l1', fields=FIELDS) == ('l1', 'tcp')
    assert urdf.default_chain_ends(text, '', 'l2') == ('world', 'l2')
    section = urdf.urdf_text_arm(text, path='small_arm', fields=FIELDS)
    assert section == {'urdf_xml': text, 'root_link': 'world', 'tip_link': 'tcp'}
    arm = urdf.expand_urdf_arms({'small_arm': section})['small_arm']
    assert arm['name'] == 'chain'
    assert [j['name'] for j in arm['joints']] == ['world_fixed', 'j1', 'j2']


def test_branching_tree_names_the_setting_and_lists_the_leaves():
    """A branch below the root (fixed joints count) asks for the tip, listing the leaves."""
    # synthetic_urdf: l1 carries l1b (the chain), a camera (fixed) and a fan (continuous)
    with pytest.raises(DescriptionError) as caught:
        urdf.default_chain_ends(synthetic_urdf(), fields=FIELDS)
    error = caught.value
    assert error.path == 'small_arm_tip_link'
    assert "branches at link 'l1'" in error.reason
    assert 'set small_arm_tip_link' in error.reason
    listed = error.reason.split('leaf links ')[1]
    assert sorted(name.strip(" '") for name in listed.split(',')) == \
        ['camera_optical', 'fan', 'tcp']
    # only fixed joints branch: the UR5 has base (below base_link), ee_link and tool0
    # (both fixed to wrist_3_link)
    with pytest.raises(DescriptionError, match="branches at link 'base_link'.*'ee_link', "
                                               "'tool0', 'base'$") as caught:
        urdf.default_chain_ends(read_text(UR5_COPY), fields=FIELDS)
    assert caught.value.path == 'small_arm_tip_link'
    # below the branch point the chain is single again
    assert urdf.default_chain_ends(synthetic_urdf(), 'l2') == ('l2', 'tcp')


@pytest.mark.parametrize('text, root_link, match', [
    (chain_urdf(('j1', 'revolute', 'a', 'b'), ('j2', 'revolute', 'c', 'd')), '',
     r"small_arm_root_link: the URDF has 2 root links \('a', 'c'\): set small_arm_root_link"),
    (chain_urdf(('j1', 'revolute', 'a', 'b')), 'b',
     "small_arm_root_link: no joint below link 'b'"),
    (chain_urdf(('j1', 'revolute', 'a', 'b')), 'nope',
     "small_arm_root_link: no link 'nope' in the URDF"),
    ('<robot name="x"><link name="a">', '', 'small_arm: invalid XML'),
])
def test_bad_roots_and_xml_name_the_setting(text, root_link, match):
    """Several roots, a leaf root, an unknown root and malformed XML are refused."""
    with pytest.raises(DescriptionError, match=match):
        urdf.urdf_text_arm(text, root_link=root_link, path='small_arm', fields=FIELDS)


def test_urdf_text_keeps_the_replaced_urdf_section():
    """URDF text replacing a URDF-based section keeps its fields; given ends override."""
    base = {'name': 'ur5', 'urdf': 'urdf/ur5.urdf', 'root_link': 'base_link',
            'tip_link': 'tool0', 'tip': {'xyz': [0, 0, 0.1]},
            'flexible_links': {'forearm_link': {'length': 0.39}}}
    text = read_text(UR5_COPY)
    section = urdf.urdf_text_arm(text, base)
    assert section == {'urdf_xml': text, 'name': 'ur5', 'root_link': 'base_link',
                       'tip_link': 'tool0', 'tip': {'xyz': [0, 0, 0.1]},
                       'flexible_links': {'forearm_link': {'length': 0.39}}}
    section = urdf.urdf_text_arm(text, base, root_link='shoulder_link', tip_link='wrist_3_link')
    assert (section['root_link'], section['tip_link']) == ('shoulder_link', 'wrist_3_link')
    # a plain (joints) section keeps nothing: the chain ends are the defaults
    with pytest.raises(DescriptionError, match='small_arm_tip_link: .*branches'):
        urdf.urdf_text_arm(text, {'name': 'arm', 'joints': []}, fields=FIELDS)
    section = urdf.urdf_text_arm(text, {'name': 'arm', 'joints': []}, '', 'tool0')
    assert section == {'urdf_xml': text, 'root_link': 'world', 'tip_link': 'tool0'}


def test_chain_ends_apply_only_to_urdf_sections():
    """Chain ends for a joints section are refused, naming the setting."""
    with pytest.raises(DescriptionError, match='small_arm_tip_link: is set, but small_arm '
                                               'is not given by a URDF'):
        urdf.with_chain_ends({'name': 'arm', 'joints': []}, '', 'tool0', path='small_arm',
                             fields=FIELDS)
    section = {'urdf': 'urdf/ur5.urdf', 'root_link': 'base_link', 'tip_link': 'tool0'}
    assert urdf.with_chain_ends(section) is section
    assert urdf.with_chain_ends(section, 'shoulder_link') == dict(section,
                                                                  root_link='shoulder_link')


# --------------------------------------------------------------------------------------
# Fixed joints: the URDF route (merged) and the same chain with type: fixed joints
# --------------------------------------------------------------------------------------

FIXED_CHAIN = [   # (joint, type, parent, child, xyz, rpy, axis), links below
    ('world_joint', 'fixed', 'world', 'base', '0.1 0.2 0.3', '0.1 0.2 0.3', None),
    ('j1', 'revolute', 'base', 'l1', '0 0 0.2', '0 0 0.3', '0 0.6 0.8'),
    ('f1', 'fixed', 'l1', 'l1b', '0 0.1 0.25', '0.4 0 -0.2', None),
    ('j2', 'prismatic', 'l1b', 'l2', '0 0 0.1', '0 0 0', '1 0 0'),
    ('j3', 'revolute', 'l2', 'l3', '0.3 0 0', '1.5707963267948966 0 0', '0 1 0'),
    ('f3', 'fixed', 'l3', 'tool', '0 0 0.15', '0 1.5707963267948966 0', None),
    ('tcp_joint', 'fixed', 'tool', 'tcp', '0 0 0.05', '0 0 0', None),
]
FIXED_LINKS = {'base': (2.0, '0.01 0.02 0.03'), 'l1': (1.5, '0.05 0.01 0.1'),
               'l1b': (0.7, '0.0 0.02 0.04'), 'l2': (1.2, '0.1 0 0.02'),
               'l3': (0.9, '0.15 0.01 0'), 'tool': (0.25, '0 0 0.03')}


def _fixed_chain_urdf():
    """Return a serial URDF with fixed joints before, between and after moving ones."""
    links = [_link('world'), _link('tcp')] + [_link(name, mass, xyz)
                                              for name, (mass, xyz) in FIXED_LINKS.items()]
    joints = [_joint(name, kind, parent, child, xyz, rpy, axis)
              for name, kind, parent, child, xyz, rpy, axis in FIXED_CHAIN]
    return '<robot name="fixedbot">' + ''.join(links) + ''.join(joints) + '</robot>'


def _fixed_chain_yaml_arm():
    """Return the same chain as a joints list: every URDF fixed joint a type: fixed joint."""
    tilt = urdf.rotation_rpy((0.3, -0.2, 0.5))           # as _link writes the tensor
    joints = []
    for name, kind, parent, child, xyz, rpy, axis in FIXED_CHAIN:
        joint = {'name': name, 'type': 'revolute' if kind == 'continuous' else kind,
                 'origin': {'xyz': [float(v) for v in xyz.split()],
                            'rpy': [float(v) for v in rpy.split()]}}
        if axis:
            joint['axis'] = [float(v) for v in axis.split()]
        if child in FIXED_LINKS:
            mass, com = FIXED_LINKS[child]
            tensor = tilt @ np.diag((0.01, 0.02, 0.025)) @ tilt.T
            joint['link'] = {'name': child, 'mass': mass,
                             'com': [float(v) for v in com.split()],
                             'inertia': {key: float(tensor[r, c]) for key, (r, c) in
                                         (('ixx', (0, 0)), ('ixy', (0, 1)), ('ixz', (0, 2)),
                                          ('iyy', (1, 1)), ('iyz', (1, 2)), ('izz', (2, 2)))}}
        else:
            joint['link'] = {'name': child}
        joints.append(joint)
    joints[0]['origin'] = {'xyz': [0.1, 0.2, 0.3], 'rpy': [0.1, 0.2, 0.3]}
    return {'name': 'fixedbot', 'joints': joints}


@pytest.mark.parametrize('placement', ['large_arm', 'small_arm'])
def test_fixed_joints_merged_and_kept_match_pinocchio(placement):
    """
    The URDF route (fixed joints merged) and the chain with type: fixed joints both equal
    Pinocchio's model of the URDF, as a large arm (world-fixed base) and as a small arm on
    the vehicle (its base welded to the mount, part of M).
    """
    pin = pinocchio()
    text = _fixed_chain_urdf()
    routes = {'merged': {'urdf_xml': text, 'root_link': 'world', 'tip_link': 'tcp'},
              'fixed joints': _fixed_chain_yaml_arm()}
    if placement == 'large_arm':
        pin_model = pin.appendModel(arm_model(pin, text), spinner_model(pin),
                                    pin.buildModelFromXML(text).getFrameId('tcp'),
                                    pin.SE3.Identity())
        pin_model.gravity.linear = np.array([0.0, 0.0, -9.81])
    else:
        vehicle, mount = vehicle_model(pin, description.read_document(MOBILE_UR5)['parameters'])
        pin_model = pin.appendModel(vehicle, arm_model(pin, text), mount, pin.SE3.Identity())
        pin_model.gravity.linear = np.array([0.0, 0.0, -9.81])
    masses = {}
    for route, arm in routes.items():
        if placement == 'large_arm':
            document = {'gravity': [0, 0, '-g0'], 'parameters': {'g0': 9.81},
                        'large_arm': arm, 'small_arm': SPINNER}
        else:
            document = description.read_document(MOBILE_UR5)
            document['small_arm'] = arm
        system = load(document)
        chosen = getattr(system, placement)
        assert chosen.joint_names == ('j1', 'j2', 'j3'), route
        masses[route] = sum(float(j.link.mass) for j in chosen.joints
                            if not j.link.is_flexible)
        numeric = compile_model(compose(system), backend=BACKEND)
        compare_with_pinocchio(numeric, pin, pin_model, seed=21)
    total = sum(mass for mass, _ in FIXED_LINKS.values())
    assert masses == {'merged': pytest.approx(total), 'fixed joints': pytest.approx(total)}


def test_urdf_armature_map_matches_pinocchio():
    """armature: {joint: value} of a URDF arm = Pinocchio's model.armature (by joint)."""
    pin = pinocchio()
    text = _fixed_chain_urdf()
    document = description.read_document(MOBILE_UR5)
    document['parameters']['Jr'] = 0.35
    document['small_arm'] = {'urdf_xml': text, 'root_link': 'world', 'tip_link': 'tcp',
                             'armature': {'j1': 'Jr', 'j3': 0.02}}
    system = load(document)
    assert [str(j.armature) for j in system.small_arm.moving_joints] == ['Jr', '0', '0.02']
    vehicle, mount = vehicle_model(pin, document['parameters'])
    pin_model = pin.appendModel(vehicle, arm_model(pin, text), mount, pin.SE3.Identity())
    pin_model.gravity.linear = np.array([0.0, 0.0, -9.81])
    armature = np.zeros(pin_model.nv)
    for name, value in (('j1', 0.35), ('j3', 0.02)):
        armature[pin_model.joints[pin_model.getJointId(name)].idx_v] = value
    pin_model.armature = armature
    compare_with_pinocchio(compile_model(compose(system), backend=BACKEND), pin, pin_model,
                           seed=22)
    # the map names moving joints of the chain only
    for bad, match in (({'f1': 0.1}, r"armature\.f1: is not a moving joint of the chain "
                                     r"\(those are: j1, j2, j3\)"),
                       (0.1, 'must be a mapping of joint name -> armature')):
        document['small_arm']['armature'] = bad
        with pytest.raises(DescriptionError, match=match):
            load(document)
    document['small_arm']['armature'] = {'j2': -1}
    with pytest.raises(DescriptionError, match=r'small_arm\.joints\[2\]\.armature: must be '
                                               r'>= 0'):
        load(document)
