r"""
Build a compiled model in a child process, so that deriving never stalls the caller.

Deriving, generating C and compiling a large system takes seconds to minutes of CPU under
the GIL: in a node's process it would stop the 1 kHz state path.  Here the caller (the
*parent*) starts ``python -m serialdyn_ros.core.build_worker``, writes one JSON request on
its stdin, and the child runs :func:`serialdyn_ros.core.pipeline.build_model`, storing the
entry in the model cache (or, without a usable cache, in a private temporary directory of
the parent's).  The parent then only loads the verified entry
(:func:`serialdyn_ros.core.pipeline.load_model`, a few milliseconds).  The parent waits in
short steps, so it can stop the child at once (``should_stop``), or after ``timeout``
seconds, killing its whole process group (the compiler too).

Protocol (one JSON object per line on the child's stdout; its own prints go to stderr):

=====================================================  =====================================
Line                                                   Meaning
=====================================================  =====================================
``{"event": "stage", "stage": S, "seconds": null}``    stage ``S`` started (see
                                                       :data:`~serialdyn_ros.core.pipeline.STAGES`)
``{"event": "stage", "stage": S, "seconds": t}``       stage ``S`` ended after ``t`` s
``{"event": "done", "key": K, "cache_dir": D, ...}``   entry ``K`` is in ``D`` (also
                                                       ``status``, ``note``, ``seconds``)
``{"event": "error", "message": M}``                   the build failed: ``M`` says why
=====================================================  =====================================

The request holds the description *document* (already loaded: URDF arms expanded) and its
``source`` path, so the child builds the same :class:`~serialdyn_ros.core.description.System`
and the parent checks that the child's cache key is its own.  The child dies with its
parent (``PR_SET_PDEATHSIG``: the kernel kills it when the thread that started it ends, so
the parent waits for it in that thread).
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from types import MappingProxyType
from typing import Any, Callable, Dict, Mapping, Optional

MODULE = 'serialdyn_ros.core.build_worker'
MAX_REQUEST_BYTES = 64 << 20
POLL_PERIOD = 0.1          # s: how often the parent checks should_stop and the deadline
HEARTBEAT_PERIOD = 30.0    # s: how often a long stage is reported again (``seconds`` < 0)
PARENT_CHECK_PERIOD = 0.5  # s: how often the child checks that its parent is alive
STOP_GRACE = 2.0           # s: the longest a kill waits for the child to be reaped

Progress = Callable[[str, Optional[float]], None]


class BuildError(RuntimeError):
    """Report a build that failed in the child (the message says why)."""


class BuildTimeout(BuildError):
    """Report a build stopped after its time limit."""


class BuildInterrupted(BuildError):
    """Report a build stopped because the caller asked (a shutdown)."""


# -- parent side ------------------------------------------------------------------------------
def _package_root() -> str:
    """Return the directory holding the ``serialdyn_ros`` package this process runs."""
    return os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class ChildBuild:
    """
    Run one request in a child process and collect its events.

    The child is the same interpreter with this very package first on ``PYTHONPATH`` (so
    that it computes the same cache key); it runs in a session of its own, so that a
    terminal's Ctrl-C reaches only the parent, which decides.
    """

    def __init__(self, request: Mapping[str, Any], python: Optional[str] = None) -> None:
        """Start the child and send it ``request``."""
        env = dict(os.environ)
        env['PYTHONPATH'] = os.pathsep.join(
            [_package_root()] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
        env['PYTHONUNBUFFERED'] = '1'
        payload = json.dumps(dict(request, parent_pid=os.getpid())).encode()
        self.events: 'queue.Queue[Optional[Dict[str, Any]]]' = queue.Queue()
        self.process = subprocess.Popen(
            [python or sys.executable, '-m', MODULE], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, env=env, start_new_session=True)
        self.pid = self.process.pid
        self._reader = threading.Thread(target=self._read, name='serialdyn-build-reader',
                                        daemon=True)
        self._reader.start()
        try:
            self.process.stdin.write(payload)
            self.process.stdin.close()
        except OSError:
            pass                    # the child died early: its exit code tells why

    def _read(self) -> None:
        for line in self.process.stdout:
            try:
                event = json.loads(line)
            except ValueError:
                continue
            if isinstance(event, dict):
                self.events.put(event)
        self.events.put(None)

    def kill(self) -> None:
        """Kill the child and everything it started (its process group); reap it."""
        if self.process.poll() is None:
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except OSError:
                pass
        try:
            self.process.wait(STOP_GRACE)
        except subprocess.TimeoutExpired:
            pass

    def wait(self, timeout: Optional[float] = None,
             should_stop: Optional[Callable[[], bool]] = None,
             progress: Optional[Progress] = None) -> Dict[str, Any]:
        """
        Return the child's ``done`` event; raise :class:`BuildError` (or a subclass).

        Every :data:`POLL_PERIOD` the wait checks ``should_stop()`` (then kills the child,
        :class:`BuildInterrupted`) and the ``timeout`` (kills it, :class:`BuildTimeout`).
        ``progress(stage, seconds)`` is told each stage's start (None) and end, and every
        :data:`HEARTBEAT_PERIOD` that the running stage still runs (minus its elapsed time).
        """
        deadline = None if not timeout else time.monotonic() + timeout
        stage, stage_start, beat = 'start', time.monotonic(), time.monotonic()
        try:
            while True:
                now = time.monotonic()
                if progress is not None and now - beat >= HEARTBEAT_PERIOD:
                    beat = now
                    progress(stage, -(now - stage_start))
                if should_stop is not None and should_stop():
                    raise BuildInterrupted('stopped: shutting down')
                if deadline is not None and time.monotonic() > deadline:
                    raise BuildTimeout(f'stopped after {timeout:g} s (the time limit); the '
                                       'build process was killed')
                try:
                    event = self.events.get(timeout=POLL_PERIOD)
                except queue.Empty:
                    continue
                if event is None:
                    code = self.process.wait()
                    raise BuildError(f'the build process exited with code {code} without '
                                     'a result')
                kind = event.get('event')
                if kind == 'stage':
                    seconds = event.get('seconds')
                    stage, stage_start = str(event.get('stage')), time.monotonic()
                    beat = stage_start
                    if progress is not None:
                        progress(stage, None if seconds is None else float(seconds))
                elif kind == 'error':
                    raise BuildError(str(event.get('message')))
                elif kind == 'done':
                    return event
        finally:
            self.kill()


def build_in_child(document: Mapping[Any, Any], source: Optional[str], *, system=None,
                   method: str = 'composed', cache_dir: Optional[str] = None,
                   timeout: Optional[float] = None,
                   should_stop: Optional[Callable[[], bool]] = None,
                   progress: Optional[Progress] = None,
                   on_start: Optional[Callable[[ChildBuild], None]] = None):
    """
    Build the model of ``document`` in a child process and return it, loaded here.

    ``cache_dir`` is the model cache (None: none), where the child stores the entry; when
    it is None or unusable the entry goes to a private temporary directory, removed once
    loaded.  ``system`` is the document's System when the caller has it already.
    ``on_start`` is given the :class:`ChildBuild` (e.g. to kill it from another
    thread).  Return the :class:`~serialdyn_ros.core.pipeline.BuiltModel` (model and
    report) with the child's ``cache_status``/``cache_note``/``seconds``.  Raise
    :class:`~serialdyn_ros.core.description.DescriptionError` for a bad document,
    :class:`BuildError` when the child failed or was stopped, and ValueError when the C
    backend is not available (nothing can be handed over: build in-process instead).
    """
    from . import cache, compiler, pipeline
    from .backends import resolve_backend
    from .description import system_from_document

    if resolve_backend('auto') != 'c':
        raise ValueError('no working C compiler: a model cannot be built in a child process')
    if system is None:
        system = system_from_document(document, source=source)
    private = tempfile.mkdtemp(prefix='serialdyn-build-')
    try:
        child = ChildBuild({'job': 'build', 'document': document, 'source': source,
                            'method': method, 'cache_dir': cache_dir,
                            'fallback_dir': os.path.join(private, 'cache')})
        if on_start is not None:
            on_start(child)
        done = child.wait(timeout, should_stop, progress)
        key = str(done.get('key'))
        keys = [cache.cache_key(system, method, 'c', level)
                for level in (compiler.OPTIMISATION, compiler.FALLBACK_OPTIMISATION)]
        if key not in keys:
            raise BuildError('the build process derived another description (cache key '
                             f'{key[:12]}, expected {keys[0][:12]})')
        built = pipeline.load_model(system, method=method, cache_dir=str(done['cache_dir']))
        if built is None or built.report.cache_key != key:
            raise BuildError(f'the entry {key[:12]} stored by the build process could not '
                             'be loaded')
    finally:
        shutil.rmtree(private, ignore_errors=True)
    seconds = {k: float(v) for k, v in dict(done.get('seconds') or {}).items()}
    seconds['load'] = built.report.seconds.get('load', 0.0)
    report = dataclasses.replace(built.report, cache_status=str(done.get('status', 'stored')),
                                 cache_note=str(done.get('note', '')),
                                 seconds=MappingProxyType(seconds))
    return pipeline.BuiltModel(built.model, report)


# -- child side -------------------------------------------------------------------------------
def _die_with_parent(parent: int) -> None:
    """
    Make the kernel kill this process when its parent dies (Linux ``PR_SET_PDEATHSIG``).

    A thread polling the parent's pid is not enough: symengine's long C++ calls hold the
    GIL, so the thread would not run until the stage ends.
    """
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)          # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        os._exit(3)                                      # the parent died before prctl
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _watch_parent(parent: int) -> None:
    """Exit this process when the parent is gone (reparented), where prctl is missing."""
    while True:
        if os.getppid() != parent:
            os._exit(3)
        time.sleep(PARENT_CHECK_PERIOD)


def _build(request: Mapping[str, Any], emit: Callable[[Dict[str, Any]], None]) -> None:
    from . import cache, pipeline
    from .description import system_from_document

    system = system_from_document(request['document'], source=request.get('source'))
    method = str(request.get('method', 'composed'))

    def progress(stage: str, seconds: Optional[float]) -> None:
        emit({'event': 'stage', 'stage': stage, 'seconds': seconds})

    def done(target: str, report, status: str, note: str) -> None:
        emit({'event': 'done', 'key': report.cache_key, 'cache_dir': target,
              'status': status, 'note': note, 'seconds': dict(report.seconds)})

    primary, fallback = request.get('cache_dir'), str(request['fallback_dir'])
    status, note = 'disabled', ''
    if primary:
        problem = cache.prepare_root(str(primary))
        if not problem:
            report = pipeline.build_model(system, method=method, cache_dir=str(primary),
                                          backend='c', progress=progress).report
            if report.cache_status in ('hit', 'stored', 'rebuilt', 'kept'):
                return done(str(primary), report, report.cache_status, report.cache_note)
            if report.cache_status == 'unsupported':
                raise BuildError(report.cache_note or 'the C backend failed')
            status, note = report.cache_status, report.cache_note
        else:
            status, note = 'unwritable', problem
    report = pipeline.build_model(system, method=method, cache_dir=fallback, backend='c',
                                  progress=progress).report
    if report.cache_status not in ('stored', 'rebuilt', 'hit'):
        raise BuildError(f'cannot store the model in a private directory: '
                         f'{report.cache_note or report.cache_status}')
    done(fallback, report, status, note)


def main() -> int:
    """Run one request read from stdin (``python -m serialdyn_ros.core.build_worker``)."""
    out = os.fdopen(os.dup(1), 'w', buffering=1)
    os.dup2(2, 1)                           # stray prints must not corrupt the protocol

    def emit(event: Dict[str, Any]) -> None:
        out.write(json.dumps(event) + '\n')

    try:
        raw = sys.stdin.buffer.read(MAX_REQUEST_BYTES + 1)
        if len(raw) > MAX_REQUEST_BYTES:
            raise BuildError(f'request larger than {MAX_REQUEST_BYTES} bytes')
        request = json.loads(raw.decode('utf-8'))
        _die_with_parent(int(request.get('parent_pid') or os.getppid()))
        if request.get('job') != 'build':
            raise BuildError(f'unknown job {request.get("job")!r}')
        _build(request, emit)
    except Exception as error:  # noqa: B902 - every failure is reported on the protocol
        from .description import DescriptionError
        text = str(error) if isinstance(error, (BuildError, DescriptionError)) \
            else f'{type(error).__name__}: {error}'
        emit({'event': 'error', 'message': text})
        return 1
    finally:
        out.flush()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
