r"""
Simplify expressions to a level within a time budget, in worker processes.

Levels (:data:`SIMPLIFY_LEVELS`): ``none`` is the expression expanded by symengine.
``fast`` (:func:`fast_simplify`) works on the expanded terms as trig polynomials
(:mod:`serialdyn_ros.core.trig`): it reduces :math:`\sin^2 x = 1 - \cos^2 x`, pairs terms back
into angle sums (:math:`\sin q_3 \cos q_4 + \cos q_3 \sin q_4 \to \sin(q_3 + q_4)`), retries
in bases of the angle sums that occur (so that :math:`\cos^2 q_5 + \cos^2 q_6 - 2\cos q_5
\cos q_6 \cos(q_5 + q_6) \to \sin^2(q_5 + q_6)`), also forms the Fourier series (products to
sums), keeps the shortest candidate and pulls out common factors.  ``full``
(:func:`full_simplify`) runs ``sympy.simplify`` on the ``fast`` form when it has at most
:data:`FULL_MAX_OPS` operations.

:class:`Simplifier` gives every entry a time budget in a worker process (two workers by
default, entries in parallel); when the budget runs out the less simplified form is kept
(and reported in :attr:`Simplifier.fallbacks`), so that printing never hangs.  A worker
sends the ``fast`` form as soon as it has it, then the ``full`` one.
"""

from __future__ import annotations

import math
import multiprocessing
import multiprocessing.connection
import os
import threading
import time
from typing import Dict, List, Optional, Sequence, Tuple

import symengine as se
import sympy

from .expressions import as_expression
from .symbolic import from_sympy, to_sympy
from .trig import (
    Expression, fourier_terms, product_candidates, split_trig_polynomial, term_cost,
    terms_expression)

SIMPLIFY_LEVELS = ('none', 'fast', 'full')
DEFAULT_TIMEOUT_S = 10.0
#: ``full`` runs sympy.simplify only on ``fast`` forms of at most this many operations.
FULL_MAX_OPS = 1500
#: Common factors are pulled out only of sums of at most this many terms.
FACTOR_MAX_TERMS = 200


def operation_count(expr: sympy.Expr) -> int:
    """Return sympy's operation count of ``expr`` (what ``full`` competes on)."""
    return int(sympy.count_ops(expr))


def fast_simplify(expr: Expression) -> sympy.Expr:
    """
    Return the ``fast`` form of ``expr`` (no time limit; see the module docstring).

    The candidates are the product forms (:func:`serialdyn_ros.core.trig.product_candidates`)
    and the Fourier form (:func:`serialdyn_ros.core.trig.fourier_terms`), each with common
    factors pulled out; the one with the fewest operations wins (a product form on ties).
    """
    expanded, angles, terms = split_trig_polynomial(expr)
    if not angles:
        return sympy.factor_terms(to_sympy(expanded))
    if terms is None:
        return to_sympy(expanded)
    candidates = product_candidates(angles, terms)
    series = fourier_terms(terms)
    candidates.append((term_cost(series), terms_expression(series, angles)))
    best = min(candidates, key=lambda c: c[0])[1]     # the first (a product form) on ties
    best = to_sympy(best)
    if len(sympy.Add.make_args(best)) > FACTOR_MAX_TERMS:
        return best
    return sympy.factor_terms(best)


def full_simplify(expr: Expression) -> sympy.Expr:
    """Return the ``full`` form: ``sympy.simplify`` of the ``fast`` form, if shorter."""
    fast = fast_simplify(expr)
    if operation_count(fast) > FULL_MAX_OPS:
        return fast
    full = sympy.simplify(fast)
    return full if operation_count(full) < operation_count(fast) else fast


def _worker_main(conn) -> None:
    """Serve simplification requests ``(level, expr)`` until the pipe closes."""
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        level, expr = message
        try:
            fast = fast_simplify(expr)
            conn.send(('fast', fast))
            if level == 'full':
                if operation_count(fast) > FULL_MAX_OPS:
                    conn.send(('skip', f'larger than {FULL_MAX_OPS} operations'))
                    continue
                full = sympy.simplify(fast)
                conn.send(('full', full if operation_count(full) < operation_count(fast) else fast))
        except Exception as error:  # noqa: B902 - report any failure, keep serving
            conn.send(('error', f'{type(error).__name__}: {error}'))


def _context():
    """Return the start method: fork (cheap) unless other threads run (then spawn)."""
    methods = multiprocessing.get_all_start_methods()
    if 'fork' in methods and threading.active_count() == 1:
        return multiprocessing.get_context('fork')
    return multiprocessing.get_context('spawn')


class _Worker:
    """One worker process and the request it is busy with."""

    def __init__(self) -> None:
        ctx = _context()
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child,), daemon=True,
                                   name='serialdyn-simplify')
        self.process.start()
        child.close()
        self.job: Optional[int] = None
        self.deadline = 0.0

    def stop(self, kill: bool = False) -> None:
        if not kill:
            try:
                self.conn.send(None)
            except (OSError, ValueError):
                kill = True
        self.conn.close()
        if not kill:
            self.process.join(timeout=1.0)
        if self.process.is_alive():
            self.process.kill()
        self.process.join()


def default_workers() -> int:
    """Return the number of worker processes used by default (at most 2)."""
    return max(1, min(2, os.cpu_count() or 1))


class Simplifier:
    """
    Simplify expressions in worker processes, each entry within ``timeout_s`` seconds.

    ``fallbacks`` records ``(label, level used, reason)`` for every entry that was kept less
    simplified than asked.  Use as a context manager (or call :meth:`close`).
    """

    def __init__(self, level: str = 'fast', timeout_s: float = DEFAULT_TIMEOUT_S,
                 workers: Optional[int] = None) -> None:
        """Check the arguments; the workers start at the first request."""
        if level not in SIMPLIFY_LEVELS:
            raise ValueError(f'simplify level must be one of {", ".join(SIMPLIFY_LEVELS)}, '
                             f'got {level!r}')
        if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) \
                or not math.isfinite(timeout_s) or timeout_s <= 0:
            raise ValueError(f'timeout must be a positive number of seconds, got {timeout_s!r}')
        self.level = level
        self.timeout_s = float(timeout_s)
        self.workers = default_workers() if workers is None else max(1, int(workers))
        self.fallbacks: List[Tuple[str, str, str]] = []
        self._pool: List[_Worker] = []

    def __enter__(self) -> 'Simplifier':
        """Return self."""
        return self

    def __exit__(self, *exc) -> None:
        """Stop the workers."""
        self.close()

    def close(self) -> None:
        """Stop the worker processes."""
        for worker in self._pool:
            worker.stop()
        self._pool = []

    def simplify(self, expr: Expression, label: str = '') -> sympy.Expr:
        """Return ``expr`` simplified to the level, or less if the budget runs out."""
        return self.simplify_all([(label, expr)])[0]

    def simplify_all(self, items: Sequence[Tuple[str, Expression]]) -> List[sympy.Expr]:
        """Return the simplified expressions of ``(label, expr)`` items, in order."""
        exprs = [from_sympy(e) if isinstance(e, sympy.Basic) else as_expression(e)
                 for _, e in items]
        results: List[Optional[sympy.Expr]] = [None] * len(items)
        best: Dict[int, Tuple[str, sympy.Expr]] = {}
        pending = []
        for index, expr in enumerate(exprs):
            if self.level == 'none' or not expr.free_symbols:
                results[index] = to_sympy(se.expand(expr))
            else:
                pending.append(index)
        pending.reverse()

        def finish(index: int, reason: Optional[str]) -> None:
            used, value = best.pop(index, ('none', None))
            if value is None:
                value = to_sympy(se.expand(exprs[index]))
            if reason is not None or used != self.level:
                self.fallbacks.append((items[index][0], used, reason or 'not reached'))
            results[index] = value

        while pending or any(w.job is not None for w in self._pool):
            for worker in list(self._pool):                # hand out work
                if worker.job is None and pending:
                    index = pending.pop()
                    try:
                        worker.conn.send((self.level, exprs[index]))
                    except (OSError, ValueError) as error:
                        self._pool.remove(worker)
                        worker.stop(kill=True)
                        finish(index, f'the worker stopped ({error})')
                        continue
                    worker.job, worker.deadline = index, time.monotonic() + self.timeout_s
            if pending and len(self._pool) < self.workers:
                self._pool.append(_Worker())
                continue
            busy = [w for w in self._pool if w.job is not None]
            if not busy:
                continue
            wait = max(0.0, min(w.deadline for w in busy) - time.monotonic())
            ready = multiprocessing.connection.wait([w.conn for w in busy], timeout=wait)
            for worker in busy:
                if worker.conn in ready:
                    try:
                        tag, value = worker.conn.recv()
                    except (EOFError, OSError) as error:
                        self._pool.remove(worker)
                        worker.stop(kill=True)
                        finish(worker.job, f'the worker stopped ({error or "EOF"})')
                        continue
                    if tag in ('error', 'skip'):
                        finish(worker.job, value)
                        worker.job = None
                        continue
                    best[worker.job] = (tag, value)
                    if tag == self.level:
                        finish(worker.job, None)
                        worker.job = None
                elif time.monotonic() >= worker.deadline:
                    self._pool.remove(worker)
                    worker.stop(kill=True)
                    finish(worker.job, f'over the {self.timeout_s:g} s budget')
        return results  # type: ignore[return-value]


def simplify_expr(expr: Expression, level: str = 'fast',
                  timeout_s: float = DEFAULT_TIMEOUT_S) -> sympy.Expr:
    """
    Return ``expr`` (symengine or sympy) simplified to ``level``, as a sympy expression.

    ``level`` is ``none``, ``fast`` or ``full`` (see the module docstring).  The work runs
    in a worker process and is abandoned after ``timeout_s`` seconds, keeping the less
    simplified form.
    """
    with Simplifier(level, timeout_s, workers=1) as simplifier:
        return simplifier.simplify(expr)
