r"""
ROS 2 node ``reference_node``: stream a smooth test trajectory for every actuated joint.

The trajectory is :class:`serialdyn_ros.ros.reference.SineReference` (sums of sines under a
quintic ramp, :math:`|q_d - c| \le A`) about the center ``c``: the ``center`` parameter, or
the first measured positions from ``joint_states``.  Its time starts ``start_delay``
seconds after the first publication (with ``use_sim_time``, once ``/clock`` has been
received), so that every consumer has the stream before the motion starts.  At ``rate`` Hz
the node publishes on ``~/reference`` (remap it to ``/dynamics_node/reference``) a
``JointTrajectory`` whose
points, ``point_spacing`` apart, cover ``[stamp, stamp + lead + horizon]`` with positions,
velocities and accelerations; the stamp is ``lead`` seconds in the past so that the
consumer never samples before the first point.  While the clock is still below ``lead``
(a simulated ``/clock`` starting at 0) the stamp is :data:`EARLIEST_STAMP_NS`, 1 ns: a
stamp cannot be negative, and a zero stamp would mean "start when received".

Joints come from ``joints`` or, by default, every joint of the description (they are the
actuated joints); the default amplitude is 0.2 m for prismatic and 0.3 rad for revolute
joints.
"""

from __future__ import annotations

import math
from typing import Dict, Optional, Sequence

from builtin_interfaces.msg import Duration
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from serialdyn_ros.ros.common import (
    default_system_file, load_description, run_node, usage_text)
from serialdyn_ros.ros.reference import SineReference

NODE_NAME = 'reference_node'
USAGE = usage_text(NODE_NAME, (
    'Stream a smooth sum-of-sines test trajectory (JointTrajectory on ~/reference, remap '
    'it to /dynamics_node/reference) for the actuated joints of a description, centred '
    'on `center` or the first measured joint_states.'))
DEFAULT_AMPLITUDE = {'prismatic': 0.2, 'revolute': 0.3}
#: Earliest stamp of a window (a zero stamp would tell the consumer "start when received").
EARLIEST_STAMP_NS = 1


def window_start_nanoseconds(now_ns: int, lead_ns: int) -> int:
    """
    Return the stamp (ns) of the window published at ``now_ns``: ``lead_ns`` before it.

    The stamp never goes below :data:`EARLIEST_STAMP_NS`, so a clock still below the lead
    (simulated time just started) gives a valid, positive stamp.
    """
    return max(int(now_ns) - int(lead_ns), EARLIEST_STAMP_NS)


class ReferenceNode(Node):
    """Publish a sum-of-sines trajectory for the actuated joints."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs) -> None:
        """Declare the parameters, read the joints, wait for the center if needed."""
        super().__init__(node_name, **kwargs)

        def desc(text: str, dynamic: bool = False):
            return ParameterDescriptor(description=text, read_only=True,
                                       dynamic_typing=dynamic)

        self.declare_parameter('system_file', default_system_file(), desc(
            'System description YAML: its joints are the actuated joints.'))
        self.declare_parameter('large_arm', '', desc('Inline YAML replacing large_arm.'))
        self.declare_parameter('small_arm', '', desc('Inline YAML replacing small_arm.'))
        self.declare_parameter('joints', [], desc(
            'Joints to move ([] = every joint of the description).', True))
        self.declare_parameter('amplitude', [], desc(
            'Amplitude bound per joint or one for all ([] = 0.2 m prismatic, 0.3 rad '
            'revolute).', True))
        self.declare_parameter('center', [], desc(
            'Center positions per joint ([] = the first measured joint_states).', True))
        self.declare_parameter('base_frequency', 0.2, desc('Lowest frequency in Hz.', True))
        self.declare_parameter('ramp_time', 2.0, desc('Seconds of the smooth start.', True))
        self.declare_parameter('start_delay', 0.5, desc(
            'Seconds between the first message and the start of the motion (so that every '
            'consumer holds the center before it moves).', True))
        self.declare_parameter('rate', 20.0, desc('Publishing rate in Hz.', True))
        self.declare_parameter('horizon', 1.0, desc(
            'Seconds ahead covered by a message (how long the stream may stall).', True))
        self.declare_parameter('lead', 0.25, desc(
            'Seconds before now covered by a message (>= how far the state stamps may lag).',
            True))
        self.declare_parameter('point_spacing', 0.01, desc('Seconds between points.', True))
        _, system = load_description(self.get_parameter('system_file').value,
                                     self.get_parameter('large_arm').value,
                                     self.get_parameter('small_arm').value)
        all_joints = system.large_arm.moving_joints + system.small_arm.moving_joints
        types = {j.name: j.type for j in all_joints}
        joints = list(self.get_parameter('joints').value) or [j.name for j in all_joints]
        unknown = [j for j in joints if j not in types]
        if unknown:
            raise ValueError(f'joints: {", ".join(unknown)} are not joints of '
                             f'{system.name!r} ({", ".join(types)})')
        self.joints = joints
        amplitude = [float(a) for a in self.get_parameter('amplitude').value]
        self._amplitude = amplitude or [DEFAULT_AMPLITUDE[types[j]] for j in joints]
        spacing = float(self.get_parameter('point_spacing').value)
        horizon = float(self.get_parameter('horizon').value)
        lead = float(self.get_parameter('lead').value)
        rate = float(self.get_parameter('rate').value)
        if not (spacing > 0.0 and horizon > 0.0 and lead >= 0.0 and rate > 0.0):
            raise ValueError('point_spacing, horizon and rate must be > 0, lead >= 0')
        self._lead_ns = int(round(lead * 1e9))
        count = int(math.ceil((lead + horizon) / spacing)) + 1
        self._offsets = np.arange(count) * spacing
        self._generator: Optional[SineReference] = None
        self._t0: Optional[float] = None
        self._seen: Dict[str, float] = {}
        self._pub = self.create_publisher(JointTrajectory, '~/reference',
                                          QoSProfile(depth=10,
                                                     reliability=ReliabilityPolicy.RELIABLE))
        center = [float(c) for c in self.get_parameter('center').value]
        if center:
            self._start(center)
        else:
            self._sub = self.create_subscription(JointState, 'joint_states',
                                                 self.joint_states_callback,
                                                 qos_profile_sensor_data)
            self.get_logger().info('waiting for joint_states to center the trajectory')
        self.create_timer(1.0 / rate, self.publish_callback)

    def _start(self, center: Sequence[float]) -> None:
        self._generator = SineReference(center, self._amplitude,
                                        float(self.get_parameter('base_frequency').value),
                                        float(self.get_parameter('ramp_time').value))
        self._t0 = None
        self.get_logger().info('streaming the reference for ' + ', '.join(
            f'{j} (center {c:.4g}, amplitude {a:.3g})'
            for j, c, a in zip(self.joints, self._generator.center,
                               self._generator.amplitude)))

    def joint_states_callback(self, msg: JointState) -> None:
        """Center the trajectory on the first measured positions of all the joints."""
        if self._generator is not None:
            return
        self._seen.update(zip(msg.name, msg.position))
        if all(j in self._seen for j in self.joints):
            center = [float(self._seen[j]) for j in self.joints]
            if all(math.isfinite(c) for c in center):
                self._start(center)
                self.destroy_subscription(self._sub)

    def publish_callback(self) -> None:
        """Publish the next window of trajectory points."""
        if self._generator is None:
            return
        now_ns = self.get_clock().now().nanoseconds
        if now_ns == 0:
            return              # use_sim_time and no /clock yet
        if self._t0 is None:
            self._t0 = now_ns * 1e-9 + float(self.get_parameter('start_delay').value)
        start_ns = window_start_nanoseconds(now_ns, self._lead_ns)
        times = start_ns * 1e-9 + self._offsets
        pos, vel, acc = self._generator.sample(times - self._t0)
        msg = JointTrajectory()
        msg.header.stamp = Time(nanoseconds=start_ns).to_msg()
        msg.joint_names = list(self.joints)
        points = []
        for k, offset in enumerate(self._offsets):
            nanos = int(round(offset * 1e9))
            points.append(JointTrajectoryPoint(
                positions=pos[k].tolist(), velocities=vel[k].tolist(),
                accelerations=acc[k].tolist(),
                time_from_start=Duration(sec=nanos // 1_000_000_000,
                                         nanosec=nanos % 1_000_000_000)))
        msg.points = points
        self._pub.publish(msg)


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run the node until SIGINT/SIGTERM (exit code 0); 1 if it cannot start."""
    return run_node(ReferenceNode, NODE_NAME, args, USAGE)


if __name__ == '__main__':
    raise SystemExit(main())
