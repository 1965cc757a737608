"""
Test ``serialdyn plot`` and :mod:`serialdyn_ros.core.plotting`.

The heat map is checked by routes other than the one that drew it: its image array must
equal the mass matrix of the *direct* derivation (the plot uses the composed one), the
outlined rectangles must sit where the description's large/small coordinate counts put
them and hold what ``NumericModel.blocks`` (a separate kernel) returns, and ``--set`` must
change the drawn matrix the way physics says (the base's mass entry is the total mass).
PNG files are read back with PIL; tracking records are written, read back and drawn from
synthetic signals.
"""

import json
import os
from pathlib import Path
import sys

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

from serialdyn_ros import cli
from serialdyn_ros.core import plotting
from serialdyn_ros.core.pipeline import build_model

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
MOBILE = 'mobile_manipulator'
MACRO = 'macro_micro'
MACRO_JOINTS = ['ralf_joint1', 'ralf_joint2', 'sam_joint1', 'sam_joint2']


def run(capsys, *argv):
    """Run ``serialdyn argv`` in this process; return (status, stdout, stderr)."""
    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture(scope='module')
def mpl():
    """Return matplotlib (skip the drawing tests without it)."""
    return pytest.importorskip('matplotlib')


@pytest.fixture(scope='module')
def macro():
    """Return the system, composed and direct numeric models of the macro/micro case."""
    system = cli.load(MACRO)
    return (system, build_model(system, method='composed', backend='llvm').model,
            build_model(system, method='direct', backend='llvm').model)


def _check_png(path: Path, min_width: int = 500, min_height: int = 350):
    from PIL import Image
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        assert image.format == 'PNG'
        width, height = image.size
        assert min_width <= width <= 5000 and min_height <= height <= 5000
        colours = image.convert('RGB').getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 50  # not blank


# -- the mass matrix ------------------------------------------------------------------------

def test_heat_map_pixels_are_the_mass_matrix_and_blocks_are_outlined(mpl, macro):
    system, composed, direct = macro
    rng = np.random.default_rng(20240611)
    q = rng.uniform(-0.8, 0.8, composed.size)
    figure = plotting.inertia_figure(composed, q)
    axes = figure.axes[0]
    image = axes.get_images()[0]
    drawn = np.asarray(image.get_array(), dtype=float)
    assert_allclose(drawn, direct.mass_matrix(q), rtol=1e-10, atol=1e-10)

    names = list(system.coordinate_names)
    assert [t.get_text() for t in axes.get_xticklabels()] == names
    assert [t.get_text() for t in axes.get_yticklabels()] == names
    n_large = len(system.large_arm.coordinate_names)
    n_small = len(system.small_arm.coordinate_names)
    assert (n_large, n_small) == (4, 2)
    rectangles = {p.get_gid(): p for p in axes.patches if (p.get_gid() or '').startswith('b')}
    expected = {  # gid: (first row, first column, rows, columns)
        'block:M_L+M_LS': (0, 0, n_large, n_large),
        'block:M_cp': (0, n_large, n_large, n_small),
        'block:M_cp^T': (n_large, 0, n_small, n_large),
        'block:M_S': (n_large, n_large, n_small, n_small),
    }
    assert sorted(rectangles) == sorted(expected)
    for gid, (row, column, rows, columns) in expected.items():
        patch = rectangles[gid]
        assert_allclose(patch.get_xy(), (column - 0.5, row - 0.5))
        assert (patch.get_width(), patch.get_height()) == (columns, rows)
    blocks = composed.blocks(q)
    assert_allclose(drawn[:n_large, :n_large], blocks['M_L'] + blocks['M_LS'], rtol=1e-10)
    assert_allclose(drawn[:n_large, n_large:], blocks['M_cp'], rtol=1e-10)
    assert_allclose(drawn[n_large:, :n_large], blocks['M_cp'].T, rtol=1e-10)
    assert_allclose(drawn[n_large:, n_large:], blocks['M_S'], rtol=1e-10)
    labels = {t.get_gid(): t.get_text() for t in axes.texts if t.get_gid()}
    assert labels['label:M_cp'] == r'$M_{cp}$'
    assert labels['label:M_S'] == r'$M_S$'

    # the colours: diverging map, centred on zero, symmetric-log norm
    norm = image.norm
    assert isinstance(norm, mpl.colors.SymLogNorm)
    largest = np.abs(drawn).max()
    assert_allclose((norm.vmin, norm.vmax), (-largest, largest))
    assert_allclose(norm(0.0), 0.5)
    assert image.get_cmap().name == plotting.COLORMAP

    # the second panel: M_L/S alone, on the large coordinates
    coupling = figure.axes[1]
    assert_allclose(coupling.get_images()[0].get_array(), blocks['M_LS'], rtol=1e-10)
    assert ([t.get_text() for t in coupling.get_yticklabels()]
            == list(system.large_arm.coordinate_names))
    assert f'{MACRO}: mass matrix at q = (' in figure.get_suptitle()


def test_single_panel_and_state_checks(mpl, macro):
    _, composed, _ = macro
    figure = plotting.inertia_figure(composed, coupling_panel=False)
    images = [a for a in figure.axes if a.get_images()]
    assert len(images) == 1
    assert_allclose(images[0].get_images()[0].get_array(),
                    composed.mass_matrix(np.zeros(composed.size)))
    with pytest.raises(ValueError, match='q must have 6 values'):
        plotting.inertia_figure(composed, [0.0, 1.0])


def test_symlog_threshold_spans_the_entries():
    matrix = np.array([[600.0, 1e-14], [-0.1, 3.0]])
    assert plotting.symlog_threshold(matrix) == pytest.approx(0.1)
    assert plotting.symlog_threshold(np.zeros((2, 2))) == 1.0
    assert plotting.symlog_threshold(np.array([[1.0, 1e-8]])) == pytest.approx(1e-6)


def test_cli_writes_a_png_of_m(mpl, capsys, tmp_path):
    output = tmp_path / 'macro.png'
    status, out, err = run(capsys, 'plot', MACRO, '--q', '0.3', '-0.5', '1e-2', '-2e-2',
                           '0.4', '0.2', '--output', output)
    assert (status, err) == (0, '')
    assert out == f'{output}\n'
    _check_png(output)


def test_cli_default_output_name(mpl, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    status, out, err = run(capsys, 'plot', MOBILE)
    assert (status, err) == (0, '')
    assert out == f'{MOBILE}-inertia.png\n'
    _check_png(tmp_path / f'{MOBILE}-inertia.png')


def test_cli_set_changes_the_drawn_matrix_as_physics_says(mpl, capsys, tmp_path, monkeypatch):
    drawn = []
    save = plotting.save_figure

    def keep(figure, path):
        drawn.append(np.asarray(figure.axes[0].get_images()[0].get_array(), dtype=float))
        return save(figure, path)

    monkeypatch.setattr(plotting, 'save_figure', keep)
    system = cli.load(MOBILE)
    masses = system.parameters['m3'] + system.parameters['m5'] + system.parameters['m6']
    for extra in ([], ['--set', 'm3=70', 'm6=1.5']):
        status, _, err = run(capsys, 'plot', MOBILE, '-o', tmp_path / 'm.png', *extra)
        assert (status, err) == (0, '')
    before, after = drawn
    # the base translates every body: M[base_x, base_x] is the total mass
    assert_allclose(before[0, 0], masses, rtol=1e-12)
    assert_allclose(after[0, 0], masses + 10.0 - 1.0, rtol=1e-12)


@pytest.mark.parametrize('argv, message', [
    (['--q', '1', '2'], '--q: expected 6 values, one per coordinate'),
    (['--set', 'nope=1'], "--set: unknown parameter 'nope'"),
    (['-o', 'plot.svg'], "--output: 'plot.svg' must end in .png"),
    (['--input', 'run.json'], '--input: applies to --what tracking only'),
    (['--what', 'tracking'], '--what tracking needs --input RUN.json'),
    (['--what', 'tracking', '--q', '0'], '--q: applies to --what inertia only'),
    (['--what', 'tracking', '--input', 'no-such.json'], "--input: cannot read 'no-such.json'"),
    (['--what', 'surface'], "argument --what: invalid choice: 'surface'"),
])
def test_cli_usage_errors(mpl, capsys, tmp_path, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    status, out, err = run(capsys, 'plot', MOBILE, *argv)
    assert status == 2 and out == ''
    assert err.startswith('serialdyn: error: ') and err.count('\n') == 1
    assert message in err
    assert not list(tmp_path.glob('*.png'))


def test_cli_unwritable_output(mpl, capsys, tmp_path):
    status, _, err = run(capsys, 'plot', MOBILE, '-o', tmp_path / 'missing' / 'm.png')
    assert status == 2
    assert err.startswith("serialdyn: error: --output: cannot write '") and 'm.png' in err


# -- tracking -------------------------------------------------------------------------------

def _signals(samples=200):
    time = np.linspace(0.0, 2.0, samples)
    desired = np.stack([np.sin((k + 1) * time) for k in range(len(MACRO_JOINTS))], axis=1)
    lag = (1.0 - np.exp(-4.0 * time))[:, None]
    measured = desired * lag + 0.01 * np.cos(7.0 * time)[:, None]
    return time, desired, measured


def test_tracking_record_round_trip_and_figure(mpl, tmp_path):
    time, desired, measured = _signals()
    mask = os.umask(0o022)
    try:
        path = plotting.write_tracking_record(tmp_path / 'run.json', time, MACRO_JOINTS,
                                              desired, measured, units=['rad'] * 4)
    finally:
        os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o644  # readable by others, like any output
    assert [f.name for f in tmp_path.iterdir()] == ['run.json']  # no temporary left
    document = json.loads(path.read_text())
    assert sorted(document) == ['desired', 'joints', 'measured', 'time', 'units']
    assert np.asarray(document['desired']).shape == (len(time), len(MACRO_JOINTS))
    record = plotting.read_tracking_record(path)
    assert record.joints == tuple(MACRO_JOINTS)
    assert_array_equal(record.time, time)
    assert_array_equal(record.desired, desired)
    assert_array_equal(record.measured, measured)

    figure = plotting.tracking_figure(record)
    lines = {line.get_gid(): line for axes in figure.axes for line in axes.get_lines()
             if line.get_gid()}
    for k, joint in enumerate(MACRO_JOINTS):
        for kind, values in (('desired', desired[:, k]), ('measured', measured[:, k]),
                             ('error', desired[:, k] - measured[:, k])):
            line = lines[f'{kind}:{joint}']
            assert_array_equal(line.get_xdata(), time)
            assert_allclose(line.get_ydata(), values, rtol=0, atol=1e-15)
    rms = np.sqrt(np.mean((desired[:, 0] - measured[:, 0]) ** 2))
    titles = [a.get_title() for a in figure.axes]
    assert any(f'RMS {rms:.3g}' in t for t in titles)
    output = plotting.save_figure(figure, tmp_path / 'run.png')
    _check_png(output)


def test_cli_tracking_png(mpl, capsys, tmp_path):
    time, desired, measured = _signals(20)
    record = plotting.write_tracking_record(tmp_path / 'run.json', time, MACRO_JOINTS[2:],
                                            desired[:, 2:], measured[:, 2:])
    output = tmp_path / 'track.png'
    status, out, err = run(capsys, 'plot', MACRO, '--what', 'tracking', '--input', record,
                           '-o', output)
    assert (status, err) == (0, '')
    assert out == f'{output}\n'
    _check_png(output, min_height=300)


def _good_document():
    return {'time': [0.0, 0.1, 0.2], 'joints': ['sam_joint1', 'sam_joint2'],
            'desired': [[0.0, 0.0], [0.1, 0.2], [0.2, 0.4]],
            'measured': [[0.0, 0.0], [0.05, 0.1], [0.15, 0.3]], 'extra': 'ignored'}


@pytest.mark.parametrize('change, message', [
    (lambda d: d.pop('measured'), 'missing key(s): measured'),
    (lambda d: d['desired'].pop(), 'desired has 2 rows, expected 3'),
    (lambda d: d['measured'][1].append(1.0), 'measured[1] has 3 values, expected 2 (one per '
                                             'joint: sam_joint1, sam_joint2)'),
    (lambda d: d['desired'][2].__setitem__(1, 'x'), 'desired[2][1] (sam_joint2) must be a '
                                                    'number, got str'),
    (lambda d: d['time'].__setitem__(2, 0.05), 'time[2] = 0.05 is before time[1] = 0.1'),
    (lambda d: d.__setitem__('time', []), 'time is empty'),
    (lambda d: d.__setitem__('joints', ['sam_joint1', 'sam_joint1']),
     'joints: sam_joint1 listed more than once'),
    (lambda d: d.__setitem__('joints', ['sam_joint1', 'elbow']),
     'joint(s) elbow are not joints of macro_micro'),
    (lambda d: d.__setitem__('units', ['rad']), 'units has 1 entries, expected 2'),
])
def test_cli_rejects_bad_records(mpl, capsys, tmp_path, change, message):
    document = _good_document()
    change(document)
    path = tmp_path / 'run.json'
    path.write_text(json.dumps(document))
    status, out, err = run(capsys, 'plot', MACRO, '--what', 'tracking', '--input', path,
                           '-o', tmp_path / 'x.png')
    assert status == 2 and out == ''
    assert err.startswith(f'serialdyn: error: --input {str(path)!r}: ')
    assert err.count('\n') == 1
    assert message in err
    assert not (tmp_path / 'x.png').exists()


def test_non_finite_and_invalid_json_records(tmp_path):
    path = tmp_path / 'run.json'
    path.write_text('{"time": [0.0], "joints": ["a"], "desired": [[NaN]], "measured": [[0]]}')
    with pytest.raises(plotting.TrackingRecordError,
                       match=r'desired\[0\]\[0\] \(a\) must be finite'):
        plotting.read_tracking_record(path)
    path.write_text('{"time": [0.0], ')
    with pytest.raises(plotting.TrackingRecordError, match='not valid JSON'):
        plotting.read_tracking_record(path)
    path.write_bytes(b'\x89PNG\xff\xfe')
    with pytest.raises(plotting.TrackingRecordError, match='not UTF-8'):
        plotting.read_tracking_record(path)
    with pytest.raises(plotting.TrackingRecordError, match='measured'):
        plotting.write_tracking_record(path, [0.0], ['a'], [[0.0]], [[np.inf]])


def test_extra_keys_are_written_and_ignored_by_the_reader(tmp_path):
    """A record may carry more keys; they cannot replace its own or hold NaN."""
    path = plotting.write_tracking_record(tmp_path / 'run.json', [0.0, 0.5], ['a'],
                                          [[1.0], [2.0]], [[1.5], [2.0]],
                                          extra={'stamp_origin': 1.7e9, 'run': 'x'})
    document = json.loads(path.read_text())
    assert (document['stamp_origin'], document['run']) == (1.7e9, 'x')
    record = plotting.read_tracking_record(path)
    assert_allclose(record.error, [[-0.5], [0.0]])
    with pytest.raises(plotting.TrackingRecordError, match="extra: 'time' is a key of"):
        plotting.write_tracking_record(path, [0.0], ['a'], [[0.0]], [[0.0]],
                                       extra={'time': [1.0]})
    with pytest.raises(plotting.TrackingRecordError, match='extra: not a finite JSON'):
        plotting.write_tracking_record(path, [0.0], ['a'], [[0.0]], [[0.0]],
                                       extra={'stamp_origin': float('nan')})
    assert json.loads(path.read_text()) == document  # the failed writes left it as it was


# -- without matplotlib ---------------------------------------------------------------------

def test_missing_matplotlib_is_a_clear_error(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, 'matplotlib', None)  # import matplotlib now fails
    output = tmp_path / 'm.png'
    status, out, err = run(capsys, 'plot', MOBILE, '-o', output)
    assert (status, out) == (2, '')
    assert err == ('serialdyn: error: plotting needs matplotlib: pip install matplotlib '
                   "(or pip install 'serialdyn_ros[plot]')\n")
    assert not output.exists()
    with pytest.raises(plotting.PlottingUnavailable, match='plotting needs matplotlib'):
        plotting.tracking_figure(plotting.record_from_document(_good_document()))
    # writing a record needs no matplotlib
    plotting.write_tracking_record(tmp_path / 'run.json', [0.0], ['a'], [[0.0]], [[0.0]])


def _modal_record(path, amplitude):
    time = np.linspace(0.0, 2.0, 201)
    joints = np.zeros((time.size, len(MACRO_JOINTS)))
    modal = np.column_stack([amplitude * np.exp(-time) * np.sin(5 * time),
                             0.1 * amplitude * np.sin(30 * time)])
    plotting.write_tracking_record(
        path, time, MACRO_JOINTS, joints, joints, extra={
            'modal': {'names': ['ralf_link1_mode1', 'ralf_link2_mode1'],
                      'positions': modal.tolist()}})
    return modal


def test_cli_modal_png_draws_every_run(mpl, capsys, tmp_path):
    """--what modal draws each run's modal coordinates, one line per run, from the records."""
    a, b = tmp_path / 'a.json', tmp_path / 'b.json'
    first = _modal_record(a, 0.02)
    second = _modal_record(b, 0.05)
    out = tmp_path / 'modal.png'
    status, stdout, err = run(capsys, 'plot', MACRO, '--what', 'modal', '--input', a,
                              '--label', 'structural', '--compare', f'damped={b}',
                              '--output', out)
    assert status == 0, err
    assert out.read_bytes().startswith(PNG_MAGIC)
    doc_a = json.loads(a.read_text())
    figure = cli._modal_figure(cli.build_parser().parse_args(
        ['plot', MACRO, '--what', 'modal', '--input', str(a), '--label', 'structural',
         '--compare', f'damped={b}']), cli.load(MACRO))
    lines = {line.get_gid(): line for axes in figure.axes for line in axes.lines}
    assert_allclose(lines['modal:structural:ralf_link1_mode1'].get_ydata(), first[:, 0])
    assert_allclose(lines['modal:damped:ralf_link2_mode1'].get_ydata(), second[:, 1])
    assert_allclose(lines['modal:damped:ralf_link2_mode1'].get_xdata(), doc_a['time'])
    status, _, err = run(capsys, 'plot', MACRO, '--what', 'modal', '--input', a,
                         '--compare', 'nolabel', '--output', out)
    assert status != 0 and 'LABEL=RUN.json' in err
