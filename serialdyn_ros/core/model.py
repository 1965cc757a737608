r"""
Hold the closed-form model of a coupled system, whichever route derived it.

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + D \dot q + K q + G(q) = B \tau

==================  ==========  ======================================================
Symbol              Shape       Meaning
==================  ==========  ======================================================
``q``, ``qd``       N           large joints, large modes, small joints, small modes
``M``               N x N       :math:`[[M_L + M_{L/S}, M_{cp}], [M_{cp}^T, M_S]]`, eq. (36)
``C``               N x N       Christoffel-form Coriolis matrix, eqs. (39)-(47)
``K``               N x N       modal stiffness (large-arm modes only, eq. 24)
``G``               N           gravity forces, in terms of ``gravity_x/y/z``
``B``               N x n_j     input matrix (zero rows for clamped modes), eq. (48)
``blocks``          -           ``M_L`` (nL x nL), ``M_LS`` (nL x nL), ``M_cp`` (nL x nS),
                                ``M_S`` (nS x nS)
==================  ==========  ======================================================

``constants`` are the beam-mode integrals (symbols such as ``ralf_link1_tip1``) with their
values as expressions of the parameters; ``gravity`` is the system's gravity vector as
expressions of the parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Optional, Tuple

import symengine as se

from .arm import GRAVITY
from .damping import damping_expressions
from .derived import DerivedTerms
from .description import System
from .expressions import symbol
from .symbolic import christoffel


@dataclass(frozen=True)
class SystemModel:
    """Hold the symbolic model of two serially connected arms."""

    system: System
    method: str
    coordinates: Tuple[str, ...]
    actuated: Tuple[str, ...]
    large_coordinates: Tuple[str, ...]
    q: Tuple[se.Symbol, ...]
    qd: Tuple[se.Symbol, ...]
    M: se.DenseMatrix
    K: se.DenseMatrix
    G: se.DenseMatrix
    B: se.DenseMatrix
    gravity_potential: se.Basic
    blocks: Mapping[str, se.DenseMatrix]
    constants: Mapping[se.Symbol, se.Basic]
    coriolis_builder: Optional[Callable[[], se.DenseMatrix]] = field(
        default=None, compare=False, repr=False)
    derived: DerivedTerms = field(default_factory=DerivedTerms, compare=False, repr=False)

    @property
    def size(self) -> int:
        """Return the number of coordinates N."""
        return len(self.coordinates)

    @property
    def gravity(self) -> Tuple[se.Basic, ...]:
        """Return the gravity vector as expressions of the parameters."""
        return tuple(self.system.gravity)

    @property
    def gravity_symbols(self) -> Tuple[se.Symbol, ...]:
        """Return the symbols that stand for the gravity components in ``G``."""
        return GRAVITY

    @property
    def parameter_names(self) -> Tuple[str, ...]:
        """Return the system's parameter names, sorted."""
        return tuple(sorted(self.system.parameters))

    def coriolis(self) -> se.DenseMatrix:
        """Return ``C(q, qd)`` (computed once, then kept)."""
        if self.coriolis_builder is not None:
            return self.derived.get('coriolis', self.coriolis_builder)
        return self.derived.get('coriolis', lambda: christoffel(self.M, self.q, self.qd))

    @property
    def D(self) -> se.DenseMatrix:
        """Return the constant damping matrix ``D`` (computed once, then kept)."""
        return self.derived.get('damping',
                                lambda: damping_expressions(self.system, self.coordinates))

    def elastic_potential(self) -> se.Basic:
        """Return ``q^T K q / 2``."""
        qv = se.Matrix(list(self.q))
        return (qv.T * self.K * qv)[0, 0] / 2

    def kinetic_energy(self) -> se.Basic:
        """Return ``qd^T M qd / 2``."""
        v = se.Matrix(list(self.qd))
        return (v.T * self.M * v)[0, 0] / 2

    def with_gravity(self, expr: se.Basic, gravity: Optional[Tuple] = None) -> se.Basic:
        """Return ``expr`` with the gravity symbols replaced by the system's gravity."""
        g = self.gravity if gravity is None else gravity
        return expr.subs({s: v for s, v in zip(GRAVITY, g)})

    def coordinate_symbol(self, name: str) -> se.Symbol:
        """Return the symbol of the coordinate ``name``."""
        return symbol(name)
