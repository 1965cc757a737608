"""
Regressor of the closed form: tau = Y(q, qd, qdd) pi + tau0, checked against the numeric model.

The forces the regressor reproduces come from ``NumericModel.generalized_forces`` (the
compiled terms, an independent route from the regressor's symbolic Taylor coefficients).
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest

from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.pipeline import symbolic_model
from serialdyn_ros.core.regressor import Regressor, RegressorError
import systems

TINY = """
name: tiny
gravity: [0, -g0, 0]
parameters: {g0: 9.81, ma: 1.0, mb: 0.5, a: 0.3, L1: 0.7, m2: 0.8, L2c: 0.2, I2z: 0.01}
large_arm:
  name: big
  joints:
    - name: j1
      type: revolute
      axis: [0, 0, 1]
      link: {name: l1, mass: ma + mb, com: [sin(a), 0, 0],
             inertia: {ixx: 0.01, iyy: 0.01, izz: 0.02}}
  tip: {xyz: [L1, 0, 0], rpy: [0, 0, 0]}
small_arm:
  name: small
  joints:
    - name: j2
      type: revolute
      axis: [0, 0, 1]
      link: {name: l2, mass: m2, com: [L2c, 0, 0], inertia: {ixx: 0.01, iyy: 0.01, izz: I2z}}
"""


@pytest.fixture(scope='module')
def case51():
    model = symbolic_model(systems.build('case51'))
    return model, compile_model(model, 'lambda')


@pytest.fixture(scope='module')
def tiny():
    model = symbolic_model(systems.from_text(TINY))
    return model, compile_model(model, 'lambda')


def test_regressor_times_parameters_is_the_generalized_forces(case51):
    model, numeric = case51
    regressor = Regressor(model, ['m6', 'L6c', 'I6z'])
    assert set(regressor.labels) >= {'m6', 'm6*L6c', 'm6*L6c**2', 'I6z'}
    # Other values than the defaults (a heavier payload, another g and L5): the regressor
    # takes every parameter but the chosen ones from the numeric model.
    plant = numeric.with_values({'m6': 3.75, 'L6c': 0.23, 'I6z': 0.05, 'L5': 0.55,
                                 'g0': 9.7})
    rng = np.random.default_rng(7)
    Q, QD, QDD = (rng.uniform(-2.0, 2.0, (12, numeric.size)) for _ in range(3))
    Y, tau0 = regressor.evaluate_batch(plant, Q, QD, QDD)
    pi = regressor.parameter_values(plant.values)
    for k in range(len(Q)):
        expected = plant.generalized_forces(Q[k], QD[k], QDD[k])
        assert_allclose(Y[k] @ pi + tau0[k], expected, rtol=1e-10, atol=1e-10)
    # tau0 is the forces without the chosen parameters: the model with them set to zero.
    empty = plant.with_values({'m6': 0.0, 'L6c': 0.0, 'I6z': 0.0})
    assert_allclose(tau0[0], empty.generalized_forces(Q[0], QD[0], QDD[0]), atol=1e-10)
    single_Y, single_tau0 = regressor.evaluate(plant, Q[3], QD[3], QDD[3])
    assert_allclose(single_Y, Y[3], atol=1e-12)
    assert_allclose(single_tau0, tau0[3], atol=1e-12)
    assert regressor.backend in ('llvm', 'lambda')


def test_parameters_that_only_appear_as_a_sum_are_one_base_parameter(tiny):
    model, numeric = tiny
    regressor = Regressor(model, ['ma', 'mb', 'm2', 'L2c', 'I2z'])
    base = regressor.base_parameters(numeric)
    assert base.rank == regressor.columns - 2
    assert 'ma + mb' in base.labels
    assert 'I2z + m2*L2c**2' in base.labels   # planar: only the inertia about the joint
    assert {regressor.labels[j] for j in base.dependent} == {'mb', 'm2*L2c**2'}
    assert base.zero == ()
    # The base parameters reproduce the forces as the full set does.
    pi = regressor.parameter_values(numeric.values)
    Q, QD, QDD = regressor.random_states(6, seed=3)
    Y, tau0 = regressor.evaluate_batch(numeric, Q, QD, QDD)
    base_Y = Y[:, :, list(base.columns)]
    assert_allclose(np.einsum('snp,p->sn', base_Y, base.values(pi)) + tau0,
                    np.einsum('snp,p->sn', Y, pi) + tau0, atol=1e-12)


def test_a_parameter_inside_a_sine_is_refused(tiny):
    model, _ = tiny
    with pytest.raises(RegressorError, match=r'not polynomial in a: it appears inside sin\(a\)'):
        Regressor(model, ['a'])


def test_unknown_and_absent_parameters_are_refused(tiny):
    model, _ = tiny
    with pytest.raises(RegressorError, match='unknown parameter'):
        Regressor(model, ['m7'])
    with pytest.raises(RegressorError, match='no parameters chosen'):
        Regressor(model, [' '])
