r"""
Collocated computed torque: a flexible large arm's joints do not cancel measured modal forces.

The plant is :math:`M\ddot q + h = B\tau` (:mod:`serialdyn_ros.core.control`), with the
coordinates split into the large arm's joints :math:`a`, its modal coordinates :math:`f`
(unactuated) and the small arm's joints :math:`m`.  The exact law makes every joint follow
:math:`a_r` by solving the modal rows for :math:`\ddot q_f`,

.. math::

    \ddot q_f = -M_{ff}^{-1}\left(M_{fa} a_a + M_{fm} a_m + h_f\right), \qquad
    \tau_a = M_{aa} a_a + M_{am} a_m + M_{af}\ddot q_f + h_a ,

so :math:`\tau_a` contains :math:`-M_{af}M_{ff}^{-1}h_f`: the elastic (and damping, gravity,
Coriolis) forces of the modes, computed from the *measured* modal state and reflected on
the joints.  For a light arm this path has a huge gain (``config/macro_micro.yaml``: the
first joint's inertia is 575 kg m^2 with the modes held, 4.2 kg m^2 with them free, a ratio
of 136), and a command that acts a delay :math:`d` after its measurement turns it into
negative damping of the zero dynamics, growing linearly with :math:`d`
(:mod:`serialdyn_ros.core.vibration`).  Linearising the sampled loop of macro_micro at
1 kHz (kp 400, kd 40): the exact law grows at 0.28/s with 2 ms of delay and 1.25/s with
5 ms; no modal damping gain stabilises it beyond about 4 ms.

The collocated law keeps only the *inertial* part of the modal response in the large arm's
feedback, and takes the modes' response to the reference from a model instead of the
measurement:

.. math::

    \tau_a = S_{ar}\,(a_r - \ddot q_d) + M_{ar}\,\ddot q_d + M_{af}\,\ddot q_f^{model}
              + h_a, \qquad
    S_{a\,\cdot} = M_{a\,\cdot} - M_{af} M_{ff}^{-1} M_{f\,\cdot} ,

with :math:`S` the inertia the joints present when the modes are free to move (the Schur
complement) on the feedback part :math:`a_r - \ddot q_d`, the quasi-static inertia on the
reference's acceleration :math:`\ddot q_d`, and :math:`\ddot q_f^{model}` the modal
acceleration of :class:`ModalModel`, an internal model of the modes driven by the reference
alone.  :math:`h_a` holds no elastic force (the stiffness acts on the modal rows only), so
the measured modal state reaches :math:`\tau_a` only through the small Coriolis and gravity
terms; without the two feedforward terms (holding a pose they vanish) the law is
:math:`\tau_a = S_{ar} a_r + h_a`, which the stability figures below are about.  The small
arm then gets the exact inverse dynamics *given* :math:`\tau_a`: with
:math:`\ddot q_m = a_m`, the rows :math:`a, f` give :math:`(\ddot q_a, \ddot q_f)` and the
rows :math:`m` give :math:`\tau_m`:

.. math::

    \begin{bmatrix} M_{aa} & M_{af} \\ M_{fa} & M_{ff} \end{bmatrix}
    \begin{bmatrix} \ddot q_a \\ \ddot q_f \end{bmatrix}
    = \begin{bmatrix} \tau_a - h_a - M_{am} a_m \\ - h_f - M_{fm} a_m \end{bmatrix},
    \qquad
    \tau_m = M_{ma}\ddot q_a + M_{mf}\ddot q_f + M_{mm} a_m + h_m .

So the small arm tracks exactly (it rides on whatever the large arm does), and the large
arm's joints are a joint-space servo on their high-frequency inertia: the modal forces
deflect them instead of being cancelled, and their PD damps the modes through the coupling
(the classical collocated joint control of flexible arms).  Its delay robustness is that of
a PD loop, not a linear growth in the delay: linearised as above, every pole stays in the
left half-plane up to about 12 ms of delay at 1 kHz and 500 Hz, the modes pinned at the
joints ring at 61 and 122 rad/s with damping ratios 0.33 and 0.19, and what is left is a
slow swing of the large arm on its servo (1.5 rad/s, damping ratio 0.07 with kd 40: the
large arm's bandwidth is :math:`\sqrt{k_p S_{aa}/M_{aa}}`, about 20/sqrt(136) rad/s for
the first joint, which is why the macro arm of a macro/micro system is the coarse, slow
one).  :func:`serialdyn_ros.core.delay_margin.delay_margin` computes these figures for a
model, pose and gains.

Swing damping.  That slow swing is the vibration a free-running macro arm shows after a
disturbance: the modes follow the joints quasi-statically, so the first modal coordinate
rings with it (``config/macro_micro.yaml`` after a 200 N, 10 ms tip pulse: about 1.3 rad/s,
barely damped).  The small arm cannot damp it (its reaction at that frequency needs
displacements of the order of the swing's acceleration divided by :math:`\omega^2`; measured:
SAM drifts by tenths of a radian and the swing stays), and more ``kd`` cannot either (the
modes pinned at the joints, which see :math:`S`, would get the same damping and lose their
delay margin).  So the large arm's joints get damping on the inertia they lack at low
frequency only:

.. math::

    \tau_a \mathrel{-}= (M_{aa} - S_{aa})\, c\, \bar v_a, \qquad
    \bar v_a = \frac{\omega_c^2}{(s + \omega_c)^2}\,(\dot q_a - \dot q_{a,d}),

a second-order low-pass :math:`\bar v_a` of the joints' velocity error (cut-off
:math:`\omega_c`, ``swing_cutoff``, between the swing and the pinned modes;
:class:`SwingDamping`) times the gain :math:`c` (``swing_damping``, 1/s).  Below
:math:`\omega_c` the joints' damping becomes about :math:`c\,M_{aa}`: with
:math:`c = 2\zeta\omega_s` the swing at :math:`\omega_s` gets a damping ratio of about
:math:`\zeta` (2/s: about 0.7 at 1.5 rad/s); above, it fades as
:math:`(\omega_c/\omega)^2`.  :math:`M_{aa} - S_{aa} = M_{af}M_{ff}^{-1}M_{fa}` is positive
semi-definite, so the term only removes energy from the joints' velocity error at low
frequency.  It is part of :math:`\tau_a`, so the small arm's exact efforts account for it.

For a rigid system (no modal coordinates) :math:`S = M` and the law *is* the exact one.

==================  ==========  ========================================================
Symbol              Shape       Meaning
==================  ==========  ========================================================
``a``               n_a         the large arm's actuated joints (model order)
``f``               n_f         the modal coordinates (unactuated)
``m``               n_m         the small arm's actuated joints
``a_r``             n           reference accelerations of the actuated joints
``qdd_d``           n           the reference's own acceleration (part of ``a_r``)
``S``               n_a x n     large-arm rows of the Schur complement of ``M_ff``
``tau``             n           efforts, order of the actuated joints
``c``               scalar      swing damping gain (1/s)
``omega_c``         scalar      cut-off of the swing damping's low-pass (rad/s)
``v_a``             n_a         low-passed velocity error of the large arm's joints
==================  ==========  ========================================================
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np

from serialdyn_ros.core.simulate import static_modes

#: The control laws of :class:`serialdyn_ros.core.control.ComputedTorque`.
CONTROL_LAWS = ('exact', 'collocated')


class CollocatedSolver:
    """Solve the collocated law for ``tau`` and all accelerations, given ``a_r``."""

    def __init__(self, size: int, actuated_index: Sequence[int], input_matrix: np.ndarray,
                 large_actuated: Sequence[bool]) -> None:
        """
        Split the actuated joints into the large arm's (``large_actuated``) and the rest.

        ``input_matrix`` must select the actuated coordinates (B_r = 1, B_f = 0); the
        caller checks the condition of ``M`` before :meth:`solve`.
        """
        r = np.asarray(actuated_index, dtype=int).reshape(-1)
        B = np.asarray(input_matrix, dtype=float)
        taken = set(r.tolist())
        self.f = np.array([i for i in range(size) if i not in taken], dtype=int)
        if not np.array_equal(B[r, :], np.eye(r.size)) or np.any(B[self.f, :]):
            raise ValueError('control_law collocated needs an input matrix that selects the '
                             'actuated joints (B_r = 1, B_f = 0)')
        large = np.asarray(large_actuated, dtype=bool).reshape(-1)
        if large.size != r.size:
            raise ValueError('large_actuated needs one flag per actuated joint')
        self.r = r
        self.a_in_r = np.flatnonzero(large)
        self.m_in_r = np.flatnonzero(~large)
        self.a = r[self.a_in_r]
        self.m = r[self.m_in_r]
        self.af = np.concatenate([self.a, self.f])
        f, a = self.f, self.a
        self._ff, self._fr, self._af = np.ix_(f, f), np.ix_(f, r), np.ix_(a, f)
        self._ar, self._afaf = np.ix_(a, r), np.ix_(self.af, self.af)
        self._afm = np.ix_(self.af, self.m)

    def solve(self, M: np.ndarray, h: np.ndarray, a_r: np.ndarray,
              feedforward: Optional[np.ndarray] = None,
              modal_feedforward: Optional[np.ndarray] = None,
              swing: Optional[np.ndarray] = None):
        """
        Return ``(tau, qdd)`` of the collocated law at ``M``, ``h`` (``M`` checked).

        ``feedforward`` (the reference's own acceleration, part of ``a_r``) is applied
        with the quasi-static modal response (``M_ar``) instead of ``S``; ``swing``
        (``c v_a``, one per large-arm joint) is the swing damping's acceleration, applied
        with ``M_aa - S_aa``.
        """
        a, f, m, af = self.a, self.f, self.m, self.af
        a_m = a_r[self.m_in_r]
        tau = np.empty(self.r.size)
        if f.size:
            M_af = M[self._af]
            coupling = M_af @ np.linalg.solve(M[self._ff], M[self._fr])
            tau_a = M[self._ar] @ a_r - coupling @ a_r + h[a]
            if feedforward is not None:
                tau_a += coupling @ feedforward
            if modal_feedforward is not None:
                tau_a += M_af @ modal_feedforward
            if swing is not None:
                tau_a -= coupling[:, self.a_in_r] @ swing
        else:
            tau_a = M[self._ar] @ a_r + h[a]
        tau[self.a_in_r] = tau_a
        qdd = np.empty(M.shape[0])
        qdd[m] = a_m
        if af.size:
            rhs = -h[af] - M[self._afm] @ a_m
            rhs[:a.size] += tau_a
            qdd[af] = np.linalg.solve(M[self._afaf], rhs)
        tau[self.m_in_r] = M[m, :] @ qdd + h[m]
        return tau, qdd


class ModalModel:
    r"""
    Integrate the modes' response to the reference: the feedforward of the collocated law.

    With the joints on their reference :math:`(q_d, \dot q_d, \ddot q_d)`, the modal rows
    give :math:`M_{ff}\ddot q_f = -h_f - M_{fr}\ddot q_d` at the state
    :math:`(q_d, q_f; \dot q_d, \dot q_f)`, integrated here by semi-implicit Euler in steps
    of at most ``max_step``.  It starts at rest at the static deflection of the reference
    pose (:func:`serialdyn_ros.core.simulate.static_modes`) and then runs on the reference
    alone (no measurement, so no delay reaches it); its :math:`\ddot q_f` enters the large
    arm's efforts as :math:`M_{af}\ddot q_f`.
    """

    def __init__(self, model, actuated_index: Sequence[int], max_step: float = 5e-3) -> None:
        """Keep the modal state of ``model`` (coordinates not in ``actuated_index``)."""
        self.model = model
        self.r = np.asarray(actuated_index, dtype=int)
        taken = set(self.r.tolist())
        self.f = np.array([i for i in range(model.size) if i not in taken], dtype=int)
        self.max_step = float(max_step)
        self.position: Optional[np.ndarray] = None
        self.velocity: Optional[np.ndarray] = None
        self._last: Optional[np.ndarray] = None
        self._data = model.create_data()
        self._ff, self._fr = np.ix_(self.f, self.f), np.ix_(self.f, self.r)

    def reset(self) -> None:
        """Start again from the next measured state."""
        self.position = self.velocity = None

    def _acceleration(self, q: np.ndarray, qd: np.ndarray, qdd_r: np.ndarray) -> np.ndarray:
        out = self._data
        self.model.evaluate(q, qd, out=out)
        f, r = self.f, self.r
        M, h = out.M, out.tau
        return np.linalg.solve(M[self._ff], -h[f] - M[self._fr] @ qdd_r)

    def update(self, measured_q: np.ndarray, measured_qd: np.ndarray,
               desired: Tuple[np.ndarray, np.ndarray, np.ndarray], dt: float) -> np.ndarray:
        """
        Advance by ``dt`` along ``desired`` (actuated order); return the modal qdd.

        One evaluation of the model per call when ``dt <= max_step`` (the first substep
        uses the acceleration of the previous call).
        """
        q_d, qd_d, qdd_d = desired
        q = np.array(measured_q, dtype=float)
        qd = np.array(measured_qd, dtype=float)
        q[self.r], qd[self.r] = q_d, qd_d
        if self.position is None:
            # start at rest at the static deflection of the reference pose: started from
            # the measured modal state, a transient there (a ringing mode) would ring on in
            # the model, with its structural damping only, and drive the large arm through
            # M_af for as long
            try:
                start = static_modes(self.model, q)
            except ValueError:
                start = q
            self.position = np.array(start[self.f], dtype=float)
            self.velocity = np.zeros(self.f.size)
            self._last = None
        steps = max(1, int(np.ceil(dt / self.max_step - 1e-9))) if dt > 0.0 else 0
        step = dt / steps if steps else 0.0
        for k in range(steps):
            q[self.f], qd[self.f] = self.position, self.velocity
            acceleration = self._last if k == 0 and self._last is not None else \
                self._acceleration(q, qd, qdd_d)
            self.velocity = self.velocity + step * acceleration
            self.position = self.position + step * self.velocity
        q[self.f], qd[self.f] = self.position, self.velocity
        qdd_f = self._acceleration(q, qd, qdd_d)
        if not np.all(np.isfinite(qdd_f)):
            self.reset()
            return np.zeros(self.f.size)
        self._last = qdd_f
        return qdd_f


class SwingDamping:
    r"""
    Low-pass the large arm's joint velocity error: the swing damping's :math:`c\,\bar v_a`.

    ``gain`` is :math:`c` (1/s, > 0) and ``cutoff`` :math:`\omega_c` (rad/s, > 0) of the
    module docstring.  The low-pass is of second order, two first-order stages at
    :math:`\omega_c` (critically damped): above :math:`\omega_c` the term fades as
    :math:`(\omega_c/\omega)^2`, so that it adds next to nothing at the frequency where the
    delay limits the loop (a first-order stage left a tenth of :math:`c M_{aa}` there, with
    90 degrees of lag, and a jittery 500 Hz loop with 5 ms + Exp(5 ms) of delay diverged
    with it and not without it).  Each update is the exact solution for an input held over
    ``dt``: with :math:`u_i = y_i - e` and :math:`\alpha = e^{-\omega_c dt}`,
    :math:`u_1 \leftarrow \alpha u_1` and
    :math:`u_2 \leftarrow \alpha (u_2 + \omega_c\,dt\,u_1)`; :math:`\bar v_a = y_2`.
    """

    def __init__(self, gain: float, cutoff: float, size: int) -> None:
        """Damp ``size`` joints with ``gain`` below ``cutoff``."""
        for name, value in (('swing_damping', gain), ('swing_cutoff', cutoff)):
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be finite and > 0, got {value}')
        self.gain = float(gain)
        self.cutoff = float(cutoff)
        self.first = np.zeros(int(size))
        self.filtered = np.zeros(int(size))
        self._started = False

    def reset(self) -> None:
        """Start again from the next velocity error."""
        self.first[:] = 0.0
        self.filtered[:] = 0.0
        self._started = False

    def update(self, velocity_error: np.ndarray, dt: float) -> np.ndarray:
        """Filter ``velocity_error`` over ``dt`` seconds; return ``c v_a``."""
        error = np.asarray(velocity_error, dtype=float)
        if not self._started:
            self.first[:] = error
            self.filtered[:] = error
            self._started = True
        elif dt > 0.0:
            decay = np.exp(-self.cutoff * dt)
            u1, u2 = self.first - error, self.filtered - error
            self.filtered = error + decay * (u2 + self.cutoff * dt * u1)
            self.first = error + decay * u1
        return self.gain * self.filtered
