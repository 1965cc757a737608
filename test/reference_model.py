r"""
Evaluate the dynamics of a system description independently of serialdyn's derivation.

This is a test-only second implementation, written from the specification
(``shared/spec/system-description.md``) in plain numpy.  It shares nothing with
``serialdyn_ros.core`` except :func:`serialdyn_ros.core.expressions.evaluate` (to turn the
description's scalar expressions into numbers) and the description dataclasses.

The whole system is a cloud of weighted material points :math:`r_p(q)`:

* a rigid link of mass :math:`m`, centre of mass :math:`c` and inertia :math:`I` (about the
  COM) is replaced by six point masses :math:`m/6` at :math:`c \pm \sqrt{3\lambda_a/m}\,e_a`,
  where :math:`(\lambda_a, e_a)` are the eigenpairs of :math:`\tfrac12\mathrm{tr}(I)\mathbf 1 - I`;
  they have the body's mass, first and second moments exactly, so the kinetic energy of any
  affine motion :math:`r = o + R s` (even a non-orthonormal :math:`R`) is exact;
* a beam of length :math:`\ell` is sampled at Gauss-Legendre nodes :math:`x_i` with masses
  :math:`\rho A\,w_i`, at :math:`r = W\,(x_i, u(x_i), 0)` (or :math:`(x_i, 0, u(x_i))` for
  bending along z), :math:`u(x) = \sum_k \psi_k(x) q_{fk}`; with ``geometric_stiffening``
  the axial coordinate is :math:`x_i - \tfrac12\int_0^{x_i} (u')^2 dx` (its own
  Gauss-Legendre sum per point), and so is the tip frame's.

.. math::

    M = \sum_p m_p J_p^T J_p + \mathrm{diag}(\text{armature}),\quad
    J_p = \partial r_p/\partial q \text{ (complex step)},\qquad
    V_g = -g\cdot\sum_p m_p r_p,\qquad
    V_e = \tfrac12 \sum_{beams} EI \int_0^\ell (u'')^2\,dx

Frames follow the specification: :math:`W_i = W_{i-1} E_{i-1} A_i`, :math:`A_i` = URDF origin
(:math:`R = R_z R_y R_x`) then the joint motion (Rodrigues for revolute, a translation for
prismatic, none for fixed), and the beam tip frame :math:`E = T + \sum_k q_{fk} V_k` with
rotation block
:math:`\mathbf 1 + [\theta]_\times`, :math:`\theta = \psi'(\ell) q_f\,e_z` (bending y) or
:math:`-\psi'(\ell) q_f\,e_y` (bending z).  Clamped-free modes come from the closed form with
the roots of :math:`\cos b\cosh b = -1` found by bisection here; ``clamped_mass`` modes from
the closed form :math:`A[\cosh - \cos - \sigma(\sinh - \sin)]` with the roots of the
specification's frequency equation found by a grid scan and bisection here, normalised by
quadrature, the default tip body (mass and inertia about the tip) summed from this model's
own points at q = 0.

==================  ========  ========================================================
Symbol              Shape     Meaning
==================  ========  ========================================================
``q``, ``qd``       N         coordinates (system order) and velocities
``r``               P x 3     material points in the world frame
``m_p``             P         point masses
``J``               P x 3 x N Jacobians of the points
``M``               N x N     inertia matrix
``G``               N         gravity forces :math:`\partial V_g/\partial q`
``K``               N x N     modal stiffness, :math:`EI\int\psi_a''\psi_b''\,dx`
``B``               N x n_j   input matrix: transpose of the Jacobian of the actuated
                              joint displacements (joint coordinate plus root slope)
==================  ========  ========================================================
"""

from dataclasses import dataclass
import math
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from serialdyn_ros.core.description import (ClampedFree, ClampedMass, FlexibleLink, Polynomial,
                                            System)
from serialdyn_ros.core.expressions import evaluate

COMPLEX_STEP = 1e-30


# -- mode shapes ---------------------------------------------------------------------------


def cantilever_root(k: int) -> float:
    """
    Return the k-th positive root (k from 1) of ``cos b cosh b = -1`` by bisection.

    The equivalent ``g(b) = cos b + 1/cosh b`` is well scaled and changes sign on every
    interval ``((k-1) pi, k pi)``: ``g(0) = 2``, and ``g(k pi)`` has the sign of ``(-1)**k``.
    """
    lo, hi = (k - 1) * math.pi, k * math.pi

    def g(b: float) -> float:
        return math.cos(b) + 1.0 / math.cosh(b)

    g_lo = g(lo)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        g_mid = g(mid)
        if (g_mid > 0) == (g_lo > 0):
            lo, g_lo = mid, g_mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class ModeShape:
    """Hold one mode shape ``phi(xi)`` with its first and second derivatives in ``xi``."""

    value: Callable[[np.ndarray], np.ndarray]
    slope: Callable[[np.ndarray], np.ndarray]
    curvature: Callable[[np.ndarray], np.ndarray]


def cantilever_mode(k: int) -> ModeShape:
    """Return the k-th clamped-free mode of the specification (unit mean square)."""
    b = cantilever_root(k)
    s = (math.cosh(b) + math.cos(b)) / (math.sinh(b) + math.sin(b))
    return ModeShape(
        value=lambda xi: (np.cosh(b * xi) - np.cos(b * xi)
                          - s * (np.sinh(b * xi) - np.sin(b * xi))),
        slope=lambda xi: b * (np.sinh(b * xi) + np.sin(b * xi)
                              - s * (np.cosh(b * xi) - np.cos(b * xi))),
        curvature=lambda xi: b * b * (np.cosh(b * xi) + np.cos(b * xi)
                                      - s * (np.sinh(b * xi) + np.sin(b * xi))))


def tip_body_function(lam: float, mu: float, j: float) -> float:
    """Return the specification's tip-body frequency function divided by cosh(lam)."""
    c, s, ch, sh = math.cos(lam), math.sin(lam), math.cosh(lam), math.sinh(lam)
    return (1 + c * ch + mu * lam * (c * sh - s * ch) - j * lam ** 3 * (s * ch + c * sh)
            + mu * j * lam ** 4 * (1 - c * ch)) / ch


def tip_body_roots(count: int, mu: float, j: float, step: float = 1e-3) -> List[float]:
    """Return the first ``count`` roots of :func:`tip_body_function` (scan, then bisection)."""
    roots: List[float] = []
    lo = step
    f_lo = tip_body_function(lo, mu, j)
    while len(roots) < count:
        hi = lo + step
        f_hi = tip_body_function(hi, mu, j)
        if (f_lo > 0) != (f_hi > 0):
            a, b, f_a = lo, hi, f_lo
            for _ in range(200):
                mid = 0.5 * (a + b)
                if mid in (a, b):
                    break
                f_mid = tip_body_function(mid, mu, j)
                if (f_mid > 0) == (f_a > 0):
                    a, f_a = mid, f_mid
                else:
                    b = mid
            roots.append(0.5 * (a + b))
        lo, f_lo = hi, f_hi
    return roots


def tip_body_mode(lam: float, mu: float, j: float) -> ModeShape:
    """Return the normalised tip-body mode of root ``lam`` (sigma from the moment condition)."""
    c, s, ch, sh = math.cos(lam), math.sin(lam), math.cosh(lam), math.sinh(lam)
    sigma = ((ch + c) - j * lam ** 3 * (sh + s)) / ((sh + s) - j * lam ** 3 * (ch - c))

    def raw(xi, order):
        x = lam * np.asarray(xi)
        pairs = ((np.cosh(x) - np.cos(x), np.sinh(x) - np.sin(x)),
                 (np.sinh(x) + np.sin(x), np.cosh(x) - np.cos(x)),
                 (np.cosh(x) + np.cos(x), np.sinh(x) + np.sin(x)))
        first, second = pairs[order]
        return lam ** order * (first - sigma * second)

    x, w = gauss_legendre(64)
    scale = 1.0 / math.sqrt(float(np.sum(w * raw(x, 0) ** 2)))
    return ModeShape(value=lambda xi: scale * raw(xi, 0), slope=lambda xi: scale * raw(xi, 1),
                     curvature=lambda xi: scale * raw(xi, 2))


def polynomial_mode(coefficients: Sequence[float]) -> ModeShape:
    """Return ``phi = sum_n c_n xi**n`` with ``coefficients = [c2, c3, ...]``."""
    c = np.concatenate([[0.0, 0.0], np.asarray(coefficients, dtype=float)])
    p = np.polynomial.Polynomial(c)
    d1, d2 = p.deriv(1), p.deriv(2)
    return ModeShape(value=p, slope=d1, curvature=d2)


def gauss_legendre(count: int, length: float = 1.0) -> Tuple[np.ndarray, np.ndarray]:
    """Return Gauss-Legendre nodes and weights on ``[0, length]``."""
    t, w = np.polynomial.legendre.leggauss(count)
    return 0.5 * length * (t + 1.0), 0.5 * length * w


# -- frames ----------------------------------------------------------------------------------


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Return the URDF rotation ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def transform(rotation: np.ndarray, translation: Sequence) -> np.ndarray:
    """Return the 4x4 homogeneous matrix (complex-safe)."""
    dtype = np.result_type(np.asarray(rotation), np.asarray(translation), float)
    out = np.eye(4, dtype=dtype)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def cross_matrix(v: Sequence) -> np.ndarray:
    """Return the matrix of ``x -> v cross x``."""
    x, y, z = v
    return np.array([[0 * x, -z, y], [z, 0 * x, -x], [-y, x, 0 * x]])


def rodrigues(axis: np.ndarray, angle) -> np.ndarray:
    """Return the rotation by ``angle`` (real or complex) about the unit ``axis``."""
    a = np.asarray(axis, dtype=float)
    return (np.cos(angle) * np.eye(3) + np.sin(angle) * cross_matrix(a)
            + (1.0 - np.cos(angle)) * np.outer(a, a))


# -- bodies -----------------------------------------------------------------------------------


def equivalent_points(mass: float, com: np.ndarray,
                      inertia: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return six point masses with the given mass, centre of mass and inertia (about the COM).

    The points ``com +- sqrt(3 lambda_a / mass) e_a`` (mass/6 each), with ``(lambda_a, e_a)``
    the eigenpairs of ``tr(I)/2 - I``, have second moment ``m c c^T + tr(I)/2 - I``.
    """
    spread = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    lam, vec = np.linalg.eigh(spread)
    if lam.min() < -1e-12 * max(1.0, abs(lam).max()):
        raise ValueError(f'inertia {inertia} is not physical')
    lam = np.clip(lam, 0.0, None)
    offsets = [sign * math.sqrt(3.0 * lam[a] / mass) * vec[:, a]
               for a in range(3) for sign in (1.0, -1.0)]
    return com + np.array(offsets), np.full(6, mass / 6.0)


@dataclass
class _Rigid:
    points: np.ndarray          # P x 3, link frame
    masses: np.ndarray          # P


@dataclass
class _Beam:
    length: float
    rigidity: float
    bending: int                # 1 for y, 2 for z
    tip_rotation: bool
    modes: List[ModeShape]
    rows: List[int]             # coordinate index of each mode
    nodes: np.ndarray           # x_i on [0, length]
    masses: np.ndarray          # rho A w_i
    tip_body: Optional[tuple] = None    # (modes, mass or None, inertia or None)
    stiffening: bool = False            # foreshortening of the points along the beam


@dataclass
class _Joint:
    name: str
    kind: str
    axis: Optional[np.ndarray]  # None: fixed
    origin: np.ndarray          # 4x4
    row: Optional[int]          # None: fixed (no coordinate)
    link: object                # _Rigid, _Beam or None (massless)
    armature: float = 0.0


class ReferenceModel:
    """Evaluate M, G, K, B and the energies of a system from its description, in numpy."""

    def __init__(self, system: System, values: Optional[Mapping[str, float]] = None,
                 nodes: int = 32) -> None:
        """Evaluate the description at ``values`` (default: the system's parameters)."""
        self.values: Dict[str, float] = {k: float(v) for k, v in system.parameters.items()}
        self.values.update(values or {})
        self.coordinates = tuple(system.coordinate_names)
        self.size = len(self.coordinates)
        self.row = {name: k for k, name in enumerate(self.coordinates)}
        self.gravity = np.array([self._num(g) for g in system.gravity])
        self.nodes = nodes
        large = [self._joint(j) for j in system.large_arm.joints]
        small = [self._joint(j) for j in system.small_arm.joints]
        large_tip = self._origin(system.large_arm.tip)
        # The small arm's base frame is the large arm's mount frame.
        small[0].origin = large_tip @ small[0].origin
        self.joints = large + small
        for position, joint in enumerate(self.joints):
            if isinstance(joint.link, _Beam) and joint.link.tip_body is not None:
                self._tip_body_modes(joint, position)
        self.moving = [j for j in self.joints if j.kind != 'fixed']
        self.actuated = tuple(j.name for j in self.moving)

    # -- description -> numbers -------------------------------------------------------------
    def _num(self, expr) -> float:
        return evaluate(expr, self.values)

    def _origin(self, origin) -> np.ndarray:
        xyz = [self._num(v) for v in origin.xyz]
        rpy = [self._num(v) for v in origin.rpy]
        return transform(rotation_rpy(*rpy), xyz)

    def _joint(self, joint) -> _Joint:
        fixed = joint.type == 'fixed'
        axis = None if fixed else np.array([self._num(a) for a in joint.axis])
        link = joint.link
        if isinstance(link, FlexibleLink):
            body = self._beam(link)
        else:
            mass = self._num(link.mass)
            inertia = np.array([[self._inertia(link.inertia, r, c) for c in range(3)]
                                for r in range(3)])
            com = np.array([self._num(c) for c in link.com])
            body = _Rigid(*equivalent_points(mass, com, inertia)) if mass > 0 else None
        return _Joint(joint.name, joint.type, axis, self._origin(joint.origin),
                      None if fixed else self.row[joint.name], body,
                      0.0 if fixed else self._num(joint.armature))

    def _inertia(self, inertia, r: int, c: int) -> float:
        axes = 'xyz'
        a, b = sorted((r, c))
        return self._num(getattr(inertia, f'i{axes[a]}{axes[b]}'))

    def _beam(self, link: FlexibleLink) -> _Beam:
        length = self._num(link.length)
        tip_body = None
        if isinstance(link.shape, ClampedFree):
            modes = [cantilever_mode(k) for k in range(1, link.modes + 1)]
        elif isinstance(link.shape, ClampedMass):
            modes = []          # chosen once the whole chain is known (the default tip body)
            tip_body = (link.modes, *(None if e is None else self._num(e)
                                      for e in (link.shape.tip_mass, link.shape.tip_inertia)))
        elif isinstance(link.shape, Polynomial):
            modes = [polynomial_mode([self._num(c) for c in row])
                     for row in link.shape.coefficients]
        else:
            raise TypeError(f'unknown shape {link.shape!r}')
        x, w = gauss_legendre(self.nodes, length)
        return _Beam(length=length, rigidity=self._num(link.flexural_rigidity),
                     bending=1 if link.bending == 'y' else 2,
                     tip_rotation=link.tip_rotation, modes=modes,
                     rows=[self.row[n] for n in link.mode_names], nodes=x,
                     masses=self._num(link.mass_per_length) * w, tip_body=tip_body,
                     stiffening=link.geometric_stiffening)

    def _tip_body_modes(self, joint: _Joint, position: int) -> None:
        """Set a tip-body beam's modes; the default body is the points beyond its tip."""
        beam = joint.link
        count, mass, inertia = beam.tip_body
        if mass is None or inertia is None:
            q = np.zeros(self.size)
            tip = self.link_frames(q)[position] @ transform(np.eye(3), [beam.length, 0, 0])
            points, masses = [], []
            offset = 0
            for k, other in enumerate(self.joints):
                size = 0 if other.link is None else len(other.link.masses)
                if k > position and size:
                    points.append(self.positions(q)[offset:offset + size])
                    masses.append(other.link.masses)
                offset += size
            r = (np.concatenate(points) - tip[:3, 3]) @ tip[:3, :3]     # tip frame
            m = np.concatenate(masses)
            axis = 2 if beam.bending == 1 else 1
            mass = float(m.sum()) if mass is None else mass
            inertia = float(m @ (np.sum(r * r, axis=1) - r[:, axis] ** 2)) \
                if inertia is None else inertia
        rho = float(beam.masses.sum()) / beam.length
        mu, j = mass / (rho * beam.length), inertia / (rho * beam.length ** 3)
        beam.modes = [tip_body_mode(lam, mu, j) for lam in tip_body_roots(count, mu, j)]

    # -- kinematics ---------------------------------------------------------------------------
    def _motion(self, joint: _Joint, q):
        if joint.kind == 'fixed':
            return np.eye(4)
        if joint.kind == 'revolute':
            return transform(rodrigues(joint.axis, q), np.zeros(3))
        return transform(np.eye(3), joint.axis * q)

    def shortening(self, beam: _Beam, q, x: np.ndarray):
        """
        Return the foreshortening ``1/2 int_0^x (w')^2`` at the points ``x`` (0 if linear).

        Each point's integral is a Gauss-Legendre sum of its own on ``[0, x]``.
        """
        if not beam.stiffening:
            return np.zeros(len(x))
        t, w = gauss_legendre(self.nodes)
        out = []
        for end in x:
            s = t * end / beam.length
            slope = sum(m.slope(s) / beam.length * q[r] for m, r in zip(beam.modes, beam.rows))
            out.append(0.5 * np.sum(w * end * slope * slope))
        return np.array(out)

    def _tip(self, beam: _Beam, q) -> np.ndarray:
        xi1 = np.array([1.0])
        deflection = sum(m.value(xi1)[0] * q[r] for m, r in zip(beam.modes, beam.rows))
        back = self.shortening(beam, q, np.array([beam.length]))[0]
        translation = [beam.length - back + 0 * deflection, 0 * deflection, 0 * deflection]
        translation[beam.bending] = deflection
        theta = [0 * deflection] * 3
        if beam.tip_rotation:
            angle = sum(m.slope(xi1)[0] / beam.length * q[r]
                        for m, r in zip(beam.modes, beam.rows))
            theta = [0 * angle, 0 * angle, angle] if beam.bending == 1 \
                else [0 * angle, -angle, 0 * angle]
        return transform(np.eye(3) + cross_matrix(theta), translation)

    def link_frames(self, q) -> List[np.ndarray]:
        """Return the world frame of every link (after its joint motion), in chain order."""
        q = np.asarray(q)
        frame = np.eye(4, dtype=q.dtype)
        frames = []
        for joint in self.joints:
            frame = frame @ joint.origin @ self._motion(
                joint, None if joint.row is None else q[joint.row])
            frames.append(frame)
            if isinstance(joint.link, _Beam):
                frame = frame @ self._tip(joint.link, q)
        return frames

    def positions(self, q) -> np.ndarray:
        """Return every material point in the world frame (P x 3; complex-safe in ``q``)."""
        q = np.asarray(q)
        out = []
        for joint, frame in zip(self.joints, self.link_frames(q)):
            link = joint.link
            if link is None:
                continue
            if isinstance(link, _Rigid):
                local = link.points.astype(q.dtype)
            else:
                xi = link.nodes / link.length
                u = sum(m.value(xi) * q[r] for m, r in zip(link.modes, link.rows))
                local = np.zeros((len(xi), 3), dtype=np.result_type(q.dtype, float))
                local[:, 0] = link.nodes - self.shortening(link, q, link.nodes)
                local[:, link.bending] = u
            out.append(local @ frame[:3, :3].T + frame[:3, 3])
        return np.concatenate(out)

    @property
    def masses(self) -> np.ndarray:
        """Return the point masses, in the order of :meth:`positions`."""
        return np.concatenate([j.link.masses for j in self.joints if j.link is not None])

    def jacobians(self, q) -> np.ndarray:
        """Return ``dr_p/dq`` (P x 3 x N) by complex-step differentiation."""
        q = np.asarray(q, dtype=float)
        cols = []
        for k in range(self.size):
            dq = q.astype(complex)
            dq[k] += 1j * COMPLEX_STEP
            cols.append(self.positions(dq).imag / COMPLEX_STEP)
        return np.stack(cols, axis=-1)

    def velocities(self, q, qd) -> np.ndarray:
        """Return the point velocities ``J qd`` (P x 3) by one complex step along ``qd``."""
        dq = np.asarray(q, dtype=float) + 1j * COMPLEX_STEP * np.asarray(qd, dtype=float)
        return self.positions(dq).imag / COMPLEX_STEP

    # -- dynamics ---------------------------------------------------------------------------
    def mass_matrix(self, q) -> np.ndarray:
        """Return ``M = sum_p m_p J_p^T J_p`` plus the armatures on their coordinates."""
        jac = self.jacobians(q)
        M = np.einsum('p,pik,pij->kj', self.masses, jac, jac)
        for joint in self.moving:
            M[joint.row, joint.row] += joint.armature
        return M

    def kinetic_energy(self, q, qd) -> float:
        """Return ``1/2 sum_p m_p |r_p dot|^2``."""
        v = self.velocities(q, qd)
        rotors = sum(j.armature * qd[j.row] ** 2 for j in self.moving)
        return 0.5 * (float(np.einsum('p,pi,pi->', self.masses, v, v)) + rotors)

    def gravity_potential(self, q) -> float:
        """Return ``-g . sum_p m_p r_p`` (real ``q``) or its complex extension."""
        r = self.positions(q)
        return -np.einsum('p,pi,i->', self.masses, r, self.gravity)

    def gravity_vector(self, q) -> np.ndarray:
        """Return ``G = dV_g/dq`` by complex-step differentiation."""
        q = np.asarray(q, dtype=float)
        out = np.empty(self.size)
        for k in range(self.size):
            dq = q.astype(complex)
            dq[k] += 1j * COMPLEX_STEP
            out[k] = self.gravity_potential(dq).imag / COMPLEX_STEP
        return out

    def stiffness_matrix(self) -> np.ndarray:
        """Return ``K_ab = EI int psi_a'' psi_b'' dx`` by quadrature, for every beam."""
        K = np.zeros((self.size, self.size))
        for joint in self.joints:
            beam = joint.link
            if not isinstance(beam, _Beam):
                continue
            x, w = gauss_legendre(self.nodes, beam.length)
            curv = [m.curvature(x / beam.length) / beam.length ** 2 for m in beam.modes]
            for a, ra in enumerate(beam.rows):
                for b, rb in enumerate(beam.rows):
                    K[ra, rb] = beam.rigidity * float(np.sum(w * curv[a] * curv[b]))
        return K

    def elastic_potential(self, q) -> float:
        """Return ``1/2 sum EI int (u'')^2 dx`` by quadrature of the mode curvatures."""
        q = np.asarray(q, dtype=float)
        total = 0.0
        for joint in self.joints:
            beam = joint.link
            if not isinstance(beam, _Beam):
                continue
            x, w = gauss_legendre(self.nodes, beam.length)
            curvature = sum(m.curvature(x / beam.length) / beam.length ** 2 * q[r]
                            for m, r in zip(beam.modes, beam.rows))
            total += 0.5 * beam.rigidity * float(np.sum(w * curvature ** 2))
        return total

    def input_matrix(self) -> np.ndarray:
        """
        Return ``B``: column j is the gradient of joint j's actuated displacement.

        A motor displaces its joint coordinate; on a beam it turns the beam root, whose
        angle also includes the root slopes ``psi_k'(0) q_fk`` (zero for clamped modes).
        """
        B = np.zeros((self.size, len(self.moving)))
        for col, joint in enumerate(self.moving):
            B[joint.row, col] = 1.0
            beam = joint.link
            if isinstance(beam, _Beam) and joint.kind == 'revolute':
                for m, r in zip(beam.modes, beam.rows):
                    B[r, col] = m.slope(np.array([0.0]))[0] / beam.length
        return B

    def velocity_forces(self, q, qd, step: float = 1e-5) -> np.ndarray:
        r"""
        Return :math:`\dot M \dot q - \tfrac12 \partial(\dot q^T M \dot q)/\partial q`.

        This is :math:`\tau(q, \dot q, 0) - \tau(q, 0, 0)` of Lagrange's equations; M is
        differentiated by central differences.
        """
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        m_dot = (self.mass_matrix(q + step * qd) - self.mass_matrix(q - step * qd)) / (2 * step)
        grad = np.empty(self.size)
        for k in range(self.size):
            e = np.zeros(self.size)
            e[k] = step
            grad[k] = qd @ (self.mass_matrix(q + e) - self.mass_matrix(q - e)) @ qd / (2 * step)
        return m_dot @ qd - 0.5 * grad

    def newton_velocity_forces(self, q, qd, step: float = 1e-5) -> np.ndarray:
        r"""
        Return :math:`\sum_p m_p J_p^T \dot J_p \dot q` (d'Alembert: the same forces).

        :math:`\dot J_p \dot q` is the second derivative of :math:`r_p(q + s\dot q)` in s,
        from central differences of the complex-step velocities.
        """
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        accel = (self.velocities(q + step * qd, qd)
                 - self.velocities(q - step * qd, qd)) / (2 * step)
        return np.einsum('p,pik,pi->k', self.masses, self.jacobians(q), accel)
