"""
Run the benchmarks and update docs/BENCHMARKS.md (``serialdyn bench`` calls :func:`main`).

    python -m bench.run [--quick] [--output FILE] [--node]

``--node`` adds the node latency and demo benchmarks (need the built package,
scripts/setup).
"""

from __future__ import annotations

import argparse
import os
import sys

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import (  # noqa: E402
    bench_demo, bench_derive, bench_evaluate, bench_node_latency, bench_refusal)


def main(argv=None) -> int:
    """Run every benchmark script with the same --quick/--output; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true')
    parser.add_argument('--output', default=None)
    parser.add_argument('--node', action='store_true',
                        help='also run bench_node_latency and bench_demo')
    args = parser.parse_args(argv)
    common = ['--quick'] if args.quick else []
    if args.output:
        common += ['--output', args.output]
    status = 0
    node = (bench_node_latency, bench_demo) if args.node else ()
    for module in (bench_evaluate, bench_derive, bench_refusal) + node:
        print(f'== {module.__name__} ==', flush=True)
        status |= int(module.main(list(common)) or 0)
    return status


if __name__ == '__main__':
    sys.exit(main())
