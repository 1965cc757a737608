r"""
ROS 2 node ``dynamics_node``: publish the coupled dynamics terms and computed-torque efforts.

A thin adapter over the core: :func:`serialdyn_ros.core.pipeline.build_model` gives the
numeric model of the description, :mod:`serialdyn_ros.core.control` the computed-torque
law.  For every ``joint_states`` update (one consistent merged state, coordinates mapped by
name) the node publishes, once each, with the model order of the coordinates (``~/coordinates``):

=================================  ==========  ==============================================
Topic                              Shape       Content
=================================  ==========  ==============================================
``~/inertia``                      N x N       :math:`M(q)`
``~/coriolis``                     N x N       :math:`C(q, \dot q)`
``~/gravity``                      N           :math:`G(q)`
``~/stiffness_forces``             N           :math:`K q`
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
  holds the first complete measured configuration.
* With ``prediction_time`` > 0 the law uses the state predicted that far ahead (second
  order, under the last efforts) and the reference at the stamp plus that time, which
  compensates the zero-order hold of a sampled loop; the terms are those of the measured
  state.
* ``~/reload`` and ``~/export`` are served by a helper node ``<name>_worker`` in its own
  thread (so that deriving or printing never blocks the joint-state callback); the new
  model is swapped in on the main executor thread (by its 20 Hz timer).
* ``large_arm``/``small_arm`` may hold URDF XML instead of YAML (told apart by content);
  the ``<arm>_root_link``/``<arm>_tip_link`` parameters give the chain's ends (see
  :func:`serialdyn_ros.ros.common.load_description`).
* With ``small_arm_from_topic`` the small arm comes from URDF messages on that topic
  (``std_msgs/String``, reliable and transient local, as robot_state_publisher's
  ``robot_description``), received by the worker node: each new description is derived
  there and swapped in like a reload, an identical one is ignored and a bad one is logged
  and refused (the running model stays).  Until the first one arrives there is no model:
  nothing is published but ``/diagnostics`` ("waiting for <topic>"), the services answer
  with ``success = false`` and a throttled log line repeats the wait.
"""

from __future__ import annotations

import array
import gc
import json
import math
import queue
import threading
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult)
import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from serialdyn_ros.core import cache
from serialdyn_ros.core.control import (
    actuated_indices, broadcast_gains, DEFAULT_MAX_CONDITION, InverseDynamicsSolver,
    reference_acceleration, SingularityError)
from serialdyn_ros.core.description import DescriptionError, System
from serialdyn_ros.core.expressions import evaluate
from serialdyn_ros.core.evaluate import NumericModel
from serialdyn_ros.core.pipeline import build_model, BuildReport, symbolic_model
from serialdyn_ros.core.queries import DEFAULT_MAX_POINTS
from serialdyn_ros.core.simulate import taylor_prediction
from serialdyn_ros.core.urdf import is_urdf_text
from serialdyn_ros.ros.common import (
    ArrayMessage, CHAIN_END_PARAMETERS, default_cache_dir, default_system_file,
    document_hash, events_executor_available, EXECUTORS, load_description, run_node,
    SerializedTemplate, time_to_seconds, TimingStats, usage_text)
from serialdyn_ros.ros.dynamics_services import DynamicsServices, QueryContext
from serialdyn_ros.ros.modes_service import ModesContext, ModesService
from serialdyn_ros.ros.reference import ReferenceTracker, TrajectoryError
from serialdyn_ros.ros.service_thread import CallbackGroupThread

NODE_NAME = 'dynamics_node'
USAGE = usage_text(NODE_NAME, (
    'Publish the coupled dynamics terms (M, C, G, K q, the coupling blocks) and '
    'computed-torque efforts of two serially connected arms for every joint_states '
    'message; the description comes from `system_file` (default: the embedded mobile '
    'manipulator).'), 'Services: ~/describe, ~/export, ~/reload, ~/modes (std_srvs/Trigger).')
VALUE_PREFIX = 'values.'
DEFAULT_KP = 100.0
DEFAULT_KD = 20.0
EXPORT_TERMS = ('M_cp', 'M_LS', 'M', 'G', 'K', 'B')
EXPORT_LEVELS = ('none', 'fast', 'full')
WATCHDOG_PERIOD = 0.05
# |position| and |velocity| above this (m, rad, m/s, rad/s, modal units) are refused: no
# robot gets there, and squares of such values overflow the terms to inf.
STATE_LIMIT = 1e6
NAME_CACHE_LIMIT = 64
SWAP_TIMEOUT = 30.0
WAITING_LOG_PERIOD = 5.0
_NEVER = -math.inf


class StartupError(RuntimeError):
    """Report a configuration the node cannot start with (the message says why)."""


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{name} must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value}')
    return value


def _numbers(value: Any, name: str) -> List[float]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [_number(value, name)]
    if value is None:
        return []
    try:
        items = list(value)
    except TypeError:
        raise ValueError(f'{name} must be a number or a list of numbers') from None
    return [_number(v, f'{name}[{i}]') for i, v in enumerate(items)]


def _strings(value: Any, name: str) -> List[str]:
    if value is None:
        return []
    if isinstance(value, str) or not all(isinstance(v, str) for v in value):
        raise ValueError(f'{name} must be a list of strings')
    return list(value)


class Runtime:
    """Hold everything derived from one description; replaced as a whole on reload."""

    def __init__(self, doc: Dict[Any, Any], system: System, model: NumericModel,
                 report: BuildReport, command_joints: List[str], load_seconds: float,
                 cache_dir: str) -> None:
        """Index the coordinates, preallocate the messages and the merged state."""
        self.doc = doc
        self.system = system
        self.model = model
        self.load_seconds = load_seconds
        self.loaded_at = time.time()
        self.cache_dir = cache_dir
        self.description_hash = document_hash(doc)
        self.report = report
        self.build_seconds = dict(report.seconds)
        self.derivation_seconds = report.derivation_seconds
        self.cache_status = report.cache_status
        self.cache_note = report.cache_note
        self.coordinates = tuple(model.coordinates)
        self.actuated = tuple(model.actuated)
        n = len(self.coordinates)
        self.size = n
        self.index = {name: i for i, name in enumerate(self.coordinates)}
        self.r = actuated_indices(self.coordinates, self.actuated)
        self.r_sel = slice(None) if np.array_equal(self.r, np.arange(n)) else self.r
        self.modal = tuple(c for c in self.coordinates if c not in set(self.actuated))
        self.large = tuple(system.large_arm.coordinate_names)
        self.small = tuple(system.small_arm.coordinate_names)
        if not command_joints:
            command_joints = list(self.actuated)
        unknown = [j for j in command_joints if j not in self.actuated]
        if unknown:
            raise StartupError(
                f'command_joints: {", ".join(unknown)} not actuated by the model '
                f'{system.name!r} (actuated joints: {", ".join(self.actuated)})')
        if len(set(command_joints)) != len(command_joints):
            raise StartupError('command_joints: names must be unique')
        self.command_joints = tuple(command_joints)
        actuated_pos = {name: i for i, name in enumerate(self.actuated)}
        self.command_index = np.array([actuated_pos[j] for j in self.command_joints], dtype=int)
        self.command_sel = (slice(None) if self.command_joints == self.actuated
                            else self.command_index)
        # merged joint state
        self.q = np.zeros(n)
        self.qd = np.zeros(n)
        self.received = np.zeros(n, dtype=bool)
        self.last_rx = np.full(n, _NEVER)
        self.no_velocity = np.zeros(n, dtype=bool)
        self.ready = False
        self.name_cache: Dict[Tuple[str, ...], Tuple[np.ndarray, np.ndarray]] = {}
        self.reference = ReferenceTracker(self.actuated)
        self.applied = np.zeros(len(self.actuated))
        self._terms = (model.create_data(), model.create_data())
        self.refresh_constants()
        # preallocated outputs
        n_large, n_small = len(self.large), len(self.small)
        self.out_inertia = ArrayMessage((n, n))
        self.out_coriolis = ArrayMessage((n, n))
        self.out_gravity = ArrayMessage((n,))
        self.out_stiffness = ArrayMessage((n,))
        self.out_load = ArrayMessage((n_large, n_large))
        self.out_coupling = ArrayMessage((n_large, n_small))
        self.term_outputs = (self.out_inertia, self.out_coriolis, self.out_gravity,
                             self.out_stiffness, self.out_load, self.out_coupling)
        self.out_commands = ArrayMessage((len(self.command_joints),), label='joints')
        torque = JointState()
        torque.name = list(self.actuated)
        torque.effort = array.array('d', bytes(8 * len(self.actuated)))
        self.out_torque = SerializedTemplate(torque, ['effort'], stamp=True)
        self.export_cache: Dict[Tuple[Tuple[str, ...], str], str] = {}
        self.export_lock = threading.Lock()

    def terms(self, q: np.ndarray, qd: np.ndarray, slot: int = 0) -> Tuple[np.ndarray, ...]:
        """
        Return ``(M, C, G, K q, h, finite)`` at one state, ``h = C qd + K q + G``.

        Uses the model's fused ``evaluate`` into preallocated workspace ``slot`` (0: measured
        state, 1: predicted state), overwritten by the next call.
        """
        out = self._terms[slot]
        self.model.evaluate(q, qd, out=out)
        return (out.M, out.C, out.G, out.stiffness_forces, out.tau,
                math.isfinite(out.buffer.sum()))

    def refresh_constants(self, max_condition: Optional[float] = None) -> None:
        """Re-read ``K`` and ``B`` after the parameter values changed."""
        self.K = self.model.stiffness_matrix()
        self.B = self.model.input_matrix()
        previous = getattr(self, 'solver', None)
        bound = max_condition if max_condition is not None else (
            previous.max_condition if previous is not None else DEFAULT_MAX_CONDITION)
        self.solver = InverseDynamicsSolver(self.size, self.r, self.model.input_matrix(),
                                            bound)

    def map_names(self, names: Tuple[str, ...]) -> Tuple[Any, Any, int]:
        """
        Return ``(message index, coordinate index, count)`` of the known names (cached).

        The indices are slices when the message lists every coordinate in model order (the
        common case, assigned without fancy indexing).
        """
        entry = self.name_cache.get(names)
        if entry is None:
            if names == self.coordinates:
                entry = (slice(None), slice(None), len(names))
            else:
                src, dst = [], []
                for i, name in enumerate(names):
                    j = self.index.get(name)
                    if j is not None:
                        src.append(i)
                        dst.append(j)
                entry = (np.array(src, dtype=int), np.array(dst, dtype=int), len(dst))
            if len(self.name_cache) >= NAME_CACHE_LIMIT:
                self.name_cache.clear()
            self.name_cache[names] = entry
        return entry

    def torque_message(self, tau: np.ndarray, sec: int, nanosec: int) -> Any:
        """Return the ``~/computed_torque`` JointState (bytes or message) for ``tau``."""
        out = self.out_torque
        if out.ok:
            np.copyto(out.views['effort'], tau)
            out.set_stamp(sec, nanosec)
            return out.payload()
        msg = out.msg
        msg.effort = array.array('d', np.asarray(tau, dtype=float).tobytes())
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        return msg

    def coordinates_document(self) -> Dict[str, Any]:
        """Return the coordinate order and roles (published on ``~/coordinates``)."""
        return {'system': self.system.name, 'coordinates': list(self.coordinates),
                'actuated': list(self.actuated), 'modal': list(self.modal),
                'command_joints': list(self.command_joints),
                'large_coordinates': list(self.large), 'small_coordinates': list(self.small),
                'inertia_load': {'rows': list(self.large), 'cols': list(self.large)},
                'inertia_coupling': {'rows': list(self.large), 'cols': list(self.small)}}


class _Swap:
    """Carry a derived runtime (and its small arm's URDF text) to the executor thread."""

    def __init__(self, runtime: Runtime, description: Optional[str] = None) -> None:
        self.runtime = runtime
        self.description = description
        self.done = threading.Event()
        self.ok = False
        self.message = ''


class DynamicsNode(Node):
    """Publish M, C, G, K q, the coupling blocks and computed-torque efforts."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs) -> None:
        """Declare every parameter, build the model and create the ROS interfaces."""
        super().__init__(node_name, **kwargs)
        self._declare_static_parameters()
        self._bypass_parameter_checks = False
        self._counters: Dict[str, int] = {}
        self._invalid_reasons: Dict[str, int] = {}
        self._period_inputs = 0
        self._period_updates = 0
        self._period_start = time.monotonic()
        self._stats = TimingStats()
        self._started = time.monotonic()
        self._commanding = False
        self._stale_joints: Tuple[str, ...] = ()
        self._last_error = ''
        self._reload_errors = 0
        self._reloads = 0
        self._last_reload_message = ''
        self._swaps: 'queue.Queue[_Swap]' = queue.Queue()
        self._read_dynamic_parameters()
        self.executor_kind = self._check_executor(self.get_parameter('executor').value)
        self._user_values: Dict[str, float] = {}
        # small_arm_from_topic: the topic, and the URDF text of the installed small arm
        self._topic = self._description_topic()
        self._description: Optional[str] = None
        # None until the first description arrives on the topic (then always a model)
        self._rt: Optional[Runtime] = None
        if not self._topic:
            runtime = self._build_runtime()
            self._declare_value_parameters(runtime, {})
            self._apply_startup_values(runtime)
            self._rt = runtime
        else:
            self._check_system_file()
        self._create_interfaces()
        self.add_on_set_parameters_callback(self.parameters_callback)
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

    # -- parameters ---------------------------------------------------------------------
    def _declare_static_parameters(self) -> None:
        def desc(text: str, read_only: bool = False, dynamic: bool = False,
                 **extra) -> ParameterDescriptor:
            return ParameterDescriptor(description=text, read_only=read_only,
                                       dynamic_typing=dynamic, **extra)

        reload_note = ' Read-only: changes need a restart; ~/reload re-reads it.'
        self.declare_parameter('system_file', default_system_file(), desc(
            'System description YAML: an absolute path or package://<pkg>/<path>. Default: '
            "the package's config/mobile_manipulator.yaml." + reload_note, True))
        for arm in ('large_arm', 'small_arm'):
            self.declare_parameter(arm, '', desc(
                f'Inline YAML of the {arm} section, or URDF XML (text starting with "<"); '
                'when set it replaces the one in system_file.' + reload_note, True))
        for name in CHAIN_END_PARAMETERS:
            arm, _, end = name.partition('_arm_')
            self.declare_parameter(name, '', desc(
                f"URDF link at the {end.split('_')[0]} of the {arm} arm's chain, for an arm "
                "given by a URDF ('' = from system_file's section if it is URDF-based, else "
                "the URDF's root link / the end of an unbranched chain)." + reload_note,
                True))
        self.declare_parameter('small_arm_from_topic', '', desc(
            'Topic (std_msgs/String, transient local, e.g. /robot_description) whose URDF '
            'gives the small arm; each new message re-derives and swaps the model. "" = off. '
            'Read-only.', True))
        self.declare_parameter('cache_dir', default_cache_dir(), desc(
            'Directory of the derived-model cache ("" = no cache).' + reload_note, True))
        self.declare_parameter('command_joints', [], desc(
            'Joint order of ~/commands (default: the actuated joints in model order); '
            'every name must be actuated by the model. Read-only.', True, True))
        self.declare_parameter('qos_depth', 100, desc(
            'History depth of the subscriptions and publishers: joint_states that arrive '
            'while a callback runs wait in it (100 = 0.1 s at 1 kHz before one is lost). '
            'Read-only.', True,
            integer_range=[IntegerRange(from_value=1, to_value=10000, step=1)]))
        self.declare_parameter('gravity', [], desc(
            'Gravity [gx, gy, gz] in m/s^2 overriding the description; [] = from the '
            'description (with the current values.*). Changeable at run time.', dynamic=True))
        self.declare_parameter('kp', [DEFAULT_KP], desc(
            'Proportional gains (1/s^2): one per actuated joint in model order, or one for '
            'all. Changeable at run time.', dynamic=True))
        self.declare_parameter('kd', [DEFAULT_KD], desc(
            'Derivative gains (1/s): one per actuated joint in model order, or one for all. '
            'Changeable at run time.', dynamic=True))
        self.declare_parameter('publish_terms', True, desc(
            'Publish M, C, G, K q and the coupling blocks (false: only the efforts).'))
        self.declare_parameter('max_effort', 0.0, desc(
            'Clamp each command to +-max_effort (N or N m); 0 = unlimited.', dynamic=True))
        self.declare_parameter('state_timeout', 0.5, desc(
            'Seconds without joint_states for an actuated joint after which one zero command '
            'is published and commanding stops until fresh states arrive; 0 = never.',
            dynamic=True))
        self.declare_parameter('prediction_time', 0.0, desc(
            'Seconds ahead at which the law is evaluated: the measured state is propagated '
            '(second order, with the last efforts) and the reference sampled that much later. '
            'Half the command period compensates the zero-order hold of a sampled loop; '
            '0 = the measured state.', dynamic=True))
        self.declare_parameter('max_condition', DEFAULT_MAX_CONDITION, desc(
            'Refuse to command when the condition number of M exceeds this.', dynamic=True))
        self.declare_parameter('export_simplify', 'none', desc(
            'Simplification of ~/export: none, fast or full (fast/full can take minutes).'))
        self.declare_parameter('export_terms', list(EXPORT_TERMS), desc(
            'Terms returned by ~/export (M_cp, M_LS, M_L, M_S, M, C, G, K, B).',
            dynamic=True))
        self.declare_parameter('executor', 'events', desc(
            "Executor of the node's callbacks: events (rclpy's EventsExecutor: the least "
            "time per message) or single_threaded (rclpy's default executor). Read-only.",
            True,
            additional_constraints='one of: ' + ', '.join(EXECUTORS)))
        self.declare_parameter('max_trajectory_points', DEFAULT_MAX_POINTS, desc(
            'Most points of one ~/inverse_dynamics request (a longer one is refused).',
            integer_range=[IntegerRange(from_value=1, to_value=1000000, step=1)]))
        self.declare_parameter('diagnostics_period', 1.0, desc(
            'Seconds between /diagnostics messages. Read-only.', True,
            floating_point_range=[FloatingPointRange(from_value=0.05, to_value=60.0)]))

    def _read_dynamic_parameters(self) -> None:
        try:
            self._kp_values = _numbers(self.get_parameter('kp').value, 'kp')
            self._kd_values = _numbers(self.get_parameter('kd').value, 'kd')
            self._gravity = self._check_gravity(self.get_parameter('gravity').value)
            self._max_effort = self._check_non_negative(
                self.get_parameter('max_effort').value, 'max_effort')
            self._state_timeout = self._check_non_negative(
                self.get_parameter('state_timeout').value, 'state_timeout')
            self._prediction = self._check_prediction(self.get_parameter('prediction_time').value)
            self._max_condition = self._check_condition_bound(
                self.get_parameter('max_condition').value)
            self._publish_terms = bool(self.get_parameter('publish_terms').value)
            self._export_level = self._check_level(self.get_parameter('export_simplify').value)
            self._export_terms = self._check_terms(self.get_parameter('export_terms').value)
            self._command_joints = _strings(self.get_parameter('command_joints').value,
                                            'command_joints')
        except ValueError as error:
            raise StartupError(str(error)) from None

    def _check_executor(self, kind: Any) -> str:
        if kind not in EXECUTORS:
            raise StartupError(f'parameter executor: {kind!r} is not one of '
                               f'{", ".join(EXECUTORS)}')
        if kind == 'events' and not events_executor_available():
            self.get_logger().warning('this rclpy has no EventsExecutor: using '
                                      'single_threaded')
            return 'single_threaded'
        return kind

    @staticmethod
    def _check_gravity(value: Any) -> Optional[np.ndarray]:
        values = _numbers(value, 'gravity')
        if not values:
            return None
        if len(values) != 3:
            raise ValueError(f'gravity must have 3 values (or none), got {len(values)}')
        return np.array(values)

    @staticmethod
    def _check_non_negative(value: Any, name: str) -> float:
        value = _number(value, name)
        if value < 0.0:
            raise ValueError(f'{name} must be >= 0, got {value}')
        return value

    @staticmethod
    def _check_prediction(value: Any) -> float:
        value = _number(value, 'prediction_time')
        if not 0.0 <= value <= 0.1:
            raise ValueError(f'prediction_time must be in [0, 0.1] s, got {value}')
        return value

    @staticmethod
    def _check_condition_bound(value: Any) -> float:
        value = _number(value, 'max_condition')
        if not value > 1.0:
            raise ValueError(f'max_condition must be > 1, got {value}')
        return value

    @staticmethod
    def _check_level(value: Any) -> str:
        if value not in EXPORT_LEVELS:
            raise ValueError(f'export_simplify must be one of {", ".join(EXPORT_LEVELS)}, '
                             f'got {value!r}')
        return value

    @staticmethod
    def _check_terms(value: Any) -> Tuple[str, ...]:
        names = _strings(value, 'export_terms')
        allowed = ('M_cp', 'M_LS', 'M_L', 'M_S', 'M', 'C', 'G', 'K', 'B')
        bad = [n for n in names if n not in allowed]
        if bad or not names:
            raise ValueError(f'export_terms must be a non-empty list of {", ".join(allowed)}'
                             + (f'; unknown: {", ".join(bad)}' if bad else ''))
        return tuple(names)

    def _declare_value_parameters(self, runtime: Runtime, keep: Dict[str, float]) -> None:
        """Declare ``values.<symbol>`` for every parameter of the description."""
        defaults = runtime.system.parameters
        for name in runtime.model.parameter_names:
            full = VALUE_PREFIX + name
            if self.has_parameter(full):
                continue
            self.declare_parameter(full, float(keep.get(name, defaults[name])),
                                   ParameterDescriptor(
                                       description=f'Value of the description parameter '
                                                   f'{name!r} (default {defaults[name]!r}); '
                                                   'changeable at run time without '
                                                   're-deriving.',
                                       dynamic_typing=True))

    def _apply_startup_values(self, runtime: Runtime) -> None:
        values = {}
        defaults = runtime.system.parameters
        for name in runtime.model.parameter_names:
            raw = self.get_parameter(VALUE_PREFIX + name).value
            try:
                values[name] = _number(raw, VALUE_PREFIX + name)
            except ValueError as error:
                raise StartupError(str(error)) from None
            if values[name] != float(defaults[name]):
                self._user_values[name] = values[name]
        reason = self._try_values(runtime, values, self._gravity, check_only=False)
        if reason:
            raise StartupError(reason)
        try:
            kp = broadcast_gains(self._kp_values, len(runtime.actuated), 'kp')
            kd = broadcast_gains(self._kd_values, len(runtime.actuated), 'kd')
        except ValueError as error:
            raise StartupError(f'{error} (actuated joints: {", ".join(runtime.actuated)})') \
                from None
        self._kp, self._kd = kp, kd

    def _gravity_for(self, runtime: Runtime, values: Dict[str, float],
                     override: Optional[np.ndarray]) -> np.ndarray:
        if override is not None:
            return override
        return np.array([evaluate(g, values, f'gravity[{i}]')
                         for i, g in enumerate(runtime.system.gravity)])

    def _try_values(self, runtime: Runtime, values: Dict[str, float],
                    gravity: Optional[np.ndarray], check_only: bool,
                    max_condition: Optional[float] = None) -> str:
        """
        Validate parameter values (and gravity) on ``runtime``; apply them unless refused.

        Return '' when applied, else the reason.  The checks: finite numbers; the
        description still valid with these values as defaults (non-negative masses,
        physical inertias, positive beam data); M positive definite with a condition
        number below max_condition at the current state.
        """
        system = runtime.system
        running = {name: value for name, value in runtime.model.values.items()
                   if name in system.parameters}
        try:
            checked = system.with_values({**running, **values})   # reads no file
            g = self._gravity_for(runtime, {**runtime.model.values, **values}, gravity)
        except (DescriptionError, ValueError) as error:
            return f'invalid value: {error}'
        bound = self._max_condition if max_condition is None else max_condition
        model = runtime.model
        try:
            model = model.with_values(values, gravity=g)
            q = runtime.q if runtime.ready else np.zeros(runtime.size)
            M = model.mass_matrix(q)
            eig = np.linalg.eigvalsh(M)
            K_eig = np.linalg.eigvalsh(0.5 * (model.stiffness_matrix()
                                              + model.stiffness_matrix().T))
            if not np.all(np.isfinite(M)) or not eig[0] > 0.0:
                reason = 'M would not be positive definite at the current state'
            elif eig[-1] / eig[0] > bound:
                reason = (f'M would be near-singular at the current state (condition number '
                          f'{eig[-1] / eig[0]:.3g} > max_condition {bound:.3g})')
            elif K_eig.size and K_eig[0] < -1e-9 * max(1.0, abs(K_eig[-1])):
                reason = 'the stiffness matrix K would not be positive semi-definite'
            else:
                reason = ''
        except (ValueError, KeyError, ArithmeticError) as error:
            reason = f'invalid value: {error}'
        if not reason and not check_only:
            runtime.model = model
            runtime.refresh_constants(bound)
            for warning in set(checked.warnings) - set(system.warnings):
                self.get_logger().warning(warning)
        return reason

    def parameters_callback(self, params: List[Parameter]) -> SetParametersResult:
        """Validate run-time parameter changes; apply them all or refuse with a reason."""
        if self._bypass_parameter_checks:
            return SetParametersResult(successful=True)
        rt = self._rt
        updates: Dict[str, Any] = {}
        values: Dict[str, float] = {}
        try:
            for param in params:
                name, value = param.name, param.value
                if name.startswith(VALUE_PREFIX):
                    symbol = name[len(VALUE_PREFIX):]
                    if rt is None:
                        raise ValueError(f'{name}: no model yet (waiting for {self._topic})')
                    if symbol not in rt.model.values:
                        raise ValueError(f'{name}: not a parameter of the current model')
                    values[symbol] = _number(value, name)
                elif name == 'gravity':
                    updates['gravity'] = self._check_gravity(value)
                elif name in ('kp', 'kd'):
                    # without a model the gains are checked when the model arrives
                    updates[name] = None if rt is None else broadcast_gains(
                        _numbers(value, name), len(rt.actuated), name)
                    updates[name + '_values'] = _numbers(value, name)
                elif name in ('max_effort', 'state_timeout'):
                    updates[name] = self._check_non_negative(value, name)
                elif name == 'prediction_time':
                    updates[name] = self._check_prediction(value)
                elif name == 'max_condition':
                    updates[name] = self._check_condition_bound(value)
                elif name == 'publish_terms':
                    if not isinstance(value, bool):
                        raise ValueError('publish_terms must be a bool')
                    updates[name] = value
                elif name == 'export_simplify':
                    updates[name] = self._check_level(value)
                elif name == 'export_terms':
                    updates[name] = self._check_terms(value)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        if values or 'gravity' in updates or 'max_condition' in updates:
            gravity = updates.get('gravity', self._gravity)
            bound = updates.get('max_condition', self._max_condition)
            reason = '' if rt is None else self._try_values(rt, values, gravity,
                                                            check_only=False,
                                                            max_condition=bound)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            self._gravity = gravity
            self._user_values.update(values)
        self._apply_updates(updates)
        return SetParametersResult(successful=True)

    def _apply_updates(self, updates: Dict[str, Any]) -> None:
        if 'kp' in updates:
            self._kp, self._kp_values = updates['kp'], updates['kp_values']
        if 'kd' in updates:
            self._kd, self._kd_values = updates['kd'], updates['kd_values']
        if 'max_condition' in updates:
            self._max_condition = updates['max_condition']
            if self._rt is not None:
                self._rt.solver.max_condition = self._max_condition
        if 'max_effort' in updates:
            self._max_effort = updates['max_effort']
        if 'state_timeout' in updates:
            self._state_timeout = updates['state_timeout']
        if 'prediction_time' in updates:
            self._prediction = updates['prediction_time']
        if 'publish_terms' in updates:
            self._publish_terms = updates['publish_terms']
        if 'export_simplify' in updates:
            self._export_level = updates['export_simplify']
        if 'export_terms' in updates:
            self._export_terms = updates['export_terms']

    # -- model --------------------------------------------------------------------------
    def _build_runtime(self, small_arm: Optional[str] = None) -> Runtime:
        """
        Load the description parameters and derive (or load) the model.

        ``small_arm`` (URDF text from the topic) replaces the ``small_arm`` parameter; with
        ``small_arm_from_topic`` it defaults to the installed description.
        """
        start = time.monotonic()
        if small_arm is None:
            small_arm = ((self._description or '') if self._topic
                         else self.get_parameter('small_arm').value)
        cache_dir = self.get_parameter('cache_dir').value
        doc, system = self._load_description(small_arm, CHAIN_END_PARAMETERS)
        model, report = build_model(system, cache_dir=cache_dir or None)
        return Runtime(doc, system, model, report, self._command_joints,
                       time.monotonic() - start, cache_dir)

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
        self._pub_inertia = pub(Float64MultiArray, '~/inertia', reliable)
        self._pub_coriolis = pub(Float64MultiArray, '~/coriolis', reliable)
        self._pub_gravity = pub(Float64MultiArray, '~/gravity', reliable)
        self._pub_stiffness = pub(Float64MultiArray, '~/stiffness_forces', reliable)
        self._pub_load = pub(Float64MultiArray, '~/coupling/inertia_load', reliable)
        self._pub_coupling = pub(Float64MultiArray, '~/coupling/inertia_coupling', reliable)
        self._term_publishers = (self._pub_inertia, self._pub_coriolis, self._pub_gravity,
                                 self._pub_stiffness, self._pub_load, self._pub_coupling)
        self._wanted_terms = [False] * len(self._term_publishers)
        self._pub_coordinates = pub(String, '~/coordinates', latched)
        self._pub_diagnostics = pub(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(JointState, 'joint_states', self.joint_states_callback,
                                 sensor, event_callbacks=SubscriptionEventCallbacks(
                                     use_default_callbacks=False))
        self.create_subscription(JointTrajectory, '~/reference', self.reference_callback,
                                 reliable, event_callbacks=SubscriptionEventCallbacks(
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

    def _start_worker(self) -> None:
        """Serve ~/reload and ~/export from a helper node spun in its own thread."""
        self._worker = rclpy.create_node(
            f'{self.get_name()}_worker', namespace=self.get_namespace(),
            context=self.context, use_global_arguments=False,
            start_parameter_services=False, enable_rosout=False)
        self._worker.create_service(Trigger, self.resolve_service_name('~/reload'),
                                    self.reload_callback)
        self._worker.create_service(Trigger, self.resolve_service_name('~/export'),
                                    self.export_callback)
        if self._topic:
            latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self._worker.create_subscription(String, self._topic, self.description_callback,
                                             latched)
        self._worker_executor = SingleThreadedExecutor(context=self.context)
        self._worker_executor.add_node(self._worker)
        self._worker_thread = threading.Thread(target=self._spin_worker,
                                               name='serialdyn-worker', daemon=True)
        self._worker_thread.start()

    def _query_context(self) -> Optional[QueryContext]:
        """Return what ~/compute_dynamics and ~/inverse_dynamics answer from now."""
        rt = self._rt
        if rt is None:
            return None
        return QueryContext(rt.model, rt.solver, self._max_effort,
                            int(self.get_parameter('max_trajectory_points').value))

    def _modes_context(self) -> Optional[ModesContext]:
        """Return what ~/modes answers from now (a copy of the merged state)."""
        rt = self._rt
        if rt is None:
            return None
        return ModesContext(rt.model, rt.q.copy(), rt.ready, rt.system.name)

    def _spin_worker(self) -> None:
        try:
            self._worker_executor.spin()
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        except Exception as error:  # noqa: B902 - keep the main node alive, report
            self.get_logger().error(f'worker thread stopped: {error}')

    def destroy_node(self) -> None:
        """Stop the worker and query threads and the worker node, then destroy this node."""
        queries = getattr(self, '_query_thread', None)
        if queries is not None:
            queries.stop()
            self._query_thread = None
        executor = getattr(self, '_worker_executor', None)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
            self._worker_thread.join(timeout=2.0)
            self._worker.destroy_node()
            self._worker_executor = None
        super().destroy_node()

    def _publish_coordinates(self) -> None:
        self._pub_coordinates.publish(String(data=json.dumps(self._rt.coordinates_document())))

    # -- joint states -------------------------------------------------------------------
    def _invalid(self, reason: str) -> None:
        self._invalid_reasons[reason] = self._invalid_reasons.get(reason, 0) + 1
        self.get_logger().warning(f'skipped a joint_states message: {reason} '
                                  f'({sum(self._invalid_reasons.values())} so far)',
                                  throttle_duration_sec=5.0)

    @staticmethod
    def _state_problem(pos: np.ndarray, vel: np.ndarray) -> str:
        """Name why a message's positions/velocities were refused."""
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            return 'NaN or infinite position/velocity'
        return f'position/velocity beyond +-{STATE_LIMIT:g}'

    def _count(self, key: str) -> None:
        self._counters[key] = self._counters.get(key, 0) + 1

    def joint_states_callback(self, msg: JointState) -> None:
        """Merge a (partial) joint state by name; compute and publish on a full state."""
        start = time.perf_counter()
        self._period_inputs += 1
        rt = self._rt
        if rt is None:
            return None
        names = msg.name
        count = len(names)
        if count == 0:
            return self._invalid('no names')
        pos = np.asarray(msg.position, dtype=float)
        vel = np.asarray(msg.velocity, dtype=float)
        if pos.shape[0] != count or vel.shape[0] not in (0, count) or \
                len(msg.effort) not in (0, count):
            return self._invalid('mismatched array lengths')
        key = tuple(names)
        if key not in rt.name_cache and len(set(key)) != count:
            return self._invalid('duplicate names')
        # One comparison per array rejects NaN (compares false), inf and beyond-range values.
        if not np.abs(pos).max() <= STATE_LIMIT or \
                (vel.shape[0] and not np.abs(vel).max() <= STATE_LIMIT):
            return self._invalid(self._state_problem(pos, vel))
        src, dst, known = rt.map_names(key)
        if not known:
            self._count('ignored_unknown')
            return None
        if known != count:
            self._count('unknown_names')
        rt.q[dst] = pos[src]
        if vel.shape[0]:
            rt.qd[dst] = vel[src]
            rt.no_velocity[dst] = False
        else:
            rt.qd[dst] = 0.0
            rt.no_velocity[dst] = True
            self._count('no_velocity')
        now = time.monotonic()
        rt.last_rx[dst] = now
        rt.received[dst] = True
        if not rt.ready:
            if not rt.received[rt.r].all():
                return None
            rt.ready = True
            rt.reference.hold_at(rt.q[rt.r], forget=False)
            self.get_logger().info('all actuated joints received; holding '
                                   + ', '.join(f'{n}={v:.4g}'
                                               for n, v in zip(rt.actuated, rt.q[rt.r])))
        if self._state_timeout > 0.0 and now - rt.last_rx[rt.r_sel].min() > self._state_timeout:
            return None
        try:
            self._update(rt, msg, start)
        except Exception as error:  # noqa: B902 - never crash on input; report instead
            self._count('errors')
            self._last_error = f'{type(error).__name__}: {error}'
            self.get_logger().error(f'update failed: {self._last_error}',
                                    throttle_duration_sec=5.0)
        return None

    def _update(self, rt: Runtime, msg: JointState, start: float) -> None:
        """Compute every output from the merged state and publish them (efforts first)."""
        q, qd = rt.q, rt.qd
        M, C, G, Kq, h, finite = rt.terms(q, qd)
        if not finite:
            self._count('non_finite')
            return
        stamp = msg.header.stamp
        t = stamp.sec + stamp.nanosec * 1e-9
        if t == 0.0:
            t = self.get_clock().now().nanoseconds * 1e-9
        r = rt.r_sel
        horizon = self._prediction
        if horizon > 0.0:
            qdd = np.linalg.solve(M, rt.B @ rt.applied - h)
            qp, qdp = taylor_prediction(q, qd, qdd, horizon)
            Mp, _, _, _, hp, finite = rt.terms(qp, qdp, slot=1)
            if not finite:
                self._count('non_finite')
                return
        else:
            qp, qdp, Mp, hp = q, qd, M, h
        q_d, qd_d, qdd_d = rt.reference.sample(t + horizon)
        a_r = reference_acceleration(qp[r], qdp[r], q_d, qd_d, qdd_d, self._kp, self._kd)
        tau = None
        try:
            tau = rt.solver.solve(Mp, hp, a_r).tau
        except SingularityError as error:
            self._count('singular')
            self._last_error = str(error)
            self.get_logger().error(f'not commanding: {error}', throttle_duration_sec=5.0)
        if tau is not None and not math.isfinite(tau.sum()):
            tau = None
            self._count('non_finite')
        if tau is not None:
            command = tau
            if self._max_effort > 0.0:
                command = np.clip(tau, -self._max_effort, self._max_effort)
                if np.any(command != tau):
                    self._count('saturated')
            self._pub_commands.publish(rt.out_commands.fill(command[rt.command_sel]))
            self._pub_torque.publish(rt.torque_message(command, stamp.sec, stamp.nanosec))
            self._commanding = True
            rt.applied = command
        if self._publish_terms:
            self._publish_term_outputs(rt, q, (M, C, G, Kq))
        self._period_updates += 1
        self._count('updates')
        self._stats.add(time.perf_counter() - start)

    def _publish_term_outputs(self, rt: Runtime, q: np.ndarray,
                              terms: Tuple[np.ndarray, ...]) -> None:
        """Publish M, C, G, K q and the blocks on the topics somebody subscribes to."""
        wanted = self._wanted_terms
        if not any(wanted):
            return
        values = list(terms)
        if wanted[4] or wanted[5]:
            blocks = rt.model.blocks(q)
            values += [blocks['M_LS'], blocks['M_cp']]
        else:
            values += [None, None]
        if (wanted[4] or wanted[5]) and not math.isfinite(values[4].sum() + values[5].sum()):
            self._count('non_finite')
            return
        for pub, out, value, want in zip(self._term_publishers, rt.term_outputs, values,
                                         wanted):
            if want:
                pub.publish(out.fill(value))

    # -- reference ----------------------------------------------------------------------
    def reference_callback(self, msg: JointTrajectory) -> None:
        """Accept a desired trajectory (or setpoint) for actuated joints, by name."""
        rt = self._rt
        if rt is None:
            self._count('reference_rejected')
            self.get_logger().warning(f'rejected a reference: no model yet (waiting for '
                                      f'{self._topic})', throttle_duration_sec=5.0)
            return
        start = time_to_seconds(msg.header.stamp)
        if start == 0.0:
            start = self.get_clock().now().nanoseconds * 1e-9
        points = msg.points
        try:
            rt.reference.add(
                msg.joint_names, start,
                [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in points],
                [p.positions for p in points], [p.velocities for p in points],
                [p.accelerations for p in points])
        except (TrajectoryError, ValueError, TypeError) as error:
            self._count('reference_rejected')
            self.get_logger().warning(f'rejected a reference: {error}',
                                      throttle_duration_sec=5.0)
            return
        self._count('references')

    # -- watchdog and diagnostics --------------------------------------------------------
    def timer_callback(self) -> None:
        """Run the watchdog, install models, note term subscribers, publish /diagnostics."""
        self._wanted_terms = [pub.get_subscription_count() > 0
                              for pub in self._term_publishers]
        self.swap_callback()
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
        timeout = self._state_timeout
        if rt is None or timeout <= 0.0 or not rt.ready:
            self._stale_joints = ()
            return
        age = time.monotonic() - rt.last_rx[rt.r]
        stale = tuple(name for name, a in zip(rt.actuated, age) if a > timeout)
        self._stale_joints = stale
        if stale and self._commanding:
            self._commanding = False
            rt.applied[:] = 0.0
            self._pub_commands.publish(rt.out_commands.fill(
                np.zeros(len(rt.command_joints))))
            stamp = self.get_clock().now().to_msg()
            self._pub_torque.publish(rt.torque_message(np.zeros(len(rt.actuated)),
                                                       stamp.sec, stamp.nanosec))
            self._count('stale_stops')
            self.get_logger().warning(f'joint_states stale for {", ".join(stale)} '
                                      f'(> {timeout} s): published a zero command, '
                                      'not commanding until fresh states arrive')

    def diagnostics_callback(self) -> None:
        """Publish /diagnostics: model, joint states, controller."""
        now = time.monotonic()
        period = max(now - self._period_start, 1e-9)
        rt = self._rt
        stats = self._stats.summary(since_mark=True)
        self._stats.mark()
        input_rate = self._period_inputs / period
        update_rate = self._period_updates / period
        self._period_inputs = self._period_updates = 0
        self._period_start = now
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        if rt is None:
            msg.status = [self._status('model', DiagnosticStatus.WARN,
                                       f'waiting for {self._topic}', {
                                           'reload_failures': self._reload_errors,
                                           'last_reload': self._last_reload_message})]
        else:
            msg.status = [self._model_status(rt),
                          self._input_status(rt, input_rate),
                          self._controller_status(rt, update_rate, stats)]
        self._pub_diagnostics.publish(msg)

    def _status(self, what: str, level: bytes, message: str,
                values: Dict[str, Any]) -> DiagnosticStatus:
        return DiagnosticStatus(
            level=level, name=f'{self.get_name()}: {what}', message=message,
            hardware_id='' if self._rt is None else self._rt.system.name,
            values=[KeyValue(key=k, value=_text(v)) for k, v in values.items()])

    def _model_status(self, rt: Runtime) -> DiagnosticStatus:
        failed = self._last_reload_message.startswith('reload failed')
        level = DiagnosticStatus.WARN if failed else DiagnosticStatus.OK
        return self._status('model', level, f'model {rt.system.name!r} loaded', {
            'coordinates': ','.join(rt.coordinates), 'backend': rt.model.backend,
            'load_seconds': rt.load_seconds, 'derivation_seconds': rt.derivation_seconds,
            'description_sha256': rt.description_hash, 'reloads': self._reloads,
            'reload_failures': self._reload_errors, 'last_reload': self._last_reload_message})

    def _input_status(self, rt: Runtime, rate: float) -> DiagnosticStatus:
        missing = [n for n, ok in zip(rt.coordinates, rt.received) if not ok]
        missing_required = [n for n in rt.actuated if not rt.received[rt.index[n]]]
        no_velocity = [n for n, flag in zip(rt.coordinates, rt.no_velocity) if flag]
        invalid = sum(self._invalid_reasons.values())
        if missing_required:
            level, text = DiagnosticStatus.ERROR, 'waiting for ' + ', '.join(missing_required)
        elif self._stale_joints:
            level, text = DiagnosticStatus.ERROR, 'stale: ' + ', '.join(self._stale_joints)
        elif no_velocity or missing or invalid:
            level = DiagnosticStatus.WARN
            parts = []
            if missing:
                parts.append('never received (held at 0): ' + ', '.join(missing))
            if no_velocity:
                parts.append('no velocity (taken as 0): ' + ', '.join(no_velocity))
            if invalid:
                parts.append(f'{invalid} invalid messages skipped')
            text = '; '.join(parts)
        else:
            level, text = DiagnosticStatus.OK, 'receiving'
        values = {'input_rate_hz': rate, 'missing': ','.join(missing),
                  'stale': ','.join(self._stale_joints), 'invalid_messages': invalid,
                  'messages_without_velocity': self._counters.get('no_velocity', 0),
                  'messages_with_unknown_names': self._counters.get('unknown_names', 0)}
        values.update({f'invalid: {k}': v for k, v in self._invalid_reasons.items()})
        return self._status('joint_states', level, text, values)

    def _controller_status(self, rt: Runtime, rate: float,
                           stats: Dict[str, Optional[float]]) -> DiagnosticStatus:
        c = self._counters
        if not rt.ready:
            level, text = DiagnosticStatus.WARN, 'not commanding: no complete joint state'
        elif not self._commanding:
            level, text = DiagnosticStatus.ERROR, 'not commanding: ' + (
                self._last_error or 'stale joint states')
        else:
            level = DiagnosticStatus.OK
            text = 'tracking a reference' if rt.reference.active else 'holding'
        return self._status('controller', level, text, {
            'update_rate_hz': rate, 'compute_ms_p50': stats['p50_ms'],
            'compute_ms_p99': stats['p99_ms'], 'compute_ms_max': stats['max_ms'],
            'updates': c.get('updates', 0), 'non_finite_skipped': c.get('non_finite', 0),
            'singular_refused': c.get('singular', 0), 'saturated': c.get('saturated', 0),
            'references': c.get('references', 0),
            'references_rejected': c.get('reference_rejected', 0),
            'update_errors': c.get('errors', 0), 'stale_stops': c.get('stale_stops', 0)})

    # -- services -----------------------------------------------------------------------
    def describe_document(self) -> Dict[str, Any]:
        """Return the ``~/describe`` JSON document."""
        rt = self._rt
        parameters = {}
        for name, param in sorted(self.get_parameters_by_prefix('').items()):
            value = param.value
            parameters[name] = list(value) if isinstance(value, (list, tuple)) or \
                hasattr(value, 'tolist') else value
        stats = self._stats.summary()
        elapsed = max(time.monotonic() - self._started, 1e-9)
        doc = rt.coordinates_document()
        doc.update({
            'node': self.get_fully_qualified_name(),
            'source': rt.system.source,
            'parameters': parameters,
            'values': dict(sorted(rt.model.values.items())),
            'gravity': [float(g) for g in rt.model.gravity],
            'kp': self._kp.tolist(), 'kd': self._kd.tolist(),
            'model': {
                'description_sha256': rt.description_hash,
                'model_hash': _model_hash(rt),
                'method': rt.report.method,
                'backend': rt.model.backend,
                'cache_status': rt.cache_status,
                'cache_note': rt.cache_note,
                'build_seconds': rt.build_seconds,
                'derivation_seconds': rt.derivation_seconds,
                'load_seconds': rt.load_seconds,
                'loaded_at': rt.loaded_at,
                'cache_dir': rt.cache_dir,
                'reloads': self._reloads,
                'reload_failures': self._reload_errors,
            },
            'statistics': {
                'updates': self._counters.get('updates', 0),
                'update_rate_hz': self._counters.get('updates', 0) / elapsed,
                'compute_ms': stats,
                'invalid_messages': dict(self._invalid_reasons),
                'counters': dict(self._counters),
                'commanding': self._commanding,
                'stale_joints': list(self._stale_joints),
            },
        })
        return doc

    def describe_callback(self, request: Trigger.Request,
                          response: Trigger.Response) -> Trigger.Response:
        """Return coordinates, joints, parameters, model data and statistics as JSON."""
        if self._rt is None:
            return self._no_model(response)
        try:
            response.message = json.dumps(self.describe_document(), default=_text)
            response.success = True
        except Exception as error:  # noqa: B902 - answer instead of crashing
            response.success = False
            response.message = f'describe failed: {error}'
        return response

    def export_callback(self, request: Trigger.Request,
                        response: Trigger.Response) -> Trigger.Response:
        """Return the closed-form terms as JSON (worker thread; cached per model)."""
        rt = self._rt
        if rt is None:
            return self._no_model(response)
        terms, level = self._export_terms, self._export_level
        key = (terms, level)
        try:
            with rt.export_lock:
                if key not in rt.export_cache:
                    rt.export_cache[key] = export_json(rt.model, rt.system, terms, level)
            response.message = rt.export_cache[key]
            response.success = True
        except Exception as error:  # noqa: B902 - report any failure in the response
            response.success = False
            response.message = f'export failed: {type(error).__name__}: {error}'
        return response

    def reload_callback(self, request: Trigger.Request,
                        response: Trigger.Response) -> Trigger.Response:
        """Re-read the description and re-derive in the worker thread; swap on success."""
        if self._rt is None:
            return self._no_model(response)
        try:
            runtime = self._build_runtime()
        except Exception as error:  # noqa: B902 - any failure keeps the old model
            return self._reload_failed(response, error)
        response.success, response.message = self._swap(runtime, self._description)
        return response

    def description_callback(self, msg: String) -> None:
        """Derive the small arm of a new URDF from the topic (worker thread); swap it in."""
        text = msg.data
        if text == self._description:
            self.get_logger().info(f'ignored an unchanged robot description on {self._topic}')
            return
        try:
            if not is_urdf_text(text):
                raise StartupError('not URDF XML (it must start with "<")')
            runtime = self._build_runtime(small_arm=text)
        except Exception as error:  # noqa: B902 - any failure keeps the old model
            self._note_failure(error, f'refused the robot description on {self._topic}')
            return
        self._swap(runtime, text)

    def _swap(self, runtime: Runtime, description: Optional[str]) -> Tuple[bool, str]:
        """Hand a runtime to the executor thread and wait; return ``(ok, message)``."""
        job = _Swap(runtime, description)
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
        self._reload_errors += 1
        reason = str(error) or type(error).__name__
        if context:
            reason = f'{context}: {reason}'
        self._last_reload_message = f'{self._failure_prefix()}: {reason}'
        self.get_logger().error(self._last_reload_message)
        return self._last_reload_message

    def _reload_failed(self, response: Trigger.Response, error: Exception) -> Trigger.Response:
        response.success = False
        response.message = self._note_failure(error)
        return response

    def swap_callback(self) -> None:
        """Install the runtimes derived by the worker (executor thread)."""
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
                self._reload_errors += 1
                self.get_logger().error(job.message)
            self._last_reload_message = job.message
            job.done.set()

    def _install(self, job: _Swap) -> None:
        new, old = job.runtime, self._rt
        if old is None:
            return self._install_first(job)
        values = {}
        for name in new.model.parameter_names:
            if name in self._user_values:
                values[name] = self._user_values[name]
        kp = broadcast_gains(self._kp_values, len(new.actuated), 'kp')
        kd = broadcast_gains(self._kd_values, len(new.actuated), 'kd')
        # carry the measured state over by name
        for name, j in new.index.items():
            i = old.index.get(name)
            if i is not None and old.received[i]:
                new.q[j], new.qd[j] = old.q[i], old.qd[i]
                new.received[j], new.last_rx[j] = True, old.last_rx[i]
                new.no_velocity[j] = old.no_velocity[i]
        new.ready = bool(new.received[new.r].all())
        reason = self._try_values(new, {**dict(new.system.parameters), **values},
                                  self._gravity, check_only=False)
        if reason:
            job.ok, job.message = False, f'reload failed, keeping the current model: {reason}'
            return
        if new.ready:
            t = self.get_clock().now().nanoseconds * 1e-9
            held = dict(zip(old.actuated, old.reference.sample(t)[0])) if old.ready else {}
            new.reference.hold_at([held.get(n, new.q[new.index[n]]) for n in new.actuated])
        self._bypass_parameter_checks = True
        try:
            for name in old.model.parameter_names:
                if name not in new.model.values and self.has_parameter(VALUE_PREFIX + name):
                    self.undeclare_parameter(VALUE_PREFIX + name)
            self._declare_value_parameters(new, values)
            self.set_parameters([Parameter(VALUE_PREFIX + n, Parameter.Type.DOUBLE,
                                           float(new.model.values[n]))
                                 for n in new.model.parameter_names])
        finally:
            self._bypass_parameter_checks = False
        self._kp, self._kd = kp, kd
        self._rt = new
        self._description = job.description
        self._reloads += 1
        self._publish_coordinates()
        gc.freeze()
        job.ok = True
        job.message = (f'reloaded {new.system.name!r}: {new.size} coordinates, '
                       f'{len(new.actuated)} actuated, in {new.load_seconds:.2f} s')
        self.get_logger().info(job.message)

    def _install_first(self, job: _Swap) -> None:
        """Install the first model (from the topic) as the start-up would have."""
        new = job.runtime
        declared = [n for n in new.model.parameter_names
                    if not self.has_parameter(VALUE_PREFIX + n)]
        self._bypass_parameter_checks = True
        try:
            self._declare_value_parameters(new, {})
            self._apply_startup_values(new)
        except StartupError as error:
            for name in declared:
                self.undeclare_parameter(VALUE_PREFIX + name)
            self._user_values.clear()
            job.ok, job.message = False, f'{self._failure_prefix()}: {error}'
            return
        finally:
            self._bypass_parameter_checks = False
        self._rt = new
        self._description = job.description
        self._publish_coordinates()
        gc.freeze()
        job.ok, job.message = True, self._ready_message(new)
        self.get_logger().info(job.message)


def _model_hash(rt: Runtime) -> Optional[str]:
    """Return the cache key of the runtime's compiled model (or of its system)."""
    return rt.report.cache_key or cache.cache_key(rt.system, rt.report.method,
                                                  rt.model.backend)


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


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    if value is None:
        return ''
    return str(value)


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run the node until SIGINT/SIGTERM (exit code 0); 1 if it cannot start."""
    return run_node(DynamicsNode, NODE_NAME, args, USAGE)


if __name__ == '__main__':
    raise SystemExit(main())
