"""
Print the convergence of the macro arm's first natural frequencies with the number of modes.

    python -m bench.modes_convergence [--modes 6] [--reference 10]

The macro/micro system (``config/macro_micro.yaml``) with every joint held at q = 0 (modal
coordinates relaxed under gravity, as ``serialdyn modes --hold all``), with 1..N modes per
RALF link of the ``clamped_free`` family and of the ``clamped_mass`` family (default tip
body: what each link carries at the home configuration).  The error is relative to the
``clamped_mass`` model with ``--reference`` modes per link.  Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
from typing import List

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from serialdyn_ros.cli import resolve_system  # noqa: E402
from serialdyn_ros.core.description import read_document, system_from_document  # noqa: E402
from serialdyn_ros.core.natural_modes import natural_modes  # noqa: E402
from serialdyn_ros.core.pipeline import build_model  # noqa: E402


def frequencies(modes: int, shape) -> List[float]:
    """Return the first two frequencies [Hz] with ``modes`` modes of ``shape`` per link."""
    doc = copy.deepcopy(read_document(resolve_system('macro_micro')))
    for joint in doc['large_arm']['joints']:
        joint['link']['flexible'].update(modes=modes, shape=shape)
    system = system_from_document(doc)
    model = build_model(system, backend='lambda').model
    joints = system.large_arm.joint_names + system.small_arm.joint_names
    result = natural_modes(model, [0.0] * len(system.coordinate_names), joints)
    return [float(f) for f in result.frequency_hz[:2]]


def main(argv=None) -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--modes', type=int, default=6)
    parser.add_argument('--reference', type=int, default=10)
    args = parser.parse_args(argv)
    exact = frequencies(args.reference, {'clamped_mass': {}})
    print(f'reference ({args.reference} clamped_mass modes per link): '
          f'f1 = {exact[0]:.6f} Hz, f2 = {exact[1]:.6f} Hz\n')
    print('| modes per link | clamped_free f1 [Hz] | error | f2 [Hz] | error '
          '| clamped_mass f1 [Hz] | error | f2 [Hz] | error |')
    print('|---:|---:|---:|---:|---:|---:|---:|---:|---:|')
    for n in range(1, args.modes + 1):
        cells = [str(n)]
        for shape in ('clamped_free', {'clamped_mass': {}}):
            values = frequencies(n, shape)
            for value, ref in zip(values, exact):
                cells += [f'{value:.6f}', f'{(value / ref - 1) * 100:+.2g} %']
        print('| ' + ' | '.join(cells) + ' |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
