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
import time
from typing import List, Optional, Sequence, Tuple

import symengine as se

from .arm import ArmModel, derive_arm, first_moment, GRAVITY
from .description import System
from .model import SystemModel
from .symbolic import (block_diagonal, christoffel_from_derivatives, is_zero_matrix,
                       reduce_matrix, symmetric_derivatives)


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
    if 'moments' not in model._cache:
        model._cache['moments'] = mass_moments(model)
    return model._cache['moments']


def _trace_product(a: se.DenseMatrix, b: se.DenseMatrix) -> se.Basic:
    """Return ``tr(a b^T)``, the sum of the element-wise product."""
    return se.Add(*a.multiply_elementwise(b))


def _vdot(a: se.DenseMatrix, b: se.DenseMatrix) -> se.Basic:
    """Return the dot product of two column vectors."""
    return se.Add(*a.multiply_elementwise(b))


def mount_metric(large: ArmModel) -> se.DenseMatrix:
    """
    Return ``R_m^T R_m - 1`` of the mount rotation, reduced, computed once per arm model.

    R_m is a product of rotations (orthonormal by construction) unless a beam of the arm
    rotates its tip frame by the linearised ``1 + [theta]x``; only then can it be non-zero, and
    only then is it reduced (which would otherwise leave float round-off of decimal angles).
    """
    if 'mount_metric' not in large._cache:
        R_m = large.mount[0:3, 0:3]
        large._cache['mount_metric'] = (reduce_matrix(R_m.T * R_m - se.eye(3))
                                        if large.rotating_tip else se.zeros(3, 3))
    return large._cache['mount_metric']


def _place(target: se.DenseMatrix, block: se.DenseMatrix, r0: int, c0: int) -> None:
    for r in range(block.rows):
        for c in range(block.cols):
            target[r0 + r, c0 + c] = block[r, c]


def _coupling_derivatives(large: ArmModel, small: ArmModel, mom: MassMoments, o_k, R_k, u_k,
                          W_k, RP, V_j, delta) -> List[se.DenseMatrix]:
    r"""
    Return :math:`\partial E / \partial q_i` of the coupling matrix E by its structure.

    :math:`E = [[M_{L/S}, M_{cp}], [M_{cp}^T, \Delta_S]]` is bilinear in the mount terms
    :math:`(o_k, R_k)` (functions of :math:`q_L`) and the small arm's moments (functions of
    :math:`q_S`), so its derivatives are assembled from the mount's second derivatives and
    the moments' derivatives (:math:`\partial p_S/\partial q_b = P_b`,
    :math:`\partial \Sigma_S/\partial q_b = Q_b + Q_b^T`), each computed once, instead of
    differentiating every entry of E.
    """
    nL, nS = len(large.q), len(small.q)
    N = nL + nS
    R_m = large.mount[0:3, 0:3]
    o_kk = [[None] * nL for _ in range(nL)]
    R_kk = [[None] * nL for _ in range(nL)]
    for k in range(nL):
        for a in range(k, nL):
            o_kk[k][a] = o_kk[a][k] = o_k[k].diff(large.q[a])
            R_kk[k][a] = R_kk[a][k] = R_k[k].diff(large.q[a])
    P = mom.first_jacobian
    delta_d = (symmetric_derivatives(delta, large.q + small.q) if not is_zero_matrix(delta)
               else None)
    out = []
    for a in range(nL):                                     # derivatives along q_L
        D = se.zeros(N, N)
        u_ka = [R_kk[k][a] * mom.first for k in range(nL)]
        W_ka = [R_kk[k][a] * mom.second for k in range(nL)]
        for k in range(nL):
            for j in range(k, nL):
                value = (mom.mass * (_vdot(o_kk[k][a], o_k[j]) + _vdot(o_k[k], o_kk[j][a]))
                         + _vdot(o_kk[k][a], u_k[j]) + _vdot(o_k[k], u_ka[j])
                         + _vdot(o_kk[j][a], u_k[k]) + _vdot(o_k[j], u_ka[k])
                         + _trace_product(W_ka[k], R_k[j]) + _trace_product(W_k[k], R_kk[j][a]))
                D[k, j] = D[j, k] = value
        RaP = R_k[a] * P
        for k in range(nL):
            for j in range(nS):
                value = (_vdot(o_kk[k][a], RP[:, j]) + _vdot(o_k[k], RaP[:, j])
                         + _trace_product(R_kk[k][a], V_j[j])
                         + _trace_product(R_k[k], R_k[a] * mom.mixed[j]))
                D[k, nL + j] = D[nL + j, k] = value
        out.append(D)
    for b in range(nS):                                     # derivatives along q_S
        D = se.zeros(N, N)
        x = small.q[b]
        Pb = P[:, b]
        dSigma = mom.mixed[b] + mom.mixed[b].T
        RkPb = [R * Pb for R in R_k]
        for k in range(nL):
            W = R_k[k] * dSigma
            for j in range(k, nL):
                value = (_vdot(o_k[k], RkPb[j]) + _vdot(o_k[j], RkPb[k])
                         + _trace_product(W, R_k[j]))
                D[k, j] = D[j, k] = value
        dRP = R_m * mom.first_hessian[b]
        dV = [R_m * mom.mixed_derivatives[b][j] for j in range(nS)]
        for k in range(nL):
            for j in range(nS):
                value = _vdot(o_k[k], dRP[:, j]) + _trace_product(R_k[k], dV[j])
                D[k, nL + j] = D[nL + j, k] = value
        out.append(D)
    if delta_d is not None:
        for i in range(N):
            for r in range(nS):
                for c in range(nS):
                    out[i][nL + r, nL + c] = delta_d[i][r, c]
    return out


def compose_models(system: System, large: ArmModel, small: ArmModel,
                   moments: Optional[MassMoments] = None,
                   gravity: Sequence[se.Basic] = GRAVITY) -> SystemModel:
    """Compose the coupled model from the two arms' own models (and the small arm's moments)."""
    start = time.perf_counter()
    mom = moments if moments is not None else arm_moments(small)
    nL, nS = len(large.q), len(small.q)
    R_m = large.mount[0:3, 0:3]
    o_m = large.mount[0:3, 3]
    o_k = [o_m.diff(x) for x in large.q]
    R_k = [R_m.diff(x) for x in large.q]
    u_k = [R * mom.first for R in R_k]                      # R_k p_S
    W_k = [R * mom.second for R in R_k]                     # R_k Sigma_S

    M_LS = se.zeros(nL, nL)
    for k in range(nL):
        for j in range(k, nL):
            value = (mom.mass * _vdot(o_k[k], o_k[j]) + _vdot(o_k[k], u_k[j])
                     + _vdot(o_k[j], u_k[k]) + _trace_product(W_k[k], R_k[j]))
            M_LS[k, j] = M_LS[j, k] = value

    RP = R_m * mom.first_jacobian                           # R_m P
    V_j = [R_m * Qj for Qj in mom.mixed]                    # R_m Q_j
    M_cp = se.zeros(nL, nS)
    for k in range(nL):
        for j in range(nS):
            M_cp[k, j] = _vdot(o_k[k], RP[:, j]) + _trace_product(R_k[k], V_j[j])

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

    N = nL + nS
    M = se.zeros(N, N)
    _place(M, large.M + M_LS, 0, 0)
    _place(M, M_cp, 0, nL)
    _place(M, M_cp.T, nL, 0)
    _place(M, M_SS, nL, nL)

    g = se.Matrix(list(gravity))
    G = se.zeros(N, 1)
    G_L = large.gravity_vector(gravity)
    for k in range(nL):
        G[k, 0] = G_L[k, 0] - _vdot(mom.mass * o_k[k] + u_k[k], g)
    G_S = -(mom.first_jacobian.T * (R_m.T * g))
    _place(G, G_S, nL, 0)
    potential = (large.gravity_potential(gravity)
                 - _vdot(mom.mass * o_m + R_m * mom.first, g))

    q = large.q + small.q
    qd = large.qd + small.qd

    def coriolis() -> se.DenseMatrix:
        dE = _coupling_derivatives(large, small, mom, o_k, R_k, u_k, W_k, RP, V_j, delta)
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
        constants=constants, coriolis_builder=coriolis,
        derivation_seconds=time.perf_counter() - start)


def compose(system: System) -> SystemModel:
    """Derive each arm's own model and compose the coupled model."""
    start = time.perf_counter()
    large = derive_arm(system.large_arm)
    small = derive_arm(system.small_arm)
    model = compose_models(system, large, small)
    object.__setattr__(model, 'derivation_seconds', time.perf_counter() - start)
    return model
