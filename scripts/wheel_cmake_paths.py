"""
Point the ROS 2 wheels' exported CMake targets at this venv's Python and numpy headers.

The ``ros-jazzy-*`` wheels are built in a manylinux container whose Python lives in
``/opt/python/cpXY-cpXY``; the CMake exports of every message package's Python type support
(``share/<pkg>/cmake/export_<pkg>__rosidl_generator_pyExport.cmake``) keep that machine's

* ``/opt/python/cpXY-cpXY/include/pythonX.Y`` (Python.h) and
* ``/opt/python/cpXY-cpXY/lib/pythonX.Y/site-packages/numpy/_core/include``

in ``INTERFACE_INCLUDE_DIRECTORIES``.  An interface package that depends on such a package
(``serialdyn_interfaces`` on sensor_msgs, std_msgs, trajectory_msgs) then fails to configure
with "Imported target ... includes non-existent path".  This script rewrites exactly those two
kinds of entries of that property, in ``VENV/share/**/*.cmake``, to this interpreter's own
include directories (real paths: a venv reached through a symbolic link, such as a shared
one, gets the paths of its real location).  An entry a previous run wrote for another
location of the venv is rewritten the same way.

It is idempotent (a rewritten file has nothing left to rewrite; a wheel that pip reinstalls
is rewritten again on the next run), writes a file only when it changes (atomically), and
stops with a clear error, changing nothing, when the layout is not the one it knows: no
message package export to check, missing venv headers, a ``/opt/python`` path anywhere else,
or an absolute include directory that does not exist after the rewrite.

Usage (scripts/setup runs it with the venv's interpreter): ``python wheel_cmake_paths.py VENV``
"""

from __future__ import annotations

import os
from pathlib import Path
import re
import sys
import sysconfig
import tempfile
from typing import Dict, List, Tuple

# One entry of INTERFACE_INCLUDE_DIRECTORIES: a Python include directory (the build machine's
# /opt/python/cpXY-cpXY/include/pythonX.Y or one a previous run wrote), or numpy's.
PYTHON_INCLUDE = re.compile(r'/[^;"$]*/include/python3\.\d+t?')
NUMPY_INCLUDE = re.compile(r'/[^;"$]*/lib/python3\.\d+t?/site-packages/numpy/_core/include')
INCLUDE_PROPERTY = re.compile(r'(INTERFACE_INCLUDE_DIRECTORIES\s+")([^"]*)(")')
# A message package whose export must exist (std_msgs comes with ros-jazzy-rclpy).
PROBE = 'std_msgs/cmake/export_std_msgs__rosidl_generator_pyExport.cmake'


class LayoutError(RuntimeError):
    """Report a venv or wheel layout this script does not know (nothing was changed)."""


def include_dirs() -> Tuple[str, str]:
    """Return this interpreter's (Python, numpy) include directories, checked."""
    python_dir = os.path.realpath(sysconfig.get_paths()['include'])
    if not os.path.isfile(os.path.join(python_dir, 'Python.h')):
        raise LayoutError(f'no Python.h in {python_dir} (the Python development headers of '
                          f'{sys.executable})')
    try:
        import numpy
    except ImportError:
        raise LayoutError(f'numpy is not importable by {sys.executable}') from None
    numpy_dir = os.path.realpath(numpy.get_include())
    if not os.path.isfile(os.path.join(numpy_dir, 'numpy', 'arrayobject.h')):
        raise LayoutError(f'no numpy/arrayobject.h in {numpy_dir}')
    return python_dir, numpy_dir


def rewrite_text(text: str, python_dir: str, numpy_dir: str) -> str:
    """Return ``text`` with the Python and numpy include entries replaced."""
    def entry(value: str) -> str:
        if NUMPY_INCLUDE.fullmatch(value):
            return numpy_dir
        if PYTHON_INCLUDE.fullmatch(value):
            return python_dir
        return value

    def prop(match: re.Match) -> str:
        values = ';'.join(entry(v) for v in match.group(2).split(';'))
        return match.group(1) + values + match.group(3)

    return INCLUDE_PROPERTY.sub(prop, text)


def _missing_includes(text: str) -> List[str]:
    missing = []
    for _, value, _ in INCLUDE_PROPERTY.findall(text):
        for entry in value.split(';'):
            if entry.startswith('/') and '$' not in entry and not os.path.isdir(entry):
                missing.append(entry)
    return missing


def plan(share: Path, python_dir: str, numpy_dir: str) -> Dict[Path, str]:
    """Return the new text of every file to change; raise LayoutError on an unknown layout."""
    if not (share / PROBE).is_file():
        raise LayoutError(f'{share / PROBE} is missing: the ROS wheels are not installed in '
                          'this venv, or their layout changed')
    changes: Dict[Path, str] = {}
    problems: List[str] = []
    for path in sorted(share.rglob('*.cmake')):
        text = path.read_text(encoding='utf-8')
        new = rewrite_text(text, python_dir, numpy_dir) \
            if 'INTERFACE_INCLUDE_DIRECTORIES' in text else text
        left = sorted(set(re.findall(r'/opt/python/[^;"\s)]*', new)))
        if left:
            problems.append(f'{path}: unknown build-machine path(s) {", ".join(left)}')
            continue
        for entry in _missing_includes(new):
            problems.append(f'{path}: include directory {entry} does not exist')
        if new != text:
            changes[path] = new
    if problems:
        raise LayoutError("the ROS wheels' CMake exports do not have the expected layout "
                          '(nothing was changed):\n  ' + '\n  '.join(problems))
    return changes


def _write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.name}.')
    try:
        with os.fdopen(fd, 'w', encoding='utf-8') as handle:
            handle.write(text)
        os.chmod(tmp, path.stat().st_mode & 0o7777)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def main(argv: List[str]) -> int:
    """Rewrite VENV/share/**/*.cmake; print what was done."""
    if len(argv) != 1:
        print('usage: wheel_cmake_paths.py VENV', file=sys.stderr)
        return 2
    share = Path(argv[0]) / 'share'
    try:
        python_dir, numpy_dir = include_dirs()
        changes = plan(share, python_dir, numpy_dir)
    except LayoutError as error:
        print(f'wheel_cmake_paths: error: {error}', file=sys.stderr)
        return 1
    for path, text in changes.items():
        _write(path, text)
    print(f'wheel_cmake_paths: {len(changes)} CMake export(s) rewritten to {python_dir} and '
          f'{numpy_dir}' if changes else 'wheel_cmake_paths: CMake exports already point at '
          'this venv')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
