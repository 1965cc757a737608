"""
Build a node's model off its process: limits first, progress in the log, stoppable.

:func:`build_model_logged` is what ``dynamics_node`` runs at start-up, on ``~/reload`` and
for a robot description from its topic:

1. :func:`check_limits`: a system with more than ``max_coordinates`` coordinates is
   refused at once, naming the limit (before anything is derived);
2. a verified entry of the model cache is loaded (a few milliseconds);
3. otherwise the model is derived, its C generated and compiled in a child process
   (:func:`serialdyn_ros.core.build_worker.build_in_child`) while the caller waits in
   short steps: each stage is logged with its time (and every 30 s while it runs),
   ``should_stop()`` (a shutdown) kills the child at once and ``timeout`` seconds kill it
   with a :class:`~serialdyn_ros.core.build_worker.BuildTimeout` naming the parameter.

A library built below ``-O2`` (the compile exceeded its timeout) is logged as a warning
with the compiler's note, and a background ``-O2`` build is started
(:func:`serialdyn_ros.core.build_worker.upgrade_if_degraded`): the running node keeps the
degraded library until its next ``~/reload`` or restart, which loads the upgraded entry.

Without a working C compiler nothing can be handed over from a child, and the model is
built in this process (with a warning: it then blocks the calling thread).
"""

from __future__ import annotations

import time
from typing import Any, Callable, Mapping, Optional

from serialdyn_ros.core import build_worker, pipeline
from serialdyn_ros.core.description import System

DEFAULT_MAX_COORDINATES = 24
DEFAULT_STARTUP_TIMEOUT = 600.0
DEFAULT_RELOAD_TIMEOUT = 300.0
STAGE_LABELS = {'load': 'checking the model cache', 'derive': 'deriving the equations',
                'generate': 'generating C', 'compile': 'compiling',
                'store': 'storing in the model cache'}


class LimitError(ValueError):
    """Report a system beyond a configured limit (the message names the parameter)."""


def check_limits(system: System, max_coordinates: int) -> None:
    """Refuse ``system`` when it has more than ``max_coordinates`` (> 0) coordinates."""
    names = list(system.coordinate_names)
    if max_coordinates > 0 and len(names) > max_coordinates:
        modal = len(system.large_arm.modal_names) + len(system.small_arm.modal_names)
        raise LimitError(
            f'{system.name!r} has {len(names)} coordinates ({len(names) - modal} joints, '
            f'{modal} modal), more than max_coordinates = {max_coordinates}: refused before '
            'deriving (deriving and compiling grow steeply with the size and can take '
            'hours); raise max_coordinates to build it anyway')


def build_model_logged(document: Mapping[Any, Any], system: System, *, cache_dir: str,
                       logger: Any, max_coordinates: int, timeout: float,
                       timeout_parameter: str, what: str = 'model',
                       should_stop: Optional[Callable[[], bool]] = None,
                       on_start: Optional[Callable[[Any], None]] = None,
                       route: str = 'auto'):
    """
    Return ``(model, report)`` of ``system`` (cache hit, or built in a child process).

    ``document`` is the loaded description (URDF arms expanded) of ``system``;
    ``cache_dir`` '' means no cache; ``timeout`` <= 0 means none, and the timeout message
    names ``timeout_parameter``; ``route`` is the evaluation route
    (:func:`serialdyn_ros.core.pipeline.build_model`).  Raise :class:`LimitError`, :class:`BuildError` (the child
    failed, timed out or was stopped) or ``DescriptionError``.
    """
    check_limits(system, max_coordinates)
    size = len(system.coordinate_names)
    if cache_dir:
        found = pipeline.load_model(system, cache_dir=cache_dir, route=route)
        if found is not None:
            logger.info(f'{what}: {system.name!r} loaded from the model cache in '
                        f'{found.report.seconds["load"] * 1e3:.0f} ms ('
                        f'{route_text(found.report)})')
            warn_degraded(found.report, system, document, cache_dir, logger, what)
            return found
    start = time.monotonic()
    limit = f'{timeout_parameter} = {timeout:g} s' if timeout > 0 else 'no time limit'
    ended = []

    def progress(stage: str, seconds: Optional[float]) -> None:
        label = STAGE_LABELS.get(stage, stage)
        if seconds is None:
            logger.info(f'{what}: {label}...')
        elif seconds < 0.0:
            logger.info(f'{what}: still {label} ({-seconds:.0f} s so far, '
                        f'{time.monotonic() - start:.0f} s in all; {limit})')
        else:
            ended.append(f'{stage} {seconds:.2f} s')
            logger.info(f'{what}: {label}: done in {seconds:.2f} s')

    def started(child: Any) -> None:
        logger.info(f'{what}: building {system.name!r} ({size} coordinates) in a child '
                    f'process (pid {child.pid}; {limit}; SIGINT stops it)')
        if on_start is not None:
            on_start(child)

    try:
        built = build_worker.build_in_child(
            document, system.source, system=system, cache_dir=cache_dir or None,
            timeout=timeout if timeout > 0 else None, should_stop=should_stop,
            progress=progress, on_start=started, route=route)
    except build_worker.BuildTimeout:
        raise build_worker.BuildTimeout(
            f'building {system.name!r} ({size} coordinates) was stopped after '
            f'{timeout:g} s ({timeout_parameter}; stages done: {"; ".join(ended) or "none"}); '
            'the build process was killed') from None
    except ValueError as error:       # no C compiler: build here, blocking this thread
        if isinstance(error, LimitError) or 'C compiler' not in str(error):
            raise
        logger.warning(f'{what}: {error}; building in this process (it does not answer '
                       'until the build ends)')
        return pipeline.build_model(system, cache_dir=cache_dir or None, progress=progress,
                                    route=route)
    logger.info(f'{what}: {system.name!r} built in {time.monotonic() - start:.1f} s '
                f'({"; ".join(ended)}; cache: {built.report.cache_status}; '
                f'{route_text(built.report)})')
    warn_degraded(built.report, system, document, cache_dir, logger, what)
    return built


def route_text(report: pipeline.BuildReport) -> str:
    """Return ``route: R`` and, when there is one, why (``route: recursive, route ...``)."""
    return f'route: {report.route}' + (f', {report.route_note}' if report.route_note else '')


def warn_degraded(report: pipeline.BuildReport, system: System, document: Mapping[Any, Any],
                  cache_dir: str, logger: Any, what: str = 'model') -> None:
    """
    Log a warning when the library was built below ``-O2`` (and start the background upgrade).

    The line is the build's own note ("built at -O0 because -O2 exceeded 120 s") and what
    happens next (:func:`serialdyn_ros.core.build_worker.upgrade_if_degraded`); the running
    node keeps the degraded library until its next reload or restart.
    """
    if not report.degraded:
        return
    upgrade = build_worker.upgrade_if_degraded(report, system, document, cache_dir or None)
    logger.warning(f'{what}: {system.name!r}: {report.compile_note or report.cache_note}'
                   f'{upgrade}')
