r"""
Provide the symbolic helpers shared by the derivation routes.

==================  ========  ====================================================
Symbol              Shape     Meaning
==================  ========  ====================================================
``M``               N x N     inertia matrix
``q``, ``qd``       N         coordinates and their velocities
``C``               N x N     Christoffel-form Coriolis matrix (so that
                              :math:`\dot M - 2C` is skew-symmetric)
==================  ========  ====================================================

.. math::

    C_{kj} = \sum_i \tfrac12 \left(\frac{\partial M_{kj}}{\partial q_i}
             + \frac{\partial M_{ki}}{\partial q_j}
             - \frac{\partial M_{ij}}{\partial q_k}\right) \dot q_i

The paper's eq. (23) drops the middle term: it gives the same :math:`C \dot q` but not a
skew-symmetric :math:`\dot M - 2C`.
"""

from __future__ import annotations

from typing import Any, List, Sequence

import symengine as se
from symengine.lib.symengine_wrapper import sympy2symengine
import sympy


def symmetric_derivatives(M: se.DenseMatrix,
                          q: Sequence[se.Symbol]) -> List[se.DenseMatrix]:
    """Return ``[dM/dq_i]`` of a symmetric ``M``, differentiating the upper triangle only."""
    n = M.rows
    out = []
    for x in q:
        D = se.zeros(n, n)
        for r in range(n):
            for c in range(r, n):
                if M[r, c] != 0:
                    D[r, c] = D[c, r] = M[r, c].diff(x)
        out.append(D)
    return out


def christoffel_from_derivatives(dM: Sequence[Any], qd: Sequence[se.Symbol]) -> se.DenseMatrix:
    """
    Return the Christoffel-form Coriolis matrix from the derivatives ``dM[i] = dM/dq_i``.

    Each ``dM[i]`` is a matrix or its nested list of rows.
    """
    n = len(qd)
    d = [D if isinstance(D, list) else D.tolist() for D in dM]
    half = se.Rational(1, 2)
    rows = []
    for k in range(n):
        row = []
        for j in range(n):
            terms = [(d[i][k][j] + d[j][k][i] - d[k][i][j]) * qd[i] for i in range(n)]
            row.append(half * se.Add(*terms))
        rows.append(row)
    return se.Matrix(rows)


def christoffel(M: se.DenseMatrix, q: Sequence[se.Symbol],
                qd: Sequence[se.Symbol]) -> se.DenseMatrix:
    """Return the Coriolis matrix of ``M`` built from Christoffel symbols of the first kind."""
    return christoffel_from_derivatives(symmetric_derivatives(M, q), qd)


def block_diagonal(*blocks: se.DenseMatrix) -> se.DenseMatrix:
    """Return the block-diagonal matrix of the given blocks."""
    cols = sum(b.cols for b in blocks)
    zero = se.Integer(0)
    rows: List[List[se.Basic]] = []
    c0 = 0
    for b in blocks:
        left, right = [zero] * c0, [zero] * (cols - c0 - b.cols)
        rows += [left + row + right for row in b.tolist()]
        c0 += b.cols
    return se.Matrix(rows) if rows else se.zeros(0, cols)


def to_sympy(expr: se.Basic) -> sympy.Expr:
    """Convert a symengine expression into sympy (object conversion, no text)."""
    return expr._sympy_() if hasattr(expr, '_sympy_') else sympy.Integer(expr)


def from_sympy(expr: sympy.Expr) -> se.Basic:
    """Convert a sympy expression into symengine (object conversion, no text)."""
    return sympy2symengine(expr)


def is_zero_matrix(M: se.DenseMatrix) -> bool:
    """Return True if every entry of ``M`` is exactly zero."""
    return all(M[r, c] == 0 for r in range(M.rows) for c in range(M.cols))


def flatten(M: se.DenseMatrix) -> List[se.Basic]:
    """Return the entries of ``M`` in row-major order."""
    return [M[r, c] for r in range(M.rows) for c in range(M.cols)]
