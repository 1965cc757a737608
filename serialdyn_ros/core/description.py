"""
The front door of the description front-end: one import for its public names.

The front-end is split by concept (no module imports a later one):

==================  =====================================================================
Module              Owns
==================  =====================================================================
``errors``          :class:`DescriptionError`, value formatting, field paths (a leaf)
``sources``         the one path resolver (absolute, relative, ``package://``) and reader
``documents``       bounded, safe YAML reading (:func:`read_document`)
``expressions``     the safe scalar grammar (numbers, parameters, ``pi``, ``sqrt`` ...)
``schema``          the frozen dataclasses and the value checks (:func:`check_values`,
                    :meth:`System.with_values`)
``fields``          typed field readers shared by the validators
``links``           rigid and flexible link sections
``validation``      document -> :class:`System`, pure (:func:`validate_document`)
``urdf*``           URDF arms: safe XML, the chain, its numbers, the YAML form
``loader``          file -> document -> URDF expansion -> validation (:func:`load_system`)
==================  =====================================================================
"""

from .documents import (
    MAX_DOCUMENT_BYTES, MAX_DOCUMENT_DEPTH, MAX_DOCUMENT_NODES, read_document)
from .errors import describe_value, DescriptionError, join_path
from .loader import load_system, system_from_document
from .schema import (
    Arm, check_inertia, check_values, ClampedFree, ClampedMass, Expr, FlexibleLink,
    frozen_parameters, Inertia, Joint, Link, ModeShape, ONE, Polynomial, RigidLink,
    System, Transform, Vector3, ZERO)
from .validation import (
    arm_from_document, JOINT_TYPES, validate_document)

__all__ = [
    'MAX_DOCUMENT_BYTES', 'MAX_DOCUMENT_DEPTH', 'MAX_DOCUMENT_NODES', 'read_document',
    'describe_value', 'DescriptionError', 'join_path', 'load_system', 'system_from_document',
    'Arm', 'check_inertia', 'check_values', 'ClampedFree', 'ClampedMass', 'Expr',
    'FlexibleLink', 'frozen_parameters', 'Inertia', 'Joint', 'Link', 'ModeShape', 'ONE',
    'Polynomial', 'RigidLink', 'System', 'Transform', 'Vector3', 'ZERO', 'arm_from_document',
    'JOINT_TYPES', 'validate_document',
]
