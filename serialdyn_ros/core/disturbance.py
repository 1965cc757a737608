r"""
Map a wrench on the large arm's tip to generalized forces: :math:`Q = J_v^T f + J_\omega^T m`.

A force :math:`f_t` and a torque :math:`m_t`, given in the large arm's tip frame (the frame
the small arm is mounted on, :math:`T(q) = [R, p; 0, 1]`), do the virtual work
:math:`\delta W = f^T \delta p + m^T \delta\theta` with :math:`f = R f_t`,
:math:`m = R m_t` in the base frame, so the generalized force is

.. math::

    Q = J_v^T R f_t + J_\omega^T R m_t, \qquad
    J_{v,i} = \frac{\partial p}{\partial q_i}, \qquad
    [J_{\omega,i}]_\times = \frac{\partial R}{\partial q_i} R^T ,

with columns for every large-arm coordinate, modal coordinates included (a tip force
bends the beams); the small arm's rows are zero.  It enters the equations of motion as
:math:`M\ddot q + C\dot q + D\dot q + Kq + G = B\tau + Q`.  The derivatives are taken
symbolically from the large arm's derived tip transform (beam constants and parameters
substituted at build time), and compiled with symengine's ``Lambdify``.

==================  ==========  ========================================================
Symbol              Shape       Meaning
==================  ==========  ========================================================
``f_t``, ``m_t``    3           force (N) and torque (N m) in the tip frame
``p``, ``R``        3, 3 x 3    tip position and orientation in the base frame
``J_v``, ``J_w``    3 x N       tip Jacobians (model coordinate order)
``Q``               N           generalized force, model order
==================  ==========  ========================================================
"""

from __future__ import annotations

from typing import Mapping, Sequence, Tuple

import numpy as np
import symengine as se

from .clamped_mass import tip_loads
from .description import System
from .expressions import as_expression, symbol
from .pipeline import arm_model


class TipWrench:
    """Evaluate the tip transform, its Jacobians and the generalized force of a tip wrench."""

    def __init__(self, system: System, coordinates: Sequence[str],
                 values: Mapping[str, float]) -> None:
        """Derive the large arm's tip transform for ``coordinates`` (model order)."""
        arm = arm_model(system.large_arm, tip_loads(system))
        self.coordinates = tuple(coordinates)
        self._columns = np.array([self.coordinates.index(c) for c in arm.coordinates])
        subs = {symbol(k): se.RealDouble(float(v)) for k, v in values.items()}
        constants = {s: as_expression(v).subs(subs) for s, v in arm.constants.items()}
        T = arm.mount.subs(constants).subs(subs)
        p = [T[i, 3] for i in range(3)]
        R = [[T[i, j] for j in range(3)] for i in range(3)]
        entries = p + [R[i][j] for i in range(3) for j in range(3)]
        for qi in arm.q:
            entries += [se.diff(p[i], qi) for i in range(3)]
            entries += [se.diff(R[i][j], qi) for i in range(3) for j in range(3)]
        self._n = len(arm.q)
        self._function = se.Lambdify(list(arm.q), entries, backend=_backend())

    def transform(self, q: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return the tip position ``p`` and rotation ``R`` at ``q`` (model order)."""
        values = self._evaluate(q)
        return values[:3].copy(), values[3:12].reshape(3, 3).copy()

    def jacobians(self, q: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return ``J_v`` and ``J_w`` (3 x N, model order) at ``q``."""
        values = self._evaluate(q)
        R = values[3:12].reshape(3, 3)
        size = len(self.coordinates)
        J_v = np.zeros((3, size))
        J_w = np.zeros((3, size))
        for k, column in enumerate(self._columns):
            block = values[12 + 12 * k:24 + 12 * k]
            J_v[:, column] = block[:3]
            W = block[3:].reshape(3, 3) @ R.T
            J_w[:, column] = 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0],
                                             W[1, 0] - W[0, 1]])
        return J_v, J_w

    def generalized_force(self, q: np.ndarray, force: Sequence[float],
                          torque: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
        """Return ``Q = J_v^T R f_t + J_w^T R m_t`` (``force``/``torque`` in the tip frame)."""
        _, R = self.transform(q)
        J_v, J_w = self.jacobians(q)
        return J_v.T @ (R @ np.asarray(force, dtype=float)) + \
            J_w.T @ (R @ np.asarray(torque, dtype=float))

    def _evaluate(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.size != len(self.coordinates):
            raise ValueError(f'q must have {len(self.coordinates)} values, got {q.size}')
        return np.asarray(self._function(q[self._columns]), dtype=float).reshape(-1)


def _backend() -> str:
    try:
        se.Lambdify([se.Symbol('x')], [se.Symbol('x')], backend='llvm')
        return 'llvm'
    except (RuntimeError, ValueError, TypeError):
        return 'lambda'


class PulseSchedule:
    """
    Hold tip wrenches, each active on ``[start, start + duration)``, and integrate across.

    Times are in one time base chosen by the caller (the simulator's stamps).
    :meth:`advance` splits an integration interval at the pulses' edges and holds, on each
    piece, the generalized force of the active wrenches at the state where the piece
    starts (a zero-order hold, like the efforts).
    """

    def __init__(self, wrench: TipWrench) -> None:
        """Map wrenches with ``wrench``."""
        self.wrench = wrench
        self.pulses: list = []

    def add(self, start: float, duration: float, force: Sequence[float],
            torque: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Apply ``force``/``torque`` (tip frame) from ``start`` for ``duration`` seconds."""
        force = np.asarray(force, dtype=float).reshape(3)
        torque = np.asarray(torque, dtype=float).reshape(3)
        if not (np.all(np.isfinite(force)) and np.all(np.isfinite(torque))
                and np.isfinite(start) and duration > 0.0 and np.isfinite(duration)):
            raise ValueError('a pulse needs a finite wrench, start and a positive duration')
        self.pulses.append((float(start), float(start + duration), force, torque))

    def advance(self, plant, start: float, duration: float) -> None:
        """Integrate ``plant`` over ``[start, start + duration]`` with the active pulses."""
        end = start + duration
        edges = sorted({t for pulse in self.pulses for t in pulse[:2] if start < t < end})
        t = start
        for edge in edges + [end]:
            active = [p for p in self.pulses if p[0] <= t < p[1]]
            if active:
                force = sum(p[2] for p in active)
                torque = sum(p[3] for p in active)
                plant.set_external_force(
                    self.wrench.generalized_force(plant.q, force, torque))
            else:
                plant.set_external_force(None)
            plant.advance(edge - t)
            t = edge
        plant.set_external_force(None)
        self.pulses = [p for p in self.pulses if p[1] > end]
