r"""
Run the ``serialdyn`` command: evaluate, derive, describe and time a coupled system.

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + D \dot q + K q + G(q) = B \tau

==============================  ==============================================================
Command                         Output
==============================  ==============================================================
``serialdyn eval SYSTEM``       one JSON object: ``M``, ``C``, ``G``, ``K``, ``D``, ``B``,
                                ``blocks``, ``generalized_forces``
                                (:math:`M\ddot q + C\dot q + D\dot q + Kq + G`),
                                energies, the parameters used
``serialdyn derive SYSTEM``     closed-form terms (text as the paper prints them, latex,
                                python or json), see :mod:`serialdyn_ros.core.printing`
``serialdyn info SYSTEM``       coordinates, actuated joints, parameters, beam constants
``serialdyn modes SYSTEM``      natural frequencies (Hz) and mode shapes at ``--q``, joints
                                ``--hold`` or free (:mod:`serialdyn_ros.core.natural_modes`)
``serialdyn time SYSTEM``       derivation times of the composed and direct routes
``serialdyn plot SYSTEM``       a PNG: heat map of M with its blocks (``--what inertia``), or
                                a run's joint tracking (``--what tracking --input RUN.json``),
                                see :mod:`serialdyn_ros.core.plotting` (needs matplotlib)
``serialdyn cache list|clear``  the model cache (:mod:`serialdyn_ros.core.cache`)
``serialdyn bench ...``         the benchmarks (``python -m bench.run ...``, source tree only)
==============================  ==============================================================

``SYSTEM`` is a YAML file (``shared/spec/system-description.md``) or the name of an
embedded configuration (``mobile_manipulator``, ``macro_micro``), looked up in the package
share directory and then in the source tree's ``config/``.  Every user error exits with
status 2 and one line ``serialdyn: error: <message>`` on stderr.

Numbers after ``--q``, ``--qd``, ``--qdd`` and ``--gravity`` may be given as separate
words (``--q 0 -1e-3 2``) or comma separated (``--q=0,-1e-3,2``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
from pathlib import Path
import platform
import sys
from typing import List, NoReturn, Optional, Sequence

import numpy as np

from .cli_arguments import (
    checked_settings, CliError, join_number_lists, one_line, parse_numbers, PROG,
    state_vector)
from .cli_systems import load

DEFAULT_REPEAT = 3


class _Parser(argparse.ArgumentParser):
    """Turn argparse's usage errors into :class:`CliError` (one line, exit 2)."""

    def __init__(self, *args, **kwargs) -> None:
        """Build the parser; options are never abbreviated."""
        kwargs.setdefault('allow_abbrev', False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        """Raise instead of printing the usage and exiting."""
        raise CliError(message)


def _finite(document: object, where: str = 'result') -> None:
    """Raise :class:`CliError` if any number in ``document`` is not finite."""
    if isinstance(document, dict):
        for key, value in document.items():
            _finite(value, f'{where}.{key}' if where != 'result' else key)
    elif isinstance(document, list):
        for value in document:
            _finite(value, where)
    elif isinstance(document, float) and not math.isfinite(document):
        raise CliError(f'{where} is not finite at this state (check the state and the '
                       'parameters)')


def _matrix(value: np.ndarray) -> List:
    return np.asarray(value, dtype=float).tolist()


# -- commands ----------------------------------------------------------------------------

def _system_settings_gravity(args: argparse.Namespace):
    """Return the system, its checked ``--set`` overrides and the ``--gravity`` override."""
    system = load(args.system, args.set)
    overrides = checked_settings(args.set, system)
    gravity = parse_numbers(args.gravity, '--gravity')
    if gravity is not None and len(gravity) != 3:
        raise CliError(f'--gravity: expected 3 values (gx gy gz), got {len(gravity)}')
    return system, overrides, gravity


def _warn_degraded(report, system, method: str, cache_dir: Optional[str]) -> None:
    """Say on stderr that the library is below -O2; start the background -O2 build."""
    if report.degraded:
        from .core.build_worker import upgrade_if_degraded
        upgrade = upgrade_if_degraded(report, system, None, cache_dir, method)
        print(f'serialdyn: warning: {report.compile_note}{upgrade}', file=sys.stderr)


def command_eval(args: argparse.Namespace) -> int:
    """Evaluate every term at one state and print one JSON object."""
    from .core.backends import available_backends
    from .core.pipeline import build_model
    from .core.routes import resolve_route
    system, overrides, gravity = _system_settings_gravity(args)
    coordinates = system.coordinate_names
    q = state_vector(args.q, '--q', coordinates)
    qd = state_vector(args.qd, '--qd', coordinates)
    qdd = state_vector(args.qdd, '--qdd', coordinates)
    cache_dir = None if args.no_cache else (args.cache_dir or _default_cache_dir())
    backend = args.backend
    if backend == 'auto' and cache_dir is None and resolve_route(
            system, args.route, args.method, 'c')[0] != 'recursive':
        # compiling C pays off only when the library is kept for the next call (the
        # recursive kernels compile in seconds and need C)
        backend = next((b for b in available_backends() if b != 'c'), 'auto')
    try:
        model, report = build_model(system, method=args.method, cache_dir=cache_dir,
                                    backend=backend, route=args.route)
    except (ValueError, OSError, RuntimeError) as error:
        raise CliError(f'cannot build the numeric model (backend {backend}): {error}') \
            from None
    _warn_degraded(report, system, args.method, cache_dir)
    model = model.with_values(overrides, gravity)
    M, G = model.mass_and_gravity(q)
    C = model.coriolis_matrix(q, qd)
    K = model.stiffness_matrix()
    D = model.damping_matrix()
    forces = M @ qdd + C @ qd + D @ qd + K @ q + G
    kinetic, gravity_potential, elastic_potential = model.energies(q, qd)
    blocks = model.blocks(q)
    document = {
        'system': system.name,
        'method': args.method,
        'backend': model.backend,
        'cache': report.cache_status,
        'route': report.route, 'route_note': report.route_note,
        'coordinates': list(model.coordinates),
        'actuated': list(model.actuated),
        'q': _matrix(q), 'qd': _matrix(qd), 'qdd': _matrix(qdd),
        'gravity': _matrix(model.gravity),
        'parameters': {k: float(v) for k, v in sorted(model.values.items())},
        'M': _matrix(M), 'C': _matrix(C), 'G': _matrix(G), 'K': _matrix(K),
        'D': _matrix(D), 'B': _matrix(model.input_matrix()),
        'blocks': {name: _matrix(blocks[name]) for name in ('M_L', 'M_LS', 'M_cp', 'M_S')},
        'generalized_forces': _matrix(forces),
        'kinetic_energy': kinetic,
        'potential_energy': gravity_potential + elastic_potential,
        'gravity_potential_energy': gravity_potential,
        'elastic_potential_energy': elastic_potential,
    }
    _finite(document)
    indent = args.indent if args.indent is not None and args.indent >= 0 else None
    sys.stdout.write(json.dumps(document, indent=indent, allow_nan=False) + '\n')
    return 0


def command_modes(args: argparse.Namespace) -> int:
    """Print the natural frequencies and mode shapes at a configuration."""
    from .core.natural_modes import natural_modes
    from .core.pipeline import build_model
    from .core.routes import resolve_route
    system, overrides, gravity = _system_settings_gravity(args)
    q = state_vector(args.q, '--q', system.coordinate_names)
    hold = [name.strip() for group in args.hold or () for word in group
            for name in word.split(',') if name.strip()]
    joints = list(system.large_arm.joint_names + system.small_arm.joint_names)
    hold = joints if hold == ['all'] else hold
    unknown = [name for name in hold if name not in joints]
    if unknown:
        raise CliError(f'--hold: {", ".join(unknown)} not a joint of {system.name} '
                       f'(joints: {", ".join(joints)}, or all)')
    cache_dir = None if args.no_cache else (args.cache_dir or _default_cache_dir())
    try:
        model = build_model(system, method=args.method,
                            cache_dir=cache_dir).model.with_values(overrides, gravity)
        modes = natural_modes(model, q, hold, relax=not args.no_relax)
    except (ValueError, OSError, RuntimeError, np.linalg.LinAlgError) as error:
        raise CliError(f'cannot compute the natural modes: {error}') from None
    document = dict(system=system.name, **modes.to_json())
    _finite(document)
    sys.stdout.write(json.dumps(document, indent=1) + '\n' if args.format == 'json'
                     else modes.to_text(system.name))
    return 0


def command_derive(args: argparse.Namespace) -> int:
    """Print the closed-form terms."""
    from .core.pipeline import derive
    from .core.printing import closed_form, format_closed_form, term_names
    try:
        names = term_names(args.terms)
    except ValueError as error:
        raise CliError(f'--terms: {error}') from None
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise CliError(f'--timeout: must be a positive number of seconds, got {args.timeout:g}')
    system = load(args.system)
    model = derive(system, args.method)
    form = closed_form(model, names, args.simplify, args.timeout)
    try:
        text = format_closed_form(form, args.format)
    except ValueError as error:
        raise CliError(str(error)) from None
    if args.output:
        try:
            with open(args.output, 'w', encoding='utf-8') as stream:
                stream.write(text)
        except OSError as error:
            raise CliError(f'--output: cannot write {args.output!r}: '
                           f'{error.strerror or error}') from None
    else:
        sys.stdout.write(text)
    if form.fallbacks:
        print(f'{PROG}: note: {len(form.fallbacks)} entr'
              f'{"y was" if len(form.fallbacks) == 1 else "ies were"} kept less simplified '
              f'than --simplify {args.simplify} (listed in the output)', file=sys.stderr)
    return 0


def command_info(args: argparse.Namespace) -> int:
    """Print the coordinates, actuated joints, parameters and beam constants."""
    from .core.reports import info_text, system_info
    info = system_info(load(args.system))
    if args.format == 'json':
        sys.stdout.write(json.dumps(info, indent=1) + '\n')
    else:
        sys.stdout.write(info_text(info))
    return 0


def command_time(args: argparse.Namespace) -> int:
    """Print the derivation times of the composed and direct routes."""
    import symengine

    from .core.reports import derivation_times_text, measure_derivation
    if args.repeat < 1:
        raise CliError(f'--repeat: must be at least 1, got {args.repeat}')
    system = load(args.system)
    times = measure_derivation(system, args.repeat)
    environment = (f'Python {platform.python_version()}, symengine {symengine.__version__}, '
                   f'{platform.system()} {platform.machine()}')
    if args.format == 'json':
        document = {'system': system.name, 'coordinates': len(system.coordinate_names),
                    'repeat': args.repeat, 'environment': environment, 'seconds': times}
        sys.stdout.write(json.dumps(document, indent=1) + '\n')
    else:
        sys.stdout.write(derivation_times_text(system, times, args.repeat, environment))
    return 0


def _plot_output(args: argparse.Namespace, system_name: str) -> Path:
    """Return the PNG file to write: ``--output``, or ``<system>-<what>.png`` here."""
    output = Path(args.output) if args.output else Path(f'{system_name}-{args.what}.png')
    if output.suffix.lower() != '.png':
        raise CliError(f'--output: {str(output)!r} must end in .png (the plot is a PNG image)')
    if output.is_dir():
        raise CliError(f'--output: {str(output)!r} is a directory')
    return output


def _modal_figure(args: argparse.Namespace, system):
    """Return the figure of the modal coordinates of --input and every --compare run."""
    from .core import plotting
    if not args.input:
        raise CliError('--what modal needs --input RUN.json (a record of demo '
                       '--record-tracking)')
    runs = [(args.label or Path(args.input).stem, args.input)]
    for item in args.compare:
        label, sep, path = item.partition('=')
        if not sep or not label or not path:
            raise CliError(f'--compare: expected LABEL=RUN.json, got {item!r}')
        runs.append((label, path))
    series = []
    for label, path in runs:
        try:
            document = json.loads(Path(path).read_text(encoding='utf-8'))
            time, names, positions = plotting.modal_series(document, path)
        except plotting.TrackingRecordError as error:
            raise CliError(f'{path!r}: {error}') from None
        except (OSError, ValueError) as error:
            raise CliError(f'cannot read {path!r}: {getattr(error, "strerror", None) or error}'
                           ) from None
        unknown = [n for n in names if n not in system.coordinate_names]
        if unknown:
            raise CliError(f'{path!r}: {", ".join(unknown)} are not coordinates of '
                           f'{system.name}')
        series.append((label, time, names, positions))
    if any(list(s[2]) != list(series[0][2]) for s in series):
        raise CliError('the runs do not have the same modal coordinates')
    return plotting.modal_figure(series, title=f'{system.name}: modal coordinates')


def command_plot(args: argparse.Namespace) -> int:
    """Draw the mass matrix or a run's tracking as a PNG; print the file written."""
    from .core import plotting
    try:
        plotting.require_matplotlib()
    except plotting.PlottingUnavailable as error:
        raise CliError(str(error)) from None
    system = load(args.system, args.set if args.what == 'inertia' else None)
    output = _plot_output(args, system.name)
    if (args.compare or args.label) and args.what != 'modal':
        raise CliError('--compare and --label apply to --what modal only')
    if args.what == 'modal':
        figure = _modal_figure(args, system)
    elif args.what == 'tracking':
        for option, given in (('--q', args.q), ('--set', args.set)):
            if given is not None:
                raise CliError(f'{option}: applies to --what inertia only')
        if not args.input:
            raise CliError('--what tracking needs --input RUN.json (a tracking record)')
        try:
            record = plotting.read_tracking_record(args.input)
        except plotting.TrackingRecordError as error:
            raise CliError(f'--input {args.input!r}: {error}') from None
        except OSError as error:
            raise CliError(f'--input: cannot read {args.input!r}: '
                           f'{error.strerror or error}') from None
        joints = list(system.large_arm.joint_names + system.small_arm.joint_names)
        unknown = [name for name in record.joints if name not in joints]
        if unknown:
            raise CliError(f'--input {args.input!r}: joint(s) {", ".join(unknown)} are not '
                           f'joints of {system.name} ({", ".join(joints)})')
        figure = plotting.tracking_figure(
            record,
            title=record.title or f'{system.name}: joint tracking ({Path(args.input).name})')
    else:
        if args.input:
            raise CliError('--input: applies to --what tracking only')
        from .core.backends import available_backends
        from .core.pipeline import build_model
        overrides = checked_settings(args.set, system)
        q = state_vector(args.q, '--q', system.coordinate_names)
        # no cache here: the fastest JIT beats compiling C for one evaluation
        backend = next((b for b in available_backends() if b != 'c'), 'auto')
        try:
            model = build_model(system, method=args.method,
                                backend=backend).model.with_values(overrides)
            figure = plotting.inertia_figure(model, q)
        except (ValueError, OSError, RuntimeError) as error:
            raise CliError(f'cannot evaluate M (backend {backend}): {error}') from None
    try:
        plotting.save_figure(figure, output)
    except OSError as error:
        raise CliError(f'--output: cannot write {str(output)!r}: '
                       f'{error.strerror or error}') from None
    sys.stdout.write(f'{output}\n')
    return 0


def _default_cache_dir() -> str:
    """Return the default model cache directory."""
    from .core.cache import default_cache_dir
    return default_cache_dir()


def _optional_module(name: str):
    """Return the module ``name``, or None if it does not exist (``bench`` off the tree)."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as error:
        if error.name and (name == error.name or name.startswith(error.name + '.')):
            return None
        raise


def command_cache(args: argparse.Namespace) -> int:
    """List or clear the model cache."""
    from .core import cache
    action = {'list': cache.cli_list, 'clear': cache.cli_clear}[args.action]
    try:
        return int(action(args.cache_dir) or 0)
    except OSError as error:
        raise CliError(f'cache {args.action}: {error.strerror or error}') from None


def run_bench(argv: Sequence[str]) -> int:
    """Run the benchmarks of the source tree's ``bench`` package with ``argv``."""
    bench = _optional_module('bench.run')
    root = Path(__file__).resolve().parent.parent
    if bench is None and (root / 'bench' / 'run.py').is_file():
        sys.path.insert(0, str(root))
        bench = _optional_module('bench.run')
    if bench is None or not hasattr(bench, 'main'):
        raise CliError('the benchmarks are not available in this installation (run from the '
                       'source tree, where bench/ provides them)')
    return int(bench.main(list(argv)) or 0)


# -- parser ------------------------------------------------------------------------------

def _add_system(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('system', metavar='SYSTEM',
                        help='system description (YAML file) or embedded config name '
                             '(mobile_manipulator, macro_micro)')


def _add_method(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--method', choices=('composed', 'direct'), default='composed',
                        help="derivation route: the paper's composition (default) or the "
                             'whole chain at once')


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of the ``serialdyn`` command."""
    parser = _Parser(prog=PROG, description='Coupled dynamics of a small arm on a large arm: '
                                            'M qdd + C qd + D qd + K q + G = B tau.')
    commands = parser.add_subparsers(dest='command', metavar='COMMAND', parser_class=_Parser)
    commands.required = True
    cache_default = os.environ.get('SERIALDYN_CACHE_DIR') or None

    p = commands.add_parser('eval', help='evaluate M, C, G, K, D, B and the forces at a state '
                                         '(JSON)')
    _add_system(p)
    p.add_argument('--q', nargs='+', metavar='V', required=True,
                   help='coordinates, in model order (see serialdyn info)')
    p.add_argument('--qd', nargs='+', metavar='V', help='velocities (default zeros)')
    p.add_argument('--qdd', nargs='+', metavar='V', help='accelerations (default zeros)')
    p.add_argument('--set', nargs='+', action='append', metavar='NAME=VALUE',
                   help='override parameter values')
    p.add_argument('--gravity', nargs='+', metavar='G',
                   help="gravity vector gx gy gz in the world frame (default: the system's)")
    _add_method(p)
    p.add_argument('--backend', choices=('auto', 'c', 'llvm', 'lambda'), default='auto',
                   help='numeric backend (default auto: compiled C when the cache is used '
                        'or the route is recursive, else the fastest JIT)')
    p.add_argument('--route', choices=('auto', 'expanded', 'composed', 'measured', 'recursive'),
                   default='auto',
                   help='evaluation route: auto (default: recursive for a rigid system of 7+ '
                        'coordinates, else expanded; the choice is printed as route and '
                        'route_note), expanded (the closed form of the whole chain), '
                        'composed (each arm\'s own kernel with the coupling assembled at '
                        'evaluation time, c backend), measured (expanded and composed both '
                        'built, the faster kept) or recursive (straight-line recursive '
                        'algorithms, rigid chains, c backend, nothing derived)')
    p.add_argument('--cache-dir', default=cache_default,
                   help='model cache directory (default $SERIALDYN_CACHE_DIR, else the '
                        'user cache directory)')
    p.add_argument('--no-cache', action='store_true', help='do not use the model cache')
    p.add_argument('--indent', type=int, default=None, help='indent the JSON output')
    p.set_defaults(handler=command_eval)

    p = commands.add_parser('modes', help='natural frequencies (Hz) and mode shapes at a '
                                          'configuration, joints held or free')
    _add_system(p)
    p.add_argument('--q', nargs='+', metavar='V', help='configuration, in model order '
                   '(default zeros); the modal coordinates start the static relaxation')
    p.add_argument('--hold', nargs='+', action='append', metavar='JOINT',
                   help='joints to clamp (comma separated, or all); default: all free')
    p.add_argument('--no-relax', action='store_true', help='linearise at --q as given '
                   '(default: modal coordinates moved to their static equilibrium first)')
    p.add_argument('--set', nargs='+', action='append', metavar='NAME=VALUE',
                   help='override parameter values')
    p.add_argument('--gravity', nargs='+', metavar='G', help='gravity vector gx gy gz')
    p.add_argument('--format', choices=('text', 'json'), default='text')
    _add_method(p)
    p.add_argument('--cache-dir', default=cache_default, help='model cache directory')
    p.add_argument('--no-cache', action='store_true', help='do not use the model cache')
    p.set_defaults(handler=command_modes)

    p = commands.add_parser('derive', help='print the closed-form terms')
    _add_system(p)
    p.add_argument('--terms', default='M_cp,M_LS,M,C,G,K,B',
                   help='comma-separated terms among M_cp, M_LS, M_L, M_S, M, C, G, K, B '
                        '(default: M_cp,M_LS,M,C,G,K,B)')
    p.add_argument('--format', choices=('text', 'latex', 'python', 'json'), default='text')
    p.add_argument('--simplify', choices=('none', 'fast', 'full'), default='fast')
    p.add_argument('--timeout', type=float, default=10.0,
                   help='time budget per entry in seconds (default 10); an entry over it '
                        'is kept less simplified')
    _add_method(p)
    p.add_argument('--output', '-o', metavar='FILE', help='write to FILE instead of stdout')
    p.set_defaults(handler=command_derive)

    p = commands.add_parser('info', help='show coordinates, parameters and beam constants')
    _add_system(p)
    p.add_argument('--format', choices=('text', 'json'), default='text')
    p.set_defaults(handler=command_info)

    p = commands.add_parser('time', help='time the composed and direct derivations')
    _add_system(p)
    p.add_argument('--repeat', type=int, default=DEFAULT_REPEAT,
                   help=f'runs per route, the best is shown (default {DEFAULT_REPEAT})')
    p.add_argument('--format', choices=('text', 'json'), default='text')
    p.set_defaults(handler=command_time)

    p = commands.add_parser('plot', help="draw M and its blocks, or a run's tracking, as a "
                                         'PNG (needs matplotlib)')
    _add_system(p)
    p.add_argument('--what', choices=('inertia', 'tracking', 'modal'), default='inertia',
                   help='inertia (default): heat map of M at the state with its blocks; '
                        'tracking: desired vs measured joints of a run (--input); modal: '
                        'the modal coordinates of runs against time (--input, --compare)')
    p.add_argument('--q', nargs='+', metavar='V',
                   help='coordinates, in model order (default zeros; inertia only)')
    p.add_argument('--set', nargs='+', action='append', metavar='NAME=VALUE',
                   help='override parameter values (inertia only)')
    _add_method(p)
    p.add_argument('--input', metavar='RUN.json',
                   help='tracking record (JSON, see serialdyn_ros.core.plotting)')
    p.add_argument('--compare', metavar='LABEL=RUN.json', action='append', default=[],
                   help='modal only: another run on the same axes (repeatable)')
    p.add_argument('--label', default=None,
                   help='modal only: the legend label of --input (default its file name)')
    p.add_argument('--output', '-o', metavar='FILE.png',
                   help='PNG file to write (default SYSTEM-WHAT.png here)')
    p.set_defaults(handler=command_plot)

    p = commands.add_parser('cache', help='list or clear the model cache')
    p.add_argument('action', choices=('list', 'clear'))
    p.add_argument('--cache-dir', default=cache_default,
                   help='model cache directory (default $SERIALDYN_CACHE_DIR)')
    p.set_defaults(handler=command_cache)

    from .ros.call import add_parser as add_call_parser  # rclpy is imported only by a call
    add_call_parser(commands)
    from .cli_identify import add_parser as add_identify_parser
    add_identify_parser(commands)

    commands.add_parser('bench', help='run the benchmarks (source tree only; the '
                                      'arguments go to python -m bench.run)', add_help=False)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    from .core.description import DescriptionError
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        if words[:1] == ['bench']:
            return run_bench(words[1:])
        args = parser.parse_args(join_number_lists(words))
        return args.handler(args)
    except SystemExit as stop:  # --help
        return stop.code if isinstance(stop.code, int) else 0
    except (CliError, DescriptionError) as error:
        print(f'{PROG}: error: {one_line(error)}', file=sys.stderr)
        return 2
    except BrokenPipeError:
        try:
            sys.stdout.close()
        except OSError:
            pass
        return 0
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
