r"""
Compose the coupled model from each arm's own model (paper section 4, corrected).

A point of small-arm body j at :math:`r_S` (small-arm base frame) is at
:math:`r = o_m(q_L) + R_m(q_L) r_S(q_S)` in the world, where :math:`(R_m, o_m)` is the large
arm's mount frame (its tip, including the beam's deflected tip frame :math:`E_L`).  With
:math:`o_k = \partial o_m / \partial q_{Lk}`, :math:`R_k = \partial R_m / \partial q_{Lk}`
and the small arm's mass moments

.. math::

    m_S = \int dm,\quad p_S = \int r_S\,dm,\quad \Sigma_S = \int r_S r_S^T dm,\quad
    P = \partial p_S / \partial q_S,\quad Q_j = \int \frac{\partial r_S}{\partial q_j}
    r_S^T dm,

the blocks of eq. (36) are (eqs. 37/38, written symmetric and exact)

.. math::

    (M_{L/S})_{kj} &= m_S\,o_k\cdot o_j + o_k\cdot R_j p_S + o_j\cdot R_k p_S
                      + \mathrm{tr}(R_k \Sigma_S R_j^T) \\
    (M_{cp})_{kj}  &= o_k \cdot R_m P_j + \mathrm{tr}(R_k^T R_m Q_j) \\
    M_{SS}         &= M_S + \Delta_S,\quad (\Delta_S)_{ij} = \int \frac{\partial r_S}
                      {\partial q_i}^T (R_m^T R_m - 1) \frac{\partial r_S}{\partial q_j} dm

:math:`\Delta_S` vanishes when the mount rotation is orthonormal (rigid large arm, or no tip
rotation); with ``tip_rotation`` it is second order in the modal coordinates.  Gravity is
:math:`V = V_L - g\cdot(m_S o_m + R_m p_S)`: the small arm's weight loads the large arm's
coordinates (the paper's :math:`R_L G_S` block drops this), and the small arm's own rows are
:math:`-P^T R_m^T g`.  The Coriolis matrix is
:math:`C = C_L \oplus C_S + \mathcal{C}([[M_{L/S}, M_{cp}], [M_{cp}^T, \Delta_S]])`, where
:math:`\mathcal{C}` is the Christoffel operator over all coordinates (the paper's eqs. 42/45/46
drop the derivatives of the coupling blocks with respect to the other arm's coordinates).

==================  ==========  =================================================
Symbol              Shape       Meaning
==================  ==========  =================================================
``o_m``, ``R_m``    3, 3x3      mount origin and rotation in the world
``m_S``             scalar      small-arm mass
``p_S``             3           small-arm first moment, base frame
``Sigma_S``         3x3         small-arm second moment
``P``               3 x nS      Jacobian of ``p_S``
``Q_j``             3x3         mixed moments, one per small-arm coordinate
==================  ==========  =================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import symengine as se

from .arm import ArmModel, derive_arm, first_moment, GRAVITY
from .clamped_mass import tip_loads
from .description import System
from .model import SystemModel
from .symbolic import (block_diagonal, christoffel_from_derivatives, is_zero_matrix,
                       symmetric_derivatives)
from .trig import reduce_matrix


@dataclass(frozen=True)
class MassMoments:
    """Hold the small arm's mass moments about its own base frame."""

    mass: se.Basic
    first: se.DenseMatrix
    second: se.DenseMatrix
    first_jacobian: se.DenseMatrix
    mixed: Tuple[se.DenseMatrix, ...]
    first_hessian: Tuple[se.DenseMatrix, ...]
    mixed_derivatives: Tuple[Tuple[se.DenseMatrix, ...], ...]


def mass_moments(model: ArmModel) -> MassMoments:
    """Return the mass moments of an arm's bodies and their derivatives."""
    qv = se.Matrix(list(model.q))
    mass = sum((b.gram[0, 0] for b in model.bodies), se.Integer(0))
    first = first_moment(model.bodies)
    second = se.zeros(3, 3)
    mixed = [se.zeros(3, 3) for _ in model.q]
    for body in model.bodies:
        jac = [c.jacobian(qv) for c in body.basis]
        for a, ca in enumerate(body.basis):
            for b, cb in enumerate(body.basis):
                w = body.gram[a, b]
                if w == 0:
                    continue
                second += w * ca * cb.T
                for j in range(len(model.q)):
                    col = jac[a][:, j]
                    if not is_zero_matrix(col):
                        mixed[j] += w * col * cb.T
    P = first.jacobian(qv)
    return MassMoments(mass, first, second, P, tuple(mixed),
                       first_hessian=tuple(P.diff(x) for x in model.q),
                       mixed_derivatives=tuple(tuple(Qj.diff(x) for Qj in mixed)
                                               for x in model.q))


def arm_moments(model: ArmModel) -> MassMoments:
    """Return the arm's mass moments, computed once per arm model and then kept."""
    return model.derived.get('moments', lambda: mass_moments(model))


@dataclass(frozen=True)
class MountDerivatives:
    """Hold the large arm's mount-frame derivatives and which of them vanish identically."""

    origin: Tuple[se.DenseMatrix, ...]                      # o_k
    rotation: Tuple[se.DenseMatrix, ...]                    # R_k
    origin2: Tuple[Tuple[se.DenseMatrix, ...], ...]         # o_ka = d o_k / d q_a
    rotation2: Tuple[Tuple[se.DenseMatrix, ...], ...]       # R_ka
    origin_nonzero: Tuple[bool, ...]
    rotation_nonzero: Tuple[bool, ...]
    origin2_nonzero: Tuple[Tuple[bool, ...], ...]
    rotation2_nonzero: Tuple[Tuple[bool, ...], ...]
    rotation_flat: Tuple[se.DenseMatrix, ...]               # R_k as 9-vectors
    rotation2_flat: Tuple[Tuple[se.DenseMatrix, ...], ...]


def mount_derivatives(large: ArmModel) -> MountDerivatives:
    """Return the first and second derivatives of the mount frame, computed once per arm."""
    return large.derived.get('mount_derivatives', lambda: _mount_derivatives(large))


def _mount_derivatives(large: ArmModel) -> MountDerivatives:
    nL = len(large.q)
    R_m = large.mount[0:3, 0:3]
    o_m = large.mount[0:3, 3]
    o_k = [o_m.diff(x) for x in large.q]
    R_k = [R_m.diff(x) for x in large.q]
    o_kk = [[None] * nL for _ in range(nL)]
    R_kk = [[None] * nL for _ in range(nL)]
    for k in range(nL):
        for a in range(k, nL):
            o_kk[k][a] = o_kk[a][k] = o_k[k].diff(large.q[a])
            R_kk[k][a] = R_kk[a][k] = R_k[k].diff(large.q[a])
    return MountDerivatives(
        tuple(o_k), tuple(R_k), tuple(map(tuple, o_kk)), tuple(map(tuple, R_kk)),
        tuple(not _zero(v) for v in o_k), tuple(not _zero(v) for v in R_k),
        tuple(tuple(not _zero(v) for v in row) for row in o_kk),
        tuple(tuple(not _zero(v) for v in row) for row in R_kk),
        tuple(_flat(v) for v in R_k), tuple(tuple(_flat(v) for v in row) for row in R_kk))


def mount_metric(large: ArmModel) -> se.DenseMatrix:
    """
    Return ``R_m^T R_m - 1`` of the mount rotation, reduced, computed once per arm model.

    R_m is a product of rotations (orthonormal by construction) unless a beam of the arm
    rotates its tip frame by the linearised ``1 + [theta]x``; only then can it be non-zero, and
    only then is it reduced (which would otherwise leave float round-off of decimal angles).
    """
    def compute() -> se.DenseMatrix:
        R_m = large.mount[0:3, 0:3]
        return reduce_matrix(R_m.T * R_m - se.eye(3)) if large.rotating_tip else se.zeros(3, 3)
    return large.derived.get('mount_metric', compute)


def _zero(m: se.DenseMatrix) -> bool:
    """Return True if every entry of ``m`` is exactly zero (fast path for the loops below)."""
    return all(e == 0 for e in m)


def _flat(m: se.DenseMatrix) -> se.DenseMatrix:
    """Return ``m`` as a column, so that ``tr(a b^T)`` is ``_flat(a).dot(_flat(b))``."""
    return m.reshape(m.rows * m.cols, 1)


def _sum(terms: List[Tuple[se.DenseMatrix, se.DenseMatrix, bool]]) -> Optional[se.Basic]:
    """
    Return the sum of the dot products of the column pairs flagged non-zero (None: no pair).

    Vectors are dotted as they are and matrices as their :func:`_flat` columns (a trace
    product); one ``dot`` is a single symengine call.
    """
    parts = [a.dot(b) for a, b, nonzero in terms if nonzero]
    return se.Add(*parts) if parts else None


def _set_symmetric(D: List[List[se.Basic]], r: int, c: int, value: Optional[se.Basic]) -> None:
    """Set ``D[r][c] = D[c][r] = value`` unless it is None (D's rows start at zero)."""
    if value is not None:
        D[r][c] = D[c][r] = value


def _zeros(rows: int, cols: int) -> List[List[se.Basic]]:
    """Return a rows x cols nested list of symengine zeros."""
    zero = se.Integer(0)
    return [[zero] * cols for _ in range(rows)]


def _coupling_derivatives(large: ArmModel, small: ArmModel, mom: MassMoments,
                          mount: MountDerivatives, u_k, W_k, RP_cols, V_j,
                          delta) -> List[List[List[se.Basic]]]:
    r"""
    Return :math:`\partial E / \partial q_i` of the coupling matrix E by its structure.

    :math:`E = [[M_{L/S}, M_{cp}], [M_{cp}^T, \Delta_S]]` is bilinear in the mount terms
    :math:`(o_k, R_k)` (functions of :math:`q_L`) and the small arm's moments (functions of
    :math:`q_S`), so its derivatives are assembled from the mount's second derivatives and
    the moments' derivatives (:math:`\partial p_S/\partial q_b = P_b`,
    :math:`\partial \Sigma_S/\partial q_b = Q_b + Q_b^T`), each computed once, instead of
    differentiating every entry of E.  The factors that vanish identically (for example
    :math:`R_k = 0` for a prismatic joint, or every second derivative along a coordinate
    that the mount does not depend on) are known before the products, and their terms are
    skipped.  Each derivative is returned as its nested list of rows.
    """
    nL, nS = len(large.q), len(small.q)
    N = nL + nS
    R_m = large.mount[0:3, 0:3]
    o_k, R_k, o_kk, R_kk = mount.origin, mount.rotation, mount.origin2, mount.rotation2
    Rf, RRf = mount.rotation_flat, mount.rotation2_flat     # as 9-vectors
    no, nR = mount.origin_nonzero, mount.rotation_nonzero   # o_k != 0, R_k != 0
    noo, nRR = mount.origin2_nonzero, mount.rotation2_nonzero
    P = mom.first_jacobian
    nP = [not _zero(P[:, j]) for j in range(nS)]
    nQ = [not _zero(Qj) for Qj in mom.mixed]
    has_p = not _zero(mom.first)
    delta_d = (symmetric_derivatives(delta, large.q + small.q) if not is_zero_matrix(delta)
               else None)
    out = []
    for a in range(nL):                                     # derivatives along q_L
        D = _zeros(N, N)
        if not (nR[a] or any(noo[a]) or any(nRR[a])):
            out.append(D)                                   # E does not depend on q_La
            continue
        u_ka = [R_kk[k][a] * mom.first if nRR[k][a] else None for k in range(nL)]
        W_ka = [_flat(R_kk[k][a] * mom.second) if nRR[k][a] else None for k in range(nL)]
        for k in range(nL):
            for j in range(k, nL):
                mass_part = _sum([(o_kk[k][a], o_k[j], noo[k][a] and no[j]),
                                  (o_k[k], o_kk[j][a], no[k] and noo[j][a])])
                value = _sum([
                    (o_kk[k][a], u_k[j], noo[k][a] and nR[j] and has_p),
                    (o_k[k], u_ka[j], no[k] and nRR[j][a] and has_p),
                    (o_kk[j][a], u_k[k], noo[j][a] and nR[k] and has_p),
                    (o_k[j], u_ka[k], no[j] and nRR[k][a] and has_p),
                    (W_ka[k], Rf[j], nRR[k][a] and nR[j]),
                    (W_k[k], RRf[j][a], nR[k] and nRR[j][a])])
                if mass_part is not None:
                    value = mom.mass * mass_part + (value if value is not None else 0)
                _set_symmetric(D, k, j, value)
        RaP = R_k[a] * P if nR[a] else None
        RaP_cols = [RaP[:, j] if RaP is not None else None for j in range(nS)]
        RaQ = [_flat(R_k[a] * mom.mixed[j]) if nR[a] and nQ[j] else None for j in range(nS)]
        for k in range(nL):
            for j in range(nS):
                value = _sum([
                    (o_kk[k][a], RP_cols[j], noo[k][a] and nP[j]),
                    (o_k[k], RaP_cols[j], no[k] and nR[a] and nP[j]),
                    (RRf[k][a], V_j[j], nRR[k][a] and nQ[j]),
                    (Rf[k], RaQ[j], nR[k] and RaQ[j] is not None)])
                _set_symmetric(D, k, nL + j, value)
        out.append(D)
    for b in range(nS):                                     # derivatives along q_S
        D = _zeros(N, N)
        Pb = P[:, b]
        dSigma = mom.mixed[b] + mom.mixed[b].T
        RkPb = [R * Pb if nR[k] and nP[b] else None for k, R in enumerate(R_k)]
        for k in range(nL):
            W = _flat(R_k[k] * dSigma) if nR[k] and nQ[b] else None
            for j in range(k, nL):
                value = _sum([(o_k[k], RkPb[j], no[k] and RkPb[j] is not None),
                              (o_k[j], RkPb[k], no[j] and RkPb[k] is not None),
                              (W, Rf[j], W is not None and nR[j])])
                _set_symmetric(D, k, j, value)
        dRP = R_m * mom.first_hessian[b]
        dRP_cols = [dRP[:, j] for j in range(nS)]
        dV = [_flat(R_m * mom.mixed_derivatives[b][j]) if any(nR) else None
              for j in range(nS)]
        for k in range(nL):
            for j in range(nS):
                value = _sum([(o_k[k], dRP_cols[j], no[k]), (Rf[k], dV[j], nR[k])])
                _set_symmetric(D, k, nL + j, value)
        out.append(D)
    if delta_d is not None:
        for i in range(N):
            for r in range(nS):
                for c in range(nS):
                    out[i][nL + r][nL + c] = delta_d[i][r, c]
    return out


def compose_models(system: System, large: ArmModel, small: ArmModel,
                   moments: Optional[MassMoments] = None,
                   gravity: Sequence[se.Basic] = GRAVITY) -> SystemModel:
    """Compose the coupled model from the two arms' own models (and the small arm's moments)."""
    mom = moments if moments is not None else arm_moments(small)
    nL, nS = len(large.q), len(small.q)
    R_m = large.mount[0:3, 0:3]
    o_m = large.mount[0:3, 3]
    mount = mount_derivatives(large)
    o_k, R_k, nR = mount.origin, mount.rotation, mount.rotation_nonzero
    Rf = mount.rotation_flat
    zero3 = se.zeros(3, 1)
    zero9 = se.zeros(9, 1)
    u_k = [R * mom.first if nR[k] else zero3 for k, R in enumerate(R_k)]      # R_k p_S
    W_k = [_flat(R * mom.second) if nR[k] else zero9                         # R_k Sigma_S
           for k, R in enumerate(R_k)]

    no = mount.origin_nonzero
    M_LS = _zeros(nL, nL)
    for k in range(nL):
        for j in range(k, nL):
            value = _sum([(o_k[k], u_k[j], no[k] and nR[j]), (o_k[j], u_k[k], no[j] and nR[k]),
                          (W_k[k], Rf[j], nR[k] and nR[j])])
            if no[k] and no[j]:
                value = mom.mass * o_k[k].dot(o_k[j]) + (value if value is not None else 0)
            _set_symmetric(M_LS, k, j, value)
    M_LS = se.Matrix(M_LS)

    RP = R_m * mom.first_jacobian                           # R_m P
    RP_cols = [RP[:, j] for j in range(nS)]
    V_j = [_flat(R_m * Qj) if any(nR) else zero9 for Qj in mom.mixed]       # R_m Q_j
    M_cp = _zeros(nL, nS)
    for k in range(nL):
        for j in range(nS):
            value = _sum([(o_k[k], RP_cols[j], no[k]), (Rf[k], V_j[j], nR[k])])
            if value is not None:
                M_cp[k][j] = value
    M_cp = se.Matrix(M_cp)

    delta = se.zeros(nS, nS)
    D = mount_metric(large)
    if not is_zero_matrix(D):
        qv = se.Matrix(list(small.q))
        for body in small.bodies:
            jac = [c.jacobian(qv) for c in body.basis]
            for a in range(len(jac)):
                for b in range(len(jac)):
                    w = body.gram[a, b]
                    if w != 0:
                        delta += w * (jac[a].T * D * jac[b])
    M_SS = small.M + delta

    M = se.Matrix([a + b for a, b in zip((large.M + M_LS).tolist(), M_cp.tolist())]
                  + [a + b for a, b in zip(M_cp.T.tolist(), M_SS.tolist())])

    g = se.Matrix(list(gravity))
    G_L = large.gravity_vector(gravity)
    G_S = -(mom.first_jacobian.T * (R_m.T * g))
    G = se.Matrix([G_L[k, 0] - (mom.mass * o_k[k] + u_k[k]).dot(g) for k in range(nL)]
                  + [G_S[j, 0] for j in range(nS)])
    potential = (large.gravity_potential(gravity)
                 - (mom.mass * o_m + R_m * mom.first).dot(g))

    q = large.q + small.q
    qd = large.qd + small.qd

    def coriolis() -> se.DenseMatrix:
        dE = _coupling_derivatives(large, small, mom, mount, u_k, W_k, RP_cols, V_j, delta)
        return (block_diagonal(large.coriolis(), small.coriolis())
                + christoffel_from_derivatives(dE, qd))

    constants = dict(large.constants)
    constants.update(small.constants)
    return SystemModel(
        system=system, method='composed',
        coordinates=large.coordinates + small.coordinates,
        actuated=large.joint_coordinates + small.joint_coordinates,
        large_coordinates=large.coordinates, q=q, qd=qd, M=M,
        K=block_diagonal(large.K, small.K), G=G, B=block_diagonal(large.B, small.B),
        gravity_potential=potential,
        blocks={'M_L': large.M, 'M_LS': M_LS, 'M_cp': M_cp, 'M_S': M_SS},
        constants=constants, coriolis_builder=coriolis)


def compose(system: System) -> SystemModel:
    """Derive each arm's own model and compose the coupled model."""
    loads = tip_loads(system)
    large = derive_arm(system.large_arm, loads)
    small = derive_arm(system.small_arm, loads)
    return compose_models(system, large, small)
