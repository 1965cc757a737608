"""
Tests of :mod:`serialdyn_ros.core.build_worker`: a model built in a child process.

The model the parent loads is compared with one derived in this process by the other
route (``direct``, symengine's backend); stopping (by request or time limit) kills the child
and everything it started, and leaves no temporary directory behind.
"""

import os
from pathlib import Path
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

import ros_helpers
from serialdyn_ros.core import build_worker
from serialdyn_ros.core.description import DescriptionError, system_from_document
from serialdyn_ros.core.backends import available_backends
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.pipeline import derive
from systems import random_rigid_text

pytestmark = pytest.mark.skipif('c' not in available_backends(),
                                reason='needs a working C compiler')

#: A system whose derivation takes far longer than the stop tests wait (9 joints, random
#: full inertias and axes: minutes of symbolic work).
SLOW = yaml.safe_load(random_rigid_text(7, large_joints=4, small_joints=5))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f'/proc/{pid}/stat') as handle:
            return handle.read().split()[2] != 'Z'
    except OSError:
        return False


def _wait_gone(pid: int, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """Make tempfile use ``tmp_path`` (to see what the build leaves behind)."""
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path / 'tmp'))
    (tmp_path / 'tmp').mkdir()
    return tmp_path / 'tmp'


def test_child_build_matches_the_direct_route_and_reports_stages(tmp_path):
    doc = ros_helpers.document('mobile_manipulator')
    doc['parameters']['m5'] = 4.25           # a key no other test has cached
    stages = []
    model, report = build_worker.build_in_child(doc, None, cache_dir=str(tmp_path / 'cache'),
                                                progress=lambda s, t: stages.append((s, t)))
    assert report.cache_status == 'stored', report.cache_note
    assert model.backend == 'c'
    ended = [s for s, t in stages if t is not None]
    assert ended == ['load', 'derive', 'generate', 'compile', 'store'], stages
    assert [s for s, t in stages if t is None] == ended
    assert all(t >= 0.0 for _, t in stages if t is not None)
    assert set(report.seconds) >= {'derive', 'generate', 'compile', 'load'}
    reference = compile_model(derive(system_from_document(doc), 'direct'),
                             backend=[b for b in available_backends() if b != 'c'][0])
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qd = rng.normal(size=6), rng.normal(size=6)
        assert_allclose(model.mass_matrix(q), reference.mass_matrix(q), rtol=1e-10,
                        atol=1e-10)
        assert_allclose(model.coriolis_matrix(q, qd), reference.coriolis_matrix(q, qd),
                        rtol=1e-10, atol=1e-10)
        assert_allclose(model.gravity_vector(q), reference.gravity_vector(q), rtol=1e-10,
                        atol=1e-10)
    again = build_worker.build_in_child(doc, None, cache_dir=str(tmp_path / 'cache')).report
    assert again.cache_status == 'hit'


def test_without_a_usable_cache_the_entry_is_private_and_removed(tmp_path, private_tmp):
    doc = ros_helpers.document('mobile_manipulator')
    report = build_worker.build_in_child(doc, None, cache_dir=None).report
    assert report.cache_status == 'disabled'
    blocker = tmp_path / 'not_a_directory'
    blocker.write_text('')
    model, report = build_worker.build_in_child(doc, None, cache_dir=str(blocker))
    assert report.cache_status == 'unwritable', report.cache_note
    assert str(blocker) in report.cache_note
    assert model.mass_matrix(np.zeros(model.size)).shape == (model.size, model.size)
    assert not list(private_tmp.glob('serialdyn-build-*'))


def test_should_stop_kills_the_child_at_once(tmp_path, private_tmp):
    started = []
    stop_at = [None]

    def on_start(child):
        started.append(child.pid)
        stop_at[0] = time.monotonic() + 1.0

    # interrupted, not finished: no model comes back and nothing is stored (how soon is not
    # asserted: it depends on the machine's load)
    with pytest.raises(build_worker.BuildInterrupted):
        build_worker.build_in_child(SLOW, None, cache_dir=str(tmp_path / 'cache'),
                                    on_start=on_start,
                                    should_stop=lambda: time.monotonic() > stop_at[0])
    assert started and _wait_gone(started[0]), 'the build process survived the stop'
    assert not list(private_tmp.glob('serialdyn-build-*'))
    assert not (tmp_path / 'cache').exists() or not [
        p for p in (tmp_path / 'cache').iterdir() if not p.name.startswith('.')]


def test_timeout_kills_the_child_and_names_the_limit(tmp_path):
    started = []
    with pytest.raises(build_worker.BuildTimeout, match='1.5 s'):
        build_worker.build_in_child(SLOW, None, cache_dir=str(tmp_path / 'cache'),
                                    timeout=1.5, on_start=lambda c: started.append(c.pid))
    assert started and _wait_gone(started[0])


def test_a_bad_document_is_refused_before_any_child_starts():
    doc = ros_helpers.document('mobile_manipulator')
    doc['parameters']['m5'] = -1.0
    started = []
    with pytest.raises(DescriptionError, match='mass'):
        build_worker.build_in_child(doc, None, on_start=lambda c: started.append(c))
    assert not started


def test_a_failure_in_the_child_is_reported_in_one_line():
    child = build_worker.ChildBuild({'job': 'nothing'})
    with pytest.raises(build_worker.BuildError, match="unknown job 'nothing'"):
        child.wait(timeout=120.0)
    child = build_worker.ChildBuild({'job': 'build', 'document': {'name': 'x'},
                                     'fallback_dir': '/nonexistent'})
    with pytest.raises(build_worker.BuildError, match='gravity: is required'):
        child.wait(timeout=120.0)


def test_the_child_exits_when_its_parent_dies(tmp_path):
    """
    A parent killed with SIGKILL (no clean-up at all) leaves no build running.

    The kill comes while the child is in code generation, a long C++ call holding the GIL.
    """
    request = tmp_path / 'request.yaml'
    request.write_text(yaml.safe_dump(SLOW))
    script = textwrap.dedent(f"""
        import sys, time, yaml
        from serialdyn_ros.core import build_worker
        doc = yaml.safe_load(open({str(request)!r}))
        child = build_worker.ChildBuild({{'job': 'build', 'document': doc,
                                         'cache_dir': {str(tmp_path / 'cache')!r},
                                         'fallback_dir': {str(tmp_path / 'fallback')!r}}})
        print(child.pid, flush=True)
        while True:                      # wait until symengine's long C++ stage runs
            event = child.events.get(timeout=300)
            if event.get('stage') == 'generate':
                break
        print('generating', flush=True)
        time.sleep(600)
    """)
    env = dict(os.environ)
    root = str(Path(build_worker.__file__).resolve().parents[2])
    env['PYTHONPATH'] = os.pathsep.join([root, env.get('PYTHONPATH', '')])
    parent = subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE,
                              env=env, text=True)
    try:
        pid = int(parent.stdout.readline())
        assert parent.stdout.readline().strip() == 'generating'
        assert _alive(pid)
    finally:
        parent.kill()
        parent.wait()
    assert _wait_gone(pid), f'build process {pid} outlived its parent'
