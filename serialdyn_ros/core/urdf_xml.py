"""
Read URDF XML safely: bounded size, no DTDs or entities, the ROS parser (urdfdom-py).

At most :data:`MAX_URDF_BYTES` of XML are read; the XML is parsed by lxml with entity
expansion, DTD loading and network access off, and any ``DOCTYPE`` (and so any entity
declaration: XML bombs) is refused.  The tree is read by ``urdf_parser_py`` (urdfdom-py,
the ROS URDF parser).  Every problem raises :class:`~.errors.DescriptionError` with the
field path.  :func:`is_urdf_text` tells URDF XML from YAML or a path by its content.
"""

from __future__ import annotations

import os
import re
import threading
from typing import Any, Optional, Tuple, Union

from .errors import describe_value, DescriptionError
from .sources import read_bounded, resolve_path

MAX_URDF_BYTES = 4 << 20

_DOCTYPE = re.compile(rb'<!\s*(DOCTYPE|ENTITY)', re.IGNORECASE)
_PARSER_LOCK = threading.Lock()
_BLANKS = '\ufeff \t\r\n'


def read_urdf(reference: Union[str, 'os.PathLike[str]'], *, base_dir: Optional[str] = None,
              path: str = '') -> Tuple[bytes, str]:
    """
    Read a URDF file given by path, ``file://`` or ``package://`` URI.

    Return ``(bytes, where)``, ``where`` being `` in '<file>'`` for error messages.
    Relative paths are taken from ``base_dir`` (the working directory if None); see
    :func:`~.sources.resolve_path`.
    """
    file_path = resolve_path(reference, base_dir=base_dir, path=path)
    return read_bounded(file_path, MAX_URDF_BYTES, what='the URDF ', path=path), \
        f' in {file_path!r}'


def is_urdf_text(text: Any) -> bool:
    """
    Return whether ``text`` is URDF XML (rather than YAML or a path), by its content.

    True when the first character after blanks and a byte-order mark is ``<`` (an XML
    declaration, a comment or the root element) and the text does not start with ``<<``
    (a YAML merge key).  The root element is checked when the text is parsed: any other
    than ``<robot>`` is an error, not YAML.
    """
    if not isinstance(text, str):
        return False
    start = text.lstrip(_BLANKS)
    return start.startswith('<') and not start.startswith('<<')


def parse_urdf(xml: Union[str, bytes], *, where: str = '', path: str = '') -> Any:
    """
    Parse URDF text safely and return the ``urdf_parser_py`` robot.

    Refuse texts over :data:`MAX_URDF_BYTES`, malformed XML, any ``DOCTYPE`` (entity
    declarations, XML bombs) and a root element other than ``<robot>``.  Blanks (and a
    byte-order mark) before the first ``<`` of a text are dropped, as
    :func:`is_urdf_text` skips them (an XML declaration must come first).
    """
    if isinstance(xml, str):
        data = xml.lstrip(_BLANKS).encode('utf-8', 'surrogatepass')
    elif isinstance(xml, (bytes, bytearray)):
        data = bytes(xml)
    else:
        raise DescriptionError(path, f'must be URDF text, got {describe_value(xml)}')
    if len(data) > MAX_URDF_BYTES:
        raise DescriptionError(path, f'the URDF{where} is larger than {MAX_URDF_BYTES} bytes')
    if not data.strip():
        raise DescriptionError(path, f'the URDF{where} is empty')
    if _DOCTYPE.search(data):
        raise DescriptionError(path, f'the URDF{where} has a DOCTYPE or ENTITY declaration: '
                                     'DTDs and entities are not allowed (XML bomb '
                                     'protection)')
    try:
        from lxml import etree
        from urdf_parser_py import urdf as urdf_model
        from urdf_parser_py import xml_reflection
        from urdf_parser_py.xml_reflection import core as xml_core
    except ImportError as error:
        raise DescriptionError(path, 'reading a URDF needs the urdfdom-py package (pip '
                                     f'install urdfdom-py): {error}') from None
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False,
                             dtd_validation=False, huge_tree=False, remove_comments=True,
                             remove_pis=True, collect_ids=False)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as error:
        raise DescriptionError(path, f'invalid XML{where}: {error}') from None
    except (ValueError, etree.LxmlError) as error:
        raise DescriptionError(path, f'invalid XML{where}: {error}') from None
    docinfo = root.getroottree().docinfo
    if docinfo.doctype or docinfo.internalDTD is not None or docinfo.externalDTD is not None:
        raise DescriptionError(path, f'the URDF{where} has a DOCTYPE declaration: DTDs and '
                                     'entities are not allowed (XML bomb protection)')
    if root.tag != 'robot':
        raise DescriptionError(path, f'the root element of the URDF{where} must be <robot>, '
                                     f'got <{root.tag}>')
    # urdf_parser_py prints warnings (unknown tags and attributes) through a module-level
    # hook; silence it while this thread parses.
    with _PARSER_LOCK:
        saved = (xml_core.on_error, xml_reflection.on_error)
        xml_core.on_error = xml_reflection.on_error = _ignore
        try:
            robot = urdf_model.URDF.from_xml(
                root, xml_core.Path('robot', tree=etree.ElementTree(root)))
        except Exception as error:  # noqa: B902 - the parser raises bare Exception too
            raise DescriptionError(path, f'invalid URDF{where}: '
                                         f'{_one_line(error)}') from None
        finally:
            xml_core.on_error, xml_reflection.on_error = saved
    return robot


def _ignore(message: str) -> None:
    """Drop a urdf_parser_py warning."""


def _one_line(error: Exception) -> str:
    """Return an exception message on one line."""
    text = ' '.join(str(error).split())
    return text if len(text) <= 400 else text[:397] + '...'
