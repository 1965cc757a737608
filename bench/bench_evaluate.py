"""
Benchmark numeric evaluation against Pinocchio on the same rigid model (issue targets 1, 2).

Per state: ``NumericModel.evaluate(q, qd, qdd, out=data)`` (M, C, G, K q and the computed
torque in one kernel call) vs Pinocchio's ``crba + computeCoriolisMatrix +
computeGeneralizedGravity``.  Batch: ``evaluate_batch`` of S states vs a Python loop over
the same three Pinocchio calls (results copied into arrays).  Both models are checked to
agree before timing.

    python bench/bench_evaluate.py            # full run, updates docs/BENCHMARKS.md
    python bench/bench_evaluate.py --quick    # smoke test, prints the table only
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

if __package__ in (None, ''):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import common  # noqa: E402
from bench.pin_reference import pinocchio_model, terms as pin_terms  # noqa: E402

COMMAND = 'python bench/bench_evaluate.py'


def _pin_calls(pin, model, data):
    crba, coriolis, gravity = pin.crba, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity

    def one(q, qd):
        crba(model, data, q)
        coriolis(model, data, q, qd)
        gravity(model, data, q)
    return one


def run(quick: bool = False, systems=('case51', 'ur5')):
    """Return the table rows and a dict of the raw figures."""
    import pinocchio as pin

    from serialdyn_ros.core.pipeline import build_model

    calls, rounds, states = (300, 2, 500) if quick else (20000, 7, 10000)
    rows, figures = [], {}
    for name in systems:
        system, path = common.load(name)
        label = common.LABELS[name]
        pmodel, pdata = pinocchio_model(system)
        rng = np.random.default_rng(0)
        ours = {m: build_model(system, method=m, backend='c').model
                for m in ('composed', 'direct')}
        fallback = build_model(system, method='composed', backend='llvm').model
        n = ours['composed'].size
        q, qd, qdd = rng.uniform(-1.5, 1.5, n), rng.normal(size=n), rng.normal(size=n)
        M, C, G = pin_terms(pmodel, pdata, q, qd)
        for model in (*ours.values(), fallback):
            t = model.evaluate(q, qd, qdd)
            np.testing.assert_allclose(t.M, M, rtol=1e-8, atol=1e-9)
            np.testing.assert_allclose(t.C, C, rtol=1e-8, atol=1e-9)
            np.testing.assert_allclose(t.G, G, rtol=1e-8, atol=1e-9)
        pin_one = _pin_calls(pin, pmodel, pdata)
        out = {m: model.create_data() for m, model in ours.items()}
        composed, direct = ours['composed'], ours['direct']
        timers = [
            common.per_call(lambda: pin_one(q, qd), calls),
            common.per_call(lambda: composed.evaluate(q, qd, qdd, out=out['composed']), calls),
            common.per_call(lambda: direct.evaluate(q, qd, qdd, out=out['direct']), calls),
            common.per_call(lambda: composed.evaluate(q, qd, qdd), calls),
            common.per_call(lambda: (composed.mass_and_gravity(q), composed.coriolis_matrix(q, qd),
                                     composed.stiffness_forces(q)), calls),
            common.per_call(lambda: fallback.evaluate(q, qd, qdd), max(calls // 10, 10)),
        ]
        t_pin, t_comp, t_dir, t_alloc, t_three, t_llvm = common.best_of(rounds, *timers)
        figures[name] = {'pin': t_pin, 'composed': t_comp, 'direct': t_dir}
        ref = f'pin {common.fmt_time(t_pin)}'
        rows += [
            (f'{label}: one state, M C G Kq tau, `evaluate(out=)` (composed, c)',
             common.fmt_time(t_comp), ref, f'{t_comp / t_pin:.2f}',
             f'≤ 1: {common.status(t_comp <= t_pin)}'),
            (f'{label}: same, direct-route code', common.fmt_time(t_dir), ref,
             f'{t_dir / t_pin:.2f}', f'≤ 1: {common.status(t_dir <= t_pin)}'),
            (f'{label}: same, allocating `evaluate()`', common.fmt_time(t_alloc), ref,
             f'{t_alloc / t_pin:.2f}', 'context'),
            (f'{label}: `mass_and_gravity` + `coriolis_matrix` + `stiffness_forces`',
             common.fmt_time(t_three), ref, f'{t_three / t_pin:.2f}', 'context (3 calls)'),
            (f'{label}: one state, llvm fallback backend', common.fmt_time(t_llvm), ref,
             f'{t_llvm / t_pin:.2f}', 'context'),
        ]

        # Batch: S states.
        Q = rng.uniform(-1.5, 1.5, (states, n))
        QD = rng.normal(size=(states, n))
        QDD = rng.normal(size=(states, n))
        PM, PC, PG = np.empty((states, n, n)), np.empty((states, n, n)), np.empty((states, n))

        def pin_loop():
            crba, cor, grav = (pin.crba, pin.computeCoriolisMatrix,
                               pin.computeGeneralizedGravity)
            for k in range(states):
                PM[k] = crba(pmodel, pdata, Q[k])
                PC[k] = cor(pmodel, pdata, Q[k], QD[k])
                PG[k] = grav(pmodel, pdata, Q[k])

        batch = composed.evaluate_batch(Q, QD, QDD)
        pin_loop()
        np.testing.assert_allclose(batch.C, PC, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(batch.G, PG, rtol=1e-8, atol=1e-9)
        threads = os.cpu_count() or 1
        into = composed.new_batch_terms(states)
        composed.evaluate_batch(Q, QD, QDD, out=into)
        timers = [common.per_call(pin_loop, 1),
                  common.per_call(lambda: composed.evaluate_batch(Q, QD, QDD, out=into), 1),
                  common.per_call(lambda: composed.evaluate_batch(Q, QD, QDD, threads=0,
                                                                  out=into), 1),
                  common.per_call(lambda: direct.evaluate_batch(Q, QD, QDD, out=into), 1),
                  common.per_call(lambda: direct.evaluate_batch(Q, QD, QDD, threads=0,
                                                                out=into), 1),
                  common.per_call(lambda: composed.evaluate_batch(Q, QD, QDD), 1)]
        b_pin, b_one, b_all, d_one, d_all, b_alloc = (
            t / states for t in common.best_of(rounds, *timers))
        figures[name].update(batch_pin=b_pin, batch=b_one, batch_threads=b_all)
        ref = f'pin loop {common.fmt_time(b_pin)}/state'
        for what, t in (('composed, 1 thread', b_one),
                        (f'composed, {threads} threads', b_all),
                        ('direct-route code, 1 thread', d_one),
                        (f'direct-route code, {threads} threads', d_all),
                        ('composed, 1 thread, allocating the outputs', b_alloc)):
            rows.append((f'{label}: batch of {states}, {what}', f'{common.fmt_time(t)}/state',
                         ref, f'{b_pin / t:.1f}× faster',
                         f'≥ 10×: {common.status(b_pin / t >= 10)}'))
        figures[name]['path'] = str(path.relative_to(common.ROOT))
        figures[name]['lanes'] = composed.vector_width
    return rows, figures


def main(argv=None) -> int:
    """Run the benchmark, print the table and update the docs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    common.add_common_arguments(parser)
    parser.add_argument('--systems', nargs='+', default=['case51', 'ur5'],
                        choices=['case51', 'ur5'])
    args = parser.parse_args(argv)
    rows, figures = run(args.quick, tuple(args.systems))
    text = common.table(rows)
    print(text)
    notes = '\n'.join(f'- {common.LABELS[k]}: `{v["path"]}`' for k, v in figures.items())
    body = (f'{text}\n\nSystems:\n{notes}\n\nThe composed row is what `build_model` gives '
            'by default; "direct-route code" compiles the directly derived M (identical '
            'numbers, different expression trees).  Pinocchio returns views of its own '
            '`Data`; `evaluate(out=data)` likewise writes into a `Data` from '
            '`create_data()`, and the batch rows write into preallocated arrays (`out=`) '
            'as the Pinocchio loop does, except the row that says "allocating".  The '
            f'batch kernel evaluates {max(v["lanes"] for v in figures.values())} states at '
            'once (SIMD lanes).')
    common.publish(args, 'evaluate', 'Numeric evaluation vs Pinocchio (targets 1, 2)', body,
                   COMMAND)
    return 0


if __name__ == '__main__':
    sys.exit(main())
