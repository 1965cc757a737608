"""
Load a system description: read it, expand its URDF arms once, validate it.

The data path is ``source`` (a file or YAML text) -> :func:`~.documents.read_document`
(bounded YAML) -> :func:`~.urdf.expand_urdf_arms` (the only step that reads more files:
URDFs, resolved relative to the description's own directory by
:func:`~.sources.resolve_path`) -> :func:`~.validation.validate_document` (pure) ->
:class:`~.schema.System`.  Run-time value changes go through
:meth:`~.schema.System.with_values`, which reads nothing.
"""

from __future__ import annotations

import os
from typing import Any, Mapping, Optional

from .documents import read_document_with_path, Source
from .schema import System
from .urdf import expand_urdf_arms
from .validation import validate_document


def load_system(source: Source) -> System:
    """Read a system description (file path or YAML text) and validate it."""
    document, path = read_document_with_path(source)
    return system_from_document(document, source=path)


def system_from_document(doc: Mapping[Any, Any], source: Optional[str] = None, *,
                         base_dir: Optional[str] = None) -> System:
    """
    Expand the URDF arms of a loaded document and validate it.

    ``urdf:`` paths are relative to ``base_dir``, by default the directory of ``source``
    (the file the document came from), else the working directory.
    """
    if base_dir is None and source:
        base_dir = os.path.dirname(os.path.abspath(source))
    return validate_document(expand_urdf_arms(doc, base_dir), source=source)
