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

A second job, ``upgrade`` (:func:`start_upgrade`), rebuilds a description whose cached
library was degraded (``-O0`` because ``-O2`` exceeded the compile timeout) at ``-O2`` in a
detached, niced process with a long time limit, and stores it in the cache; the next load
picks it up (routes ``expanded`` and ``recursive``, :data:`UPGRADE_ROUTES`).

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
UPGRADE_TIMEOUT = 3600.0   # s: the compile time a background -O2 upgrade may take
UPGRADE_NICE = 10          # its niceness increment
UPGRADE_MARK = 'upgrade'   # in the name of its marker directory in the cache
#: the routes a background -O2 upgrade rebuilds (their cache key depends on nothing measured)
UPGRADE_ROUTES = ('expanded', 'recursive')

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
                   on_start: Optional[Callable[[ChildBuild], None]] = None,
                   route: str = 'auto'):
    """
    Build the model of ``document`` in a child process and return it, loaded here.

    ``cache_dir`` is the model cache (None: none), where the child stores the entry; when
    it is None or unusable the entry goes to a private temporary directory, removed once
    loaded.  ``system`` is the document's System when the caller has it already.
    ``on_start`` is given the :class:`ChildBuild` (e.g. to kill it from another
    thread); ``route`` is :func:`~serialdyn_ros.core.pipeline.build_model`'s.  Return the :class:`~serialdyn_ros.core.pipeline.BuiltModel` (model and
    report) with the child's ``cache_status``/``cache_note``/``seconds``.  Raise
    :class:`~serialdyn_ros.core.description.DescriptionError` for a bad document,
    :class:`BuildError` when the child failed or was stopped, and ValueError when the C
    backend is not available (nothing can be handed over: build in-process instead).
    """
    from . import pipeline
    from .backends import resolve_backend
    from .description import system_from_document

    if resolve_backend('auto') != 'c':
        raise ValueError('no working C compiler: a model cannot be built in a child process')
    if system is None:
        system = system_from_document(document, source=source)
    private = tempfile.mkdtemp(prefix='serialdyn-build-')
    try:
        child = ChildBuild({'job': 'build', 'document': document, 'source': source,
                            'method': method, 'route': route, 'cache_dir': cache_dir,
                            'fallback_dir': os.path.join(private, 'cache')})
        if on_start is not None:
            on_start(child)
        done = child.wait(timeout, should_stop, progress)
        key = str(done.get('key'))
        keys = pipeline.cache_keys(system, method, route)
        if key not in keys:
            raise BuildError('the build process derived another description (cache key '
                             f'{key[:12]}, expected {keys[0][:12]})')
        built = pipeline.load_model(system, method=method, cache_dir=str(done['cache_dir']),
                                    route=route)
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


# -- background upgrade of a degraded entry ---------------------------------------------------
def upgrade_running(cache_dir: str, key: str) -> Optional[int]:
    """Return the pid of a live upgrade of entry ``key`` in ``cache_dir``, or None."""
    from .cache_files import process_alive

    try:
        names = os.listdir(cache_dir)
    except OSError:
        return None
    for name in names:
        pid = name.split('-', 2)[1] if name.startswith('.tmp-') else ''
        if name.endswith(f'-{UPGRADE_MARK}-{key[:16]}') and pid.isdigit() \
                and process_alive(int(pid)):
            return int(pid)
    return None


def start_upgrade(document: Optional[Mapping[Any, Any]], source: Optional[str], *,
                  cache_dir: str, method: str = 'composed',
                  key: str = '', route: str = 'expanded') -> Optional[subprocess.Popen]:
    """
    Start a detached ``-O2`` build of a description whose cached library is degraded.

    The child (``python -m serialdyn_ros.core.build_worker``, job ``upgrade``) runs in a
    session of its own and outlives its parent; it lowers its priority (``nice``
    :data:`UPGRADE_NICE`), compiles at ``-O2`` only, for up to :data:`UPGRADE_TIMEOUT`
    seconds, and stores the entry through :func:`serialdyn_ros.core.cache.store` (written
    aside, renamed into place, hash-verified on every load), which removes the degraded
    entries.  ``document`` None reads the description from the file ``source``.  While it
    runs, a marker ``.tmp-<pid>-...-upgrade-<key>`` in ``cache_dir`` says so (removed by
    the next process that uses the cache once the pid is gone).  Return the process, or
    None when an upgrade of ``key`` (the degraded entry's ``-O2`` key) already runs.
    ``route`` is the route built (one of :data:`UPGRADE_ROUTES`, whose key does not depend
    on a measurement).
    """
    if key and upgrade_running(cache_dir, key):
        return None
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [_package_root()] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    payload = json.dumps({'job': 'upgrade', 'document': document, 'source': source,
                          'method': method, 'cache_dir': cache_dir,
                          'route': route}).encode()
    process = subprocess.Popen([sys.executable, '-m', MODULE], stdin=subprocess.PIPE,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                               start_new_session=True)
    try:
        process.stdin.write(payload)
        process.stdin.close()
    except OSError:
        pass
    # Reap it when it ends (no zombie), without holding anyone up.
    threading.Thread(target=process.wait, name='serialdyn-upgrade-reaper',
                     daemon=True).start()
    return process


def upgrade_if_degraded(report, system, document: Optional[Mapping[Any, Any]],
                        cache_dir: Optional[str], method: str = 'composed') -> str:
    """
    Start :func:`start_upgrade` of ``system`` when ``report`` (its BuildReport) is degraded.

    ``document`` is the system's loaded description (None: read from ``system.source``).
    Return what to tell the user, starting with '; ' ('' when nothing was degraded, the
    library is not in ``cache_dir`` or there is none).
    """
    from . import cache, compiler, pipeline

    if not report.degraded or not cache_dir or report.cache_status not in (
            'hit', 'stored', 'rebuilt', 'kept'):
        return ''
    route = getattr(report, 'route', 'expanded')
    if route not in UPGRADE_ROUTES:
        return (f'; no background upgrade for route {report.route!r} (`serialdyn cache '
                f'clear` and a rebuild retry {compiler.OPTIMISATION})')
    key = cache.cache_key(system, method, pipeline.key_backend(route), compiler.OPTIMISATION)
    running = upgrade_running(cache_dir, key)
    if running:
        return f'; an {compiler.OPTIMISATION} build runs in the background (pid {running})'
    if document is None and not system.source:
        return ''
    try:
        process = start_upgrade(document, system.source, cache_dir=cache_dir, method=method,
                                key=key, route=route)
    except OSError as error:
        return f'; the background {compiler.OPTIMISATION} build could not start: {error}'
    pid = process.pid if process is not None else upgrade_running(cache_dir, key)
    return (f'; building {compiler.OPTIMISATION} in the background (pid {pid}, niced, up to '
            f'{UPGRADE_TIMEOUT:.0f} s of compiling): the next load or reload uses it')


def _upgrade(request: Mapping[str, Any], emit: Callable[[Dict[str, Any]], None]) -> None:
    """Build at -O2 only, with the long time limit, and store it (the ``upgrade`` job)."""
    from . import cache, compiler, pipeline
    from .description import read_document, system_from_document

    try:
        os.nice(UPGRADE_NICE)
    except OSError:
        pass
    source = request.get('source')
    document = request.get('document')
    if document is None:
        if not source:
            raise BuildError('an upgrade needs a document or a source file')
        document = read_document(str(source))
    system = system_from_document(document, source=source)
    method = str(request.get('method', 'composed'))
    cache_dir = str(request['cache_dir'])
    route = str(request.get('route', 'expanded'))
    if route not in UPGRADE_ROUTES:
        raise BuildError(f'no upgrade for route {route!r}')
    key = cache.cache_key(system, method, pipeline.key_backend(route), compiler.OPTIMISATION)
    if upgrade_running(cache_dir, key):
        raise BuildError(f'an upgrade of {key[:12]} runs already')
    mark = tempfile.mkdtemp(prefix=f'.tmp-{os.getpid()}-', suffix=f'-{UPGRADE_MARK}-{key[:16]}',
                            dir=cache_dir)
    try:
        compiler.LADDER = (compiler.OPTIMISATION,)
        compiler.COMPILE_TIMEOUT = float(request.get('timeout') or UPGRADE_TIMEOUT)
        report = pipeline.build_model(system, method=method, cache_dir=cache_dir,
                                      backend='c', accept_fallback=False,
                                      route=route).report
    finally:
        shutil.rmtree(mark, ignore_errors=True)
    emit({'event': 'done', 'key': report.cache_key, 'cache_dir': cache_dir,
          'status': report.cache_status, 'note': report.cache_note,
          'seconds': dict(report.seconds)})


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
    route = str(request.get('route', 'auto'))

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
                                          backend='c', progress=progress,
                                          route=route).report
            if report.cache_status in ('hit', 'stored', 'rebuilt', 'kept'):
                return done(str(primary), report, report.cache_status, report.cache_note)
            if report.cache_status == 'unsupported':
                raise BuildError(report.cache_note or 'the C backend failed')
            status, note = report.cache_status, report.cache_note
        else:
            status, note = 'unwritable', problem
    report = pipeline.build_model(system, method=method, cache_dir=fallback, backend='c',
                                  progress=progress, route=route).report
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
        if request.get('job') == 'upgrade':         # outlives its parent
            _upgrade(request, emit)
            return 0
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
