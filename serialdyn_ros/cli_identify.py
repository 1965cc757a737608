"""
``serialdyn identify``: least-squares estimate of chosen parameters from a recording.

The logic is in :mod:`serialdyn_ros.core.identification` (filtering, least squares) and
:mod:`serialdyn_ros.core.regressor` (the linear parametrization); this module is the
command line.
"""

import argparse
import json

from .cli_arguments import CliError, checked_settings
from .core.identification import DEFAULT_ORDER, DEFAULT_WINDOW


def add_parser(commands) -> None:
    """Add ``identify`` to the ``serialdyn`` sub-command parser."""
    p = commands.add_parser('identify', help='estimate chosen parameters (a payload) from '
                                             'joint_states (MCAP or CSV) by least squares')
    p.add_argument('system', metavar='SYSTEM',
                   help='system description (YAML file) or embedded config name')
    p.add_argument('--input', required=True, metavar='FILE',
                   help='an MCAP with /joint_states (position, velocity, effort; demo --mcap '
                        'or ros2 bag record -s mcap) or a CSV with header time,pos.<coord>...,'
                        'vel.<coord>... (optional),eff.<joint>...')
    p.add_argument('--parameters', required=True, metavar='NAMES',
                   help='comma-separated parameters to identify, e.g. m6,L6c')
    p.add_argument('--set', nargs='+', action='append', metavar='NAME=VALUE',
                   help='values of the other parameters (default: the description\'s)')
    p.add_argument('--window', type=int, default=DEFAULT_WINDOW,
                   help=f'Savitzky-Golay window in samples, odd (default {DEFAULT_WINDOW})')
    p.add_argument('--order', type=int, default=DEFAULT_ORDER,
                   help=f'Savitzky-Golay polynomial order (default {DEFAULT_ORDER})')
    p.add_argument('--effort-delay', type=float, default=0.0, metavar='SECONDS',
                   help='the efforts act this long before their stamp (default 0; 0.5 / rate '
                        'for a demo recording in lockstep, whose efforts are those held over '
                        'the period before each state)')
    p.add_argument('--format', choices=('text', 'json'), default='text')
    p.set_defaults(handler=command_identify)


def command_identify(args: argparse.Namespace) -> int:
    """Identify the parameters and print the estimate."""
    from .cli_systems import load
    from .core.evaluate import compile_model
    from .core.identification import IdentificationError, read_and_identify
    from .core.pipeline import symbolic_model
    from .core.regressor import Regressor, RegressorError

    system = load(args.system, args.set)
    overrides = checked_settings(args.set, system)
    chosen = [name.strip() for name in args.parameters.split(',') if name.strip()]
    try:
        symbolic = symbolic_model(system)
        regressor = Regressor(symbolic, chosen)
        numeric = compile_model(symbolic, 'lambda').with_values(overrides)
        result = read_and_identify(regressor, numeric, args.input, args.window, args.order,
                                   args.effort_delay)
    except (RegressorError, IdentificationError) as error:
        raise CliError(str(error)) from None
    if args.format == 'json':
        print(json.dumps(result.to_json(), indent=2))
    else:
        print(result.to_text())
    return 0
