"""
Check the plant integrator (serialdyn_ros.core.simulate).

Independent routes: with zero efforts the total energy from ``NumericModel.energies`` (a
separately compiled ``T + V_g + V_e``) must stay constant; a solution must match one with
a much finer step and show RK4's fourth-order convergence; the static deflection must zero
the modal rows of the generalized forces; holding the gravity torque keeps the plant still.
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest

import ros_helpers
from serialdyn_ros.core.simulate import (
    Plant, predict_state, rk4_step, simulate, static_modes, taylor_prediction)


@pytest.fixture(scope='module', params=('case51', 'case52'))
def model(request):
    """Return a compiled model of the rigid (5.1) and flexible (5.2) case studies."""
    return ros_helpers.numeric(request.param)


def _free(model):
    return ~np.any(model.input_matrix() != 0.0, axis=1)


def _state(model, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.5, 0.5, model.size)
    qd = rng.uniform(-0.5, 0.5, model.size)
    free = _free(model)
    q[free] *= 0.02
    qd[free] *= 0.1
    return q, qd


def test_energy_is_conserved_without_efforts(model):
    """
    T + V_g + V_e balances the damping loss to < 1e-6 of |T| + |V_g| + |V_e| over 1 s.

    Without damping (5.1) the energy is conserved; 5.2's structural damping removes
    int qd^T D qd dt, accumulated here with Simpson's rule on 1 ms substeps.
    """
    q0, qd0 = _state(model, 21)
    plant = Plant(model, q0, qd0, max_step=1e-3)
    energy0 = plant.energy()
    scale = sum(abs(e) for e in model.energies(q0, qd0)) + 1.0
    D = model.damping_matrix()
    lost = 0.0
    for _ in range(10):
        for _ in range(50):
            powers = []
            for _ in range(2):
                powers.append(plant.qd @ D @ plant.qd)
                plant.advance(0.001)
            powers.append(plant.qd @ D @ plant.qd)
            lost += 0.002 / 6.0 * (powers[0] + 4.0 * powers[1] + powers[2])
        assert abs(plant.energy() + lost - energy0) < 1e-6 * scale
    assert plant.time == pytest.approx(1.0)
    if np.any(D):
        assert lost > 1e-4 * scale


def test_matches_a_finer_step_with_fourth_order_convergence(model):
    """
    Halving the step shrinks the error (against an 8x finer run) by about 2^4.

    The reference's own error is about 8^-4 = 1/4096 of the 1 ms run's, 1/256 of the
    0.5 ms run's: it moves the ratio by under 1 % (a 16x finer run cost twice the time).
    """
    q0, qd0 = _state(model, 23)
    tau = np.random.default_rng(2).uniform(-1.0, 1.0, len(model.actuated))
    reference, _ = simulate(model, q0, qd0, 0.5, 1e-3 / 8, tau)
    errors = []
    for step in (1e-3, 5e-4):
        q, _ = simulate(model, q0, qd0, 0.5, step, tau)
        errors.append(np.max(np.abs(q - reference)))
    assert errors[0] < 1e-4
    assert 8.0 < errors[0] / errors[1] < 32.0


def test_rk4_step_on_a_linear_oscillator():
    """One RK4 step of x' = A x equals the degree-4 Taylor polynomial of exp(A h) x."""
    A = np.array([[0.0, 1.0], [-4.0, 0.0]])
    x = np.array([1.0, 0.5])
    h = 0.1
    expected = x.copy()
    term = x.copy()
    for k in range(1, 5):
        term = (A @ term) * h / k
        expected = expected + term
    assert_allclose(rk4_step(lambda y: A @ y, x, h), expected, rtol=1e-14)


def test_static_modes_zero_the_modal_forces(model):
    """At the static deflection the modal rows of K q + G vanish; joints stay put."""
    q0 = np.random.default_rng(4).uniform(-1.0, 1.0, model.size)
    q = static_modes(model, q0)
    free = _free(model)
    assert_allclose(q[~free], q0[~free])
    forces = model.generalized_forces(q, np.zeros(model.size))
    assert_allclose(forces[free], 0.0, atol=1e-9)


def test_holding_torque_keeps_the_plant_at_rest(model):
    """With tau = B_r^-1 (K q + G)_r at the static deflection nothing moves."""
    q = static_modes(model, np.random.default_rng(6).uniform(-1.0, 1.0, model.size))
    forces = model.generalized_forces(q, np.zeros(model.size))
    tau = np.linalg.lstsq(model.input_matrix(), forces, rcond=None)[0]
    plant = Plant(model, q, None, max_step=1e-3)
    plant.set_efforts(tau)
    plant.advance(0.5)
    assert_allclose(plant.q, q, atol=1e-9)
    assert_allclose(plant.qd, 0.0, atol=1e-9)


def test_bad_inputs_are_refused(model):
    """Wrong sizes, non-finite efforts and a non-positive step raise ValueError."""
    with pytest.raises(ValueError, match='max_step'):
        Plant(model, max_step=0.0)
    with pytest.raises(ValueError, match='q0 must have'):
        Plant(model, q0=[0.0])
    plant = Plant(model)
    with pytest.raises(ValueError, match='finite'):
        plant.set_efforts([float('nan')] * len(model.actuated))


def test_prediction_is_one_accurate_rk4_step(model):
    """predict_state has a fifth-order local error (against a fine run); h = 0 is identity."""
    q0, qd0 = _state(model, 31)
    tau = np.random.default_rng(8).uniform(-1.0, 1.0, len(model.actuated))
    errors = []
    for horizon in (4e-3, 2e-3):
        fine_q, _ = simulate(model, q0, qd0, horizon, horizon / 64, tau)
        q, _ = predict_state(model, q0, qd0, tau, horizon)
        errors.append(np.max(np.abs(q - fine_q)))
    assert errors[0] < 1e-6
    assert errors[0] / errors[1] > 16.0
    q, qd = predict_state(model, q0, qd0, tau, 0.0)
    assert_allclose(q, q0)
    assert_allclose(qd, qd0)


def test_taylor_prediction_is_third_order(model):
    """The second-order prediction converges at least as O(h^3) to a fine simulation."""
    q0, qd0 = _state(model, 33)
    tau = np.random.default_rng(9).uniform(-1.0, 1.0, len(model.actuated))
    qdd0 = model.forward_dynamics(q0, qd0, tau)
    errors = []
    for horizon in (4e-3, 2e-3):
        fine_q, fine_qd = simulate(model, q0, qd0, horizon, horizon / 64, tau)
        q, qd = taylor_prediction(q0, qd0, qdd0, horizon)
        errors.append(np.max(np.abs(q - fine_q)))
    assert errors[0] < 1e-4
    assert errors[0] / errors[1] > 6.0


def test_external_force_enters_like_an_input(model):
    """A generalized force equal to B tau moves the plant exactly as the efforts tau."""
    q0, qd0 = _state(model, 31)
    tau = np.random.default_rng(3).uniform(-1.0, 1.0, len(model.actuated))
    pushed = Plant(model, q0, qd0, max_step=1e-3)
    pushed.set_external_force(model.input_matrix() @ tau)
    pushed.advance(0.05)
    driven = Plant(model, q0, qd0, max_step=1e-3)
    driven.set_efforts(tau)
    driven.advance(0.05)
    assert_allclose(pushed.q, driven.q, rtol=1e-12, atol=1e-12)
    pushed.set_external_force(None)
    assert not np.any(pushed.external)


def test_predict_ahead_follows_the_plant(model):
    """Stepped Taylor prediction over 20 ms matches RK4 and converges as the step shrinks."""
    from serialdyn_ros.core.simulate import predict_ahead
    q0, qd0 = _state(model, 41)
    tau = np.random.default_rng(4).uniform(-1.0, 1.0, len(model.actuated))
    reference, _ = simulate(model, q0, qd0, 0.02, 1e-4, tau)

    def acceleration(q, qd):
        return model.forward_dynamics(q, qd, tau)

    errors = [np.max(np.abs(predict_ahead(q0, qd0, acceleration, 0.02, step)[0] - reference))
              for step in (0.004, 0.002)]
    assert errors[1] < 0.7 * errors[0]
    assert errors[1] < 1e-2
    same = predict_ahead(q0, qd0, acceleration, 0.0)
    assert same[0] is q0
