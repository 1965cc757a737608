r"""
Build the 4x4 homogeneous transforms of the paper's chain :math:`W_i = W_{i-1} E_{i-1} A_i`.

==================  ======  ===========================================================
Symbol              Shape   Meaning
==================  ======  ===========================================================
``origin``          4x4     previous link (tip) frame -> joint frame, URDF xyz / rpy
``A_i``             4x4     origin followed by the joint motion (rotation or translation)
``E_i``             4x4     beam tip frame :math:`T_i + \sum_k q_{fk} V_k` (identity if rigid)
``W_i``             4x4     world (arm base) -> link i frame
==================  ======  ===========================================================

The beam tip frame is kept linear in the modal coordinates, exactly as the paper writes it:
its rotation block is :math:`1 + [\theta]_\times`, not orthonormalised; with geometric
stiffening its origin moves back along x by the foreshortening (quadratic in the modes).
"""

from __future__ import annotations

from typing import Sequence

import symengine as se

from .description import Transform

Expr = se.Basic


def rotation_x(angle: Expr) -> se.DenseMatrix:
    """Return the rotation about x by ``angle``."""
    c, s = se.cos(angle), se.sin(angle)
    return se.Matrix([[1, 0, 0], [0, c, -s], [0, s, c]])


def rotation_y(angle: Expr) -> se.DenseMatrix:
    """Return the rotation about y by ``angle``."""
    c, s = se.cos(angle), se.sin(angle)
    return se.Matrix([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotation_z(angle: Expr) -> se.DenseMatrix:
    """Return the rotation about z by ``angle``."""
    c, s = se.cos(angle), se.sin(angle)
    return se.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotation_rpy(rpy: Sequence[Expr]) -> se.DenseMatrix:
    """Return ``Rz(yaw) Ry(pitch) Rx(roll)`` as in URDF."""
    roll, pitch, yaw = rpy
    return rotation_z(yaw) * rotation_y(pitch) * rotation_x(roll)


def homogeneous(rotation: se.DenseMatrix, translation: Sequence[Expr]) -> se.DenseMatrix:
    """Return the 4x4 transform with the given rotation block and translation."""
    out = se.eye(4)
    for r in range(3):
        for c in range(3):
            out[r, c] = rotation[r, c]
        out[r, 3] = translation[r]
    return out


def origin_transform(origin: Transform) -> se.DenseMatrix:
    """Return the 4x4 transform of a URDF-style origin."""
    return homogeneous(rotation_rpy(origin.rpy), origin.xyz)


def _exact_unit(value: Expr) -> Expr:
    """Return -1, 0 or 1 as exact integers when ``value`` equals one of them."""
    for exact in (-1, 0, 1):
        if value == exact or (getattr(value, 'is_Number', False) and float(value) == exact):
            return se.Integer(exact)
    return value


def axis_rotation(axis: Sequence[Expr], angle: Expr) -> se.DenseMatrix:
    """Return the rotation by ``angle`` about the unit ``axis`` (Rodrigues' formula)."""
    x, y, z = (_exact_unit(a) for a in axis)
    if (x, y, z) == (1, 0, 0):
        return rotation_x(angle)
    if (x, y, z) == (0, 1, 0):
        return rotation_y(angle)
    if (x, y, z) == (0, 0, 1):
        return rotation_z(angle)
    c, s = se.cos(angle), se.sin(angle)
    v = 1 - c
    return se.Matrix([
        [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
        [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
        [z * x * v - y * s, z * y * v + x * s, c + z * z * v]])


def joint_motion(joint_type: str, axis: Sequence[Expr], q: Expr) -> se.DenseMatrix:
    """Return the 4x4 motion of a revolute or prismatic joint at coordinate ``q``."""
    if joint_type == 'revolute':
        return homogeneous(axis_rotation(axis, q), (0, 0, 0))
    if joint_type == 'prismatic':
        return homogeneous(se.eye(3), tuple(_exact_unit(a) * q for a in axis))
    raise ValueError(f'unknown joint type {joint_type!r}')


def skew(vector: Sequence[Expr]) -> se.DenseMatrix:
    """Return the cross-product matrix of a 3-vector."""
    x, y, z = vector
    return se.Matrix([[0, -z, y], [z, 0, -x], [-y, x, 0]])


def beam_tip_transform(length: Expr, bending: str, tip: Sequence[Expr],
                       slope: Sequence[Expr], q_f: Sequence[Expr],
                       tip_rotation: bool, shortening: Expr = 0) -> se.DenseMatrix:
    r"""
    Return the beam's deflected tip frame :math:`E = T + \sum_k q_{fk} V_k`.

    ``tip[k]`` is :math:`\psi_k(\ell)` and ``slope[k]`` is :math:`\psi_k'(\ell)` (per metre).
    Bending along +y rotates the tip about +z; bending along +z rotates it about -y.
    ``shortening`` (geometric stiffening) moves the tip back along x by
    :math:`\tfrac12\int_0^\ell (w')^2 dx`, quadratic in the modal coordinates.
    """
    deflection = sum((t * q for t, q in zip(tip, q_f)), se.Integer(0))
    angle = sum((s * q for s, q in zip(slope, q_f)), se.Integer(0)) if tip_rotation else 0
    if bending == 'y':
        translation = (length - shortening, deflection, 0)
        theta = (0, 0, angle)
    else:
        translation = (length - shortening, 0, deflection)
        theta = (0, -angle, 0)
    return homogeneous(se.eye(3) + skew(theta), translation)
