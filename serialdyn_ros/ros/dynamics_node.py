r"""
ROS 2 node ``dynamics_node``: publish the coupled dynamics terms and computed-torque efforts.

A thin adapter over the core: :func:`serialdyn_ros.core.pipeline.build_model` gives the
numeric model of the description, :class:`serialdyn_ros.core.joint_state.JointStateMerger`
merges the joint states, :class:`serialdyn_ros.core.control.ComputedTorque` computes the
efforts and :mod:`serialdyn_ros.core.value_checks` checks run-time parameter values.  The
parameters are one table (:mod:`serialdyn_ros.ros.parameters`), the statuses are built by
:mod:`serialdyn_ros.ros.diagnostics`, the model services and swaps live in
:mod:`serialdyn_ros.ros.model_service`.

For every ``joint_states`` update (one consistent merged state, coordinates mapped by name)
the node publishes, once each, with the model order of the coordinates (``~/coordinates``):

=================================  ==========  ==============================================
Topic                              Shape       Content
=================================  ==========  ==============================================
``~/inertia``                      N x N       :math:`M(q)`
``~/coriolis``                     N x N       :math:`C(q, \dot q)`
``~/gravity``                      N           :math:`G(q)`
``~/stiffness_forces``             N           :math:`K q`
``~/damping_forces``               N           :math:`D \dot q` (structural damping, friction)
``~/coupling/inertia_load``        nL x nL     :math:`M_{L/S}`
``~/coupling/inertia_coupling``    nL x nS     :math:`M_{cp}`
``~/commands``                     n_cmd       efforts in ``command_joints`` order (clamped)
``~/computed_torque``              n           ``JointState``: the same efforts for every
                                               actuated joint by name, stamped
=================================  ==========  ==============================================

The law is :math:`a_r = \ddot q_d + K_d(\dot q_d - \dot q) + K_p(q_d - q)` on the actuated
joints, and :math:`\tau` solves :math:`M \ddot q + C \dot q + K q + G = B \tau` with the
actuated accelerations :math:`a_r` at the measured modal state.

Conventions (also in the README):

* Matrices are row-major with ``layout.dim = [rows, cols]``; vectors have one dimension
  labelled ``coordinates`` (``joints`` for ``~/commands``).  The block rows are the large
  arm's coordinates and the columns of ``M_cp`` the small arm's (see ``~/coordinates``).
* Modal coordinates never received are 0; a message without velocities counts as zero
  velocity (reported in ``/diagnostics``).  Bad messages are skipped and counted.
* Nothing is published until every actuated joint has been received.  The terms are
  computed and published only on the topics that have a subscriber (checked at 20 Hz).
  When any actuated joint has not been updated for ``state_timeout`` seconds the node
  publishes one zero command (``~/commands`` all zero and ``~/computed_torque`` with zero
  efforts), then nothing until fresh joint states arrive; ``/diagnostics`` reports the
  stale joints.
* The reference is sampled at the ``joint_states`` stamp (the node clock when it is 0); a
  trajectory with a zero stamp starts when it is received.  Before any reference the node
  holds the first complete measured configuration.  ``~/reference`` is subscribed raw: the
  executor thread only hands the bytes to the reference thread
  (:mod:`serialdyn_ros.ros.reference_intake`), which decodes and converts them; the state
  path installs the result before its next sample.
* With ``prediction_time`` > 0 the law uses the state predicted that far ahead (second
  order, under the last efforts) and the reference at the stamp plus that time, which
  compensates the zero-order hold of a sampled loop; the terms are those of the measured
  state.
* Start-up and ``~/reload`` build a model that is not in the cache in a child process
  (:mod:`serialdyn_ros.ros.model_builder`): ``max_coordinates`` is checked first, every
  stage is logged with its time, SIGINT/SIGTERM stop it at once (exit code 0) and
  ``startup_timeout``/``reload_timeout`` bound it.  ``~/reload``, ``~/export`` and the
  robot description topic are the node's own entities served by second executor threads
  (:class:`serialdyn_ros.ros.service_thread.CallbackGroupThread`), so a reload never
  blocks the joint-state callback: the running model serves at full rate until the new one
  is swapped in on the main executor thread (by its 20 Hz timer).
* ``large_arm``/``small_arm`` may hold URDF XML instead of YAML (told apart by content);
  the ``<arm>_root_link``/``<arm>_tip_link`` parameters give the chain's ends (see
  :func:`serialdyn_ros.ros.common.load_description`).
* With ``small_arm_from_topic`` the small arm comes from URDF messages on that topic
  (``std_msgs/String``, reliable and transient local, as robot_state_publisher's
  ``robot_description``), received in the model thread: each new description is built
  as for a reload and swapped in like one, an identical one is ignored and a bad one is logged
  and refused (the running model stays).  Until the first one arrives there is no model:
  nothing is published but ``/diagnostics`` ("waiting for <topic>"), the services answer
  with ``success = false`` and a throttled log line repeats the wait.
"""

from __future__ import annotations

import gc
import json
import time
from typing import Any, Dict, Optional, Sequence, Tuple

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from serialdyn_ros.core.build_worker import BuildError
from serialdyn_ros.core.control import TERM_LIMIT
from serialdyn_ros.core.description import DescriptionError, System
from serialdyn_ros.core.joint_state import IGNORED, INVALID, READY, STATE_LIMIT
from serialdyn_ros.ros.common import (
    CHAIN_END_PARAMETERS, events_executor_available, load_description, run_node,
    stop_requested, usage_text)
from serialdyn_ros.ros.diagnostics import Diagnostics, NodeStatus
from serialdyn_ros.ros.dynamics_services import DynamicsServices, QueryContext
from serialdyn_ros.ros.model_builder import build_model_logged, LimitError
from serialdyn_ros.ros.model_service import ModelService
from serialdyn_ros.ros.modes_service import ModesContext, ModesService
from serialdyn_ros.ros.node_parameters import NodeParameters
from serialdyn_ros.ros.parameters import node_parameters, ParameterTable, Settings
from serialdyn_ros.ros.reference import TrajectoryError
from serialdyn_ros.ros.reference_intake import convert_receipt, Receipt, ReferenceIntake
from serialdyn_ros.ros.runtime import Runtime, StartupError
from serialdyn_ros.ros.service_thread import CallbackGroupThread

__all__ = ['DynamicsNode', 'main', 'StartupError', 'STATE_LIMIT']

NODE_NAME = 'dynamics_node'
USAGE = usage_text(NODE_NAME, (
    'Publish the coupled dynamics terms (M, C, G, K q, the coupling blocks) and '
    'computed-torque efforts of two serially connected arms for every joint_states '
    'message; the description comes from `system_file` (default: the embedded mobile '
    'manipulator).'), 'Services: ~/describe, ~/export, ~/reload, ~/modes (std_srvs/Trigger).')
WATCHDOG_PERIOD = 0.05
WAITING_LOG_PERIOD = 5.0


class DynamicsNode(NodeParameters, ModelService, Node):
    """Publish M, C, G, K q, the coupling blocks and computed-torque efforts."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs) -> None:
        """Declare every parameter, build the model and create the ROS interfaces."""
        super().__init__(node_name, **kwargs)
        self._table = ParameterTable(node_parameters())
        self._settings = Settings()
        self._status = NodeStatus()
        self._diagnostics = Diagnostics(self.get_name(), self._status)
        self._bypass_parameter_checks = False
        self._closing = False
        self._pending: Optional[Dict[str, Any]] = None
        self._declare_parameters()
        self.executor_kind = self._check_executor(self.get_parameter('executor').value)
        self._user_values: Dict[str, float] = {}
        self._init_model_service()
        # small_arm_from_topic: the topic, and the URDF text of the installed small arm
        self._topic = self._description_topic()
        self._description: Optional[str] = None
        # None until the first description arrives on the topic (then always a model)
        self._rt: Optional[Runtime] = None
        if not self._topic:
            runtime = self._build_runtime(what='start-up')
            reason = self._install_parameters(runtime, None)
            if reason:
                raise StartupError(reason)
            self._rt = runtime
        else:
            self._check_system_file()
        self._create_interfaces()
        self.add_pre_set_parameters_callback(self.pre_set_parameters_callback)
        self.add_on_set_parameters_callback(self.on_set_parameters_callback)
        self.add_post_set_parameters_callback(self.post_set_parameters_callback)
        if self._rt is not None:
            self._publish_coordinates()
            self.get_logger().info(self._ready_message(self._rt))
        else:
            self.get_logger().info(f'waiting for the small arm (URDF) on {self._topic}')
        # Keep the garbage collector off the long-lived objects (models, rclpy, sympy):
        # a full collection over them stalls the 1 kHz loop for milliseconds.
        gc.freeze()

    @staticmethod
    def _ready_message(runtime: Runtime) -> str:
        return (f'model {runtime.system.name!r} ready: {runtime.size} coordinates '
                f'({", ".join(runtime.coordinates)}), commands for '
                f'{", ".join(runtime.command_joints)}; loaded in {runtime.load_seconds:.2f} s')

    def _check_system_file(self) -> None:
        """Refuse to wait for the small arm when the rest of the description is bad."""
        self._load_description('', [name for name in CHAIN_END_PARAMETERS
                                    if name.startswith('large_arm')])

    def _load_description(self, small_arm: str, chain_ends: Sequence[str]
                          ) -> Tuple[Dict[Any, Any], System]:
        """Load system_file with large_arm, ``small_arm`` and the ``chain_ends`` parameters."""
        system_file = self.get_parameter('system_file').value
        ends = {name: self.get_parameter(name).value for name in chain_ends}
        try:
            doc, system = load_description(system_file, self.get_parameter('large_arm').value,
                                           small_arm, ends)
        except DescriptionError as error:
            raise StartupError(f'cannot load the system description '
                               f'({system_file or "default"}): {error}') from None
        for warning in system.warnings:
            self.get_logger().warning(warning)
        return doc, system

    def _description_topic(self) -> str:
        """Return the resolved ``small_arm_from_topic`` ('' = off); check the combination."""
        topic = self.get_parameter('small_arm_from_topic').value.strip()
        if not topic:
            return ''
        if self.get_parameter('small_arm').value.strip():
            raise StartupError('small_arm and small_arm_from_topic are both set: give the '
                               'small arm one way')
        try:
            return self.resolve_topic_name(topic)
        except Exception as error:  # noqa: B902 - rclpy's name errors have no common base
            raise StartupError(f'small_arm_from_topic: invalid topic name {topic!r}: '
                               f'{error}') from None

    def _check_executor(self, kind: str) -> str:
        if kind == 'events' and not events_executor_available():
            self.get_logger().warning('this rclpy has no EventsExecutor: using '
                                      'single_threaded')
            return 'single_threaded'
        return kind

    # -- model --------------------------------------------------------------------------
    def _build_runtime(self, small_arm: Optional[str] = None,
                       what: str = 'reload') -> Runtime:
        """
        Load the description parameters and load (cache hit) or build the model.

        ``small_arm`` (URDF text from the topic) replaces the ``small_arm`` parameter; with
        ``small_arm_from_topic`` it defaults to the installed description.  A build runs in
        a child process (:mod:`serialdyn_ros.ros.model_builder`): ``max_coordinates`` is
        checked first, the stages are logged, a shutdown stops it at once and
        ``startup_timeout`` (``what`` = 'start-up') or ``reload_timeout`` bounds it.
        """
        start = time.monotonic()
        if small_arm is None:
            small_arm = ((self._description or '') if self._topic
                         else self.get_parameter('small_arm').value)
        cache_dir = self.get_parameter('cache_dir').value
        doc, system = self._load_description(small_arm, CHAIN_END_PARAMETERS)
        settings = self._settings
        timeout, parameter = ((settings.startup_timeout, 'startup_timeout')
                              if what == 'start-up'
                              else (settings.reload_timeout, 'reload_timeout'))
        try:
            model, report = build_model_logged(
                doc, system, cache_dir=cache_dir, logger=self.get_logger(),
                max_coordinates=settings.max_coordinates, timeout=timeout,
                timeout_parameter=parameter, what=what, should_stop=self._stopping,
                route=self.get_parameter('route').value)
        except (LimitError, BuildError) as error:
            raise StartupError(str(error)) from None
        return Runtime(doc, system, model, report, self._settings.command_joints,
                       time.monotonic() - start, cache_dir)

    def _stopping(self) -> bool:
        """Return whether the node is being stopped (a build in progress then ends)."""
        return self._closing or stop_requested() or not self.context.ok()

    def _create_interfaces(self) -> None:
        depth = int(self.get_parameter('qos_depth').value)
        sensor = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                            reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=DurabilityPolicy.VOLATILE)
        reliable = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                              reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # No QoS-event handlers on the outputs: every waitable costs the executor time on
        # each wake-up (the node wakes 1000 times a second).
        quiet = PublisherEventCallbacks(use_default_callbacks=False)

        def pub(msg_type, topic, qos):
            return self.create_publisher(msg_type, topic, qos, event_callbacks=quiet)

        self._pub_commands = pub(Float64MultiArray, '~/commands', reliable)
        self._pub_torque = pub(JointState, '~/computed_torque', reliable)
        self._term_publishers = tuple(pub(Float64MultiArray, topic, reliable) for topic in (
            '~/inertia', '~/coriolis', '~/gravity', '~/stiffness_forces',
            '~/coupling/inertia_load', '~/coupling/inertia_coupling', '~/damping_forces'))
        self._wanted_terms = [False] * len(self._term_publishers)
        self._pub_coordinates = pub(String, '~/coordinates', latched)
        self._pub_diagnostics = pub(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(JointState, 'joint_states', self.joint_states_callback,
                                 sensor, event_callbacks=SubscriptionEventCallbacks(
                                     use_default_callbacks=False))
        # ~/reference raw: the state thread only hands the bytes to the reference thread,
        # which converts them; the state path installs the arrays (ros/reference_intake).
        self._reference_stats: Dict[str, Any] = {}
        self._intake = ReferenceIntake(self._convert_reference)
        self.create_subscription(JointTrajectory, '~/reference', self.reference_callback,
                                 reliable, raw=True,
                                 event_callbacks=SubscriptionEventCallbacks(
                                     use_default_callbacks=False))
        self.create_service(Trigger, '~/describe', self.describe_callback)
        self._diagnostics_period = float(self.get_parameter('diagnostics_period').value)
        self._next_diagnostics = time.monotonic() + self._diagnostics_period
        # One timer for the watchdog, the model swaps and /diagnostics: every entity costs
        # the executor time on each of its 1000 wake-ups a second.
        self.create_timer(WATCHDOG_PERIOD, self.timer_callback)
        self._start_worker()
        # ~/compute_dynamics and ~/inverse_dynamics: services of this node, answered in their
        # own thread (never on the state path, nor behind a reload).
        self._query_thread = CallbackGroupThread(self, 'serialdyn-queries')
        DynamicsServices(self._query_thread.create_service, self._query_context,
                         self.get_logger())
        ModesService(self._query_thread.create_service, self._modes_context, self.get_logger())
        self._query_thread.start()

    def _query_context(self) -> Optional[QueryContext]:
        """Return what ~/compute_dynamics and ~/inverse_dynamics answer from now."""
        rt = self._rt
        if rt is None:
            return None
        return QueryContext(rt.model, rt.law.solver, self._settings.max_effort,
                            self._settings.max_trajectory_points)

    def _modes_context(self) -> Optional[ModesContext]:
        """Return what ~/modes answers from now (a copy of the merged state)."""
        rt = self._rt
        if rt is None:
            return None
        return ModesContext(rt.model, rt.state.q.copy(), rt.ready, rt.system.name)

    def destroy_node(self) -> None:
        """Stop a build in progress, the query, reference and model threads, then destroy."""
        self._closing = True
        if getattr(self, '_intake', None) is not None:
            self._intake.stop()
        for name in ('_query_thread',):
            thread = getattr(self, name, None)
            if thread is not None:
                thread.stop()
                setattr(self, name, None)
        self._stop_worker()
        super().destroy_node()

    def _publish_coordinates(self) -> None:
        self._pub_coordinates.publish(String(data=json.dumps(self._rt.coordinates_document())))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # -- joint states -------------------------------------------------------------------
    def joint_states_callback(self, msg: JointState) -> None:
        """Merge a (partial) joint state by name; compute and publish on a full state."""
        start = time.perf_counter()
        self._diagnostics.inputs += 1
        rt = self._rt
        if rt is None:
            return
        state = rt.state
        now = time.monotonic()
        outcome = state.merge(msg.name, msg.position, msg.velocity, len(msg.effort), now)
        if outcome is INVALID:
            self.get_logger().warning(f'skipped a joint_states message: {state.last_problem} '
                                      f'({state.invalid_count} so far)',
                                      throttle_duration_sec=5.0)
            return
        if outcome is IGNORED or not state.ready:
            return                          # only unknown names, or not complete yet
        if outcome is READY:
            rt.reference.hold_at(state.q[state.required], forget=False)
            self.get_logger().info('all actuated joints received; holding ' + ', '.join(
                f'{n}={v:.4g}' for n, v in zip(rt.actuated, state.q[state.required])))
        timeout = self._settings.state_timeout
        if timeout > 0.0 and now - state.oldest_required() > timeout:
            return
        installed = rt.reference.take_offers()
        if installed:
            self._note_references(installed)
        try:
            self._update(rt, msg, start)
        except Exception as error:  # noqa: B902 - never crash on input; report instead
            self._status.count('errors')
            self._status.last_error = f'{type(error).__name__}: {error}'
            self.get_logger().error(f'update failed: {self._status.last_error}',
                                    throttle_duration_sec=5.0)

    def _update(self, rt: Runtime, msg: JointState, start: float) -> None:
        """Compute every output from the merged state and publish them (efforts first)."""
        stamp = msg.header.stamp
        t = stamp.sec + stamp.nanosec * 1e-9
        now = self._now()
        step = rt.law.step(rt.state.q, rt.state.qd, t if t != 0.0 else now,
                           rt.reference.sample, age=(now - t) if t != 0.0 else 0.0)
        status = self._status
        if step.problem:
            self._refuse(rt, step.problem, step.reason, stamp)
            if step.terms is None:
                return
        else:
            if step.saturated:
                status.count('saturated')
            self._pub_commands.publish(rt.out_commands.fill(step.command[rt.command_sel]))
            self._pub_torque.publish(rt.torque_message(step.command, stamp.sec,
                                                       stamp.nanosec))
            status.commanding = True
            status.refusal = ''
        if self._settings.publish_terms:
            self._publish_term_outputs(rt, rt.state.q, step.terms, rt.state.qd)
        self._diagnostics.updates += 1
        status.count('updates')
        status.stats.add(time.perf_counter() - start)

    def _refuse(self, rt: Runtime, problem: str, reason: str, stamp: Any) -> None:
        """Count a refused update; send one zero command (as a stale stop) if commanding."""
        status = self._status
        status.count(problem)
        status.refusal = reason
        if status.commanding:
            self._stop_commanding(rt, stamp)
            status.count('refused_stops')
            self.get_logger().error(f'update refused: {reason}; published a zero command, '
                                    'not commanding until a good update',
                                    throttle_duration_sec=5.0)
        else:
            self.get_logger().error(f'not commanding: {reason}', throttle_duration_sec=5.0)

    def _stop_commanding(self, rt: Runtime, stamp: Any = None) -> None:
        """
        Publish one zero command (``~/commands`` and ``~/computed_torque``).

        ``~/computed_torque`` is stamped ``stamp`` (the refused state's) or now.
        """
        self._status.commanding = False
        rt.law.stop()
        self._pub_commands.publish(rt.out_commands.fill(np.zeros(len(rt.command_joints))))
        if stamp is None:
            stamp = self.get_clock().now().to_msg()
        self._pub_torque.publish(rt.torque_message(np.zeros(len(rt.actuated)),
                                                   stamp.sec, stamp.nanosec))

    def _publish_term_outputs(self, rt: Runtime, q: np.ndarray,
                              terms: Tuple[np.ndarray, ...], qd: np.ndarray) -> None:
        """Publish M, C, G, K q, the blocks and D qd on the topics somebody subscribes to."""
        wanted = self._wanted_terms
        if not any(wanted):
            return
        values = list(terms)
        if wanted[4] or wanted[5]:
            blocks = rt.model.blocks(q)
            values += [blocks['M_LS'], blocks['M_cp']]
            if not max(np.abs(values[4]).max(initial=0.0),
                       np.abs(values[5]).max(initial=0.0)) <= TERM_LIMIT:
                self._status.count('non_finite')
                return
        else:
            values += [None, None]
        values.append(rt.model.damping_forces(qd) if wanted[6] else None)
        for pub, out, value, want in zip(self._term_publishers, rt.term_outputs, values,
                                         wanted):
            if want:
                pub.publish(out.fill(value))

    # -- reference ----------------------------------------------------------------------
    def reference_callback(self, data: bytes) -> None:
        """Hand a ~/reference message (raw CDR) to the reference thread (O(1))."""
        dropped = self._intake.submit(data, self._now(),
                                      self._status.counters.get('updates', 0))
        if dropped is not None:
            self._status.count('reference_dropped')
            self.get_logger().warning('references arrive faster than they are converted: '
                                      f'dropped the oldest waiting one (#{dropped.sequence})',
                                      throttle_duration_sec=5.0)

    def _convert_reference(self, receipt: Receipt) -> None:
        """Check and convert one ~/reference message (reference thread); offer it."""
        start = time.perf_counter()
        rt = self._rt
        try:
            if rt is None:
                raise TrajectoryError(f'no model yet (waiting for {self._topic})')
            entry, points = convert_receipt(rt.reference, receipt,
                                            self._settings.max_trajectory_points)
        except Exception as error:  # noqa: B902 - refuse, keep the old reference, report
            self._status.count('reference_rejected')
            self.get_logger().warning(f'rejected a reference: {error}',
                                      throttle_duration_sec=5.0)
            return
        rt.reference.offer(entry, receipt.sequence,
                           (receipt, points, time.perf_counter() - start))
        self._status.count('references')

    def _note_references(self, notes) -> None:
        """Record the last installed reference's figures (state thread)."""
        receipt, points, seconds = notes[-1]
        stats = self._reference_stats
        stats['installed'] = stats.get('installed', 0) + len(notes)
        stats['last'] = last = {
            'sequence': receipt.sequence, 'points': points, 'convert_ms': seconds * 1e3,
            'receipt_to_install_ms': (time.monotonic() - receipt.received_monotonic) * 1e3,
            'updates_before_install': (self._status.counters.get('updates', 0)
                                       - receipt.updates)}
        stats.setdefault('first', last)

    def reference_statistics(self) -> Dict[str, Any]:
        """Return the ~/reference figures for ~/describe."""
        intake = self._intake
        return {'received': intake.received, 'pending': intake.pending,
                'dropped': intake.dropped, **self._reference_stats}

    # -- watchdog and diagnostics --------------------------------------------------------
    def timer_callback(self) -> None:
        """Run the watchdog, install models, note term subscribers, publish /diagnostics."""
        if stop_requested() or not self.context.ok():
            return      # shutting down: the EventsExecutor may still fire a timer
        self._wanted_terms = [pub.get_subscription_count() > 0
                              for pub in self._term_publishers]
        self.swap_callback()
        if self._rt is not None:
            installed = self._rt.reference.take_offers()
            if installed:
                self._note_references(installed)
        if self._rt is None:
            self.get_logger().warning(f'waiting for the robot description on {self._topic} '
                                      '(no outputs until it arrives)',
                                      throttle_duration_sec=WAITING_LOG_PERIOD)
        self.watchdog_callback()
        now = time.monotonic()
        if now >= self._next_diagnostics:
            self._next_diagnostics = max(self._next_diagnostics + self._diagnostics_period,
                                         now)
            self.diagnostics_callback()

    def watchdog_callback(self) -> None:
        """Stop commanding (one zero command) when actuated joint states went stale."""
        rt = self._rt
        timeout = self._settings.state_timeout
        status = self._status
        if rt is None or timeout <= 0.0 or not rt.ready:
            status.stale_joints = ()
            return
        stale = rt.state.stale(time.monotonic(), timeout)
        status.stale_joints = stale
        if stale and status.commanding:
            self._stop_commanding(rt)
            status.count('stale_stops')
            self.get_logger().warning(f'joint_states stale for {", ".join(stale)} '
                                      f'(> {timeout} s): published a zero command, '
                                      'not commanding until fresh states arrive')

    def diagnostics_callback(self) -> None:
        """Publish /diagnostics: model, joint states, controller."""
        self._pub_diagnostics.publish(self._diagnostics.message(
            self._rt, self.get_clock().now().to_msg(), self._topic))


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run the node until SIGINT/SIGTERM (exit code 0); 1 if it cannot start."""
    return run_node(DynamicsNode, NODE_NAME, args, USAGE)


if __name__ == '__main__':
    raise SystemExit(main())
