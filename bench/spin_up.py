r"""
Reproduce the spin-up of Kane, Ryan and Banerjee (1987): linear modes diverge, stiffened do not.

    python -m bench.spin_up [--modes 2] [--rate 6] [--duration 20]

A uniform cantilever (:math:`\ell = 10` m, :math:`\rho A = 1.2` kg/m,
:math:`EI = 14000` N m^2: aluminium, :math:`A = 4\cdot10^{-4}` m^2,
:math:`I = 2\cdot10^{-7}` m^4) clamped to a hub of zero radius, bending in the plane of
rotation, no gravity, is spun up by the prescribed hub angle

.. math::

    \theta(t) = \frac{\Omega_s}{T_s}\Big(\frac{t^2}{2} + \big(\frac{T_s}{2\pi}\big)^2
    \big(\cos\frac{2\pi t}{T_s} - 1\big)\Big)\ (t \le T_s),\qquad
    \theta(t) = \Omega_s\,(t - T_s/2)\ (t > T_s),

with :math:`T_s = 15` s and :math:`\Omega_s` = ``--rate`` rad/s (the first bending frequency
is 3.80 rad/s).  The modal coordinates obey the model's own rows with the hub prescribed,
:math:`M_{ff}\ddot q_f = -M_{f\theta}\ddot\theta - (C\dot q)_f - K_{ff} q_f - G_f`,
integrated by classical Runge-Kutta (step 2 ms).  The tip deflection is
:math:`\sum_k \phi_k(1) q_k` (in the rotating frame).  Prints the tip deflection of the
linear model and of the model with ``geometric_stiffening: true`` at a few times.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import Dict, List

import numpy as np

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import yaml  # noqa: E402

from serialdyn_ros.core.description import system_from_document  # noqa: E402
from serialdyn_ros.core.pipeline import build_model  # noqa: E402

SPIN_UP_TIME = 15.0
STEP = 2e-3
TEXT = """
name: spin_up
gravity: [0, 0, 0]
parameters: {L: 10.0, rhoA: 1.2, EI: 14000.0}
large_arm:
  name: hub
  joints:
    - name: hub
      type: revolute
      axis: [0, 0, 1]
      link:
        name: beam
        flexible: {length: L, mass_per_length: rhoA, flexural_rigidity: EI, bending: y,
                   modes: MODES, geometric_stiffening: STIFFENING}
small_arm:
  name: none
  joints:
    - name: tip
      type: revolute
      axis: [0, 0, 1]
      link: {name: massless, mass: 0, com: [0, 0, 0], inertia: {ixx: 0, iyy: 0, izz: 0}}
"""


def system(modes: int, stiffening: bool):
    """Return the spinning beam's description."""
    text = TEXT.replace('MODES', str(modes)).replace('STIFFENING', str(stiffening).lower())
    return system_from_document(yaml.safe_load(text))


def hub(t: float, rate: float):
    """Return the prescribed hub angle, rate and acceleration at ``t``."""
    T = SPIN_UP_TIME
    if t > T:
        return rate * (t - T / 2), rate, 0.0
    w = 2 * math.pi / T
    return (rate / T * (t * t / 2 + (math.cos(w * t) - 1) / w ** 2),
            rate / T * (t - math.sin(w * t) / w), rate / T * (1 - math.cos(w * t)))


def simulate(modes: int, stiffening: bool, rate: float, duration: float,
             limit: float = 100.0, step: float = STEP) -> Dict[str, List[float]]:
    """Return times and tip deflections [m] of the spin-up (stops once |tip| > ``limit``)."""
    spec = system(modes, stiffening)
    model = build_model(spec, backend='lambda').model
    n = len(model.coordinates)
    modal = [k for k, c in enumerate(model.coordinates) if c.startswith('beam_mode')]
    tip_values = np.array([2.0 * (-1) ** k for k in range(modes)])   # clamped-free phi_k(1)
    K = model.stiffness_matrix()

    def acceleration(t: float, x: np.ndarray) -> np.ndarray:
        q, qd = np.zeros(n), np.zeros(n)
        q[0], qd[0], theta_dd = hub(t, rate)
        q[modal], qd[modal] = x[:modes], x[modes:]
        M = model.mass_matrix(q)
        forces = model.coriolis_matrix(q, qd) @ qd + K @ q + model.gravity_vector(q)
        rhs = -M[modal, 0] * theta_dd - forces[modal]
        return np.concatenate([x[modes:], np.linalg.solve(M[np.ix_(modal, modal)], rhs)])

    x = np.zeros(2 * modes)
    times, tips = [0.0], [0.0]
    t = 0.0
    while t < duration - 1e-12:
        k1 = acceleration(t, x)
        k2 = acceleration(t + step / 2, x + step / 2 * k1)
        k3 = acceleration(t + step / 2, x + step / 2 * k2)
        k4 = acceleration(t + step, x + step * k3)
        x = x + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += step
        times.append(t)
        tips.append(float(tip_values @ x[:modes]))
        if not abs(tips[-1]) < limit:
            break
    return {'t': times, 'tip': tips}


def main(argv=None) -> int:
    """Print the tip deflections of both models."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--modes', type=int, default=2)
    parser.add_argument('--rate', type=float, default=6.0)
    parser.add_argument('--duration', type=float, default=20.0)
    args = parser.parse_args(argv)
    runs = {label: simulate(args.modes, stiff, args.rate, args.duration)
            for label, stiff in (('linear', False), ('geometric stiffening', True))}
    print(f'spin-up to {args.rate:g} rad/s in {SPIN_UP_TIME:g} s, {args.modes} clamped-free '
          'modes: tip deflection [m]')
    print('| t [s] | linear | geometric stiffening |')
    print('|---:|---:|---:|')
    for when in (2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0):
        cells = []
        for run in runs.values():
            k = int(round(when / STEP))
            cells.append(f'{run["tip"][k]:.4g}' if k < len(run['tip']) else 'diverged')
        print(f'| {when:g} | ' + ' | '.join(cells) + ' |')
    for label, run in runs.items():
        print(f'{label}: max |tip| = {max(abs(v) for v in run["tip"]):.4g} m over '
              f'{run["t"][-1]:.3g} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
