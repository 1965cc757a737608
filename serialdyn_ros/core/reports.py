"""
Report on a system description: what ``serialdyn info`` and ``serialdyn time`` print.

:func:`system_info` lists the coordinates (model order), the actuated joints, gravity, the
parameters and the beam constants with their meaning; :func:`measure_derivation` times the
derivation routes (best of ``repeat`` wall-clock runs: M and G, then C) including the
composition from arm models derived beforehand.  ``info_text`` and ``derivation_times_text``
format them for the terminal.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Dict

from .clamped_mass import tip_loads
from .compose import arm_moments, compose_models, mount_metric
from .schema import System
from .model import SystemModel
from .modes import beam_constants
from .pipeline import arm_model, derive, METHODS
from .printing import describe_constant, number_or_text


def _number_text(value: object) -> str:
    shown = number_or_text(value)
    return repr(shown) if isinstance(shown, float) else str(shown)


def system_info(system: System) -> Dict[str, Any]:
    """Return the description of ``system`` shown by ``serialdyn info``."""
    loads = tip_loads(system)
    coordinates = []
    for arm in (system.large_arm, system.small_arm):
        for joint in arm.moving_joints:
            coordinates.append({'name': joint.name, 'arm': arm.name, 'kind':
                                f'{joint.type} joint', 'link': joint.link.name})
        for joint in arm.joints:
            for mode in joint.link.coordinate_names:
                coordinates.append({'name': mode, 'arm': arm.name, 'kind': 'modal coordinate',
                                    'link': joint.link.name})
    actuated = list(system.large_arm.joint_names + system.small_arm.joint_names)
    values = {}
    for arm in (system.large_arm, system.small_arm):
        for joint in arm.joints:
            if joint.link.is_flexible:
                values.update(beam_constants(joint.link, loads.get(joint.link.name)).values)
    constants = {}
    for symbol, value in sorted(values.items(), key=lambda kv: str(kv[0])):
        constants[str(symbol)] = {'value': _number_text(value),
                                  'meaning': describe_constant(str(symbol))}
    return {
        'system': system.name,
        'source': system.source,
        'large_arm': system.large_arm.name,
        'small_arm': system.small_arm.name,
        'coordinates': coordinates,
        'actuated': actuated,
        'gravity': [str(g) for g in system.gravity],
        'parameters': {k: float(v) for k, v in sorted(system.parameters.items())},
        'constants': constants,
    }


def info_text(info: Dict[str, Any]) -> str:
    """Return :func:`system_info`'s report as the text ``serialdyn info`` prints."""
    lines = [f'system: {info["system"]} ({info["source"]})',
             f'large arm: {info["large_arm"]}, small arm: {info["small_arm"]}',
             f'coordinates ({len(info["coordinates"])}, in model order):']
    width = max(len(c['name']) for c in info['coordinates'])
    for k, c in enumerate(info['coordinates'], start=1):
        lines.append(f'  q{k:<3d}{c["name"]:<{width}}  {c["kind"]} of {c["arm"]} '
                     f'(link {c["link"]})')
    lines.append(f'actuated joints ({len(info["actuated"])}, the columns of B): '
                 + ', '.join(info['actuated']))
    lines.append(f'gravity: [{", ".join(info["gravity"])}]')
    lines.append(f'parameters ({len(info["parameters"])}):')
    width = max((len(k) for k in info['parameters']), default=0)
    for name, value in info['parameters'].items():
        lines.append(f'  {name:<{width}} = {value!r}')
    if info['constants']:
        lines.append(f'beam constants ({len(info["constants"])}):')
        width = max(len(k) for k in info['constants'])
        for name, entry in info['constants'].items():
            lines.append(f'  {name:<{width}} = {entry["value"]}  ({entry["meaning"]})')
    else:
        lines.append('beam constants: none (no flexible links)')
    return '\n'.join(lines) + '\n'


def _best_times(build: Callable[[], SystemModel], repeat: int) -> Dict[str, float]:
    """Return the best wall times (s) of ``build()`` (M and G), then its ``coriolis()``."""
    best_mg = best_c = best_total = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        model = build()
        middle = time.perf_counter()
        model.coriolis()
        end = time.perf_counter()
        best_mg = min(best_mg, middle - start)
        best_c = min(best_c, end - middle)
        best_total = min(best_total, end - start)
    return {'M_G': best_mg, 'C': best_c, 'total': best_total}


def measure_derivation(system: System, repeat: int) -> Dict[str, Dict[str, float]]:
    """Return the best wall times (s) of deriving M and G, then C, by both routes."""
    result = {method: _best_times(lambda m=method: derive(system, m), repeat)
              for method in METHODS}
    # Composition from arm models derived (with their own C) beforehand.
    loads = tip_loads(system)
    large, small = arm_model(system.large_arm, loads), arm_model(system.small_arm, loads)
    large.coriolis()
    small.coriolis()
    arm_moments(small)
    mount_metric(large)
    result['composed_cached'] = _best_times(
        lambda: compose_models(system, large, small), repeat)
    return result


def derivation_times_text(system: System, times: Dict[str, Dict[str, float]], repeat: int,
                          environment: str) -> str:
    """Return :func:`measure_derivation`'s times as the text ``serialdyn time`` prints."""
    composed, direct = times['composed'], times['direct']
    ratio = composed['total'] / direct['total'] if direct['total'] > 0 else math.inf
    lines = [f'derivation time of {system.name} ({len(system.coordinate_names)} coordinates): '
             f'best of {repeat} runs, wall clock',
             environment, '',
             f'{"route":<10}{"derive [s]":>12}{"C [s]":>10}{"M, G and C [s]":>17}']
    labels = {'composed': 'composed', 'composed_cached': 'composed*', 'direct': 'direct'}
    for method in ('composed', 'composed_cached', 'direct'):
        row = times[method]
        lines.append(f'{labels[method]:<10}{row["M_G"]:>12.3f}{row["C"]:>10.3f}'
                     f'{row["total"]:>17.3f}')
    cached = times['composed_cached']['total']
    speedup = direct['total'] / cached if cached > 0 else math.inf
    lines += ['', f'M, G and C: composed / direct = {ratio:.2f} (from scratch)',
              f'speed-up of composed* over direct: {speedup:.2f}x',
              '(composed* = composed from the two arm models derived beforehand, with their',
              'own C: the paper\'s "previously known" models)',
              'derive returns M, G, K and B; C is built afterwards (lazily) by both routes.']
    return '\n'.join(lines) + '\n'
