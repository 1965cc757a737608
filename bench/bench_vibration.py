r"""
Measure vibration damping on the free-running macro/micro loop (``demo --realtime``).

    python -m bench.bench_vibration [--quick] [--output FILE] [--rate 1000]

``config/macro_micro.yaml`` holds its initial pose (the simulator starts at the static
equilibrium) while a tip impulse (``--impulse``, 10 ms) excites the first macro mode; two
runs, free-running at ``--rate``: (a) structural damping only (``damping_ratio`` 0.005),
(b) ``--damping`` (inertial damping through SAM with the exact law,
:mod:`serialdyn_ros.core.vibration`; swing damping with the collocated law, the default
free-running, :mod:`serialdyn_ros.core.collocated`).
From each run's tracking record (``--record-tracking``, which holds the modal coordinates):

* the first mode's coordinate :math:`\eta_1 = (\Phi^{-1}(q_f - \bar q_f))_1`, with
  :math:`\Phi` the mass-normalised shapes of the zero dynamics (joints held) at the pose and
  :math:`\bar q_f` the static deflection (mean before the pulse);
* its effective damping ratio from the logarithmic decrement of successive peaks after the
  pulse, :math:`\delta = \ln(A_k/A_{k+1})`, :math:`\zeta = \delta/\sqrt{4\pi^2+\delta^2}`
  (a least-squares line through :math:`\ln A_k`);
* the time after the pulse until :math:`|\eta_1|` stays below 5 % of its peak;
* the micro (SAM) joints' RMS tracking error from 2 s after the pulse to the end;
* the peak applied effort per joint against ``max_effort``; the loop rate (joint_states
  at the monitor, updates of the dynamics node).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
from typing import Dict, List, Optional

import numpy as np

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402

NAME = 'vibration'
TITLE = 'Vibration damping on the macro/micro loop (issue #10)'
MICRO = ('sam_joint1', 'sam_joint2')
TARGETS = {'zeta_damped': 0.10, 'zeta_structural': 0.01, 'settling_ratio': 5.0,
           'micro_rms': 1e-3}


def demo_executable() -> Path:
    """Return the installed demo executable (scripts/setup builds it)."""
    here = Path(__file__).resolve().parent.parent
    path = here / 'install' / 'serialdyn_ros' / 'lib' / 'serialdyn_ros' / 'demo'
    if not path.exists():
        raise SystemExit(f'{path} is missing: run scripts/setup first')
    return path


def run_case(label: str, options: List[str], args, folder: Path) -> Dict[str, object]:
    """Run the demo once; return the paths of its summary and tracking record."""
    summary, record = folder / f'{label}.summary.json', folder / f'{label}.record.json'
    command = [str(demo_executable()), '--config', 'macro_micro',
               *([] if args.lockstep else ['--realtime']), '--rate', f'{args.rate:g}',
               '--duration', f'{args.duration:g}', '--law', args.law,
               '--impulse', args.impulse, '--json', str(summary),
               '--record-tracking', str(record), *options]
    if args.domain_id is not None:
        command += ['--domain-id', str(args.domain_id)]
    print('$ ' + ' '.join(command[1:]), flush=True)
    done = subprocess.run(command, capture_output=True, text=True)
    tail = '\n'.join((done.stdout + done.stderr).splitlines()[-12:])
    print(tail, flush=True)
    return {'label': label, 'code': done.returncode, 'summary': summary, 'record': record,
            'output': tail}


def first_mode_coordinate(record: dict, pulse: float):
    """Return ``(time, eta_1, omega_1)`` of a tracking record (see the module docstring)."""
    from serialdyn_ros.core.pipeline import build_model
    from serialdyn_ros.core.simulate import static_modes
    from serialdyn_ros.core.vibration import first_mode
    from serialdyn_ros.ros.common import config_path, load_description
    _, system = load_description(config_path('macro_micro'))
    model = build_model(system).model
    time = np.asarray(record['time'])
    names = record['modal']['names']
    modal = np.asarray(record['modal']['positions'])
    joints = dict(zip(record['joints'], np.asarray(record['measured'])[0]))
    q = np.array([joints.get(c, 0.0) for c in model.coordinates])
    q = static_modes(model, q)
    free = [model.coordinates.index(n) for n in names]
    omega, shapes = first_mode(model.mass_matrix(q), model.stiffness_matrix(), free)
    before = time < pulse
    static = modal[before].mean(axis=0) if np.any(before) else q[free]
    eta = np.linalg.solve(shapes, (modal - static).T).T
    return time, eta[:, 0], float(omega[0])


def decay(time: np.ndarray, eta: np.ndarray, pulse: float, omega: float) -> Dict[str, float]:
    """Return the log-decrement damping ratio, the 5 % settling time and the peak."""
    after = time > pulse
    t, x = time[after], eta[after]
    peak = float(np.max(np.abs(x))) if x.size else float('nan')
    # peaks of |eta| (half periods), kept while above 2 % of the peak
    inner = (np.abs(x[1:-1]) >= np.abs(x[:-2])) & (np.abs(x[1:-1]) > np.abs(x[2:]))
    idx = np.flatnonzero(inner) + 1
    idx = idx[np.abs(x[idx]) > 0.02 * peak]
    # one peak per half period: drop peaks closer than a quarter period
    kept: List[int] = []
    for i in idx:
        if not kept or t[i] - t[kept[-1]] > 0.25 * np.pi / omega:
            kept.append(i)
        elif abs(x[i]) > abs(x[kept[-1]]):
            kept[-1] = i
    zeta = float('nan')
    if len(kept) >= 3:
        times, amplitudes = t[kept], np.abs(x[kept])
        slope = np.polyfit(times, np.log(amplitudes), 1)[0]       # -zeta omega
        period = 2.0 * np.mean(np.diff(times))
        delta = -slope * period
        zeta = float(delta / np.sqrt(4.0 * np.pi ** 2 + delta ** 2))
    above = np.flatnonzero(np.abs(x) > 0.05 * peak)
    settle = float(t[above[-1]] - pulse) if above.size else 0.0
    if above.size and above[-1] == x.size - 1:
        settle = float('inf')           # still ringing at the end of the run
    return {'zeta': zeta, 'settling': settle, 'peak': peak, 'peaks': len(kept)}


def analyse(case: Dict[str, object], pulse: float, max_effort: Optional[float]) -> Dict:
    """Return the measured figures of one run."""
    out: Dict[str, object] = {'label': case['label'], 'code': case['code']}
    if not Path(case['record']).exists():
        return out
    record = json.loads(Path(case['record']).read_text())
    summary = json.loads(Path(case['summary']).read_text())
    time, eta, omega = first_mode_coordinate(record, pulse)
    out.update(decay(time, eta, pulse, omega))
    out['omega'] = omega
    joints = record['joints']
    error = np.asarray(record['measured']) - np.asarray(record['desired'])
    late = time > pulse + 2.0
    micro = [joints.index(j) for j in MICRO]
    out['micro_rms'] = (float(np.sqrt(np.mean(error[np.ix_(late, micro)] ** 2)))
                        if np.any(late) else float('nan'))
    efforts = np.abs(np.asarray(record.get('efforts', np.zeros_like(error))))
    out['peak_effort'] = {j: float(efforts[:, k].max()) for k, j in enumerate(joints)}
    out['max_effort'] = max_effort
    out['monitor_hz'] = summary.get('monitor_rate_hz')
    out['update_hz'] = summary.get('update_rate_hz')
    out['time'], out['eta'] = time, eta
    return out


def damping_label(args) -> str:
    """Return what ``--damping`` turns on for the run's law (demo_vibration)."""
    law = args.law if args.law != 'auto' else ('exact' if args.lockstep else 'collocated')
    return 'swing damping' if law == 'collocated' else 'inertial damping'


def main(argv=None) -> int:
    """Run both cases, print and publish the table, write the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated seconds per run (default 14, --quick 6)')
    parser.add_argument('--impulse', default='2,0,1000,0',
                        help='T,FX,FY,FZ of the tip pulse (default 2,0,1000,0)')
    parser.add_argument('--domain-id', type=int, default=None)
    parser.add_argument('--lockstep', action='store_true',
                        help='run the demo in lockstep (the law on exact sample instants) '
                             'instead of free-running')
    parser.add_argument('--law', default='auto', choices=('auto', 'exact', 'collocated'),
                        help="the demo's --law (default auto: collocated free-running, exact "
                             'in lockstep)')
    parser.add_argument('--figure', default=None,
                        help='PNG of the modal coordinates (default docs/vibration_damping.png; '
                             'none in --quick mode)')
    args = parser.parse_args(argv)
    args.duration = args.duration or (6.0 if args.quick else 14.0)
    pulse = float(args.impulse.split(',')[0])
    folder = Path(tempfile.mkdtemp(prefix='bench-vibration-'))
    cases = [run_case('structural', [], args, folder),
             run_case('damping', ['--damping'], args, folder)]
    results = [analyse(c, pulse, None) for c in cases]
    rows = []
    for r in results:
        effort = r.get('peak_effort', {})
        rows.append((r['label'], f'{r.get("zeta", float("nan")):.3f}',
                     f'{r.get("settling", float("nan")):.2f} s',
                     f'{r.get("micro_rms", float("nan")) * 1e3:.3g} mrad',
                     ', '.join(f'{j} {v:.0f}' for j, v in effort.items()),
                     f'{r.get("monitor_hz") or 0:.0f} / {r.get("update_hz") or 0:.0f} Hz',
                     str(r['code'])))
    header = ('case', 'zeta_eff (mode 1)', 'settling to 5 %', 'SAM RMS after 2 s',
              'peak effort (N m)', 'rate monitor / node', 'exit')
    text = common.table(rows, header)
    structural, damped = results
    checks = []
    if 'zeta' in damped and 'zeta' in structural:
        settled = np.isfinite(damped['settling']) and damped['settling'] > 0.0
        ratio = structural['settling'] / damped['settling'] if settled else float('nan')
        checks = [
            f'- zeta_eff with --damping >= {TARGETS["zeta_damped"]}: '
            f'{common.status(damped["zeta"] >= TARGETS["zeta_damped"])}',
            f'- zeta_eff without <= {TARGETS["zeta_structural"]}: '
            f'{common.status(structural["zeta"] <= TARGETS["zeta_structural"])}',
            f'- settling >= {TARGETS["settling_ratio"]:g}x faster: {ratio:.2f}x, '
            f'{common.status(ratio >= TARGETS["settling_ratio"])}',
            f'- SAM RMS after 2 s < 1 mrad (damped run): '
            f'{common.status(damped["micro_rms"] < TARGETS["micro_rms"])}']
    mode = 'lockstep' if args.lockstep else 'free-running'
    body = (f'{text}\n\nFirst macro mode (joints held) {damped.get("omega", 0):.3g} rad/s; '
            f'impulse {args.impulse} (T s, N in the tip frame, 10 ms); {mode} at '
            f'{args.rate:g} Hz, {args.duration:g} s per run, control_law {args.law}.\n\n'
            + '\n'.join(checks))
    print(body, flush=True)
    figure = args.figure or (None if args.quick else str(common.ROOT / 'docs'
                                                          / 'vibration_damping.png'))
    if figure and all(Path(c['record']).exists() for c in cases):
        from serialdyn_ros import cli
        cli.main(['plot', 'macro_micro', '--what', 'modal', '--input',
                  str(cases[0]['record']), '--label', 'structural damping 0.005',
                  '--compare', f'{damping_label(args)}={cases[1]["record"]}',
                  '--output', figure])
    common.publish(args, NAME, TITLE, body,
                   f'python -m bench.bench_vibration --rate {args.rate:g} --impulse '
                   f'{args.impulse} --duration {args.duration:g}'
                   + (' --lockstep' if args.lockstep else '') + f' --law {args.law}')
    return 0 if all(r['code'] == 0 for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())
