"""
Benchmark how fast hostile descriptions are refused, next to loading a normal one.

The tests (test/test_description.py, test/test_expressions.py) check that each is refused
and by which limit; the time it takes is measured here, same process, interleaved, best of
R rounds (:func:`bench.common.best_of`):

- a YAML alias bomb (10**10 nodes once expanded) through ``load_system``: refused by the
  loader's node count;
- a text one byte over ``MAX_DOCUMENT_BYTES`` through ``read_document``, and the same as a
  file through ``load_system``: refused by size before parsing;
- four exponent bombs (``9**9**9``, ...) through ``parse_scalar``: refused by the exponent
  limits before the power is computed.

The reference is ``load_system`` of ``config/mobile_manipulator.yaml`` read from memory (a
normal description: YAML, validation, expressions).  The targets are the limits the tests
used to assert (1 s, 0.5 s for the four exponent bombs).

    python bench/bench_refusal.py            # updates docs/BENCHMARKS.md
    python bench/bench_refusal.py --quick    # smoke test, prints the table only
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

COMMAND = 'python bench/bench_refusal.py'
EXPONENT_BOMBS = ('9**9**9', '9**9**9**9', '((2**16)**16)**16', '(9**16)**16**16')


def alias_bomb(levels: int = 10) -> str:
    """Return a YAML billion-laughs document: ``10**levels`` nodes once expanded."""
    lines = ['a0: &a0 [x, x, x, x, x, x, x, x, x, x]']
    for k in range(1, levels):
        refs = ', '.join([f'*a{k - 1}'] * 10)
        lines.append(f'a{k}: &a{k} [{refs}]')
    return '\n'.join(lines) + '\n'


def refusal_timer(call, reason: str):
    """Return a timer of ``call()``, which must raise DescriptionError with ``reason``."""
    from serialdyn_ros.core.description import DescriptionError

    def run() -> float:
        start = time.perf_counter()
        try:
            call()
        except DescriptionError as error:
            seconds = time.perf_counter() - start
            if reason not in str(error):
                raise AssertionError(f'refused for another reason: {error}') from None
            return seconds
        raise AssertionError('not refused')
    return run


def rows(rounds: int, folder: str):
    """Return the table rows (the oversize file is written to ``folder``)."""
    from serialdyn_ros.core.description import load_system, MAX_DOCUMENT_BYTES, read_document
    from serialdyn_ros.core.expressions import parse_scalar

    normal_text = (common.CONFIG / 'mobile_manipulator.yaml').read_text()
    oversize = 'a: 1\n' + '#' * MAX_DOCUMENT_BYTES
    oversize_file = os.path.join(folder, 'oversize.yaml')
    with open(oversize_file, 'w', encoding='utf-8') as handle:
        handle.write(oversize)
    bomb = alias_bomb()

    def normal() -> float:
        start = time.perf_counter()
        load_system(normal_text)
        return time.perf_counter() - start

    def all_exponents() -> float:
        from serialdyn_ros.core.description import DescriptionError
        start = time.perf_counter()
        for text in EXPONENT_BOMBS:
            try:
                parse_scalar(text, {'a'}, 'value')
            except DescriptionError as error:
                if 'exponent' not in str(error):
                    raise
            else:
                raise AssertionError(f'{text} not refused')
        return time.perf_counter() - start

    cases = [
        ('a YAML alias bomb (10**10 nodes) through load_system',
         refusal_timer(lambda: load_system(bomb), 'more than 100000 nodes'), 1.0),
        (f'a text of {MAX_DOCUMENT_BYTES + 5} bytes through read_document',
         refusal_timer(lambda: read_document(oversize), 'larger than'), 1.0),
        (f'a file of {MAX_DOCUMENT_BYTES + 5} bytes through load_system',
         refusal_timer(lambda: load_system(oversize_file), 'larger than'), 1.0),
        (f'{len(EXPONENT_BOMBS)} exponent bombs ({", ".join(EXPONENT_BOMBS)}) through '
         'parse_scalar', all_exponents, 0.5),
    ]
    figures = common.best_of(rounds, normal, *(timer for _, timer, _ in cases))
    reference, ours = figures[0], figures[1:]
    result = []
    for (label, _, target), seconds in zip(cases, ours):
        result.append((f'refusing {label}', common.fmt_time(seconds),
                       f'normal description {common.fmt_time(reference)}',
                       f'{seconds / reference:.3g}',
                       f'≤ {target:g} s: {common.status(seconds <= target)}'))
    return result


def main(argv=None) -> int:
    """Run the benchmark, print the table and update the docs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    args = parser.parse_args(argv)
    rounds = 2 if args.quick else 7
    with tempfile.TemporaryDirectory(prefix='serialdyn-bench-refusal-') as folder:
        text = common.table(rows(rounds, folder))
    print(text)
    body = (f'{text}\n\nEach refusal is checked for its reason (the node count, the size, '
            'the exponent limit) on every round.  The reference loads '
            '`config/mobile_manipulator.yaml` from memory (YAML, validation, expressions).')
    common.publish(args, 'refusal', 'Refusing hostile descriptions', body, COMMAND)
    return 0


if __name__ == '__main__':
    sys.exit(main())
