r"""
Turn a system description into a ready numeric model: derive, compile, (cache), evaluate.

This is the one entry point the node, the CLI and the benchmarks use, in the spirit of
SymPyBotics' RobotDef -> Dynamics -> codegen pipeline:

.. math::

    \text{System} \xrightarrow{\text{derive}} \text{SystemModel}
    \xrightarrow{\text{compile}} \text{NumericModel}

==================  =============================================================
Name                Meaning
==================  =============================================================
``method``          ``composed`` (the paper's method) or ``direct`` (one chain)
``cache_dir``       where derived/compiled models are kept (None: no cache)
``backend``         numeric backend, ``auto`` picks the fastest available
==================  =============================================================
"""

from __future__ import annotations

from typing import Optional

from .compose import compose
from .description import System
from .direct import derive_direct
from .evaluate import NumericModel
from .model import SystemModel

METHODS = ('composed', 'direct')


def derive(system: System, method: str = 'composed') -> SystemModel:
    """Derive the symbolic model of ``system`` by the given route."""
    if method == 'composed':
        return compose(system)
    if method == 'direct':
        return derive_direct(system)
    raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")


def build_model(system: System, *, method: str = 'composed', cache_dir: Optional[str] = None,
                backend: str = 'auto') -> NumericModel:
    """Return a compiled numeric model of ``system`` (derived, or loaded from the cache)."""
    return NumericModel(derive(system, method), backend=backend)
