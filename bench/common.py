"""
Share the benchmarks' plumbing: systems, timing, the machine, tables, docs/BENCHMARKS.md.

Timing rule: ours and the reference are measured in the same process, interleaved in
rounds (ours, reference, ours, reference, ...), and each side's figure is its best round
(the least disturbed by other load); the ratio is ours / reference.
"""

from __future__ import annotations

import os
from pathlib import Path
import platform
import re
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DOC = ROOT / 'docs' / 'BENCHMARKS.md'
CONFIG = ROOT / 'config'
FALLBACK_9DOF = ROOT / 'bench' / 'systems' / 'mobile_ur5_by_hand.yaml'


def load(name: str):
    """Return ``(system, path)`` for 'case51', 'case52' or 'ur5' (the 9-DOF system)."""
    from serialdyn_ros.core.description import load_system

    if name == 'case51':
        path = CONFIG / 'mobile_manipulator.yaml'
    elif name == 'case52':
        path = CONFIG / 'macro_micro.yaml'
    elif name == 'ur5':
        path = CONFIG / 'mobile_ur5.yaml'
        try:
            return load_system(str(path)), path
        except Exception:  # noqa: BLE001 -- the URDF import may not exist in this checkout
            path = FALLBACK_9DOF
    else:
        raise ValueError(f'unknown system {name!r}')
    return load_system(str(path)), path


LABELS = {'case51': 'case 5.1 (6 DOF)', 'case52': 'case 5.2 (6, flexible)',
          'ur5': 'mobile UR5 (9 DOF)'}


def machine() -> str:
    """Return the CPU model and the number of cores."""
    model = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as handle:
            for line in handle:
                if line.startswith('model name'):
                    model = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    return f'{model}, {os.cpu_count()} cores'


def best_of(rounds: int, *functions: Callable[[], float]) -> List[float]:
    """Run each function once to warm up, then ``rounds`` times interleaved; return minima."""
    for f in functions:
        f()
    best = [float('inf')] * len(functions)
    for _ in range(rounds):
        for k, f in enumerate(functions):
            best[k] = min(best[k], f())
    return best


def per_call(f: Callable[[], object], count: int) -> Callable[[], float]:
    """Return a timer: seconds per call of ``f`` over ``count`` calls."""
    def run() -> float:
        start = time.perf_counter()
        for _ in range(count):
            f()
        return (time.perf_counter() - start) / count
    return run


def fmt_time(seconds: float) -> str:
    """Format a duration with a sensible unit."""
    if seconds < 1e-3:
        return f'{seconds * 1e6:.2f} µs'
    if seconds < 1.0:
        return f'{seconds * 1e3:.1f} ms'
    return f'{seconds:.2f} s'


Row = Tuple[str, str, str, str, str]


def table(rows: Sequence[Row], header: Row = ('workload', 'ours', 'reference', 'ratio',
                                              'target')) -> str:
    """Return a Markdown table."""
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    lines = ['| ' + ' | '.join(str(h).ljust(w) for h, w in zip(header, widths)) + ' |',
             '|' + '|'.join('-' * (w + 2) for w in widths) + '|']
    for r in rows:
        lines.append('| ' + ' | '.join(str(c).ljust(w) for c, w in zip(r, widths)) + ' |')
    return '\n'.join(lines)


def section(name: str, title: str, body: str, command: str) -> str:
    """Return a docs section for one benchmark script."""
    stamp = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    return (f'<!-- bench:{name} begin -->\n## {title}\n\n'
            f'Machine: {machine()}; Python {platform.python_version()}; {stamp}.  \n'
            f'Reproduce: `{command}`\n\n{body}\n<!-- bench:{name} end -->\n')


HEADER = """# Benchmarks

Written by the scripts in `bench/` (each replaces its own section; `python -m bench.run`
runs evaluate, derive and refusal, `--node` adds node and demo).  Every figure is measured
side by side with its reference in one run on the machine named in the section,
interleaved in rounds, each side's best round kept; ratios are ours / reference unless the row says "faster".  Absolute
times are context only: the machine is shared (2 cores, other jobs running), so compare
ratios.  `--quick` runs the same code with few repetitions (the CI smoke test,
`test/test_bench_quick.py`, asserts no timing).

What is measured (`serialdyn_ros.core.evaluate`, backend `c`): the model is generated as C
(common subexpressions eliminated with symengine over M, G and the derivatives
D_i = dM/dq_i together; the Christoffel C is contracted from D and qd in the generated code,
never expanded symbolically), compiled with gcc (`-O2 -march=native` as three translation
units, two compilers at a time; the level actually used is in each build's report, and a
fallback below `-O2` is marked), the batch kernel with GCC vector types whose width follows
the machine it is built on (8 states per vector with AVX-512, 4 with AVX/AVX2, else 2: each
section's machine line and text say what was measured there) and glibc's vector sin/cos,
loaded with ctypes and cached on disk (`serialdyn_ros.core.cache`).

"""


def write_section(name: str, text: str, output: Optional[Path] = None) -> Path:
    """Replace (or append) section ``name`` in ``output`` (docs/BENCHMARKS.md by default)."""
    path = Path(output) if output else DOC
    path.parent.mkdir(parents=True, exist_ok=True)
    old = path.read_text(encoding='utf-8') if path.exists() else HEADER
    pattern = re.compile(rf'<!-- bench:{re.escape(name)} begin -->.*?'
                         rf'<!-- bench:{re.escape(name)} end -->\n', re.S)
    if pattern.search(old):
        new = pattern.sub(lambda _: text, old)
    else:
        new = old.rstrip('\n') + '\n\n' + text
    path.write_text(new, encoding='utf-8')
    return path


def add_common_arguments(parser) -> None:
    """Add ``--quick`` and ``--output`` to a benchmark's parser."""
    parser.add_argument('--quick', action='store_true',
                        help='few repetitions (CI smoke test); does not write the docs '
                             'unless --output is given')
    parser.add_argument('--output', default=None,
                        help='Markdown file to update (default docs/BENCHMARKS.md, '
                             'none in --quick mode)')


def output_path(args) -> Optional[Path]:
    """Return where to write, or None."""
    if args.output:
        return Path(args.output)
    return None if args.quick else DOC


def publish(args, name: str, title: str, body: str, command: str) -> Optional[Path]:
    """Write section ``name`` where ``args`` say (nothing in --quick mode without --output)."""
    output = output_path(args)
    if not output:
        return None
    return write_section(name, section(name, title, body,
                                       command + (' --quick' if args.quick else '')), output)


def status(met: bool) -> str:
    """Return 'met' or 'NOT met'."""
    return 'met' if met else 'NOT met'


def env_summary() -> Dict[str, str]:
    """Return environment variables that affect the numbers."""
    keys = ('OPENBLAS_CORETYPE', 'OMP_NUM_THREADS', 'CC')
    return {k: os.environ[k] for k in keys if k in os.environ}
