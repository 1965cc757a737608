"""
Check the serialdyn_interfaces package and the CMake path rewrite that lets it build.

The rewrite (``scripts/wheel_cmake_paths.py``, run by scripts/setup) is tested on a fake venv
layout in a temporary directory; the built package is checked as ``ros2 interface show``
and rclpy see it: the ament index entry, the installed .srv files and the generated Python
types with the fields the services need.
"""

import importlib.util
import os
from pathlib import Path
import sys

import pytest

REPO = Path(__file__).resolve().parent.parent
INTERFACES = 'serialdyn_interfaces'
BUILD_PY = '/opt/python/cp311-cp311/include/python3.11'
BUILD_NP = '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include'


def _paths_module():
    spec = importlib.util.spec_from_file_location(
        'wheel_cmake_paths', REPO / 'scripts' / 'wheel_cmake_paths.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _export(pkg: str, includes: str) -> str:
    return (f'add_library({pkg}::{pkg}__rosidl_generator_py SHARED IMPORTED)\n'
            f'set_target_properties({pkg}::{pkg}__rosidl_generator_py PROPERTIES\n'
            f'  INTERFACE_INCLUDE_DIRECTORIES "{includes}"\n'
            f'  INTERFACE_LINK_LIBRARIES "{pkg}::{pkg}__rosidl_generator_c"\n)\n')


def _fake_venv(root: Path, includes: str) -> Path:
    for pkg in ('std_msgs', 'sensor_msgs'):
        cmake = root / 'share' / pkg / 'cmake'
        cmake.mkdir(parents=True)
        (cmake / f'export_{pkg}__rosidl_generator_pyExport.cmake').write_text(
            _export(pkg, includes))
    (root / 'share' / 'std_msgs' / 'cmake' / 'std_msgsConfig.cmake').write_text(
        'set(std_msgs_FOUND 1)\n')
    return root


def _texts(root: Path):
    return {p: p.read_text() for p in sorted((root / 'share').rglob('*.cmake'))}


def test_rewrite_points_the_exports_at_this_interpreter_and_is_idempotent(tmp_path, capsys):
    paths = _paths_module()
    venv = _fake_venv(tmp_path, f'{BUILD_PY};{BUILD_NP}')
    python_dir, numpy_dir = paths.include_dirs()
    assert Path(python_dir, 'Python.h').is_file()
    assert paths.main([str(venv)]) == 0
    export = venv / 'share/std_msgs/cmake/export_std_msgs__rosidl_generator_pyExport.cmake'
    assert f'INTERFACE_INCLUDE_DIRECTORIES "{python_dir};{numpy_dir}"' in export.read_text()
    assert '/opt/python' not in ''.join(_texts(venv).values())
    untouched = venv / 'share/std_msgs/cmake/std_msgsConfig.cmake'
    assert untouched.read_text() == 'set(std_msgs_FOUND 1)\n'
    assert '2 CMake export(s) rewritten' in capsys.readouterr().out
    before = _texts(venv)
    mtimes = {p: p.stat().st_mtime_ns for p in before}
    assert paths.main([str(venv)]) == 0
    assert 'already point at this venv' in capsys.readouterr().out
    assert _texts(venv) == before
    assert {p: p.stat().st_mtime_ns for p in before} == mtimes


def test_rewrite_fixes_entries_of_a_previous_location_of_the_venv(tmp_path):
    """A venv moved, or reached through a link: the entries written before are replaced."""
    paths = _paths_module()
    stale = (f'{tmp_path}/old/include/python3.11;'
             f'{tmp_path}/old/.venv/lib/python3.11/site-packages/numpy/_core/include')
    venv = _fake_venv(tmp_path / 'venv', stale + ';${_IMPORT_PREFIX}/include/std_msgs')
    python_dir, numpy_dir = paths.include_dirs()
    assert paths.main([str(venv)]) == 0
    export = venv / 'share/std_msgs/cmake/export_std_msgs__rosidl_generator_pyExport.cmake'
    assert (f'INTERFACE_INCLUDE_DIRECTORIES "{python_dir};{numpy_dir};'
            '${_IMPORT_PREFIX}/include/std_msgs"') in export.read_text()
    assert python_dir == os.path.realpath(python_dir)
    assert numpy_dir == os.path.realpath(numpy_dir)


def test_rewrite_handles_another_python_version_of_the_build_machine(tmp_path):
    paths = _paths_module()
    text = _export('std_msgs', '/opt/python/cp312-cp312/include/python3.12;'
                   '/opt/python/cp312-cp312/lib/python3.12/site-packages/numpy/_core/include')
    new = paths.rewrite_text(text, '/py/include', '/np/include')
    assert 'INTERFACE_INCLUDE_DIRECTORIES "/py/include;/np/include"' in new


@pytest.mark.parametrize('includes, expected', [
    ('/opt/python/cp311-cp311/include/python3.11;/opt/python/cp311-cp311/lib/numpy/include',
     'unknown build-machine path(s) /opt/python/cp311-cp311/lib/numpy/include'),
    ('/opt/python/cp311-cp311/include/python3.11;/nonexistent/numpy/include',
     'include directory /nonexistent/numpy/include does not exist'),
])
def test_rewrite_refuses_an_unknown_layout_and_changes_nothing(tmp_path, capsys,
                                                               includes, expected):
    paths = _paths_module()
    venv = _fake_venv(tmp_path, includes)
    before = _texts(venv)
    assert paths.main([str(venv)]) == 1
    err = capsys.readouterr().err
    assert 'do not have the expected layout (nothing was changed)' in err
    assert expected in err
    assert _texts(venv) == before


def test_rewrite_refuses_a_venv_without_the_ros_wheels(tmp_path, capsys):
    paths = _paths_module()
    (tmp_path / 'share').mkdir()
    assert paths.main([str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert 'export_std_msgs__rosidl_generator_pyExport.cmake is missing' in err


def test_the_venv_exports_point_at_existing_directories():
    """After scripts/setup no export of the venv names the build machine's paths."""
    paths = _paths_module()
    venv = Path(sys.prefix)
    if not (venv / 'share' / paths.PROBE).is_file():
        pytest.skip(f'{sys.prefix} has no ROS wheels')
    python_dir, numpy_dir = paths.include_dirs()
    assert paths.plan(venv / 'share', python_dir, numpy_dir) == {}


# -- the built package -------------------------------------------------------------------------

@pytest.fixture(scope='module')
def interfaces_prefix(installed_prefix):
    prefix = installed_prefix.parent / INTERFACES
    assert (prefix / 'share' / INTERFACES / 'package.xml').is_file(), \
        f'{INTERFACES} is not built in {prefix}: run scripts/setup'
    return prefix


def test_ament_index_lists_both_services(interfaces_prefix):
    index = interfaces_prefix / 'share/ament_index/resource_index/rosidl_interfaces' / INTERFACES
    entries = set(index.read_text().split())
    assert {'srv/ComputeDynamics.srv', 'srv/InverseDynamics.srv'} <= entries
    for name in ('ComputeDynamics', 'InverseDynamics'):
        source = (REPO / INTERFACES / 'srv' / f'{name}.srv').read_text()
        assert (interfaces_prefix / 'share' / INTERFACES / 'srv' / f'{name}.srv').read_text() \
            == source


def test_generated_types_have_the_fields_of_the_issue(interfaces_prefix):
    from serialdyn_interfaces.srv import ComputeDynamics, InverseDynamics

    request = ComputeDynamics.Request.get_fields_and_field_types()
    assert request == {'state': 'sensor_msgs/JointState', 'accelerations': 'sequence<double>',
                       'terms': 'sequence<string>'}
    response = ComputeDynamics.Response.get_fields_and_field_types()
    matrix = 'std_msgs/Float64MultiArray'
    vector = 'sequence<double>'
    assert response == {
        'success': 'boolean', 'message': 'string', 'coordinates': 'sequence<string>',
        'inertia': matrix, 'coriolis': matrix, 'inertia_load': matrix,
        'inertia_coupling': matrix, 'gravity': vector, 'stiffness_forces': vector,
        'damping_forces': vector, 'generalized_forces': vector}
    assert InverseDynamics.Request.get_fields_and_field_types() == {
        'trajectory': 'trajectory_msgs/JointTrajectory'}
    assert InverseDynamics.Response.get_fields_and_field_types() == {
        'success': 'boolean', 'message': 'string',
        'trajectory': 'trajectory_msgs/JointTrajectory',
        'modal_coordinates': 'sequence<string>', 'modal_accelerations': matrix,
        'max_effort': 'double', 'first_violation': 'int32'}


def test_generated_types_serialize_round_trip(interfaces_prefix):
    from rclpy.serialization import deserialize_message, serialize_message
    from serialdyn_interfaces.srv import ComputeDynamics

    request = ComputeDynamics.Request()
    request.state.name = ['a', 'b']
    request.state.position = [0.5, -1.25]
    request.terms = ['inertia']
    back = deserialize_message(serialize_message(request), ComputeDynamics.Request)
    assert list(back.state.name) == ['a', 'b']
    assert list(back.state.position) == [0.5, -1.25]
    assert list(back.terms) == ['inertia']
