r"""
Check the recursive route (straight-line recursive algorithms) against independent routes.

.. math::

    M, C, G, \tau, \text{blocks}, T, V \;(\text{recursive}) =
    \text{the expanded closed form (composed / direct)} \quad (10^{-12}\ \text{relative})

    M, C, G = \text{Pinocchio's crba, computeCoriolisMatrix, computeGeneralizedGravity}

plus :math:`M` symmetric positive definite, :math:`\dot M - 2C` skew (:math:`\dot M` by
central differences of the kernel's own ``M`` along :math:`\dot q`) and
:math:`C\dot q = \mathrm{rnea}(q, \dot q, 0) - G`.  The Panda alone is checked against
Pinocchio's own URDF parser (fingers removed), the 10-DOF planar base + Panda against
:mod:`bench.pin_reference`.  Route choice: ``auto`` takes the recursive kernels for rigid
systems of 7 or more coordinates, never for flexible ones; ``recursive`` asked for on a
beam builds the expanded model and says why (the field).
"""

import atexit
import functools
import math
import os
import shutil
import sys
import tempfile

import numpy as np
from numpy.testing import assert_allclose
import pytest

from serialdyn_ros.core.description import load_system
from serialdyn_ros.core.pipeline import build_model
from serialdyn_ros.core.routes import resolve_route
import systems

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
CONFIG = os.path.join(ROOT, 'config')
RELATIVE = 1e-12
STATES = 4
# built at -O0 (only the numbers matter; the others go through build_model at -O2)
AT_O0 = ('fixed_joints', 'random_rigid', 'base_panda')
_CACHE = tempfile.mkdtemp(prefix='serialdyn-test-recursive-')
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)


@functools.lru_cache(maxsize=None)
def recursive_model(name: str):
    """Return (system, recursive model, report) of a config file or a bench system."""
    if name in ('mobile_manipulator', 'mobile_ur5', 'macro_micro'):
        system = load_system(os.path.join(CONFIG, f'{name}.yaml'))
    elif name in systems.VARIANTS:
        system = systems.build(name)
    elif name == 'random_rigid':
        # random unit axes, rpy origins, full inertias; a prismatic joint in each arm
        system = systems.from_text(systems.random_rigid_text(
            5, large_joints=2, small_joints=3, prismatic={'large_arm': 0, 'small_arm': 1}))
    else:
        from bench import bench_recursive
        try:
            system = bench_recursive.system(name)
        except Exception as error:  # noqa: BLE001 -- example-robot-data missing
            pytest.skip(f'{name}: {error}')
    if name in AT_O0:
        from serialdyn_ros.core.backends import recursive as backend
        from serialdyn_ros.core.evaluate import NumericModel
        build = backend.build(system, levels=('-O0',))
        return system, NumericModel(build.kernels, build.info, system), None
    model, report = build_model(system, route='recursive', cache_dir=_CACHE)
    return system, model, report


@functools.lru_cache(maxsize=None)
def expanded_model(name: str, method: str):
    """Return the expanded model (the lambda backend builds fastest) of the same system."""
    system, _, _ = recursive_model(name)
    return build_model(system, method=method, route='expanded', backend='lambda').model


def relative(a, b) -> float:
    """Return max |a - b| / max |b| (0 when both vanish)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = np.max(np.abs(b))
    return float(np.max(np.abs(a - b)) / scale) if scale > 0 else float(np.max(np.abs(a)))


# (system, method of the expanded reference, run-time values to set on both)
EXPANDED_CASES = [
    ('mobile_manipulator', 'direct', {'m6': 3.5, 'L5c': 0.4}),
    ('mobile_ur5', 'composed', {'m3': 45.0, 'L3': 0.3}),
    # payload and tool welded mid-chain, a massive small-arm base, armatures (J1 a parameter)
    ('fixed_joints', 'direct', {'J1': 0.7, 'mp': 1.4}),
]


@pytest.mark.parametrize('name, method, values', EXPANDED_CASES)
def test_recursive_equals_expanded(name, method, values):
    """M, C, G, K q, tau, the four blocks and the energies agree to 1e-12 relative."""
    _, ours, report = recursive_model(name)
    assert report is None or report.route == 'recursive'
    assert ours.info.method == 'composed'
    reference = expanded_model(name, method)
    compare_models(ours, reference)
    # Parameters stay run-time inputs of the recursive kernels, gravity too.
    gravity = [0.3, -0.2, -9.7]
    compare_models(ours.with_values(values, gravity=gravity),
                   reference.with_values(values, gravity=gravity))


def compare_models(ours, reference):
    """Assert two models agree to 1e-12 relative at seeded random states."""
    assert ours.coordinates == reference.coordinates
    assert_allclose(ours.input_matrix(), reference.input_matrix(), rtol=0, atol=0)
    assert_allclose(ours.stiffness_matrix(), reference.stiffness_matrix(), rtol=0, atol=0)
    rng = np.random.default_rng(15)
    n = ours.size
    for _ in range(STATES):
        q, qd, qdd = rng.uniform(-math.pi, math.pi, n), rng.normal(size=n), rng.normal(size=n)
        a, b = ours.evaluate(q, qd, qdd), reference.evaluate(q, qd, qdd)
        for field in ('M', 'C', 'G', 'stiffness_forces', 'tau'):
            assert relative(getattr(a, field), getattr(b, field)) < RELATIVE, field
        blocks, expected = ours.blocks(q), reference.blocks(q)
        assert set(blocks) == set(expected)
        for key in expected:
            assert relative(blocks[key], expected[key]) < RELATIVE, key
        assert relative(ours.energies(q, qd), reference.energies(q, qd)) < RELATIVE


def test_recursive_batch_equals_per_state():
    """The SIMD batch kernel gives the per-state results (odd count: lanes and the tail)."""
    _, model, _ = recursive_model('mobile_ur5')
    rng = np.random.default_rng(3)
    count, n = 13, model.size
    Q, QD, QDD = (rng.normal(size=(count, n)) for _ in range(3))
    batch = model.evaluate_batch(Q, QD, QDD)
    M, G = model.mass_matrix_batch(Q), model.gravity_batch(Q)
    for k in range(count):
        one = model.evaluate(Q[k], QD[k], QDD[k])
        for field in ('M', 'C', 'G', 'tau'):
            assert relative(getattr(batch, field)[k], getattr(one, field)) < 1e-13, field
        assert relative(M[k], one.M) < 1e-13 and relative(G[k], one.G) < 1e-13


def _pin():
    return pytest.importorskip('pinocchio')


def _panda_pinocchio(pin):
    """Return Pinocchio's Panda from its own URDF parser, fingers removed."""
    import xml.etree.ElementTree as ElementTree

    from serialdyn_ros.core import urdf
    from serialdyn_ros.core.description import DescriptionError
    try:
        path = urdf.resolve_package_uri(
            'package://example-robot-data/robots/panda_description/urdf/panda.urdf')
    except DescriptionError as error:
        pytest.skip(str(error))
    with open(path, encoding='utf-8') as handle:
        root = ElementTree.fromstring(handle.read())
    for element in list(root):
        if element.get('name') in ('panda_leftfinger', 'panda_rightfinger',
                                   'panda_finger_joint1', 'panda_finger_joint2'):
            root.remove(element)
    model = pin.buildModelFromXML(ElementTree.tostring(root, encoding='unicode'))
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    return model


def _pin_reference(name: str):
    from bench.pin_reference import pinocchio_model
    system, _, _ = recursive_model(name)
    return pinocchio_model(system)[0]


def check_against_pinocchio(model, pin, pin_model, seed: int) -> None:
    """Assert M, C, G, C q' against Pinocchio; M SPD; M' - 2C skew."""
    assert pin_model.nv == model.size
    data = pin_model.createData()
    rng = np.random.default_rng(seed)
    n = model.size
    for _ in range(STATES):
        q, qd = rng.uniform(-math.pi, math.pi, n), rng.normal(size=n)
        terms = model.evaluate(q, qd)
        M = pin.crba(pin_model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(pin_model, data, q, qd).copy()
        G = pin.computeGeneralizedGravity(pin_model, data, q).copy()
        velocity_forces = pin.rnea(pin_model, data, q, qd, np.zeros(n)) - G
        assert relative(terms.M, M) < RELATIVE
        assert relative(terms.C, C) < 1e-11
        assert relative(terms.G, G) < RELATIVE
        assert relative(terms.C @ qd, velocity_forces) < 1e-11
        assert np.linalg.eigvalsh(terms.M).min() > 0
        h = 1e-6
        Mdot = (model.mass_matrix(q + h * qd) - model.mass_matrix(q - h * qd)) / (2 * h)
        skew = Mdot - 2 * terms.C
        assert_allclose(skew, -skew.T, atol=1e-6 * max(1.0, np.max(np.abs(Mdot))))


def test_panda_alone_equals_pinocchio_urdf():
    """The 7-DOF Panda (large arm: joints 1-3, small arm: 4-7) = Pinocchio's URDF Panda."""
    pin = _pin()
    pin_model = _panda_pinocchio(pin)
    _, model, report = recursive_model('panda')
    assert model.size == 7 and report.route == 'recursive'
    check_against_pinocchio(model, pin, pin_model, seed=7)


def test_planar_base_panda_equals_pinocchio():
    """10 DOF: the planar vehicle (two prismatic joints, yaw) carrying the Panda."""
    pin = _pin()
    _, model, _ = recursive_model('base_panda')
    assert model.size == 10
    check_against_pinocchio(model, pin, _pin_reference('base_panda'), seed=10)


def test_random_rigid_with_unaligned_prismatic_joints_equals_pinocchio():
    """Random axes and origins, a prismatic joint on a random axis in each arm."""
    pin = _pin()
    system, model, _ = recursive_model('random_rigid')
    assert [j.type for j in system.large_arm.moving_joints][0] == 'prismatic'
    check_against_pinocchio(model, pin, _pin_reference('random_rigid'), seed=5)


def test_cache_hit_and_report():
    """A second build is a verified cache hit of the recursive entry, reported as such."""
    system, model, report = recursive_model('mobile_manipulator')
    assert report.cache_status in ('stored', 'kept') and 'derive' not in report.seconds
    again, hit = build_model(system, route='recursive', cache_dir=_CACHE)
    assert hit.cache_status == 'hit' and hit.route == 'recursive'
    assert hit.to_json()['route'] == 'recursive'
    q = np.linspace(-1, 1, model.size)
    assert_allclose(again.mass_matrix(q), model.mass_matrix(q), rtol=0, atol=0)


def test_child_build_reports_the_route():
    """The build worker's protocol (what the node uses) carries the route and its key."""
    from serialdyn_ros.core.build_worker import build_in_child
    from serialdyn_ros.core.description import read_document
    system, model, _ = recursive_model('mobile_manipulator')
    path = os.path.join(CONFIG, 'mobile_manipulator.yaml')
    built = build_in_child(read_document(path), path, system=system, cache_dir=_CACHE,
                           route='recursive')
    assert built.report.route == 'recursive' and built.report.cache_status == 'hit'
    q = np.linspace(-1, 1, model.size)
    assert_allclose(built.model.mass_matrix(q), model.mass_matrix(q), rtol=0, atol=0)


def test_route_choice():
    """auto and measured: recursive for rigid systems of 7+ coordinates with C; else auto
    is expanded (and says why), measured is left to the build-time measurement."""
    ur5 = load_system(os.path.join(CONFIG, 'mobile_ur5.yaml'))
    case51 = load_system(os.path.join(CONFIG, 'mobile_manipulator.yaml'))
    beams = load_system(os.path.join(CONFIG, 'macro_micro.yaml'))
    for chooser in ('auto', 'measured'):
        route, note = resolve_route(ur5, chooser, 'composed', 'c')
        assert route == 'recursive' and '9 rigid coordinates' in note
        assert resolve_route(ur5, chooser, 'direct', 'c')[0] == 'recursive'
        assert resolve_route(ur5, chooser, 'composed', 'lambda')[0] == 'expanded'
    assert resolve_route(ur5, 'expanded', 'composed', 'c') == ('expanded', '')
    route, note = resolve_route(ur5, 'auto', 'composed', 'lambda')
    assert 'needs the c backend (backend lambda)' in note, note
    assert resolve_route(case51, 'measured', 'composed', 'c') == ('measured', '')
    route, note = resolve_route(case51, 'auto', 'composed', 'c')
    assert route == 'expanded' and '6 coordinates' in note, note
    assert resolve_route(case51, 'recursive', 'direct', 'c') == ('recursive', '')
    assert resolve_route(beams, 'measured', 'composed', 'c') == ('measured', '')
    route, note = resolve_route(beams, 'auto', 'composed', 'c')
    assert route == 'expanded' and 'large_arm.joints[0].link is flexible' in note, note
    route, note = resolve_route(beams, 'recursive', 'composed', 'c')
    assert route == 'expanded'
    assert 'large_arm.joints[0].link is flexible' in note and 'using expanded' in note
    route, note = resolve_route(case51, 'recursive', 'composed', 'lambda')
    assert route == 'expanded' and 'needs the c backend' in note
    with pytest.raises(ValueError, match='route must be one of'):
        build_model(case51, route='fast')


def test_forced_recursive_on_beams_builds_expanded_with_the_reason():
    """route=recursive on a flexible system: the expanded model, the reason reported."""
    system = load_system(os.path.join(CONFIG, 'macro_micro.yaml'))
    model, report = build_model(system, route='recursive', backend='lambda')
    assert report.route == 'expanded' and 'is flexible' in report.route_note
    assert model.size == 6


def test_flexible_refused_by_the_generator():
    """The generator itself refuses a beam, naming the field (no half-built kernels)."""
    from serialdyn_ros.core.backends import recursive as backend
    from serialdyn_ros.core.recursive import RecursiveUnsupported
    with pytest.raises(RecursiveUnsupported, match=r'large_arm\.joints\[0\]\.link'):
        backend.generate(systems.system('case52'))
