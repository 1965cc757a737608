"""
Check that the model cache stays truthful and bounded (issues 13.16-18 and 15.3).

- Rebuilding (reloading) a model again and again unloads what it replaces: the number of
  mapped serialdyn libraries in ``/proc/self/maps`` and of private temporary files stays
  bounded (it grew by one per reload).
- A manifest edited into another valid document is never a hit: reordered ``actuated``, a
  renamed joint, a changed default, each rebuilt, with the numbers of the description.
- Leftovers of killed processes (``/tmp/serialdyn-<pid>-*``, ``.tmp-<pid>-*`` in the cache)
  are removed at the next start; a corrupt entry that cannot be replaced is reported as
  such, not as "stored by another process".
- A compile that falls back to ``-O0`` (``-O2`` exceeded the timeout) is reported in the
  build report and never served as ``-O2``; a later ``-O2`` build replaces it.
"""

import ctypes
import gc
import json
import os
from pathlib import Path
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from serialdyn_ros.core import cache, compiler
from serialdyn_ros.core.backends import available_backends, c
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.pipeline import build_model

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.skipif('c' not in available_backends(),
                                reason='needs a working C compiler (the cached backend)')

DOC = {
    'name': 'integrity_probe',
    'gravity': [0, 0, '-g0'],
    'parameters': {'g0': 9.81, 'm1': 2.0, 'm2': 1.0, 'm3': 0.5, 'a': 0.4},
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
         'origin': {'xyz': [0, 0, 0.1]}},
        {'name': 'elbow', 'type': 'revolute', 'axis': [0, 1, 0],
         'link': {'name': 'lower', 'mass': 'm3', 'com': [0, 0, 0.15],
                  'inertia': {'ixx': 0.01, 'iyy': 0.01, 'izz': 0.005}},
         'origin': {'xyz': [0, 0, 0.4]}}]},
}


@pytest.fixture(scope='module')
def system():
    """Return the probe system (4 coordinates)."""
    return system_from_document(DOC)


@pytest.fixture
def fresh_sweep(monkeypatch):
    """Make the cache forget which directories this process has already swept."""
    monkeypatch.setattr(cache, '_swept', set())


def _numbers(model):
    q = np.linspace(-1.0, 1.0, model.size)
    return model.evaluate(q, q[::-1].copy(), np.ones(model.size)).buffer.copy()


def _entry(root, system, level=compiler.OPTIMISATION):
    return Path(root) / cache.cache_key(system, 'composed', 'c', level)


def _mapped_libraries():
    """Return the distinct serialdyn library files mapped into this process."""
    with open('/proc/self/maps') as handle:
        paths = {line.split()[-1] for line in handle if line.rstrip().endswith('.so')}
    return {p for p in paths if os.path.basename(os.path.dirname(p)).startswith('serialdyn-')}


def _private_files():
    return [n for n in os.listdir(c.private_dir()) if n.endswith('.so')]


# -- 13.16: reloads unload what they replace ---------------------------------------------------
@pytest.mark.skipif(not os.path.exists('/proc/self/maps'), reason='needs /proc/self/maps')
def test_fifty_rebuilds_keep_mapped_libraries_and_temp_files_bounded(system, tmp_path):
    root = str(tmp_path / 'cache')
    model, report = build_model(system, cache_dir=root)
    reference = _numbers(model)
    del model
    gc.collect()
    before_maps, before_files = len(_mapped_libraries()), len(_private_files())
    for _ in range(50):
        model, report = build_model(system, cache_dir=root)       # a ~/reload: cache hit
        assert report.cache_status == 'hit', report.cache_note
        assert np.array_equal(_numbers(model), reference)
        sibling = model.with_values({'m2': 1.5})                   # shares the library
        assert sibling.kernels is model.kernels
        del model, sibling
        gc.collect()
    assert len(_mapped_libraries()) <= before_maps + 1, sorted(_mapped_libraries())
    assert len(_private_files()) <= before_files + 1, _private_files()


def test_a_library_in_use_stays_loaded_when_another_model_goes(system, tmp_path):
    root = str(tmp_path / 'cache')
    build_model(system, cache_dir=root)
    first = build_model(system, cache_dir=root).model
    second = build_model(system, cache_dir=root).model
    assert first.kernels.library is second.kernels.library      # one copy, shared
    path = first.kernels.library.path
    expected = _numbers(first)
    del first
    gc.collect()
    assert os.path.exists(path)
    assert np.array_equal(_numbers(second), expected)
    del second
    gc.collect()
    assert not os.path.exists(path)                             # unloaded and removed


# -- 13.17: the manifest is checked ----------------------------------------------------------
def _edit(info, change):
    if change == 'actuated reordered':
        info['actuated'] = info['actuated'][::-1]
    elif change == 'joint renamed':
        info['coordinates'] = ['wrist' if c == 'elbow' else c for c in info['coordinates']]
        info['actuated'] = ['wrist' if c == 'elbow' else c for c in info['actuated']]
    elif change == 'default changed':
        info['defaults'][info['parameter_names'].index('m2')] = 7.5
    else:
        raise ValueError(change)


@pytest.mark.parametrize('rehash', [False, True], ids=['edited', 'edited and rehashed'])
@pytest.mark.parametrize('change', ['actuated reordered', 'joint renamed', 'default changed'])
def test_an_edited_manifest_is_rebuilt_never_a_hit(system, tmp_path, change, rehash):
    root = tmp_path / 'cache'
    reference = _numbers(build_model(system, cache_dir=str(root)).model)
    manifest = _entry(root, system) / cache.MANIFEST
    doc = json.loads(manifest.read_text())
    _edit(doc['info'], change)
    if rehash:        # someone who knows the format: the check against the description
        doc['manifest_sha256'] = cache.manifest_digest(doc)
    manifest.write_text(json.dumps(doc))
    model, report = build_model(system, cache_dir=str(root))
    assert report.cache_status == 'rebuilt', report.cache_note
    assert 'ignored' in report.cache_note
    assert model.actuated == ('x', 'yaw', 'pitch', 'elbow')
    assert model.coordinates == ('x', 'yaw', 'pitch', 'elbow')
    assert model.values['m2'] == 1.0
    np.testing.assert_allclose(_numbers(model), reference, rtol=1e-12, atol=1e-12)
    again, report = build_model(system, cache_dir=str(root))
    assert report.cache_status == 'hit', report.cache_note
    assert np.array_equal(_numbers(again), _numbers(model))


# -- 13.18: leftovers ------------------------------------------------------------------------
def _dead_pid():
    process = subprocess.Popen([sys.executable, '-c', 'pass'])
    process.wait()
    return process.pid


def test_private_dirs_of_killed_processes_are_removed_at_start_up(tmp_path):
    env = dict(os.environ, TMPDIR=str(tmp_path))
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    child = textwrap.dedent("""
        import sys, time
        from serialdyn_ros.core.backends import c
        print(c.private_dir(), flush=True)
        if sys.argv[1] == 'hang':
            time.sleep(600)
    """)
    killed = subprocess.Popen([sys.executable, '-c', child, 'hang'], env=env,
                              stdout=subprocess.PIPE, text=True)
    left = Path(killed.stdout.readline().strip())
    killed.kill()                       # SIGKILL: no atexit, the directory stays
    killed.wait()
    killed.stdout.close()
    assert left.is_dir() and left.parent == tmp_path
    stale = tmp_path / f'serialdyn-{_dead_pid()}-oldrun'
    stale.mkdir()
    (stale / 'model.so').write_bytes(b'\0')
    alive = tmp_path / f'serialdyn-{os.getpid()}-mine'          # a live process's: kept
    alive.mkdir()
    other = tmp_path / 'serialdyn-build-x'                      # not ours to judge: kept
    other.mkdir()
    out = subprocess.run([sys.executable, '-c', child, 'once'], env=env, check=True,
                         capture_output=True, text=True, timeout=120)
    assert not left.exists() and not stale.exists()
    assert alive.is_dir() and other.is_dir()
    assert not Path(out.stdout.strip()).exists()               # its own removed at exit


def test_stale_temporary_store_dirs_are_removed_at_start_up(system, tmp_path, fresh_sweep):
    root = tmp_path / 'cache'
    root.mkdir(mode=0o700)
    stale = root / f'.tmp-{_dead_pid()}-abcd1234'
    stale.mkdir()
    (stale / cache.LIBRARY).write_bytes(b'half written')
    storing = root / f'.tmp-{os.getpid()}-inflight'              # a live store: kept
    storing.mkdir()
    model, report = build_model(system, cache_dir=str(root))
    assert report.cache_status == 'stored', report.cache_note
    assert not stale.exists()
    assert storing.is_dir()
    assert sorted(p.name for p in root.iterdir() if p.name.startswith('.')) == [storing.name]


def test_a_corrupt_entry_that_cannot_be_replaced_is_reported_as_such(system, tmp_path,
                                                                     monkeypatch):
    root = tmp_path / 'cache'
    reference = _numbers(build_model(system, cache_dir=str(root)).model)
    entry = _entry(root, system)
    library = entry / cache.LIBRARY
    data = bytearray(library.read_bytes())
    data[len(data) // 2] ^= 0xFF
    library.write_bytes(bytes(data))
    real_rename = os.rename

    def refuse_moving_the_entry(src, dst, *args, **kwargs):
        if os.fspath(src) == str(entry):
            raise PermissionError(13, 'Permission denied')
        return real_rename(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, 'rename', refuse_moving_the_entry)
    model, report = build_model(system, cache_dir=str(root))
    assert report.cache_status == 'unwritable', report.cache_note
    assert 'cannot replace the invalid entry' in report.cache_note, report.cache_note
    assert 'Permission denied' in report.cache_note
    assert 'another process' not in report.cache_note
    np.testing.assert_allclose(_numbers(model), reference, rtol=1e-12, atol=1e-12)
    assert not [p for p in root.iterdir() if p.name.startswith(('.tmp-', '.trash-'))]


# -- 15.3: a fallback to -O0 is reported and never served as -O2 ------------------------------
def _optimiser_times_out(monkeypatch):
    """Make every -O2 compile exceed a (tiny) timeout; -O0 compiles normally."""
    real = compiler._run_compilers

    def run(cmds, compiler_path):
        optimised = any(compiler.OPTIMISATION in cmd for cmd in cmds)
        monkeypatch.setattr(compiler, 'COMPILE_TIMEOUT', 1e-3 if optimised else 120.0)
        return real(cmds, compiler_path)

    monkeypatch.setattr(compiler, '_run_compilers', run)


def test_a_compile_timeout_is_reported_and_never_cached_as_o2(tmp_path, monkeypatch):
    doc = json.loads(json.dumps(DOC))
    doc['parameters']['m3'] = 0.625                  # a source no other test compiled
    system = system_from_document(doc)
    root = tmp_path / 'cache'
    with monkeypatch.context() as patch:
        _optimiser_times_out(patch)
        degraded, report = build_model(system, cache_dir=str(root))
    assert report.optimisation == '-O0' and report.degraded
    assert 'built at -O0 because -O2 exceeded' in report.cache_note, report.cache_note
    assert report.cache_status == 'stored'
    assert not _entry(root, system).exists()                     # not under the -O2 key
    entry = _entry(root, system, compiler.FALLBACK_OPTIMISATION)
    manifest = json.loads((entry / cache.MANIFEST).read_text())
    assert manifest['compile']['optimisation'] == '-O0'
    assert 'exceeded' in manifest['compile']['note']
    reference = _numbers(degraded)

    # The next start serves the -O0 entry, and says so.
    served, report = build_model(system, cache_dir=str(root))
    assert report.cache_status == 'hit'
    assert report.optimisation == '-O0' and report.degraded
    assert 'built at -O0' in report.cache_note, report.cache_note
    assert np.array_equal(_numbers(served), reference)

    # A manifest edited to claim -O2 is refused (the manifest is hashed).
    manifest['compile'] = {'optimisation': '-O2', 'flags': manifest['compile']['flags'],
                           'note': ''}
    (entry / cache.MANIFEST).write_text(json.dumps(manifest))
    assert cache.load(str(root), entry.name).status == 'invalid'

    # A later -O2 build replaces the -O0 entry.
    upgraded, report = build_model(system, cache_dir=str(root), accept_fallback=False)
    assert report.optimisation == '-O2' and not report.degraded
    assert report.cache_status == 'stored', report.cache_note
    assert _entry(root, system).is_dir() and not entry.exists()
    assert np.allclose(_numbers(upgraded), reference, rtol=1e-12, atol=1e-12)
    again, report = build_model(system, cache_dir=str(root))
    assert report.cache_status == 'hit' and report.optimisation == '-O2'


def test_a_refused_allocator_flag_is_dropped_alone(tmp_path):
    """A compiler that refuses GCC's allocator bound still gets the target flags."""
    real = compiler.find_compiler()
    if real is None:
        pytest.skip('no C compiler')
    wrapper = tmp_path / 'cc-without-param'
    wrapper.write_text('#!/bin/sh\nfor a in "$@"; do case "$a" in --param*) '
                       'echo "unknown option $a" >&2; exit 1;; esac; done\n'
                       f'exec {real} "$@"\n')
    wrapper.chmod(0o700)
    text = 'double sd_square(double x) { return x*x; }\n'
    plain = compiler.compile_source(text, str(tmp_path / 'plain.so'), parts=(0,))
    assert set(compiler.TUNING_FLAGS + compiler.ALLOCATOR_FLAGS) <= set(plain.flags)
    refused = compiler.compile_source(text, str(tmp_path / 'refused.so'), str(wrapper),
                                      parts=(0,))
    assert set(compiler.TUNING_FLAGS) <= set(refused.flags), refused.flags
    assert not set(compiler.ALLOCATOR_FLAGS) & set(refused.flags)
    assert refused.note == '' and not refused.degraded
    for result in (plain, refused):
        square = ctypes.CDLL(result.path).sd_square
        square.restype, square.argtypes = ctypes.c_double, [ctypes.c_double]
        assert square(3.0) == 9.0
