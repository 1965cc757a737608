r"""
Simulate the plant: integrate the coupled equations of motion with classical RK4.

.. math::

    \frac{d}{dt}\begin{bmatrix} q \\ \dot q \end{bmatrix} =
    \begin{bmatrix} \dot q \\ M(q)^{-1} \left(B \tau + Q - C(q, \dot q)\,\dot q - D \dot q
    - K q - G(q) \right) \end{bmatrix}

The efforts :math:`\tau` are held constant over an integration interval (zero-order hold,
as a real actuator receiving a command stream); the interval is split into equal RK4
substeps no longer than ``max_step``.  The total energy :math:`E = T + V_g + V_e` obeys
:math:`\dot E = \dot q^T (B\tau - D\dot q)` (conserved with :math:`\tau = 0` and no
damping), which the tests use.

==================  ==========  ========================================================
Symbol              Shape       Meaning
==================  ==========  ========================================================
``q``, ``qd``       N           coordinates and velocities, model order
``tau``             n           joint efforts, order of ``model.actuated``
``Q``               N           external generalized force (a disturbance, see
                                :mod:`serialdyn_ros.core.disturbance`), held like tau
``x``               2N          state ``[q, qd]``
``max_step``        scalar      longest RK4 substep (s)
==================  ==========  ========================================================
"""

from __future__ import annotations

import math
from typing import Callable, Optional, Sequence, Tuple

import numpy as np

Derivative = Callable[[np.ndarray], np.ndarray]


def rk4_step(derivative: Derivative, x: np.ndarray, step: float) -> np.ndarray:
    """Return the state after one classical Runge-Kutta step of an autonomous system."""
    k1 = derivative(x)
    k2 = derivative(x + 0.5 * step * k1)
    k3 = derivative(x + 0.5 * step * k2)
    k4 = derivative(x + step * k3)
    return x + (step / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class Plant:
    """Hold the state of the simulated system and advance it under constant efforts."""

    def __init__(self, model, q0: Optional[Sequence[float]] = None,
                 qd0: Optional[Sequence[float]] = None, max_step: float = 1e-3) -> None:
        """Start at ``(q0, qd0)`` (zeros by default); RK4 substeps are at most ``max_step``."""
        if not max_step > 0.0:
            raise ValueError(f'max_step must be positive, got {max_step}')
        self.model = model
        self.size = model.size
        self.max_step = float(max_step)
        n = self.size
        self.q = np.zeros(n) if q0 is None else _vector(q0, n, 'q0')
        self.qd = np.zeros(n) if qd0 is None else _vector(qd0, n, 'qd0')
        self.tau = np.zeros(len(model.actuated))
        self.external = np.zeros(self.size)
        self._pushed = False
        self.time = 0.0

    def derivative(self, x: np.ndarray) -> np.ndarray:
        """Return ``[qd, qdd]`` at state ``x`` with the current efforts (and force)."""
        n = self.size
        if not self._pushed:
            qdd = self.model.forward_dynamics(x[:n], x[n:], self.tau)
        else:
            terms = self.model.evaluate(x[:n], x[n:])
            rhs = self.model.input_matrix() @ self.tau + self.external - terms.tau
            qdd = np.linalg.solve(terms.M, rhs)
        return np.concatenate([x[n:], qdd])

    def set_external_force(self, force: Optional[Sequence[float]]) -> None:
        """Hold the generalized force ``Q`` (model order; None = none) from now on."""
        if force is None:
            self.external = np.zeros(self.size)
            self._pushed = False
            return
        self.external = _vector(force, self.size, 'external force')
        self._pushed = bool(np.any(self.external))

    def set_efforts(self, tau: Sequence[float]) -> None:
        """Hold the efforts ``tau`` (order of ``model.actuated``) from now on."""
        tau = np.asarray(tau, dtype=float).reshape(-1)
        if tau.shape != self.tau.shape:
            raise ValueError(f'tau must have {self.tau.size} values, got {tau.size}')
        if not np.all(np.isfinite(tau)):
            raise ValueError('tau must be finite')
        self.tau = tau

    def advance(self, duration: float) -> int:
        """Integrate over ``duration`` seconds in equal substeps; return how many."""
        if duration <= 0.0:
            return 0
        steps = max(1, math.ceil(duration / self.max_step - 1e-9))
        step = duration / steps
        n = self.size
        x = np.concatenate([self.q, self.qd])
        for _ in range(steps):
            x = rk4_step(self.derivative, x, step)
        if not np.all(np.isfinite(x)):
            raise FloatingPointError('the simulation diverged (non-finite state)')
        self.q, self.qd = x[:n], x[n:]
        self.time += duration
        return steps

    def energy(self) -> float:
        """Return the total energy ``T + V_g + V_e`` of the current state."""
        return float(sum(self.model.energies(self.q, self.qd)))


def simulate(model, q0: Sequence[float], qd0: Sequence[float], duration: float,
             max_step: float, tau: Optional[Sequence[float]] = None
             ) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``(q, qd)`` after ``duration`` seconds under constant efforts ``tau``."""
    plant = Plant(model, q0, qd0, max_step)
    if tau is not None:
        plant.set_efforts(tau)
    plant.advance(duration)
    return plant.q, plant.qd


def predict_state(model, q: Sequence[float], qd: Sequence[float], tau: Sequence[float],
                  horizon: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the state ``horizon`` seconds ahead under constant efforts (one RK4 step).

    A sampled controller uses it to evaluate its law where the held command acts on
    average (half a period ahead), which compensates the zero-order hold.
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    if horizon <= 0.0:
        return q.copy(), qd.copy()
    n = q.size
    tau = np.asarray(tau, dtype=float)

    def derivative(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x[n:], model.forward_dynamics(x[:n], x[n:], tau)])

    x = rk4_step(derivative, np.concatenate([q, qd]), horizon)
    return x[:n], x[n:]


def taylor_prediction(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                      horizon: float) -> Tuple[np.ndarray, np.ndarray]:
    r"""
    Return the second-order prediction of the state ``horizon`` seconds ahead.

    :math:`q + h \dot q + \tfrac12 h^2 \ddot q` and :math:`\dot q + h \ddot q` (local error
    :math:`O(h^3)`); one forward-dynamics solve instead of RK4's four, which is what a 1 kHz
    controller can afford.
    """
    return q + horizon * qd + (0.5 * horizon * horizon) * qdd, qd + horizon * qdd


def predict_ahead(q: np.ndarray, qd: np.ndarray, acceleration: Callable, horizon: float,
                  step: float = 0.005) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the state ``horizon`` seconds ahead by Taylor steps of at most ``step``.

    ``acceleration(q, qd)`` gives ``qdd`` (the forward dynamics under the efforts that act);
    one call per step, so a horizon of one sample period costs what
    :func:`taylor_prediction` does, and a long one (a delayed state) stays accurate.
    """
    if horizon <= 0.0:
        return q, qd
    count = max(1, math.ceil(horizon / step - 1e-9))
    h = horizon / count
    for _ in range(count):
        q, qd = taylor_prediction(q, qd, acceleration(q, qd), h)
    return q, qd


def static_modes(model, q: Sequence[float], tolerance: float = 1e-12,
                 max_iterations: int = 100) -> np.ndarray:
    """
    Return ``q`` with the unactuated (modal) coordinates at static equilibrium.

    The joints stay where they are; the modal coordinates ``f`` solve
    ``(K q + G(q))_f = 0`` (the rows without an input) by fixed-point iteration
    ``q_f <- q_f - K_ff^{-1} (K q + G(q))_f``.  A rigid model returns ``q`` unchanged.
    """
    q = _vector(q, model.size, 'q').copy()
    B = model.input_matrix()
    free = np.flatnonzero(~np.any(B != 0.0, axis=1))
    if not free.size:
        return q
    K = model.stiffness_matrix()
    K_ff = K[np.ix_(free, free)]
    if np.linalg.cond(K_ff) > 1e12:
        raise ValueError('the modal stiffness is singular: no static equilibrium')
    for _ in range(max_iterations):
        residual = (K @ q + model.gravity_vector(q))[free]
        correction = np.linalg.solve(K_ff, residual)
        q[free] -= correction
        if np.max(np.abs(correction)) <= tolerance * max(1.0, np.max(np.abs(q[free]))):
            return q
    raise ValueError('the static deflection did not converge')


class StateBound:
    r"""
    Bound the state to where the model means something physically.

    A flexible link's tip deflection :math:`|\sum_k \phi_k(1)\, q_{fk}|` must stay within
    ``max_deflection`` times its length (the assumed-mode model is a small-deflection
    model: beyond a fraction of the length its numbers describe no beam), and every
    velocity within ``max_speed`` (rad/s or m/s, modal rates included).
    """

    def __init__(self, system, coordinates: Sequence[str], values, max_deflection: float = 0.5,
                 max_speed: float = 1000.0) -> None:
        """Read each flexible link's length and mode tip values at the parameter ``values``."""
        from .description import FlexibleLink
        from .expressions import evaluate
        from .modes import beam_constants
        if not (max_deflection > 0.0 and max_speed > 0.0):
            raise ValueError('max_deflection and max_speed must be positive')
        self.max_deflection = float(max_deflection)
        self.max_speed = float(max_speed)
        self.links = []
        self.coordinates = tuple(coordinates)
        index = {name: k for k, name in enumerate(coordinates)}
        for arm in (system.large_arm, system.small_arm):
            for joint in arm.joints:
                link = joint.link
                if not isinstance(link, FlexibleLink):
                    continue
                consts = beam_constants(link)
                tips = [float(evaluate(_with_constants(t, consts.values), values))
                        for t in consts.tip]
                rows = [index[m] for m in link.mode_names]
                self.links.append((link.name, float(evaluate(link.length, values)),
                                   np.array(rows), np.array(tips)))

    def problem(self, q: np.ndarray, qd: np.ndarray) -> str:
        """Return why ``(q, qd)`` is out of bounds, or '' when it is within them."""
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            return 'the state is not finite'
        fastest = int(np.argmax(np.abs(qd)))
        if abs(qd[fastest]) > self.max_speed:
            return (f'velocity {qd[fastest]:.4g} of {self.coordinates[fastest]} beyond '
                    f'max_speed {self.max_speed:g}')
        for name, length, rows, tips in self.links:
            deflection = float(tips @ q[rows])
            if abs(deflection) > self.max_deflection * length:
                return (f'tip deflection {deflection:.4g} m of {name} beyond max_deflection '
                        f'{self.max_deflection:g} x its length {length:g} m')
        return ''


def _with_constants(expr, constants):
    """Return ``expr`` with the beam-constant symbols replaced by their values."""
    return expr.subs(constants) if hasattr(expr, 'subs') else expr


def _vector(values: Sequence[float], size: int, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.size != size:
        raise ValueError(f'{name} must have {size} values, got {arr.size}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite')
    return arr
