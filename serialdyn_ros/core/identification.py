r"""
Least-squares identification of chosen parameters from recorded joint states and efforts.

.. math::

    B\,\tau_k - \tau_0(q_k, \dot q_k, \ddot q_k) = Y_b(q_k, \dot q_k, \ddot q_k)\,\pi_b ,
    \qquad k = 1 \dots S

stacked over the samples (every coordinate's row, so modal equations count too) and solved
for the base parameters :math:`\pi_b` (:mod:`serialdyn_ros.core.regressor`).

=====================  ==========  ===================================================
Symbol                 Shape       Meaning
=====================  ==========  ===================================================
``time``               S           sample times (s), uniform after resampling
``Q``, ``QD``, ``QDD`` S x N       coordinates (model order), rates, accelerations
``effort``             S x n_j     efforts of the actuated joints (``B`` columns)
``W``                  SN x r      the stacked base regressor
``estimate``           r           :math:`\hat\pi_b = W^+ y`
``covariance``         r x r       :math:`\hat\sigma^2 (W^T W)^{-1}`,
                                   :math:`\hat\sigma^2 = \|y - W\hat\pi_b\|^2 / (SN - r)`
=====================  ==========  ===================================================

Filtering (zero phase): positions, given velocities and efforts are smoothed, velocities
that are missing are differentiated from the positions and accelerations from the
velocities, all with the same centred Savitzky-Golay filter (:func:`savitzky_golay`: a
least-squares polynomial of ``order`` over ``window`` samples, evaluated at the centre, so
no phase lag); the ``window // 2`` samples at each end are dropped.  Efforts that act
``effort_delay`` seconds before their stamp (``sim_node`` in lockstep publishes with each
state the effort held over the period before it, :math:`h/2` earlier on average) have
their polynomial evaluated ``effort_delay / h`` samples after the centre instead: without
it the efforts lag the states by half a sample, which on the demo's 1 kHz lockstep loop
biases a short-memory estimate by about 1e-4 and quadruples the residual.  Samples are put on a
uniform grid (linear interpolation at the median spacing) when the spacing varies by more
than 1 %; a gap of more than :data:`GAP_STEPS` median steps (a stray stamp, a pause) splits
the recording and the longest stretch is used (the notes say so).

A chosen parameter is determined when it can be solved for from the base parameters,
single monomials first (``m6`` alone, then ``L6c = (m6*L6c) / m6``, then
``I6z = (I6z + m6*L6c**2) - m6 L6c^2``); its standard error follows from the base
parameters' covariance (first-order propagation).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
import math
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from .regressor import Regressor

DEFAULT_WINDOW = 21
DEFAULT_ORDER = 4
JOINT_STATES = '/joint_states'
#: A spacing over this many median steps splits the recording (the longest part is used).
GAP_STEPS = 10


class IdentificationError(ValueError):
    """The recording cannot be used (missing columns, too short, bad numbers)."""


@dataclass(frozen=True)
class Recording:
    """Raw samples: times, positions (S x N), velocities (S x N, NaN = missing), efforts."""

    time: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    notes: Tuple[str, ...] = ()


def _sorted_unique(time: np.ndarray, *arrays: np.ndarray) -> Tuple[np.ndarray, ...]:
    order = np.argsort(time, kind='stable')
    time = time[order]
    keep = np.concatenate([[True], np.diff(time) > 0.0])
    return (time[keep],) + tuple(a[order][keep] for a in arrays)


def _recording(time, position, velocity, effort, notes=()) -> Recording:
    arrays = [np.asarray(a, dtype=float) for a in (time, position, velocity, effort)]
    if not np.all(np.isfinite(arrays[0])) or not np.all(np.isfinite(arrays[1])) \
            or not np.all(np.isfinite(arrays[3])):
        raise IdentificationError('times, positions and efforts must be finite numbers')
    time, position, velocity, effort = _sorted_unique(*arrays)
    return Recording(time, position, velocity, effort, tuple(notes))


def read_csv(path: str, coordinates: Sequence[str], actuated: Sequence[str]) -> Recording:
    """Read ``time,pos.<coordinate>...,vel.<coordinate>...,eff.<joint>...`` (vel optional)."""
    try:
        with open(path, newline='', encoding='utf-8') as stream:
            rows = list(csv.reader(stream))
    except (OSError, UnicodeDecodeError) as error:
        raise IdentificationError(f'cannot read {path}: {error}') from None
    if not rows:
        raise IdentificationError(f'{path} is empty')
    header = [h.strip() for h in rows[0]]
    index = {name: k for k, name in enumerate(header)}
    needed = ['time'] + [f'pos.{c}' for c in coordinates] + [f'eff.{j}' for j in actuated]
    missing = [name for name in needed if name not in index]
    if missing:
        raise IdentificationError(f'{path}: missing column(s) {", ".join(missing)}')
    try:
        data = np.array([[float(v) for v in row] for row in rows[1:] if row], dtype=float)
    except ValueError as error:
        raise IdentificationError(f'{path}: {error}') from None
    if data.ndim != 2 or data.shape[0] == 0 or data.shape[1] != len(header):
        raise IdentificationError(f'{path}: every row must have {len(header)} numbers')

    def columns(names: Sequence[str]) -> np.ndarray:
        return np.stack([data[:, index[n]] if n in index else np.full(len(data), np.nan)
                         for n in names], axis=1).reshape(len(data), len(names))

    return _recording(data[:, index['time']], columns([f'pos.{c}' for c in coordinates]),
                      columns([f'vel.{c}' for c in coordinates]),
                      columns([f'eff.{j}' for j in actuated]))


def read_mcap(path: str, coordinates: Sequence[str], actuated: Sequence[str],
              topic: str = JOINT_STATES) -> Recording:
    """Read ``sensor_msgs/JointState`` messages of ``topic`` from an MCAP file (ros2 profile)."""
    try:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
    except ImportError:
        raise IdentificationError("reading MCAP needs mcap-ros2-support: pip install "
                                  "'serialdyn_ros[record]'") from None
    times, positions, velocities, efforts = [], [], [], []
    skipped = 0
    try:
        with open(path, 'rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            messages = [(m.log_time, msg) for _, _, m, msg
                        in reader.iter_decoded_messages(topics=[topic])]
        for log_time, msg in messages:
            names = list(msg.name)
            slot = {name: k for k, name in enumerate(names)}
            if any(c not in slot for c in coordinates) or len(msg.position) != len(names) \
                    or len(msg.effort) != len(names):
                skipped += 1
                continue
            stamp = int(msg.header.stamp.sec) * 10 ** 9 + int(msg.header.stamp.nanosec)
            times.append(stamp if stamp > 0 else int(log_time))
            positions.append([msg.position[slot[c]] for c in coordinates])
            velocity = list(msg.velocity)
            velocities.append([velocity[slot[c]] if len(velocity) == len(names) else np.nan
                               for c in coordinates])
            efforts.append([msg.effort[slot[j]] for j in actuated])
    except (OSError, ValueError, KeyError, AttributeError) as error:
        raise IdentificationError(f'cannot read {path}: {error}') from None
    except Exception as error:  # the mcap library's own errors (bad magic, bad records)
        raise IdentificationError(f'cannot read {path}: {type(error).__name__}: '
                                  f'{error}') from None
    if not times:
        raise IdentificationError(f'{path}: no {topic} message with position and effort of '
                                  f'{", ".join(coordinates)}')
    notes = [f'{skipped} message(s) without every coordinate skipped'] if skipped else []
    # Seconds from the earliest stamp, from integer nanoseconds (no rounding at 1e9 s).
    first = min(times)
    seconds = [1e-9 * (t - first) for t in times]
    return _recording(seconds, positions, velocities, efforts, notes)


def read_recording(path: str, coordinates: Sequence[str], actuated: Sequence[str]) -> Recording:
    """Read a CSV or an MCAP file (by its extension)."""
    if path.lower().endswith('.mcap'):
        return read_mcap(path, coordinates, actuated)
    return read_csv(path, coordinates, actuated)


def savitzky_golay_fit(window: int, order: int) -> np.ndarray:
    """Return the (order+1) x window matrix of the least-squares polynomial's coefficients."""
    if window < 3 or window % 2 == 0:
        raise IdentificationError(f'window must be an odd number >= 3, got {window}')
    if not 0 <= order < window:
        raise IdentificationError(f'need order < window, got {order}, {window}')
    half = window // 2
    x = np.arange(-half, half + 1, dtype=float)
    return np.linalg.pinv(np.vander(x, order + 1, increasing=True))


def evaluation_row(fit: np.ndarray, derivative: int, step: float, at: float = 0.0
                   ) -> np.ndarray:
    r"""
    Return the weights of the fit's ``derivative`` at ``at`` samples from the centre.

    With :math:`c = F x` the polynomial's coefficients (:func:`savitzky_golay_fit`), the
    value is :math:`\sum_n c_n\, n!/(n-d)!\; a^{n-d} / h^d` (``a`` = ``at``, ``h`` =
    ``step``); at the centre it is :math:`d!\, c_d / h^d`.
    """
    order, window = fit.shape[0] - 1, fit.shape[1]
    if not 0 <= derivative <= order:
        raise IdentificationError(f'need derivative <= order, got {derivative}, {order}')
    if not abs(at) <= window // 2:
        raise IdentificationError(f'the filter is evaluated {at:g} samples from its centre, '
                                  f'outside its window of {window}')
    powers = np.array([0.0 if n < derivative else
                       math.factorial(n) / math.factorial(n - derivative) * at ** (n - derivative)
                       for n in range(order + 1)])
    return powers @ fit / step ** derivative


def savitzky_golay_weights(window: int, order: int, derivative: int, step: float,
                           at: float = 0.0) -> np.ndarray:
    """Return the Savitzky-Golay weights of the ``derivative`` at ``at`` (0: the middle)."""
    if not 0 <= derivative <= order < window:
        raise IdentificationError(f'need derivative <= order < window, got {derivative}, '
                                  f'{order}, {window}')
    return evaluation_row(savitzky_golay_fit(window, order), derivative, step, at)


def savitzky_golay(x: np.ndarray, window: int, order: int, derivative: int,
                   step: float, at: float = 0.0) -> np.ndarray:
    """Return the filtered ``derivative`` of the columns of ``x`` (S - window + 1 rows)."""
    weights = savitzky_golay_weights(window, order, derivative, step, at)
    x = np.asarray(x, dtype=float)
    count = x.shape[0] - window + 1
    out = np.zeros((count,) + x.shape[1:])
    for k, w in enumerate(weights):
        out += w * x[k:k + count]
    return out


def _uniform(recording: Recording) -> Tuple[Recording, float, List[str]]:
    time = recording.time
    if time.size < 2:
        raise IdentificationError('the recording needs at least two samples')
    steps = np.diff(time)
    step = float(np.median(steps))
    notes = list(recording.notes)
    breaks = np.flatnonzero(steps > GAP_STEPS * step)
    if breaks.size:
        # A stray stamp or a pause: keep the longest stretch without a gap.
        edges = np.concatenate([[0], breaks + 1, [time.size]])
        longest = int(np.argmax(np.diff(edges)))
        keep = slice(int(edges[longest]), int(edges[longest + 1]))
        recording = Recording(time[keep], recording.position[keep],
                              recording.velocity[keep], recording.effort[keep])
        notes.append(f'{breaks.size} gap(s) over {GAP_STEPS} sample steps: used the longest '
                     f'stretch, {recording.time.size} of {time.size} samples')
        time = recording.time
        if time.size < 2:
            raise IdentificationError('no two samples without a gap')
        steps = np.diff(time)
        step = float(np.median(steps))
    if np.max(np.abs(steps - step)) <= 0.01 * step:
        return recording, step, notes
    grid = time[0] + step * np.arange(int(math.floor((time[-1] - time[0]) / step)) + 1)

    def resample(a: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(grid, time, a[:, j]) for j in range(a.shape[1])], axis=1)

    notes.append(f'non-uniform sampling: resampled at {step:.6g} s')
    return Recording(grid, resample(recording.position), resample(recording.velocity),
                     resample(recording.effort)), step, notes


def filtered_states(recording: Recording, window: int = DEFAULT_WINDOW,
                    order: int = DEFAULT_ORDER, effort_delay: float = 0.0):
    """
    Return ``(time, Q, QD, QDD, effort, notes)``: filtered, ends trimmed (see module).

    ``effort_delay`` (s): the efforts act that long before their stamp, so their filter is
    evaluated ``effort_delay / step`` samples after its centre.
    """
    recording, step, notes = _uniform(recording)
    if recording.time.size < window + 1:
        raise IdentificationError(f'the recording has {recording.time.size} samples; the '
                                  f'filter window needs more than {window}')
    half = window // 2
    time = recording.time[half:recording.time.size - half]
    Q = savitzky_golay(recording.position, window, order, 0, step)
    QD = savitzky_golay(recording.position, window, order, 1, step)
    measured = ~np.any(np.isnan(recording.velocity), axis=0)
    if np.any(measured):
        QD[:, measured] = savitzky_golay(recording.velocity[:, measured], window, order, 0,
                                         step)
    # Accelerations: d/dt of the measured velocities, else the second derivative of q.
    QDD = savitzky_golay(recording.position, window, order, 2, step)
    if np.any(measured):
        QDD[:, measured] = savitzky_golay(recording.velocity[:, measured], window, order, 1,
                                          step)
    effort = savitzky_golay(recording.effort, window, order, 0, step, effort_delay / step)
    return time, Q, QD, QDD, effort, notes


@dataclass
class Identification:
    """The estimate: base parameters, chosen parameters where determined, quality figures."""

    base_labels: Tuple[str, ...]
    estimate: np.ndarray
    standard_error: np.ndarray
    covariance: np.ndarray
    condition_number: float
    residual_rms: float
    samples: int
    dropped: Dict[str, List[str]]
    physical: Dict[str, Tuple[float, float]] = field(default_factory=dict)
    undetermined: Tuple[str, ...] = ()
    notes: Tuple[str, ...] = ()
    filter: Dict[str, Any] = field(default_factory=dict)

    def settings(self) -> Dict[str, float]:
        """Return the determined chosen parameters by name (for ``--set`` / ``values.*``)."""
        return {name: value for name, (value, _) in self.physical.items()}

    def to_json(self) -> Dict[str, Any]:
        """Return a JSON-ready dictionary."""
        values = self.settings()
        return {
            'base_parameters': [
                {'name': name, 'estimate': float(v), 'standard_error': float(s)}
                for name, v, s in zip(self.base_labels, self.estimate, self.standard_error)],
            'parameters': {name: {'estimate': float(v), 'standard_error': float(s)}
                           for name, (v, s) in self.physical.items()},
            'undetermined': list(self.undetermined),
            'dropped': self.dropped,
            'condition_number': float(self.condition_number),
            'residual_rms': float(self.residual_rms),
            'samples': int(self.samples),
            'filter': self.filter,
            'notes': list(self.notes),
            'set': [f'{k}={v!r}' for k, v in values.items()],
            'values': {f'values.{k}': float(v) for k, v in values.items()},
        }

    def to_text(self) -> str:
        """Return a readable report."""
        lines = [f'{self.samples} samples, condition number {self.condition_number:.4g}, '
                 f'residual RMS {self.residual_rms:.4g}']
        lines += [f'note: {n}' for n in self.notes]
        for kind, names in self.dropped.items():
            if names:
                lines.append(f'dropped ({kind}): {", ".join(names)}')
        lines.append('base parameters:')
        width = max(len(n) for n in self.base_labels)
        for name, v, s in zip(self.base_labels, self.estimate, self.standard_error):
            lines.append(f'  {name:<{width}}  {v: .9g}  +- {s:.3g}')
        if self.physical:
            lines.append('parameters:')
            for name, (v, s) in self.physical.items():
                lines.append(f'  {name:<{width}}  {v: .9g}  +- {s:.3g}')
        if self.undetermined:
            lines.append(f'not determined: {", ".join(self.undetermined)}')
        if self.physical:
            lines.append('--set ' + ' '.join(f'{k}={v!r}' for k, v in self.settings().items()))
        return '\n'.join(lines)


def _known_monomial(exponents: Sequence[int], known: Dict[int, Tuple[float, np.ndarray]],
                    skip: int, size: int) -> Tuple[float, np.ndarray]:
    """Return the value and gradient of the monomial's known factors (all but ``skip``)."""
    value, gradient = 1.0, np.zeros(size)
    for i, e in enumerate(exponents):
        if e and i != skip:
            v, g = known[i]
            gradient = gradient * v ** e + value * e * v ** (e - 1) * g
            value *= v ** e
    return value, gradient


def _physical(regressor: Regressor, base, estimate: np.ndarray,
              covariance: np.ndarray) -> Tuple[Dict[str, Tuple[float, float]], Tuple[str, ...]]:
    r"""
    Solve for the chosen parameters from the base parameters, single monomials first.

    A base parameter :math:`\sum_j c_j m_j` gives a symbol :math:`s` when every monomial
    but one is known and that one is :math:`s` (power 1) times known factors.
    """
    chosen = regressor.chosen
    r = len(estimate)
    known: Dict[int, Tuple[float, np.ndarray]] = {}    # symbol index -> (value, gradient)
    terms = []
    for k in range(r):
        row = [(1.0, regressor.monomials[base.columns[k]])]
        row += [(float(base.beta[k, j]), regressor.monomials[d])
                for j, d in enumerate(base.dependent) if base.beta[k, j] != 0.0]
        terms.append(row)
    order = sorted(range(r), key=lambda k: len(terms[k]))     # single monomials first
    progress = True
    while progress:
        progress = False
        for k in order:
            open_terms = [t for t, (_, m) in enumerate(terms[k])
                          if any(e and i not in known for i, e in enumerate(m))]
            if len(open_terms) != 1:
                continue
            factor, exponents = terms[k][open_terms[0]]
            unknown = [i for i, e in enumerate(exponents) if e and i not in known]
            if len(unknown) != 1 or exponents[unknown[0]] != 1:
                continue
            value = float(estimate[k])
            gradient = np.zeros(r)
            gradient[k] = 1.0
            for t, (c, m) in enumerate(terms[k]):
                if t != open_terms[0]:
                    v, g = _known_monomial(m, known, -1, r)
                    value -= c * v
                    gradient = gradient - c * g
            v, g = _known_monomial(exponents, known, unknown[0], r)
            scale = factor * v
            if scale == 0.0 or not np.isfinite(value / scale):
                continue
            known[unknown[0]] = (value / scale, (gradient - value / scale * factor * g)
                                 / scale)
            progress = True
    physical = {}
    for i, name in enumerate(chosen):
        if i in known:
            value, gradient = known[i]
            error = math.sqrt(max(float(gradient @ covariance @ gradient), 0.0))
            physical[name] = (value, error)
    return physical, tuple(c for i, c in enumerate(chosen) if i not in known)


def identify(regressor: Regressor, numeric, time: np.ndarray, Q: np.ndarray,
             QD: np.ndarray, QDD: np.ndarray, effort: np.ndarray,
             notes: Sequence[str] = (), seed: int = 0) -> Identification:
    """Return the least-squares estimate from filtered states and efforts (see module)."""
    base = regressor.base_parameters(numeric, seed=seed)
    Y, tau0 = regressor.evaluate_batch(numeric, Q, QD, QDD)
    forces = np.asarray(effort, dtype=float) @ numeric.input_matrix().T
    W = Y[:, :, list(base.columns)].reshape(-1, base.rank)
    y = (forces - tau0).reshape(-1)
    if not (np.all(np.isfinite(W)) and np.all(np.isfinite(y))):
        raise IdentificationError('the regressor or the forces are not finite at some sample')
    rows = W.shape[0]
    if rows <= base.rank:
        raise IdentificationError(f'{rows} equations for {base.rank} base parameters')
    estimate, *_ = np.linalg.lstsq(W, y, rcond=None)
    residual = y - W @ estimate
    sigma2 = float(residual @ residual) / (rows - base.rank)
    normal = W.T @ W
    covariance = sigma2 * np.linalg.pinv(normal)
    condition = float(np.linalg.cond(W))
    physical, undetermined = _physical(regressor, base, estimate, covariance)
    labels = regressor.labels
    return Identification(
        base_labels=base.labels, estimate=estimate,
        standard_error=np.sqrt(np.maximum(np.diag(covariance), 0.0)),
        covariance=covariance, condition_number=condition,
        residual_rms=math.sqrt(float(residual @ residual) / rows), samples=int(len(Q)),
        dropped={'zero': [labels[j] for j in base.zero],
                 'dependent': [labels[j] for j in base.dependent]},
        physical=physical, undetermined=undetermined, notes=tuple(notes))


def identify_recording(regressor: Regressor, numeric, recording: Recording,
                       window: int = DEFAULT_WINDOW, order: int = DEFAULT_ORDER,
                       effort_delay: float = 0.0) -> Identification:
    """Filter a recording (see :func:`filtered_states`) and identify from it."""
    time, Q, QD, QDD, effort, notes = filtered_states(recording, window, order, effort_delay)
    result = identify(regressor, numeric, time, Q, QD, QDD, effort, notes)
    result.filter = {'kind': 'savitzky-golay', 'window': int(window), 'order': int(order),
                     'step': float(np.median(np.diff(recording.time))),
                     'effort_delay': float(effort_delay)}
    return result


def read_and_identify(regressor: Regressor, numeric, path: str,
                      window: int = DEFAULT_WINDOW, order: int = DEFAULT_ORDER,
                      effort_delay: float = 0.0) -> Identification:
    """Read ``path`` (CSV or MCAP) and identify the regressor's base parameters from it."""
    recording = read_recording(path, regressor.coordinates, regressor.actuated)
    return identify_recording(regressor, numeric, recording, window, order, effort_delay)


__all__: Sequence[str] = ('IdentificationError', 'Identification', 'Recording', 'identify',
                          'identify_recording', 'read_and_identify', 'read_csv', 'read_mcap',
                          'savitzky_golay')
