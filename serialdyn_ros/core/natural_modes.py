r"""
Compute the natural frequencies and mode shapes of the coupled system at a configuration.

The equations of motion linearised about a rest state :math:`(q_0, \dot q = 0)`, with the
inputs held at the static torques :math:`\tau_0` that keep the joints there
(:math:`B\tau_0 = K q_0 + G(q_0)` on the joint rows), are

.. math::

    M(q_0)\,\delta\ddot q + \Big(K + \frac{\partial G}{\partial q}(q_0)\Big)\delta q = 0

(:math:`C(q,\dot q)\dot q` is quadratic in :math:`\dot q` and drops out, and so does every
velocity-dependent stiffness, such as a spinning beam's centrifugal stiffening: the system
is at rest).  A held joint is clamped (its row and column are removed); a free joint keeps
its coordinate with :math:`\delta\tau = 0`.  The generalized symmetric eigenproblem
:math:`(K + \partial G/\partial q)\,v = \omega^2 M v` is solved by Cholesky and ``eigh``.
:math:`\partial G/\partial q` is the Hessian of the gravity potential, taken by 4th-order
central differences of :math:`G` (step :math:`10^{-6}`, relative accuracy about
:math:`10^{-9}`).

The modal coordinates should be at their static equilibrium for the linearisation to
describe small vibrations about a rest state: with ``relax=True`` (the default of
``serialdyn modes``) the modal coordinates are first moved there (Newton on
:math:`K_{ff} q_f + G_f(q) = 0` at the given joint values); the residual is reported.

==================  ========  ==========================================================
Symbol              Shape     Meaning
==================  ========  ==========================================================
``q``               N         configuration (joints as given, modes relaxed or given)
``M``               n x n     inertia matrix of the kept coordinates (n = N - held)
``K_lin``           n x n     :math:`K + \partial G/\partial q` of the kept coordinates
``omega2``          n         eigenvalues :math:`\omega^2` [rad^2/s^2], ascending
``frequency_hz``    n         :math:`\omega/2\pi`; negative: :math:`\omega^2 < 0`
                              (unstable rest state), the value is
                              :math:`-\sqrt{-\omega^2}/2\pi`
``shapes``          n x N     mode shapes, largest component +1 (held coordinates 0)
==================  ========  ==========================================================
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Dict, List, Sequence, Tuple

import numpy as np

STEP = 1e-6


@dataclass(frozen=True)
class NaturalModes:
    """Hold the natural modes of a system at a configuration."""

    coordinates: Tuple[str, ...]
    held: Tuple[str, ...]
    q: np.ndarray
    omega2: np.ndarray
    frequency_hz: np.ndarray
    shapes: np.ndarray
    modal_mass: np.ndarray
    equilibrium_residual: float

    def to_json(self) -> Dict[str, object]:
        """Return the modes as a JSON-ready mapping."""
        return {
            'coordinates': list(self.coordinates),
            'held': list(self.held),
            'q': [float(v) for v in self.q],
            'equilibrium_residual': float(self.equilibrium_residual),
            'modes': [{'frequency_hz': float(f), 'omega_squared': float(w),
                       'stable': bool(w >= 0), 'modal_mass': float(m),
                       'shape': {c: float(v) for c, v in zip(self.coordinates, shape)}}
                      for f, w, m, shape in zip(self.frequency_hz, self.omega2,
                                                self.modal_mass, self.shapes)]}

    def to_text(self, system_name: str = '') -> str:
        """Return a table: one row per mode, its frequency and its shape."""
        kept = [c for c in self.coordinates if c not in self.held]
        width = max([len(c) for c in kept] + [8])
        title = f'natural modes of {system_name}' if system_name else 'natural modes'
        lines = [f'{title} at q = [{", ".join(f"{v:.6g}" for v in self.q)}]',
                 'held joints: ' + (', '.join(self.held) if self.held else 'none (all free)'),
                 f'equilibrium residual |K q + G| on the free coordinates: '
                 f'{self.equilibrium_residual:.3g}', '',
                 f'{"mode":>4} {"f [Hz]":>12}  ' + '  '.join(f'{c:>{width}}' for c in kept)]
        index = [self.coordinates.index(c) for c in kept]
        for k, (f, shape) in enumerate(zip(self.frequency_hz, self.shapes), start=1):
            mark = '' if f >= 0 else '  (unstable)'
            lines.append(f'{k:>4} {f:>12.6g}  '
                         + '  '.join(f'{shape[i]:>{width}.4f}' for i in index) + mark)
        return '\n'.join(lines) + '\n'


def gravity_stiffness(model, q: np.ndarray) -> np.ndarray:
    r"""Return :math:`\partial G / \partial q` at ``q`` (4th-order central differences)."""
    n = len(q)
    out = np.empty((n, n))
    for k in range(n):
        h = STEP * max(1.0, abs(q[k]))
        e = np.zeros(n)
        e[k] = h
        out[:, k] = (-model.gravity_vector(q + 2 * e) + 8 * model.gravity_vector(q + e)
                     - 8 * model.gravity_vector(q - e) + model.gravity_vector(q - 2 * e)) \
            / (12 * h)
    return 0.5 * (out + out.T)


def _relax(model, q: np.ndarray, rows: Sequence[int]) -> np.ndarray:
    """Return ``q`` with the coordinates ``rows`` at the static equilibrium (Newton)."""
    q = np.array(q, dtype=float)
    if not rows:
        return q
    K = model.stiffness_matrix()
    idx = np.ix_(rows, rows)
    for _ in range(20):
        residual = (K @ q + model.gravity_vector(q))[rows]
        jacobian = (K + gravity_stiffness(model, q))[idx]
        step = np.linalg.solve(jacobian, -residual)
        q[rows] += step
        if np.max(np.abs(step)) <= 1e-13 * max(1.0, np.max(np.abs(q[rows]))):
            break
    return q


def natural_modes(model, q: Sequence[float], hold: Sequence[str] = (),
                  relax: bool = True) -> NaturalModes:
    """
    Return the natural modes of ``model`` (a numeric model) about the rest state ``q``.

    ``hold`` names joints (actuated coordinates) to clamp; ``relax`` first moves the
    un-actuated (modal) coordinates to their static equilibrium.
    """
    coordinates = tuple(model.coordinates)
    actuated = set(model.actuated)
    unknown = [name for name in hold if name not in actuated]
    if unknown:
        raise ValueError(f'cannot hold {", ".join(unknown)}: not a joint '
                         f'(joints: {", ".join(model.actuated)})')
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape[0] != len(coordinates):
        raise ValueError(f'q must have {len(coordinates)} values ({", ".join(coordinates)})')
    passive = [k for k, c in enumerate(coordinates) if c not in actuated]
    if relax:
        q = _relax(model, q, passive)
    held = tuple(c for c in coordinates if c in set(hold))
    kept = [k for k, c in enumerate(coordinates) if c not in set(hold)]
    K_lin = model.stiffness_matrix() + gravity_stiffness(model, q)
    forces = model.stiffness_matrix() @ q + model.gravity_vector(q)
    free_passive = [k for k in passive if k in kept]
    residual = float(np.max(np.abs(forces[free_passive]))) if free_passive else 0.0
    M = model.mass_matrix(q)[np.ix_(kept, kept)]
    A = K_lin[np.ix_(kept, kept)]
    L = np.linalg.cholesky(0.5 * (M + M.T))
    Linv = np.linalg.inv(L)
    omega2, Y = np.linalg.eigh(Linv @ (0.5 * (A + A.T)) @ Linv.T)
    V = Linv.T @ Y                                  # mass-normalised: V^T M V = 1
    shapes: List[np.ndarray] = []
    masses = []
    for k in range(V.shape[1]):
        v = V[:, k]
        big = v[np.argmax(np.abs(v))]
        full = np.zeros(len(coordinates))
        full[kept] = v / big
        shapes.append(full)
        masses.append(1.0 / big ** 2)               # modal mass of the shape scaled to 1
    frequency = np.array([math.copysign(math.sqrt(abs(w)), w) / (2 * math.pi)
                          for w in omega2])
    return NaturalModes(coordinates=coordinates, held=held, q=q, omega2=omega2,
                        frequency_hz=frequency,
                        shapes=np.array(shapes).reshape(-1, len(coordinates)),
                        modal_mass=np.array(masses), equilibrium_residual=residual)
