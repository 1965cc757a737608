"""
``serialdyn call``: a thin rclpy client of ``dynamics_node``'s dynamics services.

``serialdyn call compute_dynamics --q ... [--qd ...] [--qdd ...]`` asks the node's
``~/compute_dynamics`` for the terms at that state and prints them as one JSON object
(``coordinates``, ``inertia``, ``coriolis``, ``inertia_load``, ``inertia_coupling`` as
nested lists, ``gravity``, ``stiffness_forces``, ``damping_forces``,
``generalized_forces``).  ``serialdyn call inverse_dynamics`` sends one point (``--q``,
``--qd``, ``--qdd``) or a trajectory file (``--trajectory FILE``, YAML or JSON:
``joint_names`` and ``points`` with ``positions``, ``velocities``, ``accelerations``) to
``~/inverse_dynamics`` and prints the efforts per point, the modal accelerations and the
first point over ``max_effort``.

The values are in the order of ``--names``; without it, in the node's coordinate order
(read from its latched ``~/coordinates`` topic), or in its actuated-joint order when as many
values as actuated joints are given.  A refused request exits with code 2 and the node's
reason; so does a node that does not answer within ``--timeout``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import yaml

from serialdyn_ros.cli_arguments import CliError, parse_numbers

DEFAULT_NODE = '/dynamics_node'
DEFAULT_TIMEOUT = 10.0


def add_parser(commands) -> None:
    """Add ``call`` and its two services to the ``serialdyn`` sub-command parser."""
    p = commands.add_parser('call', help="ask a running dynamics_node's services "
                                         '(compute_dynamics, inverse_dynamics)')
    p.add_argument('service', choices=('compute_dynamics', 'inverse_dynamics'))
    p.add_argument('--q', nargs='+', metavar='V',
                   help="positions (in --names order; default: the node's coordinates)")
    p.add_argument('--qd', nargs='+', metavar='V', help='velocities (default zeros)')
    p.add_argument('--qdd', nargs='+', metavar='V', help='accelerations (default zeros)')
    p.add_argument('--names', nargs='+', metavar='NAME',
                   help="coordinate names of the values (default: all the node's "
                        'coordinates, or its actuated joints if that many values)')
    p.add_argument('--terms', nargs='+', metavar='TERM',
                   help='compute_dynamics: only these terms (inertia, coriolis, '
                        'inertia_load, inertia_coupling, gravity, stiffness_forces, '
                        'damping_forces, generalized_forces)')
    p.add_argument('--trajectory', metavar='FILE',
                   help='inverse_dynamics: YAML/JSON file with joint_names and points '
                        '(positions, velocities, accelerations) instead of --q/--qd/--qdd')
    p.add_argument('--node', default=DEFAULT_NODE,
                   help=f'the node (default {DEFAULT_NODE})')
    p.add_argument('--timeout', type=float, default=DEFAULT_TIMEOUT,
                   help=f'seconds to wait for the service and its answer '
                        f'(default {DEFAULT_TIMEOUT:g})')
    p.add_argument('--indent', type=int, default=None, help='indent the JSON output')
    p.set_defaults(handler=command_call)


def _matrix(msg) -> List[List[float]]:
    dims = msg.layout.dim
    data = np.asarray(msg.data, dtype=float)
    if len(dims) != 2:
        return data.tolist()
    return data.reshape(dims[0].size, dims[1].size).tolist()


class _Client:
    """Own an rclpy context and node for one call."""

    def __init__(self, timeout: float) -> None:
        import rclpy
        from rclpy.context import Context

        self.timeout = timeout
        self.context = Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node(f'serialdyn_call_{os.getpid()}', context=self.context,
                                      start_parameter_services=False, enable_rosout=False)
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    def coordinates(self, node: str) -> Dict[str, Any]:
        """Return the node's ``~/coordinates`` document (latched topic)."""
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        got: List[str] = []
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        topic = f'{node.rstrip("/")}/coordinates'
        sub = self.node.create_subscription(String, topic, lambda m: got.append(m.data), qos)
        deadline = time.monotonic() + self.timeout
        while not got and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)
        self.node.destroy_subscription(sub)
        if not got:
            raise CliError(f'no coordinates from {topic} within {self.timeout:g} s (is the '
                           'node running, with a model? give --names to skip this)')
        return json.loads(got[0])

    def call(self, srv_type, name: str, request):
        client = self.node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise CliError(f'service {name} is not available within {self.timeout:g} s '
                           '(is dynamics_node running? see --node)')
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=self.timeout)
        if not future.done():
            raise CliError(f'{name} did not answer within {self.timeout:g} s')
        return future.result()


def _names(client: _Client, args: argparse.Namespace, count: int) -> List[str]:
    if args.names:
        return list(args.names)
    doc = client.coordinates(args.node)
    for key in ('coordinates', 'actuated'):
        if len(doc.get(key, ())) == count:
            return list(doc[key])
    raise CliError(f'--q: {count} values, but the node has {len(doc["coordinates"])} '
                   f'coordinates ({", ".join(doc["coordinates"])}) and '
                   f'{len(doc["actuated"])} actuated joints; give --names')


def _values(words: Optional[Sequence[str]], option: str, count: int) -> List[float]:
    values = parse_numbers(words, option)
    if values is None:
        return []
    if len(values) != count:
        raise CliError(f'{option}: expected {count} values (one per name), got {len(values)}')
    return values


def _compute(client: _Client, args: argparse.Namespace) -> Dict[str, Any]:
    from serialdyn_interfaces.srv import ComputeDynamics

    if args.q is None:
        raise CliError('compute_dynamics needs --q')
    positions = parse_numbers(args.q, '--q')
    names = _names(client, args, len(positions))
    request = ComputeDynamics.Request()
    request.state.name = names
    request.state.position = _values(args.q, '--q', len(names))
    request.state.velocity = _values(args.qd, '--qd', len(names))
    request.accelerations = _values(args.qdd, '--qdd', len(names))
    request.terms = list(args.terms or [])
    name = f'{args.node.rstrip("/")}/compute_dynamics'
    response = client.call(ComputeDynamics, name, request)
    if not response.success:
        raise CliError(f'{name} refused: {response.message}')
    out: Dict[str, Any] = {'node': args.node, 'coordinates': list(response.coordinates)}
    for key in ('inertia', 'coriolis', 'inertia_load', 'inertia_coupling'):
        matrix = getattr(response, key)
        if len(matrix.data):
            out[key] = _matrix(matrix)
    for key in ('gravity', 'stiffness_forces', 'damping_forces', 'generalized_forces'):
        values = list(getattr(response, key))
        if values:
            out[key] = values
    if response.message:
        out['message'] = response.message
    return out


def _trajectory_file(path: str) -> Dict[str, Any]:
    try:
        with open(path, encoding='utf-8') as handle:
            doc = yaml.safe_load(handle)
    except (OSError, yaml.YAMLError) as error:
        raise CliError(f'--trajectory: cannot read {path}: {error}') from None
    if not isinstance(doc, dict) or not isinstance(doc.get('joint_names'), list) or \
            not isinstance(doc.get('points'), list):
        raise CliError('--trajectory: expected a mapping with joint_names (list) and points '
                       '(list of {positions, velocities, accelerations})')
    return doc


def _numbers(values: Any, where: str) -> List[float]:
    if values is None:
        return []
    if not isinstance(values, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise CliError(f'--trajectory: {where} must be a list of numbers')
    return [float(v) for v in values]


def _inverse(client: _Client, args: argparse.Namespace) -> Dict[str, Any]:
    from serialdyn_interfaces.srv import InverseDynamics
    from trajectory_msgs.msg import JointTrajectoryPoint

    request = InverseDynamics.Request()
    trajectory = request.trajectory
    if args.trajectory:
        if args.q is not None or args.qd is not None or args.qdd is not None:
            raise CliError('give either --trajectory or --q/--qd/--qdd')
        doc = _trajectory_file(args.trajectory)
        trajectory.joint_names = [str(n) for n in doc['joint_names']]
        for k, item in enumerate(doc['points']):
            if not isinstance(item, dict):
                raise CliError(f'--trajectory: points[{k}] must be a mapping')
            point = JointTrajectoryPoint()
            point.positions = _numbers(item.get('positions'), f'points[{k}].positions')
            point.velocities = _numbers(item.get('velocities'), f'points[{k}].velocities')
            point.accelerations = _numbers(item.get('accelerations'),
                                           f'points[{k}].accelerations')
            trajectory.points.append(point)
    else:
        if args.q is None:
            raise CliError('inverse_dynamics needs --q (one point) or --trajectory FILE')
        names = _names(client, args, len(parse_numbers(args.q, '--q')))
        trajectory.joint_names = names
        point = JointTrajectoryPoint()
        point.positions = _values(args.q, '--q', len(names))
        point.velocities = _values(args.qd, '--qd', len(names))
        point.accelerations = _values(args.qdd, '--qdd', len(names))
        trajectory.points = [point]
    name = f'{args.node.rstrip("/")}/inverse_dynamics'
    response = client.call(InverseDynamics, name, request)
    if not response.success:
        raise CliError(f'{name} refused: {response.message}')
    out = {'node': args.node, 'joint_names': list(response.trajectory.joint_names),
           'efforts': [list(p.effort) for p in response.trajectory.points],
           'modal_coordinates': list(response.modal_coordinates),
           'modal_accelerations': _matrix(response.modal_accelerations),
           'max_effort': response.max_effort, 'first_violation': response.first_violation}
    if response.message:
        out['message'] = response.message
    return out


def command_call(args: argparse.Namespace) -> int:
    """Call one of the node's dynamics services and print the answer as JSON."""
    if not args.timeout > 0.0:
        raise CliError(f'--timeout must be > 0, got {args.timeout}')
    try:
        import serialdyn_interfaces.srv  # noqa: F401
    except ImportError:
        raise CliError('serialdyn_interfaces is not available: build it (scripts/setup) and '
                       'source scripts/env.sh') from None
    client = _Client(args.timeout)
    try:
        out = _compute(client, args) if args.service == 'compute_dynamics' \
            else _inverse(client, args)
    finally:
        client.close()
    print(json.dumps(out, indent=args.indent))
    return 0
