"""
Run the benchmarks and update docs/BENCHMARKS.md (``serialdyn bench`` calls :func:`main`).

    python -m bench.run [--quick] [--output FILE] [--node]
    python -m bench.run --scale [--quick] [--output FILE]

``--node`` adds the node latency and demo benchmarks (need the built package,
scripts/setup).  ``--scale`` runs only the scale benchmark of issue 15
(:mod:`bench.bench_scale`: every system from 6 to 18 DOF, builds niced in a child with a
time limit, cached; an hour or more when nothing is cached).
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
    parser.add_argument('--scale', action='store_true',
                        help='run only bench_scale (issue 15: 6 to 18 DOF, long builds)')
    parser.add_argument('--timeout', default=None,
                        help='with --scale: seconds each system may take to build')
    args = parser.parse_args(argv)
    common = ['--quick'] if args.quick else []
    if args.output:
        common += ['--output', args.output]
    if args.scale:
        from bench import bench_scale
        extra = ['--timeout', args.timeout] if args.timeout else []
        return int(bench_scale.main(common + extra) or 0)
    status = 0
    node = (bench_node_latency, bench_demo) if args.node else ()
    for module in (bench_evaluate, bench_derive, bench_refusal) + node:
        print(f'== {module.__name__} ==', flush=True)
        status |= int(module.main(list(common)) or 0)
    return status


if __name__ == '__main__':
    sys.exit(main())
