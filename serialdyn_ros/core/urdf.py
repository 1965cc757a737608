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
      armature: {shoulder_pan_joint: J1}   # optional: joint name -> armature
      tip: {xyz: [0, 0, 0.1]}         # optional: mount frame in the tip_link frame

:func:`expand_urdf_arms` rewrites such arms into the plain ``joints:`` form before the
document is validated, so every check of :mod:`.validation` applies to them as well;
:func:`arm_from_urdf` builds one :class:`~.schema.Arm` directly.  The chain rules (fixed
joints, the root body) are in :mod:`.urdf_chain`, the numbers (right angles, merged
inertias) in :mod:`.urdf_frames`, the safe XML reading in :mod:`.urdf_xml`.

**URDF text in place of a section** (the node's ``large_arm``/``small_arm`` parameters and
``robot_description`` messages).  :func:`~.urdf_xml.is_urdf_text` tells URDF XML from YAML
by content: the first character after blanks (and a byte-order mark) is ``<``, which
starts an XML declaration, a comment or the ``<robot>`` element but no YAML mapping
(``<<``, a YAML merge key, is not XML).  :func:`urdf_text_arm` makes it an ``urdf_xml``
section: ``name``, ``flexible_links``, ``armature``, ``tip``, ``root_link`` and
``tip_link`` come from the section it replaces when that one is URDF-based, chain ends
given explicitly win, and missing ones come from :func:`default_chain_ends`:
``root_link`` is the URDF's root link, and ``tip_link`` the end of the chain below it
when the tree there does not branch (fixed joints count); if it branches, the error
lists the leaf links to choose from.

**Flexible links.**  ``flexible_links: {name: {...}}`` takes the fields of the spec's
``flexible:`` mapping for the link moved by a joint of the chain (the beam lies along
+x of the URDF link frame).  It replaces that link's rigid inertia; it may carry only
massless fixed links.  The next origin is re-expressed in the beam's tip frame, i.e.
:math:`x \to x - \text{length}`, so that the undeformed chain keeps the URDF frames.

**Armature.**  A URDF has no standard field for the reflected rotor inertia, so
``armature: {joint name: value}`` gives it per moving joint of the chain (values are
numbers or expressions of the parameters).
"""

from __future__ import annotations

import os
from typing import Any, Collection, Dict, List, Mapping, Optional, Sequence, Tuple, Union

from .errors import DescriptionError, join_path
from .fields import parameters_from
from .schema import Arm
from .sources import package_share_directory, resolve_package_uri
from .urdf_chain import chain_text, ChainBuilder, MOVING_TYPES, REFUSED_TYPES
from .urdf_frames import rotation_rpy, rpy_from_rotation
from .urdf_xml import is_urdf_text, MAX_URDF_BYTES, parse_urdf, read_urdf
from .validation import arm_from_document

URDF_ARM_KEYS = ('name', 'urdf', 'urdf_xml', 'root_link', 'tip_link', 'flexible_links',
                 'armature', 'tip')
# Fields of a URDF-based section kept when URDF text replaces the section.
_KEPT_KEYS = ('name', 'flexible_links', 'armature', 'tip', 'root_link', 'tip_link')

UrdfSource = Union[str, bytes, 'os.PathLike[str]']

__all__ = [
    'arm_from_urdf', 'default_chain_ends', 'expand_urdf_arms', 'is_urdf_arm', 'is_urdf_text',
    'MAX_URDF_BYTES', 'MOVING_TYPES', 'package_share_directory', 'parse_urdf', 'read_urdf',
    'REFUSED_TYPES', 'resolve_package_uri', 'rotation_rpy', 'rpy_from_rotation',
    'URDF_ARM_KEYS', 'urdf_arm_document', 'urdf_text_arm', 'with_chain_ends',
]


# --------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------


def expand_urdf_arms(document: Any, base_dir: Optional[str] = None) -> Any:
    """
    Return ``document`` with every URDF arm rewritten into the plain ``joints:`` form.

    ``large_arm`` and ``small_arm`` mappings that have a ``urdf`` or ``urdf_xml`` key are
    replaced by the arm mapping of :func:`urdf_arm_document`; ``urdf`` paths are relative
    to ``base_dir`` (the YAML file's directory; the working directory if None).  The
    flexible lengths and ``tip`` entries may use the document's parameter names.  The
    input is not modified; anything that is not a mapping is returned unchanged, for the
    loader to report.
    """
    if not isinstance(document, Mapping):
        return document
    keys = [key for key in ('large_arm', 'small_arm') if is_urdf_arm(document.get(key))]
    if not keys:
        return document
    names = parameters_from(document.get('parameters'), 'parameters').keys()
    result = dict(document)
    for key in keys:
        result[key] = _expand_arm(document[key], base_dir, key, names)
    return result


def arm_from_urdf(urdf_xml_or_path: UrdfSource, root_link: str, tip_link: str, *,
                  name: Optional[str] = None,
                  flexible_links: Optional[Mapping[str, Mapping[str, Any]]] = None,
                  parameters: Optional[Mapping[str, float]] = None, path: str = '',
                  tip: Optional[Mapping[str, Any]] = None,
                  base_dir: Optional[str] = None,
                  armature: Optional[Mapping[str, Any]] = None) -> Arm:
    """
    Build the :class:`Arm` of the chain ``root_link -> tip_link`` of a URDF.

    ``urdf_xml_or_path`` is URDF text (a string starting with ``<``, or bytes), a file
    path, a ``file://`` or a ``package://`` URI.  ``flexible_links`` maps link names to
    the spec's ``flexible:`` fields, which (like ``tip``) may use the names of
    ``parameters`` (name -> default value); ``armature`` maps joint names to their
    armature.  ``path`` prefixes error messages.
    """
    if isinstance(urdf_xml_or_path, (bytes, bytearray)) or is_urdf_text(urdf_xml_or_path):
        xml, reference = urdf_xml_or_path, None
    else:
        xml, reference = None, urdf_xml_or_path
    doc = urdf_arm_document(reference, root_link, tip_link, urdf_xml=xml, name=name,
                            flexible_links=flexible_links, tip=tip, base_dir=base_dir,
                            path=path, parameters=tuple(parameters or ()),
                            armature=armature)
    return arm_from_document(doc, dict(parameters or {}), path)


def urdf_arm_document(urdf: Optional[Union[str, 'os.PathLike[str]']], root_link: str,
                      tip_link: str, *, urdf_xml: Optional[Union[str, bytes]] = None,
                      name: Optional[str] = None,
                      flexible_links: Optional[Mapping[str, Mapping[str, Any]]] = None,
                      tip: Optional[Mapping[str, Any]] = None,
                      base_dir: Optional[str] = None, path: str = '',
                      parameters: Collection[str] = (),
                      armature: Optional[Mapping[str, Any]] = None) -> Dict[str, Any]:
    """
    Return the plain arm mapping (``name``, ``joints``, ``tip``) of a URDF chain.

    Give exactly one of ``urdf`` (path or URI) and ``urdf_xml`` (text).  Numbers are
    Python floats, right angles and lengths shifted by a flexible link are symengine
    expressions (see :mod:`.urdf_frames`); flexible fields and ``tip`` entries are passed
    on as given, for the validation to parse (``parameters`` names the parameters they
    may use).
    """
    urdf_path = join_path(path, 'urdf_xml' if urdf is None else 'urdf')
    if (urdf is None) == (urdf_xml is None):
        raise DescriptionError(path, 'give exactly one of urdf (a path or URI) and urdf_xml')
    if urdf is not None:
        data, where = read_urdf(urdf, base_dir=base_dir, path=urdf_path)
    else:
        data, where = urdf_xml, ''
    robot = parse_urdf(data, where=where, path=urdf_path)
    return ChainBuilder(robot, where, path, urdf_path, parameters).build(
        root_link, tip_link, name, flexible_links, tip, armature)


# --------------------------------------------------------------------------------------
# URDF text in place of an arm section
# --------------------------------------------------------------------------------------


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
    builder = ChainBuilder(robot, '', path, path)
    root_field, tip_field = fields
    if root_link:
        root = chain_text(root_link, root_field)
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
        return root, chain_text(tip_link, tip_field)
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


def _leaves(builder: 'ChainBuilder', root: str) -> List[str]:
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


def _expand_arm(arm: Mapping[Any, Any], base_dir: Optional[str], path: str,
                names: Collection[str]) -> Dict:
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
            raise DescriptionError(join_path(path, key),
                                   'is required for an arm given by a URDF')
        links[key] = chain_text(arm[key], join_path(path, key))
    name = chain_text(arm['name'], join_path(path, 'name')) if 'name' in arm else None
    if 'urdf' in arm:
        urdf = chain_text(arm['urdf'], join_path(path, 'urdf'))
        xml = None
    else:
        urdf = None
        xml = chain_text(arm['urdf_xml'], join_path(path, 'urdf_xml'))
    return urdf_arm_document(urdf, links['root_link'], links['tip_link'], urdf_xml=xml,
                             name=name, flexible_links=arm.get('flexible_links'),
                             tip=arm.get('tip'), base_dir=base_dir, path=path,
                             parameters=names, armature=arm.get('armature'))
