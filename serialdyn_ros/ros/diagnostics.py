"""
Build ``dynamics_node``'s ``/diagnostics`` statuses: model, joint states, controller.

==============  ======================================================================
Status          Level
==============  ======================================================================
model           WARN after a failed reload (the previous model runs on) or when the
                library was built below -O2 (the message says why: "built at -O0
                because -O2 exceeded 120 s"; a background -O2 build was started, the
                next reload uses it)
joint_states    ERROR waiting for / stale actuated joints; WARN never-received modal
                coordinates, messages without velocity, skipped messages or joints set
                by conflicting publishers (more than one source switch in the period)
controller      ERROR not commanding (the reason: refused update, stale states);
                WARN no complete joint state yet; OK holding / tracking a reference
==============  ======================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
import time
from typing import Any, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from serialdyn_ros.ros.common import TimingStats


def text(value: Any) -> str:
    """Format a diagnostic (or JSON fallback) value."""
    if isinstance(value, float):
        return f'{value:.6g}'
    if value is None:
        return ''
    return str(value)


@dataclass
class NodeStatus:
    """Hold what the node reports: counters, commanding state, reloads."""

    counters: Dict[str, int] = field(default_factory=dict)
    commanding: bool = False
    stale_joints: Tuple[str, ...] = ()
    #: why the last update was refused ('' after a good one)
    refusal: str = ''
    last_error: str = ''
    reloads: int = 0
    reload_errors: int = 0
    last_reload_message: str = ''
    stats: TimingStats = field(default_factory=TimingStats)
    started: float = field(default_factory=time.monotonic)

    def count(self, key: str) -> None:
        """Add one to counter ``key``."""
        self.counters[key] = self.counters.get(key, 0) + 1


class Diagnostics:
    """Count inputs and updates per period and build the ``/diagnostics`` message."""

    def __init__(self, node_name: str, status: NodeStatus) -> None:
        """Report for the node ``node_name`` from ``status``."""
        self.node_name = node_name
        self.status = status
        self.inputs = 0
        self.updates = 0
        self.period_start = time.monotonic()
        self._switches_seen = 0

    def message(self, rt, stamp, waiting_for: str = '') -> DiagnosticArray:
        """Return the statuses of the period that ends now (``rt`` None: no model yet)."""
        now = time.monotonic()
        period = max(now - self.period_start, 1e-9)
        stats = self.status.stats.summary(since_mark=True)
        self.status.stats.mark()
        input_rate, update_rate = self.inputs / period, self.updates / period
        self.inputs = self.updates = 0
        self.period_start = now
        msg = DiagnosticArray()
        msg.header.stamp = stamp
        if rt is None:
            msg.status = [self._status(None, 'model', DiagnosticStatus.WARN,
                                       f'waiting for {waiting_for}', {
                                           'reload_failures': self.status.reload_errors,
                                           'last_reload': self.status.last_reload_message})]
        else:
            msg.status = [self._model_status(rt), self._input_status(rt, input_rate),
                          self._controller_status(rt, update_rate, stats)]
        return msg

    def _status(self, rt, what: str, level: bytes, message: str,
                values: Dict[str, Any]) -> DiagnosticStatus:
        return DiagnosticStatus(
            level=level, name=f'{self.node_name}: {what}', message=message,
            hardware_id='' if rt is None else rt.system.name,
            values=[KeyValue(key=k, value=text(v)) for k, v in values.items()])

    def _model_status(self, rt) -> DiagnosticStatus:
        s = self.status
        failed = s.last_reload_message.startswith('reload failed')
        report = rt.report
        level = DiagnosticStatus.WARN if failed or report.degraded else DiagnosticStatus.OK
        message = f'model {rt.system.name!r} loaded'
        if report.degraded:
            message += f'; {report.compile_note or "built below " + report.optimisation}'
        return self._status(rt, 'model', level, message, {
            'route': report.route, 'route_note': report.route_note,
            'optimisation': report.optimisation,
            'target_flags': ' '.join(report.target_flags), 'build_note': report.compile_note,
            'coordinates': ','.join(rt.coordinates), 'backend': rt.model.backend,
            'load_seconds': rt.load_seconds, 'derivation_seconds': rt.derivation_seconds,
            'description_sha256': rt.description_hash, 'reloads': s.reloads,
            'reload_failures': s.reload_errors, 'last_reload': s.last_reload_message})

    def _input_status(self, rt, rate: float) -> DiagnosticStatus:
        state = rt.state
        missing = state.missing()
        missing_required = state.missing(required_only=True)
        no_velocity = [n for n, flag in zip(rt.coordinates, state.no_velocity) if flag]
        invalid = state.invalid_count
        switched = state.switched()
        total_switches = sum(switched.values())
        new_switches, self._switches_seen = total_switches - self._switches_seen, \
            total_switches
        stale = self.status.stale_joints
        if missing_required:
            level, message = DiagnosticStatus.ERROR, 'waiting for ' + ', '.join(
                missing_required)
        elif stale:
            level, message = DiagnosticStatus.ERROR, 'stale: ' + ', '.join(stale)
        elif no_velocity or missing or invalid or new_switches > 1:
            level = DiagnosticStatus.WARN
            parts = []
            if new_switches > 1:
                parts.append('conflicting publishers: ' + ', '.join(
                    f'{n} ({c} source switches)' for n, c in switched.items()))
            if missing:
                parts.append('never received (held at 0): ' + ', '.join(missing))
            if no_velocity:
                parts.append('no velocity (taken as 0): ' + ', '.join(no_velocity))
            if invalid:
                parts.append(f'{invalid} invalid messages skipped')
            message = '; '.join(parts)
        else:
            level, message = DiagnosticStatus.OK, 'receiving'
        counters = state.counters
        values = {'input_rate_hz': rate, 'missing': ','.join(missing),
                  'stale': ','.join(stale), 'invalid_messages': invalid,
                  'messages_without_velocity': counters.get('no_velocity', 0),
                  'messages_with_unknown_names': counters.get('unknown_names', 0),
                  'source_switches': total_switches,
                  'source_switches_in_period': new_switches,
                  'switched_joints': ','.join(switched)}
        values.update({f'invalid: {k}': v for k, v in state.invalid.items()})
        return self._status(rt, 'joint_states', level, message, values)

    def _controller_status(self, rt, rate: float,
                           stats: Dict[str, Optional[float]]) -> DiagnosticStatus:
        s = self.status
        c = s.counters
        if not rt.ready:
            level, message = DiagnosticStatus.WARN, 'not commanding: no complete joint state'
        elif not s.commanding:
            level, message = DiagnosticStatus.ERROR, 'not commanding: ' + (
                s.refusal or ('stale joint states' if s.stale_joints else '')
                or s.last_error or 'stale joint states')
        else:
            level = DiagnosticStatus.OK
            message = 'tracking a reference' if rt.reference.active else 'holding'
        return self._status(rt, 'controller', level, message, {
            'update_rate_hz': rate, 'compute_ms_p50': stats['p50_ms'],
            'compute_ms_p99': stats['p99_ms'], 'compute_ms_max': stats['max_ms'],
            'updates': c.get('updates', 0), 'non_finite_skipped': c.get('non_finite', 0),
            'singular_refused': c.get('singular', 0),
            'beyond_limit_refused': c.get('beyond_limit', 0),
            'refused_stops': c.get('refused_stops', 0), 'refusal': s.refusal,
            'saturated': c.get('saturated', 0),
            'references': c.get('references', 0),
            'references_rejected': c.get('reference_rejected', 0),
            'references_dropped': c.get('reference_dropped', 0),
            'update_errors': c.get('errors', 0), 'stale_stops': c.get('stale_stops', 0)})
