"""
Check :mod:`serialdyn_ros.ros.record`: ``ros2msg`` definitions and the MCAP files written.

The definitions are checked against two routes that do not use the builder: the type
descriptions that rosidl generated next to every ``.msg`` file (``share/<pkg>/msg/*.json``,
which list every type a message refers to), and mcap-ros2-support's own ``.msg`` parser and
CDR decoder, which must decode the bytes of rclpy's serializer, for seeded random messages
of every recorded type, back to the same field values.
"""

import array
import importlib
import json
from pathlib import Path
import re
import sys

from ament_index_python.packages import get_package_share_directory
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from serialdyn_ros.ros import demo, record

REPO = Path(__file__).resolve().parent.parent
RECORDED_TYPES = sorted({record.type_name_of(t) for _, t, _ in
                         demo.RECORDED_TOPICS + (demo.CLOCK_TOPIC,)})


@pytest.fixture(scope='module')
def mcap_ros2():
    """Return the mcap_ros2 decoder module (skip the MCAP tests without it)."""
    pytest.importorskip('mcap')
    return pytest.importorskip('mcap_ros2.decoder')


def _msg_file(package: str, name: str, suffix: str = '.msg') -> Path:
    return Path(get_package_share_directory(package)) / 'msg' / f'{name}{suffix}'


def _sections(definition: str):
    """Return [(None or 'pkg/Type', text)] of a ros2msg definition, split at the delimiters."""
    parts = definition.split('\n' + '=' * 80 + '\n')
    out = [(None, parts[0])]
    for part in parts[1:]:
        header, _, text = part.partition('\n')
        assert header.startswith('MSG: '), header
        out.append((header[len('MSG: '):], text))
    return out


def _referenced_types(type_name: str) -> set:
    """Return the types rosidl's type description of ``type_name`` refers to (pkg/Type)."""
    package, _, name = type_name.split('/')
    document = json.loads(_msg_file(package, name, '.json').read_text())
    described = document['type_description_msg']
    assert described['type_description']['type_name'] == type_name
    return {d['type_name'].replace('/msg/', '/')
            for d in described['referenced_type_descriptions']}


def test_joint_state_definition_is_the_msg_files_with_header_and_time():
    """The layout of rosbag2: own text, then Header, then Time, each once."""
    definition = record.message_definition('sensor_msgs/msg/JointState')
    sections = _sections(definition)
    assert [name for name, _ in sections] == [None, 'std_msgs/Header',
                                              'builtin_interfaces/Time']
    assert 'MSG: std_msgs/Header\n' in definition
    assert 'MSG: builtin_interfaces/Time\n' in definition
    assert sections[0][1] == _msg_file('sensor_msgs', 'JointState').read_text()
    assert sections[1][1] == _msg_file('std_msgs', 'Header').read_text()
    assert sections[2][1] == _msg_file('builtin_interfaces', 'Time').read_text()
    assert {name for name, _ in sections[1:]} == _referenced_types('sensor_msgs/msg/JointState')


@pytest.mark.parametrize('type_name', RECORDED_TYPES)
def test_definitions_list_what_rosidl_says_each_type_refers_to(type_name):
    """Every type the rosidl type description refers to appears exactly once."""
    names = [name for name, _ in _sections(record.message_definition(type_name))[1:]]
    assert len(names) == len(set(names))
    assert set(names) == _referenced_types(type_name)


def _random_value(field_type: str, rng: np.random.Generator):
    """Return a random value of an rclpy field type (those of the recorded messages)."""
    sequence = re.match(r'^sequence<(.+?)(?:, \d+)?>$', field_type)
    fixed = re.match(r'^(.+)\[(\d+)\]$', field_type)
    if sequence or fixed:
        count = int(rng.integers(0, 4)) if sequence else int(fixed.group(2))
        return [_random_value((sequence or fixed).group(1), rng) for _ in range(count)]
    if field_type in ('double', 'float'):
        return float(rng.normal()) if field_type == 'double' else float(np.float32(rng.normal()))
    if field_type in ('int32', 'int64', 'int16', 'int8'):
        return int(rng.integers(-100, 100))
    if field_type in ('uint32', 'uint64', 'uint16', 'uint8'):
        return int(rng.integers(0, 200))
    if field_type == 'octet':
        return bytes([int(rng.integers(0, 256))])
    if field_type == 'boolean':
        return bool(rng.integers(0, 2))
    if field_type.startswith('string'):
        return ''.join(rng.choice(list('abcXYZ_019 /')) for _ in range(int(rng.integers(0, 9))))
    return _random_message(_message_class(field_type), rng)


def _message_class(type_name: str):
    """Return the rclpy class of ``pkg/Type`` or ``pkg/msg/Type``."""
    package, name = type_name.split('/')[0], type_name.split('/')[-1]
    return getattr(importlib.import_module(f'{package}.msg'), name)


def _random_message(msg_type, rng: np.random.Generator):
    msg = msg_type()
    for field, field_type in msg_type.get_fields_and_field_types().items():
        setattr(msg, field, _random_value(field_type, rng))
    return msg


def _assert_same(ours, theirs, where: str):
    """Compare an rclpy message with what mcap_ros2 decoded, field by field."""
    if hasattr(ours, 'get_fields_and_field_types'):
        for field in ours.get_fields_and_field_types():
            _assert_same(getattr(ours, field), getattr(theirs, field), f'{where}.{field}')
    elif isinstance(ours, bytes):  # an rclpy octet is one byte, mcap_ros2's an int
        assert list(ours) == ([theirs] if isinstance(theirs, int) else list(theirs)), where
    elif isinstance(ours, (list, tuple, np.ndarray, array.array)):
        assert len(ours) == len(theirs), where
        for k, (a, b) in enumerate(zip(ours, theirs)):
            _assert_same(a, b, f'{where}[{k}]')
    elif isinstance(ours, float):
        assert_allclose(theirs, ours, rtol=0.0, atol=0.0, err_msg=where)
    else:
        assert ours == theirs, where


@pytest.mark.parametrize('type_name', RECORDED_TYPES)
def test_mcap_decoder_reads_rclpy_bytes_with_our_definition(mcap_ros2, type_name):
    """mcap-ros2-support parses the definition and decodes rclpy's CDR to the same values."""
    from mcap.records import Schema
    msg_type = _message_class(type_name)
    definition = record.message_definition(type_name)
    schema = Schema(id=1, name=type_name, encoding='ros2msg', data=definition.encode())
    decode = mcap_ros2.DecoderFactory().decoder_for('cdr', schema)
    rng = np.random.default_rng(sum(map(ord, type_name)))
    for _ in range(5):
        msg = _random_message(msg_type, rng)
        data = serialize_message(msg)
        _assert_same(msg, decode(data), type_name)
        assert deserialize_message(data, msg_type) == msg


def test_dependencies_are_parsed_resolved_and_written_once_depth_first():
    """Comments, constants, arrays, bounds and unqualified names; a shared type once."""
    files = {
        ('pkg', 'Top'): ('# comment with Fake/Type words\n'
                         'uint8 KIND=1  # a constant\n'
                         'Inner[] inners\n'
                         'other/Leaf[<=3] leaves\n'
                         'string<=8 label "x"\n'
                         'float64[4] values\n'),
        ('pkg', 'Inner'): 'other/Leaf leaf\nwstring name\n',
        ('other', 'Leaf'): 'int32 value\n',
    }
    reads = []

    def reader(package, name):
        reads.append((package, name))
        return files[(package, name)]

    assert record.msg_dependencies(files[('pkg', 'Top')], 'pkg') == ['other/Leaf', 'pkg/Inner']
    definition = record.message_definition('pkg/msg/Top', reader)
    bar = '=' * 80
    assert definition == (files[('pkg', 'Top')]
                          + f'\n{bar}\nMSG: other/Leaf\n' + files[('other', 'Leaf')]
                          + f'\n{bar}\nMSG: pkg/Inner\n' + files[('pkg', 'Inner')])
    assert len(reads) == len(set(reads)) == 3


@pytest.mark.parametrize('name, match', [
    ('JointState', 'has no package'),
    ('sensor_msgs/msg/Joint-State', 'is not a message type'),
    ('no_such_pkg_serialdyn/msg/Thing', "package 'no_such_pkg_serialdyn' is not in the ament"),
    ('sensor_msgs/msg/NoSuchType', r'no definition of sensor_msgs/msg/NoSuchType: cannot read'),
])
def test_unknown_types_raise_an_error_naming_them(name, match):
    """A type that cannot be resolved or read is named in the error."""
    with pytest.raises(record.DefinitionError, match=match):
        record.message_definition(name)


def test_recorder_writes_the_bytes_given_and_a_readable_summary(mcap_ros2, tmp_path):
    """The messages read back are the bytes written, under the ros2 profile and schemas."""
    from mcap.reader import make_reader
    rng = np.random.default_rng(7)
    path = tmp_path / 'run.mcap'
    recorder = record.McapRecorder(path, library='test')
    recorder.channel('/a', 'sensor_msgs/msg/JointState')
    recorder.channel('/b', 'sensor_msgs/msg/JointState')
    written = []
    for k in range(20):
        msg = JointState(name=['j1', 'j2'], position=rng.normal(size=2).tolist())
        msg.header.stamp.sec = k
        topic = '/a' if k % 3 else '/b'
        data = serialize_message(msg)
        recorder.write(topic, data, log_time=1_000 + k)
        written.append((topic, data, msg))
    recorder.close()
    recorder.close()
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[mcap_ros2.DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert len(summary.schemas) == 1
        schema = next(iter(summary.schemas.values()))
        assert (schema.name, schema.encoding) == ('sensor_msgs/msg/JointState', 'ros2msg')
        assert schema.data.decode() == record.message_definition('sensor_msgs/msg/JointState')
        assert sorted((c.topic, c.message_encoding) for c in summary.channels.values()) == [
            ('/a', 'cdr'), ('/b', 'cdr')]
        read = list(reader.iter_decoded_messages())
    assert [(c.topic, m.data, m.log_time) for _, c, m, _ in read] == [
        (t, d, 1_000 + k) for k, (t, d, _) in enumerate(written)]
    for (_, _, _, decoded), (_, _, msg) in zip(read, written):
        assert_array_equal(decoded.position, msg.position)
        assert decoded.header.stamp.sec == msg.header.stamp.sec
    assert recorder.counts == {'/a': 13, '/b': 7}


def test_the_install_hint_names_the_pinned_version():
    """The hint's pin is the one in constraints.txt; setup.py has the extra."""
    pins = dict(line.split('==') for line in (REPO / 'constraints.txt').read_text().split('\n')
                if '==' in line and not line.startswith('#'))
    assert record.MCAP_PIN == f'mcap-ros2-support=={pins["mcap-ros2-support"]}'
    assert "'record': ['mcap-ros2-support']" in (REPO / 'setup.py').read_text()
    assert "pip install 'serialdyn_ros[record]'" in record.MISSING_MCAP


def test_demo_mcap_without_the_library_fails_at_start(monkeypatch, capsys, tmp_path):
    """No mcap: a clear message with the install command, no file, no process, exit 1."""
    import rclpy
    for module in [m for m in sys.modules if m == 'mcap' or m.startswith('mcap.')]:
        monkeypatch.delitem(sys.modules, module)
    monkeypatch.setitem(sys.modules, 'mcap', None)
    with pytest.raises(record.RecordingUnavailable, match=r'serialdyn_ros\[record\]'):
        record.require_mcap()
    started = []
    monkeypatch.setattr(demo, 'start_process', lambda *a, **k: started.append(a))
    path = tmp_path / 'run.mcap'
    code = demo.main(['--duration', '1', '--mcap', str(path)])
    err = capsys.readouterr().err
    assert code == 1
    assert ('[demo] error: --mcap: recording to MCAP needs mcap-ros2-support: pip install '
            "'serialdyn_ros[record]'") in err
    assert record.MCAP_PIN in err and 'Traceback' not in err
    assert not path.exists() and not started and not rclpy.ok()


@pytest.mark.parametrize('argv, message', [
    (['--record-tracking', '{tmp}/missing/run.json'], "--record-tracking: the folder of"),
    (['--mcap', '{tmp}'], 'is a directory'),
])
def test_demo_output_paths_are_checked_at_start(mcap_ros2, capsys, tmp_path, argv, message):
    """An output that cannot be written is reported before anything starts."""
    code = demo.main(['--duration', '1'] + [a.format(tmp=tmp_path) for a in argv])
    assert code == 1
    assert message in capsys.readouterr().err


def test_demo_mcap_no_terms_needs_mcap(capsys):
    """--mcap-no-terms alone is a usage error."""
    with pytest.raises(SystemExit) as exit_info:
        demo.parse_args(['--mcap-no-terms'])
    assert exit_info.value.code == 2
    assert '--mcap-no-terms applies to --mcap only' in capsys.readouterr().err
