"""
Identification of a payload from recorded joint states: synthetic data of case 5.1.

The efforts are computed here from the plant's ``NumericModel.generalized_forces`` (the
compiled terms, not the regressor) along a smooth trajectory with analytic rates, written
as the CSV the command reads; ``serialdyn identify`` must recover the plant's ``m6`` and
``m6*L6c`` while the model it starts from has the description's values.
"""

import contextlib
import io
import json

import numpy as np
from numpy.testing import assert_allclose
import pytest

from serialdyn_ros.cli import main
from serialdyn_ros.core.evaluate import compile_model
from serialdyn_ros.core.identification import (IdentificationError, read_csv,
                                               savitzky_golay)
from serialdyn_ros.core.pipeline import symbolic_model
import systems

PLANT = {'m6': 3.75, 'L6c': 0.23}     # 50 % heavier than the description's 2.5 kg


def trajectory(times, size, seed=4):
    """Return q, qd, qdd (S x N): sums of three sines per coordinate (analytic rates)."""
    rng = np.random.default_rng(seed)
    amplitude = rng.uniform(0.2, 0.8, (3, size))
    frequency = rng.uniform(0.5, 3.0, (3, size))     # rad/s
    phase = rng.uniform(0.0, 2 * np.pi, (3, size))
    t = np.asarray(times)[:, None, None]
    angle = frequency * t + phase
    q = (amplitude * np.sin(angle)).sum(axis=1)
    qd = (amplitude * frequency * np.cos(angle)).sum(axis=1)
    qdd = (-amplitude * frequency ** 2 * np.sin(angle)).sum(axis=1)
    return q, qd, qdd


@pytest.fixture(scope='module')
def recording(tmp_path_factory):
    system = systems.build('case51')
    plant = compile_model(symbolic_model(system), 'lambda').with_values(PLANT)
    times = np.arange(0.0, 10.0, 1e-3)
    q, qd, qdd = trajectory(times, plant.size)
    forces = np.array([plant.generalized_forces(a, b, c) for a, b, c in zip(q, qd, qdd)])
    effort = np.linalg.lstsq(plant.input_matrix(), forces.T, rcond=None)[0].T
    folder = tmp_path_factory.mktemp('identify')
    paths = {}
    for name, with_velocity in (('full', True), ('positions', False)):
        header = (['time'] + [f'pos.{c}' for c in plant.coordinates]
                  + ([f'vel.{c}' for c in plant.coordinates] if with_velocity else [])
                  + [f'eff.{j}' for j in plant.actuated])
        columns = [times[:, None], q] + ([qd] if with_velocity else []) + [effort]
        path = folder / f'{name}.csv'
        np.savetxt(path, np.hstack(columns), delimiter=',', header=','.join(header),
                   comments='', fmt='%.17g')
        paths[name] = str(path)
    return paths


def identify(path, *extra):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(['identify', 'mobile_manipulator', '--input', path,
                     '--parameters', 'm6,L6c', '--format', 'json', *extra])
    assert code == 0
    return json.loads(out.getvalue())


@pytest.mark.parametrize('kind', ['full', 'positions'])
def test_identify_recovers_the_payload_noise_free(recording, kind):
    result = identify(recording[kind])
    base = {b['name']: b['estimate'] for b in result['base_parameters']}
    assert set(base) == {'m6', 'm6*L6c', 'm6*L6c**2'}
    m6, L6c = PLANT['m6'], PLANT['L6c']
    assert_allclose(base['m6'], m6, rtol=1e-6)
    assert_allclose(base['m6*L6c'], m6 * L6c, rtol=1e-6)
    assert_allclose(base['m6*L6c**2'], m6 * L6c ** 2, rtol=1e-5)
    parameters = result['parameters']
    assert_allclose(parameters['m6']['estimate'], m6, rtol=1e-6)
    assert_allclose(parameters['L6c']['estimate'], L6c, rtol=1e-6)
    assert parameters['m6']['standard_error'] < 1e-6 * m6
    assert result['undetermined'] == []
    assert result['condition_number'] > 1.0
    # The values to pass on: --set NAME=VALUE and the node's values.* parameters.
    assert result['values'] == {'values.m6': parameters['m6']['estimate'],
                                'values.L6c': parameters['L6c']['estimate']}
    settings = dict(item.split('=') for item in result['set'])
    assert_allclose(float(settings['m6']), m6, rtol=1e-6)
    assert result['filter']['kind'] == 'savitzky-golay'


def test_identify_text_output_and_refusals(recording, tmp_path, capsys):
    assert main(['identify', 'mobile_manipulator', '--input', recording['full'],
                 '--parameters', 'm6,L6c']) == 0
    text = capsys.readouterr().out
    assert 'condition number' in text and '--set m6=' in text
    bad = tmp_path / 'bad.csv'
    bad.write_text('time,pos.base_x\n0,0\n')
    assert main(['identify', 'mobile_manipulator', '--input', str(bad),
                 '--parameters', 'm6']) == 2
    assert 'missing column(s) pos.base_y' in capsys.readouterr().err
    assert main(['identify', 'mobile_manipulator', '--input', recording['full'],
                 '--parameters', 'm9']) == 2
    assert 'unknown parameter' in capsys.readouterr().err


def test_savitzky_golay_is_exact_on_polynomials_and_zero_phase():
    step = 0.01
    t = np.arange(0.0, 1.0, step)
    x = (1 + 2 * t - 3 * t ** 2 + 0.5 * t ** 4)[:, None]
    window, order = 11, 4
    middle = t[window // 2:len(t) - window // 2]
    assert_allclose(savitzky_golay(x, window, order, 0, step)[:, 0],
                    1 + 2 * middle - 3 * middle ** 2 + 0.5 * middle ** 4, atol=1e-12)
    assert_allclose(savitzky_golay(x, window, order, 1, step)[:, 0],
                    2 - 6 * middle + 2 * middle ** 3, atol=1e-9)
    assert_allclose(savitzky_golay(x, window, order, 2, step)[:, 0],
                    -6 + 6 * middle ** 2, atol=1e-6)
    with pytest.raises(IdentificationError, match='odd'):
        savitzky_golay(x, 10, 3, 0, step)


def test_savitzky_golay_evaluated_off_centre_is_exact_on_polynomials():
    """The fit read ``at`` samples after the centre: the polynomial at t + at * step."""
    step = 0.01
    t = np.arange(0.0, 1.0, step)
    x = (1 + 2 * t - 3 * t ** 2 + 0.5 * t ** 4)[:, None]
    window, order, at = 11, 4, 0.5
    later = t[window // 2:len(t) - window // 2] + at * step
    assert_allclose(savitzky_golay(x, window, order, 0, step, at)[:, 0],
                    1 + 2 * later - 3 * later ** 2 + 0.5 * later ** 4, atol=1e-12)
    assert_allclose(savitzky_golay(x, window, order, 1, step, at)[:, 0],
                    2 - 6 * later + 2 * later ** 3, atol=1e-9)
    with pytest.raises(IdentificationError, match='outside its window'):
        savitzky_golay(x, window, order, 0, step, 5.5)


def test_efforts_held_half_a_step_are_read_at_their_time():
    """
    Efforts stamped with the next state (as sim_node's lockstep loop publishes them): the
    effort of time t - h/2 is stamped t.  With ``effort_delay = h/2`` the payload comes out
    exact; read at their stamps, the efforts lag the states and bias it.
    """
    from serialdyn_ros.core.identification import identify_recording, Recording
    from serialdyn_ros.core.regressor import Regressor
    model = symbolic_model(systems.build('case51'))
    numeric = compile_model(model, 'lambda')
    plant = numeric.with_values(PLANT)
    step = 1e-3
    times = np.arange(0.0, 3.0, step)
    q, qd, qdd = trajectory(times, plant.size, seed=5)
    earlier = trajectory(times - step / 2, plant.size, seed=5)
    forces = np.array([plant.generalized_forces(a, b, c) for a, b, c in zip(*earlier)])
    effort = np.linalg.lstsq(plant.input_matrix(), forces.T, rcond=None)[0].T
    recording = Recording(times, q, qd, effort)
    regressor = Regressor(model, ['m6', 'L6c'])
    errors = {}
    for delay in (step / 2, 0.0):
        result = identify_recording(regressor, numeric, recording, effort_delay=delay)
        assert result.filter['effort_delay'] == delay
        found = {name: value for name, (value, _) in result.physical.items()}
        errors[delay] = max(abs(found['m6'] / PLANT['m6'] - 1),
                            abs(found['L6c'] / PLANT['L6c'] - 1))
    assert errors[step / 2] < 1e-7, errors
    assert errors[0.0] > 100 * errors[step / 2], errors


def test_read_csv_sorts_and_drops_repeated_times(tmp_path):
    path = tmp_path / 'r.csv'
    path.write_text('time,pos.a,eff.a\n0.2,2,20\n0.1,1,10\n0.1,1,10\n')
    recording = read_csv(str(path), ['a'], ['a'])
    assert_allclose(recording.time, [0.1, 0.2])
    assert_allclose(recording.position[:, 0], [1, 2])
    assert np.all(np.isnan(recording.velocity))


def test_identify_reads_joint_states_from_mcap(tmp_path):
    """The same payload from an MCAP of /joint_states (the ros2 profile, CDR messages)."""
    writer_module = pytest.importorskip('mcap_ros2.writer')
    from serialdyn_ros.ros.record import message_definition
    system = systems.build('case51')
    plant = compile_model(symbolic_model(system), 'lambda').with_values(PLANT)
    times = np.arange(0.0, 4.0, 1e-3)
    q, qd, qdd = trajectory(times, plant.size, seed=9)
    forces = np.array([plant.generalized_forces(a, b, c) for a, b, c in zip(q, qd, qdd)])
    effort = np.linalg.lstsq(plant.input_matrix(), forces.T, rcond=None)[0].T
    path = tmp_path / 'run.mcap'
    with open(path, 'wb') as stream:
        writer = writer_module.Writer(stream)
        schema = writer.register_msgdef('sensor_msgs/msg/JointState',
                                        message_definition('sensor_msgs/msg/JointState'))
        names = list(reversed(plant.coordinates))        # any order: matched by name
        order = [plant.coordinates.index(n) for n in names]
        for k, t in enumerate(times):
            stamp = int(round((100.0 + t) * 1e9))
            writer.write_message('/joint_states', schema, {
                'header': {'stamp': {'sec': stamp // 10 ** 9,
                                     'nanosec': stamp % 10 ** 9}, 'frame_id': ''},
                'name': names, 'position': q[k, order].tolist(),
                'velocity': qd[k, order].tolist(), 'effort': effort[k, order].tolist()},
                log_time=stamp, publish_time=stamp)
        writer.finish()
    result = identify(str(path))
    assert_allclose(result['parameters']['m6']['estimate'], PLANT['m6'], rtol=1e-6)
    assert_allclose(result['parameters']['L6c']['estimate'], PLANT['L6c'], rtol=1e-6)


def test_a_stray_stamp_splits_the_recording_and_the_longest_stretch_is_used():
    """A first message stamped before the clock started (as in a demo recording)."""
    from serialdyn_ros.core.identification import filtered_states, Recording
    time = np.concatenate([[1e-3], 1800.0 + 1e-3 * np.arange(200)])
    x = np.sin(time - time[1])[:, None]
    x[0] = 5.0
    recording = Recording(time, x, np.full_like(x, np.nan), x.copy())
    t, Q, QD, QDD, effort, notes = filtered_states(recording, window=11, order=3)
    assert len(t) == 200 - 10 and t[0] == time[6]
    assert_allclose(Q[:, 0], np.sin(t - time[1]), atol=1e-6)
    assert_allclose(QD[:, 0], np.cos(t - time[1]), atol=1e-5)
    assert any('1 gap(s)' in n and '200 of 201 samples' in n for n in notes)


def test_inertias_folded_into_base_parameters_are_solved_for(recording):
    """I6z + m6*L6c**2 and I6y + m6*L6c**2 are base parameters; m6, L6c known give I6z, I6y."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(['identify', 'mobile_manipulator', '--input', recording['full'],
                     '--parameters', 'm6,L6c,I6z,I6y', '--format', 'json']) == 0
    result = json.loads(out.getvalue())
    names = {b['name'] for b in result['base_parameters']}
    assert {'I6z + m6*L6c**2', 'I6y + m6*L6c**2'} <= names
    assert result['dropped']['dependent'] == ['m6*L6c**2']
    found = {k: v['estimate'] for k, v in result['parameters'].items()}
    description = systems.build('case51').parameters
    assert_allclose(found['m6'], PLANT['m6'], rtol=1e-6)
    assert_allclose(found['L6c'], PLANT['L6c'], rtol=1e-6)
    assert_allclose(found['I6z'], float(description['I6z']), rtol=1e-5)
    assert_allclose(found['I6y'], float(description['I6y']), rtol=1e-5)


def test_standard_errors_of_the_parameters_are_first_order_propagation():
    """sqrt(g^T C g) with C = e_k e_k^T is |d parameter / d base_k|: finite differences."""
    from serialdyn_ros.core.identification import _physical
    from serialdyn_ros.core.regressor import Regressor
    model = symbolic_model(systems.build('case51'))
    regressor = Regressor(model, ['m6', 'L6c', 'I6z', 'I6y'])
    base = regressor.base_parameters(compile_model(model, 'lambda'))
    assert 'I6z + m6*L6c**2' in base.labels      # the folded route is exercised too
    values = {'m6': 3.0, 'L6c': 0.3, 'I6z': 0.05, 'I6y': 0.06}
    estimate = base.values(regressor.parameter_values(values))
    r = base.rank
    exact, undetermined = _physical(regressor, base, estimate, np.zeros((r, r)))
    assert undetermined == ()
    assert_allclose([exact[n][0] for n in values], list(values.values()), rtol=1e-12)
    for k in range(r):
        unit = np.zeros((r, r))
        unit[k, k] = 1.0
        errors, _ = _physical(regressor, base, estimate, unit)
        h = 1e-6 * max(1.0, abs(estimate[k]))
        up, down = estimate.copy(), estimate.copy()
        up[k] += h
        down[k] -= h
        plus, _ = _physical(regressor, base, up, unit)
        minus, _ = _physical(regressor, base, down, unit)
        for name in values:
            slope = (plus[name][0] - minus[name][0]) / (2 * h)
            assert_allclose(errors[name][1], abs(slope), rtol=1e-5, atol=1e-9)
