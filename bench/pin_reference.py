r"""
Build the Pinocchio model of a rigid system description (the benchmarks' reference).

The large arm's joints, then the small arm's, become one Pinocchio chain: joint i is
placed at its URDF-style ``origin`` in the previous link frame (the small arm's first joint
additionally through the large arm's ``tip`` mount frame), and each rigid link's inertial
(mass, COM, inertia about the COM in link axes) is attached to its joint.  Pinocchio's
:math:`q` is then our coordinate vector, in the same order, and

.. math::

    M = \mathrm{crba}(q),\quad C = \mathrm{computeCoriolisMatrix}(q, \dot q),\quad
    G = \mathrm{computeGeneralizedGravity}(q)

are computed by an independent route (spatial recursive algorithms, no symbolic
derivation).  Flexible links have no Pinocchio counterpart: :func:`pinocchio_model` refuses
them.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from serialdyn_ros.core.description import FlexibleLink, System, Transform
from serialdyn_ros.core.expressions import evaluate


def _value(expr, values: Mapping[str, float]) -> float:
    return evaluate(expr, values)


def _rpy_matrix(rpy) -> np.ndarray:
    roll, pitch, yaw = rpy
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def _transform(origin: Transform, values: Mapping[str, float]) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = _rpy_matrix([_value(a, values) for a in origin.rpy])
    out[:3, 3] = [_value(a, values) for a in origin.xyz]
    return out


def _joint_model(pin, joint_type: str, axis: np.ndarray):
    unit = {(1.0, 0.0, 0.0): 'X', (0.0, 1.0, 0.0): 'Y', (0.0, 0.0, 1.0): 'Z'}
    key = tuple(float(a) for a in axis)
    if joint_type == 'revolute':
        if key in unit:
            return getattr(pin, 'JointModelR' + unit[key])()
        return pin.JointModelRevoluteUnaligned(axis)
    if key in unit:
        return getattr(pin, 'JointModelP' + unit[key])()
    return pin.JointModelPrismaticUnaligned(axis)


def pinocchio_model(system: System, values: Mapping[str, float] = None):
    """Return ``(model, data)`` of Pinocchio for a rigid ``system`` at the given values."""
    import pinocchio as pin

    values = dict(system.parameters if values is None else values)
    model = pin.Model()
    model.name = system.name
    parent = 0
    pending = np.eye(4)
    armature = []
    arms = (system.large_arm, system.small_arm)
    for index, arm in enumerate(arms):
        for joint in arm.joints:
            if isinstance(joint.link, FlexibleLink):
                raise ValueError(f'{arm.name}.{joint.name}: Pinocchio has no flexible links')
            placement = pending @ _transform(joint.origin, values)
            if joint.is_fixed:
                pending = placement          # welded: the body hangs on the last joint
            else:
                pending = np.eye(4)
                axis = np.array([_value(a, values) for a in joint.axis])
                se3 = pin.SE3(placement[:3, :3], placement[:3, 3])
                parent = model.addJoint(parent, _joint_model(pin, joint.type, axis), se3,
                                        joint.name)
                armature.append(_value(joint.armature, values))
            link = joint.link
            inertia = np.array([[_value(e, values) for e in row]
                                for row in link.inertia.matrix().tolist()])
            mass = _value(link.mass, values)
            com = np.array([_value(c, values) for c in link.com])
            body = pin.SE3(pending[:3, :3], pending[:3, 3])
            model.appendBodyToJoint(parent, pin.Inertia(mass, com, inertia), body)
        pending = pending @ _transform(arm.tip, values)
    model.armature = np.array(armature)
    model.gravity.linear = np.array([_value(g, values) for g in system.gravity])
    return model, model.createData()


def terms(model, data, q: np.ndarray, qd: np.ndarray):
    """Return Pinocchio's ``(M, C, G)`` at one state (M symmetrised from CRBA's triangle)."""
    import pinocchio as pin

    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    C = pin.computeCoriolisMatrix(model, data, q, qd).copy()
    G = pin.computeGeneralizedGravity(model, data, q).copy()
    return M, C, G
