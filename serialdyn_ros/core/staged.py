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
``stage(exprs)``    the expressions as named scalars ``s<k>`` (in order); with
                    ``outline=True`` they are computed by a ``noinline`` function of
                    their own into the workspace ``w`` (bounded compile time per
                    function, shared by every kernel)
``functions()``     the C definitions of the outlined stages (printed once)
``emit(outputs)``   C statements: the calls and inline stages the outputs depend on
                    (nothing else), then ``lvalue = expr;`` per output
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


class _Stage:
    """One stage: its (symbol, expression) items; outlined stages live in a function."""

    def __init__(self, items: List[Tuple[se.Basic, se.Basic]], function: str) -> None:
        self.items = items
        self.function = function            # '' for a stage printed inline
        self.symbols = {sym for sym, _ in items}


class Program:
    """Record named intermediate scalars and print them as straight-line C."""

    def __init__(self, names: Mapping[se.Basic, str], prefix: str = 'sd_stage') -> None:
        """Start with the input symbols ``names`` (symbol -> C text)."""
        self._inputs = dict(names)
        self._stages: List[_Stage] = []
        self._count = 0
        self._cnames: Dict[se.Basic, str] = {}
        self._workspace = 0                 # outlined results live in w[0 .. workspace)
        self._prefix = prefix
        self._owner: Dict[se.Basic, _Stage] = {}

    @property
    def workspace(self) -> int:
        """Return the number of doubles the outlined stages write (``w``)."""
        return self._workspace

    def stage(self, exprs: Sequence[se.Basic], outline: bool = False) -> List[se.Basic]:
        """
        Return the expressions as named scalars (numbers and symbols unchanged).

        An ``outline`` stage becomes a function of its own (``noinline``: each function
        stays small enough to compile in bounded time, can go to its own translation unit,
        and is shared by every kernel that needs it); outlined stages come first.
        """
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
                if outline:
                    self._cnames[found] = f'w[{self._workspace}]'
                    self._workspace += 1
                else:
                    self._cnames[found] = f's{self._count}'
                self._count += 1
                seen[expr] = found
                items.append((found, expr))
            out.append(found)
        if items:
            function = f'{self._prefix}{len(self._stages)}' if outline else ''
            stage = _Stage(items, function)
            if outline and any(not st.function for st in self._stages):
                raise ValueError('an outlined stage must not follow an inline stage')
            for sym, _ in items:
                self._owner[sym] = stage
            self._stages.append(stage)
        return out

    def matrix(self, m: se.DenseMatrix, outline: bool = False) -> se.DenseMatrix:
        """Return ``m`` with its entries staged (one stage)."""
        return self.matrices([m], outline)[0]

    def matrices(self, ms: Sequence[se.DenseMatrix],
                 outline: bool = False) -> List[se.DenseMatrix]:
        """Return the matrices with all their entries staged together (one stage)."""
        flat = [e for m in ms for row in m.tolist() for e in row]
        staged = self.stage(flat, outline)
        out, start = [], 0
        for m in ms:
            count = m.rows * m.cols
            out.append(se.Matrix(m.rows, m.cols, staged[start:start + count]))
            start += count
        return out

    def _lines(self, exprs: Sequence[se.Basic], lvalues: Sequence[str], printer: Printer,
               indent: str, temporary: List[int]) -> List[str]:
        """Return CSE'd C assignments ``lvalue = expr;`` (temporaries ``c<k>``)."""
        lines: List[str] = []
        if not exprs:
            return lines
        replacements, reduced = se.cse(list(exprs))
        for sym, value in replacements:
            name = f'c{temporary[0]}'
            temporary[0] += 1
            lines.append(f'{indent}const double {name} = {printer(value)};')
            printer.names[sym] = name
        for lvalue, value in zip(lvalues, reduced):
            lines.append(f'{indent}{lvalue} = {printer(value)};')
        return lines

    def prototypes(self) -> List[str]:
        """Return the C declarations of the outlined stages (each translation unit)."""
        return [f'void {stage.function}(const double *q, const double *qd, const double *p, '
                'double *w);' for stage in self._stages if stage.function]

    def functions(self) -> List[Tuple[str, str]]:
        """Return (name, C definition) of each outlined stage (external, ``noinline``)."""
        names = dict(self._inputs)
        names.update({sym: self._cnames[sym] for st in self._stages if st.function
                      for sym in st.symbols})
        out = []
        for stage in self._stages:
            if not stage.function:
                continue
            lines = [f'__attribute__((noinline)) void {stage.function}('
                     'const double *q, const double *qd, const double *p, double *w)\n{',
                     '    (void)q; (void)qd; (void)p;']
            lines += self._lines([e for _, e in stage.items],
                                 [self._cnames[sym] for sym, _ in stage.items],
                                 Printer(names), '    ', [0])
            lines.append('}\n')
            out.append((stage.function, '\n'.join(lines)))
        return out

    def _needed(self, outputs: Sequence[se.Basic]):
        """Return (the inline symbols needed by ``outputs``, the outlined stages needed)."""
        needed, stages = set(), set()
        frontier = [sym for e in outputs for sym in e.free_symbols]
        while frontier:
            sym = frontier.pop()
            stage = self._owner.get(sym)
            if stage is None:
                continue
            if stage.function:
                if stage.function not in stages:
                    stages.add(stage.function)
                    frontier += [x for _, e in stage.items for x in e.free_symbols]
            elif sym not in needed:
                needed.add(sym)
                frontier += list(dict(stage.items)[sym].free_symbols)
        return needed, stages

    def emit(self, outputs: Sequence[Tuple[str, se.Basic]], indent: str = '    ',
             qd: str = 'qd') -> List[str]:
        """
        Return the C statements that compute ``outputs`` (``lvalue = expr;`` each).

        Only the stages the outputs depend on are printed or called; ``qd`` is the C text
        passed as the outlined functions' velocity argument (``NULL`` where there is none).
        """
        final = [_basic(e) for _, e in outputs]
        needed, functions = self._needed(final)
        printer = Printer(dict(self._inputs))
        lines: List[str] = []
        if functions:
            lines.append(f'{indent}double w[{max(self._workspace, 1)}];')
        temporary = [0]
        for stage in self._stages:
            if stage.function:
                if stage.function in functions:
                    lines.append(f'{indent}{stage.function}(q, {qd}, p, w);')
                    printer.names.update({sym: self._cnames[sym] for sym in stage.symbols})
                continue
            items = [(sym, e) for sym, e in stage.items if sym in needed]
            lines += self._lines([e for _, e in items],
                                 [f'const double {self._cnames[sym]}' for sym, _ in items],
                                 printer, indent, temporary)
            printer.names.update({sym: self._cnames[sym] for sym, _ in items})
        lines += self._lines(final, [lvalue for lvalue, _ in outputs], printer, indent,
                             temporary)
        return lines
