r"""
ROS 2 node ``sim_node``: simulate the coupled system of a description in real time.

The plant :math:`M \ddot q + C \dot q + K q + G = B \tau` is integrated with RK4
(:class:`serialdyn_ros.core.simulate.Plant`, substeps of at most ``max_step``) under the
received efforts (held constant between commands), and the state is published on
``joint_states`` at ``rate`` Hz: every coordinate (joints and, with ``publish_modes``, the
modal coordinates) with position, velocity and effort (the applied effort; 0 for modal
coordinates).  ``noise`` adds white Gaussian noise of that standard deviation to the
published positions only (seeded by ``noise_seed``; the plant's state is exact), and
``values.<name>`` are the plant's own parameter values: a plant with a heavier payload than
the controller's model is ``-p values.m6:=3.75``.

Two timing modes:

* free-running (``lockstep: false``, like hardware driven by ros2_control's
  ``JointGroupEffortController``): the efforts come from ``~/commands``
  (``Float64MultiArray`` in ``command_joints`` order, remap it to
  ``/dynamics_node/commands``); the plant follows the wall clock, a command takes effect
  when it arrives (the plant is first integrated up to that instant) and each tick
  integrates up to now and publishes, stamped with the clock.  A stall longer than
  ``max_gap`` slows the simulation instead of taking one huge step.
* ``lockstep: true`` (like a simulator stepping with its controller): the efforts come from
  ``~/efforts`` (``JointState``: names and efforts, stamped with the state they answer; remap
  it to ``/dynamics_node/computed_torque``).  After publishing the state at simulated time
  :math:`t_k` the plant waits for the efforts stamped :math:`t_k`, then integrates exactly
  one period :math:`T = 1/\mathrm{rate}` with them, so that command k acts on
  :math:`[t_k, t_k + T]` whatever the transport delay.  Steps are paced by the clock
  (never faster than ``rate``; behind schedule the next step follows the efforts at once);
  with no answer within ``lockstep_timeout`` the state is published again.  Stamps are
  the simulated time (starting at the clock's time when stepping starts), which runs slower
  than the clock when the loop cannot keep up; with ``publish_clock`` it is also
  published on ``/clock`` every ``clock_period`` so that other nodes can follow it
  (``use_sim_time``).

With ``hold_until_command`` the plant is held still (state published, not integrated) until
the first command arrives, so that a controller starting later finds it where it started.
With ``start_at_rest`` the modal coordinates start at their static deflection under gravity.
A late command is superseded by a newer one (``~/commands`` keeps only the latest), as an
effort controller's command buffer does.

Disturbances: ``~/disturbance`` (``geometry_msgs/WrenchStamped``, force in N and torque in
N m in the large arm's tip frame, the frame the small arm is mounted on) is applied from
``header.stamp`` (in the time base of the published stamps; 0 = on receipt) for
``disturbance_duration`` seconds, mapped to generalized forces through the tip Jacobians
(modal rows included, :mod:`serialdyn_ros.core.disturbance`; derived when the first one
arrives, so stamp it a second or so ahead).

Physical bound: when a flexible link's tip deflection exceeds ``max_deflection`` times its
length, or a velocity exceeds ``max_speed`` (:class:`serialdyn_ros.core.simulate.StateBound`),
the node logs a fatal error naming the coordinate and exits with code 1: the model means
nothing there, and a diverging loop must not look like a running one.
"""

from __future__ import annotations

import array
import gc
import math
import time
from typing import Optional, Sequence

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from serialdyn_ros.core.disturbance import PulseSchedule, TipWrench
from serialdyn_ros.core.simulate import Plant, StateBound, static_modes
from serialdyn_ros.ros.common import (
    default_cache_dir, default_system_file, load_description, run_node, stop_requested,
    usage_text)
from serialdyn_ros.ros.model_builder import build_model_logged

NODE_NAME = 'sim_node'
USAGE = usage_text(NODE_NAME, (
    'Simulate the coupled system of a description (RK4) under received efforts and '
    'publish joint_states at `rate` Hz: free-running on ~/commands (Float64MultiArray), or '
    'in lockstep with ~/efforts (JointState) and /clock (`lockstep: true`).'))


class SimNode(Node):
    """Integrate the plant and publish its joint states."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs) -> None:
        """Declare the parameters, build the model, start the integration timer."""
        super().__init__(node_name, **kwargs)

        def desc(text: str, read_only: bool = True, dynamic: bool = False):
            return ParameterDescriptor(description=text, read_only=read_only,
                                       dynamic_typing=dynamic)

        self.declare_parameter('system_file', default_system_file(), desc(
            'System description YAML (absolute path or package://<pkg>/<path>).'))
        self.declare_parameter('large_arm', '', desc('Inline YAML replacing large_arm.'))
        self.declare_parameter('small_arm', '', desc('Inline YAML replacing small_arm.'))
        self.declare_parameter('cache_dir', default_cache_dir(), desc(
            'Derived-model cache directory ("" = none).'))
        self.declare_parameter('rate', 1000.0, desc(
            'joint_states publishing (and integration tick) rate in Hz.', dynamic=True))
        self.declare_parameter('max_step', 5e-4, desc(
            'Longest RK4 substep in seconds.', dynamic=True))
        self.declare_parameter('max_gap', 0.05, desc(
            'Longest interval integrated in one tick (s); longer stalls slow the simulation.',
            dynamic=True))
        self.declare_parameter('initial_positions', [], desc(
            'Initial coordinates in model order ([] = zeros).', dynamic=True))
        self.declare_parameter('start_at_rest', True, desc(
            'Start the modal coordinates at their static deflection under gravity.'))
        self.declare_parameter('hold_until_command', True, desc(
            'Hold the plant still until the first command arrives.'))
        self.declare_parameter('publish_modes', True, desc(
            'Include the modal coordinates in joint_states.'))
        self.declare_parameter('command_joints', [], desc(
            'Joint order of ~/commands ([] = the actuated joints in model order).',
            dynamic=True))
        self.declare_parameter('qos_depth', 10, desc('History depth of topics.'))
        self.declare_parameter('lockstep', False, desc(
            'Step one period per answer on ~/efforts (deterministic sampled loop) instead of '
            'following the wall clock with ~/commands.'))
        self.declare_parameter('lockstep_timeout', 0.05, desc(
            'Lockstep: seconds to wait for the efforts of a state before publishing it '
            'again.', dynamic=True))
        self.declare_parameter('publish_clock', False, desc(
            'Lockstep: publish the simulated time on /clock (for use_sim_time nodes).'))
        self.declare_parameter('clock_period', 0.005, desc(
            'Lockstep: simulated seconds between /clock messages.'))
        self.declare_parameter('disturbance_duration', 0.01, desc(
            'Seconds a ~/disturbance wrench acts from its header.stamp.'))
        self.declare_parameter('max_deflection', 0.5, desc(
            'Stop (exit 1) when a flexible link tip deflects beyond this fraction of its '
            'length.'))
        self.declare_parameter('max_speed', 1000.0, desc(
            'Stop (exit 1) when a velocity exceeds this (rad/s, m/s, modal rates).'))
        self.declare_parameter('noise', 0.0, desc(
            'Standard deviation of white Gaussian noise added to the published positions '
            '(rad, m, modal units; 0 = none); the plant itself is not disturbed.'))
        self.declare_parameter('noise_seed', 0, desc('Seed of the position noise.'))
        doc, system = load_description(self.get_parameter('system_file').value,
                                       self.get_parameter('large_arm').value,
                                       self.get_parameter('small_arm').value)
        cache_dir = self.get_parameter('cache_dir').value
        # derived, generated and compiled in a child process: logged, and a SIGINT stops it
        model = build_model_logged(doc, system, cache_dir=cache_dir, logger=self.get_logger(),
                                   max_coordinates=0, timeout=0.0, timeout_parameter='',
                                   what='start-up', should_stop=stop_requested).model
        values = {}
        for name in model.parameter_names:
            self.declare_parameter('values.' + name, float(system.parameters[name]), desc(
                f'Value of the description parameter {name!r} used by the plant.',
                dynamic=True))
            values[name] = float(self.get_parameter('values.' + name).value)
        self.model = model = model.with_values(values)
        rate = float(self.get_parameter('rate').value)
        max_step = float(self.get_parameter('max_step').value)
        self._max_gap = float(self.get_parameter('max_gap').value)
        if not rate > 0.0 or not max_step > 0.0 or not self._max_gap > 0.0:
            raise ValueError('rate, max_step and max_gap must be positive')
        initial = [float(v) for v in self.get_parameter('initial_positions').value]
        q0 = np.zeros(model.size) if not initial else np.array(initial)
        if q0.size != model.size:
            raise ValueError(f'initial_positions must have {model.size} values '
                             f'({", ".join(model.coordinates)}), got {q0.size}')
        if self.get_parameter('start_at_rest').value:
            q0 = static_modes(model, q0)
        self.plant = Plant(model, q0, None, max_step)
        self._bound = StateBound(system, model.coordinates, values,
                                 float(self.get_parameter('max_deflection').value),
                                 float(self.get_parameter('max_speed').value))
        self._noise = float(self.get_parameter('noise').value)
        if not (np.isfinite(self._noise) and self._noise >= 0.0):
            raise ValueError(f'noise must be a finite number >= 0, got {self._noise}')
        self._noise_rng = np.random.default_rng(int(self.get_parameter('noise_seed').value))
        self._disturbance_duration = float(self.get_parameter('disturbance_duration').value)
        if not self._disturbance_duration > 0.0:
            raise ValueError('disturbance_duration must be positive')
        self._system, self._values = system, values
        self._pulses: Optional[PulseSchedule] = None     # built on the first disturbance
        commands = list(self.get_parameter('command_joints').value) or list(model.actuated)
        unknown = [j for j in commands if j not in model.actuated]
        if unknown or len(set(commands)) != len(commands):
            raise ValueError(f'command_joints must be distinct actuated joints '
                             f'({", ".join(model.actuated)}), got {commands}')
        position = {name: i for i, name in enumerate(model.actuated)}
        self._command_index = np.array([position[j] for j in commands], dtype=int)
        self._tau = np.zeros(len(model.actuated))
        self._holding = bool(self.get_parameter('hold_until_command').value)
        modes = bool(self.get_parameter('publish_modes').value)
        self._published = np.array([i for i, name in enumerate(model.coordinates)
                                    if modes or name in model.actuated], dtype=int)
        self._actuated_index = np.array([model.coordinates.index(j) for j in model.actuated])
        self._msg = JointState()
        self._msg.name = [model.coordinates[i] for i in self._published]
        self._effort_full = np.zeros(model.size)
        depth = int(self.get_parameter('qos_depth').value)
        qos = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE)
        self._pub = self.create_publisher(JointState, 'joint_states', qos)
        latest = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                            reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(Float64MultiArray, '~/commands', self.commands_callback,
                                 latest)
        self.create_subscription(WrenchStamped, '~/disturbance', self.disturbance_callback,
                                 qos)
        self._bad_commands = 0
        self._overruns = 0
        self._missed = 0
        self._period = 1.0 / rate
        self._lockstep = bool(self.get_parameter('lockstep').value)
        self._lockstep_timeout = float(self.get_parameter('lockstep_timeout').value)
        self._clock_pub = None
        if self._lockstep and self.get_parameter('publish_clock').value:
            self._clock_pub = self.create_publisher(Clock, '/clock', 10)
        self._clock_period = float(self.get_parameter('clock_period').value)
        self._next_clock = 0.0
        self._awaiting = False
        self._published_at = -math.inf
        self._offset = 0.0
        self._stamp_ns = -1
        self._stale = 0
        self._effort_index = {name: i for i, name in enumerate(model.actuated)}
        self.create_subscription(JointState, '~/efforts', self.efforts_callback, qos)
        self._last = time.monotonic()
        self.create_timer(self._period, self.step_callback)
        gc.freeze()     # keep the collector off the long-lived objects (see dynamics_node)
        self.get_logger().info(
            f'simulating {system.name!r} ({", ".join(model.coordinates)}) at {rate:g} Hz, '
            f'RK4 substeps <= {max_step * 1e3:g} ms, '
            + ('lockstep on ~/efforts' if self._lockstep else 'free-running on ~/commands')
            + ('; holding until the first command' if self._holding else ''))

    def commands_callback(self, msg: Float64MultiArray) -> None:
        """Free-running: apply the received efforts (command_joints order) from now on."""
        if self._lockstep:
            return
        data = np.asarray(msg.data, dtype=float)
        if data.shape[0] != self._command_index.size or not np.all(np.isfinite(data)):
            self._bad_commands += 1
            self.get_logger().warning(
                f'ignored a command: need {self._command_index.size} finite values, got '
                f'{data.shape[0]} ({self._bad_commands} ignored)', throttle_duration_sec=5.0)
            return
        now = time.monotonic()
        if self._holding:
            self._holding = False
            self._last = now
            self.get_logger().info('first command received: integrating')
        else:
            self._advance_to(now)
        self._tau[self._command_index] = data
        self.plant.set_efforts(self._tau)

    def disturbance_callback(self, msg: WrenchStamped) -> None:
        """Schedule a tip wrench from its stamp (0: now) for ``disturbance_duration``."""
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        start = stamp if stamp > 0.0 else self._stamp_now()
        f, m = msg.wrench.force, msg.wrench.torque
        if self._pulses is None:
            began = time.monotonic()
            self._pulses = PulseSchedule(TipWrench(self._system, self.model.coordinates,
                                                   self._values))
            self.get_logger().info(f'tip Jacobians derived in {time.monotonic() - began:.2f} s')
        try:
            self._pulses.add(start, self._disturbance_duration, (f.x, f.y, f.z),
                             (m.x, m.y, m.z))
        except ValueError as error:
            self.get_logger().warning(f'ignored a disturbance: {error}',
                                      throttle_duration_sec=5.0)
            return
        self.get_logger().info(
            f'disturbance at {start:.3f} s for {self._disturbance_duration:g} s: force '
            f'[{f.x:g}, {f.y:g}, {f.z:g}] N, torque [{m.x:g}, {m.y:g}, {m.z:g}] N m '
            '(tip frame)')

    def _stamp_now(self) -> float:
        """Return the stamp time of the plant's current state."""
        if self._lockstep:
            return self.plant.time + self._offset
        return self._clock_seconds() - (time.monotonic() - self._last)

    def efforts_callback(self, msg: JointState) -> None:
        """Lockstep: take the efforts stamped with the last published state, then step."""
        if not self._lockstep or not self._awaiting:
            return
        if msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec != self._stamp_ns:
            self._stale += 1
            return
        effort = np.asarray(msg.effort, dtype=float)
        if effort.shape[0] != len(msg.name) or not np.all(np.isfinite(effort)):
            self._bad_commands += 1
            self.get_logger().warning('ignored efforts: need one finite effort per name',
                                      throttle_duration_sec=5.0)
            return
        for name, value in zip(msg.name, effort):
            i = self._effort_index.get(name)
            if i is not None:
                self._tau[i] = value
        self.plant.set_efforts(self._tau)
        self._awaiting = False
        if self._holding:
            self._holding = False
            self.get_logger().info('first efforts received: stepping in lockstep')
        if self.plant.time + self._period + self._offset <= self._clock_seconds():
            self._step()

    def step_callback(self) -> None:
        """Integrate (free-running: up to now; lockstep: one period when due), publish."""
        if not self._lockstep:
            if not self._holding:
                self._advance_to(time.monotonic())
            self.publish_state(self._clock_seconds())
            return
        if self._holding and not self._awaiting:
            # the first state: publish it and wait for its efforts (never a step without them)
            self._offset = self._clock_seconds() - self.plant.time
            self._publish_lockstep()
            return
        if self._awaiting:
            if time.monotonic() - self._published_at >= self._lockstep_timeout:
                if self._holding:
                    self._offset = self._clock_seconds() - self.plant.time
                else:
                    self._missed += 1
                    self.get_logger().warning(
                        f'no efforts for the last state within {self._lockstep_timeout} s: '
                        f'publishing it again ({self._missed} so far)',
                        throttle_duration_sec=5.0)
                self._publish_lockstep()
            return
        if self.plant.time + self._period + self._offset <= self._clock_seconds():
            self._step()

    def _clock_seconds(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _integrate(self, duration: float, start: float) -> None:
        """Integrate ``duration`` seconds from the stamp time ``start`` (pulses included)."""
        try:
            if self._pulses is not None and self._pulses.pulses:
                self._pulses.advance(self.plant, start, duration)
            else:
                self.plant.advance(duration)
        except FloatingPointError as error:
            self.get_logger().fatal(f'{error}; stopping the simulation')
            raise SystemExit(1) from None
        problem = self._bound.problem(self.plant.q, self.plant.qd)
        if problem:
            self.get_logger().fatal(
                f'the simulation left its physical bound at t={self.plant.time:.3f} s: '
                f'{problem} (the loop diverged); stopping the simulation')
            raise SystemExit(1)

    def _advance_to(self, now: float) -> None:
        start = self._stamp_now()
        elapsed, self._last = now - self._last, now
        if elapsed > self._max_gap:
            self._overruns += 1
            elapsed = self._max_gap
        self._integrate(elapsed, start)

    def _step(self) -> None:
        self._integrate(self._period, self.plant.time + self._offset)
        self._publish_lockstep()
        if self._clock_pub is not None and self.plant.time >= self._next_clock:
            self._next_clock = self.plant.time + self._clock_period
            self._clock_pub.publish(Clock(clock=self._msg.header.stamp))

    def _publish_lockstep(self) -> None:
        self.publish_state(self.plant.time + self._offset)
        stamp = self._msg.header.stamp
        self._stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        self._awaiting = True
        self._published_at = time.monotonic()
        if self._holding and self._clock_pub is not None:
            self._clock_pub.publish(Clock(clock=stamp))

    def publish_state(self, stamp: float) -> None:
        """Publish positions, velocities and applied efforts, stamped ``stamp`` seconds."""
        plant, idx = self.plant, self._published
        msg = self._msg
        nanos = int(round(stamp * 1e9))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(nanos, 1_000_000_000)
        position = plant.q[idx]
        if self._noise:
            position = position + self._noise * self._noise_rng.standard_normal(idx.size)
        msg.position = array.array('d', position.tobytes())
        msg.velocity = array.array('d', plant.qd[idx].tobytes())
        effort = self._effort_full
        effort[self._actuated_index] = self._tau
        msg.effort = array.array('d', effort[idx].tobytes())
        self._pub.publish(msg)


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run the node until SIGINT/SIGTERM (exit code 0); 1 if it cannot start."""
    return run_node(SimNode, NODE_NAME, args, USAGE)


if __name__ == '__main__':
    raise SystemExit(main())
