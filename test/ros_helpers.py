"""
Share test helpers of the node layer: test systems, installed executables, rclpy waits.

The systems are read from ``config/`` with the public loader (``flexible_small`` is the
mobile manipulator with a flexible forearm, so that the modal coordinates come last).  The
ROS helpers import rclpy lazily, so the core tests that use :func:`system` need no ROS.
"""

import atexit
import copy
import functools
import os
from pathlib import Path
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence

from serialdyn_ros.core.description import read_document, System, system_from_document
from serialdyn_ros.core.backends import available_backends
from serialdyn_ros.core.evaluate import compile_model, NumericModel
from serialdyn_ros.core.pipeline import derive

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / 'config'
PACKAGE = 'serialdyn_ros'


def document(name: str) -> Dict[str, Any]:
    """Return the parsed document of ``config/<name>.yaml`` (a fresh copy)."""
    return copy.deepcopy(read_document(str(CONFIG / f'{name}.yaml')))


def flexible_small_document() -> Dict[str, Any]:
    """Return the mobile manipulator with a flexible forearm (one clamped-free mode)."""
    doc = document('mobile_manipulator')
    doc['parameters'].update({'L6': 0.45, 'rho6': 4.0, 'EI6': 150.0})
    doc['small_arm']['joints'][2]['link'] = {
        'name': 'forearm',
        'flexible': {'length': 'L6', 'mass_per_length': 'rho6', 'flexural_rigidity': 'EI6',
                     'bending': 'y', 'modes': 1, 'tip_rotation': True}}
    return doc


def system(name: str) -> System:
    """Return ``case51`` (mobile manipulator), ``case52`` (macro/micro) or ``flexible_small``."""
    if name == 'case51':
        return system_from_document(document('mobile_manipulator'))
    if name == 'case52':
        return system_from_document(document('macro_micro'))
    if name == 'flexible_small':
        return system_from_document(flexible_small_document())
    raise KeyError(name)


#: The configuration file of the :func:`system` names that are one (built by :func:`built`).
CONFIGURATIONS = {'case51': 'mobile_manipulator', 'case52': 'macro_micro'}

_BUILD_LOCK = threading.Lock()
_BUILT: Dict[str, Any] = {}
_TEMPLATE: List[Path] = []


def built(config: str):
    """
    Return the :class:`BuiltModel` of ``config/<config>.yaml`` (C backend, once per session).

    The model is built with :func:`serialdyn_ros.core.pipeline.build_model` (what the node
    loads) into a private session cache directory, the template that the ``model_cache``
    fixture of test/conftest.py copies into the nodes' caches: a session compiles each
    configuration once, whether the core tests or the node tests ask first.
    """
    from serialdyn_ros.core.pipeline import build_model
    with _BUILD_LOCK:
        if config not in _BUILT:
            if not _TEMPLATE:
                root = Path(tempfile.mkdtemp(prefix='serialdyn-test-models-'))
                atexit.register(shutil.rmtree, root, ignore_errors=True)
                _TEMPLATE.append(root / PACKAGE)
            _BUILT[config] = build_model(system_from_document(document(config)),
                                         cache_dir=str(_TEMPLATE[0]))
        return _BUILT[config]


def template_cache() -> Path:
    """Return the session cache directory :func:`built` stores its models in."""
    return _TEMPLATE[0]


@functools.lru_cache(maxsize=None)
def numeric(name: str) -> NumericModel:
    """
    Return the numeric model of :func:`system` ``name`` (derived once per session).

    ``case51`` and ``case52`` are the compiled C models of their configuration files
    (:func:`built`, shared with the node tests' caches): the sampled control loops run
    their 10^4 to 10^5 evaluations some 20 times faster than on symengine's backend.  The
    others use symengine's backend (LLVM if available), which compiles in a second.  Do not
    change its values in a test (the model is shared).
    """
    if name in CONFIGURATIONS:
        return built(CONFIGURATIONS[name]).model
    backends = [b for b in available_backends() if b != 'c']
    return compile_model(derive(system(name)), backend=backends[0])


def advance_delayed(plant, pending: list, t: float) -> None:
    """
    Advance ``plant`` to ``t``, applying on the way the delayed efforts in ``pending``.

    ``pending`` holds ``(time, efforts)`` in time order; the ones due by ``t`` are removed.
    """
    while pending and pending[0][0] <= t + 1e-12:
        at, tau = pending.pop(0)
        plant.advance(at - plant.time)
        plant.set_efforts(tau)
    plant.advance(t - plant.time)


# -- installed executables ------------------------------------------------------------------

def executable(prefix: Path, name: str) -> Path:
    """Return ``<prefix>/lib/serialdyn_ros/<name>``; fail clearly when it is not built."""
    path = Path(prefix) / 'lib' / PACKAGE / name
    if not (path.is_file() and os.access(path, os.X_OK)):
        import pytest
        pytest.fail(f'{path} is missing or not executable: build the package first '
                    f'(colcon build --base-paths . or scripts/setup)')
    return path


def node_env(prefix: Path, cache_dir: Optional[Path] = None) -> Dict[str, str]:
    """
    Return the environment of a started executable.

    It inherits this process's environment (so the isolated ``ROS_DOMAIN_ID``,
    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` and ``ROS_LOG_DIR`` of test/conftest.py), with the
    install prefix on ``AMENT_PREFIX_PATH`` and ``PYTHONPATH`` (as install/setup.bash would
    do) and, if given, ``XDG_CACHE_HOME`` so the nodes' default model cache is private.
    """
    env = dict(os.environ)
    prefix = Path(prefix)
    ament = [str(prefix)] + [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                             if p and p != str(prefix)]
    venv = env.get('VIRTUAL_ENV')
    if venv and venv not in ament:
        ament.append(venv)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(ament)
    sites = sorted(str(p) for p in (prefix / 'lib').glob('python3*/site-packages'))
    env['PYTHONPATH'] = os.pathsep.join(sites + [p for p in env.get('PYTHONPATH', '').split(
        os.pathsep) if p])
    env['PYTHONUNBUFFERED'] = '1'
    if cache_dir is not None:
        env['XDG_CACHE_HOME'] = str(cache_dir)
    return env


class Process:
    """Run an installed executable with its output in a log file."""

    def __init__(self, path: Path, args: Sequence[str], env: Dict[str, str],
                 log_dir: Path, cwd: Optional[Path] = None) -> None:
        """Start ``path args`` in ``cwd`` (output to ``<log_dir>/<name>-<n>.log``)."""
        log_dir.mkdir(parents=True, exist_ok=True)
        count = len(list(log_dir.glob(f'{path.name}-*.log')))
        self.log = log_dir / f'{path.name}-{count}.log'
        with open(self.log, 'w') as out:
            self.popen = subprocess.Popen([str(path), *args], stdout=out,
                                          stderr=subprocess.STDOUT, env=env, cwd=cwd)

    def output(self) -> str:
        """Return what the process printed so far."""
        return self.log.read_text(errors='replace')

    def alive(self) -> bool:
        """Return True while the process runs."""
        return self.popen.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        """Send ``sig`` and return the exit code (kill after ``timeout`` seconds)."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            raise AssertionError(f'{self.log.name}: no exit {timeout} s after signal {sig}:\n'
                                 + self.output()[-3000:]) from None

    def wait(self, timeout: float) -> int:
        """Wait for the process to exit by itself and return its code."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            raise AssertionError(f'{self.log.name} did not exit within {timeout} s:\n'
                                 + self.output()[-3000:]) from None


# -- rclpy client ---------------------------------------------------------------------------

class Inbox:
    """Collect the messages of one subscription; wait for one that satisfies a test."""

    def __init__(self) -> None:
        """Start empty."""
        import threading
        self.messages: List[Any] = []
        self._condition = threading.Condition()

    def __call__(self, msg: Any) -> None:
        """Store a message (subscription callback)."""
        with self._condition:
            self.messages.append(msg)
            self._condition.notify_all()

    def mark(self) -> int:
        """Return the number of messages so far (to wait only for newer ones)."""
        with self._condition:
            return len(self.messages)

    def wait_for(self, predicate: Callable[[Any], bool], timeout: float = 10.0,
                 since: int = 0, action: Optional[Callable[[], None]] = None,
                 every: float = 0.1) -> Optional[Any]:
        """
        Return the first message after index ``since`` that satisfies ``predicate``.

        ``action`` (e.g. publishing the input) runs at once and then every ``every`` seconds
        until then.  Return None after ``timeout`` seconds.
        """
        deadline = time.monotonic() + timeout
        checked = since
        next_action = time.monotonic()
        while True:
            now = time.monotonic()
            if action is not None and now >= next_action:
                action()
                next_action = now + every
            with self._condition:
                while checked < len(self.messages):
                    msg = self.messages[checked]
                    checked += 1
                    if predicate(msg):
                        return msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                wait = remaining if action is None else min(remaining,
                                                            next_action - time.monotonic())
                self._condition.wait(max(wait, 0.001))


class RosClient:
    """Own an rclpy context, a node and an executor thread for the tests of one module."""

    def __init__(self, name: str = 'serialdyn_test_client') -> None:
        """Initialise a private context (no signal handlers) and spin in a thread."""
        import threading

        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException
        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def subscribe(self, msg_type: Any, topic: str, qos: Any = 10) -> Inbox:
        """Return an :class:`Inbox` receiving ``topic``."""
        inbox = Inbox()
        self.node.create_subscription(msg_type, topic, inbox, qos)
        return inbox

    def publisher(self, msg_type: Any, topic: str, qos: Any = 10):
        """Return a publisher of ``topic``."""
        return self.node.create_publisher(msg_type, topic, qos)

    def call(self, srv_type: Any, name: str, request: Any = None,
             timeout: float = 30.0) -> Any:
        """Call a service and return the response (fail on timeout)."""
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise AssertionError(f'service {name} not available within {timeout} s')
            future = client.call_async(request if request is not None
                                       else srv_type.Request())
            deadline = time.monotonic() + timeout
            while not future.done():
                if time.monotonic() > deadline:
                    raise AssertionError(f'service {name} did not answer within {timeout} s')
                time.sleep(0.005)
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        """Stop spinning and shut the context down."""
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.context.try_shutdown()
        self._thread.join(timeout=2.0)


def wait_until(condition: Callable[[], bool], timeout: float, what: str,
               every: float = 0.02) -> None:
    """Poll ``condition`` until it holds; fail with ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(every)


def wait_for_service(ros: 'RosClient', process: 'Process', service: str,
                     timeout: float = 60.0) -> None:
    """Wait until ``service`` (a Trigger) is ready while ``process`` lives; assert it lives."""
    from std_srvs.srv import Trigger
    client = ros.node.create_client(Trigger, service)
    try:
        wait_until(lambda: client.service_is_ready() or not process.alive(), timeout,
                   f'{service} (log {process.log})')
    finally:
        ros.node.destroy_client(client)
    assert process.alive(), process.output()
