r"""
Build the constant damping matrix ``D``: structural damping of modes, viscous joint friction.

The equations of motion with damping are

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + D\,\dot q + K q + G(q) = B \tau ,

and the power balance is :math:`\dot E = \dot q^T (B\tau - D\dot q)` with
:math:`E = T + V_g + V_e`.  ``D`` is constant and diagonal:

* modal coordinate :math:`k` of a flexible link with damping ratio :math:`\zeta_k`
  (``flexible: damping_ratio``) gets modal viscous damping

  .. math::

      D_{kk} = 2\,\zeta_k\,\omega_k\,M_{kk}, \qquad
      \omega_k^2 = K_{kk} / M_{kk},

  with :math:`M_{kk} = \rho A\,\ell \int_0^1 \phi_k^2\,d\xi` and
  :math:`K_{kk} = (EI/\ell^3) \int_0^1 \phi_k''^2\,d\xi` the link's *own* clamped modal mass
  and stiffness (the beam alone, joint held, no payload), so
  :math:`D_{kk} = 2\zeta_k\sqrt{K_{kk} M_{kk}}`: a ratio of 0.005 is 0.5 % of critical
  damping of the clamped beam's mode (a payload lowers the frequency, so the ratio seen in
  the coupled system is somewhat smaller);
* joint coordinate :math:`j` with ``friction: {viscous: b}`` gets :math:`D_{jj} = b`
  (N s/m or N m s/rad).

==================  ==========  ========================================================
Symbol              Shape       Meaning
==================  ==========  ========================================================
``D``               N x N       damping matrix, model coordinate order
``zeta_k``          scalar      damping ratio of mode k (``damping_ratio``)
``M_kk``, ``K_kk``  scalar      the link's own modal mass and stiffness
``b``               scalar      viscous friction of a joint
==================  ==========  ========================================================

``D`` is built from the description alone (no derivation), so a model loaded from the cache
has it too: :func:`damping_expressions` gives it symbolically (the beam integrals as their
exact values, parameters as symbols) and :func:`damping_matrix` numerically.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Sequence

import numpy as np
import symengine as se

from .clamped_mass import tip_loads
from .description import FlexibleLink, System
from .expressions import as_expression, evaluate
from .modes import beam_constants


def damping_expressions(system: System, coordinates: Sequence[str]) -> se.DenseMatrix:
    """Return ``D`` (N x N, ``coordinates`` order) as expressions of the parameters."""
    index = {name: k for k, name in enumerate(coordinates)}
    n = len(coordinates)
    D = se.zeros(n, n)
    loads = None
    for arm in (system.large_arm, system.small_arm):
        for joint in arm.joints:
            if not joint.is_fixed and joint.name in index:
                i = index[joint.name]
                D[i, i] = as_expression(joint.viscous_friction)
            link = joint.link
            if not isinstance(link, FlexibleLink):
                continue
            consts = None
            for k, name in enumerate(link.mode_names):
                zeta = as_expression(link.damping_ratio[k]) if k < len(link.damping_ratio) \
                    else se.Integer(0)
                if zeta == 0 or name not in index:
                    continue
                if consts is None:
                    # The clamped blocks only: a clamped_mass link needs its tip load, and
                    # the foreshortening integrals are not needed here.
                    loads = tip_loads(system) if loads is None else loads
                    consts = beam_constants(dataclasses.replace(link, geometric_stiffening=False),
                                            loads.get(link.name))
                mass = (link.mass_per_length * link.length
                        * consts.mass[k, k].subs(consts.values))
                stiffness = (link.flexural_rigidity / link.length ** 3
                             * consts.stiffness[k, k].subs(consts.values))
                i = index[name]
                D[i, i] = 2 * zeta * se.sqrt(stiffness * mass)
    return D


def damping_matrix(system: System, coordinates: Sequence[str],
                   values: Mapping[str, float]) -> np.ndarray:
    """Return ``D`` (N x N) at the parameter ``values``; refuse a negative entry."""
    D = damping_expressions(system, coordinates)
    n = len(coordinates)
    out = np.zeros((n, n))
    for i in range(n):
        if D[i, i] != 0:
            out[i, i] = evaluate(D[i, i], values, f'damping of {coordinates[i]}')
    if np.any(np.diag(out) < 0.0):
        bad = [c for c, v in zip(coordinates, np.diag(out)) if v < 0.0]
        raise ValueError(f'negative damping (damping_ratio or friction) on {", ".join(bad)}')
    return out
