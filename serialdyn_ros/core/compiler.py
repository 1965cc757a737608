r"""
Compile generated C with the system compiler, in bounded time, and say how it was built.

==========================  ==========================================================
Name                        Meaning
==========================  ==========================================================
``OPTIMISATION``            the requested level (``-O2``)
``FALLBACK_OPTIMISATION``   used when ``-O2`` exceeds :data:`COMPILE_TIMEOUT` (``-O0``)
``TUNING_FLAGS``            target flags (``-march=native``: the code follows the CPU)
``COMPILE_TIMEOUT``         seconds of wall time for the compile commands (120)
:class:`CompileResult`      path, level and flags used, and a note when degraded
==========================  ==========================================================

The two parts of a source (per-state kernels, SIMD batch kernel) compile at the same time,
each in its own process group (killed on timeout or interruption).
"""

from __future__ import annotations

from dataclasses import dataclass
import os
import shutil
import signal
import subprocess
import tempfile
import time
from typing import List, Optional, Sequence, Tuple

from .codegen import CodegenError

OPTIMISATION = '-O2'
FALLBACK_OPTIMISATION = '-O0'
COMPILE_FLAGS = (OPTIMISATION, '-fPIC', '-fno-math-errno')
LINK_FLAGS = ('-shared', '-fPIC')
TUNING_FLAGS = ('-march=native', '-pthread')
COMPILE_TIMEOUT = 120.0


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
    proc.communicate()


def _run_compilers(cmds: Sequence[List[str]], compiler: str) -> List[Tuple[int, str]]:
    """
    Run compiler commands at the same time, each in its own process group.

    Return (returncode, stderr) of each; kill every group and raise :class:`CodegenError`
    when they do not finish within :data:`COMPILE_TIMEOUT` (any other interruption kills
    them too and propagates).
    """
    procs: List[subprocess.Popen] = []
    try:
        for cmd in cmds:
            procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                          text=True, start_new_session=True))
    except OSError as exc:
        for proc in procs:
            _kill_group(proc)
        raise CodegenError(f'compiler {compiler} failed: {exc}') from exc
    results = []
    deadline = time.monotonic() + COMPILE_TIMEOUT
    try:
        for proc in procs:
            _, stderr = proc.communicate(timeout=max(deadline - time.monotonic(), 0.1))
            results.append((proc.returncode, stderr))
    except subprocess.TimeoutExpired:
        for proc in procs:
            _kill_group(proc)
        raise CodegenError(f'compiler {compiler} did not finish within '
                           f'{COMPILE_TIMEOUT:.0f} s') from None
    except BaseException:
        for proc in procs:
            _kill_group(proc)
        raise
    return results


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


def compile_source(text: str, target: str, compiler: Optional[str] = None) -> CompileResult:
    """
    Compile C ``text`` into the shared library ``target``; say how in a :class:`CompileResult`.

    The two parts of the source (per-state kernels, SIMD batch kernel) are compiled at the
    same time and linked.  Flags that the compiler refuses are dropped one set at a time;
    when optimising takes longer than :data:`COMPILE_TIMEOUT`, ``-O0`` is used instead.
    Either is reported in the result's ``note`` (empty when the requested level
    :data:`OPTIMISATION` and :data:`TUNING_FLAGS` were used).
    """
    compiler = compiler or find_compiler()
    if compiler is None:
        raise CodegenError('no C compiler found (set $CC, or install gcc)')
    directory = os.path.dirname(os.path.abspath(target))
    notes: List[str] = []
    with tempfile.TemporaryDirectory(prefix='serialdyn-cc-', dir=directory) as tmp:
        src = os.path.join(tmp, 'model.c')
        lib = os.path.join(tmp, 'model.so')
        with open(src, 'w', encoding='utf-8') as handle:
            handle.write(text)
        errors: List[str] = []
        attempts = [(TUNING_FLAGS + ('-DSD_LIBMVEC',), ('-lmvec',)), (TUNING_FLAGS, ()),
                    (('-pthread',), ()), ((), ())]
        level = OPTIMISATION
        for extra, libs in attempts:
            objects = [os.path.join(tmp, f'part{k}.o') for k in (1, 2)]
            while True:
                cmds = [[compiler, level, *COMPILE_FLAGS[1:], *extra, f'-DSD_PART={k}', '-c',
                         '-o', obj, src] for k, obj in zip((1, 2), objects)]
                try:
                    results = _run_compilers(cmds, compiler)
                    break
                except CodegenError as exc:
                    if level == FALLBACK_OPTIMISATION:
                        raise
                    # The optimiser took too long: unoptimised code compiles in seconds.
                    errors.append(str(exc))
                    notes.append(f'built at {FALLBACK_OPTIMISATION} because {OPTIMISATION} '
                                 f'exceeded {COMPILE_TIMEOUT:.0f} s')
                    level = FALLBACK_OPTIMISATION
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
    return CompileResult(target, level, flags, '; '.join(notes))
