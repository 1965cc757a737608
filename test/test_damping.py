r"""
Check the damping matrix ``D`` (structural damping of modes, viscous joint friction).

Independent routes: ``D`` is recomputed here from the cantilever formula with numpy alone
(the root of :math:`\cos b \cosh b = -1` by bisection, :math:`\int\phi^2` and
:math:`\int\phi''^2` by the trapezoid rule): :math:`D_{kk} = 2\zeta\sqrt{K_{kk}M_{kk}}`,
:math:`M_{kk} = \rho A \ell\int_0^1\phi^2`, :math:`K_{kk} = EI/\ell^3\int_0^1\phi''^2`; the
power balance :math:`\dot E = \dot q^T(B\tau - D\dot q)` is integrated along RK4 motions;
``serialdyn eval`` is checked against the independent ``D``; the inverse dynamics must give
the reference accelerations through the damped forward dynamics.
"""

from contextlib import redirect_stdout
import io
import json

import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

import systems
from serialdyn_ros import cli
from serialdyn_ros.core.control import ComputedTorque
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.backends import available_backends
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.expressions import evaluate
from serialdyn_ros.core.pipeline import derive
from serialdyn_ros.core.printing import term_matrix
import test_dynamics_properties as properties


def cantilever_integrals(points: int = 200001):
    """Return (b, int phi^2, int phi''^2) of the first clamped-free mode, numpy only."""
    lo, hi = 1.5, 2.5
    f = lambda b: np.cos(b) * np.cosh(b) + 1.0  # noqa: E731
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(lo) * f(mid) > 0 else (lo, mid)
    b = 0.5 * (lo + hi)
    s = (np.cosh(b) + np.cos(b)) / (np.sinh(b) + np.sin(b))
    xi = np.linspace(0.0, 1.0, points)
    phi = np.cosh(b * xi) - np.cos(b * xi) - s * (np.sinh(b * xi) - np.sin(b * xi))
    ddphi = b * b * (np.cosh(b * xi) + np.cos(b * xi) - s * (np.sinh(b * xi) + np.sin(b * xi)))
    return b, np.trapezoid(phi ** 2, xi), np.trapezoid(ddphi ** 2, xi)


def independent_damping(doc) -> np.ndarray:
    """Return D of a one-mode-per-link macro/micro document, from the formula alone."""
    p = doc['parameters']
    system = system_from_document(doc)
    names = system.coordinate_names
    D = np.zeros((len(names), len(names)))
    _, mass_integral, stiffness_integral = cantilever_integrals()
    for k, joint in enumerate(doc['large_arm']['joints']):
        flexible = joint['link']['flexible']
        zeta = flexible.get('damping_ratio', 0.0)
        zeta = zeta[0] if isinstance(zeta, list) else zeta
        length, rho, ei = (p[flexible[key]] for key in
                           ('length', 'mass_per_length', 'flexural_rigidity'))
        mass = rho * length * mass_integral
        stiffness = ei / length ** 3 * stiffness_integral
        i = names.index(f'{joint["link"]["name"]}_mode1')
        D[i, i] = 2.0 * zeta * np.sqrt(stiffness * mass)
    for arm in ('large_arm', 'small_arm'):
        for joint in doc[arm]['joints']:
            b = joint.get('friction', {}).get('viscous', 0.0)
            D[names.index(joint['name']), names.index(joint['name'])] = b
    return D


@pytest.fixture(scope='module')
def damped():
    """Return (document, numeric model, symbolic model) of 5.2 with damping and friction."""
    doc = systems.case52_damped()
    backend = [b for b in available_backends() if b != 'c'][0]
    symbolic = derive(system_from_document(doc))
    return doc, compile_model(symbolic, backend=backend), symbolic


def test_the_config_has_structural_damping():
    """config/macro_micro.yaml damps both RALF modes at 0.5 % (a light metal beam)."""
    doc = systems.document('macro_micro')
    for joint in doc['large_arm']['joints']:
        assert joint['link']['flexible']['damping_ratio'] == 0.005
    D = independent_damping(doc)
    assert np.count_nonzero(D) == 2


def test_numeric_and_symbolic_damping_match_the_formula(damped):
    doc, model, symbolic_model = damped
    expected = independent_damping(doc)
    assert np.count_nonzero(expected) == 3
    assert_allclose(model.damping_matrix(), expected, rtol=1e-8, atol=0)
    symbolic = term_matrix(symbolic_model, 'D')
    values = {k: float(v) for k, v in doc['parameters'].items()}
    numeric = np.array([[evaluate(symbolic[i, j], values) for j in range(symbolic.cols)]
                        for i in range(symbolic.rows)])
    assert_allclose(numeric, expected, rtol=1e-8, atol=0)
    # parameter changes reach D (like K): doubling rhoA1 scales link 1's entry by sqrt(2)
    i = model.coordinates.index('ralf_link1_mode1')
    before = model.damping_matrix()[i, i]
    heavier = model.with_values({'rhoA1': 2 * doc['parameters']['rhoA1']})
    assert heavier.damping_matrix()[i, i] == pytest.approx(np.sqrt(2) * before, rel=1e-12)
    assert model.damping_matrix()[i, i] == before


def test_generalized_forces_include_damping(damped):
    _, model, _ = damped
    rng = np.random.default_rng(8)
    q = rng.uniform(-0.5, 0.5, model.size) * 0.1
    qd = rng.uniform(-1.0, 1.0, model.size)
    qdd = rng.uniform(-1.0, 1.0, model.size)
    M, G = model.mass_and_gravity(q)
    expected = (M @ qdd + model.coriolis_matrix(q, qd) @ qd + model.damping_matrix() @ qd
                + model.stiffness_matrix() @ q + G)
    assert_allclose(model.generalized_forces(q, qd, qdd), expected, rtol=1e-12, atol=1e-9)
    batch = model.evaluate_batch(np.array([q, q]), np.array([qd, qd]), np.array([qdd, qdd]))
    assert_allclose(batch.tau[1], expected, rtol=1e-12, atol=1e-9)
    assert_allclose(model.damping_forces(qd), model.damping_matrix() @ qd)


@pytest.mark.parametrize('torque', ['free', 'torque'])
def test_energy_balance_with_damping(damped, torque):
    """E(t) - E(0) = int qd^T (B tau - D qd) dt along RK4 motions, D from the formula."""
    doc, model, _ = damped
    rng = np.random.default_rng(16)
    q, qd = systems.random_state(model, rng, modal_scale=0.05, velocity_scale=0.5)
    tau = np.zeros(len(model.actuated))
    if torque == 'torque':
        tau = rng.normal(size=len(tau)) * 2.0
    D = independent_damping(doc)
    steps, balance, kinetic, undamped_balance = properties.simulate(
        model, q, qd, tau, duration=properties.DURATION, damping=D,
        with_undamped=True)
    drift = np.abs(balance).max() / kinetic.max()
    assert drift < properties.DRIFT, f'relative energy drift {drift:.3g} in {steps} steps'
    # without the dissipation term the books do not balance: the damping is really there
    assert np.abs(undamped_balance).max() / kinetic.max() > 1e3 * properties.DRIFT


def test_inverse_dynamics_accounts_for_damping(damped):
    """The computed torques give the reference accelerations through the damped plant."""
    _, model, _ = damped
    law = ComputedTorque(model, kp=[100.0], kd=[20.0])
    rng = np.random.default_rng(9)
    r = law.actuated_index
    for _ in range(3):
        q = rng.uniform(-0.5, 0.5, model.size) * 0.2
        qd = rng.uniform(-1.0, 1.0, model.size)
        q_d, qd_d, qdd_d = (rng.uniform(-1, 1, r.size) for _ in range(3))
        result = law.efforts(q, qd, q_d, qd_d, qdd_d)
        qdd = model.forward_dynamics(q, qd, result.tau)
        a_r = qdd_d + 20.0 * (qd_d - qd[r]) + 100.0 * (q_d - q[r])
        assert_allclose(qdd[r], a_r, rtol=1e-8, atol=1e-8)


def test_eval_reports_d_and_includes_it_in_the_forces(tmp_path):
    doc = systems.case52_damped()
    path = tmp_path / 'damped.yaml'
    path.write_text(yaml.safe_dump(doc))
    size = len(system_from_document(doc).coordinate_names)
    q = [f'{0.01 * (k + 1):g}' for k in range(size)]
    qd = [f'{0.5 - 0.1 * k:g}' for k in range(size)]
    out = io.StringIO()
    with redirect_stdout(out):
        code = cli.main(['eval', str(path), '--no-cache', '--q', *q, '--qd', *qd])
    assert code == 0
    result = json.loads(out.getvalue())
    D = np.array(result['D'])
    assert_allclose(D, independent_damping(doc), rtol=1e-8, atol=0)
    q = np.array(result['q']).reshape(-1)
    v = np.array(result['qd']).reshape(-1)
    expected = (np.array(result['C']) @ v + D @ v + np.array(result['K']) @ q
                + np.array(result['G']).reshape(-1))
    assert_allclose(np.array(result['generalized_forces']).reshape(-1), expected,
                    rtol=1e-10, atol=1e-10)
