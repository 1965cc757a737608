"""Check the package metadata and what colcon installs for serialdyn_ros."""

import os
from pathlib import Path
import re
import subprocess
import xml.etree.ElementTree as ET

import pytest

PACKAGE = 'serialdyn_ros'
REPO_ROOT = Path(__file__).resolve().parent.parent

EXEC_DEPENDS = [
    'rclpy',
    'sensor_msgs',
    'std_msgs',
    'trajectory_msgs',
    'diagnostic_msgs',
    'std_srvs',
    'serialdyn_interfaces',
    'python3-numpy',
    'python3-sympy',
    'python3-yaml',
    'python3-symengine',
]
TEST_DEPENDS = ['python3-pytest', 'python3-hypothesis']
EXECUTABLES = ['serialdyn', 'dynamics_node', 'sim_node', 'reference_node', 'demo']
CONFIG_FILES = ['mobile_manipulator.yaml', 'macro_micro.yaml']


def _parse_package_xml(path):
    root = ET.parse(path).getroot()
    assert root.tag == 'package'
    return root


def _check_package_xml(path):
    root = _parse_package_xml(path)
    assert root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    assert re.fullmatch(r'\d+\.\d+\.\d+', root.findtext('version') or '')
    assert root.findtext('license') == 'Apache-2.0'
    assert root.findtext('export/build_type') == 'ament_python'
    exec_depends = [e.text for e in root.findall('exec_depend')]
    assert [d for d in EXEC_DEPENDS if d not in exec_depends] == []
    test_depends = [e.text for e in root.findall('test_depend')]
    assert [d for d in TEST_DEPENDS if d not in test_depends] == []


def test_source_package_xml_parses_with_expected_metadata():
    _check_package_xml(REPO_ROOT / 'package.xml')


def test_installed_package_xml_parses_with_expected_metadata(installed_prefix):
    _check_package_xml(installed_prefix / 'share' / PACKAGE / 'package.xml')


def test_python_package_version_matches_package_xml():
    import serialdyn_ros

    root = _parse_package_xml(REPO_ROOT / 'package.xml')
    assert serialdyn_ros.__version__ == root.findtext('version')


def test_ament_index_marker_is_installed(installed_prefix):
    marker = installed_prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()


def test_package_xml_is_installed(installed_prefix):
    assert (installed_prefix / 'share' / PACKAGE / 'package.xml').is_file()


@pytest.mark.parametrize('name', CONFIG_FILES)
def test_config_file_is_installed(installed_prefix, name):
    assert (REPO_ROOT / 'config' / name).is_file(), f'config/{name} is missing in the source'
    assert (installed_prefix / 'share' / PACKAGE / 'config' / name).is_file()


@pytest.mark.parametrize('name', EXECUTABLES)
def test_executable_is_installed_where_ros2_run_looks(installed_prefix, name):
    path = installed_prefix / 'lib' / PACKAGE / name
    assert path.is_file(), f'{path} is missing'
    assert os.access(path, os.X_OK), f'{path} is not executable'


def test_ament_index_resolves_share_directory(installed_prefix):
    expected = installed_prefix / 'share' / PACKAGE
    ament_prefixes = [
        Path(p).resolve() for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p
    ]
    if installed_prefix in ament_prefixes:
        from ament_index_python.packages import get_package_share_directory

        share = get_package_share_directory(PACKAGE)
    else:
        code = (
            'from ament_index_python.packages import get_package_share_directory as g; '
            f'print(g({PACKAGE!r}))')
        command = f'source scripts/env.sh && python -c "{code}"'
        result = subprocess.run(
            ['bash', '-c', command], cwd=REPO_ROOT, capture_output=True, text=True,
            timeout=60, check=False)
        assert result.returncode == 0, result.stderr
        share = result.stdout.strip().splitlines()[-1]
    assert Path(share).resolve() == expected
