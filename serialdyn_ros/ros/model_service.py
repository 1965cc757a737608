"""
Serve ``dynamics_node``'s model services and swap models: ``~/reload``, ``~/export``,
``~/describe`` and the small arm from a topic.

:class:`ModelService` is mixed into :class:`serialdyn_ros.ros.dynamics_node.DynamicsNode`.
``~/reload``, ``~/export`` and the description topic are entities of the node served by
threads of their own (:class:`~serialdyn_ros.ros.service_thread.CallbackGroupThread`), and
a model that is not in the cache is built in a child process, so that deriving or printing
never blocks the joint-state callback; a built :class:`~serialdyn_ros.ros.runtime.Runtime`
is handed to the executor thread (:meth:`ModelService.swap_callback`, run by the node's
20 Hz timer) and installed there.  The node provides ``_rt``, ``_status``, ``_settings``, ``_topic``,
``_description``, ``_build_runtime()``, ``_install_parameters(new, old)`` (the
``values.*`` of the new model), ``_configure_law(rt)``, ``_publish_coordinates()`` and
``_ready_message(rt)``.
"""

from __future__ import annotations

import gc
import json
import queue
import threading
import time
from typing import Any, Dict, Optional, Sequence, Tuple

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from serialdyn_ros.core import cache
from serialdyn_ros.core.description import System
from serialdyn_ros.core.pipeline import symbolic_model
from serialdyn_ros.core.urdf import is_urdf_text
from serialdyn_ros.ros.diagnostics import text
from serialdyn_ros.ros.runtime import Runtime, StartupError
from serialdyn_ros.ros.service_thread import CallbackGroupThread

SWAP_TIMEOUT = 30.0


class Swap:
    """Carry a derived runtime (and its small arm's URDF text) to the executor thread."""

    def __init__(self, runtime: Runtime, description: Optional[str] = None) -> None:
        """Wait for the executor thread to install ``runtime`` (``done`` is set then)."""
        self.runtime = runtime
        self.description = description
        self.done = threading.Event()
        self.ok = False
        self.message = ''


class ModelService:
    """Reload, export, describe and swap models (mixed into the node)."""

    def _init_model_service(self) -> None:
        self._swaps: 'queue.Queue[Swap]' = queue.Queue()

    def _start_worker(self) -> None:
        """
        Serve ~/reload, the description topic and ~/export from threads of their own.

        The services and the subscription are the node's own (``ros2 node info`` lists
        them), served by :class:`CallbackGroupThread` executors: ``serialdyn-model``
        (reloads and descriptions, one at a time) and ``serialdyn-export`` (so an export
        does not wait behind a reload).
        """
        self._model_thread = CallbackGroupThread(self, 'serialdyn-model')
        self._model_thread.create_service(Trigger, '~/reload', self.reload_callback)
        if self._topic:
            latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self._model_thread.create_subscription(String, self._topic,
                                                   self.description_callback, latched)
        self._export_thread = CallbackGroupThread(self, 'serialdyn-export')
        self._export_thread.create_service(Trigger, '~/export', self.export_callback)
        self._model_thread.start()
        self._export_thread.start()

    def _stop_worker(self) -> None:
        """Stop the model and export threads (a build in progress ends: see _stopping)."""
        for name in ('_model_thread', '_export_thread'):
            thread = getattr(self, name, None)
            if thread is not None:
                thread.stop()
                setattr(self, name, None)

    # -- services -----------------------------------------------------------------------
    def describe_document(self) -> Dict[str, Any]:
        """Return the ``~/describe`` JSON document."""
        rt = self._rt
        s = self._status
        parameters = {}
        for name, param in sorted(self.get_parameters_by_prefix('').items()):
            value = param.value
            parameters[name] = list(value) if isinstance(value, (list, tuple)) or \
                hasattr(value, 'tolist') else value
        stats = s.stats.summary()
        elapsed = max(time.monotonic() - s.started, 1e-9)
        doc = rt.coordinates_document()
        doc.update({
            'node': self.get_fully_qualified_name(),
            'source': rt.system.source,
            'parameters': parameters,
            'values': dict(sorted(rt.model.values.items())),
            'gravity': [float(g) for g in rt.model.gravity],
            'kp': rt.law.kp.tolist(), 'kd': rt.law.kd.tolist(),
            'model': {
                'description_sha256': rt.description_hash,
                'model_hash': _model_hash(rt),
                'method': rt.report.method,
                'route': rt.report.route,
                'route_note': rt.report.route_note,
                'backend': rt.model.backend,
                'cache_status': rt.cache_status,
                'cache_note': rt.cache_note,
                'optimisation': rt.report.optimisation,
                'compile_note': rt.report.compile_note,
                'build_seconds': rt.build_seconds,
                'derivation_seconds': rt.derivation_seconds,
                'load_seconds': rt.load_seconds,
                'loaded_at': rt.loaded_at,
                'cache_dir': rt.cache_dir,
                'reloads': s.reloads,
                'reload_failures': s.reload_errors,
            },
            'statistics': {
                'updates': s.counters.get('updates', 0),
                'update_rate_hz': s.counters.get('updates', 0) / elapsed,
                'compute_ms': stats,
                'invalid_messages': dict(rt.state.invalid),
                'counters': {**rt.state.counters, **s.counters},
                'commanding': s.commanding,
                'refusal': s.refusal,
                'stale_joints': list(s.stale_joints),
                'source_switches': rt.state.switched(),
                'reference': self.reference_statistics(),
            },
        })
        return doc

    def describe_callback(self, request: Trigger.Request,
                          response: Trigger.Response) -> Trigger.Response:
        """Return coordinates, joints, parameters, model data and statistics as JSON."""
        if self._rt is None:
            return self._no_model(response)
        try:
            response.message = json.dumps(self.describe_document(), default=text)
            response.success = True
        except Exception as error:  # noqa: B902 - answer instead of crashing
            response.success = False
            response.message = f'describe failed: {error}'
        return response

    def export_callback(self, request: Trigger.Request,
                        response: Trigger.Response) -> Trigger.Response:
        """Return the closed-form terms as JSON (export thread; cached per model)."""
        rt = self._rt
        if rt is None:
            return self._no_model(response)
        terms, level = self._settings.export_terms, self._settings.export_level
        key = (terms, level)
        try:
            with rt.export_lock:
                if key not in rt.export_cache:
                    rt.export_cache[key] = export_json(rt.model, rt.system, terms, level)
            response.message = with_running_values(rt.export_cache[key], rt.model)
            response.success = True
        except Exception as error:  # noqa: B902 - report any failure in the response
            response.success = False
            response.message = f'export failed: {type(error).__name__}: {error}'
        return response

    def reload_callback(self, request: Trigger.Request,
                        response: Trigger.Response) -> Trigger.Response:
        """Re-read the description and build in a child process (model thread); swap it in."""
        if self._rt is None:
            return self._no_model(response)
        try:
            runtime = self._build_runtime()
        except Exception as error:  # noqa: B902 - any failure keeps the old model
            return self._reload_failed(response, error)
        response.success, response.message = self._swap(runtime, self._description)
        return response

    def description_callback(self, msg: String) -> None:
        """Build the small arm of a new URDF from the topic (model thread); swap it in."""
        urdf = msg.data
        if urdf == self._description:
            self.get_logger().info(f'ignored an unchanged robot description on {self._topic}')
            return
        try:
            if not is_urdf_text(urdf):
                raise StartupError('not URDF XML (it must start with "<")')
            runtime = self._build_runtime(small_arm=urdf, what='robot description')
        except Exception as error:  # noqa: B902 - any failure keeps the old model
            self._note_failure(error, f'refused the robot description on {self._topic}')
            return
        self._swap(runtime, urdf)

    def _swap(self, runtime: Runtime, description: Optional[str]) -> Tuple[bool, str]:
        """Hand a runtime to the executor thread and wait; return ``(ok, message)``."""
        job = Swap(runtime, description)
        self._swaps.put(job)
        if not job.done.wait(SWAP_TIMEOUT):
            return False, self._note_failure(TimeoutError('the executor did not swap the '
                                                          'model in time'))
        return job.ok, job.message

    def _no_model(self, response: Trigger.Response) -> Trigger.Response:
        response.success = False
        response.message = f'no model yet: waiting for the robot description on {self._topic}'
        return response

    def _failure_prefix(self) -> str:
        if self._rt is None:
            return 'reload failed, no model yet'
        return 'reload failed, keeping the current model'

    def _note_failure(self, error: Exception, context: str = '') -> str:
        """Count, log and return the message of a failed reload."""
        self._status.reload_errors += 1
        reason = str(error) or type(error).__name__
        if context:
            reason = f'{context}: {reason}'
        self._status.last_reload_message = f'{self._failure_prefix()}: {reason}'
        self.get_logger().error(self._status.last_reload_message)
        return self._status.last_reload_message

    def _reload_failed(self, response: Trigger.Response, error: Exception) -> Trigger.Response:
        response.success = False
        response.message = self._note_failure(error)
        return response

    def swap_callback(self) -> None:
        """Install the runtimes built in the model thread (executor thread)."""
        while True:
            try:
                job = self._swaps.get_nowait()
            except queue.Empty:
                return
            try:
                self._install(job)
            except Exception as error:  # noqa: B902 - keep the old model, report
                job.ok = False
                job.message = f'{self._failure_prefix()}: {error}'
            if not job.ok:
                self._status.reload_errors += 1
                self.get_logger().error(job.message)
            self._status.last_reload_message = job.message
            job.done.set()

    def _install(self, job: Swap) -> None:
        new, old = job.runtime, self._rt
        if old is not None:
            new.state.carry_over(old.state)
        reason = self._install_parameters(new, old)
        if reason:
            job.ok, job.message = False, f'{self._failure_prefix()}: {reason}'
            return
        if old is not None and new.ready:
            t = self.get_clock().now().nanoseconds * 1e-9
            held = dict(zip(old.actuated, old.reference.sample(t)[0])) if old.ready else {}
            new.reference.hold_at([held.get(n, new.state.q[new.index[n]])
                                   for n in new.actuated])
        self._rt = new
        self._description = job.description
        self._publish_coordinates()
        gc.freeze()
        job.ok = True
        if old is None:
            job.message = self._ready_message(new)
        else:
            self._status.reloads += 1
            job.message = (f'reloaded {new.system.name!r}: {new.size} coordinates, '
                           f'{len(new.actuated)} actuated, in {new.load_seconds:.2f} s')
        self.get_logger().info(job.message)


def _model_hash(rt: Runtime) -> Optional[str]:
    """Return the cache key of the runtime's compiled model (or of its system)."""
    return rt.report.cache_key or cache.cache_key(rt.system, rt.report.method,
                                                  rt.model.backend)


def with_running_values(document: str, model) -> str:
    """
    Return the ``~/export`` JSON with the values the node runs with.

    ``parameter_values`` become the model's current values (``values.*`` set at start-up
    or run time) and ``gravity_values`` the gravity in use (m/s^2); the closed-form terms
    are symbolic and do not depend on them.
    """
    doc = json.loads(document)
    doc['parameter_values'] = {k: float(v) for k, v in sorted(model.values.items())}
    doc['gravity_values'] = [float(g) for g in model.gravity]
    return json.dumps(doc, indent=1, allow_nan=False) + '\n'


def export_json(model, system: System, terms: Sequence[str], level: str) -> str:
    """
    Return the closed-form ``terms`` as JSON (``serialdyn derive --format json``).

    The symbolic model is derived here, explicitly (a cache hit has none): this is the
    only place the node derives anything after start-up.
    """
    symbolic = symbolic_model(system, model.info.method)
    try:
        from serialdyn_ros.core import printing
        render = printing.render
    except (ImportError, AttributeError):
        render = None
    if render is not None:
        return render(symbolic, list(terms), fmt='json', level=level)
    matrices = {'M': symbolic.M, 'C': symbolic.coriolis(), 'G': symbolic.G,
                'K': symbolic.K, 'B': symbolic.B, **dict(symbolic.blocks)}
    return json.dumps({
        'coordinates': list(symbolic.coordinates),
        'parameters': list(symbolic.parameter_names),
        'terms': {name: [[str(matrices[name][r, c]) for c in range(matrices[name].cols)]
                         for r in range(matrices[name].rows)] for name in terms}})
