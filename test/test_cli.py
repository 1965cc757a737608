"""
Test the ``serialdyn`` command line and the closed-form printers.

The numbers printed by ``serialdyn eval`` are checked by independent routes: the forces are
recomputed from the printed matrices, the energies from M and a finite difference, masses
are changed with ``--set`` and compared with what physics says, the two derivation routes
must agree, and the closed forms printed by ``serialdyn derive`` (parsed back with
``sympy.parse_expr`` here, in the test only) must give the same numbers at a random state.
"""

import importlib.util
import json
import math
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
from numpy.testing import assert_allclose
import pytest
import sympy
from sympy.parsing.sympy_parser import parse_expr
import yaml

from serialdyn_ros import cli

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIG = REPO_ROOT / 'config'
MOBILE = 'mobile_manipulator'
MACRO = 'macro_micro'
MOBILE_COORDINATES = ['base_x', 'base_y', 'base_yaw', 'shoulder_yaw', 'shoulder_pitch',
                      'elbow']


def run(capsys, *argv):
    """Run ``serialdyn argv`` in this process; return (status, stdout, stderr)."""
    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def numbers(values):
    """Return the command-line words of a sequence of floats (full precision)."""
    return [repr(float(v)) for v in values]


def evaluate(capsys, system, q, qd=None, qdd=None, *extra):
    """Return the JSON document of ``serialdyn eval``."""
    argv = ['eval', system, '--q', *numbers(q)]
    if qd is not None:
        argv += ['--qd', *numbers(qd)]
    if qdd is not None:
        argv += ['--qdd', *numbers(qdd)]
    status, out, err = run(capsys, *argv, '--no-cache', *extra)
    assert status == 0, err
    assert err == ''
    return json.loads(out)


def random_state(seed, n=6):
    """Return seeded random q, qd, qdd."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)


# -- eval ----------------------------------------------------------------------------------

@pytest.mark.parametrize('system', [MOBILE, MACRO])
def test_eval_prints_one_json_object_with_the_right_shapes(capsys, system):
    """Eval output is one JSON object; every term has its shape."""
    q, qd, qdd = random_state(1)
    doc = evaluate(capsys, system, q, qd, qdd)
    n = len(doc['coordinates'])
    assert n == 6
    nj = len(doc['actuated'])
    for key in ('M', 'C', 'K'):
        assert np.shape(doc[key]) == (n, n)
    assert np.shape(doc['B']) == (n, nj)
    assert np.shape(doc['G']) == (n,)
    assert np.shape(doc['generalized_forces']) == (n,)
    nl = 3 if system == MOBILE else 4
    ns = n - nl
    shapes = {'M_L': (nl, nl), 'M_LS': (nl, nl), 'M_cp': (nl, ns), 'M_S': (ns, ns)}
    assert {k: np.shape(v) for k, v in doc['blocks'].items()} == shapes
    assert set(doc['parameters']) >= {'g0'}
    for key in ('kinetic_energy', 'potential_energy'):
        assert isinstance(doc[key], float)
    if system == MOBILE:
        assert doc['coordinates'] == MOBILE_COORDINATES
        assert doc['actuated'] == MOBILE_COORDINATES


@pytest.mark.parametrize('system', [MOBILE, MACRO])
def test_eval_forces_and_energies_follow_from_the_printed_matrices(capsys, system):
    """generalized_forces = M qdd + C qd + D qd + K q + G, T = qd^T M qd / 2, from the output."""
    q, qd, qdd = random_state(2)
    doc = evaluate(capsys, system, q, qd, qdd)
    M, C, D, K, G = (np.array(doc[k]) for k in ('M', 'C', 'D', 'K', 'G'))
    assert_allclose(doc['generalized_forces'], M @ qdd + C @ qd + D @ qd + K @ q + G,
                    rtol=1e-12, atol=1e-10)
    assert_allclose(doc['kinetic_energy'], 0.5 * qd @ M @ qd, rtol=1e-12, atol=1e-12)
    assert_allclose(doc['potential_energy'], doc['gravity_potential_energy']
                    + doc['elastic_potential_energy'], rtol=1e-14, atol=1e-14)
    assert_allclose(doc['elastic_potential_energy'], 0.5 * q @ K @ q, rtol=1e-12,
                    atol=1e-12)
    blocks = doc['blocks']
    nl = len(blocks['M_L'])
    assert_allclose(M[:nl, :nl], np.add(blocks['M_L'], blocks['M_LS']), atol=1e-12)
    assert_allclose(M[:nl, nl:], blocks['M_cp'], atol=1e-12)
    assert_allclose(M[nl:, :nl], np.transpose(blocks['M_cp']), atol=1e-12)


def test_eval_omitted_velocities_and_accelerations_are_zero(capsys):
    """Without --qd and --qdd the forces are the static ones, K q + G."""
    q, _, _ = random_state(3)
    doc = evaluate(capsys, MACRO, q)
    assert doc['qd'] == [0.0] * 6 and doc['qdd'] == [0.0] * 6
    assert doc['kinetic_energy'] == 0.0
    K, G = np.array(doc['K']), np.array(doc['G'])
    assert_allclose(doc['generalized_forces'], K @ q + G, rtol=1e-12, atol=1e-12)


def test_eval_gravity_is_the_gradient_of_the_potential(capsys):
    """G = dV/dq, checked by central differences of the printed potential energy."""
    q, _, _ = random_state(4)
    G = np.array(evaluate(capsys, MOBILE, q)['G'])
    h = 1e-6
    for k in (2, 4, 5):
        step = np.zeros(6)
        step[k] = h
        up = evaluate(capsys, MOBILE, q + step)['gravity_potential_energy']
        down = evaluate(capsys, MOBILE, q - step)['gravity_potential_energy']
        assert_allclose((up - down) / (2 * h), G[k], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize('system', [MOBILE, MACRO])
def test_eval_composed_and_direct_methods_print_the_same_numbers(capsys, system):
    """The composed route and the direct route give the same terms."""
    q, qd, qdd = random_state(5)
    composed = evaluate(capsys, system, q, qd, qdd, '--method', 'composed')
    direct = evaluate(capsys, system, q, qd, qdd, '--method', 'direct')
    assert composed['method'] == 'composed' and direct['method'] == 'direct'
    for key in ('M', 'C', 'G', 'K', 'B', 'generalized_forces', 'kinetic_energy',
                'potential_energy'):
        assert_allclose(composed[key], direct[key], rtol=1e-10, atol=1e-10)


def test_eval_set_forearm_mass_changes_the_carried_mass(capsys):
    """For 5.1, M_LS[0,0] = m5 + m6 (the small arm's mass); --set m6 changes only that."""
    q, qd, qdd = random_state(6)
    base = evaluate(capsys, MOBILE, q, qd, qdd)
    heavier = evaluate(capsys, MOBILE, q, qd, qdd, '--set', 'm6=7.5')
    m5 = base['parameters']['m5']
    assert heavier['parameters']['m6'] == 7.5
    assert_allclose(base['blocks']['M_LS'][0][0], m5 + base['parameters']['m6'], rtol=1e-14)
    assert_allclose(heavier['blocks']['M_LS'][0][0], m5 + 7.5, rtol=1e-14)
    assert_allclose(heavier['M'][0][0], heavier['parameters']['m3'] + m5 + 7.5, rtol=1e-14)
    # the vehicle's own inertia does not depend on the arm
    assert_allclose(heavier['blocks']['M_L'], base['blocks']['M_L'], rtol=1e-14)


def test_eval_scaling_every_mass_scales_every_term(capsys):
    """Scaling all masses and inertias by s scales M, C and G by s (linear in mass)."""
    q, qd, qdd = random_state(7)
    base = evaluate(capsys, MOBILE, q, qd, qdd)
    names = [k for k in base['parameters'] if k[0] in 'mI']
    scale = 2.5
    settings = [f'{k}={base["parameters"][k] * scale!r}' for k in names]
    scaled = evaluate(capsys, MOBILE, q, qd, qdd, '--set', *settings)
    for key in ('M', 'C', 'G', 'generalized_forces'):
        assert_allclose(scaled[key], scale * np.array(base[key]), rtol=1e-12, atol=1e-12)


def test_eval_gravity_override(capsys):
    """--gravity replaces the system's gravity; zero gravity gives G = 0."""
    q, _, _ = random_state(8)
    doc = evaluate(capsys, MOBILE, q, None, None, '--gravity', '0', '0', '0')
    assert doc['gravity'] == [0.0, 0.0, 0.0]
    assert_allclose(doc['G'], np.zeros(6), atol=1e-15)
    doubled = evaluate(capsys, MOBILE, q, None, None, '--gravity', '0', '0', '-19.62')
    normal = evaluate(capsys, MOBILE, q)
    assert_allclose(doubled['G'], 2 * np.array(normal['G']), rtol=1e-12, atol=1e-12)


def test_eval_accepts_exponent_notation_and_comma_lists(capsys):
    """Negative numbers in exponent notation and comma-separated lists are values."""
    q = [0.1, -1e-3, -2.5e-1, 0.0, 0.5, -1.0]
    words = cli.main(['eval', MOBILE, '--no-cache', '--q', *[repr(v) for v in q]])
    first = capsys.readouterr()
    comma = cli.main(['eval', MOBILE, '--no-cache', '--q=' + ','.join(repr(v) for v in q)])
    second = capsys.readouterr()
    assert words == comma == 0
    assert json.loads(first.out)['q'] == q == json.loads(second.out)['q']


def test_eval_runs_as_a_module_in_a_subprocess():
    """Run python -m serialdyn_ros eval: one JSON document, status 0; errors give 2."""
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep
               + os.environ.get('PYTHONPATH', ''))
    q = ['0.1', '0.2', '0.3', '0.4', '0.5', '0.6']
    result = subprocess.run(
        [sys.executable, '-m', 'serialdyn_ros', 'eval', str(CONFIG / 'mobile_manipulator.yaml'),
         '--no-cache', '--q', *q, '--qd', '1', '0', '0', '0', '0', '-1e-1'],
        capture_output=True, text=True, env=env, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    doc = json.loads(result.stdout)
    assert doc['coordinates'] == MOBILE_COORDINATES
    M, C, G = (np.array(doc[k]) for k in ('M', 'C', 'G'))
    qd = np.array([1, 0, 0, 0, 0, -0.1])
    assert_allclose(doc['generalized_forces'], C @ qd + G, rtol=1e-12, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(M) > 0)

    bad = subprocess.run(
        [sys.executable, '-m', 'serialdyn_ros', 'eval', MOBILE, '--q', '1', '2'],
        capture_output=True, text=True, env=env, timeout=120, check=False)
    assert bad.returncode == 2
    assert bad.stdout == ''
    assert bad.stderr.count('\n') == 1 and bad.stderr.startswith('serialdyn: error: ')
    assert 'Traceback' not in bad.stderr


# -- errors -------------------------------------------------------------------------------

Q6 = ['--q', '0', '0', '0', '0', '0', '0']


def _bad_yaml(tmp_path):
    text = (CONFIG / 'mobile_manipulator.yaml').read_text()
    path = tmp_path / 'bad_mass.yaml'
    path.write_text(text.replace('mass: m6', 'mass: -m6'))
    return path


def _invalid_yaml(tmp_path):
    path = tmp_path / 'invalid.yaml'
    path.write_text('name: [unclosed\n')
    return path


ERROR_CASES = [
    (['eval', 'no_such_system', *Q6], ['no_such_system', 'embedded config']),
    (['eval', '/no/such/dir/system.yaml', *Q6], ['system.yaml', 'no such file']),
    (['eval', _bad_yaml, *Q6], ['small_arm.joints[2].link.mass']),
    (['eval', _invalid_yaml, *Q6], ['invalid YAML']),
    (['eval', MOBILE, '--q', '1', '2', '3'], ['--q', '6 values', 'base_x', 'elbow', 'got 3']),
    (['eval', MOBILE, *Q6, '--qd', '1'], ['--qd', '6 values', 'got 1']),
    (['eval', MOBILE, *Q6, '--qdd', *['0'] * 7], ['--qdd', '6 values', 'got 7']),
    (['eval', MOBILE, '--q', '0', '0', '0', '0', '0', 'nan'], ['--q', 'nan', 'finite']),
    (['eval', MOBILE, *Q6, '--qd', '0', '0', '0', '0', '0', 'inf'], ['--qd', 'inf']),
    (['eval', MOBILE, '--q', '0', '0', 'x', '0', '0', '0'], ['--q', "'x'", 'not a number']),
    (['eval', MOBILE, *Q6, '--set', 'm7=1'], ['--set', "'m7'", 'unknown parameter']),
    (['eval', MOBILE, *Q6, '--set', 'm6'], ['--set', 'NAME=VALUE', "'m6'"]),
    (['eval', MOBILE, *Q6, '--set', '=3'], ['--set', 'NAME=VALUE']),
    (['eval', MOBILE, *Q6, '--set', 'm6=heavy'], ['--set', 'm6', 'not a number']),
    (['eval', MOBILE, *Q6, '--set', 'm6=nan'], ['--set', 'm6', 'finite']),
    (['eval', MOBILE, *Q6, '--gravity', '0', '-9.81'], ['--gravity', '3 values']),
    (['eval', MOBILE, *Q6, '--gravity', '0', '0', 'inf'], ['--gravity', 'finite']),
    (['eval', MOBILE], ['--q']),
    (['eval', MOBILE, *Q6, '--method', 'guess'], ['--method', 'guess']),
    ([], ['COMMAND']),
    (['frobnicate'], ['frobnicate']),
    (['derive', MOBILE, '--terms', 'M,Q'], ['--terms', "'Q'"]),
    (['derive', MOBILE, '--format', 'yaml'], ['--format', 'yaml']),
    (['derive', MOBILE, '--terms', 'K', '--timeout', '0'], ['--timeout']),
    (['derive', MOBILE, '--terms', 'K', '--output', '/no/such/dir/out.txt'],
     ['--output', 'out.txt']),
    (['info', 'no_such_system'], ['no_such_system']),
    (['time', MOBILE, '--repeat', '0'], ['--repeat']),
]


@pytest.mark.parametrize('argv, expected', ERROR_CASES)
def test_errors_exit_with_2_and_one_line(capsys, tmp_path, argv, expected):
    """Every user error: status 2, nothing on stdout, one line 'serialdyn: error: ...'."""
    argv = [a(tmp_path) if callable(a) else a for a in argv]
    status, out, err = run(capsys, *argv)
    assert status == 2
    assert out == ''
    assert err.endswith('\n') and err.count('\n') == 1, err
    assert err.startswith('serialdyn: error: ')
    for text in expected:
        assert text in err


# -- fixed joints and armature ------------------------------------------------------------

def test_fixed_joints_and_armature_through_derive_and_eval(capsys, tmp_path):
    """
    A system with fixed joints and armatures: derive's closed form = eval's numbers, and
    eval's M, G = the independent reference model's (test/reference_model.py).
    """
    from reference_model import ReferenceModel
    import systems
    path = tmp_path / 'fixed_joints.yaml'
    path.write_text(yaml.safe_dump(systems.fixed_joints()))
    status, out, err = run(capsys, 'info', path, '--format', 'json')
    assert status == 0, err
    assert [c['name'] for c in json.loads(out)['coordinates']] == ['j1', 'j2', 'j3', 'j4']
    status, out, err = run(capsys, 'derive', path, '--terms', 'G,B', '--format', 'json',
                           '--simplify', 'none')
    assert status == 0, err
    doc = json.loads(out)
    q, qd, _ = random_state(11, 4)
    numeric = _numeric_terms(doc, (q, qd), dict(doc['parameter_values']))
    reference = evaluate(capsys, path, q, qd)
    assert_allclose(numeric['G'].ravel(), reference['G'], rtol=1e-9, atol=1e-9)
    assert_allclose(numeric['B'], np.eye(4), atol=0)
    independent = ReferenceModel(systems.build('fixed_joints'))
    assert_allclose(reference['M'], independent.mass_matrix(q), rtol=1e-9, atol=1e-9)
    assert_allclose(reference['G'], independent.gravity_vector(q), rtol=1e-9, atol=1e-8)


# -- planar inertias and run-time values ------------------------------------------------------

def _planar(tmp_path, strict=False):
    """Return case 5.1 with the spec's planar chassis inertia ({izz: I3z} only)."""
    text = (CONFIG / 'mobile_manipulator.yaml').read_text()
    doc = yaml.safe_load(text)
    chassis = doc['large_arm']['joints'][2]['link']
    chassis['inertia'] = {'ixx': 0, 'iyy': 0, 'izz': 'I3z'}
    if strict:
        doc['strict_inertia'] = True
    path = tmp_path / ('strict.yaml' if strict else 'planar.yaml')
    path.write_text(yaml.safe_dump(doc))
    return path


def test_planar_inertia_loads_with_one_warning_line(capsys, tmp_path):
    """The spec's chassis loads: one warning line naming the field, then the result."""
    status, out, err = run(capsys, 'eval', _planar(tmp_path), *Q6, '--no-cache')
    assert status == 0, err
    assert json.loads(out)['M']
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith('serialdyn: warning: large_arm.joints[2].link.inertia: ')
    assert 'triangle inequality' in lines[0]
    # --set: the warning at the values set, still once
    status, out, err = run(capsys, 'eval', _planar(tmp_path), *Q6, '--no-cache',
                           '--set', 'I3z=2.5')
    assert status == 0 and len(err.splitlines()) == 1, err
    assert 'principal moments are 0, 0, 2.5 with I3z = 2.5' in err


def test_strict_inertia_and_bad_values_are_refused(capsys, tmp_path):
    """strict_inertia refuses the planar chassis; --set values are checked like the file."""
    status, out, err = run(capsys, 'info', _planar(tmp_path, strict=True))
    assert status == 2 and out == '' and err.count('\n') == 1, err
    assert 'large_arm.joints[2].link.inertia' in err and 'strict_inertia' in err
    for setting, words in (('I3z=-1', ['--set', 'large_arm.joints[2].link.inertia',
                                       'positive semi-definite', 'I3z = -1']),
                           ('m5=-2', ['--set', 'small_arm.joints[1].link.mass', '>= 0',
                                      'm5 = -2'])):
        status, out, err = run(capsys, 'eval', MOBILE, *Q6, '--no-cache', '--set', setting)
        assert status == 2 and out == '' and err.count('\n') == 1, err
        for word in words:
            assert word in err, (word, err)


# -- derive -------------------------------------------------------------------------------

def _local_names(doc):
    names = doc['coordinates'] + doc['velocities'] + doc['parameters'] + list(doc['constants'])
    return {name: sympy.Symbol(name) for name in names}


def _numeric_terms(doc, state, values):
    """Evaluate every printed expression of a JSON closed form at a state."""
    local = _local_names(doc)
    subs = {local[k]: v for k, v in values.items()}
    subs.update({local[c]: v for c, v in zip(doc['coordinates'], state[0])})
    subs.update({local[c]: v for c, v in zip(doc['velocities'], state[1])})
    out = {}
    for name, rows in doc['terms'].items():
        out[name] = np.array([[float(parse_expr(text, local_dict=local).xreplace(subs))
                               for text in row] for row in rows])
    return out


@pytest.mark.parametrize('system, terms, level', [
    (MOBILE, 'M_cp,M_LS,M,C,G,K,B', 'fast'),
    (MACRO, 'M_cp,G,K,B', 'fast'),
])
def test_derive_json_expressions_match_eval(capsys, system, terms, level):
    """Every JSON expression, parsed back with sympy, gives eval's number at a state."""
    status, out, err = run(capsys, 'derive', system, '--terms', terms, '--format', 'json',
                           '--simplify', level)
    assert status == 0, err
    doc = json.loads(out)
    assert doc['simplify'] == level and doc['fallbacks'] == []
    assert list(doc['terms']) == terms.split(',')
    values = dict(doc['parameter_values'])
    for name, value in doc['constants'].items():
        assert isinstance(value, float), 'the beam constants of these configs are numbers'
        values[name] = value
    q, qd, _ = random_state(9)
    numeric = _numeric_terms(doc, (q, qd), values)
    reference = evaluate(capsys, system, q, qd)
    for name in doc['terms']:
        expected = reference['blocks'][name] if name.startswith('M_') else reference[name]
        expected = np.array(expected)
        if name == 'G':
            expected = expected.reshape(-1, 1)
        assert numeric[name].shape == expected.shape, name
        assert_allclose(numeric[name], expected, rtol=1e-9, atol=1e-9, err_msg=name)


def test_derive_text_uses_the_paper_short_forms(capsys):
    """Text output reads like the paper: q1..q6, C5, S34, C56, powers as ^."""
    status, out, err = run(capsys, 'derive', MOBILE, '--terms', 'M_cp,M_LS')
    assert status == 0, err
    assert '# coordinates: q1 = base_x, q2 = base_y, q3 = base_yaw, q4 = shoulder_yaw, ' \
        'q5 = shoulder_pitch, q6 = elbow' in out
    lines = dict(line.split(' = ', 1) for line in out.splitlines()
                 if line and not line.startswith('#'))
    assert lines['M_CP11'] == '-S34*(C5*L5*m6 + C5*L5c*m5 + C56*L6c*m6)'
    assert lines['M_CP33'] == '-L3*L6c*S4*S56*m6'
    assert lines['M_LS11'] == 'm5 + m6'
    assert lines['M_LS12'] == '0'
    assert 'C5^2*I5y' in lines['M_LS33'] and '**' not in out
    assert 'M_LS21' not in lines, 'entries below the diagonal of a symmetric term'
    body = [line for line in out.splitlines() if not line.startswith('#')]
    assert not any('cos(' in line or 'sin(' in line for line in body)


def test_derive_text_of_the_flexible_case_names_the_beam_constants(capsys):
    """5.2 text lists the beam constants (she[i] = ralf_link<i>_tip1) and their values."""
    status, out, err = run(capsys, 'derive', MACRO, '--terms', 'M_cp,K')
    assert status == 0, err
    assert '# constant ralf_link1_tip1 = 2.0' in out and 'she[i]' in out
    assert '# coordinates: q1 = ralf_joint1, q2 = ralf_joint2, q3 = ralf_link1_mode1, ' \
        'q4 = ralf_link2_mode1, q5 = sam_joint1, q6 = sam_joint2' in out
    lines = dict(line.split(' = ', 1) for line in out.splitlines()
                 if line and not line.startswith('#'))
    assert lines['M_CP42'].startswith('C56*l4c*m4*ralf_link2_tip1 + ')
    assert lines['K33'] == 'EI1*ralf_link1_stiff11/l1^3'


def test_derive_text_names_velocities_qd(capsys):
    """The Coriolis matrix is printed in qd1..qdN."""
    status, out, err = run(capsys, 'derive', MOBILE, '--terms', 'C', '--simplify', 'none')
    assert status == 0, err
    lines = dict(line.split(' = ', 1) for line in out.splitlines()
                 if line and not line.startswith('#'))
    assert lines['C11'] == '0'
    assert 'qd5' in lines['C55'] and 'qd6' in lines['C55']
    assert '_dot' not in out


def test_derive_latex_has_matrix_and_entries(capsys):
    """Print LaTeX: a bmatrix per term and an align* line per entry."""
    status, out, err = run(capsys, 'derive', MOBILE, '--terms', 'M_cp,G', '--format', 'latex')
    assert status == 0, err
    assert out.count(r'\begin{bmatrix}') == 2
    assert r'M_{cp} = \begin{bmatrix}' in out and r'M_{cp,31} &= ' in out
    assert r'\sin{\left(q_{3} + q_{4} \right)}' in out


def test_derive_python_module_matches_eval(capsys, tmp_path):
    """The generated Python module (written with --output) gives eval's numbers."""
    path = tmp_path / 'mobile_terms.py'
    status, out, err = run(capsys, 'derive', MOBILE, '--terms', 'M,C,G,B', '--format',
                           'python', '--simplify', 'none', '--output', path)
    assert status == 0, err
    assert out == ''
    spec = importlib.util.spec_from_file_location('mobile_terms', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)                 # run the generated code it is made for
    q, qd, _ = random_state(10)
    reference = evaluate(capsys, MOBILE, q, qd)
    for name in ('M', 'C', 'G', 'B'):
        value = np.array(getattr(module, name)(list(q), list(qd)), dtype=float)
        expected = np.array(reference[name])
        assert_allclose(value.reshape(expected.shape), expected, rtol=1e-10, atol=1e-10)
    assert module.COORDINATES == tuple(MOBILE_COORDINATES)


def test_derive_direct_method_prints_the_same_closed_form(capsys):
    """Print equal expressions by both derive methods (checked numerically)."""
    docs = []
    for method in ('composed', 'direct'):
        status, out, err = run(capsys, 'derive', MOBILE, '--terms', 'M,G', '--format', 'json',
                               '--method', method)
        assert status == 0, err
        docs.append(json.loads(out))
    q, qd, _ = random_state(11)
    values = docs[0]['parameter_values']
    a, b = (_numeric_terms(d, (q, qd), values) for d in docs)
    for name in ('M', 'G'):
        assert_allclose(a[name], b[name], rtol=1e-10, atol=1e-10)


# -- info and time -------------------------------------------------------------------------

def test_info_lists_coordinates_parameters_and_constants(capsys):
    """Info shows the coordinates in model order, the actuated joints and beam constants."""
    status, out, err = run(capsys, 'info', MACRO)
    assert status == 0, err
    for k, name in enumerate(['ralf_joint1', 'ralf_joint2', 'ralf_link1_mode1',
                              'ralf_link2_mode1', 'sam_joint1', 'sam_joint2'], start=1):
        assert f'q{k}' in out and name in out
    assert 'actuated joints (4, the columns of B): ralf_joint1, ralf_joint2, sam_joint1, ' \
        'sam_joint2' in out
    assert 'EI1' in out and 'ralf_link1_tip1' in out
    status, out, err = run(capsys, 'info', MACRO, '--format', 'json')
    info = json.loads(out)
    assert info['constants']['ralf_link1_tip1']['value'] == '2.0'
    assert info['parameters']['m3'] == 5.0


def test_time_prints_a_table_of_both_routes(capsys):
    """Time prints a row per route (no assertion on the times themselves)."""
    status, out, err = run(capsys, 'time', MOBILE, '--repeat', '1')
    assert status == 0, err
    rows = [line.split() for line in out.splitlines()
            if line.split()[:1] in (['composed'], ['composed*'], ['direct'])]
    assert [r[0] for r in rows] == ['composed', 'composed*', 'direct']
    assert all(len(r) == 4 and all(math.isfinite(float(x)) for x in r[1:]) for r in rows)
    status, out, err = run(capsys, 'time', MOBILE, '--repeat', '1', '--format', 'json')
    doc = json.loads(out)
    assert set(doc['seconds']) == {'composed', 'composed_cached', 'direct'}


def test_help_exits_with_0(capsys):
    """--help prints the usage and returns 0."""
    status, out, _ = run(capsys, '--help')
    assert status == 0 and 'eval' in out and 'derive' in out


def test_cache_list_of_an_empty_directory(capsys, tmp_path):
    """List an empty (or missing) cache directory with cache list."""
    status, out, err = run(capsys, 'cache', 'list', '--cache-dir', tmp_path / 'none')
    assert status == 0, err
    assert '0 entries' in out


def test_bench_forwards_its_arguments(capsys):
    """Pass the bench arguments to the benchmark runner (here: its --help)."""
    status, out, _ = run(capsys, 'bench', '--help')
    assert status == 0 and '--quick' in out
