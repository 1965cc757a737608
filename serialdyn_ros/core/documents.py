r"""
Read a YAML document (a system description or one section of it) within resource limits.

The text is at most :data:`MAX_DOCUMENT_BYTES`; it is loaded with ``yaml.SafeLoader`` (as
``yaml.safe_load`` does, counting nodes while composing) and the loaded object is walked
with a budget of :data:`MAX_DOCUMENT_NODES` nodes (shared YAML aliases count each time they
are reached, which defuses alias bombs) and a nesting depth of at most
:data:`MAX_DOCUMENT_DEPTH`.  Every failure raises :class:`~.errors.DescriptionError`.
"""

from __future__ import annotations

import itertools
import os
from typing import Any, Dict, Iterator, List, Optional, Tuple, Union

import yaml

from .errors import describe_value, DescriptionError
from .sources import source_text

MAX_DOCUMENT_BYTES = 1 << 20
MAX_DOCUMENT_NODES = 100_000
MAX_DOCUMENT_DEPTH = 64

Source = Union[str, 'os.PathLike[str]']


def read_document(source: Source, *, what: str = 'system') -> Dict[Any, Any]:
    """
    Read a YAML mapping from a file path or from YAML text, within resource limits.

    ``source`` is a path (``str`` or path-like) to an existing file, or YAML text: a
    ``str`` that contains a newline or ``':'`` and is not an existing path.  ``what``
    names the document in error messages.
    """
    text, path = source_text(source, limit=MAX_DOCUMENT_BYTES)
    return parse_document(text, path, what)


def read_document_with_path(source: Source, *, what: str = 'system'
                            ) -> Tuple[Dict[Any, Any], Optional[str]]:
    """Return ``(document, file path or None for text)``, as :func:`read_document` reads."""
    text, path = source_text(source, limit=MAX_DOCUMENT_BYTES)
    return parse_document(text, path, what), path


def parse_document(text: str, path: Optional[str], what: str = 'system') -> Dict[Any, Any]:
    """Load YAML text with the safe loader and check it is a bounded mapping."""
    where = f' in {path!r}' if path else ''
    loader = None
    try:
        loader = _BoundedSafeLoader(text, where)
        doc = loader.get_single_data()
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        problem = error.problem or error.context or 'syntax error'
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        raise DescriptionError('', f'invalid YAML{where}{at}: {problem}') from None
    except DescriptionError:
        raise
    except yaml.YAMLError as error:
        detail = ' '.join(str(error).split())
        raise DescriptionError('', f'invalid YAML{where}: {detail}') from None
    except RecursionError:
        raise DescriptionError('', f'invalid YAML{where}: nested too deeply') from None
    except (ValueError, TypeError, OverflowError) as error:
        raise DescriptionError('', f'invalid YAML{where}: {error}') from None
    finally:
        if loader is not None:
            loader.dispose()
    if doc is None:
        raise DescriptionError('', f'the {what} description{where} is empty')
    if not isinstance(doc, dict):
        raise DescriptionError('', f'the {what} description{where} must be a mapping, '
                                   f'got {describe_value(doc)}')
    _check_budget(doc, where)
    return doc


_END = object()


class _BoundedSafeLoader(yaml.SafeLoader):
    """
    Load exactly like ``yaml.safe_load``, but stop early on too many or too deep nodes.

    Counting while composing bounds the parse time of a large document (the pure
    Python parser needs seconds per megabyte) and avoids deep recursion; aliases are
    counted once here and once per use by :func:`_check_budget`.
    """

    def __init__(self, text: str, where: str) -> None:
        super().__init__(text)
        self.where = where
        self.node_count = 0
        self.depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        """Compose one node within the node and depth budgets."""
        self.node_count += 1
        if self.node_count > MAX_DOCUMENT_NODES:
            raise _too_many_nodes(self.where)
        if self.depth >= MAX_DOCUMENT_DEPTH:
            raise _too_deep(self.where)
        self.depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def _too_many_nodes(where: str) -> DescriptionError:
    """Return the error for a document over the node budget."""
    return DescriptionError('', f'the document{where} has more than {MAX_DOCUMENT_NODES} '
                                'nodes (YAML aliases count every time they are used)')


def _too_deep(where: str) -> DescriptionError:
    """Return the error for a document nested too deeply."""
    return DescriptionError('', f'the document{where} is nested more than '
                                f'{MAX_DOCUMENT_DEPTH} levels deep')


def _check_budget(doc: Any, where: str) -> None:
    """Walk the loaded object, refusing too many nodes or too deep nesting."""
    count = 0
    stack: List[Iterator[Any]] = [iter((doc,))]
    while stack:
        node = next(stack[-1], _END)
        if node is _END:
            stack.pop()
            continue
        count += 1
        if count > MAX_DOCUMENT_NODES:
            raise _too_many_nodes(where)
        if len(stack) > MAX_DOCUMENT_DEPTH:
            raise _too_deep(where)
        if isinstance(node, dict):
            children: Iterator[Any] = itertools.chain.from_iterable(node.items())
        elif isinstance(node, (list, tuple)):
            children = iter(node)
        else:
            continue
        stack.append(children)
