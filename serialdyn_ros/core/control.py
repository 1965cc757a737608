r"""
Computed-torque control: exact inverse dynamics of a possibly underactuated system.

The plant is

.. math::

    M(q)\,\ddot q + h(q, \dot q) = B \tau, \qquad
    h = C(q, \dot q)\,\dot q + D \dot q + K q + G(q).

The coordinates split into the *actuated* ones :math:`r` (the coordinates named by the
columns of :math:`B`, i.e. the joints) and the *free* ones :math:`f` (the modal coordinates
of flexible links).  The law imposes on the actuated coordinates the reference acceleration

.. math::

    a_r = \ddot q_d + K_d (\dot q_d - \dot q_r) + K_p (q_d - q_r)

and solves the equations of motion, at the measured state (modal coordinates included),
for the unknown modal accelerations and the joint efforts together:

.. math::

    \begin{bmatrix} M_{:,f} & -B \end{bmatrix}
    \begin{bmatrix} \ddot q_f \\ \tau \end{bmatrix} = -h - M_{:,r}\, a_r .

This is a square system (:math:`n_f + n_\tau = N`).  For clamped modes (:math:`B_f = 0`,
:math:`B_r = 1`) it reduces to

.. math::

    \tau = (M_{rr} - M_{rf} M_{ff}^{-1} M_{fr})\, a_r + h_r - M_{rf} M_{ff}^{-1} h_f ,

and for a rigid system (no free coordinates) to :math:`\tau = B_r^{-1} (M a_r + h)`.  The
actuated accelerations then equal :math:`a_r` exactly; the modes follow their own (zero)
dynamics.  A near-singular :math:`M` (hence :math:`M_{ff}`, whose condition number is
bounded by that of :math:`M` for a positive definite :math:`M`) is refused with a
:class:`SingularityError` instead of returning huge efforts.

==================  ==========  ========================================================
Symbol              Shape       Meaning
==================  ==========  ========================================================
``q``, ``qd``       N           coordinates and velocities, model order
``M``               N x N       inertia matrix
``h``               N           :math:`C \dot q + K q + G`
``B``               N x n       input matrix, columns = actuated joints (model order)
``actuated_index``  n           index of each actuated joint's coordinate in ``q``
``a_r``             n           reference acceleration of the actuated coordinates
``tau``             n           joint efforts, model order of the actuated joints
``kp``, ``kd``      n           diagonal proportional / derivative gains
==================  ==========  ========================================================

:func:`sample_trajectory` evaluates a desired trajectory given as time-stamped points
(cubic Hermite when velocities are given, else piecewise linear).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable, Optional, Sequence, Tuple

import numpy as np

from serialdyn_ros.core.collocated import (
    CollocatedSolver, CONTROL_LAWS, ModalModel, SwingDamping)
from serialdyn_ros.core.simulate import predict_ahead, taylor_prediction
from serialdyn_ros.core.vibration import (
    damping_for, damping_indices, InertialDamping, shifted_reference)

#: Default bound on the condition number of ``M`` (and of the square inverse-dynamics
#: system) above which the law refuses to compute efforts.
DEFAULT_MAX_CONDITION = 1e8


class SingularityError(ValueError):
    """Report an inertia matrix (or inverse-dynamics system) too ill-conditioned to use."""


@dataclass(frozen=True)
class InverseDynamics:
    """Hold the result of the inverse dynamics: efforts and all accelerations."""

    tau: np.ndarray
    qdd: np.ndarray
    condition: float


def actuated_indices(coordinates: Sequence[str], actuated: Sequence[str]) -> np.ndarray:
    """Return the index in ``coordinates`` of each actuated joint, in ``actuated`` order."""
    position = {name: i for i, name in enumerate(coordinates)}
    missing = [name for name in actuated if name not in position]
    if missing:
        raise ValueError(f'actuated joint(s) {", ".join(missing)} are not coordinates '
                         f'({", ".join(coordinates)})')
    if len(set(actuated)) != len(actuated):
        raise ValueError('actuated joints must be unique')
    return np.array([position[name] for name in actuated], dtype=int)


def reference_acceleration(q_actuated: np.ndarray, qd_actuated: np.ndarray,
                           q_desired: np.ndarray, qd_desired: np.ndarray,
                           qdd_desired: np.ndarray, kp: np.ndarray,
                           kd: np.ndarray) -> np.ndarray:
    """Return ``a_r = qdd_d + kd (qd_d - qd) + kp (q_d - q)`` (element-wise gains)."""
    return qdd_desired + kd * (qd_desired - qd_actuated) + kp * (q_desired - q_actuated)


class InverseDynamicsSolver:
    """Solve ``M qdd + h = B tau`` for ``tau`` and the free accelerations, given ``a_r``."""

    def __init__(self, size: int, actuated_index: Sequence[int], input_matrix: np.ndarray,
                 max_condition: float = DEFAULT_MAX_CONDITION) -> None:
        """Partition the ``size`` coordinates into actuated (``actuated_index``) and free."""
        r = np.asarray(actuated_index, dtype=int).reshape(-1)
        B = np.asarray(input_matrix, dtype=float)
        if B.shape != (size, r.size):
            raise ValueError(f'input matrix must be {size} x {r.size}, got {B.shape}')
        if len(set(r.tolist())) != r.size or np.any(r < 0) or np.any(r >= size):
            raise ValueError(f'actuated indices must be unique and in 0..{size - 1}')
        if not max_condition > 1.0:
            raise ValueError(f'max_condition must be > 1, got {max_condition}')
        self.size = size
        self.r = r
        taken = set(r.tolist())
        self.f = np.array([i for i in range(size) if i not in taken], dtype=int)
        self._ff = np.ix_(self.f, self.f)
        self._fr = np.ix_(self.f, r)
        self.B = B
        self.max_condition = float(max_condition)
        B_r = B[r, :]
        # B_f = 0 (clamped modes, or a rigid system): tau = B_r^-1 (rows r of M qdd + h).
        self._separable = not np.any(B[self.f, :])
        self._B_r_inv: Optional[np.ndarray] = None
        if self._separable and not np.array_equal(B_r, np.eye(r.size)):
            self._check_condition(np.linalg.cond(B_r), 'the actuated rows of B')
            self._B_r_inv = np.linalg.inv(B_r)
        # Every coordinate actuated, in order, B = 1: tau = M a_r + h (the common rigid case).
        self._identity = (self._separable and self._B_r_inv is None and not self.f.size
                          and np.array_equal(r, np.arange(size)))
        #: the collocated law (:mod:`serialdyn_ros.core.collocated`), or None: exact
        self.collocated: Optional[CollocatedSolver] = None

    def use_collocated(self, large_actuated: Optional[Sequence[bool]]) -> None:
        """Use the collocated law with these large-arm joints (None: the exact law)."""
        self.collocated = None if large_actuated is None else CollocatedSolver(
            self.size, self.r, self.B, large_actuated)

    def _check_condition(self, value: float, what: str) -> None:
        if not np.isfinite(value) or value > self.max_condition:
            raise SingularityError(
                f'{what} is near-singular (condition number {value:.3g} > '
                f'{self.max_condition:.3g}); refusing to compute efforts')

    def condition(self, M: np.ndarray) -> float:
        """Return the condition number of the symmetric ``M`` (inf if not positive definite)."""
        eig = np.linalg.eigvalsh(M)
        if not eig[0] > 0.0:
            return float('inf')
        return float(eig[-1] / eig[0])

    def solve(self, M: np.ndarray, h: np.ndarray, a_r: np.ndarray,
              feedforward: Optional[np.ndarray] = None,
              modal_feedforward: Optional[np.ndarray] = None,
              swing: Optional[np.ndarray] = None) -> InverseDynamics:
        """
        Return the efforts and accelerations that give the actuated coordinates ``a_r``.

        Raise :class:`SingularityError` if ``M`` is not positive definite or its condition
        number (which bounds that of ``M_ff``) exceeds ``max_condition``.
        """
        cond = self.condition(M)
        if cond == float('inf'):
            raise SingularityError('M is not positive definite; refusing to compute efforts')
        self._check_condition(cond, 'M')
        if self.collocated is not None:
            tau, qdd = self.collocated.solve(M, h, np.asarray(a_r, dtype=float), feedforward,
                                             modal_feedforward, swing)
            return InverseDynamics(tau=tau, qdd=qdd, condition=cond)
        if self._identity:
            return InverseDynamics(tau=M @ a_r + h, qdd=np.array(a_r, dtype=float),
                                   condition=cond)
        r, f = self.r, self.f
        qdd = np.empty(self.size)
        qdd[r] = a_r
        if self._separable:
            if f.size:
                qdd[f] = np.linalg.solve(M[self._ff], -h[f] - M[self._fr] @ a_r)
            tau = M[r, :] @ qdd + h[r]
            if self._B_r_inv is not None:
                tau = self._B_r_inv @ tau
            return InverseDynamics(tau=tau, qdd=qdd, condition=cond)
        A = np.hstack([M[:, f], -self.B])
        scale = np.linalg.norm(A, axis=0)
        if not np.all(scale > 0.0):
            raise SingularityError('the inverse-dynamics system [M_f, -B] has a zero column')
        self._check_condition(np.linalg.cond(A / scale),
                              'the inverse-dynamics system [M_f, -B]')
        x = np.linalg.solve(A, -h - M[:, r] @ a_r)
        qdd[f] = x[:f.size]
        return InverseDynamics(tau=x[f.size:], qdd=qdd, condition=cond)


#: Largest |effort| (N or N m) ever sent: beyond it the update is refused (no actuator of
#: a manipulator gets there; such values come from absurd parameters or references).
EFFORT_LIMIT = 1e6
#: Largest |entry| of a published term (M, C, G, K q, blocks): beyond it the update is
#: refused as a numeric overflow rather than published.
TERM_LIMIT = 1e12
#: Longest prediction (s): prediction_time plus a compensated latency (an older state
#: is predicted only this far: a controller that lags further needs fresher states).
MAX_HORIZON = 0.02
#: Longest step of a prediction (s).
PREDICTION_STEP = 0.005
#: Largest gain (kp in 1/s^2, kd in 1/s): kp = 1e6 is a natural frequency of 1000 rad/s.
GAIN_LIMIT = 1e6


@dataclass
class ControlStep:
    """Hold one update of the law: the efforts (or why there are none) and the terms."""

    #: efforts before clamping (None when refused)
    tau: Optional[np.ndarray]
    #: efforts sent (clamped to +-max_effort; None when refused)
    command: Optional[np.ndarray]
    #: an actuator limit clamped at least one effort
    saturated: bool
    #: '' or the counter of the refusal: non_finite, singular or beyond_limit
    problem: str
    #: the refusal, in words
    reason: str
    #: M, C, G, K q at the measured state (None when not finite)
    terms: Optional[Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


class ComputedTorque:
    r"""
    Compute joint efforts with the computed-torque law on a :class:`NumericModel`.

    :meth:`step` is the controller's whole update (used by ``dynamics_node``): the terms at
    the measured state, the optional prediction ``prediction_time`` ahead (second order,
    under the last efforts sent, see :func:`serialdyn_ros.core.simulate.taylor_prediction`),
    the reference at ``t + prediction_time``, the underactuated inverse dynamics, the
    clamp to ``max_effort`` and the refusal of non-finite, near-singular or beyond-limit
    results.  :meth:`efforts` is the law alone at one state.

    With ``latency_compensation`` the prediction also covers the state's ``age`` (given
    by the caller: its clock minus the state's stamp), in steps of at most 5 ms
    (:func:`serialdyn_ros.core.simulate.predict_ahead`), at most :data:`MAX_HORIZON` in
    all.  With :meth:`set_vibration` the small arm's reference gets the inertial damping
    shift of :mod:`serialdyn_ros.core.vibration`, computed at the predicted state.  Before
    the first command the prediction uses the efforts of the law at the measured state
    (not zero efforts, which would predict a falling arm and kick it at start-up).
    """

    def __init__(self, model, kp: Sequence[float], kd: Sequence[float],
                 max_condition: float = DEFAULT_MAX_CONDITION, max_effort: float = 0.0,
                 prediction_time: float = 0.0, effort_limit: float = math.inf,
                 term_limit: float = math.inf) -> None:
        """
        Use ``model``'s coordinates and ``B``; gains are per actuated joint (or one).

        :meth:`step` refuses terms beyond ``term_limit`` and efforts beyond
        ``effort_limit`` (:data:`TERM_LIMIT`, :data:`EFFORT_LIMIT` for a controller that
        feeds motors; non-finite values are always refused).
        """
        self.model = model
        self.effort_limit = float(effort_limit)
        self.term_limit = float(term_limit)
        self.actuated_index = actuated_indices(model.coordinates, model.actuated)
        r = self.actuated_index
        self._r = slice(None) if np.array_equal(r, np.arange(model.size)) else r
        self.set_gains(kp, kd)
        self.max_effort = float(max_effort)
        self.prediction_time = float(prediction_time)
        self.solver = InverseDynamicsSolver(model.size, self.actuated_index,
                                            model.input_matrix(), max_condition)
        self.K = model.stiffness_matrix()
        self.B = model.input_matrix()
        #: last efforts sent (the input of the prediction); zeroed by :meth:`stop`
        self.applied = np.zeros(r.size)
        self._commanded = False
        self.latency_compensation = False
        self.vibration: Optional[InertialDamping] = None
        self._vibration_settings: Optional[tuple] = None
        self._micro_in_actuated = damping_indices(model)[2]
        self._last_time: Optional[float] = None
        self._buffers = (model.create_data(), model.create_data())
        #: 'exact' or 'collocated' (:mod:`serialdyn_ros.core.collocated`)
        self.control_law = 'exact'
        self._modal_model: Optional[ModalModel] = None
        #: swing damping of the collocated law (:class:`SwingDamping`), or None
        self.swing: Optional[SwingDamping] = None
        self._swing_settings = (0.0, 0.0)

    def set_control_law(self, name: str) -> None:
        """Use the ``exact`` or the ``collocated`` law (see :data:`CONTROL_LAWS`)."""
        if name not in CONTROL_LAWS:
            raise ValueError(f'control_law must be one of {", ".join(CONTROL_LAWS)}, '
                             f'got {name!r}')
        if name == self.control_law and (name == 'exact') == (self.solver.collocated is None):
            return      # unchanged: keep the modal model's state (a kp change lands here)
        if name != 'collocated' and self.swing is not None:
            raise ValueError('swing_damping needs control_law collocated (turn it off first)')
        large = None
        self._modal_model = None
        if name == 'collocated':
            coordinates = set(self.model.info.large_coordinates)
            large = [joint in coordinates for joint in self.model.actuated]
            if self.solver.f.size:
                self._modal_model = ModalModel(self.model, self.actuated_index)
        self.solver.use_collocated(large)
        self.control_law = name

    def set_vibration(self, gains: Sequence[float], recenter_rate: float = 0.5,
                      max_acceleration: float = math.inf, max_offset: float = math.inf
                      ) -> None:
        """Turn the inertial damping on with these settings ([] or zeros: off)."""
        settings = (tuple(float(g) for g in gains), float(recenter_rate),
                    float(max_acceleration), float(max_offset))
        if settings == self._vibration_settings:
            return
        self.vibration = damping_for(self.model, settings[0], settings[1], settings[2],
                                     settings[3])
        self._vibration_settings = settings

    def set_swing_damping(self, gain: float, cutoff: float) -> None:
        """
        Damp the large arm's slow swing (collocated law, :class:`SwingDamping`); 0: off.

        Raise ValueError unless the law is ``collocated`` and the system has modal
        coordinates and large-arm joints (the term has nothing to act on otherwise).
        """
        settings = (float(gain), float(cutoff))
        if settings == self._swing_settings:
            return
        if not settings[0] > 0.0:
            if settings[0] != 0.0:
                raise ValueError(f'swing_damping must be finite and >= 0, got {gain}')
            self.swing, self._swing_settings = None, settings
            return
        collocated = self.solver.collocated
        if collocated is None:
            raise ValueError('swing_damping needs control_law collocated')
        if not collocated.f.size or not collocated.a.size:
            raise ValueError('swing_damping needs modal coordinates and large-arm joints')
        self.swing = SwingDamping(settings[0], settings[1], collocated.a.size)
        self._swing_settings = settings

    def set_gains(self, kp: Sequence[float], kd: Sequence[float]) -> None:
        """Set the gains (one per actuated joint, or one for all)."""
        count = self.actuated_index.size
        self.kp = broadcast_gains(kp, count, 'kp')
        self.kd = broadcast_gains(kd, count, 'kd')

    @property
    def max_condition(self) -> float:
        """Return the bound on the condition number of ``M``."""
        return self.solver.max_condition

    @max_condition.setter
    def max_condition(self, value: float) -> None:
        if not value > 1.0:
            raise ValueError(f'max_condition must be > 1, got {value}')
        self.solver.max_condition = float(value)

    def use_model(self, model) -> None:
        """Switch to ``model`` (e.g. from ``with_values``: same coordinates, new ``B``)."""
        if tuple(model.coordinates) != tuple(self.model.coordinates) or \
                tuple(model.actuated) != tuple(self.model.actuated):
            raise ValueError('the new model has other coordinates or actuated joints')
        self.model = model
        self.K = model.stiffness_matrix()
        self.B = model.input_matrix()
        self.solver = InverseDynamicsSolver(model.size, self.actuated_index, self.B,
                                            self.solver.max_condition)
        swing, self.swing, self._swing_settings = self._swing_settings, None, (0.0, 0.0)
        self.set_control_law(self.control_law)
        self.set_swing_damping(*swing)
        self._buffers = (model.create_data(), model.create_data())
        if self._vibration_settings is not None:
            settings, self._vibration_settings = self._vibration_settings, None
            self.set_vibration(*settings)

    def stop(self) -> None:
        """Forget the last efforts (a zero command was sent) and the damping shift."""
        self.applied[:] = 0.0
        self._commanded = False
        self._last_time = None
        if self.vibration is not None:
            self.vibration.reset()
        if self._modal_model is not None:
            self._modal_model.reset()
        if self.swing is not None:
            self.swing.reset()

    def terms(self, q: np.ndarray, qd: np.ndarray, slot: int = 0) -> Tuple[np.ndarray, ...]:
        """
        Return ``(M, C, G, K q, h, finite)`` at one state, ``h = C qd + D qd + K q + G``.

        The arrays live in buffer ``slot`` (0: measured state, 1: predicted state) and are
        overwritten by the next call with that slot.
        """
        out = self._buffers[slot]
        self.model.evaluate(q, qd, out=out)
        return (out.M, out.C, out.G, out.stiffness_forces, out.tau,
                bool(np.abs(out.buffer).max() <= self.term_limit))

    def efforts(self, q: np.ndarray, qd: np.ndarray, q_desired: np.ndarray,
                qd_desired: np.ndarray, qdd_desired: np.ndarray) -> InverseDynamics:
        """Return the efforts tracking the desired actuated motion from state ``(q, qd)``."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        model = self.model
        M, G = model.mass_and_gravity(q)
        h = model.coriolis_matrix(q, qd) @ qd + model.stiffness_forces(q) + G
        damping = getattr(model, 'damping_forces', None)
        if damping is not None:
            h = h + damping(qd)
        r = self.actuated_index
        a_r = reference_acceleration(q[r], qd[r], np.asarray(q_desired, dtype=float),
                                     np.asarray(qd_desired, dtype=float),
                                     np.asarray(qdd_desired, dtype=float), self.kp, self.kd)
        return self.solver.solve(M, h, a_r)

    def step(self, q: np.ndarray, qd: np.ndarray, t: float,
             reference: Callable[[float], Tuple[np.ndarray, np.ndarray, np.ndarray]],
             age: float = 0.0) -> ControlStep:
        """
        Return one update at the measured state ``(q, qd)`` and time ``t`` (seconds).

        ``reference(t)`` gives the desired ``(q_d, qd_d, qdd_d)`` of the actuated joints.
        The command is remembered as the input of the next prediction.
        """
        M, C, G, Kq, h, finite = self.terms(q, qd)
        if not finite:
            return ControlStep(None, None, False, 'non_finite',
                               f'the terms are not finite (or beyond +-{self.term_limit:g}) '
                               'at the measured state', None)
        measured = (M, C, G, Kq)
        horizon = self.prediction_time
        if self.latency_compensation and age > 0.0:
            horizon = min(horizon + age, MAX_HORIZON)
        q_d, qd_d, qdd_d = reference(t + horizon)
        if horizon > 0.0:
            if not self._commanded:
                try:
                    self.applied = self.solver.solve(
                        M, h, reference_acceleration(q[self._r], qd[self._r], q_d, qd_d,
                                                     qdd_d, self.kp, self.kd)).tau
                except SingularityError as error:
                    return ControlStep(None, None, False, 'singular', str(error), measured)
            try:
                qdd = np.linalg.solve(M, self.B @ self.applied - h)
            except np.linalg.LinAlgError:
                return ControlStep(None, None, False, 'singular',
                                   'M is singular at the measured state', measured)
            if horizon <= PREDICTION_STEP:
                qp, qdp = taylor_prediction(q, qd, qdd, horizon)
            else:
                first = [qdd]

                def acceleration(x, v):
                    if first:
                        return first.pop()
                    return np.linalg.solve(self.model.mass_matrix(x),
                                           self.B @ self.applied
                                           - self.model.generalized_forces(x, v))
                qp, qdp = predict_ahead(q, qd, acceleration, horizon, PREDICTION_STEP)
            Mp, _, _, _, hp, finite = self.terms(qp, qdp, slot=1)
            if not finite:
                return ControlStep(None, None, False, 'non_finite',
                                   'the terms are not finite at the predicted state', measured)
        else:
            qp, qdp, Mp, hp = q, qd, M, h
        damping_saturated = False
        dt = 0.0 if self._last_time is None else min(max(t - self._last_time, 0.0),
                                                     MAX_HORIZON)
        modal_feedforward = None
        if self._modal_model is not None:
            modal_feedforward = self._modal_model.update(qp, qdp, (q_d, qd_d, qdd_d), dt)
        if self.vibration is not None:
            correction = self.vibration.update(Mp, qdp, dt)
            damping_saturated = correction.saturated
            q_d, qd_d, qdd_d = shifted_reference((q_d, qd_d, qdd_d), self._micro_in_actuated,
                                                 correction)
        self._last_time = t
        r = self._r
        a_r = reference_acceleration(qp[r], qdp[r], q_d, qd_d, qdd_d, self.kp, self.kd)
        swing = None
        if self.swing is not None and self.solver.collocated is not None:
            large = self.solver.collocated
            swing = self.swing.update(qdp[large.a] - qd_d[large.a_in_r], dt)
        try:
            tau = self.solver.solve(Mp, hp, a_r, qdd_d, modal_feedforward, swing).tau
        except SingularityError as error:
            return ControlStep(None, None, False, 'singular', str(error), measured)
        peak = np.abs(tau).max() if tau.size else 0.0
        if not peak <= self.effort_limit:
            if not math.isfinite(peak):
                return ControlStep(None, None, False, 'non_finite',
                                   'the efforts are not finite', measured)
            return ControlStep(None, None, False, 'beyond_limit',
                               f'the efforts ({peak:.3g}) are beyond +-{self.effort_limit:g}',
                               measured)
        command, saturated = tau, False
        if self.max_effort > 0.0:
            command = np.clip(tau, -self.max_effort, self.max_effort)
            saturated = bool(np.any(command != tau))
        self.applied = command
        self._commanded = True
        return ControlStep(tau, command, saturated or damping_saturated, '', '', measured)


def broadcast_gains(values: Sequence[float], count: int, name: str) -> np.ndarray:
    """Return ``values`` as ``count`` finite non-negative gains (one value applies to all)."""
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(count, arr[0])
    if arr.size != count:
        raise ValueError(f'{name} must have 1 or {count} values (one per actuated joint), '
                         f'got {arr.size}')
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise ValueError(f'{name} must be finite and non-negative, got {arr.tolist()}')
    if np.any(arr > GAIN_LIMIT):
        raise ValueError(f'{name} must be at most {GAIN_LIMIT:g}, got {arr.tolist()}')
    return arr


def sample_trajectory(times: np.ndarray, positions: np.ndarray,
                      velocities: Optional[np.ndarray], accelerations: Optional[np.ndarray],
                      t: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""
    Return desired ``(position, velocity, acceleration)`` at time ``t``.

    ``times`` (P, strictly increasing) are the points' times; ``positions`` is P x n,
    ``velocities`` and ``accelerations`` are P x n or None.  Between two points the
    position is the cubic Hermite interpolant when velocities are given (its derivatives
    give the velocity, and the acceleration unless accelerations are given, which are then
    interpolated linearly), else linear (velocity = the segment's slope unless velocities
    are given, acceleration 0 unless given).  Before the first point the first point is
    held, after the last point the last point is held, both with zero velocity and
    acceleration.  A single point is a setpoint: its position, velocity and acceleration
    (zero when not given) at every time.
    """
    p = np.asarray(positions, dtype=float)
    n = p.shape[1]
    v = None if velocities is None else np.asarray(velocities, dtype=float)
    a = None if accelerations is None else np.asarray(accelerations, dtype=float)
    zero = np.zeros(n)
    if p.shape[0] == 1:
        return (p[0].copy(), zero if v is None else v[0].copy(),
                zero if a is None else a[0].copy())
    times = np.asarray(times, dtype=float)
    if t <= times[0]:
        return p[0].copy(), zero, zero.copy()
    if t >= times[-1]:
        return p[-1].copy(), zero, zero.copy()
    k = int(np.searchsorted(times, t, side='right')) - 1
    t0, t1 = times[k], times[k + 1]
    dt = t1 - t0
    s = (t - t0) / dt
    p0, p1 = p[k], p[k + 1]
    if v is None:
        pos = p0 + s * (p1 - p0)
        vel = (p1 - p0) / dt
        acc = zero if a is None else a[k] + s * (a[k + 1] - a[k])
        return pos, vel, acc
    m0, m1 = v[k] * dt, v[k + 1] * dt
    s2, s3 = s * s, s * s * s
    pos = ((2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0
           + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1)
    vel = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0
           + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1) / dt
    if a is None:
        acc = ((12 * s - 6) * p0 + (6 * s - 4) * m0 + (-12 * s + 6) * p1
               + (6 * s - 2) * m1) / (dt * dt)
    else:
        acc = a[k] + s * (a[k + 1] - a[k])
    return pos, vel, acc
