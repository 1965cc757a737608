r"""
Recursive rigid-body algorithms run on symbolic temporaries: straight-line code, no swell.

The whole system (large arm, then the small arm through the large arm's ``tip``) is one
chain of rigid bodies (a fixed joint welds its link to the body before it).  The passes
below run on symengine expressions in which every intermediate spatial quantity is
assigned to a fresh temporary (:class:`Tape`), so each expression stays a few operations
long whatever the chain's length.  The robot's numbers fold as they are met (``sin``/``cos``
of constant ``rpy`` offsets become numbers, zero entries vanish); the description's
parameters stay symbols (the kernels' ``p``).  Everything is in world coordinates
(Featherstone's spatial vectors :math:`(\omega, v_O)`, forces :math:`(n_O, f)`), so
composite quantities are sums:

.. math::

    I^C_j = \sum_{l \succeq j} I_l,\qquad \dot I^C_j = \sum_{l \succeq j} \dot I_l,\qquad
    \ell^C_j = \sum_{l \succeq j} I_l v_l,\qquad \dot S_j = v_j \times S_j

    M_{kj} = S_k^T I^C_j S_j \;(k \le j),\qquad
    G_j = -S_j^T \begin{pmatrix} h^C_j \times g \\ m^C_j g \end{pmatrix}

and the Christoffel-consistent Coriolis matrix of Echeandia & Wensing (2021) (Pinocchio's
``computeCoriolisMatrix``), :math:`C = \sum_l J_l^T (I_l \dot J_l + B_l J_l)` with
:math:`B_l = \tfrac12[(v_l\times^*) I_l - I_l (v_l\times) + (I_l v_l)\bar\times^*]`, whose
composite applied to a motion :math:`S` is :math:`\tfrac12(\dot I^C S + S \times^* \ell^C)`:

.. math::

    f^1_j = I^C_j \dot S_j + \tfrac12(\dot I^C_j S_j + S_j \times^* \ell^C_j),\quad
    f^2_j = I^C_j S_j,\quad f^3_j = \tfrac12(\dot I^C_j S_j - S_j \times^* \ell^C_j)

    C_{kj} = S_k^T f^1_j \;(k \le j),\qquad C_{kj} = \dot S_j^T f^2_k + S_j^T f^3_k \;(k > j)

Cost: :math:`O(N)` per body and :math:`O(N^2)` 6-vector dot products for ``M`` and ``C``.

==================  ========  =======================================================
Symbol              Shape     Meaning
==================  ========  =======================================================
``q``, ``qd``       N         joint coordinates (large arm, then small arm)
``(m, h, Ibar)``    1, 3, 3x3 spatial inertia: mass, first moment, inertia about the origin
``S_j``             6         joint j's motion axis in world coordinates
``v_j``             6         body j's spatial velocity
``g``               3         gravity (the kernels' ``p[n_v:n_v+3]``)
``M``, ``C``, ``G``  N x N, N  as in :mod:`serialdyn_ros.core.model`
==================  ========  =======================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import symengine as se

from .description import FlexibleLink, RigidLink, System
from .kinematics import origin_transform

Expr = se.Basic
Vec = List[Expr]
Mat = List[List[Expr]]
ZERO = se.Integer(0)
SNAP = 1e-14


class RecursiveUnsupported(ValueError):
    """Raise when a system cannot take the recursive route (say why)."""


# -- straight-line code ---------------------------------------------------------------------
class Tape:
    """
    Record ``temporary = expression`` statements; numbers and symbols pass through.

    An expression recorded before is not recorded again: its temporary is reused
    (common subexpressions at the level of the statements).
    """

    def __init__(self) -> None:
        """Start an empty tape."""
        self.statements: List[Tuple[object, Expr]] = []
        self._seen: Dict[Expr, Expr] = {}

    def __call__(self, expr: Expr) -> Expr:
        """Return ``expr`` as a number, a symbol or a fresh temporary holding it."""
        expr = fold(expr)
        if expr.is_Number or expr.is_Symbol:
            return expr
        if expr.is_Mul and len(expr.args) == 2 and expr.args[0] == -1 \
                and expr.args[1].is_Symbol:
            return expr
        found = self._seen.get(expr)
        if found is not None:
            return found
        temporary = se.Dummy('t')
        self.statements.append((temporary, expr))
        self._seen[expr] = temporary
        return temporary

    def vector(self, values: Sequence[Expr]) -> Vec:
        """Return the entries of ``values`` through the tape."""
        return [self(v) for v in values]

    def matrix(self, rows: Sequence[Sequence[Expr]]) -> Mat:
        """Return the entries of ``rows`` through the tape."""
        return [[self(v) for v in row] for row in rows]

    def output(self, target: str, expr: Expr) -> None:
        """Record ``target = expr`` (``target`` is C text, e.g. ``M[3]``)."""
        self.statements.append((target, fold(expr)))


def fold(expr: Expr, snap: bool = False) -> Expr:
    """Return ``expr`` as a float when it has no free symbols (``snap``: near 0, +-1 exact)."""
    if not isinstance(expr, se.Basic):
        expr = se.Integer(expr) if isinstance(expr, int) else se.RealDouble(float(expr))
    if expr.is_Integer or expr.free_symbols:
        return expr
    value = float(expr)
    if snap:
        for exact in (-1.0, 0.0, 1.0):
            if abs(value - exact) < SNAP:
                return se.Integer(int(exact))
    if value == int(value) and abs(value) < 2 ** 31:
        return se.Integer(int(value))
    return se.RealDouble(value)


# -- 3-vectors and 3x3 matrices -------------------------------------------------------------
def add(a: Vec, b: Vec) -> Vec:
    """Return a + b."""
    return [x + y for x, y in zip(a, b)]


def sub(a: Vec, b: Vec) -> Vec:
    """Return a - b."""
    return [x - y for x, y in zip(a, b)]


def scale(s: Expr, a: Vec) -> Vec:
    """Return s a."""
    return [s * x for x in a]


def cross(a: Vec, b: Vec) -> Vec:
    """Return a x b."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def dot(a: Sequence[Expr], b: Sequence[Expr]) -> Expr:
    """Return a . b."""
    return se.Add(*[x * y for x, y in zip(a, b)])


def matvec(R: Mat, v: Vec) -> Vec:
    """Return R v."""
    return [dot(row, v) for row in R]


def matmul(A: Mat, B: Mat) -> Mat:
    """Return A B."""
    return [[dot(A[r], [B[k][c] for k in range(3)]) for c in range(3)] for r in range(3)]


def transpose(A: Mat) -> Mat:
    """Return A^T."""
    return [[A[c][r] for c in range(3)] for r in range(3)]


def skew_square(a: Vec, b: Vec) -> Mat:
    """Return [a]x [b]x (= b a^T - (a . b) 1)."""
    d = dot(a, b)
    return [[b[r] * a[c] - (d if r == c else 0) for c in range(3)] for r in range(3)]


def identity() -> Mat:
    """Return the 3x3 identity."""
    return [[se.Integer(int(r == c)) for c in range(3)] for r in range(3)]


# -- spatial inertias -----------------------------------------------------------------------
@dataclass(frozen=True)
class Inertia6:
    """A spatial inertia: mass, first moment ``h = m c`` and inertia ``Ibar`` about the origin."""

    m: Expr
    h: Tuple[Expr, ...]
    Ibar: Tuple[Tuple[Expr, ...], ...]

    @staticmethod
    def zero() -> 'Inertia6':
        """Return the inertia of nothing."""
        return Inertia6(ZERO, (ZERO,) * 3, ((ZERO,) * 3,) * 3)

    def __add__(self, other: 'Inertia6') -> 'Inertia6':
        """Return the inertia of both bodies."""
        return Inertia6(self.m + other.m, tuple(add(list(self.h), list(other.h))),
                        tuple(tuple(a + b for a, b in zip(r, s))
                              for r, s in zip(self.Ibar, other.Ibar)))

    def placed(self, R: Mat, p: Vec) -> 'Inertia6':
        """Return this inertia, given in a frame at (R, p), in the outer frame."""
        hr = matvec(R, list(self.h))
        rot = matmul(matmul(R, [list(r) for r in self.Ibar]), transpose(R))
        a, b, c = skew_square(hr, p), skew_square(p, hr), skew_square(p, p)
        Ibar = [[rot[r][k] - a[r][k] - b[r][k] - self.m * c[r][k] for k in range(3)]
                for r in range(3)]
        return Inertia6(self.m, tuple(add(hr, scale(self.m, p))),
                        tuple(tuple(row) for row in Ibar))

    def taped(self, tape: Tape) -> 'Inertia6':
        """Return this inertia with every entry through ``tape`` (symmetry kept)."""
        entries = {(r, c): tape(self.Ibar[r][c]) for r in range(3) for c in range(r, 3)}
        Ibar = tuple(tuple(entries[(min(r, c), max(r, c))] for c in range(3))
                     for r in range(3))
        return Inertia6(tape(self.m), tuple(tape.vector(self.h)), Ibar)

    def apply(self, omega: Vec, v: Vec) -> Vec:
        """Return the force ``I (omega, v)`` as 6 expressions."""
        Ibar = [list(r) for r in self.Ibar]
        h = list(self.h)
        return add(matvec(Ibar, omega), cross(h, v)) + add(scale(self.m, v), cross(omega, h))


def link_inertia(link: RigidLink) -> Inertia6:
    """Return a rigid link's spatial inertia in its own frame."""
    m = link.mass
    c = [fold(x) for x in link.com]
    Ic = link.inertia.matrix()
    cc = dot(c, c)
    Ibar = tuple(tuple(Ic[r, k] + m * ((cc if r == k else 0) - c[r] * c[k]) for k in range(3))
                 for r in range(3))
    return Inertia6(m, tuple(m * x for x in c), Ibar)


# -- the chain ------------------------------------------------------------------------------
@dataclass(frozen=True)
class ChainBody:
    """One moving joint and the rigid body it moves (welded links merged)."""

    joint: str
    kind: str
    axis: Tuple[Expr, ...]
    rotation: Tuple[Tuple[Expr, ...], ...]
    translation: Tuple[Expr, ...]
    inertia: Inertia6
    small_base: Inertia6
    armature: Expr


@dataclass(frozen=True)
class Chain:
    """The system as one chain: bodies in coordinate order, world-fixed mass, sizes."""

    bodies: Tuple[ChainBody, ...]
    base: Inertia6
    large_size: int


def _transform(T: se.DenseMatrix) -> Tuple[Mat, Vec]:
    R = [[fold(T[r, c], snap=True) for c in range(3)] for r in range(3)]
    return R, [fold(T[r, 3]) for r in range(3)]


def _compose(A: Tuple[Mat, Vec], B: Tuple[Mat, Vec]) -> Tuple[Mat, Vec]:
    (Ra, pa), (Rb, pb) = A, B
    R = [[fold(x, snap=True) for x in row] for row in matmul(Ra, Rb)]
    return R, [fold(x) for x in add(pa, matvec(Ra, pb))]


def rigid_chain(system: System) -> Chain:
    """Return the system as one chain; a flexible link raises :class:`RecursiveUnsupported`."""
    large, small = system.large_arm, system.small_arm
    joints = [(j, 'large_arm', k) for k, j in enumerate(large.joints)]
    joints += [(j, 'small_arm', k) for k, j in enumerate(small.joints)]
    bodies: List[dict] = []
    base = Inertia6.zero()
    pending = (identity(), [ZERO] * 3)
    for position, (joint, arm, k) in enumerate(joints):
        if isinstance(joint.link, FlexibleLink):
            raise RecursiveUnsupported(
                f'{arm}.joints[{k}].link is flexible: the recursive route handles rigid '
                'chains only (the expanded route derives beams)')
        if position == len(large.joints):
            pending = _compose(pending, _transform(origin_transform(large.tip)))
        pending = _compose(pending, _transform(origin_transform(joint.origin)))
        inertia = link_inertia(joint.link)
        if joint.is_fixed:
            placed = inertia.placed(*pending)
            if not bodies:
                base = base + placed
            elif arm == 'small_arm' and bodies[-1]['arm'] == 'large_arm':
                bodies[-1]['small_base'] = bodies[-1]['small_base'] + placed
            else:
                bodies[-1]['inertia'] = bodies[-1]['inertia'] + placed
            continue
        if joint.type not in ('revolute', 'prismatic'):
            raise RecursiveUnsupported(f'{arm}.joints[{k}].type {joint.type!r} is not '
                                       'supported by the recursive route')
        R, p = pending
        bodies.append({'arm': arm, 'joint': joint, 'rotation': R, 'translation': p,
                       'inertia': inertia, 'small_base': Inertia6.zero()})
        pending = (identity(), [ZERO] * 3)
    chain = tuple(ChainBody(
        joint=b['joint'].name, kind=b['joint'].type,
        axis=tuple(fold(a, snap=True) for a in b['joint'].axis),
        rotation=tuple(tuple(r) for r in b['rotation']), translation=tuple(b['translation']),
        inertia=b['inertia'], small_base=b['small_base'], armature=b['joint'].armature)
        for b in bodies)
    return Chain(chain, base, sum(1 for b in bodies if b['arm'] == 'large_arm'))


def _axis_rotation(axis: Vec, c: Expr, s: Expr) -> Mat:
    x, y, z = axis
    v = 1 - c
    return [[c + x * x * v, x * y * v - z * s, x * z * v + y * s],
            [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
            [z * x * v - y * s, z * y * v + x * s, c + z * z * v]]


# -- the passes -----------------------------------------------------------------------------
@dataclass
class Kinematics:
    """World-frame quantities of every body, as tape entries."""

    S: List[Vec]
    inertia: List[Inertia6]
    small_base: List[Inertia6]
    velocity: Optional[List[Vec]] = None
    Sdot: Optional[List[Vec]] = None
    momentum: Optional[List[Vec]] = None
    hdot: Optional[List[Vec]] = None
    Idot: Optional[List[Mat]] = None


def forward(tape: Tape, chain: Chain, q: Sequence[Expr],
            qd: Optional[Sequence[Expr]] = None) -> Kinematics:
    """Run the forward pass: world poses, motion axes, inertias (and velocities with ``qd``)."""
    R, p = identity(), [ZERO] * 3
    out = Kinematics([], [], [])
    if qd is not None:
        out.velocity, out.Sdot, out.momentum, out.hdot, out.Idot = [], [], [], [], []
    v_parent: Vec = [ZERO] * 6
    for i, body in enumerate(chain.bodies):
        Rf = [list(r) for r in body.rotation]
        axis = list(body.axis)
        local_axis = matvec(Rf, axis)                       # constant
        world_axis = tape.vector(matvec(R, local_axis))
        if body.kind == 'revolute':
            c, s = tape(se.cos(q[i])), tape(se.sin(q[i]))
            E = matmul(Rf, _axis_rotation(axis, c, s))
            p_new = tape.vector(add(p, matvec(R, list(body.translation))))
            S = world_axis + tape.vector(cross(p_new, world_axis))
        else:
            E = Rf
            p_new = tape.vector(add(p, matvec(R, add(list(body.translation),
                                                     scale(q[i], local_axis)))))
            S = [ZERO] * 3 + world_axis
        R = tape.matrix(matmul(R, E))
        p = p_new
        inertia = body.inertia.taped(tape).placed(R, p).taped(tape)
        small = body.small_base.taped(tape).placed(R, p).taped(tape)
        out.S.append(S)
        out.inertia.append(inertia)
        out.small_base.append(small)
        if qd is None:
            continue
        v = tape.vector(add(v_parent, scale(qd[i], S)))
        w, vo = v[:3], v[3:]
        Sdot = tape.vector(cross(w, S[:3]) + add(cross(w, S[3:]), cross(vo, S[:3])))
        total = inertia + small
        momentum = tape.vector(total.apply(w, vo))
        hdot = tape.vector(add(scale(total.m, vo), cross(w, list(total.h))))
        Ibar = [list(r) for r in total.Ibar]
        A = matmul([[ZERO, -w[2], w[1]], [w[2], ZERO, -w[0]], [-w[1], w[0], ZERO]], Ibar)
        B = skew_square(vo, list(total.h))
        Idot = {(r, k): tape(A[r][k] + A[k][r] - B[r][k] - B[k][r])
                for r in range(3) for k in range(r, 3)}
        out.velocity.append(v)
        out.Sdot.append(Sdot)
        out.momentum.append(momentum)
        out.hdot.append(hdot)
        out.Idot.append([[Idot[(min(r, k), max(r, k))] for k in range(3)] for r in range(3)])
        v_parent = v
    return out


def force_cross(S: Vec, f: Vec) -> Vec:
    """Return ``S x* f`` (motion S, force f = (n, f))."""
    w, v = S[:3], S[3:]
    return add(cross(w, f[:3]), cross(v, f[3:])) + cross(w, f[3:])


def composites(tape: Tape, kin: Kinematics) -> List[Inertia6]:
    """Return the world-frame composite inertia of each body's subtree."""
    out: List[Inertia6] = [None] * len(kin.S)  # type: ignore[list-item]
    running = Inertia6.zero()
    for i in reversed(range(len(kin.S))):
        running = (running + kin.inertia[i] + kin.small_base[i]).taped(tape)
        out[i] = running
    return out


def mass_gravity(tape: Tape, kin: Kinematics, composite: List[Inertia6],
                 gravity: Vec) -> Tuple[List[Vec], Vec]:
    """Return :math:`f^2_j = I^C_j S_j` (so :math:`M_{kj} = S_k^T f^2_j`, k <= j) and G."""
    n = len(kin.S)
    F = [tape.vector(composite[j].apply(kin.S[j][:3], kin.S[j][3:])) for j in range(n)]
    G = []
    for j in range(n):
        c = composite[j]
        wrench = cross(list(c.h), gravity) + scale(c.m, gravity)
        G.append(tape(-dot(kin.S[j], wrench)))
    return F, G


def coriolis(tape: Tape, kin: Kinematics,
             composite: List[Inertia6]) -> Tuple[List[Vec], List[Vec]]:
    r"""Return :math:`f^1_j` and :math:`f^3_j` of the Coriolis matrix (module docstring)."""
    n = len(kin.S)
    running_h, running_I, running_l = [ZERO] * 3, [[ZERO] * 3 for _ in range(3)], [ZERO] * 6
    f1: List[Vec] = [None] * n  # type: ignore[list-item]
    f3: List[Vec] = [None] * n  # type: ignore[list-item]
    for j in reversed(range(n)):
        running_h = tape.vector(add(running_h, kin.hdot[j]))
        running_I = tape.matrix([add(a, b) for a, b in zip(running_I, kin.Idot[j])])
        running_l = tape.vector(add(running_l, kin.momentum[j]))
        S, Sd = kin.S[j], kin.Sdot[j]
        w, v = S[:3], S[3:]
        idot = add(matvec(running_I, w), cross(running_h, v)) + cross(w, running_h)
        a = tape.vector(scale(se.Rational(1, 2), idot))
        b = tape.vector(scale(se.Rational(1, 2), force_cross(S, running_l)))
        base = composite[j].apply(Sd[:3], Sd[3:])
        f1[j] = tape.vector([x + y + z for x, y, z in zip(base, a, b)])
        f3[j] = tape.vector(sub(a, b))
    return f1, f3


def first_moment(chain: Chain, kin: Kinematics) -> Vec:
    """Return the world first moment (sum of m c) of every body, world-fixed ones too."""
    total = list(chain.base.h)
    for inertia, small in zip(kin.inertia, kin.small_base):
        total = add(total, add(list(inertia.h), list(small.h)))
    return total


def small_load(tape: Tape, chain: Chain, kin: Kinematics,
               composite: List[Inertia6]) -> List[Vec]:
    r"""Return :math:`I^S S_j` for the large joints (:math:`M_{L/S,kj} = S_k^T I^S S_j`).

    :math:`I^S` is the world inertia of the whole small arm (its welded base links too).
    """
    nL = chain.large_size
    n = len(kin.S)
    load = composite[nL] if nL < n else Inertia6.zero()
    if nL > 0:
        load = (load + kin.small_base[nL - 1]).taped(tape)
    return [tape.vector(load.apply(kin.S[j][:3], kin.S[j][3:])) for j in range(nL)]
