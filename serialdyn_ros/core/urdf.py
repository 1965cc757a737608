r"""
Turn the serial chain between two links of a URDF into an arm of the system description.

In a system YAML an arm may be given as a URDF instead of a ``joints:`` list::

    small_arm:
      name: ur5                       # optional; default: the URDF robot name
      urdf: urdf/ur5.urdf             # file (relative to the YAML file), file:// or
                                      # package://<package>/<path>; or urdf_xml: <text>
      root_link: base_link            # the arm's base frame
      tip_link: tool0                 # the arm's tip (mount) frame
      flexible_links:                 # optional: beams replacing rigid links, by name
        forearm_link: {length: l4, mass_per_length: rhoA4, flexural_rigidity: EI4}
      tip: {xyz: [0, 0, 0.1]}         # optional: mount frame in the tip_link frame

:func:`expand_urdf_arms` rewrites such arms into the plain ``joints:`` form (with numeric
values) before the loader validates the document, so every check of the loader applies
to them as well; :func:`arm_from_urdf` builds one :class:`~.description.Arm` directly.

**URDF text in place of a section** (the node's ``large_arm``/``small_arm`` parameters and
``robot_description`` messages).  :func:`is_urdf_text` tells URDF XML from YAML by
content: the first character after blanks (and a byte-order mark) is ``<``, which starts
an XML declaration, a comment or the ``<robot>`` element but no YAML mapping (``<<``, a
YAML merge key, is not XML).  :func:`urdf_text_arm` makes it an ``urdf_xml`` section:
``name``, ``flexible_links``, ``tip``, ``root_link`` and ``tip_link`` come from the section
it replaces when that one is URDF-based, chain ends given explicitly win, and missing
ones come from :func:`default_chain_ends`: ``root_link`` is the URDF's root link, and
``tip_link`` the end of the chain below it when the tree there does not branch (fixed
joints count); if it branches, the error lists the leaf links to choose from.

**The chain.**  The joints on the tree path ``root_link -> tip_link`` become the arm,
base to tip.  ``revolute`` and ``continuous`` joints become revolute joints and
``prismatic`` joints stay prismatic, each named like its URDF joint (the coordinate name
in ``joint_states``).  ``fixed`` joints are merged: their origins are folded into the
origin of the next moving joint (or into the arm's ``tip``), and every link held by
fixed joints to the child link :math:`\ell_k` of a moving joint, on the path or off it
(also beyond ``tip_link``), is part of the rigid body :math:`\mathcal B_k` of that
joint.  Links before the first moving joint do not move with the arm and are left out
(they ride on whatever carries the arm), and so are the subtrees behind moving joints
off the path (gripper fingers, for instance).  ``floating`` and ``planar`` joints and
joints with ``<mimic>`` on the path are refused, naming the joint.

**Inertia.**  A link's ``<inertial>`` gives its mass :math:`m_i`, the pose
:math:`(R_{o,i}, p_{o,i})` of its inertial frame in the link frame and the tensor
:math:`I_i` about the COM in the inertial frame's axes.  With :math:`(R_i, p_i)` the pose
of link :math:`i` in the frame of :math:`\ell_k` (the product of fixed-joint origins):

.. math::

    m = \sum_i m_i, \qquad
    c_i = p_i + R_i\,p_{o,i}, \qquad
    c = \frac{1}{m} \sum_i m_i\,c_i,

    I_c = \sum_i \Big[ (R_i R_{o,i})\,I_i\,(R_i R_{o,i})^T
          + m_i \big( |c_i - c|^2\,\mathbf 1 - (c_i - c)(c_i - c)^T \big) \Big],

which is the description's ``mass``, ``com`` (link frame) and ``inertia`` (about the COM,
link axes) of the body.  A single link with a zero inertial ``rpy`` keeps its URDF
numbers unchanged.

**Right angles.**  URDFs write :math:`\pi/2` as decimals (``1.57079632679``,
``1.5707963267948966``), whose cosine is a tiny non-zero float that keeps every term
alive in the symbolic closed form (the Panda's inertia matrix grows tenfold).  So angles
within :data:`ANGLE_SNAP` (1e-9 rad) of a multiple of :math:`\pi/2` are taken as exact
(``'pi/2'`` in the arm mapping, exact 0 and +-1 in merged frames); the change is below
1e-9 rad.  Rounding noise of composed frames and merged tensors below
:data:`ZERO_TOLERANCE` of their scale is set to 0 for the same reason.

**Flexible links.**  ``flexible_links: {name: {...}}`` takes the fields of the spec's
``flexible:`` mapping for the link moved by a joint of the chain (the beam lies along
+x of the URDF link frame).  It replaces that link's rigid inertia; it may carry only
massless fixed links.  The next origin is re-expressed in the beam's tip frame, i.e.
:math:`x \to x - \text{length}`, so that the undeformed chain keeps the URDF frames.

**Safety.**  At most :data:`MAX_URDF_BYTES` of XML are read; the XML is parsed by lxml
with entity expansion, DTD loading and network access off, and any ``DOCTYPE`` (and so
any entity declaration: XML bombs) is refused.  The tree is read by ``urdf_parser_py``
(urdfdom-py, the ROS URDF parser).  Every problem raises
:class:`~.description.DescriptionError` with the field path.

==================  ======  ==========================================================
Symbol              Shape   Meaning
==================  ======  ==========================================================
``R_i``, ``p_i``    3x3, 3  pose of a merged link in the moving link's frame
``R_o``, ``p_o``    3x3, 3  URDF ``<inertial><origin>`` (rpy, xyz) in its link frame
``I_i``             3x3     URDF ``<inertia>``, about the COM, inertial-frame axes
``m``, ``c``        1, 3    mass and COM of the merged body, in the moving link frame
``I_c``             3x3     inertia of the merged body about ``c``, link axes
==================  ======  ==========================================================
"""

from __future__ import annotations

import importlib.metadata
import math
import os
import re
import threading
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from .description import Arm, arm_from_document, DescriptionError, describe_value

MAX_URDF_BYTES = 4 << 20
URDF_ARM_KEYS = ('name', 'urdf', 'urdf_xml', 'root_link', 'tip_link', 'flexible_links',
                 'tip')
MOVING_TYPES = {'revolute': 'revolute', 'continuous': 'revolute', 'prismatic': 'prismatic'}
REFUSED_TYPES = ('floating', 'planar')
# Noise left by composing transforms: entries this small relative to their scale are 0.
ZERO_TOLERANCE = 1e-13
# Angles within this of a multiple of pi/2 are taken as exact (URDFs write pi/2 as
# 1.57079632679...): sin and cos then are exactly 0 and +-1 in the closed form.
ANGLE_SNAP = 1e-9
AXIS_TOLERANCE = 1e-12

_IDENTIFIER = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
_DOCTYPE = re.compile(rb'<!\s*(DOCTYPE|ENTITY)', re.IGNORECASE)
_PARSER_LOCK = threading.Lock()
_RIGHT_ANGLES = {0: 0.0, 1: 'pi/2', 2: 'pi', -1: '-pi/2', -2: '-pi'}
_BLANKS = '\ufeff \t\r\n'
# Fields of a URDF-based section kept when URDF text replaces the section.
_KEPT_KEYS = ('name', 'flexible_links', 'tip', 'root_link', 'tip_link')

UrdfSource = Union[str, bytes, 'os.PathLike[str]']
Matrix = np.ndarray


# --------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------


def expand_urdf_arms(document: Any, base_dir: Optional[str] = None) -> Any:
    """
    Return ``document`` with every URDF arm rewritten into the plain ``joints:`` form.

    ``large_arm`` and ``small_arm`` mappings that have a ``urdf`` or ``urdf_xml`` key are
    replaced by the arm mapping of :func:`urdf_arm_document`; ``urdf`` paths are relative
    to ``base_dir`` (the YAML file's directory; the working directory if None).  The
    input is not modified; anything that is not a mapping is returned unchanged, for the
    loader to report.
    """
    if not isinstance(document, Mapping):
        return document
    result = dict(document)
    for key in ('large_arm', 'small_arm'):
        arm = document.get(key)
        if isinstance(arm, Mapping) and ('urdf' in arm or 'urdf_xml' in arm):
            result[key] = _expand_arm(arm, base_dir, key)
    return result


def arm_from_urdf(urdf_xml_or_path: UrdfSource, root_link: str, tip_link: str, *,
                  name: Optional[str] = None,
                  flexible_links: Optional[Mapping[str, Mapping[str, Any]]] = None,
                  parameters: Optional[Mapping[str, float]] = None, path: str = '',
                  tip: Optional[Mapping[str, Any]] = None,
                  base_dir: Optional[str] = None) -> Arm:
    """
    Build the :class:`Arm` of the chain ``root_link -> tip_link`` of a URDF.

    ``urdf_xml_or_path`` is URDF text (a string starting with ``<``, or bytes), a file
    path, a ``file://`` or a ``package://`` URI.  ``flexible_links`` maps link names to
    the spec's ``flexible:`` fields, which (like ``tip``) may use the names of
    ``parameters`` (name -> default value).  ``path`` prefixes error messages.
    """
    if isinstance(urdf_xml_or_path, (bytes, bytearray)) or is_urdf_text(urdf_xml_or_path):
        xml, reference = urdf_xml_or_path, None
    else:
        xml, reference = None, urdf_xml_or_path
    doc = urdf_arm_document(reference, root_link, tip_link, urdf_xml=xml, name=name,
                            flexible_links=flexible_links, tip=tip, base_dir=base_dir,
                            path=path)
    return arm_from_document(doc, dict(parameters or {}), path)


def urdf_arm_document(urdf: Optional[Union[str, 'os.PathLike[str]']], root_link: str,
                      tip_link: str, *, urdf_xml: Optional[Union[str, bytes]] = None,
                      name: Optional[str] = None,
                      flexible_links: Optional[Mapping[str, Mapping[str, Any]]] = None,
                      tip: Optional[Mapping[str, Any]] = None,
                      base_dir: Optional[str] = None, path: str = '') -> Dict[str, Any]:
    """
    Return the plain arm mapping (``name``, ``joints``, ``tip``) of a URDF chain.

    Give exactly one of ``urdf`` (path or URI) and ``urdf_xml`` (text).  Numbers are
    Python floats (or ``'pi/2'``-like text for right angles, see the module notes);
    flexible fields and ``tip`` entries are passed on as given, for the loader to parse.
    """
    urdf_path = _join(path, 'urdf_xml' if urdf is None else 'urdf')
    if (urdf is None) == (urdf_xml is None):
        raise DescriptionError(path, 'give exactly one of urdf (a path or URI) and urdf_xml')
    if urdf is not None:
        data, where = read_urdf(urdf, base_dir=base_dir, path=urdf_path)
    else:
        data, where = urdf_xml, ''
    robot = parse_urdf(data, where=where, path=urdf_path)
    return _ChainBuilder(robot, where, path, urdf_path).build(
        root_link, tip_link, name, flexible_links, tip)


def read_urdf(reference: Union[str, 'os.PathLike[str]'], *, base_dir: Optional[str] = None,
              path: str = '') -> Tuple[bytes, str]:
    """
    Read a URDF file given by path, ``file://`` or ``package://`` URI.

    Return ``(bytes, where)``, ``where`` being `` in '<file>'`` for error messages.
    Relative paths are taken from ``base_dir`` (the working directory if None).
    """
    file_path = resolve_urdf_path(reference, base_dir=base_dir, path=path)
    where = f' in {file_path!r}'
    try:
        with open(file_path, 'rb') as stream:
            data = stream.read(MAX_URDF_BYTES + 1)
    except OSError as error:
        reason = error.strerror or str(error)
        raise DescriptionError(path, f'cannot read the URDF {file_path!r}: {reason}') \
            from None
    except ValueError as error:
        raise DescriptionError(path, f'cannot read the URDF {file_path!r}: {error}') from None
    if len(data) > MAX_URDF_BYTES:
        raise DescriptionError(path, f'the URDF {file_path!r} is larger than '
                                     f'{MAX_URDF_BYTES} bytes')
    return data, where


def resolve_urdf_path(reference: Union[str, 'os.PathLike[str]'], *,
                      base_dir: Optional[str] = None, path: str = '') -> str:
    """Return the file path of a URDF path, ``file://`` or ``package://`` URI."""
    if isinstance(reference, os.PathLike):
        reference = os.fsdecode(os.fspath(reference))
    if not isinstance(reference, str) or not reference.strip():
        raise DescriptionError(path, 'must be a non-empty path or package:// URI, got '
                                     f'{describe_value(reference)}')
    if '\x00' in reference:
        raise DescriptionError(path, 'must not contain NUL characters')
    if reference.startswith('package://'):
        return resolve_package_uri(reference, path=path)
    if reference.startswith('file://'):
        file_path = reference[len('file://'):]
        if not os.path.isabs(file_path):
            raise DescriptionError(path, f'a file:// URI needs an absolute path, got '
                                         f'{reference!r}')
        return file_path
    if re.match(r'[A-Za-z][A-Za-z0-9+.-]*://', reference):
        raise DescriptionError(path, f'unsupported URI {reference!r} (use a file path, '
                                     'file:// or package://)')
    if os.path.isabs(reference):
        return reference
    return os.path.join(base_dir if base_dir else os.getcwd(), reference)


def resolve_package_uri(uri: str, *, path: str = '') -> str:
    """
    Return the file of ``package://<package>/<relative path>``.

    The package's share directory comes from the ament index (``ament_index_python``,
    searching ``AMENT_PREFIX_PATH``), else from an installed Python distribution of that
    name that ships it under ``cmeel.prefix/share/<package>`` (as the PyPI wheel of
    ``example-robot-data`` does).
    """
    package, _, relative = uri[len('package://'):].partition('/')
    if not package or not relative.strip('/'):
        raise DescriptionError(path, f'{uri!r} must have the form '
                                     'package://<package>/<path>')
    share = package_share_directory(package, uri=uri, path=path)
    root = os.path.realpath(share)
    file_path = os.path.realpath(os.path.join(root, relative))
    if os.path.commonpath([root, file_path]) != root:
        raise DescriptionError(path, f'{uri!r} points outside the share directory of '
                                     f'package {package!r}')
    return file_path


def package_share_directory(package: str, *, uri: str = '', path: str = '') -> str:
    """Return the share directory of ``package`` (see :func:`resolve_package_uri`)."""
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


# --------------------------------------------------------------------------------------
# URDF text in place of an arm section
# --------------------------------------------------------------------------------------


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


def is_urdf_arm(section: Any) -> bool:
    """Return whether an arm section is given by a URDF (``urdf`` or ``urdf_xml`` key)."""
    return isinstance(section, Mapping) and ('urdf' in section or 'urdf_xml' in section)


def with_chain_ends(section: Any, root_link: str = '', tip_link: str = '', *,
                    path: str = '', fields: Tuple[str, str] = ('root_link', 'tip_link')
                    ) -> Any:
    """
    Return a URDF arm section with the non-empty ``root_link``/``tip_link`` set in it.

    ``fields`` name the two settings in errors (the node's ``small_arm_root_link``, ...);
    setting one for a section that is not URDF-based (``path`` names it) is an error.
    """
    if not root_link and not tip_link:
        return section
    if not is_urdf_arm(section):
        field = fields[0] if root_link else fields[1]
        raise DescriptionError(field, f'is set, but {path or "the arm"} is not given by a '
                                      'URDF (give URDF XML, or urdf: in its section)')
    ends = {'root_link': root_link, 'tip_link': tip_link}
    return dict(section, **{key: value for key, value in ends.items() if value})


def urdf_text_arm(xml: str, base: Any = None, root_link: str = '', tip_link: str = '', *,
                  path: str = '', fields: Tuple[str, str] = ('root_link', 'tip_link')
                  ) -> Dict[str, Any]:
    """
    Return the arm section (``urdf_xml`` form) of an arm given as URDF text.

    ``base`` is the section it replaces: when that is URDF-based, its ``name``,
    ``flexible_links``, ``tip``, ``root_link`` and ``tip_link`` are kept.  Non-empty
    ``root_link``/``tip_link`` override, and chain ends still missing come from
    :func:`default_chain_ends` (``fields`` name them in its errors).
    """
    section: Dict[str, Any] = {'urdf_xml': xml}
    if is_urdf_arm(base):
        section.update({key: base[key] for key in _KEPT_KEYS if key in base})
    section = with_chain_ends(section, root_link, tip_link, path=path, fields=fields)
    if 'root_link' not in section or 'tip_link' not in section:
        section['root_link'], section['tip_link'] = default_chain_ends(
            xml, section.get('root_link', ''), section.get('tip_link', ''), path=path,
            fields=fields)
    return section


def default_chain_ends(xml: Union[str, bytes], root_link: str = '', tip_link: str = '', *,
                       path: str = '', fields: Tuple[str, str] = ('root_link', 'tip_link')
                       ) -> Tuple[str, str]:
    """
    Return ``(root_link, tip_link)`` of the arm of a URDF, the empty ones defaulted.

    ``root_link`` defaults to the root link of the URDF (the link that is no joint's
    child) and ``tip_link`` to the end of the chain below ``root_link``, when no link
    there has more than one child joint (fixed joints count).  Otherwise raise
    :class:`DescriptionError` naming the setting to give (``fields``: the names of the
    root and the tip setting) and listing the leaf links below ``root_link``.
    """
    robot = parse_urdf(xml, path=path)
    builder = _ChainBuilder(robot, '', path, path)
    root_field, tip_field = fields
    if root_link:
        root = _text(root_link, root_field)
        if root not in builder.links:
            raise DescriptionError(root_field, f'no link {root!r} in the URDF (links: '
                                               f'{_names(builder.links)})')
    else:
        roots = [name for name in builder.links if name not in builder.parent_joint]
        if len(roots) != 1:
            found = f'{len(roots)} root links ({_names(roots)})' if roots else 'no root link'
            raise DescriptionError(root_field, f'the URDF has {found}: set {root_field} to '
                                               "the link of the arm's base")
        root = roots[0]
    if tip_link:
        return root, _text(tip_link, tip_field)
    link, seen = root, {root}
    while True:
        below = builder.child_joints.get(link, [])
        if len(below) > 1:
            raise DescriptionError(tip_field, f'the URDF tree below {root!r} branches at '
                                              f'link {link!r} (joints '
                                              f'{_names([j.name for j in below])}): set '
                                              f'{tip_field} to the link that ends the arm, '
                                              f'one of the leaf links '
                                              f'{_names(_leaves(builder, root))}')
        if not below:
            break
        link = below[0].child
        if link in seen:
            raise DescriptionError(tip_field, f'the joints below {root!r} form a loop')
        seen.add(link)
    if link == root:
        raise DescriptionError(root_field, f'no joint below link {root!r} in the URDF: set '
                                           f"{root_field} to the link of the arm's base")
    return root, link


def _leaves(builder: '_ChainBuilder', root: str) -> List[str]:
    """Return the links without child joints below ``root``, in depth-first order."""
    leaves, stack, seen = [], [root], set()
    while stack:
        link = stack.pop()
        if link in seen:
            continue
        seen.add(link)
        below = builder.child_joints.get(link, [])
        if not below:
            leaves.append(link)
        stack.extend(joint.child for joint in reversed(below))
    return leaves


def _names(names: Sequence[str], limit: int = 20) -> str:
    """Return names as a quoted, comma-separated list of at most ``limit`` entries."""
    names = list(names)
    shown = ', '.join(repr(n) for n in names[:limit])
    return shown + (', ...' if len(names) > limit else '')


# --------------------------------------------------------------------------------------
# The YAML form
# --------------------------------------------------------------------------------------


def _expand_arm(arm: Mapping[Any, Any], base_dir: Optional[str], path: str) -> Dict:
    """Rewrite one ``{urdf: ...}`` arm mapping into the plain form."""
    for key in arm:
        if key == 'joints':
            raise DescriptionError(path, "give either 'joints' or 'urdf'/'urdf_xml', not "
                                         'both')
        if not isinstance(key, str) or key not in URDF_ARM_KEYS:
            raise DescriptionError(path, f'unknown key {key!r} for an arm given by a URDF '
                                         f"(allowed: {', '.join(URDF_ARM_KEYS)})")
    if 'urdf' in arm and 'urdf_xml' in arm:
        raise DescriptionError(path, "give either 'urdf' or 'urdf_xml', not both")
    links = {}
    for key in ('root_link', 'tip_link'):
        if key not in arm:
            raise DescriptionError(_join(path, key), 'is required for an arm given by a '
                                                     'URDF')
        links[key] = _text(arm[key], _join(path, key))
    name = _text(arm['name'], _join(path, 'name')) if 'name' in arm else None
    if 'urdf' in arm:
        urdf = _text(arm['urdf'], _join(path, 'urdf'))
        xml = None
    else:
        urdf = None
        xml = _text(arm['urdf_xml'], _join(path, 'urdf_xml'))
    return urdf_arm_document(urdf, links['root_link'], links['tip_link'], urdf_xml=xml,
                             name=name, flexible_links=arm.get('flexible_links'),
                             tip=arm.get('tip'), base_dir=base_dir, path=path)


class _ChainBuilder:
    """Walk a parsed URDF and emit the plain arm mapping of one chain."""

    def __init__(self, robot: Any, where: str, path: str, urdf_path: str) -> None:
        self.robot = robot
        self.where = where
        self.path = path
        self.urdf_path = urdf_path
        self.links: Dict[str, Any] = {}
        self.parent_joint: Dict[str, Any] = {}
        self.child_joints: Dict[str, List[Any]] = {}
        for link in robot.links:
            if link.name in self.links:
                self.fail(f'link {link.name!r} is defined twice')
            self.links[link.name] = link
        seen_joints = set()
        for joint in robot.joints:
            if joint.name in seen_joints:
                self.fail(f'joint {joint.name!r} is defined twice')
            seen_joints.add(joint.name)
            for role, link in (('parent', joint.parent), ('child', joint.child)):
                if link not in self.links:
                    self.fail(f'joint {joint.name!r}: its {role} link {link!r} is not '
                              'defined')
            if joint.child in self.parent_joint:
                self.fail(f'link {joint.child!r} is the child of two joints '
                          f'({self.parent_joint[joint.child].name!r} and {joint.name!r}); '
                          'a URDF must be a tree')
            self.parent_joint[joint.child] = joint
            self.child_joints.setdefault(joint.parent, []).append(joint)

    def fail(self, reason: str, path: Optional[str] = None) -> None:
        """Raise a :class:`DescriptionError` about the URDF."""
        raise DescriptionError(self.urdf_path if path is None else path,
                               f'{reason}{self.where}' if self.where else reason)

    # -- the chain -------------------------------------------------------------------

    def chain(self, root_link: str, tip_link: str) -> List[Any]:
        """Return the joints of the path root -> tip, checking the links and joints."""
        for key, link in (('root_link', root_link), ('tip_link', tip_link)):
            if link not in self.links:
                names = sorted(self.links)
                shown = ', '.join(names[:12]) + (', ...' if len(names) > 12 else '')
                self.fail(f'no link {link!r} in the URDF (links: {shown})',
                          _join(self.path, key))
        if root_link == tip_link:
            self.fail(f'tip_link {tip_link!r} is root_link: the chain has no joint',
                      _join(self.path, 'tip_link'))
        joints: List[Any] = []
        link = tip_link
        visited = [tip_link]
        while link != root_link:
            joint = self.parent_joint.get(link)
            if joint is None:
                shown = ' <- '.join(visited[:12]) + (' <- ...' if len(visited) > 12 else '')
                self.fail(f'tip_link {tip_link!r} is not a descendant of root_link '
                          f'{root_link!r} (going up from it: {shown})',
                          _join(self.path, 'tip_link'))
            if joint.parent in visited:
                self.fail(f'the joints above link {link!r} form a loop')
            joints.append(joint)
            link = joint.parent
            visited.append(link)
        joints.reverse()
        for joint in joints:
            self.check_joint(joint)
        if not any(j.type in MOVING_TYPES for j in joints):
            self.fail(f'the chain {root_link!r} -> {tip_link!r} has no moving joint (only '
                      f"fixed joints: {', '.join(repr(j.name) for j in joints)})")
        return joints

    def check_joint(self, joint: Any) -> None:
        """Refuse joints that cannot be part of an arm."""
        kind = joint.type
        if kind in REFUSED_TYPES:
            self.fail(f'joint {joint.name!r} is a {kind} joint: only revolute, continuous, '
                      'prismatic and fixed joints can be part of an arm')
        if kind not in MOVING_TYPES and kind != 'fixed':
            self.fail(f'joint {joint.name!r} has the unsupported type {kind!r}')
        if joint.mimic is not None:
            self.fail(f'joint {joint.name!r} mimics joint {joint.mimic.joint!r}: mimic '
                      'joints are not supported (every joint of an arm is a coordinate)')
        if kind in MOVING_TYPES:
            if not isinstance(joint.name, str) or not _IDENTIFIER.fullmatch(joint.name):
                self.fail(f'joint {joint.name!r} cannot be a coordinate name: it must be '
                          'an identifier ([A-Za-z_][A-Za-z0-9_]*)')

    # -- frames and bodies ------------------------------------------------------------

    def origin(self, joint: Any) -> Tuple[List[float], List[float]]:
        """Return a joint origin's xyz and rpy, checked finite."""
        return self.pose(joint.origin, f'joint {joint.name!r}: origin')

    def pose(self, pose: Any, what: str) -> Tuple[List[float], List[float]]:
        """Return the xyz and rpy of a URDF pose; None is the identity."""
        xyz = [0.0, 0.0, 0.0] if pose is None or pose.xyz is None else list(pose.xyz)
        rpy = [0.0, 0.0, 0.0] if pose is None or pose.rpy is None else list(pose.rpy)
        return self.finite(xyz, f'{what} xyz'), self.finite(rpy, f'{what} rpy')

    def finite(self, values: Sequence[Any], what: str) -> List[float]:
        """Return the values as floats, refusing non-finite ones."""
        out = []
        for value in values:
            number = float(value)
            if not math.isfinite(number):
                self.fail(f'{what} must be finite, got {value!r}')
            out.append(number + 0.0)
        return out

    def rigid_group(self, link_name: str) -> List[Tuple[Any, Matrix]]:
        """Return the links fixed to ``link_name`` (itself first), with their poses."""
        group = []
        seen = set()
        stack = [(link_name, np.eye(4))]
        while stack:
            name, frame = stack.pop()
            if name in seen:
                self.fail(f'the fixed joints below link {link_name!r} form a loop')
            seen.add(name)
            group.append((self.links[name], frame))
            for joint in self.child_joints.get(name, ()):
                if joint.type == 'fixed':
                    stack.append((joint.child, frame @ transform(*self.origin(joint))))
        return group

    def body(self, group: Sequence[Tuple[Any, Matrix]]) -> List[Tuple[Any, ...]]:
        """Return ``(name, mass, com, inertia, exact)`` of a rigid group's massive links."""
        parts = []
        for link, frame in group:
            inertial = link.inertial
            if inertial is None:
                continue
            what = f'link {link.name!r}: inertial'
            (mass,) = self.finite([inertial.mass if inertial.mass is not None else 0.0],
                                  f'{what} mass')
            tensor = inertial.inertia
            entries = self.finite(
                [0.0 if tensor is None else getattr(tensor, key)
                 for key in ('ixx', 'ixy', 'ixz', 'iyy', 'iyz', 'izz')], f'{what} inertia')
            if mass < 0.0:
                self.fail(f'{what} mass must be >= 0, got {mass!r}')
            ixx, ixy, ixz, iyy, iyz, izz = entries
            inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            if mass == 0.0:
                if np.any(inertia != 0.0):
                    self.fail(f'{what} mass is 0 but its inertia is not zero')
                continue
            xyz, rpy = self.pose(inertial.origin, f'{what} origin')
            exact = not any(rpy) and np.array_equal(frame, np.eye(4))
            if not exact:
                rotation = frame[:3, :3] @ rotation_rpy(rpy, snap=True)
                inertia = rotation @ inertia @ rotation.T
                inertia = (inertia + inertia.T) / 2
            com = frame[:3, :3] @ np.array(xyz) + frame[:3, 3]
            parts.append((link.name, mass, com, inertia, exact))
        return parts

    # -- output -------------------------------------------------------------------------

    def build(self, root_link: Any, tip_link: Any, name: Optional[str],
              flexible: Optional[Mapping[Any, Any]], tip: Any) -> Dict[str, Any]:
        """Return the plain arm mapping of the chain."""
        root_link = _text(root_link, _join(self.path, 'root_link'))
        tip_link = _text(tip_link, _join(self.path, 'tip_link'))
        joints = self.chain(root_link, tip_link)
        moving = [j for j in joints if j.type in MOVING_TYPES]
        flexible = self.flexible(flexible, moving)
        out_joints = []
        pending: List[Tuple[List[float], List[float]]] = []
        shift: Any = None
        for joint in joints:
            pending.append(self.origin(joint))
            if joint.type == 'fixed':
                continue
            xyz, rpy = compose_origins(pending, shift)
            pending = []
            item: Dict[str, Any] = {
                'name': joint.name, 'type': MOVING_TYPES[joint.type],
                'axis': self.axis(joint), 'origin': {'xyz': xyz, 'rpy': rpy},
                'link': self.link(joint.child, flexible),
            }
            out_joints.append(item)
            shift = flexible[joint.child]['length'] if joint.child in flexible else None
        arm: Dict[str, Any] = {
            'name': name if name is not None else (self.robot.name or self.path or 'arm'),
            'joints': out_joints,
        }
        tip_doc = self.tip(tip, pending, shift)
        if tip_doc is not None:
            arm['tip'] = tip_doc
        return arm

    def axis(self, joint: Any) -> List[float]:
        """Return the unit joint axis: the URDF default is x, and it is normalised."""
        axis = self.finite([1.0, 0.0, 0.0] if joint.axis is None else joint.axis,
                           f'joint {joint.name!r}: axis')
        norm = math.sqrt(sum(a * a for a in axis))
        if norm == 0.0:
            self.fail(f'joint {joint.name!r}: axis must not be the zero vector')
        if abs(norm - 1.0) > AXIS_TOLERANCE:
            axis = [a / norm for a in axis]
        return [_clean(a, 1.0) for a in axis]

    def link(self, link_name: str, flexible: Mapping[str, Mapping[str, Any]]) -> Dict:
        """Return the link mapping of the body moved by one joint."""
        parts = self.body(self.rigid_group(link_name))
        if link_name in flexible:
            carried = [p[0] for p in parts if p[0] != link_name]
            if carried:
                self.fail(f'flexible link {link_name!r} carries the massive link(s) '
                          f"{', '.join(repr(n) for n in carried)} through fixed joints; a "
                          'flexible link can carry only massless fixed links',
                          _join(_join(self.path, 'flexible_links'), link_name))
            return {'name': link_name, 'flexible': dict(flexible[link_name])}
        if not parts:
            return {'name': link_name}
        mass, com, inertia = merge_bodies(parts)
        single = len(parts) == 1 and parts[0][4]
        com_scale = max(1e-300, max(float(np.abs(p[2]).max()) for p in parts))
        inertia_scale = max(1e-300, float(np.abs(inertia).max()))
        return {
            'name': link_name,
            'mass': mass,
            'com': [_clean(c, com_scale, exact=single) for c in com],
            'inertia': {key: _clean(inertia[r, c], inertia_scale, exact=single)
                        for key, (r, c) in _INERTIA_INDEX.items()},
        }

    def flexible(self, flexible: Any, moving: Sequence[Any]) -> Dict[str, Dict]:
        """Check ``flexible_links`` against the links moved by the chain's joints."""
        path = _join(self.path, 'flexible_links')
        if flexible is None:
            return {}
        if not isinstance(flexible, Mapping):
            raise DescriptionError(path, 'must be a mapping of link name -> flexible '
                                         f'fields, got {describe_value(flexible)}')
        moved = [j.child for j in moving]
        out = {}
        for link_name, fields in flexible.items():
            link_path = _join(path, link_name)
            if not isinstance(link_name, str) or link_name not in moved:
                raise DescriptionError(link_path, 'is not a link moved by a joint of the '
                                                  f"chain (those are: {', '.join(moved)})")
            if not isinstance(fields, Mapping):
                raise DescriptionError(link_path, 'must be a mapping of the flexible '
                                                  'fields (length, mass_per_length, ...), '
                                                  f'got {describe_value(fields)}')
            if 'length' not in fields:
                raise DescriptionError(_join(link_path, 'length'), 'is required')
            length = fields['length']
            if isinstance(length, bool) or not isinstance(length, (int, float, str)):
                raise DescriptionError(_join(link_path, 'length'), 'must be a number or '
                                                                   'expression, got '
                                                                   f'{describe_value(length)}')
            out[link_name] = fields
        return out

    def tip(self, tip: Any, pending: List[Tuple[List[float], List[float]]],
            shift: Any) -> Optional[Dict[str, Any]]:
        """Return the mount frame: fixed joints after the last moving one, then ``tip``."""
        path = _join(self.path, 'tip')
        user = None
        if tip is not None:
            if not isinstance(tip, Mapping):
                raise DescriptionError(path, f'must be a mapping with xyz and/or rpy, got '
                                             f'{describe_value(tip)}')
            for key in tip:
                if key not in ('xyz', 'rpy'):
                    raise DescriptionError(path, f'unknown key {key!r} (allowed: xyz, rpy)')
            user = {key: tip[key] for key in ('xyz', 'rpy') if key in tip}
        if user is not None and pending:
            numbers = _numeric_pose(user)
            if numbers is None:
                raise DescriptionError(path, 'must be numeric (no parameters) when fixed '
                                             'joints lie between the last moving joint '
                                             'and tip_link')
            pending = pending + [numbers]
        if pending:
            xyz, rpy = compose_origins(pending, shift)
            return {'xyz': xyz, 'rpy': rpy}
        if user is not None:
            if shift is not None:
                xyz = user.get('xyz', [0.0, 0.0, 0.0])
                if not isinstance(xyz, (list, tuple)) or len(xyz) != 3:
                    raise DescriptionError(_join(path, 'xyz'), 'must be a list of 3 '
                                                               f'scalars, got {describe_value(xyz)}')
                xyz = list(xyz)
                xyz[0] = _subtract(xyz[0], shift)
                user['xyz'] = xyz
            return user
        if shift is not None:
            return {'xyz': [_subtract(0.0, shift), 0.0, 0.0]}
        return None


_INERTIA_INDEX = {'ixx': (0, 0), 'iyy': (1, 1), 'izz': (2, 2),
                  'ixy': (0, 1), 'ixz': (0, 2), 'iyz': (1, 2)}


# --------------------------------------------------------------------------------------
# Numbers
# --------------------------------------------------------------------------------------


def rotation_rpy(rpy: Sequence[float], snap: bool = False) -> Matrix:
    """
    Return ``Rz(yaw) Ry(pitch) Rx(roll)`` (URDF) as a numpy array.

    With ``snap``, angles within :data:`ANGLE_SNAP` of a multiple of pi/2 count as exact,
    as in the arm mapping (their sine and cosine are exactly 0 and +-1).
    """
    roll, pitch, yaw = rpy
    cr, sr = _cos_sin(roll, snap)
    cp, sp = _cos_sin(pitch, snap)
    cy, sy = _cos_sin(yaw, snap)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def _cos_sin(angle: float, snap: bool) -> Tuple[float, float]:
    """Return the cosine and sine of an angle, exact at right angles with ``snap``."""
    quarter = round(angle / (math.pi / 2))
    if snap and abs(angle - quarter * math.pi / 2) <= ANGLE_SNAP:
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[quarter % 4]
    return math.cos(angle), math.sin(angle)


def transform(xyz: Sequence[float], rpy: Sequence[float]) -> Matrix:
    """Return the 4x4 transform of a URDF origin (right angles snapped)."""
    out = np.eye(4)
    out[:3, :3] = rotation_rpy(rpy, snap=True)
    out[:3, 3] = xyz
    return out


def rpy_from_rotation(rotation: Matrix) -> Tuple[float, float, float]:
    """
    Return ``(roll, pitch, yaw)`` with ``Rz(yaw) Ry(pitch) Rx(roll) = rotation``.

    Pitch comes from the well-conditioned ``atan2(-R20, hypot(R00, R10))`` and roll from
    ``atan2(R21, R22)``; yaw is then taken from ``R Rx(roll)^T Ry(pitch)^T``, so that the
    product reproduces ``rotation`` to rounding also at and near gimbal lock.
    """
    r = np.asarray(rotation, dtype=float)
    pitch = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    # Near gimbal lock roll is ill-conditioned, but yaw below absorbs its error.
    roll = math.atan2(r[2, 1], r[2, 2])
    rest = r @ rotation_rpy((roll, 0.0, 0.0)).T @ rotation_rpy((0.0, pitch, 0.0)).T
    yaw = math.atan2(rest[1, 0], rest[0, 0])
    return roll, pitch, yaw


def merge_bodies(parts: Sequence[Tuple[Any, ...]]) -> Tuple[float, Matrix, Matrix]:
    """
    Return the mass, COM and inertia about the COM of rigidly joined bodies.

    ``parts`` holds ``(name, mass, com, inertia about the own COM, ...)`` tuples, all in
    one frame.
    """
    if len(parts) == 1:
        return parts[0][1], parts[0][2], parts[0][3]
    mass = sum(p[1] for p in parts)
    com = sum(p[1] * p[2] for p in parts) / mass
    inertia = np.zeros((3, 3))
    for _, m, c, tensor, *_ in parts:
        d = c - com
        inertia += tensor + m * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return mass, com, (inertia + inertia.T) / 2


def compose_origins(origins: Sequence[Tuple[List[float], List[float]]],
                    shift: Any = None) -> Tuple[List[Any], List[Any]]:
    """
    Return xyz and rpy of the product of URDF origins, less ``shift`` along x.

    A single origin is returned as given.  ``shift`` is a flexible link's length (the
    origin is re-expressed in the beam's tip frame); a text length gives text ``x``.
    """
    if len(origins) == 1:
        xyz = [float(v) for v in origins[0][0]]
        rpy = [_snap_angle(float(v)) for v in origins[0][1]]
    else:
        total = np.eye(4)
        scale = 0.0
        for xyz_k, rpy_k in origins:
            total = total @ transform(xyz_k, rpy_k)
            scale += math.sqrt(sum(v * v for v in xyz_k))
        xyz = [_clean(v, scale) for v in total[:3, 3]]
        rpy = [_snap_angle(a) for a in rpy_from_rotation(total[:3, :3])]
    if shift is not None:
        xyz[0] = _subtract(xyz[0], shift)
    return xyz, rpy


def _subtract(value: Any, shift: Any) -> Any:
    """Return ``value - shift`` as a number if both are numbers, else as text."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and \
            isinstance(shift, (int, float)) and not isinstance(shift, bool):
        return float(value) - float(shift)
    return f'({_number_text(value)}) - ({_number_text(shift)})'


def _number_text(value: Any) -> str:
    """Return a number or expression as expression text."""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _clean(value: float, scale: float, exact: bool = False) -> float:
    """Return ``value`` as a float, with rounding noise below the scale set to 0."""
    value = float(value) + 0.0
    if not exact and abs(value) <= ZERO_TOLERANCE * scale:
        return 0.0
    return value


def _snap_angle(angle: float) -> Any:
    """Return an angle, as exact text when it is within ANGLE_SNAP of a multiple of pi/2."""
    quarter = round(angle / (math.pi / 2))
    if quarter in _RIGHT_ANGLES and abs(angle - quarter * math.pi / 2) <= ANGLE_SNAP:
        return _RIGHT_ANGLES[quarter]
    return angle + 0.0


def _numeric_pose(pose: Mapping[str, Any]) -> Optional[Tuple[List[float], List[float]]]:
    """Return xyz and rpy as floats if the pose is all numbers, else None."""
    out = []
    for key in ('xyz', 'rpy'):
        values = pose.get(key, [0.0, 0.0, 0.0])
        if not isinstance(values, (list, tuple)) or len(values) != 3:
            return None
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and
                   math.isfinite(v) for v in values):
            return None
        out.append([float(v) for v in values])
    return out[0], out[1]


# --------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------


def _ignore(message: str) -> None:
    """Drop a urdf_parser_py warning."""


def _one_line(error: Exception) -> str:
    """Return an exception message on one line."""
    text = ' '.join(str(error).split())
    return text if len(text) <= 400 else text[:397] + '...'


def _join(path: str, key: Any) -> str:
    """Return the path of a mapping entry."""
    return f'{path}.{key}' if path else str(key)


def _text(value: Any, path: str) -> str:
    """Return a non-empty string."""
    if not isinstance(value, str) or not value.strip():
        raise DescriptionError(path, f'must be a non-empty string, got {describe_value(value)}')
    return value
