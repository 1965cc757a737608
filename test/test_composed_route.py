r"""
Check the composed-at-evaluation route (issue #15.1) against independent routes.

The ``composed`` route compiles each arm's own terms and assembles the coupling blocks and
their Christoffel terms numerically (:mod:`serialdyn_ros.core.compose_numeric`); the
``expanded`` route compiles the closed form of every entry of the whole chain.  Here, on
seeded random states:

- composed = expanded (the closed form evaluated by the ``lambda`` backend, an independent
  evaluator) for M, C, G, K q, tau, the blocks, the energies, to 1e-12 relative to the
  largest entry, on every embedded configuration (the flexible macro_micro with its
  rotating beam tips, the URDF-based mobile UR5);
- composed = Pinocchio (crba, computeCoriolisMatrix, computeGeneralizedGravity) on a UR10
  carrying a UR5 (12 DOF, URDFs from example-robot-data);
- M symmetric positive definite, :math:`\dot M = C + C^T` (:math:`\dot M - 2C` skew) with
  :math:`\dot M` from central differences of M along :math:`\dot q`;
- the batch (SIMD) kernel equals the per-state one;
- ``route='measured'`` measures both and reports its choice, a hit reports the same choice,
  and a route that cannot be used is refused with a reason.
"""

import os
import sys

import numpy as np
import pytest

from serialdyn_ros.core.compose import compose
from serialdyn_ros.core.description import load_system
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.pipeline import build_model
from systems import assert_same

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = ('mobile_manipulator', 'macro_micro', 'mobile_ur5')
# built at -O0 (the -O2 library of the others is what build_model hands out)
O0_CONFIGS = ('mobile_ur5',)
TOLERANCE = 1e-12
STATES = 8


@pytest.fixture(scope='module')
def c_backend():
    """Skip unless the C backend is available (the composed route is C only)."""
    from serialdyn_ros.core.backends import available_backends
    if 'c' not in available_backends():
        pytest.skip('no C compiler: the composed route needs the c backend')


def _config(name):
    return load_system(os.path.join(REPO, 'config', f'{name}.yaml'))


@pytest.fixture(scope='module', params=CONFIGS)
def routes(request, c_backend):
    """Return (system, composed-route model, expanded closed form by the lambda backend)."""
    system = _config(request.param)
    if request.param in O0_CONFIGS:
        return system, _composed_at_O0(system), compile_model(compose(system), backend='lambda')
    built = build_model(system, backend='c', route='composed')
    assert built.report.route == 'composed', built.report.route_note
    return system, built.model, compile_model(compose(system), backend='lambda')


def _composed_at_O0(system):
    """Return the composed route's model compiled at -O0 (where only the numbers matter)."""
    from serialdyn_ros.core.backends.composed import build_composed_kernels
    from serialdyn_ros.core.clamped_mass import tip_loads
    from serialdyn_ros.core.evaluate import NumericModel
    from serialdyn_ros.core.pipeline import arm_model, symbolic_model
    loads = tip_loads(system)
    build = build_composed_kernels(symbolic_model(system), arm_model(system.large_arm, loads),
                                   arm_model(system.small_arm, loads), levels=('-O0',))
    return NumericModel(build.kernels, build.info, system)


def _states(model, seed, count=STATES):
    rng = np.random.default_rng(seed)
    modal = set(model.system.large_arm.modal_names + model.system.small_arm.modal_names)
    scale = np.array([0.05 if c in modal else 1.0 for c in model.coordinates])
    for _ in range(count):
        yield (scale * rng.normal(size=model.size), scale * rng.normal(size=model.size),
               scale * rng.normal(size=model.size))


def test_composed_equals_expanded(routes):
    """Every term of the composed route equals the expanded closed form to 1e-12."""
    system, composed, expanded = routes
    for q, qd, qdd in _states(composed, 1):
        a, b = composed.evaluate(q, qd, qdd), expanded.evaluate(q, qd, qdd)
        for term in ('M', 'C', 'G', 'stiffness_forces', 'tau'):
            assert_same(getattr(a, term), getattr(b, term), TOLERANCE,
                        f'{system.name} {term}')
        blocks_a, blocks_b = composed.blocks(q), expanded.blocks(q)
        for name in ('M_L', 'M_LS', 'M_cp', 'M_S'):
            assert_same(blocks_a[name], blocks_b[name], TOLERANCE, f'{system.name} {name}')
        assert_same(composed.energies(q, qd), expanded.energies(q, qd), TOLERANCE,
                    f'{system.name} energies')
        M, G = composed.mass_and_gravity(q)
        assert_same(M, b.M, TOLERANCE, 'mass_gravity M')
        assert_same(G, b.G, TOLERANCE, 'mass_gravity G')
    assert_same(composed.stiffness_matrix(), expanded.stiffness_matrix(), TOLERANCE, 'K')
    assert_same(composed.input_matrix(), expanded.input_matrix(), TOLERANCE, 'B')


def test_composed_mass_matrix_and_skew(routes):
    """M is symmetric positive definite and Mdot = C + C^T (Mdot - 2C skew)."""
    _, composed, _ = routes
    h = 1e-6
    for q, qd, _ in _states(composed, 2, 4):
        M = composed.mass_matrix(q)
        assert np.array_equal(M, M.T)
        assert np.min(np.linalg.eigvalsh(M)) > 0
        M_dot = (composed.mass_matrix(q + h * qd) - composed.mass_matrix(q - h * qd)) / (2 * h)
        C = composed.coriolis_matrix(q, qd)
        assert_same(C + C.T, M_dot, 1e-6, 'Mdot = C + C^T')


def test_composed_batch_equals_per_state(routes):
    """The batch kernel (SIMD lanes and the scalar tail) gives the per-state terms."""
    _, composed, _ = routes
    states = list(_states(composed, 3, 11))
    Q, QD, QDD = (np.array([s[k] for s in states]) for k in range(3))
    batch = composed.evaluate_batch(Q, QD, QDD)
    for k, (q, qd, qdd) in enumerate(states):
        one = composed.evaluate(q, qd, qdd)
        assert_same(batch.M[k], one.M, 1e-13, 'batch M')
        assert_same(batch.C[k], one.C, 1e-13, 'batch C')
        assert_same(batch.tau[k], one.tau, 1e-13, 'batch tau')


def test_measured_route_measures_and_reports(tmp_path, c_backend):
    """route='measured' builds both, keeps one and says why; a cache hit says the same."""
    system = _config('mobile_manipulator')
    built = build_model(system, cache_dir=str(tmp_path), route='measured')
    report = built.report
    assert report.cache_status == 'stored', report.cache_note
    assert report.route in ('composed', 'expanded')
    assert 'us per state' in report.route_note and 'measured at build time' in report.route_note
    assert report.to_json()['route'] == report.route
    hit = build_model(system, cache_dir=str(tmp_path), route='measured').report
    assert hit.cache_status == 'hit'
    assert (hit.route, hit.route_note) == (report.route, report.route_note)
    # The default (auto: expanded at 6 coordinates) is a different cache entry, and says so.
    default = build_model(system, cache_dir=str(tmp_path)).report
    assert default.route == 'expanded' and default.cache_status == 'stored'
    assert 'route expanded chosen by auto: 6 coordinates' in default.route_note


def test_unusable_route_is_refused_with_a_reason():
    """The composed route needs the c backend and method composed; else expanded + why."""
    system = _config('mobile_manipulator')
    report = build_model(system, backend='lambda', route='composed').report
    assert report.route == 'expanded'
    assert 'needs the c backend' in report.route_note
    report = build_model(system, backend='lambda', method='direct', route='measured').report
    assert report.route == 'expanded' and 'method composed' in report.route_note
    with pytest.raises(ValueError, match='route must be one of'):
        build_model(system, route='fast')


@pytest.fixture(scope='module')
def ur10_ur5(c_backend):
    """Return the UR10 carrying a UR5 (12 DOF) by the composed route, compiled at -O0."""
    pytest.importorskip('pinocchio')
    sys.path.insert(0, REPO)
    from bench import scale_systems
    from serialdyn_ros.core.description import DescriptionError
    try:
        system = scale_systems.load('ur10_ur5')
    except DescriptionError as error:     # example-robot-data not installed
        pytest.skip(str(error))
    # Only the numbers matter here: -O0 compiles in a fraction of the -O2 time.
    return system, _composed_at_O0(system)


def test_composed_equals_pinocchio_at_12_dof(ur10_ur5):
    """UR10 carrying a UR5: composed M, C, G = Pinocchio's crba, Coriolis, gravity."""
    from bench.pin_reference import pinocchio_model, terms
    system, composed = ur10_ur5
    assert composed.size == 12
    model, data = pinocchio_model(system)
    rng = np.random.default_rng(12)
    for _ in range(STATES):
        q, qd = rng.normal(size=12), rng.normal(size=12)
        M, C, G = terms(model, data, q, qd)
        ours = composed.evaluate(q, qd)
        assert_same(ours.M, M, TOLERANCE, 'M')
        assert_same(ours.C, C, TOLERANCE, 'C')
        assert_same(ours.G, G, TOLERANCE, 'G')
        assert np.min(np.linalg.eigvalsh(ours.M)) > 0
        h = 1e-6
        M_dot = (composed.mass_matrix(q + h * qd) - composed.mass_matrix(q - h * qd)) / (2 * h)
        assert_same(ours.C + ours.C.T, M_dot, 1e-6, 'Mdot = C + C^T')


# The description variants of test/systems.py that exercise other shapes of the formulas:
# beams in the small arm, prismatic joints on either side, bending along z, geometric
# stiffening (mount origin quadratic in the modes), clamped-mass shapes, a rotated mount,
# welded bodies.  -O0 builds: only the numbers matter here.  The suite runs four cheap
# ones; SERIALDYN_SLOW_TESTS=1 adds the rest (all passed: 146 s at load 13).
SLOW = os.environ.get('SERIALDYN_SLOW_TESTS', '').strip().lower() not in ('', '0', 'false')
VARIANTS = ('prismatic_flexible', 'flexible_small', 'stiffening_small', 'fixed_flexible') + (
    ('two_modes', 'bending_z', 'rotated_mount', 'prismatic_small', 'clamped_mass',
     'stiffening') if SLOW else ())


@pytest.mark.parametrize('name', VARIANTS)
def test_composed_equals_expanded_on_variants(name, c_backend):
    """The composed route equals the expanded closed form on the description variants."""
    import systems
    system = systems.build(name)
    composed = _composed_at_O0(system)
    expanded = compile_model(compose(system), backend='lambda')
    for q, qd, qdd in _states(composed, 4, 4):
        a, b = composed.evaluate(q, qd, qdd), expanded.evaluate(q, qd, qdd)
        for term in ('M', 'C', 'G', 'tau'):
            assert_same(getattr(a, term), getattr(b, term), TOLERANCE, f'{name} {term}')
        assert_same(composed.energies(q, qd), expanded.energies(q, qd), TOLERANCE, name)


def test_composed_with_other_values_and_gravity(routes):
    """Parameter values and gravity change without rebuilding, as on the expanded route."""
    system, composed, expanded = routes
    names = sorted(system.parameters)
    values = {name: float(system.parameters[name]) * 1.1 for name in names[:3]}
    gravity = [0.3, -1.0, -9.0]
    composed, expanded = (m.with_values(values, gravity=gravity) for m in (composed, expanded))
    for q, qd, qdd in _states(composed, 5, 3):
        a, b = composed.evaluate(q, qd, qdd), expanded.evaluate(q, qd, qdd)
        for term in ('M', 'C', 'G', 'tau'):
            assert_same(getattr(a, term), getattr(b, term), TOLERANCE, f'{system.name} {term}')
