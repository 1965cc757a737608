r"""
Straight-line C programs built in stages: each stage's results become named scalars.

A numeric algorithm written with symengine matrices (products, sums, traces) swells when
its intermediate results are substituted into each other.  A :class:`Program` instead gives
every intermediate scalar a name: :meth:`Program.stage` takes expressions (of the inputs
and of earlier stages), returns one symbol per non-trivial expression and records it; a
number or a symbol passes through unchanged, so structural zeros fold away (``0 * x`` is
``0`` in symengine) and nothing is computed for them.  :meth:`Program.emit` prints the
stages in order as C, each with its own common subexpressions eliminated
(``symengine.cse``), then the outputs.

==================  =================================================================
Name                Meaning
==================  =================================================================
``names``           input symbol -> C text (``q[2]``, ``p[7]``), see
                    :func:`serialdyn_ros.core.codegen._fresh_inputs`
``stage(exprs)``    the expressions as named scalars ``s<k>`` (in order)
``emit(outputs)``   C statements: every stage, then ``lvalue = expr;`` per output
==================  =================================================================
"""

from __future__ import annotations

from typing import Dict, List, Mapping, Sequence, Tuple

import symengine as se

from .codegen import Printer


def _basic(expr) -> se.Basic:
    if isinstance(expr, se.Basic):
        return expr
    return se.Integer(expr) if isinstance(expr, int) else se.RealDouble(float(expr))


def _trivial(expr: se.Basic) -> bool:
    return expr.is_Number or expr.is_Symbol


class Program:
    """Record named intermediate scalars and print them as straight-line C."""

    def __init__(self, names: Mapping[se.Basic, str]) -> None:
        """Start with the input symbols ``names`` (symbol -> C text)."""
        self._inputs = dict(names)
        self._stages: List[List[Tuple[se.Basic, se.Basic]]] = []
        self._count = 0
        self._cnames: Dict[se.Basic, str] = {}

    def stage(self, exprs: Sequence[se.Basic]) -> List[se.Basic]:
        """Return the expressions as named scalars (numbers and symbols unchanged)."""
        items: List[Tuple[se.Basic, se.Basic]] = []
        seen: Dict[se.Basic, se.Basic] = {}
        out = []
        for expr in exprs:
            expr = _basic(expr)
            if _trivial(expr):
                out.append(expr)
                continue
            found = seen.get(expr)
            if found is None:
                found = se.Dummy(f's{self._count}')
                self._cnames[found] = f's{self._count}'
                self._count += 1
                seen[expr] = found
                items.append((found, expr))
            out.append(found)
        if items:
            self._stages.append(items)
        return out

    def matrix(self, m: se.DenseMatrix) -> se.DenseMatrix:
        """Return ``m`` with its entries staged (one stage)."""
        return self.matrices([m])[0]

    def matrices(self, ms: Sequence[se.DenseMatrix]) -> List[se.DenseMatrix]:
        """Return the matrices with all their entries staged together (one stage)."""
        flat = [e for m in ms for row in m.tolist() for e in row]
        staged = self.stage(flat)
        out, start = [], 0
        for m in ms:
            count = m.rows * m.cols
            out.append(se.Matrix(m.rows, m.cols, staged[start:start + count]))
            start += count
        return out

    def emit(self, outputs: Sequence[Tuple[str, se.Basic]], vector: bool = False,
             indent: str = '    ') -> List[str]:
        """Return the C statements of every stage, then ``lvalue = expr;`` per output."""
        real = 'vd' if vector else 'double'
        widen = 'ZV + ' if vector else ''
        printer = Printer(self._inputs, vector)
        lines: List[str] = []
        temporary = 0
        groups = [(items, None) for items in self._stages] + [(None, outputs)]
        for items, final in groups:
            exprs = [e for _, e in items] if items is not None else [
                _basic(e) for _, e in final]
            if not exprs:
                continue
            replacements, reduced = se.cse(exprs)
            for sym, value in replacements:
                name = f'c{temporary}'
                temporary += 1
                lines.append(f'{indent}const {real} {name} = {widen}{printer(value)};')
                printer.names[sym] = name
            if items is not None:
                for (sym, _), value in zip(items, reduced):
                    cname = self._cnames[sym]
                    lines.append(f'{indent}const {real} {cname} = {widen}{printer(value)};')
                    printer.names[sym] = cname
            else:
                for (lvalue, _), value in zip(final, reduced):
                    lines.append(f'{indent}{lvalue} = {widen}{printer(value)};')
        return lines
