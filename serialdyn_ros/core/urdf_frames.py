r"""
Compute with the numbers of a URDF: rotations, composed origins, merged rigid bodies.

**Right angles.**  URDFs write :math:`\pi/2` as decimals (``1.57079632679``,
``1.5707963267948966``), whose cosine is a tiny non-zero float that keeps every term
alive in the symbolic closed form (the Panda's inertia matrix grows tenfold).  So angles
within :data:`ANGLE_SNAP` (1e-9 rad) of a multiple of :math:`\pi/2` are taken as exact
(the expression :math:`k\pi/2` in the arm mapping, exact 0 and +-1 in merged frames);
the change is below 1e-9 rad.  Rounding noise of composed frames and merged tensors below
:data:`ZERO_TOLERANCE` of their scale is set to 0 for the same reason.  Every other
number stays a Python float (no number is written as text and parsed again).

**Merged bodies.**  With :math:`(R_i, p_i)` the pose of link :math:`i` in the frame of
the moving link, :math:`(R_{o,i}, p_{o,i})` its inertial frame and :math:`I_i` its
tensor about the COM in the inertial frame's axes:

.. math::

    m = \sum_i m_i, \qquad
    c_i = p_i + R_i\,p_{o,i}, \qquad
    c = \frac{1}{m} \sum_i m_i\,c_i,

    I_c = \sum_i \Big[ (R_i R_{o,i})\,I_i\,(R_i R_{o,i})^T
          + m_i \big( |c_i - c|^2\,\mathbf 1 - (c_i - c)(c_i - c)^T \big) \Big].

==================  ======  ==========================================================
Symbol              Shape   Meaning
==================  ======  ==========================================================
``R_i``, ``p_i``    3x3, 3  pose of a merged link in the moving link's frame
``R_o``, ``p_o``    3x3, 3  URDF ``<inertial><origin>`` (rpy, xyz) in its link frame
``I_i``             3x3     URDF ``<inertia>``, about the COM, inertial-frame axes
``m``, ``c``        1, 3    mass and COM of the merged body, in the moving link frame
``I_c``             3x3     inertia of the merged body about ``c``, link axes
==================  ======  ==========================================================
"""

from __future__ import annotations

import math
from typing import Any, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import symengine as se

from .expressions import number

# Noise left by composing transforms: entries this small relative to their scale are 0.
ZERO_TOLERANCE = 1e-13
# Angles within this of a multiple of pi/2 are taken as exact (URDFs write pi/2 as
# 1.57079632679...): sin and cos then are exactly 0 and +-1 in the closed form.
ANGLE_SNAP = 1e-9

_RIGHT_ANGLES = {0: 0.0, 1: se.pi / 2, 2: se.pi, -1: -se.pi / 2, -2: -se.pi}

Matrix = np.ndarray


def rotation_rpy(rpy: Sequence[float], snap: bool = False) -> Matrix:
    """
    Return ``Rz(yaw) Ry(pitch) Rx(roll)`` (URDF) as a numpy array.

    With ``snap``, angles within :data:`ANGLE_SNAP` of a multiple of pi/2 count as exact,
    as in the arm mapping (their sine and cosine are exactly 0 and +-1).
    """
    roll, pitch, yaw = rpy
    cr, sr = _cos_sin(roll, snap)
    cp, sp = _cos_sin(pitch, snap)
    cy, sy = _cos_sin(yaw, snap)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def _cos_sin(angle: float, snap: bool) -> Tuple[float, float]:
    """Return the cosine and sine of an angle, exact at right angles with ``snap``."""
    quarter = round(angle / (math.pi / 2))
    if snap and abs(angle - quarter * math.pi / 2) <= ANGLE_SNAP:
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[quarter % 4]
    return math.cos(angle), math.sin(angle)


def transform(xyz: Sequence[float], rpy: Sequence[float]) -> Matrix:
    """Return the 4x4 transform of a URDF origin (right angles snapped)."""
    out = np.eye(4)
    out[:3, :3] = rotation_rpy(rpy, snap=True)
    out[:3, 3] = xyz
    return out


def rpy_from_rotation(rotation: Matrix) -> Tuple[float, float, float]:
    """
    Return ``(roll, pitch, yaw)`` with ``Rz(yaw) Ry(pitch) Rx(roll) = rotation``.

    Pitch comes from the well-conditioned ``atan2(-R20, hypot(R00, R10))`` and roll from
    ``atan2(R21, R22)``; yaw is then taken from ``R Rx(roll)^T Ry(pitch)^T``, so that the
    product reproduces ``rotation`` to rounding also at and near gimbal lock.
    """
    r = np.asarray(rotation, dtype=float)
    pitch = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    # Near gimbal lock roll is ill-conditioned, but yaw below absorbs its error.
    roll = math.atan2(r[2, 1], r[2, 2])
    rest = r @ rotation_rpy((roll, 0.0, 0.0)).T @ rotation_rpy((0.0, pitch, 0.0)).T
    yaw = math.atan2(rest[1, 0], rest[0, 0])
    return roll, pitch, yaw


def merge_bodies(parts: Sequence[Tuple[Any, ...]]) -> Tuple[float, Matrix, Matrix]:
    """
    Return the mass, COM and inertia about the COM of rigidly joined bodies.

    ``parts`` holds ``(name, mass, com, inertia about the own COM, ...)`` tuples, all in
    one frame.
    """
    if len(parts) == 1:
        return parts[0][1], parts[0][2], parts[0][3]
    mass = sum(p[1] for p in parts)
    com = sum(p[1] * p[2] for p in parts) / mass
    inertia = np.zeros((3, 3))
    for _, m, c, tensor, *_ in parts:
        d = c - com
        inertia += tensor + m * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return mass, com, (inertia + inertia.T) / 2


def compose_origins(origins: Sequence[Tuple[List[float], List[float]]],
                    shift: Any = None) -> Tuple[List[Any], List[Any]]:
    """
    Return xyz and rpy of the product of URDF origins, less ``shift`` along x.

    A single origin is returned as given.  ``shift`` is a flexible link's length (the
    origin is re-expressed in the beam's tip frame): a number, or an expression.
    """
    if len(origins) == 1:
        xyz = [float(v) for v in origins[0][0]]
        rpy = [snap_angle(float(v)) for v in origins[0][1]]
    else:
        total = np.eye(4)
        scale = 0.0
        for xyz_k, rpy_k in origins:
            total = total @ transform(xyz_k, rpy_k)
            scale += math.sqrt(sum(v * v for v in xyz_k))
        xyz = [clean(v, scale) for v in total[:3, 3]]
        rpy = [snap_angle(a) for a in rpy_from_rotation(total[:3, :3])]
    if shift is not None:
        xyz[0] = subtract(xyz[0], shift)
    return xyz, rpy


def subtract(value: Any, shift: Any) -> Any:
    """Return ``value - shift``: a float if both are numbers, else an expression."""
    if _is_number(value) and _is_number(shift):
        return float(value) - float(shift)
    return _expression(value) - _expression(shift)


def _is_number(value: Any) -> bool:
    """Return True for a Python int or float (not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _expression(value: Any) -> se.Basic:
    """Return a number (as the parser converts it) or an expression as an expression."""
    return number(value) if _is_number(value) else value


def clean(value: float, scale: float, exact: bool = False) -> float:
    """Return ``value`` as a float, with rounding noise below the scale set to 0."""
    value = float(value) + 0.0
    if not exact and abs(value) <= ZERO_TOLERANCE * scale:
        return 0.0
    return value


def snap_angle(angle: float) -> Any:
    """Return an angle, exactly k pi/2 when it is within ANGLE_SNAP of a multiple of pi/2."""
    quarter = round(angle / (math.pi / 2))
    if quarter in _RIGHT_ANGLES and abs(angle - quarter * math.pi / 2) <= ANGLE_SNAP:
        return _RIGHT_ANGLES[quarter]
    return angle + 0.0


def numeric_pose(pose: Mapping[str, Any]) -> Optional[Tuple[List[float], List[float]]]:
    """Return xyz and rpy as floats if the pose is all numbers, else None."""
    out = []
    for key in ('xyz', 'rpy'):
        values = pose.get(key, [0.0, 0.0, 0.0])
        if not isinstance(values, (list, tuple)) or len(values) != 3:
            return None
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and
                   math.isfinite(v) for v in values):
            return None
        out.append([float(v) for v in values])
    return out[0], out[1]
