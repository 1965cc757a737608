r"""
Check ``serialdyn modes`` against eigenproblems built here from ``serialdyn eval`` output.

.. math::

    \det\big(K + \partial G/\partial q - \omega^2 M\big)_{kept} = 0,\qquad f = \omega / 2\pi

M, K and G come from ``serialdyn eval`` (a second command, run in this process through
``cli.main``); :math:`\partial G/\partial q` is this test's own central difference of eval's
G; the eigenvalues are those of :math:`M^{-1}A` by ``numpy.linalg.eigvals`` (not the
Cholesky route of the core).  Held joints remove their rows and columns.

==================  ========  ===================================================
Symbol              Shape     Meaning
==================  ========  ===================================================
``M``, ``K``        N x N     eval's inertia and stiffness at the configuration
``A``               n x n     :math:`K + \partial G/\partial q`, kept coordinates
``f``               n         natural frequencies [Hz], ascending
==================  ========  ===================================================
"""

import contextlib
import io
import json

import numpy as np
from numpy.testing import assert_allclose
import pytest

from serialdyn_ros import cli

SYSTEM = 'macro_micro'


def run(*words):
    """Return the parsed JSON output of ``serialdyn WORDS``."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main([str(w) for w in words])
    assert status == 0, err.getvalue()
    return json.loads(out.getvalue())


@pytest.fixture(scope='module')
def cache_dir(tmp_path_factory, model_cache):
    """
    Return one model cache for the module, holding the session's build of the system.

    Every command then loads the library (a cache hit, its SHA-256 checked) instead of the
    first one compiling it again.
    """
    return str(model_cache(tmp_path_factory.mktemp('cache'), SYSTEM))


def evaluate(cache_dir, q, gravity=None):
    """Return eval's document at ``q``."""
    extra = ['--gravity', *gravity] if gravity is not None else []
    return run('eval', SYSTEM, '--q', *q, *extra, '--cache-dir', cache_dir)


def expected_frequencies(M, A, kept):
    """Return the ascending frequencies [Hz] of ``A v = w^2 M v`` on ``kept``."""
    idx = np.ix_(kept, kept)
    omega2 = np.sort(np.linalg.eigvals(np.linalg.solve(M[idx], A[idx])).real)
    return np.sign(omega2) * np.sqrt(np.abs(omega2)) / (2 * np.pi)


def check_shapes(document, M, A):
    """Check every reported shape solves (A - w^2 M) v = 0 on the kept coordinates."""
    kept = [k for k, c in enumerate(document['coordinates']) if c not in document['held']]
    for mode in document['modes']:
        v = np.array([mode['shape'][c] for c in document['coordinates']])
        assert np.max(np.abs(v)) == pytest.approx(1.0)
        assert all(v[k] == 0 for k, c in enumerate(document['coordinates'])
                   if c in document['held'])
        residual = (A - mode['omega_squared'] * M)[np.ix_(kept, kept)] @ v[kept]
        assert np.max(np.abs(residual)) <= 1e-8 * np.max(np.abs(A[np.ix_(kept, kept)]))
        assert mode['modal_mass'] == pytest.approx(v[kept] @ M[np.ix_(kept, kept)] @ v[kept],
                                                   rel=1e-9)


@pytest.mark.parametrize('hold', ['all', 'ralf_joint1,sam_joint2', ''])
def test_modes_without_gravity_are_eig_of_k_and_m(cache_dir, hold):
    """Without gravity the linearised stiffness is K: compare with eig(K, M) from eval."""
    q = [0.3, -0.8, 0.0, 0.0, 1.1, 0.4]
    zero = ['0', '0', '0']
    words = ['modes', SYSTEM, '--q', *q, '--gravity', *zero, '--format', 'json',
             '--cache-dir', cache_dir] + (['--hold', hold] if hold else [])
    document = run(*words)
    coordinates = document['coordinates']
    held = coordinates[:2] + coordinates[4:] if hold == 'all' else \
        [c for c in hold.split(',') if c]
    assert document['held'] == [c for c in coordinates if c in held]
    assert_allclose(document['q'], q, atol=0)          # nothing to relax without gravity
    reference = evaluate(cache_dir, q, zero)
    M, K = np.array(reference['M']), np.array(reference['K'])
    kept = [k for k, c in enumerate(coordinates) if c not in held]
    frequencies = np.array([m['frequency_hz'] for m in document['modes']])
    expected = expected_frequencies(M, K, kept)
    assert len(frequencies) == len(kept)
    # Free joints without gravity are rigid-body motions: zero frequency.
    scale = np.max(np.abs(expected))
    assert_allclose(frequencies, expected, rtol=1e-9, atol=1e-6 * scale)
    check_shapes(document, M, K)


def test_modes_with_gravity_use_the_gravity_stiffness(cache_dir):
    """With gravity: K + dG/dq (dG/dq by central differences of eval's G) at the relaxed q."""
    document = run('modes', SYSTEM, '--q', 0.2, 0.6, 0, 0, -0.4, 0.9, '--hold',
                   'ralf_joint1', '--format', 'json', '--cache-dir', cache_dir)
    coordinates, q = document['coordinates'], np.array(document['q'])
    at = evaluate(cache_dir, q)
    M, K, G = np.array(at['M']), np.array(at['K']), np.array(at['G'])
    # The modal coordinates were relaxed: K q + G vanishes on their rows.
    modal = [k for k, c in enumerate(coordinates) if c not in at['actuated']]
    assert np.max(np.abs((K @ q + G)[modal])) <= 1e-9 * np.max(np.abs(G))
    assert document['equilibrium_residual'] <= 1e-9 * np.max(np.abs(G))
    h = 1e-5
    dG = np.empty((len(q), len(q)))
    for k in range(len(q)):
        e = np.zeros(len(q))
        e[k] = h
        dG[:, k] = (np.array(evaluate(cache_dir, q + e)['G'])
                    - np.array(evaluate(cache_dir, q - e)['G'])) / (2 * h)
    assert_allclose(dG, dG.T, atol=1e-6 * np.max(np.abs(dG)))
    A = K + dG
    kept = [k for k, c in enumerate(coordinates) if c != 'ralf_joint1']
    frequencies = np.array([m['frequency_hz'] for m in document['modes']])
    assert_allclose(frequencies, expected_frequencies(M, A, kept), rtol=1e-6)
    check_shapes(document, M, A)
    # Gravity matters here: eig(K, M) alone gives other frequencies.
    assert not np.allclose(frequencies, expected_frequencies(M, K, kept), rtol=1e-3)


def test_modes_text_and_errors(cache_dir, capsys):
    """Check the text table and the refusals of a bad --hold and a bad --q."""
    assert cli.main(['modes', SYSTEM, '--hold', 'all', '--cache-dir', cache_dir]) == 0
    out = capsys.readouterr().out
    assert 'held joints: ralf_joint1, ralf_joint2, sam_joint1, sam_joint2' in out
    assert 'f [Hz]' in out and 'ralf_link1_mode1' in out
    assert cli.main(['modes', SYSTEM, '--hold', 'elbow', '--cache-dir', cache_dir]) == 2
    assert "--hold: elbow not a joint of macro_micro" in capsys.readouterr().err
    assert cli.main(['modes', SYSTEM, '--hold', 'ralf_link1_mode1']) == 2
    assert 'not a joint' in capsys.readouterr().err
    assert cli.main(['modes', SYSTEM, '--q', '1', '2']) == 2
    assert '--q: expected 6 values' in capsys.readouterr().err
