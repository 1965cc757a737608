"""
Check every numeric backend against independent references.

References: the symbolic model itself (M, G, blocks and the symbolic Christoffel C of
``SystemModel.coriolis()``, evaluated by symengine's interpreted ``Lambdify``, so the dM
route of the backends is checked against the closed form), the other derivation route
(direct vs composed), and Pinocchio's recursive algorithms for the rigid case 5.1.
"""

from pathlib import Path
import threading
import weakref

import numpy as np
from numpy.testing import assert_allclose
import pytest
import symengine as se

from serialdyn_ros.core import codegen, compiler
from serialdyn_ros.core.backends import available_backends, c
from serialdyn_ros.core.description import load_system, system_from_document
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.model_info import parameter_symbols
from serialdyn_ros.core.terms import Data
from serialdyn_ros.core.pipeline import derive
from serialdyn_ros.core.symbolic import flatten

ROOT = Path(__file__).resolve().parent.parent
RTOL, ATOL = 1e-10, 1e-10

# A small flexible system: a polynomial mode with a symbolic coefficient (so the beam
# constants are expressions of the parameters) and tip rotation, plus a 2-joint small arm.
FLEXIBLE = {
    'name': 'small_flexible',
    'gravity': [0, '-g0', 0],
    'parameters': {'g0': 9.81, 'len1': 1.2, 'rho': 2.0, 'ei': 300.0, 'cc': 0.7,
                   'ms': 1.5, 'mt': 0.8, 'ls': 0.3},
    'large_arm': {'name': 'big', 'joints': [{
        'name': 'j1', 'type': 'revolute', 'axis': [0, 0, 1],
        'link': {'name': 'beam', 'flexible': {
            'length': 'len1', 'mass_per_length': 'rho', 'flexural_rigidity': 'ei',
            'bending': 'y', 'modes': 1, 'shape': {'polynomial': [[1, 'cc']]},
            'tip_rotation': True}}}]},
    'small_arm': {'name': 'tiny', 'joints': [
        {'name': 'j2', 'type': 'revolute', 'axis': [0, 0, 1],
         'link': {'name': 's1', 'mass': 'ms', 'com': ['ls/2', 0, 0],
                  'inertia': {'izz': 'ms*ls**2/12', 'iyy': 'ms*ls**2/12'}}},
        {'name': 'j3', 'type': 'revolute', 'axis': [0, 1, 0],
         'origin': {'xyz': ['ls', 0, 0], 'rpy': [0.3, 0, 0]},
         'link': {'name': 's2', 'mass': 'mt', 'com': [0.1, 0.02, 0],
                  'inertia': {'ixx': 0.01, 'iyy': 0.02, 'izz': 0.015, 'ixy': 0.001}}}]},
}


@pytest.fixture(scope='module')
def case51():
    """Return the composed model of case 5.1."""
    return derive(load_system(str(ROOT / 'config' / 'mobile_manipulator.yaml')), 'composed')


@pytest.fixture(scope='module')
def flexible():
    """Return the composed model of the small flexible system."""
    return derive(system_from_document(FLEXIBLE), 'composed')


class Reference:
    """Evaluate the symbolic model's own expressions (lambda backend, symbolic C)."""

    def __init__(self, model, p):
        """Lambdify M, G, C (Christoffel, symbolic), K, the potential and the blocks."""
        params, _ = parameter_symbols(model)
        q, qd = list(model.q), list(model.qd)
        self.n = model.size
        self.p = p
        self.f_q = se.Lambdify(q + params, flatten(model.M) + flatten(model.G)
                               + [model.gravity_potential], backend='lambda')
        self.f_c = se.Lambdify(q + qd + params, flatten(model.coriolis()), backend='lambda')
        self.K = np.asarray(se.Lambdify(params, flatten(model.K), backend='lambda')(p),
                            dtype=float).reshape(self.n, self.n)
        self.blocks = {k: (v.rows, v.cols, se.Lambdify(q + params, flatten(v), backend='lambda'))
                       for k, v in model.blocks.items()}

    def terms(self, q, qd):
        """Return M, C, G, V_g."""
        n = self.n
        out = np.asarray(self.f_q(np.concatenate([q, self.p])), dtype=float).ravel()
        C = np.asarray(self.f_c(np.concatenate([q, qd, self.p])), dtype=float).reshape(n, n)
        return out[:n * n].reshape(n, n), C, out[n * n:n * n + n], out[-1]


def _states(n, count, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, (count, n)), rng.normal(size=(count, n)), \
        rng.normal(size=(count, n))


_COMPILED = {}


def _compiled(model, backend='auto'):
    """
    Return ``compile_model(model, backend=backend)``, compiled once in this module.

    The numeric models are immutable (test_the_model_is_immutable_and_derives_nothing), so
    the tests that only evaluate share one per symbolic model and backend; the tests of
    compiling itself (composed = direct, the fallback without a compiler) compile their own.
    """
    key = (id(model), backend)
    if key not in _COMPILED:
        _COMPILED[key] = (model, compile_model(model, backend=backend))
    return _COMPILED[key][1]


def _check_against_reference(model, backend, seed):
    numeric = _compiled(model, backend)
    assert numeric.backend == backend
    ref = Reference(model, numeric.parameter_vector)
    Q, QD, QDD = _states(model.size, 4, seed)
    for q, qd, qdd in zip(Q, QD, QDD):
        M, C, G, vg = ref.terms(q, qd)
        t = numeric.evaluate(q, qd, qdd)
        assert_allclose(t.M, M, rtol=RTOL, atol=ATOL)
        assert_allclose(t.C, C, rtol=RTOL, atol=ATOL)
        assert_allclose(t.G, G, rtol=RTOL, atol=ATOL)
        assert_allclose(t.stiffness_forces, ref.K @ q, rtol=RTOL, atol=ATOL)
        assert_allclose(t.tau, M @ qdd + C @ qd + ref.K @ q + G, rtol=RTOL, atol=ATOL)
        assert_allclose(numeric.mass_matrix(q), M, rtol=RTOL, atol=ATOL)
        assert_allclose(numeric.gravity_vector(q), G, rtol=RTOL, atol=ATOL)
        assert_allclose(numeric.coriolis_matrix(q, qd), C, rtol=RTOL, atol=ATOL)
        assert_allclose(numeric.generalized_forces(q, qd), C @ qd + ref.K @ q + G,
                        rtol=RTOL, atol=ATOL)
        kinetic, potential, elastic = numeric.energies(q, qd)
        assert_allclose([kinetic, potential, elastic],
                        [0.5 * qd @ M @ qd, vg, 0.5 * q @ ref.K @ q], rtol=RTOL, atol=ATOL)
        blocks = numeric.blocks(q)
        for name, (rows, cols, f) in ref.blocks.items():
            expected = np.asarray(f(np.concatenate([q, numeric.parameter_vector])), dtype=float)
            assert_allclose(blocks[name], expected.reshape(rows, cols), rtol=RTOL, atol=ATOL)
    # The skew-symmetry of Mdot - 2C (the Christoffel form's defining property).
    q, qd = Q[0], QD[0]
    eps = 1e-6
    Mdot = (numeric.mass_matrix(q + eps * qd) - numeric.mass_matrix(q - eps * qd)) / (2 * eps)
    S = Mdot - 2 * numeric.coriolis_matrix(q, qd)
    assert_allclose(S, -S.T, atol=1e-6)
    return numeric


@pytest.mark.parametrize('backend', available_backends())
def test_case51_backend_matches_symbolic_model(case51, backend):
    _check_against_reference(case51, backend, seed=1)


@pytest.mark.parametrize('backend', available_backends())
def test_flexible_backend_matches_symbolic_model(flexible, backend):
    numeric = _check_against_reference(flexible, backend, seed=2)
    assert np.any(numeric.stiffness_matrix() != 0)


@pytest.mark.parametrize('backend', available_backends())
def test_batch_equals_single_states(flexible, backend):
    numeric = _compiled(flexible, backend)
    Q, QD, QDD = _states(flexible.size, 300, seed=3)
    for threads in (1, 2):
        batch = numeric.evaluate_batch(Q, QD, QDD, threads=threads)
        for k in (0, 17, 299):
            one = numeric.evaluate(Q[k], QD[k], QDD[k])
            for name in ('M', 'C', 'G', 'stiffness_forces', 'tau'):
                assert_allclose(getattr(batch, name)[k], getattr(one, name), rtol=1e-11,
                                atol=1e-12)
    assert_allclose(numeric.mass_matrix_batch(Q)[5], numeric.mass_matrix(Q[5]), rtol=1e-12)
    assert_allclose(numeric.gravity_batch(Q)[6], numeric.gravity_vector(Q[6]), rtol=1e-12)
    assert_allclose(numeric.coriolis_batch(Q, QD)[7], numeric.coriolis_matrix(Q[7], QD[7]),
                    rtol=1e-11, atol=1e-12)
    with pytest.raises(ValueError, match='QD must have the shape'):
        numeric.evaluate_batch(Q, QD[:5])


def test_composed_and_direct_compile_to_the_same_numbers():
    system = load_system(str(ROOT / 'config' / 'mobile_manipulator.yaml'))
    composed = compile_model(derive(system, 'composed'))
    direct = compile_model(derive(system, 'direct'))
    Q, QD, QDD = _states(composed.size, 50, seed=4)
    a = composed.evaluate_batch(Q, QD, QDD)
    b = direct.evaluate_batch(Q, QD, QDD)
    for name in ('M', 'C', 'G', 'tau'):
        assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-10, atol=1e-10)


def test_case51_matches_pinocchio(case51):
    pytest.importorskip('pinocchio')
    from bench.pin_reference import pinocchio_model, terms

    numeric = _compiled(case51)
    model, data = pinocchio_model(case51.system)
    Q, QD, _ = _states(numeric.size, 5, seed=5)
    for q, qd in zip(Q, QD):
        M, C, G = terms(model, data, q, qd)
        t = numeric.evaluate(q, qd)
        assert_allclose(t.M, M, rtol=1e-9, atol=1e-10)
        assert_allclose(t.C @ qd, C @ qd, rtol=1e-9, atol=1e-10)
        assert_allclose(t.G, G, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize('backend', available_backends())
def test_parameters_and_gravity_change_without_rederiving(flexible, backend):
    numeric = _compiled(flexible, backend)
    reference = _compiled(flexible, 'lambda')
    q, qd, _ = _states(numeric.size, 1, seed=6)
    before = numeric.evaluate(q[0], qd[0]).buffer.copy()
    original = numeric
    numeric, reference = (model.with_values({'cc': -0.4, 'ms': 2.5, 'ei': 120.0},
                                            gravity=[0.5, -3.0, 1.0])
                          for model in (numeric, reference))
    assert numeric.kernels is original.kernels          # shared, not recompiled
    assert_allclose(original.evaluate(q[0], qd[0]).buffer, before, rtol=0, atol=0)
    assert original.values['ms'] == 1.5 and numeric.values['ms'] == 2.5
    assert_allclose(numeric.gravity, [0.5, -3.0, 1.0])
    # The gravity override is kept by a later with_values without gravity.
    assert_allclose(numeric.with_values({'ms': 2.0}).gravity, [0.5, -3.0, 1.0])
    assert_allclose(numeric.evaluate(q[0], qd[0]).buffer, reference.evaluate(q[0], qd[0]).buffer,
                    rtol=1e-11, atol=1e-11)
    assert_allclose(numeric.stiffness_matrix(), reference.stiffness_matrix(), rtol=1e-12)
    with pytest.raises(KeyError, match='unknown parameter'):
        numeric.with_values({'nope': 1.0})
    with pytest.raises(ValueError, match='finite'):
        numeric.with_values({'ms': float('nan')})
    with pytest.raises(ValueError, match='finite'):
        numeric.with_values({}, gravity=[0.0, float('inf'), 0.0])


def test_out_buffer_is_reused_and_inputs_are_checked(case51):
    numeric = _compiled(case51)
    out = numeric.create_data()
    q, qd, qdd = _states(numeric.size, 1, seed=7)
    result = numeric.evaluate(q[0], qd[0], qdd[0], out=out)
    assert result is out
    assert_allclose(out.M, numeric.mass_matrix(q[0]), rtol=1e-13, atol=1e-13)
    copy = out.copy()
    numeric.evaluate(q[0] * 0.5, qd[0], out=out)
    assert not np.allclose(copy.M, out.M)
    with pytest.raises(ValueError, match='q must have 6 values'):
        numeric.evaluate([1.0, 2.0], qd[0])
    with pytest.raises(ValueError, match='qdd must have 6 values'):
        numeric.evaluate(q[0], qd[0], np.zeros(7))
    with pytest.raises(ValueError, match='out must be'):
        numeric.evaluate(q[0], qd[0], out=Data(3))
    assert_allclose(numeric.evaluate(list(q[0]), tuple(qd[0])).buffer,
                    numeric.evaluate(q[0], qd[0]).buffer, rtol=0, atol=0)


def test_generated_source_names_no_user_symbol(case51):
    params, constants = parameter_symbols(case51)
    source = codegen.generate(case51, params, constants)
    for name in ('m5', 'L5c', 'base_yaw', 'shoulder_pitch', 'g0', 'gravity_z'):
        assert name not in source.text
    assert 'sd_terms_batch' in source.text


def test_printer_refuses_what_it_does_not_know():
    x = se.Symbol('x')
    printer = codegen.Printer({x: 'q[0]'})
    text = printer(x ** 2 + se.sin(x) / 2 - x ** -3)
    for piece in ('(q[0]*q[0])', '0.5*sin(q[0])', '/((q[0]*q[0]*q[0]))'):
        assert piece in text
    with pytest.raises(codegen.CodegenError, match='tan'):
        printer(se.tan(x))
    with pytest.raises(codegen.CodegenError, match='unbound symbol'):
        printer(se.Symbol('y') + x)


def test_without_a_compiler_the_model_falls_back(case51, monkeypatch):
    monkeypatch.setattr(compiler, 'find_compiler', lambda: None)
    monkeypatch.setattr(c, '_compiled', weakref.WeakValueDictionary())
    numeric = compile_model(case51, backend='c')
    assert numeric.backend in ('llvm', 'lambda')
    reference = compile_model(case51, backend='lambda')
    q, qd, _ = _states(numeric.size, 1, seed=8)
    assert_allclose(numeric.evaluate(q[0], qd[0]).buffer, reference.evaluate(q[0], qd[0]).buffer,
                    rtol=1e-11, atol=1e-11)


def test_a_present_compiler_gives_the_c_backend():
    if compiler.find_compiler() is None:
        pytest.skip('no C compiler here')
    assert available_backends()[0] == 'c'


def test_the_model_is_immutable_and_derives_nothing(case51):
    numeric = _compiled(case51)
    with pytest.raises(AttributeError, match='immutable'):
        numeric.size = 3
    with pytest.raises(AttributeError, match='immutable'):
        numeric.values = {}
    with pytest.raises(TypeError):
        numeric.values['m5'] = 3.0
    with pytest.raises(ValueError):
        numeric.gravity[0] = 1.0
    numeric.parameter_vector[:] = 0.0            # a copy as well
    assert np.any(numeric.parameter_vector != 0.0)
    numeric.stiffness_matrix()[:] = 7.0          # a copy: the model's K is unchanged
    assert not np.any(numeric.stiffness_matrix() == 7.0)
    assert not hasattr(numeric, 'model')        # the symbolic model only through pipeline
    assert not hasattr(numeric, 'set_values')


@pytest.mark.parametrize('backend', available_backends())
def test_threads_with_their_own_data_agree_with_one_thread(case51, backend):
    """Two threads, each with its own Data (and one sharing convenience calls): exact."""
    numeric = _compiled(case51, backend)
    Q, QD, QDD = _states(numeric.size, 200, seed=9)
    expected = [numeric.evaluate(q, qd, qdd).buffer.copy() for q, qd, qdd in zip(Q, QD, QDD)]
    masses = [numeric.mass_matrix(q) for q in Q]
    failures = []

    def work(offset: int) -> None:
        data = numeric.create_data()
        for _ in range(5):
            for k in range(offset, len(Q), 2):
                numeric.evaluate(Q[k], QD[k], QDD[k], out=data)
                if not np.array_equal(data.buffer, expected[k]):
                    failures.append(('evaluate', k))
                if not np.array_equal(numeric.mass_matrix(Q[k]), masses[k]):
                    failures.append(('mass_matrix', k))

    threads = [threading.Thread(target=work, args=(k,)) for k in (0, 1)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not failures, failures[:5]
