r"""
Find the modes of a cantilever carrying a rigid body at its tip (the ``clamped_mass`` family).

A beam clamped at :math:`\xi = 0` carries at :math:`\xi = 1` a body of mass :math:`m` and
rotary inertia :math:`J` (about the tip, in the bending plane).  With
:math:`\phi'''' = \lambda^4 \phi` the tip conditions are
:math:`\phi''(1) = j\lambda^4\phi'(1)` and :math:`\phi'''(1) = -\mu\lambda^4\phi(1)`, so

.. math::

    \phi = A\,[\cosh\lambda\xi - \cos\lambda\xi - \sigma(\sinh\lambda\xi - \sin\lambda\xi)],
    \qquad \int_0^1 \phi^2\,d\xi = 1,\ A > 0,

    f(\lambda) = 1 + \cos\lambda\cosh\lambda + \mu\lambda(\cos\lambda\sinh\lambda
    - \sin\lambda\cosh\lambda) - j\lambda^3(\sin\lambda\cosh\lambda + \cos\lambda\sinh\lambda)
    + \mu j\lambda^4(1 - \cos\lambda\cosh\lambda) = 0.

The roots are bracketed by the Wittrick-Williams count: the number of eigenvalues below
:math:`\lambda` is :math:`J_0(\lambda) + s(D(\lambda))`, with :math:`J_0` the number of
clamped-clamped roots (:math:`\cos\lambda\cosh\lambda = 1`) below :math:`\lambda` and
:math:`s` the number of negative eigenvalues of the tip's dynamic stiffness
:math:`D = K_{dyn}(\lambda) - \lambda^4\,\mathrm{diag}(\mu, j)` (2 x 2, in
:math:`EI/\ell^3` units; :math:`K_{dyn}(0) = [[12, -6], [-6, 4]]`).  Bisection on the count
isolates the k-th root for any k, then :math:`f` is solved inside the bracket to 40 digits.
With :math:`\mu = j = 0` these are the clamped-free modes, with the same sign (:math:`A > 0`).

The modes are orthogonal with respect to the mass operator including the body,
:math:`\int \phi_a\phi_b + \mu\phi_a(1)\phi_b(1) + j\phi_a'(1)\phi_b'(1) = 0` (a != b), and
:math:`\int \phi_a''\phi_b'' = \lambda_a^4(\int\phi_a\phi_b + \mu\phi_a(1)\phi_b(1)
+ j\phi_a'(1)\phi_b'(1))`, which gives the mass and stiffness integrals in closed form.

The default tip body (:func:`tip_loads`) is everything the beam carries beyond its tip at
the home configuration (all coordinates zero, parameters at their defaults): the rest of
its arm and, for a beam of the large arm, the small arm.  For the last link of the large
arm this is the small arm's total mass and its inertia about the tip.

==================  ======  =============================================================
Symbol              Shape   Meaning
==================  ======  =============================================================
``mu``              scalar  :math:`m / (\rho A \ell)`
``j``               scalar  :math:`J / (\rho A \ell^3)`
``lambda_k``        scalar  k-th root, :math:`\omega_k = \lambda_k^2\sqrt{EI/(\rho A\ell^4)}`
``D``               2 x 2   dynamic stiffness at the tip minus the body's inertia
==================  ======  =============================================================
"""

from __future__ import annotations

from typing import Dict, Iterator, List, Optional, Sequence, Tuple

import mpmath
import numpy as np

from .description import Arm, FlexibleLink, System
from .expressions import evaluate

DIGITS = 40


def frequency_function(lam, mu, j):
    """Return the frequency function :math:`f(\\lambda)` divided by cosh (well scaled)."""
    c, s = mpmath.cos(lam), mpmath.sin(lam)
    ch, th = mpmath.cosh(lam), mpmath.tanh(lam)
    return (1 / ch + c + mu * lam * (c * th - s) - j * lam ** 3 * (s + c * th)
            + mu * j * lam ** 4 * (1 / ch - c))


def _clamped_clamped_count(lam) -> int:
    """Return the number of roots of ``cos x cosh x = 1`` in ``(0, lam)``.

    There is one in each ``(m pi, (m + 1) pi)``, m >= 1, where ``cos x - 1/cosh x`` is
    monotonic near its zero.
    """
    m = int(mpmath.floor(lam / mpmath.pi))
    if m == 0:
        return 0

    def g(x):
        return mpmath.cos(x) - 1 / mpmath.cosh(x)
    return m - 1 + (1 if mpmath.sign(g(lam)) != mpmath.sign(g(m * mpmath.pi)) else 0)


def eigenvalue_count(lam, mu, j) -> int:
    """Return how many roots lie below ``lam`` (Wittrick-Williams)."""
    c, s, ch, sh = mpmath.cos(lam), mpmath.sin(lam), mpmath.cosh(lam), mpmath.sinh(lam)
    P = mpmath.matrix([[ch - c, sh - s], [lam * (sh + s), lam * (ch - c)]])
    Q = mpmath.matrix([[-lam ** 3 * (sh - s), -lam ** 3 * (ch + c)],
                       [lam ** 2 * (ch + c), lam ** 2 * (sh + s)]])
    D = Q * mpmath.inverse(P)
    a = D[0, 0] - mu * lam ** 4
    d = D[1, 1] - j * lam ** 4
    b = (D[0, 1] + D[1, 0]) / 2
    det = a * d - b * b
    negative = 1 if det < 0 else (0 if a + d > 0 else 2)
    return _clamped_clamped_count(lam) + negative


def eigenvalue(k: int, mu: float, j: float) -> mpmath.mpf:
    """Return the k-th root (k from 1) of the frequency equation to 40 digits."""
    if k < 1:
        raise ValueError(f'mode numbers start at 1, got {k}')
    if not (mu >= 0 and j >= 0 and np.isfinite(mu) and np.isfinite(j)):
        raise ValueError(f'tip mass and inertia ratios must be finite and >= 0, got {mu}, {j}')
    with mpmath.workdps(DIGITS):
        mu, j = mpmath.mpf(mu), mpmath.mpf(j)
        # A tip body only lowers each eigenvalue: lambda_k <= the clamped-free one < k pi.
        lo, hi = mpmath.mpf(0), k * mpmath.pi
        while hi - lo > mpmath.mpf(10) ** -12 * hi:
            mid = (lo + hi) / 2
            if eigenvalue_count(mid, mu, j) >= k:
                hi = mid
            else:
                lo = mid
        # The bracket holds exactly one (simple) root: bisect on the sign of f to full
        # precision, or on the count where f's sign does not change (it always should).
        f_lo = frequency_function(lo, mu, j)
        by_sign = mpmath.sign(f_lo) != mpmath.sign(frequency_function(hi, mu, j))
        for _ in range(4 * DIGITS):
            mid = (lo + hi) / 2
            if by_sign:
                f_mid = frequency_function(mid, mu, j)
                if f_mid == 0:
                    lo = hi = mid
                    break
                below = mpmath.sign(f_mid) != mpmath.sign(f_lo)
            else:
                below = eigenvalue_count(mid, mu, j) >= k
            if below:
                hi = mid
            else:
                lo, f_lo = mid, (f_mid if by_sign else f_lo)
        root = (lo + hi) / 2
        return +root


def _sigma(lam, mu, j):
    """Return the ratio sigma of the shape from the better conditioned tip condition."""
    c, s, ch, sh = mpmath.cos(lam), mpmath.sin(lam), mpmath.cosh(lam), mpmath.sinh(lam)
    pairs = [((ch + c) - j * lam ** 3 * (sh + s), (sh + s) - j * lam ** 3 * (ch - c)),
             ((sh - s) + mu * lam * (ch - c), (ch + c) + mu * lam * (sh - s))]
    num, den = max(pairs, key=lambda p: abs(p[1]) / (abs(p[0]) + abs(p[1])))
    return num / den


def shape(k: int, mu: float, j: float):
    """Return ``(phi, dphi, ddphi, lambda_k)``: the normalised k-th shape as mpmath callables."""
    with mpmath.workdps(DIGITS):
        lam = eigenvalue(k, mu, j)
        sigma = _sigma(lam, mu, j)

        def raw(xi, order):
            x = lam * xi
            ch, c, sh, s = mpmath.cosh(x), mpmath.cos(x), mpmath.sinh(x), mpmath.sin(x)
            terms = ((ch - c, sh - s), (sh + s, ch - c), (ch + c, sh + s), (sh - s, ch + c))
            first, second = terms[order]
            return lam ** order * (first - sigma * second)

        scale = 1 / mpmath.sqrt(mpmath.quad(lambda x: raw(x, 0) ** 2, [0, 1]))

    def derivative(order):
        def evaluate(xi):
            with mpmath.workdps(DIGITS):    # the terms cancel: always at 40 digits
                return scale * raw(mpmath.mpf(xi), order)
        return evaluate

    return derivative(0), derivative(1), derivative(2), lam


def shape_numbers(modes: int, mu: float, j: float) -> Dict[str, object]:
    """
    Return the dimensionless constants of ``modes`` shapes as mpmath numbers.

    Keys: ``eigenvalues``, ``tip``, ``slope``, ``integral`` and ``moment`` (lists), ``mass``
    and ``stiffness`` (lists of rows); the last two from the orthogonality relations.
    """
    out: Dict[str, List] = {key: [] for key in ('eigenvalues', 'tip', 'slope', 'integral',
                                                  'moment', 'shapes')}
    with mpmath.workdps(DIGITS):
        for k in range(1, modes + 1):
            phi, dphi, ddphi, lam = shape(k, mu, j)
            out['eigenvalues'].append(lam)
            out['tip'].append(phi(1))
            out['slope'].append(dphi(1))
            out['integral'].append(mpmath.quad(phi, [0, 1]))
            out['moment'].append(mpmath.quad(lambda x: x * phi(x), [0, 1]))
            out['shapes'].append((phi, dphi, ddphi))
        tip, slope, lams = out['tip'], out['slope'], out['eigenvalues']
        mass = [[mpmath.mpf(1) if a == b else -(mu * tip[a] * tip[b] + j * slope[a] * slope[b])
                 for b in range(modes)] for a in range(modes)]
        stiffness = [[lams[a] ** 4 * (1 + mu * tip[a] ** 2 + j * slope[a] ** 2) if a == b
                      else mpmath.mpf(0) for b in range(modes)] for a in range(modes)]
    out['mass'], out['stiffness'] = mass, stiffness
    return out


# -- the default tip body ------------------------------------------------------------------


def _origin(origin, values) -> np.ndarray:
    """Return the 4x4 numeric transform of a description origin."""
    from .kinematics import origin_transform
    T = origin_transform(origin)
    return np.array([[evaluate(T[r, c], values) for c in range(4)] for r in range(4)])


def _translate_x(length: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = length
    return T


def _outboard(joints, frame: np.ndarray, values) -> Iterator[Tuple[str, object, np.ndarray]]:
    """Yield ``(kind, link, frame)`` of every link of ``joints`` at q = 0, from ``frame``."""
    for joint in joints:
        frame = frame @ _origin(joint.origin, values)
        yield 'link', joint.link, frame
        if isinstance(joint.link, FlexibleLink):
            frame = frame @ _translate_x(evaluate(joint.link.length, values))
    yield 'end', None, frame


def _carried(arm: Arm, index: int, small: Optional[Arm], values) -> Tuple[float, np.ndarray]:
    """Return the mass and inertia tensor (about the tip, tip frame) carried by link ``index``."""
    mass, inertia = 0.0, np.zeros((3, 3))
    chains: List[Tuple[Sequence, Optional[object]]] = [(arm.joints[index + 1:], arm.tip)]
    if small is not None:
        chains.append((small.joints, small.tip))
    frame = np.eye(4)
    for joints, tip in chains:
        end = frame
        for kind, link, end in _outboard(joints, frame, values):
            if kind != 'link':
                continue
            R, o = end[:3, :3], end[:3, 3]
            if isinstance(link, FlexibleLink):
                rho, length = (evaluate(link.mass_per_length, values),
                               evaluate(link.length, values))
                e = R[:, 0]
                sigma = rho * (length * np.outer(o, o) + length ** 2 / 2
                               * (np.outer(o, e) + np.outer(e, o)) + length ** 3 / 3
                               * np.outer(e, e))
                mass += rho * length
                inertia += np.trace(sigma) * np.eye(3) - sigma
            else:
                m = evaluate(link.mass, values)
                I_c = np.array([[evaluate(x, values) for x in row]
                                for row in link.inertia.matrix().tolist()])
                p = o + R @ np.array([evaluate(c, values) for c in link.com])
                mass += m
                inertia += R @ I_c @ R.T + m * (p @ p * np.eye(3) - np.outer(p, p))
        frame = end @ _origin(tip, values)
    return mass, inertia


def tip_loads(system: System) -> Dict[str, Tuple[float, float]]:
    """
    Return ``{link name: (mu, j)}`` of every ``clamped_mass`` beam of ``system``.

    ``tip_mass`` and ``tip_inertia`` are evaluated at the parameters' defaults; an omitted
    one is the body carried beyond the tip at the home configuration (see the module).
    """
    from .description import ClampedMass
    values = {k: float(v) for k, v in system.parameters.items()}
    loads: Dict[str, Tuple[float, float]] = {}
    for arm, small in ((system.large_arm, system.small_arm), (system.small_arm, None)):
        for index, joint in enumerate(arm.joints):
            link = joint.link
            if not (isinstance(link, FlexibleLink) and isinstance(link.shape, ClampedMass)):
                continue
            mass = inertia = None
            if link.shape.tip_mass is not None:
                mass = evaluate(link.shape.tip_mass, values)
            if link.shape.tip_inertia is not None:
                inertia = evaluate(link.shape.tip_inertia, values)
            if mass is None or inertia is None:
                carried_mass, tensor = _carried(arm, index, small, values)
                axis = 2 if link.bending == 'y' else 1
                mass = carried_mass if mass is None else mass
                inertia = float(tensor[axis, axis]) if inertia is None else inertia
            rho_a = evaluate(link.mass_per_length, values)
            length = evaluate(link.length, values)
            loads[link.name] = (mass / (rho_a * length), inertia / (rho_a * length ** 3))
    return loads
