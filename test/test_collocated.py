"""
Check the collocated computed-torque law (serialdyn_ros.core.collocated) and the delay margin.

Independent routes: the efforts of the law are checked by the forward dynamics of the model
(``M^-1 (B tau - h)``); the linearised growth rates of :mod:`serialdyn_ros.core.delay_margin`
against the modal energy of a nonlinear sampled loop (RK4 plant under a zero-order hold,
commands delayed in a queue, the law being :class:`ComputedTorque.step`, the node's update);
on a rigid system the law against the exact one.
"""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

import ros_helpers
from serialdyn_ros.core.control import ComputedTorque, reference_acceleration
from serialdyn_ros.core.delay_margin import delay_margin, growth_rate, linearise
from serialdyn_ros.core.simulate import Plant, static_modes
from serialdyn_ros.core.vibration import damping_indices, first_mode, modal_energy
from serialdyn_ros.ros.reference import SineReference

KP, KD = 400.0, 40.0
POSE = np.array([0.3, -0.5, 0.0, 0.0, 0.4, 0.2])


@pytest.fixture(scope='module')
def macro_micro():
    """Return the macro/micro model (RALF's two modes, SAM's two joints)."""
    return ros_helpers.numeric('case52')


@pytest.fixture(scope='module')
def loops(macro_micro):
    """Return the linearised loops of both laws holding POSE."""
    return {law: linearise(macro_micro, POSE, [KP], [KD], law)
            for law in ('exact', 'collocated')}


def _law(model, name):
    law = ComputedTorque(model, [KP], [KD])
    law.set_control_law(name)
    return law


def test_collocated_equals_exact_on_a_rigid_system():
    model = ros_helpers.numeric('case51')
    exact, collocated = _law(model, 'exact'), _law(model, 'collocated')
    rng = np.random.default_rng(11)
    for _ in range(20):
        q, qd = rng.uniform(-1, 1, model.size), rng.uniform(-1, 1, model.size)
        M, h = model.mass_matrix(q), model.generalized_forces(q, qd)
        a_r, qdd_d = rng.normal(size=model.size), rng.normal(size=model.size)
        assert_allclose(collocated.solver.solve(M, h, a_r, qdd_d).tau,
                        exact.solver.solve(M, h, a_r).tau, rtol=1e-10, atol=1e-9)


def test_collocated_efforts_give_the_small_arm_its_acceleration(macro_micro):
    """Forward dynamics of the efforts: the small arm gets a_m; the rest as returned."""
    model = macro_micro
    law = _law(model, 'collocated')
    _, micro, micro_in_r = damping_indices(model)
    B = model.input_matrix()
    rng = np.random.default_rng(12)
    for _ in range(20):
        q = static_modes(model, rng.uniform(-1, 1, model.size))
        qd = rng.uniform(-0.5, 0.5, model.size)
        M, h = model.mass_matrix(q), model.generalized_forces(q, qd)
        a_r = rng.normal(size=len(model.actuated))
        result = law.solver.solve(M, h, a_r, rng.normal(size=a_r.size),
                                  rng.normal(size=2))
        qdd = np.linalg.solve(M, B @ result.tau - h)
        assert_allclose(qdd, result.qdd, rtol=1e-9, atol=1e-9)
        assert_allclose(qdd[micro], a_r[micro_in_r], rtol=1e-9, atol=1e-9)


def test_bad_law_is_refused(macro_micro):
    with pytest.raises(ValueError, match='control_law must be one of exact, collocated'):
        _law(macro_micro, 'fast')


def test_linearised_margins(loops):
    """
    The exact law grows with any delay at 1 kHz; the collocated one is stable to >= 10 ms.

    Figures of the module docstrings (macro_micro holding POSE, kp 400, kd 40).
    """
    exact = loops['exact']
    rates = [growth_rate(exact, 1e-3, m)[0] for m in (0, 2, 5)]
    assert rates[0] > 0.0 and rates[1] > 3.0 * rates[0] and rates[2] > rates[1]
    assert delay_margin(exact, 1e-3) == -1.0
    for period in (1e-3, 2e-3):
        margin = delay_margin(loops['collocated'], period)
        assert 0.010 <= margin < 0.05
        assert growth_rate(loops['collocated'], period, int(round(margin / period)) + 1)[0] > 0


def _hold_loop(model, law, period, delay, duration, modal_velocity, joint_velocity=0.0):
    """Hold POSE with ``law.step`` every ``period``, efforts acting ``delay`` later."""
    free, micro, _ = damping_indices(model)
    q0 = static_modes(model, POSE)
    qd0 = np.zeros(model.size)
    qd0[free] = modal_velocity
    large = [i for i in law.actuated_index if i not in set(micro.tolist())]
    qd0[large] = joint_velocity
    plant = Plant(model, q0, qd0, max_step=5e-4)
    K = model.stiffness_matrix()
    r = law.actuated_index
    hold = (q0[r], np.zeros(r.size), np.zeros(r.size))
    tau0 = law.solver.solve(model.mass_matrix(q0), model.generalized_forces(q0, qd0),
                            reference_acceleration(q0[r], qd0[r], *hold, KP, KD)).tau
    plant.set_efforts(tau0)
    pending, energies = [], []
    for k in range(int(round(duration / period))):
        t = k * period
        ros_helpers.advance_delayed(plant, pending, t)
        q, qd = plant.q.copy(), plant.qd.copy()
        energies.append(modal_energy(model.mass_matrix(q), K, free, q, qd, q0))
        if not energies[-1] < 1e3 * max(energies[0], 1.0):
            break
        step = law.step(q, qd, t, lambda _t: hold)
        assert step.command is not None, step.reason
        pending.append((t + delay, step.command))
    return np.array(energies), plant


def _first_mode_velocity(model, scale):
    free, _, _ = damping_indices(model)
    q0 = static_modes(model, POSE)
    _, shapes = first_mode(model.mass_matrix(q0), model.stiffness_matrix(), free)
    return scale * shapes[:, 0] / np.max(np.abs(shapes[:, 0]))


def test_the_fix_a_delayed_loop_diverges_with_exact_and_settles_with_collocated(macro_micro,
                                                                                loops):
    """
    The cause of the free-running divergence, and its fix, in a nonlinear sampled loop.

    500 Hz, every command acting 8 ms after its state, the first macro mode ringing: under
    the exact law the modal energy grows at about twice the linearised rate (energy is
    quadratic); under the collocated law it decays, and the joints stay near the pose.
    """
    v0 = _first_mode_velocity(macro_micro, 0.05)
    period, delay, duration = 2e-3, 8e-3, 4.0
    rate = growth_rate(loops['exact'], period, int(round(delay / period)))[0]
    exact, _ = _hold_loop(macro_micro, _law(macro_micro, 'exact'), period, delay, duration, v0)
    assert rate > 1.0
    # the energy grows by at least half the linear prediction over the run (the run stops
    # at 1000x, which it reaches before the end)
    span = period * (exact.size - 1)
    assert exact[-1] > exact[0] * math.exp(rate * span)
    energies, plant = _hold_loop(macro_micro, _law(macro_micro, 'collocated'), period, delay,
                                 duration, v0)
    assert energies.size == int(round(duration / period))
    assert energies[-1] < 0.2 * energies[0]
    r = _law(macro_micro, 'collocated').actuated_index
    assert np.max(np.abs(plant.q[r] - POSE[r])) < 0.05


def _track(model, name, use_model, period, duration):
    law = _law(model, name)
    if not use_model:
        law._modal_model = None
    reference = SineReference(POSE[law.actuated_index], [0.3])

    def desired(t):
        p, v, a = reference.sample([t])
        return p[0], v[0], a[0]

    law.prediction_time = 0.5 * period
    plant = Plant(model, static_modes(model, POSE), np.zeros(model.size), max_step=5e-4)
    errors = []
    for k in range(int(round(duration / period))):
        t = k * period
        step = law.step(plant.q.copy(), plant.qd.copy(), t, desired)
        plant.set_efforts(step.command)
        plant.advance(period)
        errors.append(plant.q[law.actuated_index] - desired(t + period)[0])
    errors = np.array(errors[len(errors) // 2:])
    return np.sqrt(np.mean(errors ** 2, axis=0))


def test_modal_feedforward_restores_tracking(macro_micro):
    """
    The collocated law's feedforward (the modes' response to the reference) tracks.

    Lockstep at 500 Hz: without the modal model the large arm lags its reference by tens of
    mrad; with it the RMS error is a few mrad, within 5x of the exact law's.
    """
    exact = _track(macro_micro, 'exact', True, 2e-3, 6.0)
    without = _track(macro_micro, 'collocated', False, 2e-3, 6.0)
    with_model = _track(macro_micro, 'collocated', True, 2e-3, 6.0)
    assert np.max(with_model) < 0.5 * np.max(without)
    assert np.max(with_model) < 5.0 * np.max(exact) + 2e-3


def test_setting_the_same_law_keeps_the_modal_model(macro_micro):
    """The node re-applies every setting on a parameter change: the model's state stays."""
    law = _law(macro_micro, 'collocated')
    model = law._modal_model
    law.set_control_law('collocated')
    assert law._modal_model is model
    law.set_control_law('exact')
    assert law._modal_model is None and law.solver.collocated is None
    law.set_control_law('collocated')
    assert law._modal_model is not None and law.solver.collocated is not None
    law.use_model(macro_micro.with_values({}))
    assert law.control_law == 'collocated' and law.solver.collocated is not None


# -- swing damping -------------------------------------------------------------------------

def test_swing_damping_acts_on_the_inertia_the_joints_lack(macro_micro):
    """
    The term is -(M_aa - S_aa) c v_a on the large arm; the small arm stays exact.

    Independent routes: M_aa - S_aa = M_af M_ff^-1 M_fa from the blocks of M here, and the
    forward dynamics of the efforts for the small arm's acceleration.
    """
    model = macro_micro
    law = _law(model, 'collocated')
    solver = law.solver.collocated
    a, f = solver.a, solver.f
    _, micro, micro_in_r = damping_indices(model)
    B = model.input_matrix()
    rng = np.random.default_rng(21)
    for _ in range(10):
        q = static_modes(model, rng.uniform(-1, 1, model.size))
        qd = rng.uniform(-0.5, 0.5, model.size)
        M, h = model.mass_matrix(q), model.generalized_forces(q, qd)
        a_r, qdd_d = rng.normal(size=len(model.actuated)), rng.normal(size=len(model.actuated))
        swing = rng.normal(size=a.size)
        plain = law.solver.solve(M, h, a_r, qdd_d).tau
        damped = law.solver.solve(M, h, a_r, qdd_d, swing=swing).tau
        lacking = M[np.ix_(a, f)] @ np.linalg.solve(M[np.ix_(f, f)], M[np.ix_(f, a)])
        assert np.all(np.linalg.eigvalsh(lacking) > 0.0)
        assert_allclose(damped[solver.a_in_r], plain[solver.a_in_r] - lacking @ swing,
                        rtol=1e-10, atol=1e-9)
        qdd = np.linalg.solve(M, B @ damped - h)
        assert_allclose(qdd[micro], a_r[micro_in_r], rtol=1e-9, atol=1e-9)


def test_swing_filter_is_the_exact_second_order_low_pass():
    """
    Held input e from (y1, y2) = (v0, v0): y2(T) = e + (v0 - e)(1 + w T) exp(-w T).

    The analytic step response of two first-order stages at w, whatever the step sizes.
    """
    from serialdyn_ros.core.collocated import SwingDamping
    swing = SwingDamping(2.0, 10.0, 2)
    start = np.array([1.0, -2.0])
    assert_allclose(swing.update(start, 0.0), 2.0 * start)
    target = np.array([0.5, 3.0])
    steps = [1e-3, 4e-3, 2e-3, 0.05, 0.01]
    for dt in steps:
        out = swing.update(target, dt)
    total = sum(steps)
    expected = target + (start - target) * (1.0 + 10.0 * total) * math.exp(-10.0 * total)
    assert_allclose(out, 2.0 * expected, rtol=1e-12)
    swing.reset()
    assert_allclose(swing.update(target, 1e-3), 2.0 * target)
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match='must be finite and > 0'):
            SwingDamping(bad, 10.0, 1)


def test_swing_damping_needs_the_collocated_law_and_modes(macro_micro):
    law = _law(macro_micro, 'exact')
    with pytest.raises(ValueError, match='needs control_law collocated'):
        law.set_swing_damping(2.0, 10.0)
    law.set_control_law('collocated')
    law.set_swing_damping(2.0, 10.0)
    with pytest.raises(ValueError, match='needs control_law collocated'):
        law.set_control_law('exact')
    law.set_swing_damping(0.0, 10.0)
    law.set_control_law('exact')
    rigid = _law(ros_helpers.numeric('case51'), 'collocated')
    with pytest.raises(ValueError, match='needs modal coordinates'):
        rigid.set_swing_damping(2.0, 10.0)


def test_swing_damping_settles_a_delayed_free_running_swing(macro_micro):
    """
    The slow swing of the large arm on its collocated servo, and its damping.

    500 Hz, commands acting 8 ms after their state, the large arm's joints started
    moving (what a tip pulse leaves): without swing damping the joints are still off the
    pose by about half the start after 3 s (the swing, barely damped); with it (2/s below
    10 rad/s) they have returned within a tenth of that, and the modal energy has decayed.
    """
    period, delay, duration = 2e-3, 8e-3, 3.0
    free, micro, _ = damping_indices(macro_micro)

    def run(gain):
        law = _law(macro_micro, 'collocated')
        if gain:
            law.set_swing_damping(gain, 10.0)
        energies, plant = _hold_loop(macro_micro, law, period, delay, duration, 0.0,
                                     joint_velocity=0.02)
        r = law.actuated_index
        large = [i for i in r if i not in set(micro.tolist())]
        return energies, np.max(np.abs(plant.q[large] - POSE[large]))

    _, undamped = run(0.0)
    energies, damped = run(2.0)
    assert energies.size == int(round(duration / period))
    assert undamped > 5e-3
    assert damped < 0.1 * undamped
    assert energies[-1] < 0.05 * energies.max()


def _jittery_tracking(model, swing, duration=8.0, rate=500.0, delay=5e-3, jitter=5e-3):
    """Track a sum of sines, each command acting delay + Exp(jitter) after its state."""
    law = _law(model, 'collocated')
    if swing:
        law.set_swing_damping(swing, 10.0)
    law.prediction_time = 0.5 / rate
    r = law.actuated_index
    reference = SineReference(np.zeros(r.size), [0.3], 0.2, 2.0)

    def desired(t):
        p, v, a = reference.sample([t])
        return p[0], v[0], a[0]

    plant = Plant(model, static_modes(model, np.zeros(model.size)), np.zeros(model.size),
                  max_step=1e-3)
    plant.set_efforts(law.step(plant.q.copy(), plant.qd.copy(), 0.0, desired).command)
    rng = np.random.default_rng(3)
    period, pending, errors = 1.0 / rate, [], []
    for k in range(int(round(duration * rate))):
        t = k * period
        ros_helpers.advance_delayed(plant, pending, t)
        errors.append(plant.q[r] - desired(t)[0])
        if not np.max(np.abs(errors[-1])) < 1.0:
            break
        step = law.step(plant.q.copy(), plant.qd.copy(), t, desired)
        at = max(t + delay + rng.exponential(jitter), pending[-1][0] if pending else 0.0)
        pending.append((at, step.command))
    errors = np.array(errors)
    return errors, np.sqrt(np.mean(errors[errors.shape[0] // 4:] ** 2, axis=0))


def test_swing_damping_keeps_a_jittery_loop_stable(macro_micro):
    """
    500 Hz, every command acting 5 ms + Exp(5 ms) after its state, a sum of sines.

    With the swing damping the run stays bounded and tracks within 0.1 rad for 4 s.  With a
    first-order low-pass in the swing damping this loop diverged within 2 s (its lagged
    term reached the frequency where the delay limits the loop); without swing damping it
    is stable too (README: the large arm's RMS error halves with it over 24 s).
    """
    errors, _ = _jittery_tracking(macro_micro, 2.0, duration=4.0)
    assert errors.shape[0] == 2000
    assert np.max(np.abs(errors)) < 0.1
