r"""
Check rigid systems against Pinocchio's rigid-body algorithms (an independent library).

.. math::

    M = \mathrm{crba}(q),\quad G = \mathrm{computeGeneralizedGravity}(q),\quad
    C\dot q = \mathrm{rnea}(q, \dot q, 0) - G,\quad C = \mathrm{computeCoriolisMatrix}(q, \dot q)

Case 5.1 is written out by hand as a Pinocchio model (PX, PY, RZ joints for the base with
the chassis inertia; RZ arm joints with the placements of the paper's figure); random rigid
systems (2 + 3 joints with random unit axes, rpy origins, COM offsets, full inertia
tensors, a prismatic joint) are generated as YAML text and converted to Pinocchio with
Pinocchio's own ``rpy.rpyToMatrix``.  Pinocchio's gravity is set from the description.

**The Coriolis matrix.**  Many matrices C satisfy :math:`C\dot q = ` the velocity forces,
and several of them make :math:`\dot M - 2C` skew.  Write any C linear in
:math:`\dot q` as :math:`C_{kj} = \sum_i \Gamma_{kji}\dot q_i`.  If :math:`\dot M = C + C^T`
(equivalent to :math:`\dot M - 2C` skew, given :math:`\dot M` symmetric) then
:math:`\partial_i M_{kj} = \Gamma_{kji} + \Gamma_{jki}`; if moreover :math:`\Gamma_{kji} =
\Gamma_{kij}` (symmetric in its last two indices), the usual Christoffel argument gives
:math:`\Gamma_{kji} = \tfrac12(\partial_i M_{kj} + \partial_j M_{ki} - \partial_k M_{ij})`,
so such a C is unique and equals ours (the Christoffel form).  Pinocchio's
``computeCoriolisMatrix`` has both properties for these chains of one-degree-of-freedom
joints (checked here: :math:`\Gamma_{kji} = C^{pin}(q, e_i)_{kj}` is symmetric in (j, i)),
so the two matrices must coincide, and they do to 1e-12.  The test asserts C equality,
:math:`C\dot q` against RNEA, and :math:`\dot M = C + C^T` for both.

==================  ========  ====================================================
Symbol              Shape     Meaning
==================  ========  ====================================================
``q``, ``qd``       N         random state
``M``, ``C``        N x N     inertia matrix (crba fills the upper triangle), Coriolis
``G``               N         gravity forces
==================  ========  ====================================================
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest

from serialdyn_ros.core.compose import compose
from serialdyn_ros.core.direct import derive_direct
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.expressions import evaluate
import systems

pin = pytest.importorskip('pinocchio')

TOLERANCE = 1e-9
STATES = 10


def case51_by_hand(p):
    """Return the Pinocchio model of case 5.1 written from the paper's description."""
    model = pin.Model()
    zero = pin.Inertia.Zero()
    eye = pin.SE3.Identity()
    base_x = model.addJoint(0, pin.JointModelPX(), eye, 'base_x')
    model.appendBodyToJoint(base_x, zero, eye)
    base_y = model.addJoint(base_x, pin.JointModelPY(), eye, 'base_y')
    model.appendBodyToJoint(base_y, zero, eye)
    yaw = model.addJoint(base_y, pin.JointModelRZ(), eye, 'base_yaw')
    model.appendBodyToJoint(yaw, pin.Inertia(p['m3'], np.zeros(3),
                                             np.diag([p['I3x'], p['I3y'], p['I3z']])), eye)
    mount = pin.SE3(np.eye(3), np.array([p['L3'], 0.0, 0.0]))
    shoulder_yaw = model.addJoint(yaw, pin.JointModelRZ(), mount, 'shoulder_yaw')
    model.appendBodyToJoint(shoulder_yaw, zero, eye)
    rolled = pin.SE3(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), np.zeros(3))
    pitch = model.addJoint(shoulder_yaw, pin.JointModelRZ(), rolled, 'shoulder_pitch')
    model.appendBodyToJoint(pitch, pin.Inertia(p['m5'], np.array([p['L5c'], 0, 0]),
                                               np.diag([p['I5x'], p['I5y'], p['I5z']])), eye)
    elbow = model.addJoint(pitch, pin.JointModelRZ(),
                           pin.SE3(np.eye(3), np.array([p['L5'], 0, 0])), 'elbow')
    model.appendBodyToJoint(elbow, pin.Inertia(p['m6'], np.array([p['L6c'], 0, 0]),
                                               np.diag([p['I6x'], p['I6y'], p['I6z']])), eye)
    model.gravity.linear = np.array([0.0, 0.0, -p['g0']])
    return model


def from_description(system):
    """
    Return a Pinocchio model of a rigid system description (values at the defaults).

    A fixed joint appends its link to the last moving joint at the placement of the
    origins since that joint's frame (Pinocchio's own way to weld a body); a joint's
    armature goes to ``model.armature`` at its velocity index.
    """
    values = dict(system.parameters)

    def num(expr):
        return evaluate(expr, values)

    def placement(origin):
        return pin.SE3(pin.rpy.rpyToMatrix(*[num(v) for v in origin.rpy]),
                       np.array([num(v) for v in origin.xyz]))

    model = pin.Model()
    parent = 0
    armature = []
    for arm in (system.large_arm, system.small_arm):
        pending = pin.SE3.Identity() if arm is system.large_arm \
            else placement(system.large_arm.tip)
        for joint in arm.joints:
            where = pending * placement(joint.origin)
            if joint.is_fixed:
                pending = where
            else:
                axis = np.array([num(a) for a in joint.axis])
                if joint.type == 'revolute':
                    joint_model = pin.JointModelRevoluteUnaligned(axis)
                else:
                    joint_model = pin.JointModelPrismaticUnaligned(axis)
                parent = model.addJoint(parent, joint_model, where, joint.name)
                armature.append(num(joint.armature))
                pending = pin.SE3.Identity()
            link = joint.link
            tensor = link.inertia
            inertia = np.array([[num(tensor.ixx), num(tensor.ixy), num(tensor.ixz)],
                                [num(tensor.ixy), num(tensor.iyy), num(tensor.iyz)],
                                [num(tensor.ixz), num(tensor.iyz), num(tensor.izz)]])
            model.appendBodyToJoint(
                parent, pin.Inertia(num(link.mass), np.array([num(c) for c in link.com]),
                                    inertia), pending)
    model.armature = np.array(armature)
    model.gravity.linear = np.array([num(g) for g in system.gravity])
    return model


def mdot(numeric, q, qd, step=1e-4):
    """Return dM/dt along qd by 4th-order central differences."""
    f = numeric.mass_matrix
    return (-f(q + 2 * step * qd) + 8 * f(q + step * qd) - 8 * f(q - step * qd)
            + f(q - 2 * step * qd)) / (12 * step)


def compare(model, numeric, seed):
    """Compare M, G, C qd and C of ``numeric`` with Pinocchio at random states."""
    data = model.createData()
    assert model.nq == model.nv == numeric.size
    assert tuple(model.names[1:]) == numeric.coordinates
    rng = np.random.default_rng(seed)
    for _ in range(STATES):
        q = rng.uniform(-np.pi, np.pi, size=numeric.size)
        qd = rng.normal(size=numeric.size)
        M_pin = pin.crba(model, data, q).copy()
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        G_pin = pin.computeGeneralizedGravity(model, data, q).copy()
        forces = pin.rnea(model, data, q, qd, np.zeros(numeric.size)) - G_pin
        C_pin = pin.computeCoriolisMatrix(model, data, q, qd).copy()
        M, G = numeric.mass_and_gravity(q)
        C = numeric.coriolis_matrix(q, qd)
        assert_allclose(M, M_pin, rtol=0, atol=TOLERANCE)
        assert_allclose(G, G_pin, rtol=0, atol=TOLERANCE)
        assert_allclose(C @ qd, forces, rtol=0, atol=TOLERANCE)
        assert_allclose(C, C_pin, rtol=0, atol=TOLERANCE)
        # Both factorisations satisfy dM/dt = C + C^T (dM/dt - 2C skew).
        m_dot = mdot(numeric, q, qd)
        assert_allclose(C + C.T, m_dot, rtol=0, atol=1e-7)
        assert_allclose(C_pin + C_pin.T, m_dot, rtol=0, atol=1e-7)
        assert_allclose(numeric.stiffness_matrix(), 0, atol=0)
    # Pinocchio's C is linear in qd with symbols symmetric in their last two indices.
    q = rng.uniform(-np.pi, np.pi, size=numeric.size)
    qd = rng.normal(size=numeric.size)
    gamma = np.stack([pin.computeCoriolisMatrix(model, data, q, e).copy()
                      for e in np.eye(numeric.size)], axis=-1)
    assert_allclose(np.einsum('kji,i->kj', gamma, qd),
                    pin.computeCoriolisMatrix(model, data, q, qd), rtol=0, atol=1e-12)
    assert_allclose(gamma, np.swapaxes(gamma, 1, 2), rtol=0, atol=1e-12)


def test_case51_matches_pinocchio_by_hand():
    """Check 5.1 (the embedded mobile manipulator) against a hand-written Pinocchio model."""
    numeric = systems.numeric('case51')
    compare(case51_by_hand(dict(numeric.values)), numeric, 51)


def test_case51_matches_pinocchio_from_description():
    """Check the generic description -> Pinocchio conversion reproduces the hand model."""
    numeric = systems.numeric('case51')
    compare(from_description(systems.system('case51')), numeric, 52)


@pytest.mark.parametrize('seed', [0, 1])
def test_random_rigid_systems_match_pinocchio(seed):
    """Check random rigid systems (full inertias, rpy origins, a prismatic joint)."""
    prismatic = {'small_arm': 1} if seed == 0 else {'large_arm': 0, 'small_arm': 2}
    system = systems.from_text(systems.random_rigid_text(seed, prismatic=prismatic))
    kinds = [j.type for j in system.large_arm.joints + system.small_arm.joints]
    assert 'prismatic' in kinds
    model = from_description(system)
    for derive in (compose, derive_direct):
        compare(model, compile_model(derive(system), backend='lambda'), seed)


@pytest.mark.parametrize('route', ['composed', 'direct'])
def test_fixed_joints_and_armature_match_pinocchio(route):
    """Fixed joints (mid-chain payload, small-arm base on the mount, tool) and armature."""
    system = systems.system('fixed_joints')
    fixed = [j.name for j in system.small_arm.joints if j.is_fixed]
    assert fixed == ['small_base_weld', 'tool_weld']
    model = from_description(system)
    assert model.armature[0] == pytest.approx(0.3) and model.armature[-1] == 0.05
    compare(model, systems.numeric('fixed_joints', route, 'lambda'), 13)
    # The armature is exactly the difference to Pinocchio's M without it.
    numeric = systems.numeric('fixed_joints', route, 'lambda')
    armature = model.armature.copy()
    model.armature = np.zeros(model.nv)
    q = np.linspace(-1.0, 1.0, model.nq)
    M_bare = pin.crba(model, model.createData(), q)
    M_bare = np.triu(M_bare) + np.triu(M_bare, 1).T
    assert_allclose(numeric.mass_matrix(q) - M_bare, np.diag(armature), rtol=0, atol=1e-12)


def test_rigid_variant_matches_pinocchio():
    """Check the rigid test variant (mount rotated by rpy) against Pinocchio."""
    system = systems.system('rigid_large')
    compare(from_description(system), systems.numeric('rigid_large', 'composed', 'lambda'), 9)
