r"""
ROS 2 node ``payload_estimator``: estimate chosen parameters online from ``joint_states``.

Each ``joint_states`` message with position, velocity and effort of every coordinate goes
into :class:`serialdyn_ros.core.recursive_identification.OnlineEstimator` (Savitzky-Golay
filter over ``window`` samples, recursive least squares of the base parameters with the
forgetting factor ``forgetting``; a sample with :math:`\|W_k\|_F <` ``excitation`` does not
update, nor does one whose residual exceeds ``outlier`` times the running residual RMS,
for at most two windows in a row; efforts that act ``effort_delay`` seconds before their
stamp are read from their filter that much later).  At ``publish_rate`` Hz the node publishes

==========================  ==================================================================
Topic                       Content
==========================  ==================================================================
``~/estimate``              ``Float64MultiArray``: the base parameters, then the determined
                            chosen parameters; ``layout.dim[k].label`` names entry k
``~/covariance``            ``Float64MultiArray`` r x r: the base parameters' covariance, the
                            labels of both dimensions ``'rows: ...'``/``'columns: ...'``
``/diagnostics``            ``payload_estimator``: OK once updated, WARN while poorly excited;
                            the chosen parameters' values, ``updates``, and ``stamp``, the
                            stamp (s) of the last state taken
==========================  ==================================================================

With ``apply: true`` the determined chosen parameters are set as ``values.<name>`` on
``target_node`` (default ``/dynamics_node``) through its ``set_parameters`` service every
``apply_period`` seconds, once the relative standard error of each is below
``apply_tolerance``.  A refusal is logged and reported on ``/diagnostics``, and applying
stops (no retry loop) until ``apply`` is set again.
"""

from __future__ import annotations

from typing import List, Optional, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import Parameter, ParameterDescriptor, ParameterType, ParameterValue
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.pipeline import symbolic_model
from serialdyn_ros.core.recursive_identification import OnlineEstimator
from serialdyn_ros.core.regressor import Regressor
from serialdyn_ros.ros.common import default_system_file, load_description, run_node, usage_text

NODE_NAME = 'payload_estimator'
#: Seconds after which an unanswered set_parameters call is abandoned (and tried again).
CALL_TIMEOUT = 5.0
USAGE = usage_text(NODE_NAME, (
    'Estimate chosen parameters (a payload: m6, L6c) from joint_states by recursive least '
    'squares; publish ~/estimate, ~/covariance and /diagnostics; with apply: true set them '
    'as values.* on the dynamics node.'))


def labelled(values: np.ndarray, labels: Sequence[Sequence[str]]) -> Float64MultiArray:
    """Return a Float64MultiArray of ``values`` whose dimensions carry ``labels``."""
    msg = Float64MultiArray()
    shape = values.shape
    stride = int(np.prod(shape))
    for size, label in zip(shape, labels):
        msg.layout.dim.append(MultiArrayDimension(label=', '.join(label), size=int(size),
                                                  stride=stride))
        stride //= max(int(size), 1)
    msg.data = [float(v) for v in values.ravel()]
    return msg


class PayloadEstimator(Node):
    """Estimate parameters online and optionally apply them to the dynamics node."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs) -> None:
        """Declare the parameters, derive the regressor, subscribe."""
        super().__init__(node_name, **kwargs)

        def desc(text: str, read_only: bool = True):
            return ParameterDescriptor(description=text, read_only=read_only)

        self.declare_parameter('system_file', default_system_file(), desc(
            'System description YAML (absolute path or package://<pkg>/<path>).'))
        self.declare_parameter('parameters', ['m6', 'L6c'], desc(
            'Names of the parameters to estimate.'))
        self.declare_parameter('forgetting', 0.999, desc('RLS forgetting factor (0, 1].'))
        self.declare_parameter('excitation', 1e-3, desc(
            'Smallest Frobenius norm of a sample\'s regressor that updates the estimate.'))
        self.declare_parameter('outlier', 10.0, desc(
            'A sample whose residual RMS exceeds this many running residual RMS does not '
            'update, for at most two windows in a row (0 = no check).'))
        self.declare_parameter('window', 21, desc('Savitzky-Golay window (odd, samples).'))
        self.declare_parameter('order', 4, desc('Savitzky-Golay polynomial order.'))
        self.declare_parameter('effort_delay', 0.0, desc(
            'Seconds the efforts act before their stamp (0.5 / rate for sim_node in '
            'lockstep, which publishes with each state the effort of the period before it).'))
        self.declare_parameter('publish_rate', 10.0, desc('Estimate publishing rate (Hz).'))
        self.declare_parameter('qos_depth', 1000, desc('History depth of joint_states.'))
        self.declare_parameter('apply', False, desc(
            'Set the estimates as values.* on target_node.', read_only=False))
        self.declare_parameter('target_node', '/dynamics_node', desc(
            'Node whose values.* receive the estimates.'))
        self.declare_parameter('apply_period', 1.0, desc('Seconds between applications.'))
        self.declare_parameter('apply_tolerance', 0.01, desc(
            'Largest relative standard error of an estimate that is applied.'))
        _, system = load_description(self.get_parameter('system_file').value)
        symbolic = symbolic_model(system)
        chosen = list(self.get_parameter('parameters').value)
        numeric = compile_model(symbolic, 'lambda')
        self.estimator = OnlineEstimator(
            Regressor(symbolic, chosen), numeric,
            forgetting=float(self.get_parameter('forgetting').value),
            excitation=float(self.get_parameter('excitation').value),
            window=int(self.get_parameter('window').value),
            order=int(self.get_parameter('order').value),
            effort_delay=float(self.get_parameter('effort_delay').value),
            outlier=float(self.get_parameter('outlier').value))
        self._coordinates = list(numeric.coordinates)
        self._actuated = list(numeric.actuated)
        rate = float(self.get_parameter('publish_rate').value)
        self._apply_period = float(self.get_parameter('apply_period').value)
        self._tolerance = float(self.get_parameter('apply_tolerance').value)
        if not (rate > 0.0 and self._apply_period > 0.0 and self._tolerance > 0.0):
            raise ValueError('publish_rate, apply_period and apply_tolerance must be > 0')
        self._skipped_messages = 0
        self._last_stamp = float('nan')
        self._apply_refused = ''
        self._applied: dict = {}
        self._pending = None
        self._last_apply = -float('inf')
        target = str(self.get_parameter('target_node').value).rstrip('/')
        self._client = self.create_client(SetParameters, f'{target}/set_parameters')
        self.add_on_set_parameters_callback(self.parameters_callback)
        self._estimate_pub = self.create_publisher(Float64MultiArray, '~/estimate', 10)
        self._covariance_pub = self.create_publisher(Float64MultiArray, '~/covariance', 10)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # Reliable with a deep queue: a dropped state would restart the filter window.
        qos = QoSProfile(depth=int(self.get_parameter('qos_depth').value),
                         history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(JointState, 'joint_states', self.joint_states_callback, qos)
        self.create_timer(1.0 / rate, self.publish_callback)
        self.get_logger().info(f'estimating {", ".join(chosen)}: base parameters '
                               f'{", ".join(self.estimator.labels)}')

    def parameters_callback(self, parameters: List) -> SetParametersResult:
        """Setting ``apply`` again clears an earlier refusal."""
        for parameter in parameters:
            if parameter.name == 'apply':
                self._apply_refused = ''
        return SetParametersResult(successful=True)

    def joint_states_callback(self, msg: JointState) -> None:
        """Feed one joint state (every coordinate with position, velocity, effort)."""
        names = list(msg.name)
        if not (len(msg.position) == len(msg.velocity) == len(msg.effort) == len(names)):
            self._skipped_messages += 1
            return
        slot = {n: k for k, n in enumerate(names)}
        if any(c not in slot for c in self._coordinates):
            self._skipped_messages += 1
            return
        q = np.array([msg.position[slot[c]] for c in self._coordinates])
        qd = np.array([msg.velocity[slot[c]] for c in self._coordinates])
        effort = np.array([msg.effort[slot[j]] for j in self._actuated])
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
                and np.all(np.isfinite(effort))):
            self._skipped_messages += 1
            return
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.estimator.add(stamp, q, qd, effort)
        self._last_stamp = stamp

    def publish_callback(self) -> None:
        """Publish the estimate, its covariance and the diagnostics; apply if asked."""
        rls = self.estimator.rls
        found, undetermined = self.estimator.parameters()
        labels = list(self.estimator.labels) + list(found)
        values = np.concatenate([rls.estimate, [v for v, _ in found.values()]])
        self._estimate_pub.publish(labelled(values, [labels]))
        base = list(self.estimator.labels)
        self._covariance_pub.publish(labelled(rls.covariance, [
            ['rows: ' + ', '.join(base)], ['columns: ' + ', '.join(base)]]))
        if self.get_parameter('apply').value and not self._apply_refused:
            self._apply(found)
        self._diagnostics_pub.publish(self._diagnostics(found, undetermined))

    def _apply(self, found) -> None:
        now = self.get_clock().now().nanoseconds * 1e-9
        if self._pending is not None and now - self._last_apply > CALL_TIMEOUT:
            self._pending.cancel()      # a lost answer does not block applying for ever
            self._pending = None
        if self._pending is not None or now - self._last_apply < self._apply_period:
            return
        ready = {n: v for n, (v, s) in found.items()
                 if self.estimator.rls.updates > 0 and abs(s) <= self._tolerance * abs(v)}
        if not ready or not self._client.service_is_ready():
            return
        request = SetParameters.Request(parameters=[
            Parameter(name=f'values.{n}', value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=float(v)))
            for n, v in ready.items()])
        self._last_apply = now
        self._pending = self._client.call_async(request)
        self._pending.add_done_callback(lambda future: self._applied_callback(future, ready))

    def _applied_callback(self, future, ready) -> None:
        if future.cancelled():
            return
        self._pending = None
        try:
            results = future.result().results
        except Exception as error:  # noqa: B902 - a failed call is reported, not raised
            results, reason = None, str(error)
        if results is not None:
            refused = [f'values.{n}: {r.reason}' for n, r in zip(ready, results)
                       if not r.successful]
            reason = '; '.join(refused)
        if reason:
            self._apply_refused = reason
            self.get_logger().warning(f'values refused by the target node (not retried): '
                                      f'{reason}')
        else:
            self._applied = dict(ready)

    def _diagnostics(self, found, undetermined) -> DiagnosticArray:
        rls = self.estimator.rls
        status = DiagnosticStatus(name='payload_estimator', hardware_id=self.get_name())
        if self._apply_refused:
            status.level, status.message = DiagnosticStatus.ERROR, \
                f'values refused: {self._apply_refused}'
        elif rls.updates == 0:
            status.level, status.message = DiagnosticStatus.WARN, \
                'no update yet (no joint_states, or poorly excited)'
        else:
            status.level, status.message = DiagnosticStatus.OK, 'estimating'
        items = {'updates': rls.updates, 'skipped_poorly_excited': rls.skipped,
                 'skipped_outliers': rls.rejected,
                 'skipped_messages': self._skipped_messages,
                 'undetermined': ', '.join(undetermined),
                 'applied': ', '.join(f'{k}={v:.6g}' for k, v in self._applied.items()),
                 'stamp': f'{self._last_stamp:.6f}'}
        items.update({f'{n}': f'{v:.9g} +- {s:.2g}' for n, (v, s) in found.items()})
        status.values = [KeyValue(key=k, value=str(v)) for k, v in items.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        return msg


def main(args: Optional[Sequence[str]] = None) -> int:
    """Run the node until SIGINT/SIGTERM (exit code 0); 1 if it cannot start."""
    return run_node(PayloadEstimator, NODE_NAME, args, USAGE)


if __name__ == '__main__':
    raise SystemExit(main())
