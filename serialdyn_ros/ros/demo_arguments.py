"""Parse the arguments of ``demo`` (see ``demo --help``; the demo itself is :mod:`.demo`)."""

import argparse
from typing import Optional, Sequence

from serialdyn_ros.core.collocated import CONTROL_LAWS
from serialdyn_ros.ros import demo_payload
from serialdyn_ros.ros.common import OneLineArgumentParser
from serialdyn_ros.ros.demo_vibration import DEFAULT_DIVERGED, parse_impulse


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    parser = OneLineArgumentParser(
        prog='demo', description='Closed-loop computed-torque demo: dynamics_node, sim_node '
                                 'and reference_node, with live tracking error.')
    parser.add_argument('--config', default='mobile_manipulator',
                        help='mobile_manipulator, macro_micro or a path to a description '
                             'YAML (default: mobile_manipulator)')
    parser.add_argument('--duration', type=float, default=20.0,
                        help='simulated seconds of tracking (default 20)')
    parser.add_argument('--wall-limit', type=float, default=None,
                        help='stop tracking after this many seconds of wall time (default '
                             '3 x duration + 60; a loaded machine runs the lockstep loop '
                             'slower than real time)')
    parser.add_argument('--rate', type=float, default=1000.0,
                        help='joint_states rate of the simulator in Hz (default 1000)')
    parser.add_argument('--kp', type=float, default=None, help='proportional gain')
    parser.add_argument('--kd', type=float, default=None, help='derivative gain')
    parser.add_argument('--amplitude', type=float, default=None,
                        help='reference amplitude bound for every joint (rad or m)')
    parser.add_argument('--realtime', action='store_true',
                        help='free-running simulator (commands act when they arrive) '
                             'instead of lockstep')
    parser.add_argument('--prediction', type=float, default=None,
                        help='prediction_time of the dynamics node in seconds (default: '
                             'half a period; with --realtime the node also predicts over '
                             "each state's age)")
    parser.add_argument('--max-rms', type=float, default=None,
                        help='exit with code 2 if any joint RMS error exceeds this')
    parser.add_argument('--diverged', type=float, default=DEFAULT_DIVERGED,
                        help='stop with exit code 3 when a one-second RMS joint error '
                             f'exceeds this (rad or m, default {DEFAULT_DIVERGED:g})')
    parser.add_argument('--law', choices=('auto',) + CONTROL_LAWS, default='auto',
                        help='control_law of the dynamics node (default auto: collocated '
                             'for a free-running loop on a system with modal coordinates, '
                             'else exact; see serialdyn_ros.core.collocated)')
    parser.add_argument('--damping', action='store_true',
                        help="damp the large arm's vibration: through the small arm with "
                             'the exact law (vibration_damping), the slow swing of the '
                             "large arm's joints with the collocated law (swing_damping); "
                             'documented defaults, serialdyn_ros.ros.demo_vibration')
    parser.add_argument('--impulse', metavar='T,FX,FY,FZ', default=None,
                        help="a 10 ms force pulse (N, large arm's tip frame) T s after the "
                             'start of tracking; without --amplitude the reference holds '
                             'the initial pose')
    parser.add_argument('--json', default=None,
                        help='also write the summary as JSON to this file')
    parser.add_argument('--record-tracking', metavar='FILE.json', default=None,
                        help='write the tracked samples as a tracking record (desired and '
                             'measured joints) for `serialdyn plot SYSTEM --what tracking '
                             '--input FILE.json`')
    parser.add_argument('--mcap', metavar='FILE.mcap', default=None,
                        help='record the topics of the run to an MCAP file (Foxglove, '
                             "PlotJuggler); needs pip install 'serialdyn_ros[record]'")
    parser.add_argument('--mcap-no-terms', action='store_true',
                        help='with --mcap, leave out ~/inertia, ~/coriolis, ~/gravity, '
                             '~/stiffness_forces and ~/coupling/*: the dynamics node computes '
                             'and publishes them only for a subscriber, which slows the loop')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID of the demo graph (default: inherited); use a '
                             'domain of its own on a shared machine, since stray nodes of the '
                             'same names (dynamics_node, joint_states) disturb the loop')
    parser.add_argument('--verbose', action='store_true',
                        help="show the nodes' own output instead of logging it to files")
    demo_payload.add_arguments(parser)
    args = parser.parse_args(argv)
    demo_payload.check_arguments(parser, args)
    if not args.duration > 0.0 or not args.rate > 0.0:
        parser.error('--duration and --rate must be positive')
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        parser.error('--domain-id must be in 0..232')
    if args.mcap_no_terms and args.mcap is None:
        parser.error('--mcap-no-terms applies to --mcap only')
    if args.impulse is not None:
        try:
            args.impulse = parse_impulse(args.impulse)
        except ValueError as error:
            parser.error(f'--impulse: {error}')
    if not args.diverged > 0.0:
        parser.error('--diverged must be positive')
    if args.wall_limit is not None and not args.wall_limit > 0.0:
        parser.error('--wall-limit must be positive')
    return args
