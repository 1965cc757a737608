"""
Keep terms derived from a frozen symbolic model, computed once on first use.

A :class:`DerivedTerms` is the one mutable part next to the frozen
:class:`~serialdyn_ros.core.arm.ArmModel` and :class:`~serialdyn_ros.core.model.SystemModel`:
a memo of expensive expressions that follow from the model's fields alone (the Coriolis
matrix, an arm's mass moments, its mount-frame derivatives).  The model itself is never
changed; the memo is excluded from its comparison and representation.

================================  ============================================
Key (by convention)               Value
================================  ============================================
``coriolis``                      :math:`C(q, \\dot q)`, N x N
``moments``                       an arm's :class:`~serialdyn_ros.core.compose.MassMoments`
``mount_derivatives``             :class:`~serialdyn_ros.core.compose.MountDerivatives`
``mount_metric``                  :math:`R_m^T R_m - 1`, 3 x 3
================================  ============================================
"""

from __future__ import annotations

import threading
from typing import Any, Callable, Dict


class DerivedTerms:
    """A thread-safe memo: ``get(key, compute)`` computes once and then returns the same."""

    def __init__(self) -> None:
        """Start empty."""
        self._values: Dict[str, Any] = {}
        self._lock = threading.RLock()

    def get(self, key: str, compute: Callable[[], Any]) -> Any:
        """Return the value under ``key``, computed with ``compute()`` the first time."""
        with self._lock:
            if key not in self._values:
                self._values[key] = compute()
            return self._values[key]

    def __contains__(self, key: str) -> bool:
        """Return True once ``key`` has been computed."""
        return key in self._values

    def __repr__(self) -> str:
        """Return the computed keys."""
        return f'DerivedTerms({sorted(self._values)})'
