r"""
Print the convergence of the macro arm's first natural frequencies with the number of modes.

    python -m bench.modes_convergence [--modes 6] [--first 1]

The macro/micro system (``config/macro_micro.yaml``) without gravity, every joint held at
q = 0 (as ``serialdyn modes macro_micro --hold all --gravity 0 0 0``), with 1..N modes per
RALF link of the ``clamped_free`` family and of the ``clamped_mass`` family (default tip
body: what each link carries at the home configuration).

The reference is exact: with the joints held at zero the two identical RALF links are one
uniform cantilever of length :math:`\ell_1 + \ell_2` and SAM a rigid body at its tip with
mass :math:`m`, static moment :math:`S = \sum m_i x_i` and inertia :math:`J` about the tip
(under gravity the static deflection would change M a little: link 2 rides on link 1's
deflected tip frame).  The assumed-mode models are Ritz models of it, so they approach the
exact frequencies from above.  Its frequencies are the roots of
:math:`\det(K_{dyn}(\lambda) - \lambda^4 [[\mu, s], [s, j]]) = 0`
(:math:`\mu = m/\rho A\ell`, :math:`s = S/\rho A\ell^2`, :math:`j = J/\rho A\ell^3`),
isolated with the Wittrick-Williams count as in :mod:`serialdyn_ros.core.clamped_mass`.
Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import sys
from typing import List

import mpmath

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from serialdyn_ros.cli_systems import resolve_system  # noqa: E402
from serialdyn_ros.core import clamped_mass  # noqa: E402
from serialdyn_ros.core.description import read_document, system_from_document  # noqa: E402
from serialdyn_ros.core.natural_modes import natural_modes  # noqa: E402
from serialdyn_ros.core.pipeline import build_model  # noqa: E402


def frequencies(modes: int, shape) -> List[float]:
    """Return the first two frequencies [Hz] with ``modes`` modes of ``shape`` per link."""
    doc = copy.deepcopy(read_document(resolve_system('macro_micro')))
    for joint in doc['large_arm']['joints']:
        joint['link']['flexible'].update(modes=modes, shape=shape)
    system = system_from_document(doc)
    model = build_model(system, backend='lambda').model.with_values({}, gravity=[0, 0, 0])
    joints = system.large_arm.joint_names + system.small_arm.joint_names
    result = natural_modes(model, [0.0] * len(system.coordinate_names), joints)
    return [float(f) for f in result.frequency_hz[:2]]


def _count(lam, mu, s, j) -> int:
    """Return how many roots lie below ``lam`` for the tip mass matrix [[mu, s], [s, j]]."""
    c, sn, ch, sh = mpmath.cos(lam), mpmath.sin(lam), mpmath.cosh(lam), mpmath.sinh(lam)
    P = mpmath.matrix([[ch - c, sh - sn], [lam * (sh + sn), lam * (ch - c)]])
    Q = mpmath.matrix([[-lam ** 3 * (sh - sn), -lam ** 3 * (ch + c)],
                       [lam ** 2 * (ch + c), lam ** 2 * (sh + sn)]])
    D = Q * mpmath.inverse(P)
    # The dynamic stiffness acts on (w, w') at the tip; the body's rotation is w'.
    a, b, d = D[0, 0] - mu * lam ** 4, (D[0, 1] + D[1, 0]) / 2 - s * lam ** 4, \
        D[1, 1] - j * lam ** 4
    det = a * d - b * b
    negative = 1 if det < 0 else (0 if a + d > 0 else 2)
    return clamped_mass._clamped_clamped_count(lam) + negative


def exact() -> List[float]:
    """Return the first two exact frequencies [Hz] of the held macro/micro system."""
    doc = read_document(resolve_system('macro_micro'))
    values = {k: float(v) for k, v in doc['parameters'].items()}
    assert (values['l1'], values['rhoA1'], values['EI1']) == \
        (values['l2'], values['rhoA2'], values['EI2']), 'the two links must be identical'
    length, rho, rigidity = 2 * values['l1'], values['rhoA1'], values['EI1']
    small = system_from_document(doc).small_arm
    mass = moment = inertia = 0.0
    x0 = 0.0
    for joint in small.joints:
        x0 += clamped_mass.evaluate(joint.origin.xyz[0], values)
        link = joint.link
        m = clamped_mass.evaluate(link.mass, values)
        x = x0 + clamped_mass.evaluate(link.com[0], values)
        mass += m
        moment += m * x
        inertia += clamped_mass.evaluate(link.inertia.izz, values) + m * x * x
    mu, s, j = mass / (rho * length), moment / (rho * length ** 2), \
        inertia / (rho * length ** 3)
    out = []
    with mpmath.workdps(30):
        for k in (1, 2):
            lo, hi = mpmath.mpf(0), k * mpmath.pi
            for _ in range(90):
                mid = (lo + hi) / 2
                lo, hi = (lo, mid) if _count(mid, mu, s, j) >= k else (mid, hi)
            lam = float((lo + hi) / 2)
            out.append(lam ** 2 * math.sqrt(rigidity / (rho * length ** 4)) / (2 * math.pi))
    return out


def main(argv=None) -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--modes', type=int, default=6)
    parser.add_argument('--first', type=int, default=1, help='first row (modes per link)')
    args = parser.parse_args(argv)
    reference = exact()
    print(f'exact (one uniform cantilever carrying SAM as a rigid body): '
          f'f1 = {reference[0]:.6f} Hz, f2 = {reference[1]:.6f} Hz\n')
    print('| modes per link | clamped_free f1 [Hz] | error | f2 [Hz] | error '
          '| clamped_mass f1 [Hz] | error | f2 [Hz] | error |')
    print('|---:|---:|---:|---:|---:|---:|---:|---:|---:|')
    for n in range(args.first, args.modes + 1):
        cells = [str(n)]
        for shape in ('clamped_free', {'clamped_mass': {}}):
            values = frequencies(n, shape)
            for value, ref in zip(values, reference):
                cells += [f'{value:.6f}', f'{(value / ref - 1) * 100:+.2g} %']
        print('| ' + ' | '.join(cells) + ' |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
