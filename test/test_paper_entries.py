r"""
Compare the coupling blocks printed in the paper's case studies with the derived ones.

Section 5.1 (mobile manipulator) prints all 9 entries of :math:`M_{cp}` and the 6
independent entries of :math:`M_{L/S}`; section 5.2 (macro/micro manipulator, printed
without the beam's tip rotation) prints the 8 entries of :math:`M_{cp}` and the 10
independent entries of :math:`M_{L/S}`.  The entries are transcribed by hand below from the
OCR text of the paper (``shared/paper``), with the OCR damage repaired where the reading is
unambiguous; every repair is listed next to the entry.  An entry agrees when

.. math::

    \mathrm{reduce\_pythagorean}(\mathrm{expand\_trig}(\text{ours} - \text{paper})) = 0

exactly.  Entries that genuinely differ are kept as printed, asserted to differ, and each
one's correct form (the printed one plus the missing terms) is asserted to equal ours; the
reason is given in the test's docstring and confirmed by an independent derivation
(:func:`planar_sam_inertia`, a from-scratch planar Lagrangian of SAM on RALF's tip) and by
identities between the paper's own entries.

==========  =========================================================================
Symbol      Meaning
==========  =========================================================================
``q1..q6``  the coordinates in model order (5.1: base_x, base_y, base_yaw,
            shoulder_yaw, shoulder_pitch, elbow; 5.2: ralf_joint1, ralf_joint2,
            qf1 = ralf_link1_mode1, qf2 = ralf_link2_mode1, sam_joint1, sam_joint2)
``C5``      cos(q5); ``S34`` = sin(q3 + q4); ``C256`` = cos(q2 + q5 + q6)
``she1``    the paper's she[1] = psi_1(l_1), our symbol ``ralf_link1_tip1``
``d3, d4``  SAM link inertias about the joint axes
==========  =========================================================================
"""

from functools import lru_cache
from pathlib import Path

import pytest
import sympy

from serialdyn_ros.core.compose import compose
from serialdyn_ros.core.description import load_system, read_document, system_from_document
from serialdyn_ros.core.simplify import fast_simplify
from serialdyn_ros.core.symbolic import to_sympy
from serialdyn_ros.core.trig import reduce_pythagorean

CONFIG = Path(__file__).resolve().parent.parent / 'config'

q1, q2, q3, q4, q5, q6 = Q = sympy.symbols('q1:7')


def C(*indices: int) -> sympy.Expr:
    """Return the paper's short form C56 = cos(q5 + q6) for the indices 5, 6."""
    return sympy.cos(sum(Q[i - 1] for i in indices))


def S(*indices: int) -> sympy.Expr:
    """Return the paper's short form S34 = sin(q3 + q4) for the indices 3, 4."""
    return sympy.sin(sum(Q[i - 1] for i in indices))


def difference(ours: sympy.Expr, paper: sympy.Expr) -> sympy.Expr:
    """Return ours - paper in the canonical trig-polynomial form (0 iff equal)."""
    return reduce_pythagorean(sympy.expand_trig(sympy.expand(ours - paper)))


def renamed(model, matrix) -> sympy.Matrix:
    """Return a block in sympy with the coordinates renamed q1..qN (model order)."""
    names = {sympy.Symbol(c): Q[k] for k, c in enumerate(model.coordinates)}
    return sympy.Matrix(matrix.rows, matrix.cols,
                        lambda r, c: to_sympy(matrix[int(r), int(c)]).xreplace(names))


# -- 5.1, mobile manipulator ----------------------------------------------------------------

I5x, I5y, I6x, I6y, L3, L5, L5c, L6c, m5, m6 = sympy.symbols(
    'I5x I5y I6x I6y L3 L5 L5c L6c m5 m6')

PAPER_51_M_CP = {
    (1, 1): -(C(5) * L5c * m5 + C(5) * L5 * m6 + C(5, 6) * L6c * m6) * S(3, 4),
    (1, 2): -C(3, 4) * (L5c * m5 * S(5) + L5 * m6 * S(5) + L6c * m6 * S(5, 6)),
    (1, 3): -C(3, 4) * L6c * m6 * S(5, 6),
    (2, 1): C(3, 4) * (C(5) * L5c * m5 + C(5) * L5 * m6 + C(5, 6) * L6c * m6),
    (2, 2): -S(3, 4) * (L5c * m5 * S(5) + L5 * m6 * S(5) + L6c * m6 * S(5, 6)),
    (2, 3): -L6c * m6 * S(3, 4) * S(5, 6),
    # OCR: 'C^2 * I5y' is C5^2*I5y, '15x * S55^2' is I5x*S5^2, '16x' is I6x.
    (3, 1): (C(5) ** 2 * I5y + C(5, 6) ** 2 * I6y + C(5) * L5c * (C(4) * L3 + C(5) * L5c) * m5
             + (C(5) * L5 + C(5, 6) * L6c) * (C(4) * L3 + C(5) * L5 + C(5, 6) * L6c) * m6
             + I5x * S(5) ** 2 + I6x * S(5, 6) ** 2),
    (3, 2): -L3 * S(4) * (L5c * m5 * S(5) + L5 * m6 * S(5) + L6c * m6 * S(5, 6)),
    (3, 3): -L3 * L6c * m6 * S(4) * S(5, 6),
}

PAPER_51_M_LS = {
    (1, 1): m5 + m6,
    (1, 2): sympy.Integer(0),
    (1, 3): -(m5 * (L3 * S(3) + C(5) * L5c * S(3, 4)))
    - m6 * (L3 * S(3) + C(5) * L5 * S(3, 4) + C(5, 6) * L6c * S(3, 4)),
    (2, 2): m5 + m6,
    (2, 3): (C(3) * L3 * m5 + C(3, 4) * C(5) * L5c * m5 + C(3) * L3 * m6
             + C(3, 4) * C(5) * L5 * m6 + C(3, 4) * C(5, 6) * L6c * m6),
    # OCR: 'LL^2 + 2*C4*C5*L3*L5c + C5^2*L5c^2)*m5' is (L3^2 + ...)*m5.
    (3, 3): (C(5) ** 2 * I5y + C(5, 6) ** 2 * I6y
             + (L3 ** 2 + 2 * C(4) * C(5) * L3 * L5c + C(5) ** 2 * L5c ** 2) * m5
             + (L3 ** 2 + 2 * C(4) * C(5) * L3 * L5 + C(5) ** 2 * L5 ** 2
                + 2 * C(4) * C(5, 6) * L3 * L6c + 2 * C(5) * C(5, 6) * L5 * L6c
                + C(5, 6) ** 2 * L6c ** 2) * m6
             + I5x * S(5) ** 2 + I6x * S(5, 6) ** 2),
}


@lru_cache(maxsize=None)
def model_51():
    """Return the composed model of the shipped case-5.1 configuration."""
    return compose(load_system(CONFIG / 'mobile_manipulator.yaml'))


@pytest.mark.parametrize('entry', sorted(PAPER_51_M_CP))
def test_51_coupling_inertia_entry_matches_paper(entry):
    """Every printed M_CP entry of 5.1 equals ours, as derived and as we print it."""
    model = model_51()
    ours = renamed(model, model.blocks['M_cp'])[entry[0] - 1, entry[1] - 1]
    paper = PAPER_51_M_CP[entry]
    assert difference(ours, paper) == 0
    assert difference(fast_simplify(ours), paper) == 0


@pytest.mark.parametrize('entry', sorted(PAPER_51_M_LS))
def test_51_carried_inertia_entry_matches_paper(entry):
    """Every printed M_LS entry of 5.1 equals ours (and its mirror below the diagonal)."""
    model = model_51()
    block = renamed(model, model.blocks['M_LS'])
    r, c = entry[0] - 1, entry[1] - 1
    paper = PAPER_51_M_LS[entry]
    assert difference(block[r, c], paper) == 0
    assert difference(block[c, r], paper) == 0
    assert difference(fast_simplify(block[r, c]), paper) == 0


# -- 5.2, macro/micro manipulator ---------------------------------------------------------

d3, d4, l1, l2, l3, l3c, l4c, m3, m4 = sympy.symbols('d3 d4 l1 l2 l3 l3c l4c m3 m4')
she1, she2 = sympy.symbols('ralf_link1_tip1 ralf_link2_tip1')
qf1, qf2 = q3, q4
mS = m3 + m4

# Printed M_CP (OCR: '13' = l3, '14c' = l4c, '11'/'12' = l1/l2, 'qfI' = qf1, ']3c' = l3c).
PAPER_52_M_CP = {
    (1, 1): (d3 + d4 + C(2, 5) * m4 * l1 * l3 + C(5) * m4 * l2 * l3 + m4 * l3 ** 2
             + C(5, 6) * m4 * l2 * l4c + 2 * C(6) * m4 * l3 * l4c
             + m4 * S(2, 5) * l3 * qf1 * she1 + m3 * S(2, 5) * l3c * qf1 * she1
             + m4 * S(2, 5, 6) * l4c * qf1 * she1 + m4 * S(5) * l3 * qf2 * she2
             + m3 * S(5) * l3c * qf2 * she2 + m4 * S(5, 6) * l4c * qf2 * she2),
    (1, 2): (d4 + C(6) * m4 * l3 * l4c
             + m4 * l4c * (C(2, 5, 6) * l1 + C(5, 6) * l2 + S(2, 5, 6) * qf1 * she1
                           + S(5, 6) * qf2 * she2)),
    # OCR: 'C5*m4*12*[3 + m4*[3^2' is C5*m4*l2*l3 + m4*l3^2.
    (2, 1): (d3 + d4 + C(5) * m4 * l2 * l3 + m4 * l3 ** 2 + C(5) * m3 * l2 * l3c
             + C(5, 6) * m4 * l2 * l4c + 2 * C(6) * m4 * l3 * l4c
             + m4 * S(5) * l3 * qf2 * she2 + m3 * S(5) * l3c * qf2 * she2
             + m4 * S(5, 6) * l4c * qf2 * she2),
    (2, 2): d4 + C(6) * m4 * l3 * l4c + m4 * l4c * (C(5, 6) * l2 + S(5, 6) * qf2 * she2),
    (3, 1): (C(2, 5) * m4 * l3 + C(2, 5) * m3 * l3c + C(2, 5, 6) * m4 * l4c) * she1,
    (3, 2): C(2, 5, 6) * m4 * l4c * she1,
    (4, 1): (C(5) * m4 * l3 + C(5) * m3 * l3c + C(5, 6) * m4 * l4c) * she2,
    (4, 2): C(5, 6) * m4 * l4c * she2,
}

# Printed M_LS (OCR as above; 'S2*[2*qf1' is S2*l2*qf1, 'qf22*she[2]^2' is qf2^2*she2^2,
# '(m3+m4)*[2*she[2]' is (m3+m4)*l2*she2).
_SAM_MOMENT_52 = (C(2, 5) * m4 * l1 * l3 + m4 * C(5) * l2 * l3 + C(2, 5) * m3 * l1 * l3c
                  + m3 * C(5) * l2 * l3c + C(2, 5, 6) * m4 * l1 * l4c + C(5, 6) * m4 * l2 * l4c
                  + m4 * S(5) * l3 * qf2 * she2 + m3 * S(5) * l3c * qf2 * she2
                  + m4 * S(5, 6) * l4c * qf2 * she2 + m4 * l3 * qf1 * she1 * S(2, 5)
                  + m3 * l3c * qf1 * she1 * S(2, 5) + m4 * l4c * qf1 * she1 * S(2, 5, 6))
PAPER_52_M_LS = {
    (1, 1): (d3 + d4 + m4 * l3 ** 2 + 2 * C(6) * m4 * l3 * l4c
             + mS * (l1 ** 2 + 2 * C(2) * l1 * l2 + l2 ** 2 + 2 * S(2) * l2 * qf1 * she1
                     + qf1 ** 2 * she1 ** 2 - 2 * S(2) * l1 * qf2 * she2
                     + 2 * C(2) * qf1 * qf2 * she1 * she2 + qf2 ** 2 * she2 ** 2)
             + 2 * _SAM_MOMENT_52),
    (1, 2): (d3 + d4 + m4 * l3 ** 2 + 2 * C(6) * m4 * l3 * l4c
             + mS * (C(2) * l1 * l2 + l2 ** 2 + S(2) * l2 * qf1 * she1
                     - S(2) * l1 * qf2 * she2 + C(2) * qf1 * qf2 * she1 * she2
                     + qf2 ** 2 * she2 ** 2)
             + 2 * _SAM_MOMENT_52),
    (1, 3): mS * she1 * (l1 + C(2) * l2 - S(2) * qf2 * she2),
    (1, 4): mS * (C(2) * l1 + l2 + S(2) * qf1 * she1) * she2,
    (2, 2): (d3 + d4 + m4 * l3 ** 2 + 2 * C(6) * m4 * l3 * l4c
             + 2 * (m4 * C(5) * l2 * l3 + m3 * C(5) * l2 * l3c + C(5, 6) * m4 * l2 * l4c
                    + m4 * S(5) * l3 * qf2 * she2 + m3 * S(5) * l3c * qf2 * she2
                    + m4 * S(5, 6) * l4c * qf2 * she2)
             + mS * (l2 ** 2 + qf2 ** 2 * she2 ** 2)),
    (2, 3): mS * she1 * (C(2) * l2 - S(2) * qf2 * she2),
    (2, 4): mS * l2 * she2,
    (3, 3): mS * she1 ** 2,
    (3, 4): C(2) * mS * she1 * she2,
    (4, 4): mS * she2 ** 2,
}

# The terms the printed entries miss (see the docstrings of the misprint tests).
MISSING_52_M_CP11 = (C(2, 5) * m3 * l1 * l3c + C(2, 5, 6) * m4 * l1 * l4c
                     + C(5) * m3 * l2 * l3c)
_LINK1_MOMENT_52 = (C(2, 5) * m4 * l1 * l3 + C(2, 5) * m3 * l1 * l3c
                    + C(2, 5, 6) * m4 * l1 * l4c + m4 * l3 * qf1 * she1 * S(2, 5)
                    + m3 * l3c * qf1 * she1 * S(2, 5) + m4 * l4c * qf1 * she1 * S(2, 5, 6))
CORRECTIONS_52_M_LS = {
    (1, 2): -_LINK1_MOMENT_52,          # the link-1 moment terms are counted once, not twice
    (1, 3): PAPER_52_M_CP[(3, 1)],
    (2, 3): PAPER_52_M_CP[(3, 1)],
    (1, 4): PAPER_52_M_CP[(4, 1)],
    (2, 4): PAPER_52_M_CP[(4, 1)],
}
CORRECT_52_M_CP = {k for k in PAPER_52_M_CP if k != (1, 1)}
CORRECT_52_M_LS = {k for k in PAPER_52_M_LS if k not in CORRECTIONS_52_M_LS}


@lru_cache(maxsize=None)
def model_52():
    """Return the composed model of case 5.2 as the paper printed it: no tip rotation."""
    document = read_document(CONFIG / 'macro_micro.yaml')
    for joint in document['large_arm']['joints']:
        joint['link']['flexible']['tip_rotation'] = False
    return compose(system_from_document(document))


@lru_cache(maxsize=None)
def blocks_52():
    """Return our M_cp and M_LS of 5.2 in q1..q6."""
    model = model_52()
    assert model.coordinates == ('ralf_joint1', 'ralf_joint2', 'ralf_link1_mode1',
                                 'ralf_link2_mode1', 'sam_joint1', 'sam_joint2')
    return renamed(model, model.blocks['M_cp']), renamed(model, model.blocks['M_LS'])


@lru_cache(maxsize=None)
def planar_sam_inertia() -> sympy.Matrix:
    r"""
    Return SAM's contribution to the inertia matrix of 5.2, derived from scratch (6 x 6).

    Planar kinematics without tip rotation: RALF's tip is at
    :math:`o = l_1 e(q_1) + she_1 q_{f1} n(q_1) + l_2 e(q_{12}) + she_2 q_{f2} n(q_{12})`
    (:math:`e(a) = (\cos a, \sin a)`, :math:`n(a) = (-\sin a, \cos a)`), SAM's base turns
    with :math:`q_1 + q_2`, and each SAM link is a rigid body of mass :math:`m` at its COM
    with inertia :math:`d - m c^2` about the COM, so
    :math:`M = \sum m J_c^T J_c + (d - m c^2) J_\theta^T J_\theta`.  Its large-large block is
    :math:`M_{L/S}`, its large-small block :math:`M_{cp}`.
    """
    def e(a):
        return sympy.Matrix([sympy.cos(a), sympy.sin(a)])

    def n(a):
        return sympy.Matrix([-sympy.sin(a), sympy.cos(a)])

    tip = l1 * e(q1) + she1 * qf1 * n(q1) + l2 * e(q1 + q2) + she2 * qf2 * n(q1 + q2)
    base = q1 + q2
    bodies = [(m3, d3 - m3 * l3c ** 2, tip + l3c * e(base + q5), base + q5),
              (m4, d4 - m4 * l4c ** 2, tip + l3 * e(base + q5) + l4c * e(base + q5 + q6),
               base + q5 + q6)]
    M = sympy.zeros(6, 6)
    for mass, inertia, com, angle in bodies:
        J = com.jacobian(sympy.Matrix(Q))
        Jw = sympy.Matrix([[sympy.diff(angle, x) for x in Q]])
        M += mass * J.T * J + inertia * Jw.T * Jw
    return M


@pytest.mark.parametrize('entry', sorted(PAPER_52_M_CP))
def test_52_coupling_inertia_agrees_with_planar_derivation(entry):
    """Our M_cp of 5.2 equals the from-scratch planar derivation, entry by entry."""
    ours = blocks_52()[0][entry[0] - 1, entry[1] - 1]
    planar = planar_sam_inertia()[entry[0] - 1, 4 + entry[1] - 1]
    assert difference(ours, planar) == 0


@pytest.mark.parametrize('entry', sorted(PAPER_52_M_LS))
def test_52_carried_inertia_agrees_with_planar_derivation(entry):
    """Our M_LS of 5.2 equals the from-scratch planar derivation, entry by entry."""
    ours = blocks_52()[1][entry[0] - 1, entry[1] - 1]
    planar = planar_sam_inertia()[entry[0] - 1, entry[1] - 1]
    assert difference(ours, planar) == 0


@pytest.mark.parametrize('entry', sorted(CORRECT_52_M_CP))
def test_52_coupling_inertia_entry_matches_paper(entry):
    """The legible printed M_CP entries of 5.2 (all but M_CP11) equal ours."""
    ours = blocks_52()[0][entry[0] - 1, entry[1] - 1]
    assert difference(ours, PAPER_52_M_CP[entry]) == 0


@pytest.mark.parametrize('entry', sorted(CORRECT_52_M_LS))
def test_52_carried_inertia_entry_matches_paper(entry):
    """The printed M_LS entries 11, 22, 33, 34, 44 of 5.2 equal ours."""
    ours = blocks_52()[1][entry[0] - 1, entry[1] - 1]
    assert difference(ours, PAPER_52_M_LS[entry]) == 0


def test_52_printed_coupling_inertia_11_is_a_misprint():
    r"""
    Document the misprint in M_CP11 of 5.2: three terms are missing.

    The printed entry lacks ``C25*m3*l1*l3c``, ``C256*m4*l1*l4c`` and ``C5*m3*l2*l3c``.
    Reason: with :math:`W = \hat z \times (r - o)` the velocity of a SAM point per unit
    :math:`\dot q_5`, :math:`M_{CP,11} - M_{CP,21} = (o_{,1} - o_{,2}) \cdot \sum m W`, and
    :math:`o_{,1} - o_{,2} = l_1 n(q_1) - she_1 q_{f1} e(q_1)` is link 1's lever alone.  So
    every SAM moment (``m4*l3``, ``m3*l3c``, ``m4*l4c``) must appear with both ``C25*l1``
    (resp. ``C256*l1``) and ``S25*qf1*she1`` (resp. ``S256``); the paper prints the sine
    terms of all three but the cosine term of ``m4*l3`` only.  And the link-2 terms of
    M_CP11 and M_CP21 must be identical; the paper's own M_CP21 has ``C5*m3*l2*l3c``.
    The planar derivation and the paper's M_CP21 agree with the corrected entry.
    """
    ours = blocks_52()[0][0, 0]
    printed = PAPER_52_M_CP[(1, 1)]
    assert difference(ours, printed) != 0
    assert difference(ours, printed + MISSING_52_M_CP11) == 0
    planar = planar_sam_inertia()
    lever = difference(planar[0, 4] - planar[1, 4],
                       printed + MISSING_52_M_CP11 - PAPER_52_M_CP[(2, 1)])
    assert lever == 0


def test_52_printed_carried_inertia_12_is_a_misprint():
    r"""
    Document the misprint in M_LS12 of 5.2: the link-1 moment terms are doubled.

    The printed entry copies ``2*(C25*m4*l1*l3 + ... + m4*l4c*qf1*she1*S256)`` from M_LS11,
    but in :math:`M_{LS,12} = \sum m\,(o_{,1} + W)\cdot(o_{,2} + W)` the link-1 lever
    :math:`o_{,1} - o_{,2}` meets :math:`\sum m W` once.  Independent check: moving
    :math:`q_1` up and :math:`q_2` down by the same amount translates SAM without turning
    it, so :math:`M_{LS,11} - 2 M_{LS,12} + M_{LS,22} = (m_3 + m_4)|o_{,1} - o_{,2}|^2 =
    (m_3 + m_4)(l_1^2 + she_1^2 q_{f1}^2)` holds no SAM moments at all; the printed
    entries give ``-2*(C25*m4*l1*l3 + ...)`` instead.
    """
    ours = blocks_52()[1]
    printed = PAPER_52_M_LS
    assert difference(ours[0, 1], printed[(1, 2)]) != 0
    assert difference(ours[0, 1], printed[(1, 2)] + CORRECTIONS_52_M_LS[(1, 2)]) == 0
    translation = mS * (l1 ** 2 + she1 ** 2 * qf1 ** 2)
    assert difference(printed[(1, 1)] - 2 * printed[(1, 2)] + printed[(2, 2)],
                      translation) == 2 * reduce_pythagorean(
        sympy.expand_trig(sympy.expand(-_LINK1_MOMENT_52)))
    assert difference(ours[0, 0] - 2 * ours[0, 1] + ours[1, 1], translation) == 0


@pytest.mark.parametrize('entry', [(1, 3), (2, 3), (1, 4), (2, 4)])
def test_52_printed_carried_inertia_mode_rows_are_misprints(entry):
    r"""
    Document the misprints in M_LS13, M_LS23, M_LS14, M_LS24 of 5.2: SAM's moment is lost.

    Without tip rotation a mode only translates SAM, :math:`\partial r/\partial q_{f1} =
    she_1 n(q_1)`, while a joint of RALF also turns it:
    :math:`\partial r/\partial q_k = o_{,k} + W` with :math:`W = \partial r/\partial q_5`
    (joint 5 sits at RALF's tip).  Hence the identities
    :math:`M_{LS,k3} = (m_3 + m_4)\,o_{,k}\cdot she_1 n(q_1) + M_{CP,31}` and
    :math:`M_{LS,k4} = (m_3 + m_4)\,o_{,k}\cdot she_2 n(q_{12}) + M_{CP,41}` (k = 1, 2).
    The paper prints only the first part although its own M_CP31 and M_CP41 are non-zero;
    the correct entry is the printed one plus M_CP31 (rows 3) or M_CP41 (rows 4).
    """
    ours = blocks_52()[1][entry[0] - 1, entry[1] - 1]
    printed = PAPER_52_M_LS[entry]
    assert difference(ours, printed) != 0
    assert difference(ours, printed + CORRECTIONS_52_M_LS[entry]) == 0
