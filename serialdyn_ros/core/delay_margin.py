r"""
Delay margin of a sampled computed-torque loop, from its linearisation at a held pose.

The plant :math:`M\ddot q + h = B\tau` is linearised at the static equilibrium :math:`x_0`
of a pose (joints at the pose, modal coordinates at their static deflection), the law
(:class:`serialdyn_ros.core.control.ComputedTorque`'s solver, holding the pose) likewise,
both by central differences:

.. math::

    \dot x = A x + B_u u, \qquad u_k = F x_{k-m}, \qquad x = (q - q_0,\ \dot q),

with the efforts held constant over each period :math:`T` (zero-order hold) and acting
:math:`m` periods after their sample (a delay :math:`d = mT`).  The discrete closed loop on
:math:`(x_k, x_{k-1}, \dots, x_{k-m})` has the eigenvalues :math:`z`; the growth rate is
:math:`\max \mathrm{Re}\,\ln z / T` (1/s: positive means the loop diverges), at the
frequency :math:`|\mathrm{Im}\,\ln z| / T`.  The delay margin is the largest delay, in
whole periods, at which every eigenvalue stays inside the unit circle.

==================  ==========  ========================================================
Symbol              Shape       Meaning
==================  ==========  ========================================================
``x``               2N          deviation of positions and velocities from ``x_0``
``A``               2N x 2N     linearised plant under constant efforts
``B_u``             2N x n      effect of the efforts
``F``               n x 2N      linearised law (efforts per state deviation)
``T``               scalar      period of the loop (s)
``m``               integer     delay in periods
==================  ==========  ========================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Tuple

import numpy as np

from serialdyn_ros.core.control import ComputedTorque, reference_acceleration
from serialdyn_ros.core.simulate import static_modes


@dataclass(frozen=True)
class SampledLoop:
    """Hold the linearised plant and law of one loop (see the module docstring)."""

    A: np.ndarray
    B_u: np.ndarray
    F: np.ndarray


def _expm(matrix: np.ndarray) -> np.ndarray:
    """Return the matrix exponential (scaling and squaring of a Taylor series)."""
    norm = float(np.abs(matrix).sum(axis=1).max())
    squarings = max(0, int(np.ceil(np.log2(max(norm, 1e-300)))) + 1)
    scaled = matrix / 2.0 ** squarings
    result = np.eye(matrix.shape[0])
    term = np.eye(matrix.shape[0])
    for k in range(1, 20):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def _jacobian(function, x0: np.ndarray, step: float = 1e-7) -> np.ndarray:
    f0 = function(x0)
    J = np.empty((f0.size, x0.size))
    for i in range(x0.size):
        dx = np.zeros_like(x0)
        dx[i] = step
        J[:, i] = (function(x0 + dx) - function(x0 - dx)) / (2.0 * step)
    return J


def linearise(model, pose: Sequence[float], kp: Sequence[float], kd: Sequence[float],
              control_law: str = 'exact') -> SampledLoop:
    """Return the plant and law of ``model`` holding ``pose`` (model order), linearised."""
    law = ComputedTorque(model, kp, kd)
    law.set_control_law(control_law)
    n = model.size
    q0 = static_modes(model, np.asarray(pose, dtype=float))
    x0 = np.concatenate([q0, np.zeros(n)])
    r = law.actuated_index
    B = model.input_matrix()

    def efforts(x):
        q, qd = x[:n], x[n:]
        a_r = reference_acceleration(q[r], qd[r], q0[r], np.zeros(r.size),
                                     np.zeros(r.size), law.kp, law.kd)
        return law.solver.solve(model.mass_matrix(q), model.generalized_forces(q, qd),
                                a_r).tau

    tau0 = efforts(x0)

    def acceleration(x, tau):
        q, qd = x[:n], x[n:]
        return np.linalg.solve(model.mass_matrix(q), B @ tau - model.generalized_forces(q, qd))

    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :] = _jacobian(lambda x: acceleration(x, tau0), x0)
    B_u = np.zeros((2 * n, r.size))
    B_u[n:, :] = _jacobian(lambda u: acceleration(x0, u), tau0)
    return SampledLoop(A=A, B_u=B_u, F=_jacobian(efforts, x0))


def growth_rate(loop: SampledLoop, period: float, delay_periods: int) -> Tuple[float, float]:
    """Return ``(rate, frequency)`` of the least stable pole (1/s, rad/s)."""
    if not period > 0.0 or delay_periods < 0:
        raise ValueError('period must be > 0 and delay_periods >= 0')
    N, nu = loop.B_u.shape
    big = np.zeros((N + nu, N + nu))
    big[:N, :N] = loop.A * period
    big[:N, N:] = loop.B_u * period
    E = _expm(big)
    Ad, Bd = E[:N, :N], E[:N, N:]
    m = int(delay_periods)
    Z = np.zeros((N * (m + 1), N * (m + 1)))
    Z[:N, :N] = Ad
    Z[:N, m * N:(m + 1) * N] += Bd @ loop.F
    for i in range(1, m + 1):
        Z[i * N:(i + 1) * N, (i - 1) * N:i * N] = np.eye(N)
    z = np.linalg.eigvals(Z)
    z = z[np.abs(z) > 1e-12].astype(complex)
    s = np.log(z) / period
    k = int(np.argmax(s.real))
    return float(s[k].real), float(abs(s[k].imag))


def delay_margin(loop: SampledLoop, period: float, max_delay: float = 0.05) -> float:
    """
    Return the largest delay (s, whole periods up to ``max_delay``) with every pole stable.

    -1 if the loop is unstable even without delay; ``max_delay`` (rounded down to whole
    periods) if it is stable at every delay tried.  Stability is taken to be monotone in
    the delay (true of these loops as far as they were checked); the search is a bisection.
    """
    top = int(max_delay / period + 1e-9)
    if growth_rate(loop, period, 0)[0] >= 0.0:
        return -1.0
    if growth_rate(loop, period, top)[0] < 0.0:
        return top * period
    low, high = 0, top
    while high - low > 1:
        mid = (low + high) // 2
        if growth_rate(loop, period, mid)[0] < 0.0:
            low = mid
        else:
            high = mid
    return low * period
