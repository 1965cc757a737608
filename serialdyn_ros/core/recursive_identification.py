r"""
Recursive least squares of the base parameters, one joint state at a time.

.. math::

    S_k = \lambda I + W_k P_{k-1} W_k^T, \quad K_k = P_{k-1} W_k^T S_k^{-1}, \quad
    \hat\pi_k = \hat\pi_{k-1} + K_k (y_k - W_k \hat\pi_{k-1}), \quad
    P_k = (P_{k-1} - K_k W_k P_{k-1}) / \lambda

=====================  ==========  ===================================================
Symbol                 Shape       Meaning
=====================  ==========  ===================================================
``W_k``                N x r       base regressor at sample k
``y_k``                N           :math:`B\tau_k - \tau_0` at sample k
``P``                  r x r       the RLS matrix; the published covariance is
                                   :math:`\hat\sigma^2 P`, :math:`\hat\sigma^2` the
                                   forgotten mean of the squared a-priori residuals
``lambda``             1           forgetting factor (0 < lambda <= 1)
=====================  ==========  ===================================================

Excitation check: a sample updates the estimate only when
:math:`\|W_k\|_F \ge` ``excitation``; a poorly excited sample (the arm at rest, where the
payload's inertia does not show) changes nothing, not even by forgetting, so ``P`` does not
wind up.  :class:`OnlineEstimator` keeps the last ``window`` samples, filters them with the
Savitzky-Golay filter of :mod:`serialdyn_ros.core.identification` (the estimate lags by
``window // 2`` samples) and solves for the chosen parameters where the base parameters
determine them.
"""

from __future__ import annotations

from collections import deque
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from .identification import _physical, DEFAULT_ORDER, DEFAULT_WINDOW, savitzky_golay_weights
from .regressor import Regressor


class RecursiveLeastSquares:
    """Recursive least squares with a forgetting factor and an excitation check."""

    def __init__(self, initial: Sequence[float], scale: float = 1e3,
                 forgetting: float = 0.999, excitation: float = 1e-3) -> None:
        """Start at ``initial`` with ``P = scale * I``."""
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f'forgetting must be in (0, 1], got {forgetting}')
        if not (scale > 0.0 and excitation >= 0.0):
            raise ValueError('scale must be > 0 and excitation >= 0')
        self.estimate = np.array(initial, dtype=float)
        self.P = scale * np.eye(self.estimate.size)
        self.forgetting = float(forgetting)
        self.excitation = float(excitation)
        self.variance = 0.0
        self.updates = 0
        self.skipped = 0

    @property
    def covariance(self) -> np.ndarray:
        """Return the estimate's covariance sigma^2 P."""
        return self.variance * self.P

    def update(self, W: np.ndarray, y: np.ndarray) -> bool:
        """Take one sample (W: N x r, y: N); return False when it was too poorly excited."""
        W = np.asarray(W, dtype=float)
        y = np.asarray(y, dtype=float)
        if not (np.all(np.isfinite(W)) and np.all(np.isfinite(y))) or \
                np.linalg.norm(W) < self.excitation:
            self.skipped += 1
            return False
        lam = self.forgetting
        residual = y - W @ self.estimate
        PWt = self.P @ W.T
        S = lam * np.eye(W.shape[0]) + W @ PWt
        gain = np.linalg.solve(S, PWt.T).T
        self.estimate = self.estimate + gain @ residual
        self.P = (self.P - gain @ W @ self.P) / lam
        self.P = 0.5 * (self.P + self.P.T)
        weight = 1.0 / (self.updates + 1) if self.updates < 1.0 / (1.0 - lam + 1e-12) \
            else 1.0 - lam
        self.variance += weight * (float(residual @ residual) / W.shape[0] - self.variance)
        self.updates += 1
        return True


class OnlineEstimator:
    """Filter joint states as they come and update the base parameters (see module)."""

    def __init__(self, regressor: Regressor, numeric, forgetting: float = 0.999,
                 excitation: float = 1e-3, window: int = DEFAULT_WINDOW,
                 order: int = DEFAULT_ORDER, seed: int = 0) -> None:
        """Start from the numeric model's values of the chosen parameters."""
        self.regressor = regressor
        self.numeric = numeric
        self.base = regressor.base_parameters(numeric, seed=seed)
        start = self.base.values(regressor.parameter_values(numeric.values))
        self.rls = RecursiveLeastSquares(start, forgetting=forgetting, excitation=excitation)
        self.window, self.order = int(window), int(order)
        # Weights for a unit step (checks window and order); derivative d scales as 1/step**d.
        self._smooth = savitzky_golay_weights(self.window, self.order, 0, 1.0)
        self._rate = savitzky_golay_weights(self.window, self.order, 1, 1.0)
        self._samples: deque = deque(maxlen=self.window)
        self._B = numeric.input_matrix()
        self._columns = list(self.base.columns)

    @property
    def labels(self) -> Tuple[str, ...]:
        """Return the base parameters' names."""
        return self.base.labels

    def reset(self) -> None:
        """Forget the buffered samples (after a gap or a jump back in time)."""
        self._samples.clear()

    def add(self, stamp: float, q: np.ndarray, qd: np.ndarray,
            effort: np.ndarray) -> Optional[bool]:
        """
        Take one joint state; return None while the window fills, else whether it updated.

        A stamp that does not increase, or a gap of more than 1.5 times the window's mean
        spacing (a lost message), restarts the window.
        """
        if self._samples:
            last = self._samples[-1][0]
            spacing = (last - self._samples[0][0]) / max(len(self._samples) - 1, 1)
            if stamp <= last or (len(self._samples) > 1 and stamp - last > 1.5 * spacing):
                self.reset()
        self._samples.append((float(stamp), np.array(q, dtype=float),
                              np.array(qd, dtype=float), np.array(effort, dtype=float)))
        if len(self._samples) < self.window:
            return None
        times = np.array([s[0] for s in self._samples])
        step = float(np.mean(np.diff(times)))
        smooth, rate = self._smooth, self._rate / step
        Q = np.array([s[1] for s in self._samples])
        QD = np.array([s[2] for s in self._samples])
        E = np.array([s[3] for s in self._samples])
        q, qd, qdd, tau = smooth @ Q, smooth @ QD, rate @ QD, smooth @ E
        Y, tau0 = self.regressor.evaluate(self.numeric, q, qd, qdd)
        return self.rls.update(Y[:, self._columns], self._B @ tau - tau0)

    def parameters(self) -> Tuple[Dict[str, Tuple[float, float]], Tuple[str, ...]]:
        """Return ``({name: (value, standard error)}, undetermined names)`` of the chosen."""
        return _physical(self.regressor, self.base, self.rls.estimate, self.rls.covariance)
