r"""
Draw the coupled mass matrix and a run's joint tracking as PNG images (matplotlib, Agg).

The mass matrix is drawn as the paper composes it, eq. (36):

.. math::

    M(q) = \begin{bmatrix} M_L + M_{L/S} & M_{cp} \\ M_{cp}^T & M_S \end{bmatrix}

==================  ==========  ===============================================================
Symbol              Shape       Meaning
==================  ==========  ===============================================================
``q``               N           state, in model order (``NumericModel.coordinates``)
``M``               N x N       coupled mass matrix, the heat map's pixels (row i, column j)
``M_L``             nL x nL     the large arm's own mass matrix (large joints and modes)
``M_LS``            nL x nL     :math:`M_{L/S}`, the load the small arm puts on the large arm
``M_cp``            nL x nS     coupling of large and small coordinates
``M_S``             nS x nS     the small arm's own mass matrix (mounted on the tip)
==================  ==========  ===============================================================

The colours are a diverging map centred on 0 with a symmetric-log norm (linear below
``linthresh``, logarithmic above), so entries from 0.1 to 600 are all readable.

A tracking record (a demo run, written with :func:`write_tracking_record`) is JSON:

.. code-block:: json

    {"time": [0.0, 0.01],
     "joints": ["sam_joint1", "sam_joint2"],
     "desired": [[0.0, 0.0], [0.001, 0.002]],
     "measured": [[0.0, 0.0], [0.0008, 0.0019]]}

===============  ==========  ================================================================
Key              Shape       Meaning
===============  ==========  ================================================================
``time``         S           sample times [s], finite, non-decreasing, S >= 1
``joints``       n           names of the tracked (actuated) joints, unique
``desired``      S x n       reference position of each joint at each sample (rows = samples)
``measured``     S x n       measured position, same layout
``units``        n           optional: unit of each joint (``rad``, ``m``); default none
``title``        -           optional: a title for the plot
===============  ==========  ================================================================

Other keys are ignored (a record may carry more).  The tracking error drawn is
:math:`e = q_\text{desired} - q_\text{measured}`.

matplotlib is optional (``pip install 'serialdyn_ros[plot]'``): it is imported when a
figure is made, and its absence raises :class:`PlottingUnavailable`.  Figures are built
on their own Agg canvas, never through ``pyplot``: no display, no global backend switch.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Mapping, Optional, Sequence, Tuple, TYPE_CHECKING, Union
import uuid

import numpy as np

if TYPE_CHECKING:
    from .evaluate import NumericModel

MISSING_MATPLOTLIB = ('plotting needs matplotlib: pip install matplotlib '
                      "(or pip install 'serialdyn_ros[plot]')")
ANNOTATE_UP_TO = 14
DPI = 120
BLOCK_EDGE = '#111111'
COLORMAP = 'RdBu_r'
#: The keys of a tracking record that :func:`record_from_document` reads.
RECORD_KEYS = ('time', 'joints', 'desired', 'measured', 'units', 'title')

PathLike = Union[str, 'os.PathLike[str]']


class PlottingUnavailable(RuntimeError):
    """Report that matplotlib is not installed."""


class TrackingRecordError(ValueError):
    """Report a malformed tracking record; the message names the field and the sample."""


def require_matplotlib() -> SimpleNamespace:
    """
    Return the matplotlib pieces used here, imported now.

    Raises :class:`PlottingUnavailable` (with the install hint) if matplotlib is missing.
    """
    try:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.colors import SymLogNorm
        from matplotlib.figure import Figure
        from matplotlib.patches import Rectangle
    except ImportError:
        raise PlottingUnavailable(MISSING_MATPLOTLIB) from None
    return SimpleNamespace(matplotlib=matplotlib, FigureCanvasAgg=FigureCanvasAgg,
                           SymLogNorm=SymLogNorm, Figure=Figure, Rectangle=Rectangle)


def _new_figure(mpl: SimpleNamespace, size: Tuple[float, float]):
    figure = mpl.Figure(figsize=size, dpi=DPI, layout='constrained')
    mpl.FigureCanvasAgg(figure)
    return figure


def save_figure(figure, path: PathLike) -> Path:
    """Write ``figure`` to ``path`` as a PNG image; return the path."""
    path = Path(path)
    figure.savefig(path, format='png', dpi=DPI)
    return path


# -- the mass matrix ----------------------------------------------------------------------

def symlog_threshold(matrix: np.ndarray) -> float:
    """
    Return the linear range of the symmetric-log norm of ``matrix``.

    The smallest entry that is not round-off (above ``1e-9`` of the largest), so every
    entry that is not zero falls in the logarithmic part; at least ``1e-6`` of the largest,
    so the colour bar spans at most six decades.
    """
    magnitudes = np.abs(np.asarray(matrix, dtype=float)).ravel()
    largest = float(magnitudes.max(initial=0.0))
    if largest == 0.0:
        return 1.0
    significant = magnitudes[magnitudes > 1e-9 * largest]
    return max(float(significant.min()), 1e-6 * largest)


def symlog_norm(mpl: SimpleNamespace, matrix: np.ndarray):
    """Return the colour norm of ``matrix``: symmetric log, centred on 0."""
    largest = float(np.abs(matrix).max(initial=0.0)) or 1.0
    threshold = min(symlog_threshold(matrix), largest)
    return mpl.SymLogNorm(linthresh=threshold, linscale=1.0, vmin=-largest, vmax=largest,
                          base=10)


def _format_entry(value: float) -> str:
    if value == 0.0:
        return '0'
    text = f'{value:.3g}'
    return text.replace('e-0', 'e-').replace('e+0', 'e')


def _draw_matrix(axes, matrix: np.ndarray, rows: Sequence[str], columns: Sequence[str],
                 title: str, norm):
    """Draw ``matrix`` as a heat map with named rows and columns; return the image."""
    matrix = np.asarray(matrix, dtype=float)
    image = axes.imshow(matrix, cmap=COLORMAP, norm=norm, interpolation='nearest')
    axes.set_xticks(range(len(columns)), labels=list(columns), rotation=45, ha='right',
                    rotation_mode='anchor', fontsize=8)
    axes.set_yticks(range(len(rows)), labels=list(rows), fontsize=8)
    axes.tick_params(length=0)
    axes.set_title(title, fontsize=10)
    if max(matrix.shape) <= ANNOTATE_UP_TO:
        size = 8 if max(matrix.shape) <= 8 else 7 if max(matrix.shape) <= 11 else 6
        for (i, j), value in np.ndenumerate(matrix):
            shade = float(norm(value))
            colour = 'white' if abs(shade - 0.5) > 0.32 else 'black'
            axes.text(j, i, _format_entry(value), ha='center', va='center', fontsize=size,
                      color=colour)
    return image


def _outline(mpl: SimpleNamespace, axes, name: str, label: str, row: int, column: int,
             rows: int, columns: int) -> None:
    if rows == 0 or columns == 0:
        return
    rectangle = mpl.Rectangle((column - 0.5, row - 0.5), columns, rows, fill=False,
                              edgecolor=BLOCK_EDGE, linewidth=2.0, gid=f'block:{name}',
                              label=name)
    axes.add_patch(rectangle)
    axes.text(column - 0.42, row - 0.42, label, ha='left', va='top', fontsize=8,
              color=BLOCK_EDGE, gid=f'label:{name}',
              bbox={'boxstyle': 'round,pad=0.15', 'facecolor': 'white', 'alpha': 0.85,
                    'edgecolor': 'none'})


def _state_text(q: np.ndarray, width: int = 90) -> str:
    words = [_format_entry(float(v)) for v in q]
    text = 'q = (' + ', '.join(words) + ')'
    if len(text) <= width or not words:
        return text
    lines, line = [], 'q = ('
    for k, word in enumerate(words):
        piece = word + (', ' if k < len(words) - 1 else ')')
        if len(line) + len(piece) > width:
            lines.append(line.rstrip())
            line = '      '
        line += piece
    lines.append(line)
    return '\n'.join(lines)


def inertia_figure(numeric_model: NumericModel, q: Optional[Sequence[float]] = None, *,
                   coupling_panel: bool = True, title: Optional[str] = None):
    r"""
    Return a matplotlib figure of the mass matrix of ``numeric_model`` at ``q``.

    ``numeric_model`` is a :class:`serialdyn_ros.core.evaluate.NumericModel`; ``q``
    defaults to zeros.  The first axes hold the heat map of :math:`M(q)` (its image array
    is exactly ``M``) with the blocks outlined (rectangles with ``gid`` ``block:M_L+M_LS``,
    ``block:M_cp``, ``block:M_cp^T``, ``block:M_S``); with ``coupling_panel`` the second
    axes hold :math:`M_{L/S}` alone.  Save it with :func:`save_figure`.
    """
    mpl = require_matplotlib()
    n = numeric_model.size
    q = np.zeros(n) if q is None else np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (n,):
        raise ValueError(f'q must have {n} values ({", ".join(numeric_model.coordinates)}), '
                         f'got {q.size}')
    M = np.asarray(numeric_model.mass_matrix(q), dtype=float)
    blocks = numeric_model.blocks(q)
    if not (np.all(np.isfinite(M)) and all(np.all(np.isfinite(b)) for b in blocks.values())):
        raise ValueError('M is not finite at this state (check the state and the parameters)')
    n_large = blocks['M_L'].shape[0]
    n_small = n - n_large
    names = list(numeric_model.coordinates)
    system_name = numeric_model.system.name

    panels = 2 if coupling_panel and n_large > 0 else 1
    cell = 0.6 if n <= 10 else max(0.3, 6.0 / n)
    label_room = 0.09 * max(len(name) for name in names) + 0.4
    main = cell * n
    coupling = cell * n_large if panels == 2 else 0.0
    width = label_room + main + (label_room + coupling + 0.5 if panels == 2 else 0.0) + 1.5
    height = max(main, 2.5) + 0.75 * label_room + 1.7 + 0.18 * _state_text(q).count('\n')
    figure = _new_figure(mpl, (max(width, 5.5), height))
    norm = symlog_norm(mpl, M)
    if panels == 2:
        grid = figure.add_gridspec(1, 2, width_ratios=[main, coupling])
        axes = figure.add_subplot(grid[0, 0])
        coupling_axes = figure.add_subplot(grid[0, 1])
    else:
        axes = figure.add_subplot(1, 1, 1)
        coupling_axes = None

    image = _draw_matrix(axes, M, names, names, f'M(q), {n} x {n}', norm)
    for name, label, row, column, rows, columns in (
            ('M_L+M_LS', r'$M_L + M_{L/S}$', 0, 0, n_large, n_large),
            ('M_cp', r'$M_{cp}$', 0, n_large, n_large, n_small),
            ('M_cp^T', r'$M_{cp}^T$', n_large, 0, n_small, n_large),
            ('M_S', r'$M_S$', n_large, n_large, n_small, n_small)):
        _outline(mpl, axes, name, label, row, column, rows, columns)
    if coupling_axes is not None:
        large = names[:n_large]
        _draw_matrix(coupling_axes, blocks['M_LS'], large, large,
                     r'$M_{L/S}$ alone:' '\nload of the small arm on the large arm', norm)
    colorbar = figure.colorbar(image, ax=[a for a in (axes, coupling_axes) if a is not None],
                               shrink=0.85, pad=0.02, aspect=30)
    colorbar.ax.tick_params(labelsize=7)
    colorbar.set_label(f'symmetric log scale, linear for |value| < '
                       f'{_format_entry(norm.linthresh)}', fontsize=7)
    figure.suptitle(title or f'{system_name}: mass matrix at {_state_text(q)}', fontsize=11)
    return figure


# -- tracking records ---------------------------------------------------------------------

@dataclass(frozen=True)
class TrackingRecord:
    """Hold a run's joint tracking: S samples of n joints (see the module docstring)."""

    time: np.ndarray
    joints: Tuple[str, ...]
    desired: np.ndarray
    measured: np.ndarray
    units: Optional[Tuple[str, ...]] = None
    title: Optional[str] = None

    @property
    def error(self) -> np.ndarray:
        """Return the tracking error ``desired - measured`` (S x n)."""
        return self.desired - self.measured

    def to_document(self) -> dict:
        """Return the JSON document of this record."""
        document: dict = {'time': self.time.tolist(), 'joints': list(self.joints),
                          'desired': self.desired.tolist(), 'measured': self.measured.tolist()}
        if self.units is not None:
            document['units'] = list(self.units)
        if self.title is not None:
            document['title'] = self.title
        return document


def _real(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TrackingRecordError(f'{where} must be a number, got {type(value).__name__}')
    value = float(value)
    if not math.isfinite(value):
        raise TrackingRecordError(f'{where} must be finite, got {value}')
    return value


def _rows(value: Any, key: str, samples: int, joints: Sequence[str]) -> np.ndarray:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise TrackingRecordError(f'{key} must be a list of rows (one per sample), got '
                                  f'{type(value).__name__}')
    if len(value) != samples:
        raise TrackingRecordError(f'{key} has {len(value)} rows, expected {samples} (one per '
                                  'time sample)')
    out = np.empty((samples, len(joints)))
    for k, row in enumerate(value):
        if isinstance(row, np.ndarray):
            row = row.tolist()
        if not isinstance(row, (list, tuple)):
            raise TrackingRecordError(f'{key}[{k}] must be a list of {len(joints)} numbers, '
                                      f'got {type(row).__name__}')
        if len(row) != len(joints):
            raise TrackingRecordError(f'{key}[{k}] has {len(row)} values, expected '
                                      f'{len(joints)} (one per joint: {", ".join(joints)})')
        for j, item in enumerate(row):
            out[k, j] = _real(item, f'{key}[{k}][{j}] ({joints[j]})')
    return out


def _names(value: Any, key: str, count: Optional[int] = None) -> Tuple[str, ...]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise TrackingRecordError(f'{key} must be a list of strings')
    if count is not None and len(value) != count:
        raise TrackingRecordError(f'{key} has {len(value)} entries, expected {count} (one per '
                                  'joint)')
    return tuple(value)


def tracking_record(time: Sequence[float], joints: Sequence[str],
                    desired: Sequence[Sequence[float]], measured: Sequence[Sequence[float]],
                    units: Optional[Sequence[str]] = None,
                    title: Optional[str] = None) -> TrackingRecord:
    """Return a checked :class:`TrackingRecord`; raise :class:`TrackingRecordError`."""
    if isinstance(time, np.ndarray):
        time = time.tolist()
    if not isinstance(time, (list, tuple)):
        raise TrackingRecordError(f'time must be a list of numbers, got {type(time).__name__}')
    if not time:
        raise TrackingRecordError('time is empty: a record needs at least one sample')
    times = np.array([_real(t, f'time[{k}]') for k, t in enumerate(time)])
    back = np.nonzero(np.diff(times) < 0)[0]
    if back.size:
        k = int(back[0]) + 1
        raise TrackingRecordError(f'time[{k}] = {times[k]:g} is before time[{k - 1}] = '
                                  f'{times[k - 1]:g} (time must not decrease)')
    names = _names(joints, 'joints')
    if not names:
        raise TrackingRecordError('joints is empty: a record needs at least one joint')
    if any(not name for name in names):
        raise TrackingRecordError('joints: a joint name is empty')
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise TrackingRecordError(f'joints: {", ".join(repeated)} listed more than once')
    wanted = _rows(desired, 'desired', len(times), names)
    actual = _rows(measured, 'measured', len(times), names)
    unit_names = None if units is None else _names(units, 'units', len(names))
    if title is not None and not isinstance(title, str):
        raise TrackingRecordError('title must be a string')
    return TrackingRecord(times, names, wanted, actual, unit_names, title)


def record_from_document(document: Any) -> TrackingRecord:
    """Return the record of a parsed JSON document (see the module docstring)."""
    if not isinstance(document, Mapping):
        raise TrackingRecordError('a tracking record must be a JSON object with time, joints, '
                                  'desired and measured')
    missing = [k for k in ('time', 'joints', 'desired', 'measured') if k not in document]
    if missing:
        raise TrackingRecordError(f'missing key(s): {", ".join(missing)}')
    return tracking_record(document['time'], document['joints'], document['desired'],
                           document['measured'], document.get('units'),
                           document.get('title'))


def read_tracking_record(path: PathLike) -> TrackingRecord:
    """Return the tracking record stored as JSON in ``path``."""
    with open(path, encoding='utf-8') as stream:
        try:
            document = json.load(stream)
        except json.JSONDecodeError as error:
            raise TrackingRecordError(f'not valid JSON: {error}') from None
        except UnicodeDecodeError:
            raise TrackingRecordError('not a JSON text file (not UTF-8)') from None
    return record_from_document(document)


def write_tracking_record(path: PathLike, time: Sequence[float], joints: Sequence[str],
                          desired: Sequence[Sequence[float]],
                          measured: Sequence[Sequence[float]],
                          units: Optional[Sequence[str]] = None,
                          title: Optional[str] = None,
                          extra: Optional[Mapping[str, Any]] = None) -> Path:
    """
    Check and write a tracking record to ``path`` as JSON; return the path.

    ``time`` has S samples, ``joints`` n names, ``desired`` and ``measured`` are S x n
    (lists or numpy arrays).  ``extra`` holds more keys (JSON values, finite numbers) that
    readers ignore; it may not redefine the record's own keys.  The file is replaced
    atomically.
    """
    record = tracking_record(time, joints, desired, measured, units, title)
    document = record.to_document()
    for key, value in (extra or {}).items():
        if key in RECORD_KEYS:
            raise TrackingRecordError(f'extra: {key!r} is a key of the record itself')
        document[key] = value
    path = Path(path)
    try:
        text = json.dumps(document, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise TrackingRecordError(f'extra: not a finite JSON value ({error})') from None
    # a sibling temporary file (created with the umask's permissions, unlike mkstemp's 0600)
    temporary = path.with_name(f'.{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp')
    try:
        with open(temporary, 'x', encoding='utf-8') as stream:
            stream.write(text + '\n')
        os.replace(temporary, path)
    except BaseException:
        try:
            os.unlink(temporary)
        except OSError:
            pass
        raise
    return path


def tracking_figure(record: TrackingRecord, *, title: Optional[str] = None):
    """
    Return a matplotlib figure of ``record``: one row per joint.

    Left axes of row k: desired (dashed) and measured (solid) position of joint k over
    time; right axes: the error ``desired - measured`` with its RMS in the title.
    """
    mpl = require_matplotlib()
    count = len(record.joints)
    figure = _new_figure(mpl, (10.0, 1.0 + 1.9 * count))
    grid = figure.add_gridspec(count, 2, width_ratios=[3, 2])
    first = None
    error = record.error
    marker = {'marker': 'o', 'markersize': 3} if len(record.time) <= 30 else {}
    for k, joint in enumerate(record.joints):
        unit = record.units[k] if record.units else ''
        left = figure.add_subplot(grid[k, 0], sharex=first)
        first = first or left
        right = figure.add_subplot(grid[k, 1], sharex=first)
        left.plot(record.time, record.desired[:, k], linestyle='--', color='#555555',
                  linewidth=1.4, label='desired', gid=f'desired:{joint}', **marker)
        left.plot(record.time, record.measured[:, k], color='#1f77b4', linewidth=1.4,
                  label='measured', gid=f'measured:{joint}', **marker)
        left.set_ylabel(f'{joint} [{unit}]' if unit else joint, fontsize=8)
        right.plot(record.time, error[:, k], color='#d62728', linewidth=1.2,
                   gid=f'error:{joint}', **marker)
        right.axhline(0.0, color='#999999', linewidth=0.8)
        rms = float(np.sqrt(np.mean(error[:, k] ** 2)))
        peak = float(np.max(np.abs(error[:, k])))
        what = 'error e = desired - measured' if k == 0 else 'error'
        right.set_title(f'{what}: RMS {rms:.3g}, max |e| {peak:.3g} {unit}'.rstrip(),
                        fontsize=8)
        for axes in (left, right):
            axes.grid(True, alpha=0.3)
            axes.tick_params(labelsize=7)
            if k < count - 1:
                axes.tick_params(labelbottom=False)
            else:
                axes.set_xlabel('time [s]', fontsize=8)
        if k == 0:
            left.legend(fontsize=7, loc='best')
            left.set_title('desired vs measured', fontsize=8)
    figure.suptitle(title or record.title or 'joint tracking', fontsize=11)
    return figure


def modal_series(document: Any, where: str) -> Tuple[np.ndarray, Tuple[str, ...], np.ndarray]:
    """
    Return ``(time, names, positions)`` of the modal coordinates in a tracking record.

    The record's ``modal`` key (written by ``demo --record-tracking``) holds ``names`` and
    ``positions`` (one row per sample); :class:`TrackingRecordError` if it is missing or
    malformed.
    """
    record = record_from_document(document)
    modal = document.get('modal') if isinstance(document, dict) else None
    if not isinstance(modal, dict):
        raise TrackingRecordError(f'{where}: no modal coordinates (a record of '
                                  'demo --record-tracking on a flexible system has them)')
    names = _names(modal.get('names'), 'modal.names')
    if not names:
        raise TrackingRecordError(f'{where}: the system has no modal coordinates')
    positions = _rows(modal.get('positions'), 'modal.positions', len(record.time), names)
    return record.time, names, positions


def modal_figure(runs: Sequence[Tuple[str, np.ndarray, Sequence[str], np.ndarray]], *,
                 title: Optional[str] = None):
    """
    Return a figure of modal coordinates against time: one row per coordinate, one line
    per run (``(label, time, names, positions)``; the runs must share the names).
    """
    mpl = require_matplotlib()
    names = list(runs[0][2])
    figure = _new_figure(mpl, (10.0, 1.0 + 2.2 * len(names)))
    first = None
    for k, name in enumerate(names):
        axes = figure.add_subplot(len(names), 1, k + 1, sharex=first)
        first = first or axes
        for label, time, run_names, positions in runs:
            axes.plot(time, positions[:, list(run_names).index(name)], linewidth=1.0,
                      label=label, gid=f'modal:{label}:{name}')
        axes.set_ylabel(name, fontsize=8)
        axes.grid(True, alpha=0.3)
        axes.tick_params(labelsize=7)
        if k == 0:
            axes.legend(fontsize=7, loc='best')
        if k == len(names) - 1:
            axes.set_xlabel('time [s]', fontsize=8)
    figure.suptitle(title or 'modal coordinates', fontsize=11)
    return figure
