"""
Find and read the files a system description names: the one resolver and the one reader.

:func:`resolve_path` turns a reference into a file path, by one set of rules used for
every file of the package (system YAML files, URDFs, the CLI's and the nodes' arguments):

* ``package://<package>/<path>``: ``<path>`` inside the share directory of ``<package>``
  (:func:`package_share_directory`); a path that leaves it (``..``) is refused;
* ``file:///absolute/path``; other URI schemes are refused;
* ``~`` expands to the home directory; an absolute path stays as it is;
* a relative path is taken from ``base_dir`` (the directory of the file that names it),
  or from the working directory when there is none.

:func:`read_bounded` reads at most a given number of bytes of a file (every refusal is a
:class:`~.errors.DescriptionError` naming the field), and :func:`source_text` tells a
path from inline YAML text.  No ROS import here: ``ament_index_python`` is imported
lazily, only to resolve ``package://``.
"""

from __future__ import annotations

import importlib.metadata
import os
import re
from typing import Any, Optional, Tuple, Union

from .errors import describe_value, DescriptionError

PACKAGE = 'serialdyn_ros'
PACKAGE_SCHEME = 'package://'
FILE_SCHEME = 'file://'
MAX_TEXT_BYTES = 1 << 20

Reference = Union[str, 'os.PathLike[str]']
_SCHEME = re.compile(r'[A-Za-z][A-Za-z0-9+.-]*://')
# The source tree: <repo>/serialdyn_ros/core/sources.py -> <repo> (holds config/).
_SOURCE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def resolve_path(reference: Reference, *, base_dir: Optional[str] = None,
                 path: str = '') -> str:
    """
    Return the absolute file path of ``reference`` (see the module notes for the rules).

    ``path`` names the field in error messages (``small_arm.urdf``, ``system_file``).
    """
    if isinstance(reference, os.PathLike):
        reference = os.fsdecode(os.fspath(reference))
    if not isinstance(reference, str) or not reference.strip():
        raise DescriptionError(path, 'must be a non-empty path or package:// URI, got '
                                     f'{describe_value(reference)}')
    if '\x00' in reference:
        raise DescriptionError(path, 'must not contain NUL characters')
    reference = reference.strip()
    if reference.startswith(PACKAGE_SCHEME):
        return resolve_package_uri(reference, path=path)
    if reference.startswith(FILE_SCHEME):
        file_path = reference[len(FILE_SCHEME):]
        if not os.path.isabs(file_path):
            raise DescriptionError(path, f'a file:// URI needs an absolute path, got '
                                         f'{reference!r}')
        return os.path.normpath(file_path)
    if _SCHEME.match(reference):
        raise DescriptionError(path, f'unsupported URI {reference!r} (use a file path, '
                                     'file:// or package://)')
    expanded = os.path.expanduser(reference)
    if os.path.isabs(expanded):
        return os.path.normpath(expanded)
    return os.path.normpath(os.path.join(os.path.abspath(base_dir or os.getcwd()), expanded))


def resolve_package_uri(uri: str, *, path: str = '') -> str:
    """Return the file of ``package://<package>/<relative path>``, inside the share dir."""
    package, _, relative = uri[len(PACKAGE_SCHEME):].partition('/')
    if not package or not relative.strip('/'):
        raise DescriptionError(path, f'{uri!r} must have the form '
                                     'package://<package>/<path>')
    root = os.path.normpath(package_share_directory(package, uri=uri, path=path))
    file_path = os.path.normpath(os.path.join(root, relative))
    if os.path.isabs(relative) or os.path.commonpath([root, file_path]) != root:
        raise DescriptionError(path, f'{uri!r} points outside the share directory of '
                                     f'package {package!r}')
    return file_path


def package_share_directory(package: str, *, uri: str = '', path: str = '') -> str:
    """
    Return the share directory of ``package``.

    From the ament index (``ament_index_python``, searching ``AMENT_PREFIX_PATH``); for this
    package, else the source tree (``config/`` next to the Python package); else an
    installed Python distribution of that name that ships it under
    ``cmeel.prefix/share/<package>`` (as the PyPI wheel of ``example-robot-data`` does).
    """
    searched = []
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        searched.append('the ament index (ament_index_python is not installed)')
    else:
        try:
            return get_package_share_directory(package)
        except (LookupError, ValueError, OSError):
            searched.append('the ament index (AMENT_PREFIX_PATH)')
    if package == PACKAGE and os.path.isdir(os.path.join(_SOURCE_ROOT, 'config')):
        return _SOURCE_ROOT
    names = dict.fromkeys([package, package.replace('_', '-'), package.replace('-', '_')])
    for name in names:
        try:
            distribution = importlib.metadata.distribution(name)
        except (importlib.metadata.PackageNotFoundError, ValueError):
            continue
        share = distribution.locate_file(os.path.join('cmeel.prefix', 'share', package))
        if os.path.isdir(share):
            return os.fspath(share)
    searched.append('the installed Python distributions')
    what = f'cannot resolve {uri!r}: ' if uri else ''
    hint = ' (pip install example-robot-data)' if 'example' in package else ''
    places = ' or '.join(searched)
    raise DescriptionError(path, f'{what}package {package!r} not found in {places}; '
                                 f'install it{hint} or give a file path')


def read_bounded(file_path: str, limit: int, *, what: str = '', path: str = '') -> bytes:
    """
    Return the bytes of a file of at most ``limit`` bytes (reading at most one more).

    ``what`` names the kind of file in messages (``'the URDF '``); ``path`` the field.
    """
    try:
        with open(file_path, 'rb') as stream:
            data = stream.read(limit + 1)
    except OSError as error:
        reason = error.strerror or str(error)
        raise DescriptionError(path, f'cannot read {what}{file_path!r}: {reason}') from None
    except ValueError as error:
        raise DescriptionError(path, f'cannot read {what}{file_path!r}: {error}') from None
    if len(data) > limit:
        raise DescriptionError(path, f'cannot read {what}{file_path!r}: the file is larger '
                                     f'than {limit} bytes')
    return data


def decode_text(data: bytes, file_path: str, *, what: str = '', path: str = '') -> str:
    """Return UTF-8 text (a byte-order mark is dropped) or refuse it naming the byte."""
    try:
        return data.decode('utf-8-sig')
    except UnicodeDecodeError as error:
        raise DescriptionError(path, f'cannot read {what}{file_path!r}: not UTF-8 text '
                                     f'({error.reason} at byte {error.start})') from None


def source_text(source: Any, *, limit: int = MAX_TEXT_BYTES, path: str = ''
                ) -> Tuple[str, Optional[str]]:
    """
    Return ``(text, file path)`` of a file path or of inline YAML text (path None).

    A path-like, or a ``str`` without a newline and ``':'`` or naming an existing file, is
    a path (read as given, within ``limit`` bytes); any other ``str`` is the text itself.
    """
    if isinstance(source, os.PathLike):
        file_path = os.fsdecode(os.fspath(source))
    elif isinstance(source, str):
        if ('\n' in source or ':' in source) and not is_file(source):
            if len(source) > limit or len(source.encode('utf-8', 'surrogatepass')) > limit:
                raise DescriptionError(path, f'the YAML text is larger than {limit} bytes')
            return source, None
        file_path = source
    else:
        raise DescriptionError(path, 'expected a file path or YAML text, '
                                     f'got {describe_value(source)}')
    data = read_bounded(file_path, limit, path=path)
    return decode_text(data, file_path, path=path), file_path


def is_file(text: str) -> bool:
    """Return True if ``text`` names an existing file."""
    try:
        return os.path.isfile(text)
    except (OSError, ValueError):
        return False
