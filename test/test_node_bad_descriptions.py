"""
Start the installed ``dynamics_node`` on malformed descriptions: it must refuse cleanly.

Every case runs the colcon-installed executable as a subprocess (with a timeout) and
checks: a non-zero exit code within a few seconds, the description error in its output (the
field path written here by hand, and the exact message of the core's
:class:`~serialdyn_ros.core.description.DescriptionError` for the same input, computed in
this process with :func:`serialdyn_ros.ros.common.load_description`), and no Python
traceback.  Ten cases go through ``system_file``, two through the inline ``small_arm``
parameter; one more names a joint the model does not actuate in ``command_joints``.
"""

from pathlib import Path
import time
from typing import Any, Callable, Dict

import pytest
import yaml

import ros_helpers
from ros_helpers import Process
from serialdyn_ros.core.description import DescriptionError
from serialdyn_ros.ros.common import load_description

pytestmark = pytest.mark.integration

EXIT_TIMEOUT = 20.0          # generous; each case exits in about a second
PWNED = Path('/tmp/serialdyn_security_probe_should_not_exist')

BOMB = 'a: &a [x, x, x, x, x, x, x, x, x]\n' + ''.join(
    f'{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n'
    for p, c in zip('abcdefgh', 'bcdefghi'))


def _edit(change: Callable[[Dict[str, Any]], None]) -> str:
    doc = ros_helpers.document('mobile_manipulator')
    change(doc)
    return yaml.safe_dump(doc, sort_keys=False)


def _joint(doc: Dict[str, Any], arm: str, index: int) -> Dict[str, Any]:
    return doc[arm]['joints'][index]


# name -> (file text or None for a missing file, inline small_arm or '', expected substring)
FILE_CASES = {
    'missing file': (None, '', 'cannot read'),
    'invalid YAML': ('name: broken\nlarge_arm: [\n', '', 'invalid YAML'),
    'not a mapping': ('- just\n- a list\n', '', 'mapping'),
    'unknown joint type': (_edit(lambda d: _joint(d, 'large_arm', 0).update(
        type='helical')), '', 'large_arm.joints[0].type'),
    'non-unit axis': (_edit(lambda d: _joint(d, 'large_arm', 1).update(axis=[0, 2, 0])),
                      '', 'large_arm.joints[1].axis'),
    'negative mass': (_edit(lambda d: _joint(d, 'small_arm', 1)['link'].update(mass=-4.0)),
                      '', 'small_arm.joints[1].link.mass'),
    'negative mass parameter': (_edit(lambda d: d['parameters'].update(m3=-60.0)), '',
                                'large_arm.joints[2].link.mass'),
    'unknown parameter': (_edit(lambda d: _joint(d, 'large_arm', 2)['link'].update(
        mass='m99')), '', "unknown parameter 'm99'"),
    'unsafe expression': (_edit(lambda d: _joint(d, 'large_arm', 2)['link'].update(
        mass=f"__import__('os').system('touch {PWNED}')")), '',
        'large_arm.joints[2].link.mass'),
    'YAML alias bomb': (BOMB, '', 'aliases'),
}
SMALL_ARM_OK = ros_helpers.document('mobile_manipulator')['small_arm']
INLINE_CASES = {
    'inline small_arm invalid YAML': ('{name: arm, joints: [\n', 'small_arm'),
    'inline small_arm unknown joint type': (yaml.safe_dump({'small_arm': dict(
        SMALL_ARM_OK, joints=[dict(SMALL_ARM_OK['joints'][0], type='ball')]
        + SMALL_ARM_OK['joints'][1:])}), 'small_arm.joints[0].type'),
}


@pytest.fixture(scope='module')
def work(tmp_path_factory, model_cache) -> Path:
    """Return a private directory with a model cache warmed for the mobile manipulator."""
    root = tmp_path_factory.mktemp('bad_descriptions')
    model_cache(root / 'cache', 'mobile_manipulator')
    return root


def _run(installed_prefix, work: Path, name: str, params: Dict[str, Any]) -> str:
    """Start dynamics_node with ``params``; return its output after a refused start."""
    slug = name.replace(' ', '_')
    params = dict({'cache_dir': str(work / 'cache')}, **params)
    params_file = work / f'{slug}.params.yaml'
    params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    env = ros_helpers.node_env(installed_prefix, work / 'xdg')
    process = Process(ros_helpers.executable(installed_prefix, 'dynamics_node'),
                      ['--ros-args', '--params-file', str(params_file)], env,
                      work / 'logs')
    start = time.monotonic()
    code = process.wait(EXIT_TIMEOUT)
    output = process.output()
    elapsed = time.monotonic() - start
    assert code != 0, f'{name}: exit code 0 after {elapsed:.1f} s:\n{output}'
    assert 'Traceback' not in output, f'{name}: traceback in the output:\n{output}'
    return output


def _core_message(system_file: str, small_arm: str = '') -> str:
    try:
        load_description(system_file, '', small_arm)
    except DescriptionError as error:
        return str(error)
    raise AssertionError('the core accepted the description')


@pytest.mark.parametrize('name', list(FILE_CASES))
def test_bad_system_file_is_refused(installed_prefix, work, name):
    """A malformed system_file stops the node with the field path and reason, no traceback."""
    text, _, expected = FILE_CASES[name]
    path = work / f'{name.replace(" ", "_")}.yaml'
    if text is not None:
        path.write_text(text)
    PWNED.unlink(missing_ok=True)
    output = _run(installed_prefix, work, name, {'system_file': str(path)})
    assert expected in output, f'{name}: {expected!r} not in the output:\n{output}'
    assert _core_message(str(path)) in output, output
    assert 'cannot start' in output, output
    assert not PWNED.exists(), f'{name}: the expression ran code'


@pytest.mark.parametrize('name', list(INLINE_CASES))
def test_bad_inline_small_arm_is_refused(installed_prefix, work, name):
    """A malformed inline small_arm parameter is refused with its path."""
    text, expected = INLINE_CASES[name]
    system_file = str(ros_helpers.CONFIG / 'mobile_manipulator.yaml')
    output = _run(installed_prefix, work, name, {'system_file': system_file,
                                                 'small_arm': text})
    assert expected in output, f'{name}: {expected!r} not in the output:\n{output}'
    assert _core_message(system_file, text) in output, output


def test_command_joint_not_actuated_is_refused(installed_prefix, work):
    """``command_joints`` naming a joint the model does not actuate stops the node."""
    output = _run(installed_prefix, work, 'command_joints', {
        'system_file': str(ros_helpers.CONFIG / 'mobile_manipulator.yaml'),
        'command_joints': ['base_x', 'ghost_joint']})
    assert 'command_joints' in output and 'ghost_joint' in output, output
    assert 'not actuated' in output, output


def test_case_count():
    """Keep the catalogue figures of docs/RELIABILITY.md honest (10 + 2 + 1 cases)."""
    assert (len(FILE_CASES), len(INLINE_CASES)) == (10, 2)
