"""
Recursive least squares of a payload, one joint state at a time (case 5.1).

The samples are the plant's own forces (``NumericModel.generalized_forces`` with a 50 %
heavier ``m6``) along a smooth trajectory; the estimator starts from the description's
values and must converge to the plant's.
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest

from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.pipeline import symbolic_model
from serialdyn_ros.core.recursive_identification import OnlineEstimator, RecursiveLeastSquares
from serialdyn_ros.core.regressor import Regressor
import systems
from test_identification import PLANT, trajectory


def test_online_estimator_converges_to_the_plant():
    model = symbolic_model(systems.build('case51'))
    numeric = compile_model(model, 'lambda')
    plant = numeric.with_values(PLANT)
    estimator = OnlineEstimator(Regressor(model, ['m6', 'L6c']), numeric, forgetting=0.999)
    times = 100.0 + np.arange(0.0, 3.0, 1e-3)
    q, qd, qdd = trajectory(times - 100.0, numeric.size)
    results = []
    for k, t in enumerate(times):
        tau = plant.generalized_forces(q[k], qd[k], qdd[k])
        results.append(estimator.add(t, q[k], qd[k], tau))
    assert results[:estimator.window - 1] == [None] * (estimator.window - 1)
    assert all(results[estimator.window - 1:])
    found, undetermined = estimator.parameters()
    assert undetermined == ()
    assert_allclose(found['m6'][0], PLANT['m6'], rtol=1e-4)
    assert_allclose(found['L6c'][0], PLANT['L6c'], rtol=1e-4)
    assert found['m6'][1] < 1e-3


def test_poorly_excited_samples_change_nothing():
    rls = RecursiveLeastSquares([1.0, 2.0], forgetting=0.9, excitation=1e-3)
    before = rls.P.copy()
    assert not rls.update(np.zeros((3, 2)), np.ones(3))
    assert not rls.update(np.full((3, 2), np.nan), np.ones(3))
    assert_allclose(rls.P, before)
    assert_allclose(rls.estimate, [1.0, 2.0])
    assert rls.skipped == 2
    rng = np.random.default_rng(1)
    truth = np.array([0.5, -1.5])
    for _ in range(200):
        W = rng.normal(size=(3, 2))
        assert rls.update(W, W @ truth)
    assert_allclose(rls.estimate, truth, atol=1e-8)
    with pytest.raises(ValueError, match='forgetting'):
        RecursiveLeastSquares([0.0], forgetting=1.5)


def test_online_estimator_reads_delayed_efforts_at_their_time():
    """Efforts of t - h/2 stamped t (sim_node in lockstep): effort_delay = h/2 removes the lag."""
    model = symbolic_model(systems.build('case51'))
    numeric = compile_model(model, 'lambda')
    plant = numeric.with_values(PLANT)
    regressor = Regressor(model, ['m6', 'L6c'])
    step = 1e-3
    times = np.arange(0.0, 1.5, step)
    q, qd, _ = trajectory(times, numeric.size, seed=5)
    earlier = trajectory(times - step / 2, numeric.size, seed=5)
    errors = {}
    for delay in (step / 2, 0.0):
        estimator = OnlineEstimator(regressor, numeric, forgetting=0.999, effort_delay=delay)
        for k, t in enumerate(times):
            estimator.add(t, q[k], qd[k], plant.generalized_forces(*(e[k] for e in earlier)))
        found, _ = estimator.parameters()
        errors[delay] = max(abs(found['m6'][0] / PLANT['m6'] - 1),
                            abs(found['L6c'][0] / PLANT['L6c'] - 1))
    assert errors[step / 2] < 1e-6, errors
    assert errors[0.0] > 100 * errors[step / 2], errors
    with pytest.raises(ValueError, match='effort_delay'):
        OnlineEstimator(regressor, numeric, effort_delay=-1.0)


def test_a_burst_of_outliers_is_skipped_and_a_lasting_change_followed():
    rng = np.random.default_rng(2)
    truth = np.array([0.5, -1.5])
    rls = RecursiveLeastSquares([0.0, 0.0], forgetting=0.99, outlier=10.0, max_outliers=20)

    def sample(value, noise=1e-3):
        W = rng.normal(size=(3, 2))
        return W, W @ value + noise * rng.normal(size=3)
    for _ in range(1500):                # the residual scale settles to the noise
        rls.update(*sample(truth))
    before = rls.estimate.copy()
    for _ in range(15):                 # a step the filter cannot follow: skipped
        W, y = sample(truth)
        assert not rls.update(W, y + 5.0)
    assert_allclose(rls.estimate, before)
    assert rls.rejected == 15
    assert rls.update(*sample(truth))
    changed = np.array([0.8, -1.0])     # a new payload: followed after max_outliers
    for _ in range(800):
        rls.update(*sample(changed))
    assert rls.rejected == 15 + 20
    assert_allclose(rls.estimate, changed, atol=1e-3)
    with pytest.raises(ValueError, match='outlier'):
        RecursiveLeastSquares([0.0], outlier=-1.0)
