r"""
Workspaces and results of a numeric model: the terms of one state or of many.

.. math::

    \tau = M(q)\,\ddot q + C(q, \dot q)\,\dot q + K q + G(q)

======================  ==========  ================================================
Attribute               Shape       Meaning
======================  ==========  ================================================
``M``                   N x N       inertia matrix
``C``                   N x N       Coriolis matrix (Christoffel form)
``G``                   N           gravity forces
``stiffness_forces``    N           :math:`K q`
``tau``                 N           :math:`M \ddot q + C \dot q + K q + G`
``buffer``              2N^2 + 3N   all five, flat: M, C (row-major), G, K q, tau
======================  ==========  ================================================

A :class:`Data` is the workspace of one caller (Pinocchio's ``Data``): it owns the state
inputs and the output buffer of :meth:`NumericModel.evaluate
<serialdyn_ros.core.evaluate.NumericModel.evaluate>`, so two threads with two ``Data``
never share a buffer or a lock.  One ``Data`` must not be used by two threads at once.
:class:`BatchTerms` holds the same five arrays for S states (row k belongs to state k).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Optional

import numpy as np


def pointer(array: np.ndarray) -> ctypes.c_void_p:
    """Return the address of ``array``'s data as a ctypes pointer."""
    return ctypes.c_void_p(array.ctypes.data)


class Data:
    """Hold the inputs and the terms of one state (a workspace for ``evaluate(out=)``)."""

    __slots__ = ('size', 'buffer', '_views', 'inputs', 'state_pair', 'state_triple',
                 'q_pointer', 'qd_pointer', 'qdd_pointer', 'buffer_pointer')

    def __init__(self, size: int, buffer: Optional[np.ndarray] = None) -> None:
        """Allocate a workspace for ``size`` coordinates (around ``buffer`` when given)."""
        n = int(size)
        length = 2 * n * n + 3 * n
        if buffer is None:
            buffer = np.zeros(length)
        elif (not isinstance(buffer, np.ndarray) or buffer.dtype != np.float64
              or buffer.shape != (length,) or not buffer.flags.c_contiguous
              or not buffer.flags.writeable):
            raise ValueError(f'buffer must be a writable contiguous float64 array of {length}')
        self.size = n
        self.buffer = buffer
        self._views = None
        self.attach_inputs()

    @classmethod
    def results(cls, buffer: np.ndarray, size: int) -> 'Data':
        """Wrap a buffer of terms known to be right (inputs are attached on first use)."""
        self = cls.__new__(cls)
        self.size = size
        self.buffer = buffer
        self._views = None
        self.inputs = self.state_pair = self.state_triple = None
        self.q_pointer = self.qd_pointer = self.qdd_pointer = self.buffer_pointer = None
        return self

    def attach_inputs(self) -> None:
        """Allocate the state inputs and the addresses the compiled kernels write through."""
        n = self.size
        self.inputs = np.zeros((3, n))
        flat = self.inputs.reshape(-1)
        self.state_pair = flat[:2 * n]
        self.state_triple = flat
        self.q_pointer = pointer(self.inputs[0])
        self.qd_pointer = pointer(self.inputs[1])
        self.qdd_pointer = pointer(self.inputs[2])
        self.buffer_pointer = pointer(self.buffer)

    def _make_views(self):
        n, buffer = self.size, self.buffer
        nn = n * n
        self._views = (buffer[:nn].reshape(n, n), buffer[nn:2 * nn].reshape(n, n),
                       buffer[2 * nn:2 * nn + n], buffer[2 * nn + n:2 * nn + 2 * n],
                       buffer[2 * nn + 2 * n:])
        return self._views

    @property
    def M(self) -> np.ndarray:
        """Return the inertia matrix (N x N view)."""
        return (self._views or self._make_views())[0]

    @property
    def C(self) -> np.ndarray:
        """Return the Coriolis matrix (N x N view)."""
        return (self._views or self._make_views())[1]

    @property
    def G(self) -> np.ndarray:
        """Return the gravity forces (N view)."""
        return (self._views or self._make_views())[2]

    @property
    def stiffness_forces(self) -> np.ndarray:
        """Return K q (N view)."""
        return (self._views or self._make_views())[3]

    @property
    def tau(self) -> np.ndarray:
        """Return M qdd + C qd + K q + G (N view)."""
        return (self._views or self._make_views())[4]

    def copy(self) -> 'Data':
        """Return an independent copy (same terms, its own buffers)."""
        return Data.results(self.buffer.copy(), self.size)


@dataclass(frozen=True)
class BatchTerms:
    """
    Hold the terms of S states (row k of each array belongs to state k).

    ``M`` and ``C`` are S x N x N; ``G``, ``stiffness_forces`` and ``tau`` are S x N.
    """

    M: np.ndarray
    C: np.ndarray
    G: np.ndarray
    stiffness_forces: np.ndarray
    tau: np.ndarray


def new_batch_terms(count: int, size: int) -> BatchTerms:
    """Return uninitialised :class:`BatchTerms` for ``count`` states of ``size`` coordinates."""
    S, n = int(count), int(size)
    return BatchTerms(np.empty((S, n, n)), np.empty((S, n, n)), np.empty((S, n)),
                      np.empty((S, n)), np.empty((S, n)))


def check_batch_out(out: BatchTerms, count: int, size: int) -> None:
    """Raise ValueError unless ``out`` can receive the terms of ``count`` states."""
    if not isinstance(out, BatchTerms):
        raise ValueError('out must be a BatchTerms (from new_batch_terms)')
    S, n = count, size
    for name, array, shape in (('M', out.M, (S, n, n)), ('C', out.C, (S, n, n)),
                               ('G', out.G, (S, n)),
                               ('stiffness_forces', out.stiffness_forces, (S, n)),
                               ('tau', out.tau, (S, n))):
        if (not isinstance(array, np.ndarray) or array.dtype != np.float64
                or array.shape != shape or not array.flags.c_contiguous
                or not array.flags.writeable):
            raise ValueError(f'out.{name} must be a writable C-contiguous float64 array '
                             f'of shape {shape}')
