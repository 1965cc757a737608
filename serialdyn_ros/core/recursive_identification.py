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
wind up.

Outlier check: once :data:`WARMUP` samples have updated, a sample whose a-priori residual
RMS exceeds ``outlier`` times :math:`\hat\sigma` does not update either, for at most
``max_outliers`` samples in a row; after that every sample updates until one is within the
gate again.  A step of the efforts (the dynamics node taking new values, a contact) is not
a polynomial, so the windows that hold it give filtered efforts and accelerations that do
not match (on the demo's lockstep loop, windows around the step of ``values.m6`` moved the
estimate of ``m6*L6c`` by 3e-5 for a second); a lasting change (a new payload) outlasts
``max_outliers`` and is followed.

:class:`OnlineEstimator` keeps the last ``window`` samples, filters them with the
Savitzky-Golay filter of :mod:`serialdyn_ros.core.identification` (the estimate lags by
``window // 2`` samples; efforts that act ``effort_delay`` seconds before their stamp are
read from their fit that much later), skips outliers for at most two windows and solves
for the chosen parameters where the base parameters determine them.
"""

from __future__ import annotations

from collections import deque
import math
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from .identification import (
    _physical, DEFAULT_ORDER, DEFAULT_WINDOW, evaluation_row, savitzky_golay_fit)
from .regressor import Regressor


#: Updates before the outlier check starts (the residual scale is known by then).
WARMUP = 100


class RecursiveLeastSquares:
    """Recursive least squares with a forgetting factor, excitation and outlier checks."""

    def __init__(self, initial: Sequence[float], scale: float = 1e3,
                 forgetting: float = 0.999, excitation: float = 1e-3,
                 outlier: float = 0.0, max_outliers: int = 0) -> None:
        """Start at ``initial`` with ``P = scale * I``; ``outlier`` 0 turns that check off."""
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f'forgetting must be in (0, 1], got {forgetting}')
        if not (scale > 0.0 and excitation >= 0.0):
            raise ValueError('scale must be > 0 and excitation >= 0')
        if not (math.isfinite(outlier) and outlier >= 0.0 and max_outliers >= 0):
            raise ValueError(f'outlier must be a finite number >= 0 and max_outliers >= 0, '
                             f'got {outlier}, {max_outliers}')
        self.outlier, self.max_outliers = float(outlier), int(max_outliers)
        self.rejected = 0
        self._run = 0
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
        """Take one sample (W: N x r, y: N); return False when it was skipped (see module)."""
        W = np.asarray(W, dtype=float)
        y = np.asarray(y, dtype=float)
        if not (np.all(np.isfinite(W)) and np.all(np.isfinite(y))) or \
                np.linalg.norm(W) < self.excitation:
            self.skipped += 1
            return False
        lam = self.forgetting
        residual = y - W @ self.estimate
        square = float(residual @ residual) / W.shape[0]
        if self.outlier and self.updates >= WARMUP:
            if square <= self.outlier ** 2 * self.variance:
                self._run = 0
            elif self._run < self.max_outliers:
                self._run += 1
                self.rejected += 1
                return False
        PWt = self.P @ W.T
        S = lam * np.eye(W.shape[0]) + W @ PWt
        gain = np.linalg.solve(S, PWt.T).T
        self.estimate = self.estimate + gain @ residual
        self.P = (self.P - gain @ W @ self.P) / lam
        self.P = 0.5 * (self.P + self.P.T)
        weight = 1.0 / (self.updates + 1) if self.updates < 1.0 / (1.0 - lam + 1e-12) \
            else 1.0 - lam
        self.variance += weight * (square - self.variance)
        self.updates += 1
        return True


class OnlineEstimator:
    """Filter joint states as they come and update the base parameters (see module)."""

    def __init__(self, regressor: Regressor, numeric, forgetting: float = 0.999,
                 excitation: float = 1e-3, window: int = DEFAULT_WINDOW,
                 order: int = DEFAULT_ORDER, seed: int = 0, effort_delay: float = 0.0,
                 outlier: float = 0.0) -> None:
        """Start from the numeric model's values; outliers are skipped for two windows."""
        self.regressor = regressor
        self.numeric = numeric
        self.base = regressor.base_parameters(numeric, seed=seed)
        start = self.base.values(regressor.parameter_values(numeric.values))
        self.window, self.order = int(window), int(order)
        self.rls = RecursiveLeastSquares(start, forgetting=forgetting, excitation=excitation,
                                         outlier=outlier, max_outliers=2 * self.window)
        # Weights for a unit step (checks window and order); derivative d scales as 1/step**d.
        self._fit = savitzky_golay_fit(self.window, self.order)
        self._smooth = evaluation_row(self._fit, 0, 1.0)
        self._rate = evaluation_row(self._fit, 1, 1.0)
        self.effort_delay = float(effort_delay)
        if not (math.isfinite(self.effort_delay) and self.effort_delay >= 0.0):
            raise ValueError(f'effort_delay must be a finite number >= 0, got {effort_delay}')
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
        # the efforts act effort_delay before their stamps: their fit is read that much later
        effort = evaluation_row(self._fit, 0, 1.0, self.effort_delay / step) \
            if self.effort_delay else smooth
        Q = np.array([s[1] for s in self._samples])
        QD = np.array([s[2] for s in self._samples])
        E = np.array([s[3] for s in self._samples])
        q, qd, qdd, tau = smooth @ Q, smooth @ QD, rate @ QD, effort @ E
        Y, tau0 = self.regressor.evaluate(self.numeric, q, qd, qdd)
        return self.rls.update(Y[:, self._columns], self._B @ tau - tau0)

    def parameters(self) -> Tuple[Dict[str, Tuple[float, float]], Tuple[str, ...]]:
        """Return ``({name: (value, standard error)}, undetermined names)`` of the chosen."""
        return _physical(self.regressor, self.base, self.rls.estimate, self.rls.covariance)
