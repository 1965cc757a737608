"""
Command lines of every installed executable: ``--help`` and bad arguments.

Every console script of ``setup.py`` prints its usage for ``--help`` (exit 0) and answers a
bad argument with exactly one ``<name>: error: ...`` line on stderr and exit code 2, never
a traceback; the nodes also for malformed ROS arguments (a missing ``--params-file``, a bad
``-p`` rule), which rcl would otherwise report with an ``RCLError`` traceback.
"""

import ast
from pathlib import Path
import subprocess

import pytest

import ros_helpers

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parent.parent
NODES = ('dynamics_node', 'sim_node', 'reference_node')


def _entry_points():
    """Return the console script names declared in setup.py."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return [ast.literal_eval(v).split('=')[0].strip() for v in value.elts]
    raise AssertionError('no console_scripts in setup.py')


EXECUTABLES = _entry_points()


def _run(prefix, tmp_path, name, *args):
    env = ros_helpers.node_env(prefix, tmp_path / 'cache')
    return subprocess.run([str(ros_helpers.executable(prefix, name)), *args], env=env,
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)


def _one_error_line(result, name, *words):
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f'{name}: error: '), lines
    assert 'Traceback' not in result.stderr + result.stdout
    for word in words:
        assert word in lines[0], (word, lines[0])


def test_every_entry_point_is_covered():
    assert set(NODES) | {'serialdyn', 'demo'} <= set(EXECUTABLES)


@pytest.mark.parametrize('name', EXECUTABLES)
def test_help_prints_usage_and_exits_0(installed_prefix, tmp_path, name):
    result = _run(installed_prefix, tmp_path, name, '--help')
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f'usage: {name}'), result.stdout[:200]
    assert 'Traceback' not in result.stderr


@pytest.mark.parametrize('name', EXECUTABLES)
def test_unknown_option_is_one_line_and_exit_2(installed_prefix, tmp_path, name):
    before = ['info', 'mobile_manipulator'] if name == 'serialdyn' else []
    result = _run(installed_prefix, tmp_path, name, *before, '--no-such-option')
    _one_error_line(result, name, '--no-such-option')


@pytest.mark.parametrize('name', NODES)
def test_missing_params_file_is_one_line_and_exit_2(installed_prefix, tmp_path, name):
    missing = tmp_path / 'nonexistent.yaml'
    result = _run(installed_prefix, tmp_path, name, '--ros-args', '--params-file',
                  str(missing))
    _one_error_line(result, name, str(missing))


@pytest.mark.parametrize('rule', ['kp:=[1', 'no_separator'])
@pytest.mark.parametrize('name', NODES)
def test_malformed_parameter_rule_is_one_line_and_exit_2(installed_prefix, tmp_path, name,
                                                          rule):
    result = _run(installed_prefix, tmp_path, name, '--ros-args', '-p', rule)
    _one_error_line(result, name, rule)


@pytest.mark.parametrize('name', NODES)
def test_unknown_ros_argument_is_one_line_and_exit_2(installed_prefix, tmp_path, name):
    result = _run(installed_prefix, tmp_path, name, '--ros-args', '--no-such-ros-option')
    _one_error_line(result, name, '--no-such-ros-option')


def test_demo_bad_config_is_one_line(installed_prefix, tmp_path):
    result = _run(installed_prefix, tmp_path, 'demo', '--config',
                  str(tmp_path / 'nonexistent.yaml'), '--duration', '1')
    _one_error_line(result, 'demo', 'nonexistent.yaml')
