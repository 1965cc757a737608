r"""
Compile generated C with the system compiler, in bounded time, and say how it was built.

==========================  ==========================================================
Name                        Meaning
==========================  ==========================================================
``OPTIMISATION``            the requested level (``-O2``)
``LADDER``                  the levels tried in turn, each for :data:`COMPILE_TIMEOUT`
``FALLBACK_OPTIMISATION``   the last level of the ladder (``-O0``)
``TUNING_FLAGS``            target flags (``-march=native``: the code follows the CPU)
``ALLOCATOR_FLAGS``         GCC's register allocator bounded (dropped if refused)
``COMPILE_TIMEOUT``         seconds of wall time for one level's compile commands (120)
``JOBS``                    compiler processes at once (2)
:class:`CompileResult`      path, level and flags used, and a note when degraded
==========================  ==========================================================

A source is compiled as separate translation units (:data:`~serialdyn_ros.core.codegen.PARTS`:
the small kernels, the SIMD batch kernel, the per-state terms kernel), :data:`JOBS` at a
time, each in its own process group (killed on timeout or interruption), and linked into
one shared library.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
import shutil
import signal
import subprocess
import tempfile
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

from .codegen import CodegenError, PARTS

OPTIMISATION = '-O2'
#: the levels tried in turn when one exceeds :data:`COMPILE_TIMEOUT` (see docs/BENCHMARKS.md)
LADDER = ('-O2', '-O0')
FALLBACK_OPTIMISATION = LADDER[-1]
#: every level below OPTIMISATION whose entry a look-up serves (with its note)
DEGRADED_LEVELS = ('-O1', '-O0')
COMPILE_FLAGS = (OPTIMISATION, '-fPIC', '-fno-math-errno')
LINK_FLAGS = ('-shared', '-fPIC')
TUNING_FLAGS = ('-march=native', '-pthread')
#: GCC: bound the reload pseudos LRA considers at once.  Its hard-register assignment took
#: 55 % of -O2 on the 18-DOF recursive kernels (-ftime-report).  With the recursive route's
#: outputs stored early (backends/recursive.py), the two terms units of UR10 + UR5 + UR5
#: take 9.5 s of compiler CPU instead of 12.9 s (best of 3 at load 3-4; either change
#: alone gains nothing), the whole build 15.0-15.4 s instead of 16.2-17.9 s
ALLOCATOR_FLAGS = ('--param=lra-max-considered-reload-pseudos=10',)
COMPILE_TIMEOUT = 120.0
#: compiler processes run at once (the translation units of one source)
JOBS = 2
POLL = 0.02          # s between checks of the running compilers


def find_compiler() -> Optional[str]:
    """Return the path of a C compiler (``$CC``, ``cc``, ``gcc``, ``clang``), or None."""
    candidates = [os.environ.get('CC', ''), 'cc', 'gcc', 'clang']
    for name in candidates:
        if name:
            path = shutil.which(name)
            if path:
                return path
    return None


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except OSError:
        pass
    proc.wait()


def _run_compilers(cmds: Sequence[List[str]], compiler: str,
                   jobs: int = 0) -> List[Tuple[int, str]]:
    """
    Run compiler commands, at most ``jobs`` (default :data:`JOBS`) at a time.

    Each runs in its own process group, its messages in a temporary file.  Return
    (returncode, messages) of each, in order; kill every group and raise
    :class:`CodegenError` when they do not all finish within :data:`COMPILE_TIMEOUT` (any
    other interruption kills them too and propagates).
    """
    jobs = max(int(jobs or JOBS), 1)
    waiting = list(range(len(cmds)))
    running: Dict[int, Tuple[subprocess.Popen, Any]] = {}
    results: Dict[int, Tuple[int, str]] = {}
    deadline = time.monotonic() + COMPILE_TIMEOUT
    try:
        while waiting or running:
            while waiting and len(running) < jobs:
                index = waiting.pop(0)
                log = tempfile.TemporaryFile(mode='w+')
                try:
                    proc = subprocess.Popen(cmds[index], stdout=log, stderr=log, text=True,
                                            start_new_session=True)
                except OSError as exc:
                    log.close()
                    raise CodegenError(f'compiler {compiler} failed: {exc}') from exc
                running[index] = (proc, log)
            for index, (proc, log) in list(running.items()):
                if proc.poll() is not None:
                    log.seek(0)
                    results[index] = (proc.returncode, log.read())
                    log.close()
                    del running[index]
            if not running:
                continue
            if time.monotonic() >= deadline:
                raise CodegenError(f'compiler {compiler} did not finish within '
                                   f'{COMPILE_TIMEOUT:.0f} s')
            time.sleep(min(POLL, max(deadline - time.monotonic(), 0.0)))
    except BaseException:
        for proc, log in running.values():
            _kill_group(proc)
            log.close()
        raise
    return [results[k] for k in range(len(cmds))]


@dataclass(frozen=True)
class CompileResult:
    """Say what :func:`compile_source` built: where, at which level, with which flags."""

    path: str
    optimisation: str
    flags: Tuple[str, ...]
    note: str = ''

    @property
    def degraded(self) -> bool:
        """Return True when the library was built below the requested level or flags."""
        return bool(self.note)


def compile_source(text: str, target: str, compiler: Optional[str] = None,
                   levels: Sequence[str] = (), parts: Sequence[int] = PARTS) -> CompileResult:
    """
    Compile C ``text`` into the shared library ``target``; say how in a :class:`CompileResult`.

    The translation units of the source (``-DSD_PART=k`` for ``k`` in ``parts``, see
    :data:`~serialdyn_ros.core.codegen.PARTS`; ``(0,)`` is the whole source as one unit)
    are compiled :data:`JOBS` at a time and linked.  Flags that the compiler refuses are
    dropped one set at a time; when a level of ``levels`` (default :data:`LADDER`) takes
    longer than :data:`COMPILE_TIMEOUT`, the next one is used.  Either is reported in the
    result's ``note`` (empty when the first level and :data:`TUNING_FLAGS` were used).
    """
    compiler = compiler or find_compiler()
    if compiler is None:
        raise CodegenError('no C compiler found (set $CC, or install gcc)')
    levels = tuple(levels) or LADDER
    directory = os.path.dirname(os.path.abspath(target))
    notes: List[str] = []
    with tempfile.TemporaryDirectory(prefix='serialdyn-cc-', dir=directory) as tmp:
        src = os.path.join(tmp, 'model.c')
        lib = os.path.join(tmp, 'model.so')
        with open(src, 'w', encoding='utf-8') as handle:
            handle.write(text)
        errors: List[str] = []
        attempts = [(TUNING_FLAGS + ALLOCATOR_FLAGS + ('-DSD_LIBMVEC',), ('-lmvec',)),
                    (TUNING_FLAGS + ('-DSD_LIBMVEC',), ('-lmvec',)), (TUNING_FLAGS, ()),
                    (('-pthread',), ()), ((), ())]
        rung = 0
        for extra, libs in attempts:
            objects = [os.path.join(tmp, f'part{k}.o') for k in parts]
            while True:
                cmds = [[compiler, levels[rung], *COMPILE_FLAGS[1:], *extra, f'-DSD_PART={k}',
                         '-c', '-o', obj, src] for k, obj in zip(parts, objects)]
                try:
                    results = _run_compilers(cmds, compiler)
                    break
                except CodegenError as exc:
                    if rung + 1 == len(levels):
                        raise
                    # The optimiser took too long: the next level compiles faster.
                    errors.append(str(exc))
                    notes.append(f'built at {levels[rung + 1]} because {levels[rung]} '
                                 f'exceeded {COMPILE_TIMEOUT:.0f} s')
                    rung += 1
            failed = [(cmd, err) for cmd, (rc, err) in zip(cmds, results) if rc != 0]
            if not failed:
                link = [compiler, *LINK_FLAGS, *extra, '-o', lib, *objects, *libs, '-lm']
                (rc, err), = _run_compilers([link], compiler)
                if rc == 0:
                    break
                failed = [(link, err)]
            errors += [f'{" ".join(cmd[1:])}: {err.strip()[-1000:]}' for cmd, err in failed]
        else:
            raise CodegenError(f'compiler {compiler} failed: ' + ' | '.join(errors))
        os.replace(lib, target)
    flags = tuple(f for f in extra if not f.startswith('-D'))
    if not set(TUNING_FLAGS) <= set(flags):
        notes.append(f'the compiler refused {" ".join(TUNING_FLAGS)}; built with '
                     f'{" ".join(flags) or "no tuning flags"}')
    return CompileResult(target, levels[rung], flags, '; '.join(notes))
