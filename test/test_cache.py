"""
Check the model cache: hits, misses, and that nothing untrusted is ever loaded.

A hit must give bit-identical numbers to the model it was stored from; a corrupt,
mismatching, foreign-owned, linked or group-writable entry must be ignored (and, when it is
ours, rebuilt); a cache directory that cannot be written must not stop a model from being
built.  The sources of the cache and code-generation modules are scanned for ways of
running data (pickle, eval, exec, sympify).
"""

import io
import json
import os
from pathlib import Path
import stat
import tokenize

import numpy as np
import pytest

from serialdyn_ros.core import cache, pipeline
from serialdyn_ros.core.backends import available_backends
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.expressions import symbol
from serialdyn_ros.core.pipeline import build_model

ROOT = Path(__file__).resolve().parent.parent

DOC = {
    'name': 'cache_probe',
    'gravity': [0, 0, '-g0'],
    'parameters': {'g0': 9.81, 'm1': 2.0, 'm2': 1.0, 'a': 0.4},
    'large_arm': {'name': 'base', 'joints': [
        {'name': 'x', 'type': 'prismatic', 'axis': [1, 0, 0], 'link': {'name': 'cart'}},
        {'name': 'yaw', 'type': 'revolute', 'axis': [0, 0, 1],
         'link': {'name': 'body', 'mass': 'm1', 'inertia': {'izz': 0.3, 'ixx': 0.1,
                                                            'iyy': 0.2}}}],
        'tip': {'xyz': ['a', 0, 0]}},
    'small_arm': {'name': 'arm', 'joints': [
        {'name': 'pitch', 'type': 'revolute', 'axis': [0, 1, 0],
         'link': {'name': 'upper', 'mass': 'm2', 'com': [0, 0, 0.2],
                  'inertia': {'ixx': 0.02, 'iyy': 0.02, 'izz': 0.01}}}]},
}


@pytest.fixture(scope='module')
def system():
    """Return the probe system."""
    return system_from_document(DOC)


def _entry(cache_dir):
    entries = cache.list_entries(str(cache_dir))
    assert len(entries) == 1
    return Path(entries[0]['path'])


def _numbers(model):
    q = np.linspace(-1.0, 1.0, model.size)
    return model.evaluate(q, q[::-1].copy(), np.ones(model.size)).buffer


def test_store_then_hit_gives_identical_numbers(system, tmp_path):
    root = tmp_path / 'cache'
    cold, cold_report = build_model(system, cache_dir=str(root))
    assert cold_report.cache_status == 'stored'
    assert stat.S_IMODE(root.stat().st_mode) == 0o700
    warm, warm_report = build_model(system, cache_dir=str(root))
    assert warm_report.cache_status == 'hit', warm_report.cache_note
    assert warm.backend == 'c'
    assert warm_report.derivation_seconds == 0.0 and 'derive' not in warm_report.seconds
    np.testing.assert_array_equal(_numbers(warm), _numbers(cold))
    assert warm.coordinates == cold.coordinates
    assert warm.values == cold.values
    np.testing.assert_array_equal(_numbers(warm.with_values({'m2': 3.0})),
                                  _numbers(cold.with_values({'m2': 3.0})))
    # The symbolic model is derived only when asked for, through the pipeline.
    assert not hasattr(warm, 'model')
    assert pipeline.symbolic_model(system).size == cold.size
    entry = _entry(root)
    for name in (cache.MANIFEST, cache.SOURCE, cache.LIBRARY):
        assert not (entry / name).stat().st_mode & 0o077


def test_other_method_or_description_is_another_entry(system, tmp_path):
    root = str(tmp_path)
    key = cache.cache_key(system, 'composed', 'c')
    assert cache.cache_key(system, 'direct', 'c') != key
    doc = json.loads(json.dumps(DOC))
    doc['parameters']['m2'] = 1.5
    assert cache.cache_key(system_from_document(doc), 'composed', 'c') != key
    assert cache.cache_key(system_from_document(json.loads(json.dumps(DOC))),
                           'composed', 'c') == key
    build_model(system, cache_dir=root, method='direct')
    assert build_model(system, cache_dir=root, method='composed').report.cache_status == \
        'stored'
    assert len(cache.list_entries(root)) == 2


@pytest.mark.parametrize('damage', ['library', 'manifest_json', 'manifest_key', 'source',
                                    'group_writable', 'missing_library'])
def test_damaged_entry_is_ignored_and_rebuilt(system, tmp_path, damage):
    root = tmp_path / 'cache'
    reference = _numbers(build_model(system, cache_dir=str(root)).model)
    entry = _entry(root)
    if damage == 'library':
        data = bytearray((entry / cache.LIBRARY).read_bytes())
        data[len(data) // 2] ^= 0xFF
        (entry / cache.LIBRARY).write_bytes(bytes(data))
    elif damage == 'manifest_json':
        (entry / cache.MANIFEST).write_text('{"format": ')
    elif damage == 'manifest_key':
        doc = json.loads((entry / cache.MANIFEST).read_text())
        doc['key'] = '0' * 64
        (entry / cache.MANIFEST).write_text(json.dumps(doc))
    elif damage == 'source':
        (entry / cache.SOURCE).write_text('int main(void) { return 0; }\n')
    elif damage == 'group_writable':
        os.chmod(entry / cache.LIBRARY, 0o770)
    else:
        (entry / cache.LIBRARY).unlink()
    model, report = build_model(system, cache_dir=str(root))
    assert report.cache_status == 'rebuilt', report.cache_note
    assert 'ignored' in report.cache_note
    np.testing.assert_array_equal(_numbers(model), reference)
    again = build_model(system, cache_dir=str(root)).report
    assert again.cache_status == 'hit', again.cache_note


def test_swapped_layout_is_refused_before_use(system, tmp_path):
    root = tmp_path / 'cache'
    build_model(system, cache_dir=str(root))
    entry = _entry(root)
    doc = json.loads((entry / cache.MANIFEST).read_text())
    doc['info']['coordinates'] = doc['info']['coordinates'][:-1]
    (entry / cache.MANIFEST).write_text(json.dumps(doc))
    model, report = build_model(system, cache_dir=str(root))
    assert report.cache_status == 'rebuilt'
    assert model.size == 3


def test_linked_entry_is_not_followed(system, tmp_path):
    root = tmp_path / 'cache'
    build_model(system, cache_dir=str(root))
    entry = _entry(root)
    elsewhere = tmp_path / 'elsewhere'
    entry.rename(elsewhere)
    entry.symlink_to(elsewhere, target_is_directory=True)
    assert build_model(system, cache_dir=str(root)).report.cache_status == 'untrusted'
    assert entry.is_symlink()


@pytest.mark.skipif(not hasattr(os, 'geteuid') or os.geteuid() != 0,
                    reason='needs root to give an entry to another user')
def test_foreign_owned_entry_is_left_alone(system, tmp_path):
    root = tmp_path / 'cache'
    build_model(system, cache_dir=str(root))
    entry = _entry(root)
    for path in [entry, *entry.iterdir()]:
        os.chown(path, 12345, 12345)
    model, report = build_model(system, cache_dir=str(root))
    assert report.cache_status == 'untrusted'
    assert entry.stat().st_uid == 12345
    assert model.backend == 'c'


def test_unwritable_cache_dir_falls_back_to_memory(system, tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('not a directory')
    model, report = build_model(system, cache_dir=str(blocker / 'cache'))
    assert report.cache_status == 'unwritable'
    assert 'cannot' in report.cache_note
    np.testing.assert_allclose(_numbers(model), _numbers(build_model(system).model))


def test_open_cache_dir_is_not_trusted(system, tmp_path):
    root = tmp_path / 'cache'
    build_model(system, cache_dir=str(root))
    os.chmod(root, 0o777)
    assert build_model(system, cache_dir=str(root)).report.cache_status != 'hit'


def test_list_and_clear(system, tmp_path):
    root = tmp_path / 'cache'
    assert cache.list_entries(str(root)) == []
    build_model(system, cache_dir=str(root))
    (root / 'unrelated.txt').write_text('keep me')
    entries = cache.list_entries(str(root))
    assert [e['system'] for e in entries] == ['cache_probe']
    assert entries[0]['valid'] and entries[0]['coordinates'] == 3
    assert cache.clear(str(root)) == 1
    assert cache.list_entries(str(root)) == []
    assert (root / 'unrelated.txt').exists()


def test_default_cache_dir_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path))
    assert cache.default_cache_dir() == str(tmp_path / 'serialdyn_ros')
    monkeypatch.delenv('XDG_CACHE_HOME')
    assert cache.default_cache_dir().endswith(os.path.join('.cache', 'serialdyn_ros'))


def test_lambdify_backends_do_not_cache(system, tmp_path):
    backend = [b for b in available_backends() if b != 'c'][0]
    report = build_model(system, cache_dir=str(tmp_path), backend=backend).report
    assert report.cache_status == 'unsupported'
    assert cache.list_entries(str(tmp_path)) == []


FORBIDDEN = {'eval', 'exec', 'sympify', 'pickle', 'cPickle', 'marshal', 'shelve', 'dill',
             '__import__', 'parse_expr'}


@pytest.mark.parametrize('module', ['cache.py', 'codegen.py', 'evaluate.py', 'pipeline.py',
                                    'model_info.py', 'terms.py', 'compiler.py', 'c_runtime.py',
                                    'cache_files.py', 'backends/__init__.py',
                                    'backends/c.py', 'backends/lambdify.py'])
def test_cache_code_never_runs_data(module):
    path = ROOT / 'serialdyn_ros' / 'core' / module
    tokens = tokenize.generate_tokens(io.StringIO(path.read_text()).readline)
    names = {t.string for t in tokens if t.type == tokenize.NAME}
    assert not names & FORBIDDEN


def test_arm_models_are_reused_in_memory(system):
    first = pipeline.arm_model(system.small_arm)
    assert pipeline.arm_model(system.small_arm) is first
    doc = json.loads(json.dumps(DOC))
    doc['parameters']['m1'] = 7.0
    other = system_from_document(doc)
    assert pipeline.arm_model(other.small_arm) is first
    composed = pipeline.symbolic_model(system)
    reference = pipeline.derive(system)
    q = {s: 0.3 * (k + 1) for k, s in enumerate(reference.q)}
    values = {symbol(k): v for k, v in system.parameters.items()}
    for r in range(reference.size):
        for c in range(reference.size):
            a = float(composed.M[r, c].subs(q).subs(values))
            b = float(reference.M[r, c].subs(q).subs(values))
            assert abs(a - b) < 1e-12
