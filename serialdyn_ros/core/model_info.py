r"""
Describe a compiled model without its expressions: names, defaults and array layout.

A :class:`ModelInfo` is what a compiled library computes, in the order it computes it; it
is written to a cache entry's manifest and checked against the description before the
entry is used.

=====================  ==========  ===================================================
Field                  Shape       Meaning
=====================  ==========  ===================================================
``coordinates``        N           generalized coordinates, in model order
``actuated``           n_j         joint coordinates (columns of ``B``)
``large_coordinates``  n_L         the large arm's coordinates (a prefix of the above)
``parameter_names``    n_v         the description's parameters, sorted
``defaults``           n_v         their default values
``blocks``             -           ``(name, rows, cols)`` of ``M_L``, ``M_LS``, ``M_cp``,
                                   ``M_S``
``parameters``         1           P, the length of the kernels' parameter vector
                                   :math:`p = (v, g, c)`: values, gravity, beam constants
=====================  ==========  ===================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Sequence, Tuple

import symengine as se

from .description import System
from .expressions import symbol
from .model import SystemModel


@dataclass(frozen=True)
class ModelInfo:
    """Describe a compiled model without its expressions (what a cache entry records)."""

    name: str
    method: str
    coordinates: Tuple[str, ...]
    actuated: Tuple[str, ...]
    large_coordinates: Tuple[str, ...]
    parameter_names: Tuple[str, ...]
    defaults: Tuple[float, ...]
    blocks: Tuple[Tuple[str, int, int], ...]
    parameters: int

    @property
    def size(self) -> int:
        """Return N."""
        return len(self.coordinates)

    def to_json(self) -> Dict[str, Any]:
        """Return a JSON-ready dictionary."""
        return {'name': self.name, 'method': self.method,
                'coordinates': list(self.coordinates), 'actuated': list(self.actuated),
                'large_coordinates': list(self.large_coordinates),
                'parameter_names': list(self.parameter_names),
                'defaults': [float(v) for v in self.defaults],
                'blocks': [[b, int(r), int(c)] for b, r, c in self.blocks],
                'parameters': int(self.parameters)}

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> 'ModelInfo':
        """Return the info read back from :meth:`to_json` output (types checked)."""
        def names(key: str) -> Tuple[str, ...]:
            value = doc[key]
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ValueError(f'{key} must be a list of strings')
            return tuple(value)
        defaults = doc['defaults']
        if (not isinstance(defaults, list)
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           for v in defaults)):
            raise ValueError('defaults must be a list of numbers')
        blocks = []
        for item in doc['blocks']:
            if (not isinstance(item, list) or len(item) != 3 or not isinstance(item[0], str)
                    or not all(isinstance(v, int) and v >= 0 for v in item[1:])):
                raise ValueError('blocks must be [name, rows, cols] lists')
            blocks.append((item[0], item[1], item[2]))
        parameters = doc['parameters']
        if not isinstance(parameters, int) or isinstance(parameters, bool) or parameters < 0:
            raise ValueError('parameters must be a non-negative integer')
        info = cls(name=str(doc['name']), method=str(doc['method']),
                   coordinates=names('coordinates'), actuated=names('actuated'),
                   large_coordinates=names('large_coordinates'),
                   parameter_names=names('parameter_names'),
                   defaults=tuple(float(v) for v in defaults), blocks=tuple(blocks),
                   parameters=parameters)
        if len(info.defaults) != len(info.parameter_names):
            raise ValueError('defaults and parameter_names differ in length')
        return info


def model_info(model: SystemModel, parameter_symbols: Sequence[se.Basic]) -> ModelInfo:
    """Return the :class:`ModelInfo` of a derived model."""
    names = model.parameter_names
    return ModelInfo(
        name=model.system.name, method=model.method, coordinates=tuple(model.coordinates),
        actuated=tuple(model.actuated), large_coordinates=tuple(model.large_coordinates),
        parameter_names=tuple(names),
        defaults=tuple(float(model.system.parameters[k]) for k in names),
        blocks=tuple((k, v.rows, v.cols) for k, v in model.blocks.items()),
        parameters=len(parameter_symbols))


def parameter_symbols(model: SystemModel) -> Tuple[List[se.Basic], List[se.Basic]]:
    """Return (p's symbols: parameters, gravity, beam constants; the constant symbols)."""
    constant_symbols = sorted(model.constants, key=str)
    symbols = ([symbol(p) for p in model.parameter_names] + list(model.gravity_symbols)
               + constant_symbols)
    return symbols, constant_symbols


def info_mismatch(info: ModelInfo, system: System, method: str) -> str:
    """
    Return which field of ``info`` contradicts ``system`` derived by ``method``, or ''.

    Every field except ``parameters`` (P, checked against the library's own layout) follows
    from the description without deriving anything, so a manifest edited into another
    valid document is caught here.
    """
    large, small = system.large_arm, system.small_arm

    def joints(arm) -> Tuple[str, ...]:
        modal = set(arm.modal_names)
        return tuple(c for c in arm.coordinate_names if c not in modal)

    n_large, n_small = len(large.coordinate_names), len(small.coordinate_names)
    names = tuple(sorted(system.parameters))
    expected = {
        'name': system.name, 'method': method,
        'coordinates': tuple(system.coordinate_names),
        'actuated': joints(large) + joints(small),
        'large_coordinates': tuple(large.coordinate_names),
        'parameter_names': names,
        'defaults': tuple(float(system.parameters[k]) for k in names),
        'blocks': (('M_L', n_large, n_large), ('M_LS', n_large, n_large),
                   ('M_cp', n_large, n_small), ('M_S', n_small, n_small)),
    }
    for field, value in expected.items():
        if getattr(info, field) != value:
            return field
    return ''
