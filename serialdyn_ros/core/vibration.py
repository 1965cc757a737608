r"""
Inertial vibration damping: the micro arm's accelerations drain the macro arm's modes.

Why the computed-torque law needs it.  The exact inverse dynamics
(:mod:`serialdyn_ros.core.control`) makes every joint follow its reference acceleration
:math:`a_r` and leaves the modal coordinates :math:`q_f` to their *zero dynamics*

.. math::

    M_{ff}\,\ddot q_f + D_{ff}\,\dot q_f + K_{ff}\,q_f + (C\dot q + G)_f
        = -M_{fr}\,a_r ,

an undamped (or, with structural damping, barely damped) oscillator.  The efforts contain
the modal forces reflected on the joints, :math:`-M_{rf}M_{ff}^{-1}(K_{ff} q_f + \dots)`,
computed from the *measured* modal state.  When the efforts act a time :math:`d` after the
measurement (transport delay, and half a period of zero-order hold), the joints receive an
acceleration error :math:`\varepsilon \approx d\, S^{-1} M_{rf} M_{ff}^{-1} K_{ff} \dot q_f`
(:math:`S = M_{rr} - M_{rf}M_{ff}^{-1}M_{fr}`); the joint loop
(:math:`\ddot e + K_d\dot e + K_p e = \varepsilon`) answers a mode of frequency
:math:`\omega < \sqrt{K_p}` with an acceleration in anti-phase with :math:`\dot q_f`, which
feeds energy back through :math:`M_{fr}`.  For one mode and one joint the growth rate is

.. math::

    \sigma \approx \frac{\mu\, d\, \omega^4}{2 K_p}, \qquad
    \mu = \frac{M_{fr}M_{rf}}{S\,M_{ff}} ,

i.e. linear in the delay.  For ``config/macro_micro.yaml`` (first mode 4.85 rad/s with the
joints held, :math:`K_p = 400`) the linearised sampled loop grows at 0.065/s from the hold
of a 1 kHz loop alone and by a further 0.12/s per millisecond of delay, while a
structural damping ratio of 0.005 removes only :math:`\zeta\omega = 0.024`/s: a free-running
loop with a few milliseconds of jittery delay diverges within seconds.  A prediction can
cancel a *known* delay to first order; only damping of the zero dynamics makes the loop
robust to an unknown one.  This module provides that damping.

The law.  With the joints tracking exactly (:math:`\ddot q_r = a_r`), the modal energy
:math:`E_f = \tfrac12 \dot q_f^T M_{ff} \dot q_f + \tfrac12 \Delta q_f^T K_{ff} \Delta q_f`
(:math:`\Delta q_f` from the static deflection) changes at the rate

.. math::

    \dot E_f = -\dot q_f^T D_{ff} \dot q_f - \dot q_f^T M_{fa}\,\ddot q_a
               - \dot q_f^T M_{fm}\,\ddot q_m + O(\dot q_r \dot q_f^2)

(:math:`a` the macro joints, :math:`m` the micro joints; the Coriolis terms of the modes
alone cancel because :math:`\dot M - 2C` is skew).  The micro arm's commanded acceleration
gets the correction

.. math::

    \delta = W\, M_{fm}^T \dot q_f, \qquad
    W = \left(M_{fm}^T \Gamma^{-1} M_{fm}\right)^{+}, \qquad
    \Gamma = \mathrm{diag}(g_k\, M_{kk}),

(restricted to the damped modes, :math:`g_k > 0`; :math:`(\cdot)^+` is the pseudo-inverse
truncated at ``rcond``), which adds :math:`-(M_{fm}^T\dot q_f)^T W (M_{fm}^T\dot q_f)
\le 0` to :math:`\dot E_f`: it is dissipative whatever the rank of :math:`M_{fm}`.  When
:math:`M_{fm}` (damped modes x micro joints) has full row rank, the modal force it applies
is exactly :math:`M_{fm}\delta = \Gamma \dot q_f`: mode :math:`k` gets the damping
:math:`g_k M_{kk}`, an added damping ratio of about :math:`g_k / (2\omega_k)`.  A rank
deficit damps only the modal combinations the micro arm can push (the others keep their
structural damping), so the law is stable, and asymptotically so for every mode the micro
arm's reaction reaches.

So that the joint loop does not undo the correction (its PD would pull the micro joints
back in anti-phase, exactly the mechanism above), the micro joints track a shifted
reference :math:`q_d + p` with

.. math::

    \ddot p = \delta - 2\lambda\,\dot p - \lambda^2 p ,

a double integrator that leaks back to the reference at the rate :math:`\lambda`
(``recenter_rate``, well below the damped frequencies: the phase error at :math:`\omega` is
about :math:`\arctan(2\lambda/\omega)`).  The micro joints thus leave their reference by
:math:`p` while the modes ring and return to it as they decay; the macro joints keep
tracking exactly.

Saturation.  ``max_acceleration`` bounds :math:`\|\delta\|_\infty` and ``max_offset``
bounds :math:`\|p\|_\infty` (both scale the whole vector, which keeps its direction, so the
law stays dissipative with less damping).  If the micro arm's *efforts* saturate
(``max_effort`` in the node), the joints no longer follow :math:`a_r` exactly and neither
the tracking nor the damping is guaranteed; choose gains so that the corrections stay well
inside the actuators' range.

==================  ==========  ========================================================
Symbol              Shape       Meaning
==================  ==========  ========================================================
``q_f``             n_f         modal coordinates (the unactuated ones, model order)
``q_m``             n_m         micro (small-arm) joints
``M_fm``            n_f x n_m   coupling inertia between the modes and the micro joints
``g``               n_f         damping gains per mode (1/s; 0 = not damped)
``delta``           n_m         acceleration correction of the micro joints
``p``               n_m         reference shift of the micro joints
``lambda``          scalar      ``recenter_rate`` (1/s)
==================  ==========  ========================================================

Modal coordinates and rates come from ``joint_states`` by name; on hardware they are
estimates (e.g. strain gauges at the link roots give :math:`q_f` through the mode shapes'
curvature, an observer on the model gives :math:`\dot q_f`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

#: Default leak rate of the reference shift (1/s).
DEFAULT_RECENTER_RATE = 0.5
#: Default relative cut-off of the truncated pseudo-inverse.
DEFAULT_RCOND = 1e-3


@dataclass(frozen=True)
class DampingCorrection:
    """Hold one update of the damping law (micro-joint order)."""

    #: acceleration correction of the micro joints (after ``max_acceleration``)
    delta: np.ndarray
    #: reference shift of the micro joints: position, velocity, acceleration
    shift: Tuple[np.ndarray, np.ndarray, np.ndarray]
    #: the correction or the shift was scaled down to its bound
    saturated: bool


class InertialDamping:
    """Compute the micro arm's damping accelerations and keep the reference shift."""

    def __init__(self, free_index: Sequence[int], micro_index: Sequence[int],
                 gains: Sequence[float], recenter_rate: float = DEFAULT_RECENTER_RATE,
                 max_acceleration: float = np.inf, max_offset: float = np.inf,
                 rcond: float = DEFAULT_RCOND) -> None:
        """
        Damp the coordinates ``free_index`` (model order) with the joints ``micro_index``.

        ``gains`` has one value per free coordinate (or one for all), in 1/s.
        """
        self.free_index = np.asarray(free_index, dtype=int).reshape(-1)
        self.micro_index = np.asarray(micro_index, dtype=int).reshape(-1)
        if not self.free_index.size or not self.micro_index.size:
            raise ValueError('vibration damping needs modal coordinates and micro joints')
        g = np.asarray(gains, dtype=float).reshape(-1)
        if g.size == 1:
            g = np.full(self.free_index.size, g[0])
        if g.size != self.free_index.size:
            raise ValueError(f'vibration damping needs 1 or {self.free_index.size} gains '
                             f'(one per modal coordinate), got {g.size}')
        if not np.all(np.isfinite(g)) or np.any(g < 0.0):
            raise ValueError(f'vibration damping gains must be finite and >= 0, got {g}')
        for name, value in (('recenter_rate', recenter_rate), ('rcond', rcond)):
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be finite and >= 0, got {value}')
        for name, value in (('max_acceleration', max_acceleration),
                            ('max_offset', max_offset)):
            if not value > 0.0:
                raise ValueError(f'{name} must be > 0, got {value}')
        self.gains = g
        self._damped = np.flatnonzero(g > 0.0)
        self.recenter_rate = float(recenter_rate)
        self.max_acceleration = float(max_acceleration)
        self.max_offset = float(max_offset)
        self.rcond = float(rcond)
        n = self.micro_index.size
        self.offset = np.zeros(n)
        self.rate = np.zeros(n)

    @property
    def active(self) -> bool:
        """Return whether any mode is damped."""
        return bool(self._damped.size)

    def reset(self) -> None:
        """Forget the reference shift."""
        self.offset[:] = 0.0
        self.rate[:] = 0.0

    def correction(self, M: np.ndarray, qd: np.ndarray) -> Tuple[np.ndarray, bool]:
        """Return ``delta = W M_fm^T qd_f`` at inertia ``M`` and velocity ``qd``."""
        n = self.micro_index.size
        if not self.active:
            return np.zeros(n), False
        f = self.free_index[self._damped]
        M_fm = M[np.ix_(f, self.micro_index)]
        weight = 1.0 / (self.gains[self._damped] * np.diag(M)[f])
        A = M_fm.T @ (weight[:, None] * M_fm)
        eig, vec = np.linalg.eigh(A)
        keep = eig > self.rcond * max(eig[-1], 0.0)
        if not np.any(keep):
            return np.zeros(n), False
        v = M_fm.T @ qd[f]
        coeff = (vec[:, keep].T @ v) / eig[keep]
        delta = vec[:, keep] @ coeff
        saturated = False
        peak = np.max(np.abs(delta))
        if peak > self.max_acceleration:
            delta *= self.max_acceleration / peak
            saturated = True
        return delta, saturated

    def update(self, M: np.ndarray, qd: np.ndarray, dt: float) -> DampingCorrection:
        """
        Return the correction at ``(M, qd)`` and advance the reference shift by ``dt``.

        The shift integrates :math:`\\ddot p = \\delta - 2\\lambda\\dot p - \\lambda^2 p`
        (semi-implicit Euler); the returned shift is the one after the step, whose
        acceleration contains ``delta``.
        """
        delta, saturated = self.correction(M, qd)
        lam = self.recenter_rate
        acc = delta - 2.0 * lam * self.rate - lam * lam * self.offset
        if dt > 0.0:
            self.rate = self.rate + dt * acc
            self.offset = self.offset + dt * self.rate
            peak = np.max(np.abs(self.offset))
            if peak > self.max_offset:
                self.offset *= self.max_offset / peak
                self.rate[np.sign(self.rate) == np.sign(self.offset)] = 0.0
                saturated = True
        return DampingCorrection(delta=delta, shift=(self.offset.copy(), self.rate.copy(),
                                                     acc), saturated=saturated)


def modal_energy(M: np.ndarray, K: np.ndarray, free_index: Sequence[int], q: np.ndarray,
                 qd: np.ndarray, q_static: Optional[np.ndarray] = None) -> float:
    r"""
    Return :math:`\tfrac12 \dot q_f^T M_{ff}\dot q_f + \tfrac12 \Delta q_f^T K_{ff}\Delta q_f`.

    :math:`\Delta q_f = q_f - q_{f,static}` (``q_static`` in model order, zero by default).
    """
    f = np.asarray(free_index, dtype=int)
    dq = q[f] - (0.0 if q_static is None else q_static[f])
    v = qd[f]
    return float(0.5 * v @ M[np.ix_(f, f)] @ v + 0.5 * dq @ K[np.ix_(f, f)] @ dq)


def first_mode(M: np.ndarray, K: np.ndarray, free_index: Sequence[int]
               ) -> Tuple[np.ndarray, np.ndarray]:
    """Return the angular frequencies and shapes of the zero dynamics (joints held)."""
    f = np.asarray(free_index, dtype=int)
    M_ff = M[np.ix_(f, f)]
    K_ff = K[np.ix_(f, f)]
    L = np.linalg.cholesky(M_ff)
    Linv = np.linalg.inv(L)
    eig, vec = np.linalg.eigh(Linv @ K_ff @ Linv.T)
    return np.sqrt(np.maximum(eig, 0.0)), Linv.T @ vec


def damping_indices(model) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return ``(free, micro, micro_in_actuated)`` of a model.

    ``free``: the large arm's modal (unactuated) coordinates; ``micro``: the small arm's
    joints (model order); ``micro_in_actuated``: their positions in ``model.actuated``.
    """
    large = set(model.info.large_coordinates)
    actuated = list(model.actuated)
    free = np.array([i for i, c in enumerate(model.coordinates)
                     if c in large and c not in actuated], dtype=int)
    micro_names = [c for c in actuated if c not in large]
    micro = np.array([model.coordinates.index(c) for c in micro_names], dtype=int)
    return free, micro, np.array([actuated.index(c) for c in micro_names], dtype=int)


def damping_for(model, gains: Sequence[float], recenter_rate: float = DEFAULT_RECENTER_RATE,
                max_acceleration: float = np.inf, max_offset: float = np.inf
                ) -> Optional[InertialDamping]:
    """Return the damping law of ``model`` with ``gains`` ([] or all zero: None, off)."""
    if not len(gains) or not np.any(np.asarray(gains, dtype=float) > 0.0):
        return None
    free, micro, _ = damping_indices(model)
    if not free.size:
        raise ValueError('vibration_damping: the large arm has no modal coordinates')
    if not micro.size:
        raise ValueError('vibration_damping: the small arm has no actuated joints')
    return InertialDamping(free, micro, gains, recenter_rate, max_acceleration, max_offset)


def shifted_reference(desired: Tuple[np.ndarray, np.ndarray, np.ndarray],
                      micro_in_actuated: np.ndarray, correction: DampingCorrection
                      ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the desired ``(q, qd, qdd)`` of the actuated joints with the micro shift."""
    out = tuple(np.array(d, dtype=float) for d in desired)
    for value, shift in zip(out, correction.shift):
        value[micro_in_actuated] += shift
    return out
