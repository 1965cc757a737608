"""
Check the inertial vibration damping law (serialdyn_ros.core.vibration) in sampled loops.

Independent routes: the plant is :class:`serialdyn_ros.core.simulate.Plant` (RK4 of the full
model under a zero-order hold), the controller the exact inverse dynamics of
:mod:`serialdyn_ros.core.control` evaluated at sampled (and delayed) states, and the modal
energy is computed from the plant's state.  The tests show the diagnosis of the free-running
divergence: with a transport delay the exact inverse dynamics pumps energy into the macro
arm's first mode (its zero dynamics), and the damping law drains it again.
"""

import numpy as np
from numpy.testing import assert_allclose
import pytest

import ros_helpers
from serialdyn_ros.core.control import (
    actuated_indices, InverseDynamicsSolver, reference_acceleration)
from serialdyn_ros.core.simulate import Plant, static_modes, taylor_prediction
from serialdyn_ros.core.vibration import first_mode, InertialDamping, modal_energy

KP, KD = 400.0, 40.0
POSE = np.array([0.3, -0.5, 0.0, 0.0, 0.4, 0.2])


@pytest.fixture(scope='module')
def model():
    """Return the macro/micro model (RALF's two modes, SAM's two joints)."""
    return ros_helpers.numeric('case52')


def _indices(model):
    r = actuated_indices(model.coordinates, model.actuated)
    free = np.array([i for i in range(model.size) if i not in set(r.tolist())])
    micro = np.array([model.coordinates.index(n) for n in ('sam_joint1', 'sam_joint2')])
    return r, free, micro


def sampled_loop(model, damper, period, delay, duration, modal_velocity, prediction=None,
                 every=10):
    """
    Hold POSE with the computed-torque law sampled every ``period``, efforts acting
    ``delay`` after their sample; return the plant's modal energy every ``every`` samples.
    """
    r, free, micro = _indices(model)
    solver = InverseDynamicsSolver(model.size, r, model.input_matrix())
    q0 = static_modes(model, POSE)
    qd0 = np.zeros(model.size)
    qd0[free] = modal_velocity
    plant = Plant(model, q0, qd0, max_step=5e-4)
    K = model.stiffness_matrix()
    B = model.input_matrix()
    micro_in_r = np.array([list(r).index(i) for i in micro])
    horizon = 0.5 * period + delay if prediction is None else prediction
    # the efforts acting before the first sample: those holding the initial state
    applied = solver.solve(model.mass_matrix(q0), model.generalized_forces(q0, qd0),
                           np.zeros(r.size)).tau
    plant.set_efforts(applied)
    pending = []
    energies = []
    for k in range(int(round(duration / period))):
        t = k * period
        ros_helpers.advance_delayed(plant, pending, t)
        q, qd = plant.q.copy(), plant.qd.copy()
        M = model.mass_matrix(q)
        if k % every == 0:
            energies.append(modal_energy(M, K, free, q, qd, q0))
        h = model.generalized_forces(q, qd)
        if horizon > 0.0:
            qdd = np.linalg.solve(M, B @ applied - h)
            q, qd = taylor_prediction(q, qd, qdd, horizon)
            M = model.mass_matrix(q)
            h = model.generalized_forces(q, qd)
        q_d, qd_d, qdd_d = q0[r].copy(), np.zeros(r.size), np.zeros(r.size)
        if damper is not None:
            shift = damper.update(M, qd, period).shift
            q_d[micro_in_r] += shift[0]
            qd_d[micro_in_r] += shift[1]
            qdd_d[micro_in_r] += shift[2]
        a_r = reference_acceleration(q[r], qd[r], q_d, qd_d, qdd_d, KP, KD)
        tau = solver.solve(M, h, a_r).tau
        applied = tau
        pending.append((t + delay, tau))
    return np.array(energies)


def _first_mode_velocity(model, scale):
    _, free, _ = _indices(model)
    q0 = static_modes(model, POSE)
    _, shapes = first_mode(model.mass_matrix(q0), model.stiffness_matrix(), free)
    return scale * shapes[:, 0] / np.max(np.abs(shapes[:, 0]))


def test_full_rank_coupling_gives_the_modal_damping_force():
    """With a square invertible M_fm the modal force M_fm delta is diag(g M_kk) qd_f."""
    rng = np.random.default_rng(4)
    A = rng.normal(size=(4, 4))
    M = A @ A.T + 4.0 * np.eye(4)
    gains = np.array([1.5, 0.7])
    law = InertialDamping([0, 1], [2, 3], gains)
    qd = rng.normal(size=4)
    delta, saturated = law.correction(M, qd)
    assert not saturated
    assert_allclose(M[np.ix_([0, 1], [2, 3])] @ delta, gains * np.diag(M)[:2] * qd[:2],
                    rtol=1e-10)
    law = InertialDamping([0, 1], [2, 3], gains, max_acceleration=1e-3)
    small, saturated = law.correction(M, qd)
    assert saturated and np.max(np.abs(small)) == pytest.approx(1e-3)
    assert_allclose(small / np.linalg.norm(small), delta / np.linalg.norm(delta))


def test_rank_deficient_coupling_is_still_dissipative():
    """One micro joint for two modes: the power -qd_f^T M_fm delta is never positive."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        A = rng.normal(size=(3, 3))
        M = A @ A.T + 3.0 * np.eye(3)
        law = InertialDamping([0, 1], [2], rng.uniform(0.1, 3.0, 2))
        qd = rng.normal(size=3)
        delta, _ = law.correction(M, qd)
        assert -qd[:2] @ M[np.ix_([0, 1], [2])] @ delta <= 1e-12


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match='gains'):
        InertialDamping([0, 1], [2], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match='>= 0'):
        InertialDamping([0], [1], [-1.0])
    with pytest.raises(ValueError, match='max_offset'):
        InertialDamping([0], [1], [1.0], max_offset=0.0)
    with pytest.raises(ValueError, match='needs modal coordinates'):
        InertialDamping([], [1], [1.0])


def test_damping_law_reduces_modal_energy_monotonically(model):
    """
    Holding a pose, a ringing first mode loses energy from sample to sample (no delay).

    The measure 1/2 qd_f^T M_ff qd_f + 1/2 dq_f^T K_ff dq_f leaves out the coupling energy
    of the micro joints' small motion (terms O(qd_m qd_f^2)), hence the 1e-4 allowance.
    """
    law = InertialDamping(_indices(model)[1], _indices(model)[2], [2.0], recenter_rate=0.0)
    energy = sampled_loop(model, law, 1e-3, 0.0, 2.0, _first_mode_velocity(model, 0.05))
    assert energy[0] > 0.0
    assert np.all(np.diff(energy) <= 1e-4 * energy[0])
    assert energy[-1] < 0.5 * energy[0]


def test_delay_pumps_the_first_mode_and_the_damping_drains_it(model):
    """
    The diagnosis of the free-running divergence, in the core.

    The exact inverse dynamics sampled at 500 Hz with 2 ms of transport delay (and no
    prediction, as the free-running demo ran) makes the first macro mode grow; with the
    damping law the same loop drains it.
    """
    _, free, micro = _indices(model)
    v0 = _first_mode_velocity(model, 0.05)
    undamped = sampled_loop(model, None, 2e-3, 2e-3, 3.0, v0, prediction=0.0, every=50)
    assert undamped[-1] > 2.0 * undamped[0]
    law = InertialDamping(free, micro, [2.0])
    damped = sampled_loop(model, law, 2e-3, 2e-3, 3.0, v0, prediction=0.0, every=50)
    assert damped[-1] < 0.7 * damped[0]


def test_damping_wiring_helpers(model):
    """The large arm's modes are damped with the small arm's joints; the shift lands there."""
    from serialdyn_ros.core.vibration import damping_for, damping_indices, shifted_reference
    free, micro, micro_in_actuated = damping_indices(model)
    assert [model.coordinates[i] for i in free] == ['ralf_link1_mode1', 'ralf_link2_mode1']
    assert [model.coordinates[i] for i in micro] == ['sam_joint1', 'sam_joint2']
    assert [model.actuated[i] for i in micro_in_actuated] == ['sam_joint1', 'sam_joint2']
    assert damping_for(model, []) is None and damping_for(model, [0.0, 0.0]) is None
    law = damping_for(model, [2.0], max_offset=0.5)
    q = static_modes(model, POSE)
    qd = np.zeros(model.size)
    qd[free] = [0.1, -0.05]
    correction = law.update(model.mass_matrix(q), qd, 1e-3)
    desired = (np.zeros(4), np.zeros(4), np.zeros(4))
    q_d, qd_d, qdd_d = shifted_reference(desired, micro_in_actuated, correction)
    assert not np.any(q_d[[0, 1]]) and not np.any(qdd_d[[0, 1]])
    assert_allclose(qdd_d[micro_in_actuated], correction.shift[2])
    assert np.any(qdd_d[micro_in_actuated])


def test_control_step_with_damping_and_latency(model):
    """
    The node's control step: the damping shifts only the small arm's reference (nothing
    without modal motion), and latency compensation predicts over prediction_time + age.
    """
    from serialdyn_ros.core.control import ComputedTorque
    q = static_modes(model, POSE)
    qd = np.zeros(model.size)
    r, free, _ = _indices(model)

    def hold(t):
        return q[r].copy(), np.zeros(r.size), np.zeros(r.size)

    plain = ComputedTorque(model, [KP], [KD], prediction_time=5e-4)
    damped = ComputedTorque(model, [KP], [KD], prediction_time=5e-4)
    damped.set_vibration([2.0], 0.5, 50.0, 0.5)
    assert_allclose(damped.step(q, qd, 0.0, hold).command, plain.step(q, qd, 0.0, hold).command,
                    rtol=1e-12, atol=1e-9)
    qd[free] = [0.05, -0.02]
    a, b = plain.step(q, qd, 1e-3, hold), damped.step(q, qd, 1e-3, hold)
    assert np.max(np.abs(a.command - b.command)) > 1e-3
    late = ComputedTorque(model, [KP], [KD], prediction_time=5e-4)
    late.latency_compensation = True
    ahead = ComputedTorque(model, [KP], [KD], prediction_time=5e-4 + 4e-3)
    assert_allclose(late.step(q, qd, 1e-3, hold, age=4e-3).command,
                    ahead.step(q, qd, 1e-3, hold).command, rtol=1e-10, atol=1e-8)
    ignored = ComputedTorque(model, [KP], [KD], prediction_time=5e-4)
    fresh = ComputedTorque(model, [KP], [KD], prediction_time=5e-4)
    assert_allclose(ignored.step(q, qd, 1e-3, hold, age=4e-3).command,
                    fresh.step(q, qd, 1e-3, hold).command, rtol=1e-12, atol=1e-9)
