r"""
Payload options of the demo: ``--payload-error``, ``--estimate`` and ``--noise``.

``--payload-error E`` runs the plant (``sim_node``) with :math:`(1 + E)` times the mass of
the small arm's last massive link (the mass parameter named by the description, ``m6`` on
the default ``mobile_manipulator``), while ``dynamics_node`` keeps the description's value:
the model is wrong by :math:`E`, and computed torque tracks worse.

``--estimate [T]`` also runs ``payload_estimator`` on that link's mass and the parameters
of its centre of mass (``m6, L6c``), from the start (it estimates while the loop holds the
initial pose and while it tracks), and at ``T`` seconds of tracking (default: half of
``--duration``) sets its ``apply`` parameter to true, as a user would with ``ros2 param
set /payload_estimator apply true``: from then on it sets ``values.m6``, ``values.L6c`` on
``dynamics_node`` once a second.  The summary then reports

=========================  ===============================================================
Line                       Meaning
=========================  ===============================================================
``convergence``            joint_states time from the estimator's first update, and time
                           of tracking, from which every published estimate of the mass
                           ``m`` and of ``m * c`` (each centre-of-mass parameter ``c``)
                           stays within :data:`CONVERGED` of the plant's
``final``                  the last estimate and its relative error
``applied``                tracking time at which ``dynamics_node`` first took a value
                           (its ``/parameter_events``)
``before`` / ``after``     tracking RMS per joint before that time, and after it once the
                           error of the wrong model has decayed (:data:`SETTLE` later)
=========================  ===============================================================

The estimates and their joint_states stamps come from the estimator's ``/diagnostics``
(``stamp`` is the stamp of the last state it processed), so the times do not depend on
how late messages arrive.  ``--noise S`` adds white noise of standard deviation ``S`` (rad
or m) to the positions ``sim_node`` publishes (``noise``, seed 0).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import math
from typing import Dict, List, Optional, Sequence, Tuple

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rcl_interfaces.msg import (
    Parameter, ParameterEvent, ParameterType, ParameterValue)
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.qos import qos_profile_parameter_events

from serialdyn_ros.core.schema import RigidLink, System

#: Relative error within which an estimate counts as converged.
CONVERGED = 0.01
#: Seconds after the first application left out of the RMS "after applying": at the
#: default gains (kp = 100, critically damped) the error of the wrong-model phase, 70 mrad
#: on the elbow at --payload-error 0.5, decays by (1 + 20) e^-20 = 4e-8 in 2 s.
SETTLE = 2.0
ESTIMATOR = 'payload_estimator'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--payload-error``, ``--estimate`` and ``--noise`` to the demo's parser."""
    parser.add_argument('--payload-error', type=float, default=None, metavar='E',
                        help="the plant's last small-arm link is (1 + E) times as heavy as "
                             "the model's (e.g. 0.5: 50 %% heavier)")
    parser.add_argument('--estimate', type=float, nargs='?', const=-1.0, default=None,
                        metavar='T',
                        help='run payload_estimator on that mass and centre of mass, and '
                             'apply its estimates to dynamics_node from T s of tracking '
                             '(default: half of --duration); the summary reports the '
                             'convergence and the RMS before and after applying')
    parser.add_argument('--noise', type=float, default=0.0, metavar='S',
                        help='white noise of standard deviation S (rad or m) on the '
                             'positions sim_node publishes (default 0)')


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse bad payload options (one error line, exit code 2); resolve ``--estimate``."""
    if args.payload_error is not None and not (math.isfinite(args.payload_error)
                                               and args.payload_error > -1.0):
        parser.error('--payload-error must be a finite number > -1')
    if not (math.isfinite(args.noise) and args.noise >= 0.0):
        parser.error('--noise must be a finite number >= 0')
    if args.estimate is not None:
        if args.estimate == -1.0:
            args.estimate = 0.5 * args.duration
        if not (math.isfinite(args.estimate) and 0.0 <= args.estimate < args.duration):
            parser.error('--estimate T must be in [0, --duration)')


@dataclass(frozen=True)
class Payload:
    """The payload parameters of a demo run and the plant's values of them."""

    link: str
    mass: str
    com: Tuple[str, ...]
    model: Dict[str, float]
    plant: Dict[str, float]
    #: base parameters watched for convergence: label -> the plant's value
    targets: Dict[str, float] = field(default_factory=dict)


def payload_of(system: System, error: float) -> Payload:
    """
    Return the payload of ``system``: the small arm's last link with mass, its parameters.

    ValueError (naming the field) when that link's mass is not a parameter of the
    description, since neither the plant nor the estimator could then change it.
    """
    joints = system.small_arm.joints
    for index in range(len(joints) - 1, -1, -1):
        link = joints[index].link
        if isinstance(link, RigidLink) and not (link.mass.is_Number and float(link.mass) == 0):
            break
    else:
        raise ValueError('the small arm has no rigid link with mass')
    path = f'small_arm.joints[{index}].link.mass'
    if not (link.mass.is_Symbol and str(link.mass) in system.parameters):
        raise ValueError(f'{path} of {link.name!r} is {link.mass}, not a parameter of the '
                         f'description: --payload-error and --estimate change a parameter')
    mass = str(link.mass)
    com = tuple(str(c) for c in link.com if c.is_Symbol and str(c) in system.parameters
                and str(c) != mass)
    model = {name: float(system.parameters[name]) for name in (mass, *com)}
    plant = dict(model)
    plant[mass] = model[mass] * (1.0 + error)
    targets = {mass: plant[mass]}
    targets.update({f'{mass}*{c}': plant[mass] * plant[c] for c in com})
    return Payload(link.name, mass, com, model, plant, targets)


def sim_arguments(args: argparse.Namespace, payload: Optional[Payload]) -> List[str]:
    """Return the extra ``-p`` arguments of ``sim_node``: the plant's mass and the noise."""
    out: List[str] = []
    if payload is not None:
        out += ['-p', f'values.{payload.mass}:={payload.plant[payload.mass]!r}']
    if args.noise:
        out += ['-p', f'noise:={float(args.noise)!r}', '-p', 'noise_seed:=0']
    return out


def estimator_arguments(system_file: str, payload: Payload, lockstep: bool,
                        rate: float) -> List[str]:
    """
    Return the ``payload_estimator`` command line of the demo (``apply`` off at first).

    In lockstep the estimator follows the simulated clock, and the efforts of a state are
    those held over the period before it: ``effort_delay`` half a period.
    """
    names = ', '.join((payload.mass, *payload.com))
    delay = 0.5 / rate if lockstep else 0.0
    return ['--ros-args', '-p', f'system_file:={system_file}', '-p', f'parameters:=[{names}]',
            '-p', 'apply:=false', '-p', f'use_sim_time:={"true" if lockstep else "false"}',
            '-p', f'effort_delay:={delay!r}']


def configure(args: argparse.Namespace, system: System, system_file: str,
              commands: Dict[str, List[str]], lockstep: bool) -> Optional[Payload]:
    """
    Add the payload options to the demo's node ``commands``; return the payload, or None.

    ``sim_node`` gets the plant's mass and the noise, and with ``--estimate`` the command
    of ``payload_estimator`` is added.  ValueError if the description has no payload
    parameter (see :func:`payload_of`).
    """
    payload = None
    if args.payload_error is not None or args.estimate is not None:
        payload = payload_of(system, args.payload_error or 0.0)
    commands['sim_node'] += sim_arguments(args, payload)
    if args.estimate is not None:
        commands[ESTIMATOR] = estimator_arguments(system_file, payload, lockstep, args.rate)
    return payload


def attach(monitor, payload: Optional[Payload], args: argparse.Namespace) -> None:
    """Give the demo monitor the payload and, with ``--estimate``, a :class:`PayloadWatch`."""
    monitor.payload = payload
    if args.estimate is None:
        return
    monitor.payload_watch = PayloadWatch(monitor, payload, args.estimate)
    if monitor.samples is None:
        monitor.keep_samples('', [])        # the RMS before and after applying


def ready(monitor) -> bool:
    """Return whether the estimator (if any) runs."""
    watch = getattr(monitor, 'payload_watch', None)
    return watch is None or watch.ready()


def step(monitor, tracking_time: float) -> None:
    """Let the watch (if any) turn ``apply`` on when it is time."""
    watch = getattr(monitor, 'payload_watch', None)
    if watch is not None:
        watch.step(tracking_time)


def summary(monitor, joints: Sequence[str], units) -> Optional[Dict[str, object]]:
    """Print the payload lines of the demo summary; return them for JSON (None without)."""
    payload = getattr(monitor, 'payload', None)
    if payload is None:
        return None
    return report(payload, getattr(monitor, 'payload_watch', None), monitor, joints, units)


class PayloadWatch:
    """Follow the estimator and the dynamics node's values; turn ``apply`` on at ``T``."""

    def __init__(self, node: Node, payload: Payload, apply_at: float) -> None:
        """Subscribe to /diagnostics and /parameter_events on ``node`` (the demo monitor)."""
        self.node, self.payload, self.apply_at = node, payload, float(apply_at)
        #: (joint_states stamp, {label: value}) of every estimate, in arrival order
        self.estimates: List[Tuple[float, Dict[str, float]]] = []
        self.first_update: Optional[float] = None
        #: (stamp at the monitor, value of the mass) of every change on dynamics_node
        self.applied: List[Tuple[float, float]] = []
        self.apply_sent: Optional[float] = None
        self.seen = False
        self._request = None
        self._client = node.create_client(SetParameters, f'/{ESTIMATOR}/set_parameters')
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics_callback,
                                 100)
        node.create_subscription(ParameterEvent, '/parameter_events',
                                 self.parameter_events_callback, qos_profile_parameter_events)

    def ready(self) -> bool:
        """Return whether the estimator runs (it has published its diagnostics)."""
        return self.seen

    def diagnostics_callback(self, msg: DiagnosticArray) -> None:
        """Keep the estimator's estimates with the stamp of the state they include."""
        for status in msg.status:
            if status.name != ESTIMATOR:
                continue
            self.seen = True
            values = {kv.key: kv.value for kv in status.values}
            try:
                stamp = float(values.get('stamp', 'nan'))
                found = {n: float(values[n].split('+-')[0])
                         for n in (self.payload.mass, *self.payload.com)}
            except (KeyError, ValueError):
                continue
            if int(values.get('updates', '0') or 0) <= 0 or not math.isfinite(stamp):
                continue
            if self.first_update is None:
                self.first_update = stamp
            mass = found[self.payload.mass]
            labels = {self.payload.mass: mass}
            labels.update({f'{self.payload.mass}*{c}': mass * found[c]
                           for c in self.payload.com})
            labels.update({c: found[c] for c in self.payload.com})
            self.estimates.append((stamp, labels))

    def parameter_events_callback(self, msg: ParameterEvent) -> None:
        """Record when dynamics_node's value of the mass changes."""
        if msg.node.rstrip('/') != '/dynamics_node':
            return
        for parameter in msg.changed_parameters:
            if parameter.name == f'values.{self.payload.mass}':
                self.applied.append((getattr(self.node, 'last_stamp', 0.0),
                                     float(parameter.value.double_value)))

    def step(self, tracking_time: float) -> None:
        """Turn the estimator's ``apply`` on once tracking has run ``apply_at`` seconds."""
        if self.apply_sent is not None or tracking_time < self.apply_at:
            return
        if not self._client.service_is_ready():
            return
        request = SetParameters.Request(parameters=[Parameter(name='apply', value=ParameterValue(
            type=ParameterType.PARAMETER_BOOL, bool_value=True))])
        self.apply_sent = tracking_time
        self._request = self._client.call_async(request)

    def convergence(self, origin: float) -> Dict[str, Optional[float]]:
        """Return the times (s) from which every estimate stays within :data:`CONVERGED`."""
        within = [all(abs(values[k] - target) <= CONVERGED * abs(target)
                      for k, target in self.payload.targets.items())
                  for _, values in self.estimates]
        start = len(within)
        while start > 0 and within[start - 1]:
            start -= 1
        if start == len(within):
            return {'since_first_update': None, 'tracking_time': None}
        stamp = self.estimates[start][0]
        return {'since_first_update': stamp - self.first_update,
                'tracking_time': stamp - origin}


def _span_rms(samples: Sequence[tuple], origin: float, start: float, end: float) -> Optional[
        np.ndarray]:
    errors = np.array([s[2] - s[1] for s in samples if start <= s[0] - origin < end])
    return np.sqrt(np.mean(errors ** 2, axis=0)) if errors.size else None


def report(payload: Payload, watch: Optional[PayloadWatch], monitor, joints: Sequence[str],
           units) -> Dict[str, object]:
    """Print the payload part of the summary; return it for the JSON document."""
    origin = monitor.first_stamp if monitor.first_stamp is not None else 0.0
    document: Dict[str, object] = {'link': payload.link, 'model': payload.model,
                                   'plant': payload.plant, 'targets': payload.targets}
    print(f'[demo]   payload: {payload.link} {payload.mass} = '
          f'{payload.plant[payload.mass]:.6g} in the plant, '
          f'{payload.model[payload.mass]:.6g} in the model')
    if watch is None:
        return document
    applied = [(stamp - origin, value) for stamp, value in watch.applied]
    document.update({'apply_at': watch.apply_at,
                     'applied': [{'t': t, payload.mass: v} for t, v in applied]})
    if watch.estimates:
        converged = watch.convergence(origin)
        final = watch.estimates[-1][1]
        errors = {k: final[k] / target - 1.0 for k, target in payload.targets.items()}
        document.update({'convergence': converged, 'final': final, 'final_error': errors,
                         'first_update': watch.first_update - origin,
                         'estimates': [[stamp - origin, *(v[k] for k in payload.targets)]
                                       for stamp, v in watch.estimates]})
        since = converged['since_first_update']
        if since is None:
            print(f'[demo]   estimate: not within {CONVERGED:.0%} of the plant at the end')
        else:
            print(f'[demo]   estimate: within {CONVERGED:.0%} of the plant from {since:.2f} s '
                  f"after the estimator's first update (tracking time "
                  f"{converged['tracking_time']:.2f} s)")
        print('[demo]   final estimate: ' + ', '.join(
            f'{k} {final[k]:.8g} (relative error {errors[k]:+.1e})' for k in payload.targets))
    else:
        print('[demo]   estimate: none received from payload_estimator')
    document['rms'] = {}
    if not applied:
        print(f'[demo]   applied: none (apply set at {watch.apply_sent} s of tracking)')
        return document
    print(f'[demo]   applied: dynamics_node took {payload.mass} = {applied[0][1]:.6g} at '
          f'{applied[0][0]:.2f} s of tracking ({len(applied)} updates)')
    spans = (('before', 0.0, applied[0][0]), ('after', applied[0][0] + SETTLE, math.inf))
    document['spans'] = {name: [start, end if end < math.inf else None]
                         for name, start, end in spans}
    for name, start, end in spans:
        rms = _span_rms(monitor.samples or [], origin, start, end)
        if rms is None:
            continue
        document['rms'][name] = {j: float(r) for j, r in zip(joints, rms)}
        print(f'[demo]   RMS {name} applying ({start:.1f} s to '
              f'{"the end" if end == math.inf else f"{end:.1f} s"}): ' + ', '.join(
                  f'{j} {r * s:.4g} {u}' for j, r, (u, s) in zip(joints, rms, units)))
    return document
