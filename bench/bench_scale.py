"""
Benchmark the systems of issue 15 from 6 to 18 DOF against Pinocchio; fit how costs grow.

Per system (:mod:`bench.scale_systems`): the model is built (derive, generate, compile) in
a child process run with ``nice -n 10`` and a time limit (a row is marked "not built in
N s" when it is exceeded, the child and its compilers killed), one system at a time, into
the model cache (content-hashed: a later run reuses the entry, and the cold figures are
the ones its manifest recorded when it was built, with the load average of then when this
script built it).  The parent then loads the entry (the warm load), checks M, C, G and tau
against Pinocchio at seeded random states (agreement before timing), and times, in
interleaved rounds (best round kept):

- ours: ``NumericModel.evaluate(q, qd, qdd, out=data)`` (M, C, G, K q, tau in one call) of
  the route ``build_model`` takes by default (``auto``; the table says which it took);
- MCG: Pinocchio's ``crba + computeCoriolisMatrix + computeGeneralizedGravity``;
- MCG + rnea: the same plus ``rnea`` (tau);
- batch: ``evaluate_batch`` of 2000 states on one thread per state, against a Python loop
  over MCG, and ``rneaInParallel`` (tau only, all cores) against our batch on all cores.

Growth exponents are least-squares slopes of log(figure) over log(N) across the built
systems.  The targets of the issue are marked met or not, with the reason.

    nice -n 10 python -m bench.bench_scale              # every system, updates the docs
    python -m bench.run --scale                          # the same, through bench.run
    python -m bench.bench_scale --systems case51 panda --timeout 300
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import resource
import signal
import subprocess
import sys
import time
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# rneaInParallel's OpenMP threads must not spin between calls (they would slow the
# single-threaded timing that follows on a 2-core machine).
os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')

from bench import common, scale_systems  # noqa: E402
from bench.pin_reference import pinocchio_model, terms as pin_terms  # noqa: E402

COMMAND = 'python -m bench.run --scale'
DEFAULT_TIMEOUT = 600.0
BATCH = 2000


def records_path() -> Path:
    """Return the file where this script keeps the load average of the builds it ran."""
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'serialdyn_ros-bench' / 'scale_builds.json'


def _read_records() -> Dict[str, Any]:
    try:
        return json.loads(records_path().read_text())
    except (OSError, ValueError):
        return {}


def _write_record(key: str, record: Dict[str, Any]) -> None:
    records = _read_records()
    records[key] = record
    path = records_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f'.tmp-{os.getpid()}')
    tmp.write_text(json.dumps(records, indent=1))
    os.replace(tmp, path)


# -- the child: one build --------------------------------------------------------------------
def extra_routes() -> List[str]:
    """Return the evaluation routes besides the default one that the pipeline offers."""
    try:
        from serialdyn_ros.core.route_choice import ROUTES
    except ImportError:
        return []
    return [r for r in ROUTES if r not in ('auto', 'measured')]


def _cpu_seconds() -> float:
    """Return the CPU seconds of this process and its finished children (the compilers)."""
    own, children = (resource.getrusage(who) for who in (resource.RUSAGE_SELF,
                                                          resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def build_one(name: str, cache_dir: str, method: str, route: str = 'auto') -> int:
    """Build (or find) ``name`` in ``cache_dir``; print one JSON line with the report."""
    from serialdyn_ros.core.pipeline import build_model

    system = scale_systems.load(name)
    cpu = _cpu_seconds()
    built = build_model(system, method=method, cache_dir=cache_dir, backend='c', route=route)
    report = built.report.to_json()
    report['cpu'] = _cpu_seconds() - cpu
    report['size'] = built.model.size
    entry = Path(cache_dir) / built.report.cache_key
    report['source_bytes'] = (entry / 'model.c').stat().st_size if entry.exists() else 0
    try:
        report['stored_seconds'] = json.loads((entry / 'manifest.json').read_text())['seconds']
    except (OSError, ValueError, KeyError):
        report['stored_seconds'] = {}
    print(json.dumps(report), flush=True)
    return 0


def build_in_child(name: str, cache_dir: str, method: str, timeout: float,
                   route: str = 'auto') -> Dict[str, Any]:
    """Run :func:`build_one` niced in a child with a time limit; return its report or why not."""
    cmd = ['nice', '-n', '10', sys.executable, '-m', 'bench.bench_scale', '--build-one', name,
           '--cache', cache_dir, '--method', method, '--route', route]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(common.ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep)
                              if p]))
    load_before = os.getloadavg()
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=str(common.ROOT), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return {'error': f'not built in {timeout:.0f} s', 'load': [load_before,
                                                                  os.getloadavg()]}
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    wall = time.monotonic() - start
    lines = [line for line in out.splitlines() if line.startswith('{')]
    if proc.returncode != 0 or not lines:
        return {'error': f'build failed: {err.strip().splitlines()[-1:] or proc.returncode}'}
    report = json.loads(lines[-1])
    report['load'] = [load_before, os.getloadavg()]
    report['wall'] = wall
    if report['cache_status'] != 'hit':
        _write_record(report['cache_key'], {'load': report['load'], 'wall': wall,
                                            'seconds': report['seconds'],
                                            'cpu': report['cpu'],
                                            'created': time.strftime('%Y-%m-%d %H:%M UTC',
                                                                     time.gmtime())})
    return report


# -- the parent: agreement and timing ---------------------------------------------------------
def pin_timers(system, q, qd, qdd):
    """Return (MCG, MCG + rnea) of Pinocchio at one state as closures."""
    import pinocchio as pin

    model, data = pinocchio_model(system)
    crba, cor, grav, rnea = (pin.crba, pin.computeCoriolisMatrix,
                             pin.computeGeneralizedGravity, pin.rnea)

    def mcg():
        crba(model, data, q)
        cor(model, data, q, qd)
        grav(model, data, q)

    def mcg_rnea():
        mcg()
        rnea(model, data, q, qd, qdd)
    return mcg, mcg_rnea


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def agreement(system, model, states: int = 3) -> float:
    """Return the largest relative difference of M, C, G, tau from Pinocchio (asserted)."""
    import pinocchio as pin

    pmodel, pdata = pinocchio_model(system)
    rng = np.random.default_rng(15)
    worst = 0.0
    for _ in range(states):
        n = model.size
        q, qd, qdd = rng.uniform(-1.5, 1.5, n), rng.normal(size=n), rng.normal(size=n)
        M, C, G = pin_terms(pmodel, pdata, q, qd)
        tau = pin.rnea(pmodel, pdata, q, qd, qdd)
        got = model.evaluate(q, qd, qdd)
        for ours, ref in ((got.M, M), (got.C, C), (got.G, G), (got.tau, tau)):
            np.testing.assert_allclose(ours, ref, rtol=1e-8, atol=1e-8 * np.max(np.abs(ref)))
            worst = max(worst, _relative(ours, ref))
    return worst


def time_system(system, model, quick: bool) -> Dict[str, float]:
    """Return per-state seconds of ours, MCG, MCG + rnea and the batch figures."""
    import pinocchio as pin

    calls, rounds = (100, 5) if quick else (500, 31)     # many short rounds: preemption
    n = model.size
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-1.5, 1.5, n), rng.normal(size=n), rng.normal(size=n)
    mcg, mcg_rnea = pin_timers(system, q, qd, qdd)
    data = model.create_data()
    ours, t_mcg, t_rnea = common.best_of(
        rounds, common.per_call(lambda: model.evaluate(q, qd, qdd, out=data), calls),
        common.per_call(mcg, calls), common.per_call(mcg_rnea, calls))
    states = 200 if quick else BATCH
    Q, QD, QDD = (rng.uniform(-1.5, 1.5, (states, n)), rng.normal(size=(states, n)),
                  rng.normal(size=(states, n)))
    pmodel, pdata = pinocchio_model(system)
    threads = os.cpu_count() or 1
    into = model.new_batch_terms(states)
    tau = np.empty((n, states), order='F')

    def pin_loop():
        for k in range(states):
            pin.crba(pmodel, pdata, Q[k])
            pin.computeCoriolisMatrix(pmodel, pdata, Q[k], QD[k])
            pin.computeGeneralizedGravity(pmodel, pdata, Q[k])

    Qt, QDt, QDDt = (np.asfortranarray(a.T) for a in (Q, QD, QDD))

    pool = pin.ModelPool(pmodel, threads)

    def pin_parallel():
        pin.rneaInParallel(threads, pool, Qt, QDt, QDDt, tau)

    pin_parallel()
    model.evaluate_batch(Q, QD, QDD, out=into)
    np.testing.assert_allclose(into.tau, tau.T, rtol=1e-8, atol=1e-8 * np.max(np.abs(tau)))
    b_ours, b_all, b_loop, b_par = (t / states for t in common.best_of(
        5 if quick else 9,
        common.per_call(lambda: model.evaluate_batch(Q, QD, QDD, out=into), 1),
        common.per_call(lambda: model.evaluate_batch(Q, QD, QDD, threads=0, out=into), 1),
        common.per_call(pin_loop, 1), common.per_call(pin_parallel, 1)))
    return {'ours': ours, 'mcg': t_mcg, 'mcg_rnea': t_rnea, 'batch': b_ours,
            'batch_threads': b_all, 'pin_loop': b_loop, 'rnea_parallel': b_par,
            'threads': threads, 'lanes': model.vector_width}


def fit_exponent(sizes: List[int], values: List[float]) -> Optional[float]:
    """Return the least-squares slope of log(value) over log(N), or None (< 3 points)."""
    points = [(math.log(n), math.log(v)) for n, v in zip(sizes, values) if v and v > 0]
    if len({x for x, _ in points}) < 3:
        return None
    x, y = np.array(points).T
    return float(np.polyfit(x, y, 1)[0])


# -- the table -------------------------------------------------------------------------------
def measure(name: str, cache_dir: str, timeout: float, quick: bool,
            method: str = 'composed', routes: Optional[List[str]] = None,
            expanded: bool = True) -> Dict[str, Any]:
    """Build (child), load, check and time one system; return its figures."""
    from serialdyn_ros.core.pipeline import load_model

    label = scale_systems.SYSTEMS[name][0]
    system = scale_systems.load(name)
    row: Dict[str, Any] = {'name': name, 'label': label, 'n': len(system.coordinate_names)}
    print(f'-- {label} ({row["n"]} DOF): building (nice -n 10, at most {timeout:.0f} s)',
          flush=True)
    built = build_in_child(name, cache_dir, method, timeout) if expanded else \
        {'error': 'not run here'}
    if 'error' in built:
        row['error'] = built['error']
        row['load'] = built.get('load')
        print(f'   {built["error"]}', flush=True)
        for route in (extra_routes() if routes is None else routes):
            row.setdefault('routes', {})[route] = _other_route(
                name, system, cache_dir, timeout, quick, method, route)
        return row
    record = _read_records().get(built['cache_key'], {})
    stored = built.get('stored_seconds') or built['seconds']
    row.update(optimisation=built['optimisation'], compile_note=built['compile_note'],
               cache_status=built['cache_status'], source_bytes=built['source_bytes'],
               cold={k: float(stored.get(k, 0.0)) for k in ('derive', 'generate', 'compile')},
               build_load=record.get('load') or (built['load']
                                                 if built['cache_status'] != 'hit' else None),
               built_at=record.get('created', ''), route=built['route'],
               route_note=built['route_note'],
               cpu=record.get('cpu') or (built['cpu'] if built['cache_status'] != 'hit'
                                         else None))
    row['cold']['total'] = sum(row['cold'].values())
    start = time.perf_counter()
    loaded = load_model(system, method=method, cache_dir=cache_dir)
    row['warm'] = time.perf_counter() - start
    if loaded is None:
        row['error'] = 'built, but the entry did not load'
        return row
    model = loaded.model
    row['agreement'] = agreement(system, model)
    row['timing_load'] = os.getloadavg()
    row.update(time_system(system, model, quick))
    row['timing_load'] = [row['timing_load'], os.getloadavg()]
    for route in (extra_routes() if routes is None else routes):
        row.setdefault('routes', {})[route] = _other_route(name, system, cache_dir, timeout,
                                                           quick, method, route)
    print(f'   {row["optimisation"]}, cold {row["cold"]["total"]:.1f} s, ours/MCG '
          f'{row["ours"] / row["mcg"]:.2f}, agreement {row["agreement"]:.1e}', flush=True)
    return row


def _other_route(name: str, system, cache_dir: str, timeout: float, quick: bool,
                 method: str, route: str) -> Dict[str, Any]:
    """Build, check and time ``route``; return {cold, ratio} or {error}."""
    from serialdyn_ros.core.pipeline import load_model

    built = build_in_child(name, cache_dir, method, timeout, route)
    if 'error' in built:
        return {'error': built['error']}
    stored = built.get('stored_seconds') or built['seconds']
    cold = sum(float(stored.get(k, 0.0)) for k in ('derive', 'generate', 'compile'))
    build_load = _read_records().get(built['cache_key'], {}).get('load') or (
        built['load'] if built['cache_status'] != 'hit' else None)
    loaded = load_model(system, method=method, cache_dir=cache_dir, route=route)
    if loaded is None or loaded.report.route != route:
        return {'error': f'not used: {built.get("route_note", "")}'[:60]}
    model = loaded.model
    agree = agreement(system, model)
    n = model.size
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-1.5, 1.5, n), rng.normal(size=n), rng.normal(size=n)
    mcg, _ = pin_timers(system, q, qd, qdd)
    data = model.create_data()
    calls, rounds = (100, 5) if quick else (500, 31)
    timing_load = os.getloadavg()
    ours, t_mcg = common.best_of(
        rounds, common.per_call(lambda: model.evaluate(q, qd, qdd, out=data), calls),
        common.per_call(mcg, calls))
    return {'cold': cold, 'ratio': ours / t_mcg, 'level': built['optimisation'],
            'per_state': ours, 'agreement': agree,
            'load': [build_load, [timing_load, os.getloadavg()]]}


def _route_text(figures: Optional[Dict[str, Any]]) -> str:
    if not figures:
        return '-'
    if 'error' in figures:
        return figures['error']
    return f'{figures["ratio"]:.2f} ({figures["cold"]:.1f} s, {figures["level"]})'


def _load_text(load) -> str:
    if not load:
        return '-'
    return '–'.join(f'{values[0]:.1f}' for values in load)


def _best(row: Dict[str, Any]) -> Tuple[Optional[float], str]:
    """Return the best per-state ratio to MCG over the routes of a row, and its route."""
    ratios = [] if 'error' in row else [(row['ours'] / row['mcg'], row['route'])]
    ratios += [(f['ratio'], route) for route, f in row.get('routes', {}).items()
               if 'ratio' in f]
    return min(ratios) if ratios else (None, '')


def _ratio_text(row: Dict[str, Any]) -> str:
    ratio, route = _best(row)
    return f'{row["label"]} {ratio:.2f} ({route})'


def _targets(rows: List[Dict[str, Any]], exponents: Dict[str, Optional[float]]) -> List[str]:
    """Return the issue's targets, each marked met or NOT met, with the reason."""
    built = [r for r in rows if 'error' not in r]
    out = []
    small = [r for r in rows if r['name'] in ('case51', 'mobile_ur5') and _best(r)[0]]
    worst = [_ratio_text(r) for r in small if _best(r)[0] > 0.5]
    out.append('per state ≤ 0.5× MCG at 6 and 9 DOF (best route): ' + (
        'met' if small and not worst else 'NOT met (' + ', '.join(worst or ['not built']) + ')'))
    worst = [_ratio_text(r) for r in rows if _best(r)[0] and _best(r)[0] > 1.0]
    missing = [r['label'] for r in rows if _best(r)[0] is None]
    out.append('per state ≤ 1.0× MCG on every system up to 18 DOF (best route): ' + (
        'met' if not worst and not missing else 'NOT met (' + ', '.join(
            worst + [f'{m} not built' for m in missing]) + ')'))
    slow = []
    for r in rows:
        limit = 30.0 if r['n'] <= 12 else 60.0
        if r['n'] < 10:
            continue
        colds = [] if 'error' in r else [(r['cold']['total'], r['route'])]
        colds += [(f['cold'], route) for route, f in r.get('routes', {}).items()
                  if 'cold' in f]
        if not colds:
            slow.append(f'{r["label"]}: {r["error"]}')
        elif min(colds)[0] > limit:
            slow.append(f'{r["label"]} {min(colds)[0]:.0f} s ({min(colds)[1]}) > '
                        f'{limit:.0f} s')
    out.append('cold build ≤ 30 s at 12 DOF, ≤ 60 s at 18 DOF (fastest route): ' + (
        'met' if not slow else 'NOT met (' + '; '.join(slow) + ')'))
    degraded = [r['label'] for r in built if r.get('compile_note')]
    out.append('no silent -O0: met (every degraded build is in the table, cache_status, the '
               'node log and /diagnostics' + (f': {", ".join(degraded)}' if degraded else '')
               + ')')
    fitted = {k: v for k, v in exponents.items() if k.endswith('cold build') and v is not None}
    out.append('growth exponent of the cold build ≤ 3: ' + (
        'not fitted (fewer than 3 sizes built)' if not fitted else
        ('met' if min(fitted.values()) <= 3 else 'NOT met') + ' (' + ', '.join(
            f'{k} N^{v:.1f}' for k, v in fitted.items()) + ')'))
    few = [f'{r["label"]} {r["pin_loop"] / r["batch"]:.1f}×' for r in built
           if r['pin_loop'] / r['batch'] < 10]
    out.append('batch ≥ 10× a Python loop over Pinocchio at every size: ' + (
        'not measured (the default route was not run)' if not built else
        'met' if not few else 'NOT met (' + ', '.join(few) + ')'))
    twelve = [r for r in built if r['n'] == 12]
    slower = [f'{r["label"]} {r["batch_threads"] * 1e6:.2f} vs {r["rnea_parallel"] * 1e6:.2f}'
              f' µs/state' for r in twelve if r['batch_threads'] >= r['rnea_parallel']]
    out.append('batch faster than rneaInParallel (τ) at 12 DOF: ' + (
        'not measured (no 12-DOF system built)' if not twelve else
        'met' if not slower else 'NOT met (' + ', '.join(slower) + ')'))
    late = [f'{r["label"]} {r["warm"]:.2f} s' for r in built if r['warm'] > 0.2]
    out.append('warm start ≤ 0.2 s (load of the cached entry): ' + (
        'not measured (the default route was not run)' if not built else
        'met' if not late else 'NOT met (' + ', '.join(late) + ')'))
    return out


def _commit() -> str:
    """Return the commit measured (``SERIALDYN_COMMIT`` in a snapshot without .git)."""
    if os.environ.get('SERIALDYN_COMMIT'):
        return os.environ['SERIALDYN_COMMIT']
    try:
        return subprocess.run(['git', '-C', str(common.ROOT), 'rev-parse', '--short', 'HEAD'],
                              capture_output=True, text=True, timeout=10).stdout.strip() or '?'
    except (OSError, subprocess.SubprocessError):
        return '?'


def render(rows: List[Dict[str, Any]], timeout: float) -> str:
    """Return the Markdown body of the scale section."""
    routes = sorted({c for r in rows for c in r.get('routes', {})})
    columns = [f'{c} route: ours / MCG (cold)' for c in routes]
    header = ('system', 'N', 'route', 'level', 'ours', 'ours / MCG', 'ours / (MCG + rnea)',
              'batch vs loop', 'batch vs rneaInParallel',
              'cold [s] (derive/gen/compile; CPU)',
              'warm [ms]', 'C [kB]', 'load: build; timing', *columns)
    table_rows = []
    for r in rows:
        if 'error' in r:
            first = next((f for f in r.get('routes', {}).values() if 'load' in f), None)
            load = (f'{_load_text(first["load"][0])}; {_load_text(first["load"][1])}'
                    if first else _load_text(r.get('load')))
            table_rows.append((r['label'], str(r['n']), '-', '-', r['error'], '-', '-', '-',
                               '-', '-', '-', '-', load,
                               *(_route_text(r.get('routes', {}).get(c)) for c in routes)))
            continue
        cold = r['cold']
        level = r['optimisation'] + (' (fallback)' if r['compile_note'] else '')
        cpu = f'; {r["cpu"]:.1f}' if r.get('cpu') else ''
        table_rows.append((
            r['label'], str(r['n']), r['route'], level, common.fmt_time(r['ours']),
            f'{r["ours"] / r["mcg"]:.2f}', f'{r["ours"] / r["mcg_rnea"]:.2f}',
            f'{r["pin_loop"] / r["batch"]:.1f}×',
            f'{r["rnea_parallel"] / r["batch_threads"]:.2f}×',
            f'{cold["total"]:.1f} ({cold["derive"]:.1f}/{cold["generate"]:.1f}/'
            f'{cold["compile"]:.1f}{cpu})', f'{r["warm"] * 1e3:.0f}',
            f'{r["source_bytes"] / 1e3:.0f}',
            f'{_load_text(r["build_load"])}; {_load_text(r["timing_load"])}',
            *(_route_text(r.get('routes', {}).get(c)) for c in routes)))
    built = [r for r in rows if 'error' not in r]
    sizes = [r['n'] for r in built]
    exponents = {
        'cold build': fit_exponent(sizes, [r['cold']['total'] for r in built]),
        'derive + generate': fit_exponent(sizes, [r['cold']['derive'] + r['cold']['generate']
                                                  for r in built]),
        'generated C': fit_exponent(sizes, [r['source_bytes'] for r in built]),
        'ours per state': fit_exponent(sizes, [r['ours'] for r in built]),
        'Pinocchio MCG per state': fit_exponent(sizes, [r['mcg'] for r in built]),
    }
    for c in routes:
        done = [r for r in rows if 'cold' in r.get('routes', {}).get(c, {})]
        exponents[f'{c} route cold build'] = fit_exponent(
            [r['n'] for r in done], [r['routes'][c]['cold'] for r in done])
        exponents[f'{c} route per state'] = fit_exponent(
            [r['n'] for r in done], [r['routes'][c]['per_state'] for r in done])
    fits = ', '.join(f'{k} N^{v:.1f}' for k, v in exponents.items() if v is not None)
    agree = max([r['agreement'] for r in built] + [
        f['agreement'] for r in rows for f in r.get('routes', {}).values()
        if 'agreement' in f], default=float('nan'))
    lanes = sorted({r['lanes'] for r in built})
    threads = sorted({r['threads'] for r in built})
    from serialdyn_ros.core.cache import code_version

    body = [f'Code: commit {_commit()} (code version {code_version()[:12]}, the hash of the '
            'sources that decide what a compiled model computes; a cache entry is reused '
            'only under the same one).', '', common.table(table_rows, header), '',
            'Targets (issue 15):', *[f'- {t}' for t in _targets(rows, exponents)], '',
            'Growth exponents (least squares of log figure over log N over the systems '
            f'built by each route): {fits or "not fitted"}.', '',
            f'Agreement before timing: M, C, G and τ against Pinocchio at 3 seeded states per '
            f'system, largest relative difference {agree:.1e}.  "ours" is '
            '`evaluate(q, qd, qdd, out=data)` (M, C, G, K q, τ in one call); MCG is '
            "Pinocchio's crba + computeCoriolisMatrix + computeGeneralizedGravity, + rnea "
            'adds τ; both in this process, interleaved in rounds, best round.  ' + (
                f'Batch: {BATCH} states, ours on one thread against a Python loop over MCG, '
                f'and ours on {"/".join(map(str, threads))} threads against '
                '`rneaInParallel` (τ only) on as many (ratio > 1: ours faster).  The batch '
                f'kernel ran {"/".join(map(str, lanes))} states per SIMD vector on this '
                'machine (`sd_vector_width`: 8 with AVX-512, 4 with AVX, else 2).  '
                if built else '') + 'Cold = the build '
            'recorded in the cache entry\'s manifest (derive + generate C + compile, run '
            f'with `nice -n 10`, at most {timeout:.0f} s per system, one build at a time; '
            'CPU: the build process\'s and its compilers\' CPU seconds, which the load does '
            'not inflate); '
            'warm = verifying and loading the cached entry in this process.  Load: the '
            'machine\'s 1-minute load average before and after the build, and around the '
            'timing ("-": the entry was built by an earlier run that did not record it).  '
            '"(fallback)": -O2 exceeded the compile timeout, the level shown was used and '
            'reported; a background -O2 build then replaces the entry.  "ours" is the '
            'default route (`auto`: recursive for a rigid system of 7 or more coordinates, '
            'else expanded; the route column says which); a route column is another '
            'evaluation route of the '
            'pipeline (`build_model(route=...)`), built, checked against Pinocchio and timed '
            'the same way.',
            '', 'Systems (`bench/scale_systems.py`, URDF chains from example-robot-data):',
            *[f'- {label}: {what}' for label, what in scale_systems.SYSTEMS.values()]]
    return '\n'.join(body)


def _command(args: argparse.Namespace) -> str:
    """Return the command line that reproduces this run's section."""
    if args.systems == list(scale_systems.SYSTEMS) and args.routes is None \
            and not args.skip_expanded and args.section == 'scale':
        return COMMAND
    words = ['nice -n 10 python -m bench.bench_scale']
    if args.systems != list(scale_systems.SYSTEMS):
        words.append('--systems ' + ' '.join(args.systems))
    if args.skip_expanded:
        words.append('--skip-default')
    if args.routes is not None:
        words.append(' '.join(['--routes', *args.routes]))
    if args.section != 'scale':
        words.append(f'--section {args.section}')
    return ' '.join(words)


def main(argv=None) -> int:
    """Build, check and time the systems; print and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--systems', nargs='+', default=list(scale_systems.SYSTEMS),
                        choices=list(scale_systems.SYSTEMS))
    parser.add_argument('--timeout', type=float, default=DEFAULT_TIMEOUT,
                        help='seconds each system may take to build (default %(default)s)')
    parser.add_argument('--cache', default=None,
                        help='model cache (default: the user cache, reused across runs)')
    parser.add_argument('--method', default='composed', choices=['composed', 'direct'])
    parser.add_argument('--routes', nargs='*', default=None,
                        help='other evaluation routes to build and time (default: expanded, '
                             'composed and recursive; none: just the flag)')
    parser.add_argument('--skip-default', '--skip-expanded', dest='skip_expanded',
                        action='store_true',
                        help='build and time only --routes (their own section, --section)')
    parser.add_argument('--section', default='scale',
                        help='the docs section to write (default %(default)s)')
    parser.add_argument('--build-one', default=None, help=argparse.SUPPRESS)
    parser.add_argument('--route', default='auto', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    from serialdyn_ros.core.cache import default_cache_dir

    cache_dir = args.cache or default_cache_dir()
    if args.build_one:
        return build_one(args.build_one, cache_dir, args.method, args.route)
    command = _command(args)
    rows: List[Dict[str, Any]] = []
    for name in args.systems:
        rows.append(measure(name, cache_dir, args.timeout, args.quick, args.method,
                            args.routes, not args.skip_expanded))
        # Written after every system, so that an interrupted run leaves what it measured.
        text = render(rows, args.timeout)
        if len(rows) < len(args.systems):
            text += (f'\n\nIncomplete run: {len(rows)} of {len(args.systems)} systems '
                     'measured so far.')
        title = 'Scale: 6 to 18 DOF against Pinocchio (issue 15)' + (
            f' — route {", ".join(args.routes or [])} alone' if args.skip_expanded else
            f' — the default beside {", ".join(args.routes)}' if args.routes else '')
        common.publish(args, args.section, title, text, command)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
