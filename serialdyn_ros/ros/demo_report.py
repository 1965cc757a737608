"""
Report a demo run: the summary (RMS error per joint, rates, compute time), ``--json``,
``--record-tracking`` and the end of an ``--mcap`` recording.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
import sys
from typing import Sequence

import numpy as np

from serialdyn_ros.core.plotting import TrackingRecordError, write_tracking_record
from serialdyn_ros.ros import demo_payload


def close_recording(recorder, path: str) -> int:
    """Finish the MCAP file and print what it holds; return 1 if it could not be written."""
    try:
        recorder.close()
    except OSError as error:
        print(f'[demo] error: --mcap: cannot finish {path!r}: {error.strerror or error}',
              file=sys.stderr)
        return 1
    counts = recorder.counts
    print(f'[demo] recorded {sum(counts.values())} messages on '
          f'{sum(1 for c in counts.values() if c)} topics to {path} '
          f'({counts.get("/joint_states", 0)} joint_states)', flush=True)
    return 0


def summary(args, monitor, executor, joints, units, wall: float, describe) -> int:
    """Print the run's summary (and write --json, --record-tracking); return the exit code."""
    # the summary covers the tracked span: nothing more accumulates while it is made
    monitor.frozen = True
    rms = monitor.rms()
    elapsed = monitor.last_stamp - (monitor.first_stamp or monitor.last_stamp)
    described = (describe(monitor, executor, timeout=10.0) if executor is not None
                 else None) or {}
    stats = described.get('statistics', {})
    compute = stats.get('compute_ms', {})
    updates = stats.get('updates')
    update_rate = ((updates - monitor.updates_at_start) / wall
                   if isinstance(updates, int) and wall > 0 else None)
    rate = monitor.count / wall if wall > 0 else 0.0
    print(f'[demo] summary over {elapsed:.1f} s simulated in {wall:.1f} s '
          f'({monitor.count} joint_states, {rate:.0f} Hz of wall time at the monitor):')
    for j, r, (u, s) in zip(joints, rms, units):
        print(f'[demo]   {j:<20s} RMS error {r * s:10.4g} {u}')
    if monitor.max_modal > 0.0:
        print(f'[demo]   largest modal coordinate |q_f| {monitor.max_modal:.4g}')
    print(f'[demo]   dynamics_node: {_fmt(update_rate)} updates/s while tracking '
          f'({updates} in all), compute time per update p50 {_fmt(compute.get("p50_ms"))} '
          f'ms, p99 {_fmt(compute.get("p99_ms"))} ms, max {_fmt(compute.get("max_ms"))} ms',
          flush=True)
    payload = demo_payload.summary(monitor, joints, units)
    document = {'config': args.config, 'duration': elapsed, 'wall_seconds': wall,
               'samples': monitor.count,
               'monitor_rate_hz': rate,
               'rms': {j: float(r) for j, r in zip(joints, rms)},
               'max_modal': monitor.max_modal, 'update_rate_hz': update_rate,
               'windows': monitor.windows,
               'dynamics_node': stats, **({'payload': payload} if payload else {})}
    if args.json:
        Path(args.json).write_text(json.dumps(document, indent=1))
    if not monitor.count or not np.all(np.isfinite(rms)):
        print('[demo] error: no valid tracking samples', file=sys.stderr)
        return 1
    if args.record_tracking and not _write_tracking(args.record_tracking, monitor, joints,
                                                    args.config):
        return 1
    if args.max_rms is not None and float(np.max(rms)) > args.max_rms:
        print(f'[demo] error: RMS error {float(np.max(rms)):.4g} > --max-rms {args.max_rms}',
              file=sys.stderr)
        return 2
    return 0


def _write_tracking(path: str, monitor, joints: Sequence[str], config: str) -> bool:
    """Write the tracked samples as a tracking record; return whether it was written."""
    stamps = np.array([sample[0] for sample in monitor.samples])
    origin = float(monitor.first_stamp if monitor.first_stamp is not None else stamps[0])
    try:
        write_tracking_record(
            path, stamps - origin, joints, [sample[1] for sample in monitor.samples],
            [sample[2] for sample in monitor.samples], units=monitor.record_units,
            title=monitor.record_title,
            extra={'stamp_origin': origin,
                   'modal': {'names': monitor.modal_names,
                             'positions': [[float(v) for v in sample[3]]
                                           for sample in monitor.samples]},
                   'efforts': [[float(v) for v in sample[4]] for sample in monitor.samples]})
    except (OSError, TrackingRecordError) as error:
        print(f'[demo] error: --record-tracking: cannot write {path!r}: '
              f'{getattr(error, "strerror", None) or error}', file=sys.stderr)
        return False
    print(f'[demo] tracking record of {len(stamps)} samples in {path} '
          f'(serialdyn plot {config} --what tracking --input {path})', flush=True)
    return True


def _fmt(value) -> str:
    if isinstance(value, (int, float)) and math.isfinite(value):
        return f'{value:.3g}'
    return '?'
