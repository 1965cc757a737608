"""
Find and load the system a ``serialdyn`` command names: a file, a URI or an embedded config.

=======================  ==========================================================
Function                 Meaning
=======================  ==========================================================
``embedded_configs()``   the embedded configuration names and their YAML files
``resolve_system(spec)`` the YAML file of a path, ``package://``/``file://`` URI or name
``load(spec)``           the validated :class:`~serialdyn_ros.core.description.System`
=======================  ==========================================================
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from .cli_arguments import CliError, print_warnings

PACKAGE = 'serialdyn_ros'


def config_dirs() -> List[Path]:
    """Return where embedded configurations are looked up, in order."""
    dirs = []
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(Path(get_package_share_directory(PACKAGE)) / 'config')
    except Exception:  # noqa: B902 - not installed, no ament index: use the source tree
        pass
    dirs.append(Path(__file__).resolve().parent.parent / 'config')
    return [d for d in dirs if d.is_dir()]


def embedded_configs() -> Dict[str, Path]:
    """Return the embedded configuration names and their files (first found wins)."""
    found: Dict[str, Path] = {}
    for directory in config_dirs():
        for path in sorted(directory.glob('*.yaml')):
            if not path.name.endswith('.params.yaml'):  # ROS parameter files, not systems
                found.setdefault(path.stem, path)
    return found


def resolve_system(spec: str) -> Path:
    """
    Return the YAML file of ``spec``: a path, a URI, or the name of an embedded config.

    Paths and URIs (``package://``, ``file://``) follow the package's one resolver,
    :func:`~serialdyn_ros.core.sources.resolve_path`.
    """
    from .core.sources import resolve_path
    if '://' in spec:
        return Path(resolve_path(spec, path='SYSTEM'))
    path = Path(spec)
    if path.exists():
        return path
    configs = embedded_configs()
    if spec in configs:
        return configs[spec]
    if os.sep in spec or (os.altsep and os.altsep in spec) or path.suffix:
        raise CliError(f'cannot read {spec!r}: no such file')
    names = ', '.join(sorted(configs)) or 'none found'
    raise CliError(f'cannot read {spec!r}: no such file, and not an embedded config '
                   f'({names})')


def load(spec: str, settings: Optional[Sequence[Sequence[str]]] = None):
    """
    Load and validate the system ``spec`` (file or embedded name).

    Its warnings go to stderr, unless ``settings`` (``--set``) are given: then
    :func:`checked_settings` prints those at the values set.
    """
    from .core.description import read_document, system_from_document
    path = resolve_system(spec)
    document = read_document(path)
    system = system_from_document(document, source=str(path))
    if not settings:
        print_warnings(system.warnings)
    return system
