r"""
Derive the closed-form dynamics of one serial arm of rigid links and assumed-mode beams.

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + K q + G(q) = B \tau

Every material point of a body is written as :math:`r = \sum_\alpha c_\alpha(q) f_\alpha(x)`,
with material functions :math:`f_0 = 1, f_1, \dots` and coefficient vectors :math:`c_\alpha`
(the body origin and frame columns for a rigid body; the origin, the beam axis and the
modal directions for a beam).  With the Gram matrix :math:`\Gamma_{\alpha\beta} = \int f_\alpha
f_\beta\,dm` the paper's :math:`M = \sum \int J^T J\,dm` (eq. 10) becomes

.. math::

    M_{kj} = \sum_{bodies} \sum_{\alpha\beta} \Gamma_{\alpha\beta}\,
             \frac{\partial c_\alpha}{\partial q_k} \cdot \frac{\partial c_\beta}{\partial q_j},

which for a rigid body is the trace form :math:`m\,o_k\cdot o_j + o_k^T R_j c + c^T R_k^T o_j
+ \mathrm{tr}(R_k \Sigma R_j^T)`, :math:`\Sigma = m\,\bar s \bar s^T + \tfrac12 \mathrm{tr}(I)
\mathbf{1} - I`.  It stays exact when a flexible tip makes the rotation blocks non-orthonormal
(no angular-velocity Jacobian is used).

==================  ========  ==========================================================
Symbol              Shape     Meaning
==================  ========  ==========================================================
``q``, ``qd``       N         joint coordinates, then modal coordinates (paper order)
``M``               N x N     inertia matrix
``K``               N x N     modal stiffness, eq. (24)
``G``               N         gravity forces :math:`\partial V_g / \partial q`, eq. (20)
``B``               N x n_j   input matrix, eq. (21)/(25)
``mount``           4 x 4     arm base -> mount frame (where a small arm sits)
``gravity``         3         gravity acceleration in the arm's base frame
==================  ========  ==========================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import symengine as se

from .description import Arm, FlexibleLink, Joint, RigidLink
from .expressions import symbol
from .kinematics import beam_tip_transform, joint_motion, origin_transform
from .modes import beam_constants
from .derived import DerivedTerms
from .symbolic import christoffel

GRAVITY = (symbol('gravity_x'), symbol('gravity_y'), symbol('gravity_z'))


def velocity_symbol(name: str) -> se.Symbol:
    """Return the velocity symbol of the coordinate ``name``."""
    return symbol(f'{name}_dot')


@dataclass(frozen=True)
class Body:
    """Hold a body's coefficient vectors ``c_alpha(q)`` and Gram matrix of mass moments."""

    name: str
    basis: Tuple[se.DenseMatrix, ...]
    gram: se.DenseMatrix


@dataclass(frozen=True)
class ArmModel:
    """Hold the closed-form model of one serial chain."""

    name: str
    coordinates: Tuple[str, ...]
    joint_coordinates: Tuple[str, ...]
    q: Tuple[se.Symbol, ...]
    qd: Tuple[se.Symbol, ...]
    bodies: Tuple[Body, ...]
    mount: se.DenseMatrix
    M: se.DenseMatrix
    K: se.DenseMatrix
    B: se.DenseMatrix
    constants: Mapping[se.Symbol, se.Basic]
    rotating_tip: bool = False
    derived: DerivedTerms = field(default_factory=DerivedTerms, compare=False, repr=False)

    def coriolis(self) -> se.DenseMatrix:
        """Return the arm's own Christoffel-form ``C(q, qd)`` (computed once, then kept)."""
        return self.derived.get('coriolis', lambda: christoffel(self.M, self.q, self.qd))

    def gravity_potential(self, gravity: Sequence[se.Basic] = GRAVITY) -> se.Basic:
        """Return the gravity potential ``-g . integral r dm``."""
        return -dot(gravity, first_moment(self.bodies))

    def elastic_potential(self) -> se.Basic:
        """Return the elastic potential ``q^T K q / 2``."""
        qv = se.Matrix(list(self.q))
        return (qv.T * self.K * qv)[0, 0] / 2

    def gravity_vector(self, gravity: Sequence[se.Basic] = GRAVITY) -> se.DenseMatrix:
        """Return ``G = dV_g/dq`` (column)."""
        return gradient(self.gravity_potential(gravity), self.q)


def dot(a: Sequence[se.Basic], b: Sequence[se.Basic]) -> se.Basic:
    """Return the dot product of two 3-vectors."""
    return sum((a[i] * b[i] for i in range(3)), se.Integer(0))


def gradient(expr: se.Basic, q: Sequence[se.Symbol]) -> se.DenseMatrix:
    """Return the column of partial derivatives of ``expr``."""
    return se.Matrix([expr.diff(x) for x in q])


def first_moment(bodies: Sequence[Body]) -> se.DenseMatrix:
    r"""Return :math:`\int r\,dm` over all bodies (3x1)."""
    total = se.zeros(3, 1)
    for body in bodies:
        for a, c in enumerate(body.basis):
            if body.gram[0, a] != 0:
                total += body.gram[0, a] * c
    return total


def rigid_body(link: RigidLink, frame: se.DenseMatrix) -> Optional[Body]:
    """Return the body of a rigid link in the given frame, or None if it is massless."""
    inertia = link.inertia.matrix()
    if link.mass == 0 and all(x == 0 for x in inertia):
        return None
    m = link.mass
    com = se.Matrix(list(link.com))
    sigma = m * com * com.T + se.eye(3) * ((inertia[0, 0] + inertia[1, 1] + inertia[2, 2]) / 2)
    sigma = sigma - inertia
    gram = se.zeros(4, 4)
    gram[0, 0] = m
    for r in range(3):
        gram[0, r + 1] = gram[r + 1, 0] = m * com[r]
        for c in range(3):
            gram[r + 1, c + 1] = sigma[r, c]
    basis = (frame[0:3, 3], frame[0:3, 0], frame[0:3, 1], frame[0:3, 2])
    return Body(link.name, basis, gram)


def beam_body(link: FlexibleLink, frame: se.DenseMatrix, q_f: Sequence[se.Symbol],
              consts) -> Body:
    r"""
    Return the body of an Euler-Bernoulli beam along +x of ``frame``.

    With ``geometric_stiffening`` every pair of modes adds the material function
    :math:`h_{ab}` with the coefficient :math:`-m_{ab} q_a q_b e_x / (2\ell)`
    (:mod:`serialdyn_ros.core.foreshortening`).
    """
    n = link.modes
    rho, length = link.mass_per_length, link.length
    bend = frame[0:3, 1] if link.bending == 'y' else frame[0:3, 2]
    basis = [frame[0:3, 3], frame[0:3, 0]] + [q * bend for q in q_f]
    fs = consts.foreshortening
    pairs = fs.pairs if fs is not None else ()
    for a, b in pairs:
        basis.append(-fs.multiplicity((a, b)) * q_f[a] * q_f[b] / (2 * length) * frame[0:3, 0])
    gram = se.zeros(len(basis), len(basis))
    gram[0, 0] = rho * length
    gram[0, 1] = gram[1, 0] = rho * length ** 2 / 2
    gram[1, 1] = rho * length ** 3 / 3
    for k in range(n):
        gram[0, k + 2] = gram[k + 2, 0] = rho * length * consts.integral[k]
        gram[1, k + 2] = gram[k + 2, 1] = rho * length ** 2 * consts.moment[k]
        for j in range(n):
            gram[j + 2, k + 2] = rho * length * consts.mass[j, k]
    for i in range(len(pairs)):
        r = n + 2 + i
        gram[0, r] = gram[r, 0] = rho * length * fs.integral[i]
        gram[1, r] = gram[r, 1] = rho * length ** 2 * fs.moment[i]
        for k in range(n):
            gram[k + 2, r] = gram[r, k + 2] = rho * length * fs.modal[k][i]
        for j in range(len(pairs)):
            gram[n + 2 + j, r] = rho * length * fs.gram[j][i]
    return Body(link.name, tuple(basis), gram)


def shortening(link: FlexibleLink, consts, q_f: Sequence[se.Symbol]) -> se.Basic:
    r"""Return the tip's foreshortening :math:`\sum m_{ab} q_a q_b h_{ab}(1) / 2\ell` (or 0)."""
    fs = consts.foreshortening
    if fs is None:
        return se.Integer(0)
    return se.Add(*[fs.multiplicity(p) * q_f[p[0]] * q_f[p[1]] * t
                    for p, t in zip(fs.pairs, fs.tip)]) / (2 * link.length)


def mass_matrix(bodies: Sequence[Body], q: Sequence[se.Symbol]) -> se.DenseMatrix:
    r"""Return :math:`\sum_b \sum_{\alpha\beta} \Gamma_{\alpha\beta} J_\alpha^T J_\beta`."""
    qv = se.Matrix(list(q))
    n = len(q)
    M = se.zeros(n, n)
    for body in bodies:
        jac = [c.jacobian(qv) for c in body.basis]
        for a in range(len(jac)):
            for b in range(a, len(jac)):
                w = body.gram[a, b]
                if w == 0:
                    continue
                term = jac[a].T * jac[b]
                if a != b:
                    term = term + term.T
                M += w * term
    return M


def derive_chain(name: str, joints: Sequence[Joint], coordinates: Sequence[str],
                 pre: Optional[Mapping[int, se.DenseMatrix]] = None,
                 tip: Optional[se.DenseMatrix] = None,
                 tip_loads: Optional[Mapping[str, Tuple[float, float]]] = None) -> ArmModel:
    """
    Derive the model of a serial chain of joints.

    ``coordinates`` fixes the coordinate order (joint and mode names); ``pre[i]`` is an
    extra fixed transform inserted before joint i's origin (how the direct route mounts a
    second chain on the first); ``tip`` is the last link frame -> mount transform;
    ``tip_loads`` maps a ``clamped_mass`` link's name to its ``(mu, j)``.
    """
    tip_loads = tip_loads or {}
    pre = pre or {}
    sym = {c: symbol(c) for c in coordinates}
    index = {c: k for k, c in enumerate(coordinates)}
    n = len(coordinates)
    frame = se.eye(4)
    bodies: List[Body] = []
    constants: Dict[se.Symbol, se.Basic] = {}
    K = se.zeros(n, n)
    moving = [joint for joint in joints if not joint.is_fixed]
    B = se.zeros(n, len(moving))
    armature = se.zeros(n, n)
    col = -1
    for position, joint in enumerate(joints):
        if position in pre:
            frame = frame * pre[position]
        frame = frame * origin_transform(joint.origin)
        if joint.is_fixed:
            # Welded: the link rides on the previous link's frame through the origin.
            body = rigid_body(joint.link, frame)
            if body is not None:
                bodies.append(body)
            continue
        col += 1
        frame = frame * joint_motion(joint.type, joint.axis, sym[joint.name])
        B[index[joint.name], col] = 1
        armature[index[joint.name], index[joint.name]] = joint.armature
        link = joint.link
        if isinstance(link, FlexibleLink):
            consts = beam_constants(link, tip_loads.get(link.name))
            constants.update(consts.values)
            q_f = [sym[m] for m in link.mode_names]
            bodies.append(beam_body(link, frame, q_f, consts))
            rows = [index[m] for m in link.mode_names]
            for a, ra in enumerate(rows):
                B[ra, col] = consts.root_slope[a] / link.length
                for b, rb in enumerate(rows):
                    K[ra, rb] = link.flexural_rigidity / link.length ** 3 * consts.stiffness[a, b]
            frame = frame * beam_tip_transform(
                link.length, link.bending, consts.tip,
                [s / link.length for s in consts.slope], q_f, link.tip_rotation,
                shortening(link, consts, q_f))
        else:
            body = rigid_body(link, frame)
            if body is not None:
                bodies.append(body)
    mount = frame * tip if tip is not None else frame
    q = tuple(sym[c] for c in coordinates)
    qd = tuple(velocity_symbol(c) for c in coordinates)
    M = mass_matrix(bodies, q) + armature
    return ArmModel(name=name, coordinates=tuple(coordinates),
                    joint_coordinates=tuple(j.name for j in moving), q=q, qd=qd,
                    bodies=tuple(bodies), mount=mount, M=M, K=K, B=B, constants=constants,
                    rotating_tip=any(isinstance(j.link, FlexibleLink) and j.link.tip_rotation
                                     for j in joints))


def derive_arm(arm: Arm,
               tip_loads: Optional[Mapping[str, Tuple[float, float]]] = None) -> ArmModel:
    """
    Derive one arm's own model, in its own base frame.

    ``tip_loads`` (from :func:`serialdyn_ros.core.clamped_mass.tip_loads` of the system)
    chooses the shapes of its ``clamped_mass`` links.
    """
    return derive_chain(arm.name, arm.joints, arm.coordinate_names,
                        tip=origin_transform(arm.tip), tip_loads=tip_loads)
