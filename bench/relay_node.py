"""
Run a bare relay node: the latency baseline of ``bench_node_latency.py``.

It subscribes ``joint_states`` (``sensor_msgs/JointState``, the dynamics node's QoS, the
same ``qos_depth`` parameter) and
for every message publishes 36 doubles on ``~/commands`` (``std_msgs/Float64MultiArray``,
reliable): the message's stamp (seconds, nanoseconds) in the first two, the positions
after them, zeros in the rest.  No model, no checks: what is left of the dynamics node's
latency after subtracting this one is the node's own work.

    python bench/relay_node.py --ros-args -r __node:=relay
"""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

SIZE = 36


class Relay(Node):
    """Republish every joint state as 36 doubles."""

    def __init__(self) -> None:
        """Create the subscription and the publisher."""
        super().__init__('relay')
        depth = self.declare_parameter('qos_depth', 10).value
        sensor = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                            reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=DurabilityPolicy.VOLATILE)
        reliable = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                              reliability=ReliabilityPolicy.RELIABLE)
        self._pub = self.create_publisher(Float64MultiArray, '~/commands', reliable)
        self._out = Float64MultiArray()
        self._data = [0.0] * SIZE
        self.create_subscription(JointState, 'joint_states', self.callback, sensor)

    def callback(self, msg: JointState) -> None:
        """Publish the stamp and positions."""
        data = self._data
        data[0] = float(msg.header.stamp.sec)
        data[1] = float(msg.header.stamp.nanosec)
        for k, value in enumerate(msg.position[:SIZE - 2]):
            data[k + 2] = value
        self._out.data = data
        self._pub.publish(self._out)


def main(argv=None) -> int:
    """Spin the relay until interrupted."""
    rclpy.init(args=argv if argv is not None else sys.argv)
    node = Relay()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
