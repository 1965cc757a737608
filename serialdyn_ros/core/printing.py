r"""
Print the closed-form terms of a derived model as text, LaTeX, Python or JSON.

.. math::

    M(q)\,\ddot q + C(q, \dot q)\,\dot q + D \dot q + K q + G(q) = B \tau,\qquad
    M = \begin{bmatrix} M_L + M_{L/S} & M_{cp} \\ M_{cp}^T & M_S \end{bmatrix}

==========  ==========  ============================================================
Term        Shape       Meaning
==========  ==========  ============================================================
``M_cp``    nL x nS     coupling inertia, paper eq. (38)
``M_LS``    nL x nL     inertia of the small arm carried by the large arm, eq. (37)
``M_L``     nL x nL     the large arm's own inertia matrix
``M_S``     nS x nS     the small arm's own inertia matrix (on the moving mount)
``M``       N x N       the coupled inertia matrix, eq. (36)
``C``       N x N       Christoffel-form Coriolis matrix
``G``       N x 1       gravity forces, the system's gravity substituted
``K``       N x N       modal stiffness
``D``       N x N       damping (structural and joint friction, constant)
``B``       N x n_j     input matrix (columns: the actuated joints)
==========  ==========  ============================================================

Each entry is simplified by :mod:`serialdyn_ros.core.simplify` (levels ``none``, ``fast``,
``full``, each entry within a time budget in a worker process; an entry over it is kept less
simplified and reported).

Formats: ``text`` renames the coordinates ``q1..qN`` (model order), velocities ``qd1..qdN``
and writes ``cos(q5) -> C5``, ``sin(q3 + q4) -> S34`` and powers as ``^``, as the paper does;
``latex`` gives a matrix of entry names and one ``align*`` line per entry; ``python`` gives a
module of functions ``term(q, qd=None, p=None) -> rows``; ``json`` gives
``{"coordinates", "velocities", "parameters", "parameter_values", "constants", "gravity",
"terms": {name: rows of sympy ``str`` expressions}}`` (every term is a list of rows, so the
vector ``G`` is a list of 1-element rows).  The expressions use the original names and can
be read back with ``sympy.parse_expr`` (pass ``local_dict`` with a ``Symbol`` for every listed
name); nothing in this package parses them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import re
from typing import Dict, Iterable, List, Optional, Tuple, Union

import symengine as se
import sympy
from sympy.printing.pycode import pycode

from .expressions import as_expression
from .model import SystemModel
from .simplify import DEFAULT_TIMEOUT_S, Simplifier
from .symbolic import to_sympy

TERM_NAMES = ('M_cp', 'M_LS', 'M_L', 'M_S', 'M', 'C', 'G', 'K', 'D', 'B')
DEFAULT_TERMS = ('M_cp', 'M_LS', 'M', 'C', 'G', 'K', 'D', 'B')
SYMMETRIC_TERMS = frozenset({'M_LS', 'M_L', 'M_S', 'M', 'K', 'D'})
FORMATS = ('text', 'latex', 'python', 'json')

_TEXT_LABELS = {'M_cp': 'M_CP', 'M_LS': 'M_LS', 'M_L': 'M_L', 'M_S': 'M_S', 'M': 'M',
                'C': 'C', 'G': 'G', 'K': 'K', 'D': 'D', 'B': 'B'}
_LATEX_LABELS = {'M_cp': ('M', 'cp'), 'M_LS': ('M', 'L/S'), 'M_L': ('M', 'L'),
                 'M_S': ('M', 'S'), 'M': ('M', ''), 'C': ('C', ''), 'G': ('G', ''),
                 'K': ('K', ''), 'D': ('D', ''), 'B': ('B', '')}
_SHORT_NAME = re.compile(r'(q|qd|C|S)\d[\d_]*')
_RESERVED_PYTHON = frozenset({'math', '_q', '_qd', '_p', 'PARAMETERS', 'COORDINATES',
                              'VELOCITIES', 'ACTUATED'})

# -- terms --------------------------------------------------------------------------------

def term_names(text: str) -> Tuple[str, ...]:
    """Return the term names listed in ``text`` (comma separated, case-insensitive)."""
    lookup = {name.lower(): name for name in TERM_NAMES}
    names = []
    for item in text.split(','):
        item = item.strip()
        if not item:
            continue
        if item.lower() not in lookup:
            raise ValueError(f'unknown term {item!r} (choose from {", ".join(TERM_NAMES)})')
        if lookup[item.lower()] not in names:
            names.append(lookup[item.lower()])
    if not names:
        raise ValueError(f'no terms given (choose from {", ".join(TERM_NAMES)})')
    return tuple(names)


def term_matrix(model: SystemModel, name: str) -> se.DenseMatrix:
    """Return the symbolic matrix of the term ``name`` (``G`` as an N x 1 column)."""
    if name in model.blocks:
        return model.blocks[name]
    if name == 'M':
        return model.M
    if name == 'C':
        return model.coriolis()
    if name == 'G':
        out = se.zeros(model.G.rows, 1)
        for r in range(model.G.rows):
            out[r, 0] = model.with_gravity(model.G[r, 0])
        return out
    if name == 'K':
        return model.K
    if name == 'D':
        return model.D
    if name == 'B':
        return model.B
    raise ValueError(f'unknown term {name!r} (choose from {", ".join(TERM_NAMES)})')


# -- the closed form ------------------------------------------------------------------

@dataclass
class ClosedForm:
    """Hold the simplified terms of a model, ready for the printers."""

    model: SystemModel
    level: str
    terms: Dict[str, List[List[sympy.Expr]]]
    fallbacks: List[Tuple[str, str, str]] = field(default_factory=list)

    @property
    def coordinates(self) -> Tuple[str, ...]:
        """Return the coordinate names in model order."""
        return self.model.coordinates

    @property
    def velocities(self) -> Tuple[str, ...]:
        """Return the velocity symbol names in model order."""
        return tuple(str(v) for v in self.model.qd)


def closed_form(model: SystemModel, names: Iterable[str] = DEFAULT_TERMS,
                level: str = 'fast', timeout_s: float = DEFAULT_TIMEOUT_S,
                workers: Optional[int] = None) -> ClosedForm:
    """Return the terms ``names`` of ``model`` simplified to ``level`` (entry by entry)."""
    names = list(names)
    matrices = {name: term_matrix(model, name) for name in names}
    items: List[Tuple[str, se.Basic]] = []
    where: List[Tuple[str, int, int]] = []
    for name, matrix in matrices.items():
        for r in range(matrix.rows):
            for c in range(matrix.cols):
                if name in SYMMETRIC_TERMS and c < r:
                    continue
                items.append((_index_label(name, r, c), matrix[r, c]))
                where.append((name, r, c))
    with Simplifier(level, timeout_s, workers) as simplifier:
        values = simplifier.simplify_all(items)
        fallbacks = list(simplifier.fallbacks)
    terms: Dict[str, List[List[sympy.Expr]]] = {
        name: [[sympy.Integer(0)] * m.cols for _ in range(m.rows)]
        for name, m in matrices.items()}
    for (name, r, c), value in zip(where, values):
        terms[name][r][c] = value
        if name in SYMMETRIC_TERMS:
            terms[name][c][r] = value
    return ClosedForm(model=model, level=level, terms=terms, fallbacks=fallbacks)


def _index_label(name: str, r: int, c: int) -> str:
    return f'{name}[{r + 1},{c + 1}]'


def _parameter_values(model: SystemModel) -> Dict[str, float]:
    return {k: float(v) for k, v in sorted(model.system.parameters.items())}


def _constant_items(model: SystemModel) -> List[Tuple[str, se.Basic]]:
    return sorted(((str(k), v) for k, v in model.constants.items()), key=lambda kv: kv[0])


def number_or_text(value: se.Basic) -> Union[float, str]:
    value = as_expression(value)
    if value.is_Number:
        return float(value)
    return sympy.sstr(to_sympy(value))


_CONSTANT_MEANINGS = (
    (re.compile(r'(.+)_fs_(\w+)$'), "foreshortening integral {k} of {link}: h_ab(xi) = "
                                   "int_0^xi phi_a' phi_b' (serialdyn_ros.core.foreshortening)"),
    (re.compile(r'(.+)_tip(\d+)$'), 'phi_{k}(1) = psi_{k}(length) of {link} '
                                    "(the paper's she[i])"),
    (re.compile(r'(.+)_slope(\d+)$'), "phi_{k}'(1) = length * psi_{k}'(length) of {link}"),
    (re.compile(r'(.+)_xint(\d+)$'), 'integral of xi * phi_{k} over [0, 1], {link}'),
    (re.compile(r'(.+)_int(\d+)$'), 'integral of phi_{k} over [0, 1], {link}'),
    (re.compile(r'(.+)_mass(\d)(\d)$'), 'integral of phi_{k} * phi_{j} over [0, 1], {link}'),
    (re.compile(r'(.+)_stiff(\d)(\d)$'), "integral of phi_{k}'' * phi_{j}'' over [0, 1], "
                                         '{link}'),
)


def describe_constant(name: str) -> str:
    """Return what a beam-mode constant symbol stands for."""
    for pattern, text in _CONSTANT_MEANINGS:
        match = pattern.match(name)
        if match:
            groups = match.groups()
            j = groups[2] if len(groups) > 2 else groups[1]
            return text.format(link=groups[0], k=groups[1], j=j)
    return 'beam-mode constant'


# -- text -----------------------------------------------------------------------------

class _TextNames:
    """Map coordinates to q1..qN, velocities to qd1..qdN and trig functions to C5, S34."""

    def __init__(self, model: SystemModel) -> None:
        n = model.size
        used = set(model.system.parameters) | {str(k) for k in model.constants}
        self.short = not any(_SHORT_NAME.fullmatch(name) for name in used)
        self.index = {}
        self.symbols = {}
        for k, (qs, vs) in enumerate(zip(model.q, model.qd), start=1):
            q, v = sympy.Symbol(str(qs)), sympy.Symbol(str(vs))
            if self.short:
                self.symbols[q] = sympy.Symbol(f'q{k}')
                self.symbols[v] = sympy.Symbol(f'qd{k}')
            self.index[self.symbols.get(q, q)] = k
        self.separator = '' if n <= 9 else '_'

    def trig_name(self, func: sympy.Expr) -> Optional[str]:
        """Return the short name of ``sin``/``cos`` of a sum of distinct coordinates."""
        arg = func.args[0]
        terms = arg.args if isinstance(arg, sympy.Add) else (arg,)
        indices = []
        for t in terms:
            if t not in self.index:
                return None
            indices.append(self.index[t])
        if len(set(indices)) != len(indices):
            return None
        letter = 'S' if isinstance(func, sympy.sin) else 'C'
        return letter + self.separator.join(str(i) for i in sorted(indices))

    def render(self, expr: sympy.Expr) -> str:
        """Return the paper-style text of ``expr``."""
        expr = expr.xreplace(self.symbols)
        if self.short:
            subs = {}
            for func in expr.atoms(sympy.sin, sympy.cos):
                name = self.trig_name(func)
                if name is not None:
                    subs[func] = sympy.Symbol(name)
            expr = expr.xreplace(subs)
        return sympy.sstr(expr).replace('**', '^')


def _text_label(name: str, r: int, c: int, cols: int, big: bool) -> str:
    label = _TEXT_LABELS[name]
    if cols == 1 and name == 'G':
        return f'{label}{r + 1}' if not big else f'{label}({r + 1})'
    if big:
        return f'{label}({r + 1},{c + 1})'
    return f'{label}{r + 1}{c + 1}'


def _header_lines(form: ClosedForm, prefix: str, names: Optional[_TextNames] = None,
                  latex: bool = False) -> List[str]:
    model = form.model
    lines = [f'{prefix}{model.system.name}: closed-form terms derived by serialdyn '
             f'({model.method} route, simplify={form.level})']
    if names is not None and names.short:
        lines.append(prefix + 'coordinates: ' + ', '.join(
            f'q{k} = {c}' for k, c in enumerate(model.coordinates, start=1)))
        lines.append(prefix + 'velocities: qd<k> = d(q<k>)/dt')
        sep = names.separator
        lines.append(prefix + f'short forms: C5 = cos(q5), S{3}{sep}{4} = sin(q3 + q4), '
                     f'C{5}{sep}{6} = cos(q5 + q6); powers are written ^')
    elif latex:
        lines.append(prefix + 'coordinates: ' + ', '.join(
            f'q_{k} = {c}' for k, c in enumerate(model.coordinates, start=1)))
        lines.append(prefix + r'velocities: \dot{q}_k = d(q_k)/dt')
    else:
        lines.append(prefix + 'coordinates: ' + ', '.join(model.coordinates))
        lines.append(prefix + 'velocities: <coordinate>_dot')
    lines.append(prefix + 'actuated joints (columns of B): ' + ', '.join(model.actuated))
    gravity = ', '.join(sympy.sstr(to_sympy(as_expression(g))) for g in model.gravity)
    lines.append(prefix + f'gravity: [{gravity}] (substituted in G)')
    values = _parameter_values(model)
    lines.append(prefix + 'parameters: ' + ', '.join(f'{k} = {v!r}' for k, v in values.items()))
    for cname, value in _constant_items(model):
        shown = number_or_text(value)
        shown = repr(shown) if isinstance(shown, float) else shown
        lines.append(prefix + f'constant {cname} = {shown}: {describe_constant(cname)}')
    for label, used, reason in form.fallbacks:
        lines.append(prefix + f'note: {label} kept at simplify={used} ({reason})')
    return lines


def format_text(form: ClosedForm) -> str:
    """Return the terms as the paper prints them: ``M_CP11 = -(C5*L5c*m5 + ...)*S34``."""
    names = _TextNames(form.model)
    lines = _header_lines(form, '# ', names)
    big = form.model.size > 9
    for name, rows in form.terms.items():
        n_rows, n_cols = len(rows), len(rows[0]) if rows else 0
        lines.append('')
        note = ' (symmetric; the entries below the diagonal are not repeated)' \
            if name in SYMMETRIC_TERMS else ''
        lines.append(f'# {_TEXT_LABELS[name]} ({n_rows} x {n_cols}){note}')
        for r in range(n_rows):
            for c in range(n_cols):
                if name in SYMMETRIC_TERMS and c < r:
                    continue
                label = _text_label(name, r, c, n_cols, big)
                lines.append(f'{label} = {names.render(rows[r][c])}')
    return '\n'.join(lines) + '\n'


# -- LaTeX -------------------------------------------------------------------------------

def _latex_symbol_names(model: SystemModel) -> Dict[sympy.Symbol, str]:
    names: Dict[sympy.Symbol, str] = {}
    for k, (qs, vs) in enumerate(zip(model.q, model.qd), start=1):
        names[sympy.Symbol(str(qs))] = f'q_{{{k}}}'
        names[sympy.Symbol(str(vs))] = rf'\dot{{q}}_{{{k}}}'
    others = list(model.system.parameters) + [str(k) for k in model.constants]
    for name in others:
        if '_' in name:
            names[sympy.Symbol(name)] = r'\mathrm{' + name.replace('_', r'\_') + '}'
    return names


def format_latex(form: ClosedForm) -> str:
    """Return the terms in LaTeX: a ``bmatrix`` per term and an ``align*`` of its entries."""
    model = form.model
    symbol_names = _latex_symbol_names(model)
    lines = _header_lines(form, '% ', latex=True)
    for name, rows in form.terms.items():
        letter, sub = _LATEX_LABELS[name]
        label = f'{letter}_{{{sub}}}' if sub else letter
        cells, entries = [], []
        for r, row in enumerate(rows):
            cell_row = []
            for c, expr in enumerate(row):
                text = sympy.latex(expr, symbol_names=symbol_names)
                sep = ',' if model.size > 9 else ''
                i, j = (c, r) if name in SYMMETRIC_TERMS and c < r else (r, c)
                index = f'{i + 1}' if name == 'G' else f'{i + 1}{sep}{j + 1}'
                entry = f'{letter}_{{{sub},{index}}}' if sub else f'{letter}_{{{index}}}'
                if len(text) <= 24:
                    cell_row.append(text)
                else:
                    cell_row.append(entry)
                    if not (name in SYMMETRIC_TERMS and c < r):
                        entries.append(rf'{entry} &= {text}')
            cells.append(' & '.join(cell_row))
        lines.append('')
        lines.append(r'\[')
        lines.append(f'{label} = \\begin{{bmatrix}}')
        lines.append(' \\\\\n'.join(cells))
        lines.append(r'\end{bmatrix}')
        lines.append(r'\]')
        if entries:
            lines.append(r'\begin{align*}')
            lines.append(' \\\\\n'.join(entries))
            lines.append(r'\end{align*}')
    return '\n'.join(lines) + '\n'


# -- Python -----------------------------------------------------------------------------

def format_python(form: ClosedForm) -> str:
    """Return a Python module with one function ``term(q, qd=None, p=None)`` per term."""
    model = form.model
    params = _parameter_values(model)
    constants = _constant_items(model)
    clash = sorted(_RESERVED_PYTHON & (set(params) | set(model.coordinates)
                                       | {c for c, _ in constants}))
    if clash:
        raise ValueError(f'name(s) {", ".join(clash)} clash with the generated Python '
                         'module; use another format')
    coordinates = list(model.coordinates)
    velocities = [str(v) for v in model.qd]
    n = model.size
    lines = ['"""', f'Closed-form terms of {model.system.name}, generated by serialdyn derive '
             f'({model.method} route, simplify={form.level}).', '',
             'Each function takes q and qd (sequences in COORDINATES order; qd defaults to '
             'zeros) and',
             'p (parameter name -> value, default PARAMETERS) and returns the term as a list '
             'of rows.', '"""', '', 'import math', '',
             f'COORDINATES = {tuple(coordinates)!r}',
             f'VELOCITIES = {tuple(velocities)!r}',
             f'ACTUATED = {tuple(model.actuated)!r}',
             f'PARAMETERS = {params!r}']
    for label, used, reason in form.fallbacks:
        lines.append(f'# note: {label} kept at simplify={used} ({reason})')
    constant_code = {}
    for c, v in constants:
        v = as_expression(v)
        constant_code[c] = repr(float(v)) if v.is_Number else \
            pycode(to_sympy(v), fully_qualified_modules=True)
    constant_deps = {c: {str(s) for s in as_expression(v).free_symbols} for c, v in constants}
    for name, rows in form.terms.items():
        used = set()
        for row in rows:
            for expr in row:
                used |= {str(s) for s in expr.free_symbols}
        used_constants = [c for c, _ in constants if c in used]
        for c in used_constants:
            used |= constant_deps[c]
        lines += ['', '', f'def {name}(_q, _qd=None, _p=None):',
                  f'    """Return {name} ({len(rows)} x {len(rows[0]) if rows else 0})."""',
                  '    _p = PARAMETERS if _p is None else _p',
                  f'    _qd = (0.0,) * {n} if _qd is None else _qd']
        lines.append(f'    ({", ".join(coordinates)},) = _q')
        lines.append(f'    ({", ".join(velocities)},) = _qd')
        for p in sorted(set(params) & used):
            lines.append(f'    {p} = _p[{p!r}]')
        for c in used_constants:
            lines.append(f'    {c} = {constant_code[c]}')
        lines.append('    return [')
        for row in rows:
            lines.append('        [' + ', '.join(pycode(e, fully_qualified_modules=True)
                                                 for e in row) + '],')
        lines.append('    ]')
    return '\n'.join(lines) + '\n'


# -- JSON -------------------------------------------------------------------------------

def closed_form_document(form: ClosedForm) -> Dict[str, object]:
    """Return the JSON document of the closed form (see the module docstring)."""
    model = form.model
    return {
        'format': 'serialdyn-closed-form',
        'version': 1,
        'system': model.system.name,
        'method': model.method,
        'simplify': form.level,
        'coordinates': list(model.coordinates),
        'velocities': list(form.velocities),
        'actuated': list(model.actuated),
        'parameters': sorted(model.system.parameters),
        'parameter_values': _parameter_values(model),
        'constants': {c: number_or_text(v) for c, v in _constant_items(model)},
        'gravity': [sympy.sstr(to_sympy(as_expression(g))) for g in model.gravity],
        'terms': {name: [[sympy.sstr(e) for e in row] for row in rows]
                  for name, rows in form.terms.items()},
        'fallbacks': [{'entry': label, 'simplify': used, 'reason': reason}
                      for label, used, reason in form.fallbacks],
    }


def format_json(form: ClosedForm) -> str:
    """Return the closed form as JSON text."""
    return json.dumps(closed_form_document(form), indent=1, allow_nan=False) + '\n'


_FORMATTERS = {'text': format_text, 'latex': format_latex, 'python': format_python,
               'json': format_json}


def format_closed_form(form: ClosedForm, fmt: str) -> str:
    """Return ``form`` printed in the format ``fmt`` (text, latex, python or json)."""
    if fmt not in _FORMATTERS:
        raise ValueError(f'format must be one of {", ".join(FORMATS)}, got {fmt!r}')
    return _FORMATTERS[fmt](form)


def render(model: SystemModel, names: Iterable[str] = DEFAULT_TERMS, fmt: str = 'text',
           level: str = 'fast', timeout_s: float = DEFAULT_TIMEOUT_S) -> str:
    """Return the terms ``names`` of ``model`` printed in the format ``fmt``."""
    if fmt not in _FORMATTERS:
        raise ValueError(f'format must be one of {", ".join(FORMATS)}, got {fmt!r}')
    return format_closed_form(closed_form(model, names, level, timeout_s), fmt)
