r"""
Compose the coupled model at evaluation time, from each arm's own terms (issue #15.1).

The symbolic composition (:mod:`serialdyn_ros.core.compose`) writes the coupled ``M`` in
the mount terms :math:`o_k, R_k` of the large arm and the mass moments
:math:`m, p, \Sigma, P_j, Q_j` of the small arm.  Here the same formulas are evaluated with
numbers: each arm's own terms (its ``M``, :math:`\partial M/\partial q`, ``G``, the mount
frame and its derivatives, the moments and their derivatives) are straight-line code of
that arm's coordinates only, and the coupling is assembled from them, so the code grows
with the two arms, not with the whole chain.

With :math:`v = \sum_k o_k \dot q_k` and :math:`\dot R = \sum_k R_k \dot q_k` (the mount's
velocity), :math:`\dot p = \sum_j P_j \dot q_j`, :math:`\dot Q = \sum_j Q_j \dot q_j` and the
coupling matrix :math:`E = [[M_{L/S}, M_{cp}], [M_{cp}^T, \Delta_S]]`,

.. math::

    (M_{L/S})_{kj} &= m\,o_k\cdot o_j + o_k\cdot a_j + o_j\cdot a_k
                      + \langle R_k \Sigma, R_j\rangle,\quad a_k = R_k p \\
    (M_{cp})_{kj}  &= o_k\cdot R P_j + \langle R_k, R Q_j\rangle,\qquad
    (\Delta_S)_{ij} = \langle R^T R - 1, \Xi_{ij}\rangle,\
    \Xi_{ij} = \int \frac{\partial r_S}{\partial q_i}\frac{\partial r_S}{\partial q_j}^T dm

(:math:`\langle A, B\rangle = \mathrm{tr}(A^T B)`).  The coupling momentum :math:`h = E\dot q`
is :math:`h_{Lk} = o_k\cdot\lambda + \langle R_k, \Pi\rangle` with the small arm's momentum
:math:`\lambda = m v + \dot R p + R\dot p` and :math:`\Pi = v p^T + \dot R\Sigma + R\dot Q`,
and :math:`h_{Sj} = \mu\cdot P_j + \langle\Psi, Q_j\rangle + \sum_i \langle R^TR - 1,
\Xi_{ji}\rangle \dot q_i`, :math:`\mu = R^T v`, :math:`\Psi = R^T\dot R`.  The Coriolis
matrix in Christoffel form is then

.. math::

    C = \tfrac12\left(\dot M + W^T - W\right),\qquad W_{ab} = \partial (M\dot q)_b /
    \partial q_a,

where :math:`\dot M` and :math:`W` of each arm's own block come from its own
:math:`\partial M/\partial q` and those of :math:`E` from the derivatives of ``h`` and
``E``, which need only the mount's second derivatives :math:`o_{ka}, R_{ka}` and the
moments' first derivatives (for example :math:`\partial v/\partial q_a = \dot o_a`).
Gravity is :math:`G_{Lk} = G^{own}_{Lk} - g\cdot(m o_k + a_k)`,
:math:`G_{Sj} = -P_j\cdot R^T g`, as in the symbolic composition.

==================  ==========  =================================================
Symbol              Shape       Meaning
==================  ==========  =================================================
``o``, ``R``        3, 3x3      mount origin and rotation (not orthonormal with
                                a beam's ``tip_rotation``)
``o_k``, ``R_k``    3, 3x3      their derivatives along large-arm coordinate k
``o_ka``, ``R_ka``  3, 3x3      second derivatives
``m``, ``p``        1, 3        small-arm mass and first moment (its base frame)
``Sigma``           3x3         second moment
``P_j``, ``Q_j``    3, 3x3      :math:`\partial p/\partial q_j`, mixed moments
``Xi_ij``           3x3         velocity Gram (only with a rotating beam tip)
==================  ==========  =================================================
"""

from __future__ import annotations

from typing import Dict, List, Sequence, Tuple

import symengine as se

from . import codegen
from .arm import ArmModel, GRAVITY
from .compose import arm_moments, mount_derivatives, mount_metric
from .model import SystemModel
from .staged import Program
from .symbolic import is_zero_matrix

Outputs = List[Tuple[str, se.Basic]]
#: what :class:`Assembly` stages, from least to most
LEVELS = ('potential', 'large_mass', 'mass', 'velocity')


def _inner(a: se.DenseMatrix, b: se.DenseMatrix) -> se.Basic:
    """Return the sum of the entrywise products (dot product, or tr(a^T b))."""
    terms = [x * y for x, y in zip(_entries(a), _entries(b)) if x != 0 and y != 0]
    return se.Add(*terms) if terms else se.Integer(0)


def _entries(m: se.DenseMatrix) -> List[se.Basic]:
    return [e for row in m.tolist() for e in row]


def _combine(pairs, rows: int = 3, cols: int = 1) -> se.DenseMatrix:
    """Return sum(w * X) over (weight, matrix) pairs (zeros(rows, cols) when empty)."""
    total = None
    for w, x in pairs:
        if w == 0 or is_zero_matrix(x):
            continue
        term = x * w
        total = term if total is None else total + term
    return total if total is not None else se.zeros(rows, cols)


def velocity_gram(small: ArmModel) -> List[List[se.DenseMatrix]]:
    r"""Return :math:`\Xi_{ij} = \int \partial_i r\,\partial_j r^T dm` (3x3 each)."""
    qv = se.Matrix(list(small.q))
    n = len(small.q)
    xi = [[se.zeros(3, 3) for _ in range(n)] for _ in range(n)]
    for body in small.bodies:
        jac = [c.jacobian(qv) for c in body.basis]
        for a in range(len(jac)):
            for b in range(len(jac)):
                w = body.gram[a, b]
                if w == 0:
                    continue
                for i in range(n):
                    for j in range(n):
                        xi[i][j] += w * jac[a][:, i] * jac[b][:, j].T
    return xi


class Assembly:
    """Build one kernel's straight-line program of the composition at evaluation time."""

    def __init__(self, model: SystemModel, large: ArmModel, small: ArmModel,
                 params: Sequence[se.Basic], level: str = 'velocity') -> None:
        """
        Stage each arm's own terms for ``level``.

        ``potential``: what the gravity potential needs (mount pose, mass, first moment);
        ``large_mass``: the large arm's own M too; ``mass``: everything M and G need;
        ``velocity``: also the derivatives that C needs.
        """
        if level not in LEVELS:
            raise ValueError(f'level must be one of {", ".join(LEVELS)}, got {level!r}')
        self.nL, self.nS = len(large.q), len(small.q)
        self.n = self.nL + self.nS
        subs, names = codegen._fresh_inputs([('q', model.q), ('qd', model.qd), ('p', params)])
        self.program = Program(names)
        self.qd = [subs[s] for s in model.qd]
        self.q = [subs[s] for s in model.q]
        self.g = se.Matrix([subs[s] for s in GRAVITY])
        self.rotating = not is_zero_matrix(mount_metric(large))
        self._subs = subs
        self._model = model
        self._leaves(large, small, LEVELS.index(level))

    def tr(self, expr) -> se.Basic:
        """Return ``expr`` in the kernel's input symbols."""
        return codegen._subs(expr, self._subs)

    def _tm(self, m: se.DenseMatrix) -> se.DenseMatrix:
        return se.Matrix(m.rows, m.cols, [self.tr(e) for e in _entries(m)])

    # -- each arm's own terms ------------------------------------------------------------
    def _leaves(self, large: ArmModel, small: ArmModel, level: int) -> None:
        """
        Stage each arm's own terms in outlined groups (one C function each).

        Groups: the large arm's pose, mass and gravity terms; the small arm's moments and
        mass; then (``velocity``) each arm's derivatives.  A kernel calls only the groups
        its outputs need.
        """
        nL, nS = self.nL, self.nS
        mom = arm_moments(small)
        groups: List[Dict[str, se.DenseMatrix]] = [{}, {}, {}, {}]
        large_mass, small_mass, large_velocity, small_velocity = groups
        large_mass['VL'] = se.Matrix([[self.tr(large.gravity_potential(GRAVITY))]])
        large_mass['o'] = self._tm(large.mount[0:3, 3])
        large_mass['R'] = self._tm(large.mount[0:3, 0:3])
        small_mass['m'] = se.Matrix([[self.tr(mom.mass)]])
        small_mass['p'] = self._tm(mom.first)
        if level >= 1:
            large_mass['LM'] = self._tm(large.M)
        if level >= 2:
            self._mass_leaves(large, small, mom, large_mass, small_mass)
        if level >= 3:
            mount = mount_derivatives(large)
            for i, x in enumerate(large.q):
                large_velocity[f'LD{i}'] = self._tm(large.M.diff(x))
            for i, x in enumerate(small.q):
                small_velocity[f'SD{i}'] = self._tm(small.M.diff(x))
            for k in range(nL):
                for a in range(k, nL):
                    large_velocity[f'o{k}_{a}'] = self._tm(mount.origin2[k][a])
                    large_velocity[f'R{k}_{a}'] = self._tm(mount.rotation2[k][a])
            for j in range(nS):
                for b in range(nS):
                    if b >= j:
                        small_velocity[f'P{j}_{b}'] = self._tm(mom.first_hessian[b][:, j])
                    small_velocity[f'Q{j}_{b}'] = self._tm(mom.mixed_derivatives[b][j])
            if self.rotating:
                xi = small.derived.get('velocity_gram', lambda: velocity_gram(small))
                for i in range(nS):
                    for j in range(i, nS):
                        for b, x in enumerate(small.q):
                            small_velocity[f'X{i}_{j}_{b}'] = self._tm(xi[i][j].diff(x))
        self.leaf: Dict[str, se.DenseMatrix] = {}
        for group in groups:
            if group:
                keys = list(group)
                staged = self.program.matrices([group[k] for k in keys], outline=True)
                self.leaf.update(zip(keys, staged))
        self.m = self.leaf['m'][0, 0]

    def _mass_leaves(self, large: ArmModel, small: ArmModel, mom,
                     large_mass: Dict[str, se.DenseMatrix],
                     small_mass: Dict[str, se.DenseMatrix]) -> None:
        """Add what M and G need: the mount's derivatives, the moments, the arms' own M."""
        mount = mount_derivatives(large)
        large_mass['GL'] = self._tm(large.gravity_vector(GRAVITY))
        for k in range(self.nL):
            large_mass[f'o{k}'] = self._tm(mount.origin[k])
            large_mass[f'R{k}'] = self._tm(mount.rotation[k])
        small_mass['SM'] = self._tm(small.M)
        small_mass['Sigma'] = self._tm(mom.second)
        for j in range(self.nS):
            small_mass[f'P{j}'] = self._tm(mom.first_jacobian[:, j])
            small_mass[f'Q{j}'] = self._tm(mom.mixed[j])
        if self.rotating:
            xi = small.derived.get('velocity_gram', lambda: velocity_gram(small))
            for i in range(self.nS):
                for j in range(i, self.nS):
                    small_mass[f'X{i}_{j}'] = self._tm(xi[i][j])

    def o_k(self, k: int) -> se.DenseMatrix:
        return self.leaf[f'o{k}']

    def R_k(self, k: int) -> se.DenseMatrix:
        return self.leaf[f'R{k}']

    def o_ka(self, k: int, a: int) -> se.DenseMatrix:
        return self.leaf[f'o{min(k, a)}_{max(k, a)}']

    def R_ka(self, k: int, a: int) -> se.DenseMatrix:
        return self.leaf[f'R{min(k, a)}_{max(k, a)}']

    def P_jb(self, j: int, b: int) -> se.DenseMatrix:
        return self.leaf[f'P{min(j, b)}_{max(j, b)}']

    def xi(self, i: int, j: int) -> se.DenseMatrix:
        return self.leaf[f'X{i}_{j}'] if i <= j else self.leaf[f'X{j}_{i}'].T

    def dxi(self, i: int, j: int, b: int) -> se.DenseMatrix:
        return self.leaf[f'X{i}_{j}_{b}'] if i <= j else self.leaf[f'X{j}_{i}_{b}'].T

    def own_derivative(self, i: int, r: int, c: int) -> se.Basic:
        """Return the arm's own dM_rc/dq_i (global indices) or 0 across the arms."""
        nL = self.nL
        if max(i, r, c) < nL:
            return self.leaf[f'LD{i}'][r, c]
        if min(i, r, c) >= nL:
            return self.leaf[f'SD{i - nL}'][r - nL, c - nL]
        return se.Integer(0)

    # -- the coupling: M, G, energies ----------------------------------------------------
    def mass_terms(self) -> None:
        """Stage the coupling blocks of M and the gravity forces."""
        nL, nS, lf = self.nL, self.nS, self.leaf
        R, p, Sigma = lf['R'], lf['p'], lf['Sigma']
        names = [f'a{k}' for k in range(nL)] + [f'b{k}' for k in range(nL)]
        mats = [self.R_k(k) * p for k in range(nL)] + [self.R_k(k) * Sigma for k in range(nL)]
        names += [f'e{j}' for j in range(nS)] + [f'F{j}' for j in range(nS)]
        mats += [R * lf[f'P{j}'] for j in range(nS)] + [R * lf[f'Q{j}'] for j in range(nS)]
        names += ['Rg']
        mats += [R.T * self.g]
        if self.rotating:
            names.append('Dm')
            mats.append(R.T * R - se.eye(3))
        self.mid = dict(zip(names, self.program.matrices(mats, outline=True)))
        mid, m = self.mid, self.m
        E = [[se.Integer(0)] * self.n for _ in range(self.n)]
        for k in range(nL):
            for j in range(k, nL):
                E[k][j] = E[j][k] = (m * _inner(self.o_k(k), self.o_k(j))
                                     + _inner(self.o_k(k), mid[f'a{j}'])
                                     + _inner(self.o_k(j), mid[f'a{k}'])
                                     + _inner(mid[f'b{k}'], self.R_k(j)))
            for j in range(nS):
                E[k][nL + j] = E[nL + j][k] = (_inner(self.o_k(k), mid[f'e{j}'])
                                               + _inner(self.R_k(k), mid[f'F{j}']))
        if self.rotating:
            for i in range(nS):
                for j in range(i, nS):
                    E[nL + i][nL + j] = E[nL + j][nL + i] = _inner(mid['Dm'], self.xi(i, j))
        self.E = E
        G = []
        for k in range(nL):
            G.append(lf['GL'][k, 0] - _inner(self.g, m * self.o_k(k) + mid[f'a{k}']))
        for j in range(nS):
            G.append(-_inner(lf[f'P{j}'], mid['Rg']))
        self.G = G

    def mass_entry(self, r: int, c: int) -> se.Basic:
        """Return M_rc = the arm's own block + the coupling."""
        nL = self.nL
        own = se.Integer(0)
        if r < nL and c < nL:
            own = self.leaf['LM'][r, c]
        elif r >= nL and c >= nL:
            own = self.leaf['SM'][r - nL, c - nL]
        return own + self.E[r][c]

    def potential(self) -> se.Basic:
        """Return the gravity potential V_L - g . (m o + R p)."""
        lf = self.leaf
        return lf['VL'][0, 0] - _inner(self.g, self.m * lf['o'] + lf['R'] * lf['p'])

    # -- the Coriolis matrix -------------------------------------------------------------
    def coriolis(self) -> List[List[se.Basic]]:
        """Return C (N x N) in Christoffel form; needs :meth:`mass_terms` first."""
        nL, nS, n = self.nL, self.nS, self.n
        lf, mid, m = self.leaf, self.mid, self.m
        qL, qS = self.qd[:nL], self.qd[nL:]
        R, p, Sigma = lf['R'], lf['p'], lf['Sigma']
        P = [lf[f'P{j}'] for j in range(nS)]
        Q = [lf[f'Q{j}'] for j in range(nS)]
        RL = [self.R_k(k) for k in range(nL)]
        oL = [self.o_k(k) for k in range(nL)]
        # Velocities of the mount and of the moments (first stage).
        names = ['v', 'Rd', 'pd', 'Qd']
        mats = [_combine(zip(qL, oL)), _combine(zip(qL, RL), 3, 3),
                _combine(zip(qS, P)), _combine(zip(qS, Q), 3, 3)]
        for a in range(nL):
            names += [f'od{a}', f'Rd{a}']
            mats += [_combine((qL[k], self.o_ka(k, a)) for k in range(nL)),
                     _combine(((qL[k], self.R_ka(k, a)) for k in range(nL)), 3, 3)]
        for j in range(nS):
            names += [f'Pd{j}', f'Qt{j}', f'Qp{j}']
            mats += [_combine((qS[b], self.P_jb(j, b)) for b in range(nS)),
                     _combine(((qS[b], lf[f'Q{j}_{b}']) for b in range(nS)), 3, 3),
                     _combine(((qS[i], lf[f'Q{i}_{j}']) for i in range(nS)), 3, 3)]
        if self.rotating:
            for i in range(nS):
                names += [f'XQ{i}'] + [f'XP{i}_{a}' for a in range(nS)]
                mats += [_combine(((qS[c], self.xi(i, c)) for c in range(nS)), 3, 3)]
                mats += [_combine(((qS[c], self.dxi(i, c, a)) for c in range(nS)), 3, 3)
                         for a in range(nS)]
                for j in range(i, nS):
                    names.append(f'Xd{i}_{j}')
                    mats.append(_combine(((qS[b], self.dxi(i, j, b)) for b in range(nS)),
                                         3, 3))
        V = dict(zip(names, self.program.matrices(mats, outline=True)))
        v, Rd, pd, Qd = V['v'], V['Rd'], V['pd'], V['Qd']
        # Momenta and their derivatives (second stage).
        names = ['lam', 'Pi', 'mu', 'Psi']
        mats = [v * m + Rd * p + R * pd, v * p.T + Rd * Sigma + R * Qd, R.T * v, R.T * Rd]
        Sd = Qd + Qd.T
        for k in range(nL):
            od, Rdk = V[f'od{k}'], V[f'Rd{k}']
            names += [f'ad{k}', f'bd{k}', f'lam{k}', f'Pi{k}', f'mu{k}', f'Psi{k}']
            mats += [Rdk * p + RL[k] * pd, Rdk * Sigma + RL[k] * Sd,
                     od * m + Rdk * p + RL[k] * pd, od * p.T + Rdk * Sigma + RL[k] * Qd,
                     RL[k].T * v + R.T * od, RL[k].T * Rd + R.T * Rdk]
            if self.rotating:
                names.append(f'D{k}')
                mats.append(RL[k].T * R + R.T * RL[k])
        for j in range(nS):
            names += [f'ed{j}', f'Fd{j}', f'lamS{j}', f'PiS{j}']
            mats += [Rd * P[j] + R * V[f'Pd{j}'], Rd * Q[j] + R * V[f'Qt{j}'],
                     Rd * P[j] + R * V[f'Pd{j}'],
                     v * P[j].T + Rd * (Q[j] + Q[j].T) + R * V[f'Qp{j}']]
        if self.rotating:
            names.append('Dd')
            mats.append(Rd.T * R + R.T * Rd)
        X = dict(zip(names, self.program.matrices(mats, outline=True)))
        Ed = [[se.Integer(0)] * n for _ in range(n)]
        Wc = [[se.Integer(0)] * n for _ in range(n)]
        for k in range(nL):
            od_k = V[f'od{k}']
            for j in range(k, nL):
                od_j = V[f'od{j}']
                Ed[k][j] = (m * (_inner(od_k, oL[j]) + _inner(oL[k], od_j))
                            + _inner(od_k, mid[f'a{j}']) + _inner(oL[k], X[f'ad{j}'])
                            + _inner(od_j, mid[f'a{k}']) + _inner(oL[j], X[f'ad{k}'])
                            + _inner(X[f'bd{k}'], RL[j]) + _inner(mid[f'b{k}'], V[f'Rd{j}']))
            for j in range(nS):
                Ed[k][nL + j] = (_inner(od_k, mid[f'e{j}']) + _inner(oL[k], X[f'ed{j}'])
                                 + _inner(V[f'Rd{k}'], mid[f'F{j}'])
                                 + _inner(RL[k], X[f'Fd{j}']))
            for a in range(nL):         # W[a][k] = d h_Lk / d q_La
                Wc[a][k] = (_inner(self.o_ka(k, a), X['lam']) + _inner(oL[k], X[f'lam{a}'])
                            + _inner(self.R_ka(k, a), X['Pi']) + _inner(RL[k], X[f'Pi{a}']))
            for a in range(nS):         # d h_Lk / d q_Sa
                Wc[nL + a][k] = _inner(oL[k], X[f'lamS{a}']) + _inner(RL[k], X[f'PiS{a}'])
        for j in range(nS):
            for a in range(nL):         # d h_Sj / d q_La
                value = _inner(X[f'mu{a}'], P[j]) + _inner(X[f'Psi{a}'], Q[j])
                if self.rotating:
                    value += _inner(X[f'D{a}'], V[f'XQ{j}'])
                Wc[a][nL + j] = value
            for a in range(nS):         # d h_Sj / d q_Sa
                value = _inner(X['mu'], self.P_jb(j, a)) + _inner(X['Psi'], lf[f'Q{j}_{a}'])
                if self.rotating:
                    value += _inner(mid['Dm'], V[f'XP{j}_{a}'])
                Wc[nL + a][nL + j] = value
            if self.rotating:
                for i in range(j + 1):
                    Ed[nL + i][nL + j] = (_inner(X['Dd'], self.xi(i, j))
                                          + _inner(mid['Dm'], V[f'Xd{i}_{j}']))
        qd = self.qd
        upper = [(k, j) for k in range(n) for j in range(k, n)]
        exprs = [Ed[k][j] + se.Add(*[self.own_derivative(i, k, j) * qd[i] for i in range(n)])
                 for k, j in upper]
        exprs += [Wc[a][b] + se.Add(*[self.own_derivative(a, b, i) * qd[i] for i in range(n)])
                  for a in range(n) for b in range(n)]
        staged = self.program.stage(exprs, outline=True)
        mdot = dict(zip(upper, staged[:len(upper)]))
        W = [staged[len(upper) + a * n:len(upper) + (a + 1) * n] for a in range(n)]
        half = se.Rational(1, 2)
        return [[half * (mdot[(min(k, j), max(k, j))] + W[j][k] - W[k][j]) for j in range(n)]
                for k in range(n)]
