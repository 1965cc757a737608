"""
Serve some of a node's callbacks from a second executor thread: slow services off the loop.

rclcpp adds a callback group to a second executor (``add_callback_group``); rclpy cannot
(ros2/rclpy#850), and its EventsExecutor ignores callback groups altogether, so a slow
service of the node would run on the thread of the state callbacks.  A
:class:`CallbackGroupThread` owns one callback group of the node: the services and
subscriptions created through it are ordinary entities *of the node* (``ros2 node info``
lists them, and they use the node's name, namespace and remappings), but they are taken
out of the node's entity lists, so the node's own executor never waits on them, and a
``SingleThreadedExecutor`` spun in the group's thread serves them instead.  Their callbacks
therefore run one at a time in that thread, in parallel with the node's executor (the GIL
is shared: anything CPU-heavy belongs in a child process, see
:mod:`serialdyn_ros.core.build_worker`).

Call :meth:`CallbackGroupThread.stop` before the node is destroyed: it stops the thread and
destroys the group's entities (the node does not know them any more).
"""

from __future__ import annotations

import threading
from typing import Any, Callable, List, Optional

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import qos_profile_services_default

SPIN_TIMEOUT = 0.25       # s: the longest a stop waits for the thread to notice
JOIN_TIMEOUT = 5.0        # s: the longest stop() waits for a running callback


class _Entities:
    """The view of a node that the group's executor spins: only the group's entities."""

    def __init__(self, node: Any) -> None:
        self.context = node.context
        self.executor = None
        self.subscriptions: List[Any] = []
        self.services: List[Any] = []
        self.timers: List[Any] = []
        self.clients: List[Any] = []
        self.guards: List[Any] = []
        self.waitables: List[Any] = []


class CallbackGroupThread:
    """Serve a callback group of ``node`` from its own thread (see the module docstring)."""

    def __init__(self, node: Any, name: str) -> None:
        """Prepare the group; :meth:`start` starts the thread."""
        self.node = node
        self.name = name
        self.group = MutuallyExclusiveCallbackGroup()
        self._entities = _Entities(node)
        self._executor: Optional[SingleThreadedExecutor] = None
        self._thread: Optional[threading.Thread] = None
        self.error: Optional[BaseException] = None

    def create_service(self, srv_type: Any, name: str, callback: Callable[[Any, Any], Any],
                       qos_profile: Any = qos_profile_services_default) -> Any:
        """Create a service of the node, served by this thread."""
        service = self.node.create_service(srv_type, name, callback, qos_profile=qos_profile,
                                           callback_group=self.group)
        self.node._services.remove(service)      # the node's executor must not take it
        self._entities.services.append(service)
        self._wake()
        return service

    def create_subscription(self, msg_type: Any, topic: str, callback: Callable[[Any], None],
                            qos_profile: Any) -> Any:
        """Create a subscription of the node, served by this thread."""
        subscription = self.node.create_subscription(msg_type, topic, callback, qos_profile,
                                                     callback_group=self.group)
        self.node._subscriptions.remove(subscription)
        self._entities.subscriptions.append(subscription)
        self._wake()
        return subscription

    def _wake(self) -> None:
        if self._executor is not None:
            self._executor.wake()

    def start(self) -> None:
        """Start serving in a daemon thread."""
        self._executor = SingleThreadedExecutor(context=self.node.context)
        self._executor.add_node(self._entities)
        self._thread = threading.Thread(target=self._spin, name=self.name, daemon=True)
        self._thread.start()

    @property
    def thread(self) -> Optional[threading.Thread]:
        """Return the serving thread (None before :meth:`start`)."""
        return self._thread

    def _spin(self) -> None:
        executor = self._executor
        try:
            while self.node.context.ok() and self._executor is executor:
                executor.spin_once(timeout_sec=SPIN_TIMEOUT)
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        except Exception as error:  # noqa: B902 - a stop during the wait-set set-up
            if self.node.context.ok() and self._executor is executor:
                self.error = error
                self.node.get_logger().error(f'{self.name} thread stopped: {error}')

    def stop(self) -> None:
        """Stop the thread (waiting for a running callback) and destroy the entities."""
        executor, self._executor = self._executor, None
        if executor is not None:
            executor.wake()
            if self._thread is not None:
                self._thread.join(JOIN_TIMEOUT)
            executor.shutdown(timeout_sec=1.0)
        for entity in self._entities.services + self._entities.subscriptions:
            try:
                entity.destroy()
            except Exception:  # noqa: B902 - already destroyed with the context
                pass
        self._entities.services.clear()
        self._entities.subscriptions.clear()
