"""
Check that a degraded build is said everywhere and upgraded in the background (issue 15.3).

- A library that fell back to ``-O0`` (``-O2`` exceeded the compile timeout, forced here)
  is a warning in the node's log (``model_builder``) and a WARN ``model`` status on
  ``/diagnostics`` naming the reason, with the level in the status' values.
- The background upgrade (a detached child, :func:`build_worker.start_upgrade`) stores an
  ``-O2`` entry that verifies (hashes of library, source and manifest), removes the
  ``-O0`` entry, and the next load serves ``-O2`` with the same numbers; while it runs, a
  second upgrade of the same entry is not started.
- The source split into translation units (compiled two at a time, linked) computes exactly
  what the same source compiled as one unit computes.
"""

import json
import os
from pathlib import Path
import time
from types import SimpleNamespace

import numpy as np
import pytest

from serialdyn_ros.core import build_worker, cache, compiler
from serialdyn_ros.core.backends import available_backends, build_kernels, load_compiled
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.evaluate import NumericModel
from serialdyn_ros.core.pipeline import build_model, load_model, symbolic_model

pytestmark = pytest.mark.skipif('c' not in available_backends(),
                                reason='needs a working C compiler (the cached backend)')

DOC = {
    'name': 'upgrade_probe',
    'gravity': [0, 0, '-g0'],
    'parameters': {'g0': 9.81, 'm1': 2.0, 'm2': 1.25, 'a': 0.3},
    'large_arm': {'name': 'base', 'joints': [
        {'name': 'x', 'type': 'prismatic', 'axis': [1, 0, 0], 'link': {'name': 'cart'}},
        {'name': 'yaw', 'type': 'revolute', 'axis': [0, 0, 1],
         'link': {'name': 'body', 'mass': 'm1', 'inertia': {'izz': 0.3, 'ixx': 0.1,
                                                            'iyy': 0.2}}}],
        'tip': {'xyz': ['a', 0, 0]}},
    'small_arm': {'name': 'arm', 'joints': [
        {'name': 'pitch', 'type': 'revolute', 'axis': [0, 1, 0],
         'link': {'name': 'upper', 'mass': 'm2', 'com': [0, 0, 0.2],
                  'inertia': {'ixx': 0.02, 'iyy': 0.02, 'izz': 0.01}},
         'origin': {'xyz': [0, 0, 0.1]}}]},
}
UPGRADE_WAIT = 180.0     # s: a loaded 2-core machine compiles this probe in a few seconds


class Logger:
    """Collect what the node would log."""

    def __init__(self):
        self.lines = []

    def info(self, text):
        self.lines.append(('info', text))

    def warning(self, text):
        self.lines.append(('warning', text))


def _optimiser_times_out(monkeypatch):
    """Make every -O2 compile exceed a (tiny) timeout; other levels compile normally."""
    real = compiler._run_compilers

    def run(cmds, compiler_path, jobs=0):
        optimised = any(compiler.OPTIMISATION in cmd for cmd in cmds)
        monkeypatch.setattr(compiler, 'COMPILE_TIMEOUT', 1e-3 if optimised else 120.0)
        return real(cmds, compiler_path, jobs)

    monkeypatch.setattr(compiler, '_run_compilers', run)


def _numbers(model):
    q = np.linspace(-1.0, 1.0, model.size)
    return model.evaluate(q, q[::-1].copy(), np.ones(model.size)).buffer.copy()


def _entry(root, system, level=compiler.OPTIMISATION):
    return Path(root) / cache.cache_key(system, 'composed', 'c', level)


def _degraded(tmp_path, monkeypatch, mass):
    doc = json.loads(json.dumps(DOC))
    doc['parameters']['m2'] = mass                 # a source no other test compiled
    system = system_from_document(doc)
    root = str(tmp_path / 'cache')
    with monkeypatch.context() as patch:
        _optimiser_times_out(patch)
        model, report = build_model(system, cache_dir=root)
    assert report.optimisation == compiler.FALLBACK_OPTIMISATION and report.degraded
    return doc, system, root, model, report


def _diagnostics(report, system):
    from diagnostic_msgs.msg import DiagnosticStatus
    from serialdyn_ros.ros.diagnostics import Diagnostics, NodeStatus

    rt = SimpleNamespace(report=report, system=system, coordinates=system.coordinate_names,
                         model=SimpleNamespace(backend='c'), load_seconds=0.01,
                         derivation_seconds=0.0, description_hash='0' * 64)
    status = Diagnostics('dynamics_node', NodeStatus())._model_status(rt)
    return status, DiagnosticStatus, {v.key: v.value for v in status.values}


def _wait_for(predicate, what):
    deadline = time.monotonic() + UPGRADE_WAIT
    while not predicate():
        assert time.monotonic() < deadline, f'{what} within {UPGRADE_WAIT:.0f} s'
        time.sleep(0.2)


def test_fallback_is_logged_on_diagnostics_and_upgraded_in_the_background(tmp_path,
                                                                           monkeypatch):
    from serialdyn_ros.ros.model_builder import build_model_logged

    doc, system, root, degraded, report = _degraded(tmp_path, monkeypatch, 1.375)
    reference = _numbers(degraded)
    assert [e['optimisation'] for e in cache.list_entries(root)] == ['-O0']
    status, levels, values = _diagnostics(report, system)
    assert status.level == levels.WARN
    assert 'built at -O0 because -O2 exceeded' in status.message, status.message
    assert values['optimisation'] == '-O0'
    assert 'exceeded' in values['build_note']

    # The node's start: a cache hit of the -O0 entry, a warning, the upgrade started.
    logger = Logger()
    served, served_report = build_model_logged(
        doc, system, cache_dir=root, logger=logger, max_coordinates=24, timeout=60.0,
        timeout_parameter='startup_timeout')
    assert served_report.cache_status == 'hit' and served_report.optimisation == '-O0'
    warnings = [text for level, text in logger.lines if level == 'warning']
    assert len(warnings) == 1, logger.lines
    assert 'built at -O0 because -O2 exceeded' in warnings[0], warnings[0]
    assert 'in the background' in warnings[0], warnings[0]
    assert np.array_equal(_numbers(served), reference)

    # The upgrade replaces the entry: -O2 stored and verified, -O0 gone.
    upgraded_entry, degraded_entry = _entry(root, system), _entry(root, system, '-O0')
    _wait_for(lambda: upgraded_entry.is_dir() and not degraded_entry.exists(),
              'the background -O2 build stored its entry')
    _wait_for(lambda: build_worker.upgrade_running(root, upgraded_entry.name) is None,
              'the background build ended')
    found = cache.load(root, upgraded_entry.name)
    assert found.status == 'hit', found.note
    assert found.manifest['compile']['optimisation'] == '-O2'
    assert found.manifest['compile']['note'] == ''
    assert not [p for p in Path(root).iterdir() if p.name.startswith(('.tmp-', '.trash-'))]
    assert [e['optimisation'] for e in cache.list_entries(root)] == ['-O2']
    again = load_model(system, cache_dir=root)
    assert again.report.optimisation == '-O2' and not again.report.degraded
    np.testing.assert_allclose(_numbers(again.model), reference, rtol=1e-12, atol=1e-12)
    status, levels, values = _diagnostics(again.report, system)
    assert status.level == levels.OK and values['optimisation'] == '-O2'

    # A tampered library is refused by the hash check (never loaded).
    library = upgraded_entry / cache.LIBRARY
    data = bytearray(library.read_bytes())
    data[len(data) // 2] ^= 0xFF
    os.chmod(library, 0o700)
    library.write_bytes(bytes(data))
    assert cache.load(root, upgraded_entry.name).status == 'invalid'


def test_a_running_upgrade_is_not_started_twice(tmp_path, monkeypatch):
    _, system, root, _, report = _degraded(tmp_path, monkeypatch, 1.4375)
    key = _entry(root, system).name
    marker = Path(root) / f'.tmp-{os.getpid()}-x-{build_worker.UPGRADE_MARK}-{key[:16]}'
    marker.mkdir()
    try:
        assert build_worker.upgrade_running(root, key) == os.getpid()
        assert build_worker.start_upgrade(None, None, cache_dir=root, key=key) is None
        note = build_worker.upgrade_if_degraded(report, system, DOC, root)
        assert f'runs in the background (pid {os.getpid()})' in note, note
    finally:
        marker.rmdir()
    assert build_worker.upgrade_running(root, key) is None


def test_split_translation_units_compute_what_one_unit_computes(tmp_path):
    doc = json.loads(json.dumps(DOC))
    doc['parameters']['a'] = 0.3125
    system = system_from_document(doc)
    build = build_kernels(symbolic_model(system), 'c')
    assert build.compiled.optimisation == '-O2' and not build.compiled.degraded
    single = compiler.compile_source(build.source.text, str(tmp_path / 'one.so'), parts=(0,))
    one = NumericModel(load_compiled(Path(single.path).read_bytes(), build.info), build.info,
                       system)
    split = NumericModel(build.kernels, build.info, system)
    assert one.kernels.library.path != split.kernels.library.path
    rng = np.random.default_rng(153)
    n = split.size
    for _ in range(5):
        q, qd, qdd = rng.uniform(-2, 2, n), rng.normal(size=n), rng.normal(size=n)
        a, b = split.evaluate(q, qd, qdd), one.evaluate(q, qd, qdd)
        assert np.array_equal(a.buffer, b.buffer)
        assert np.array_equal(split.blocks(q)['M_cp'], one.blocks(q)['M_cp'])
        assert np.array_equal(np.array(split.energies(q, qd)), np.array(one.energies(q, qd)))
    count = 3 * split.vector_width + 1              # SIMD blocks and a scalar tail
    Q, QD, QDD = (rng.normal(size=(count, n)) for _ in range(3))
    x, y = split.evaluate_batch(Q, QD, QDD), one.evaluate_batch(Q, QD, QDD)
    for name in ('M', 'C', 'G', 'tau'):
        assert np.array_equal(getattr(x, name), getattr(y, name)), name
    assert np.array_equal(split.mass_matrix_batch(Q), one.mass_matrix_batch(Q))
    np.testing.assert_allclose(x.tau[0], split.evaluate(Q[0], QD[0], QDD[0]).tau,
                               rtol=1e-12, atol=1e-12)


def test_a_degraded_recursive_build_is_upgraded_under_its_own_key(tmp_path, monkeypatch):
    """The recursive route (auto's choice for long rigid chains) is upgraded as well."""
    doc = json.loads(json.dumps(DOC))
    doc['parameters']['m2'] = 1.46875              # a source no other test compiled
    system = system_from_document(doc)
    root = str(tmp_path / 'cache')
    with monkeypatch.context() as patch:
        _optimiser_times_out(patch)
        degraded, report = build_model(system, cache_dir=root, route='recursive')
    assert report.route == 'recursive' and report.optimisation == '-O0' and report.degraded
    reference = _numbers(degraded)
    keys = [Path(root) / cache.cache_key(system, 'composed', 'c-recursive', level)
            for level in (compiler.OPTIMISATION, '-O0')]
    assert not keys[0].exists() and keys[1].is_dir()
    note = build_worker.upgrade_if_degraded(report, system, doc, root)
    assert 'in the background' in note, note
    _wait_for(lambda: keys[0].is_dir() and not keys[1].exists(),
              'the background -O2 build of the recursive route stored its entry')
    _wait_for(lambda: build_worker.upgrade_running(root, keys[0].name) is None,
              'the background build ended')
    again = load_model(system, cache_dir=root, route='recursive')
    assert again.report.route == 'recursive' and again.report.optimisation == '-O2'
    np.testing.assert_allclose(_numbers(again.model), reference, rtol=1e-12, atol=1e-12)
    _, _, values = _diagnostics(again.report, system)
    assert values['route'] == 'recursive' and values['optimisation'] == '-O2'
