r"""
Generate C for a derived model (compiled by :mod:`serialdyn_ros.core.compiler`).

One shared library per model holds every numeric kernel; each is a straight-line function
of the state and the parameter vector :math:`p`, with common subexpressions eliminated
(``symengine.cse``) over all of its outputs at once.  The Coriolis matrix is never formed
symbolically: the kernel evaluates the derivatives of the inertia matrix,
:math:`D_i = \partial M / \partial q_i` (symmetric, upper triangles only, structural zeros
dropped), and contracts them with :math:`\dot q` in the generated code,

.. math::

    C_{kj} = \tfrac12 \sum_i \left(D_{i,kj} + D_{j,ki} - D_{k,ij}\right) \dot q_i,
    \qquad \tau = M \ddot q + C \dot q + K q + G,

which is the Christoffel form of :mod:`serialdyn_ros.core.symbolic` without its expression
swell.

==========================  ===============  =============================================
Kernel                      Outputs          Meaning
==========================  ===============  =============================================
``sd_prepare(v, p)``        P                parameter values -> p = (v, g, beam constants)
``sd_constant(p, o)``       N*N + N*n_j      ``K``, ``B``
``sd_mass_gravity(...)``    N*N + N          ``M``, ``G`` at q
``sd_terms(...)``           2 N*N + 3 N      ``M``, ``C``, ``G``, ``K q``, ``tau``
``sd_*_batch(count, ...)``  count x the row  the same for ``count`` states (row-major)
``sd_blocks(q, p, o)``      sum of blocks    ``M_L``, ``M_LS``, ``M_cp``, ``M_S``
``sd_energy(q, qd, p, o)``  3                kinetic, gravity and elastic potential
==========================  ===============  =============================================

The batch kernels evaluate ``SD_W`` states at once with GCC vector types (8 lanes with
AVX-512, 4 with AVX, else 2; sine and cosine from glibc's vector math library when it links,
max error 4 ulp instead of 1) and split the states over ``threads`` POSIX threads.  The
library is compiled with ``-march=native``, so the cache key includes the CPU's flags.

A source is three translation units (:data:`PARTS`, selected by ``-DSD_PART=k``; 0 is the
whole source as one unit): the small kernels (prepare, constant, mass and gravity, blocks,
energy) with the thread runner, the SIMD batch kernel, and the per-state terms kernel, so
that the two largest functions compile in separate compiler processes.

The C text is printed by a whitelisting walk over the expression tree (numbers, the
arithmetic operators, ``sin``, ``cos``, ``sqrt``, input symbols and CSE temporaries); every
input symbol is printed as an array element (``q[2]``, ``p[7]``), so no name from a user's
description ever reaches the C source.
"""

from __future__ import annotations

from dataclasses import dataclass
import hashlib
import math
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import symengine as se

from .c_runtime import BLOCK_TEMPLATE, HEADER, MASS_GRAVITY_TEMPLATE, TERMS_TEMPLATE

CODEGEN_VERSION = '6'
#: the translation units of a source (``-DSD_PART=k``): small kernels, SIMD batch, terms
PARTS = (1, 2, 3)


class CodegenError(RuntimeError):
    """Raise when an expression cannot be printed as C or the compiler fails."""


# -- printing ---------------------------------------------------------------------------------
def _number(value: float) -> str:
    if not math.isfinite(value):
        raise CodegenError(f'non-finite constant {value!r} in an expression')
    text = repr(float(value))
    if 'e' not in text and '.' not in text and 'n' not in text:
        text += '.0'
    return f'({text})' if text.startswith('-') else text


class Printer:
    """Print symengine expressions as C, mapping symbols to given C names."""

    def __init__(self, names: Mapping[se.Basic, str], vector: bool = False) -> None:
        """Use ``names`` (symbol -> C text); ``vector`` prints for the SIMD type ``vd``."""
        self.names = dict(names)
        self.prefix = 'v' if vector else ''

    def __call__(self, expr: se.Basic) -> str:
        """Return the C text of ``expr``."""
        return self._print(expr)

    def _print(self, e: se.Basic) -> str:
        if e.is_Symbol:
            try:
                return self.names[e]
            except KeyError:
                raise CodegenError(f'unbound symbol {e} in an expression') from None
        if e.is_Number or e.is_number:
            return self._constant(e)
        if e.is_Add:
            return '(' + ' + '.join(self._print(a) for a in e.args) + ')'
        if e.is_Mul:
            return self._mul(e)
        if e.is_Pow:
            return self._pow(*e.args)
        name = type(e).__name__
        if name in ('sin', 'cos') and len(e.args) == 1:
            return f'{self.prefix}{name}({self._print(e.args[0])})'
        raise CodegenError(f'cannot print {name} as C: {e}')

    def _constant(self, e: se.Basic) -> str:
        try:
            value = complex(e)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise CodegenError(f'cannot evaluate the constant {e}') from exc
        if value.imag != 0:
            raise CodegenError(f'complex constant {e} in an expression')
        return _number(value.real)

    def _mul(self, e: se.Basic) -> str:
        num: List[str] = []
        den: List[str] = []
        for a in e.args:
            if a.is_Pow and a.args[1].is_Number and float(a.args[1]) < 0:
                den.append(self._pow(a.args[0], -a.args[1]))
            else:
                num.append(self._print(a))
        text = '*'.join(num) if num else '1.0'
        if den:
            text = f'{text}/({"*".join(den)})'
        return f'({text})'

    def _pow(self, base: se.Basic, exponent: se.Basic) -> str:
        b = self._print(base)
        if exponent.is_Integer:
            k = int(exponent)
            if k == 0:
                return '1.0'
            if 0 < k <= 8:
                return '(' + '*'.join([b] * k) + ')'
            if -8 <= k < 0:
                return '(1.0/(' + '*'.join([b] * -k) + '))'
            return f'{self.prefix}pow({b}, {_number(k)})'
        if exponent.is_Number:
            value = float(exponent)
            if value == 0.5:
                return f'{self.prefix}sqrt({b})'
            if value == -0.5:
                return f'(1.0/{self.prefix}sqrt({b}))'
            return f'{self.prefix}pow({b}, {_number(value)})'
        return f'{self.prefix}pow({b}, {self._print(exponent)})'


# -- kernels -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Layout:
    """Describe the sizes of a generated library's arrays."""

    size: int
    inputs: int
    parameters: int
    values: int
    blocks: Tuple[Tuple[str, int, int], ...]

    @property
    def terms(self) -> int:
        """Return the length of one row of ``sd_terms`` output."""
        return 2 * self.size * self.size + 3 * self.size


def _cse(outputs: Sequence[Tuple[str, se.Basic]]):
    exprs = [e for _, e in outputs]
    return se.cse(exprs) if exprs else ([], [])


def _straight_line(outputs: Sequence[Tuple[str, se.Basic]], names: Dict[se.Basic, str],
                   indent: str = '    ', shared=None, vector: bool = False) -> List[str]:
    """
    Return C statements assigning ``outputs`` (lvalue, expr) after a shared CSE pass.

    ``shared`` is a precomputed ``_cse(outputs)``; ``vector`` prints for the SIMD type
    ``vd`` (every right-hand side is widened with ``ZV +`` so that constants fit).
    """
    replacements, reduced = shared if shared is not None else _cse(outputs)
    printer = Printer(names, vector)
    real = 'vd' if vector else 'double'
    lines = []
    for k, (sym, value) in enumerate(replacements):
        cname = f't{k}'
        text = printer(value)
        lines.append(f'{indent}const {real} {cname} = {"ZV + " if vector else ""}{text};')
        printer.names[sym] = cname
    for (lvalue, _), e in zip(outputs, reduced):
        text = printer(e)
        if vector:
            lvalue = lvalue.replace('const double ', 'const vd ')
        lines.append(f'{indent}{lvalue} = {"ZV + " if vector else ""}{text};')
    return lines


def _fresh_inputs(groups: Sequence[Tuple[str, Sequence[se.Basic]]]):
    """Return (substitution to Dummies, Dummy -> C name) for the input symbol groups."""
    subs: Dict[se.Basic, se.Basic] = {}
    names: Dict[se.Basic, str] = {}
    for array, symbols in groups:
        for k, s in enumerate(symbols):
            if s in subs:
                continue
            d = se.Dummy(f'{array}{k}')
            subs[s] = d
            names[d] = f'{array}[{k}]'
    return subs, names


def _subs(expr, subs: Mapping[se.Basic, se.Basic]) -> se.Basic:
    if not isinstance(expr, se.Basic):
        expr = se.Integer(expr) if isinstance(expr, int) else se.RealDouble(float(expr))
    return expr.xreplace(subs) if subs else expr


def _flat(M: se.DenseMatrix) -> List[se.Basic]:
    return [M[r, c] for r in range(M.rows) for c in range(M.cols)]


@dataclass(frozen=True)
class GeneratedSource:
    """Hold the C text of a model's kernels and the layout of its arrays."""

    text: str
    layout: Layout

    @property
    def sha256(self) -> str:
        """Return the SHA-256 of the C text."""
        return hashlib.sha256(self.text.encode()).hexdigest()



def quadratic_energies(n: int) -> str:
    """
    Return the end of ``sd_energy``: T and V_e from the filled ``M`` and ``K`` (n x n).

    ``o[0] = qd^T M qd / 2`` (upper triangle of ``M``) and ``o[2] = q^T K q / 2``; every
    backend's ``sd_energy`` fills ``M``, ``K`` and ``o[1]`` first.
    """
    return f"""    double t = 0.0, v = 0.0;
    for (int r = 0; r < {n}; ++r) {{
        t += M[r * {n + 1}]*qd[r]*qd[r];
        v += K[r * {n + 1}]*q[r]*q[r];
        for (int c = r + 1; c < {n}; ++c) {{
            t += 2.0*M[r * {n} + c]*qd[r]*qd[c];
            v += (K[r * {n} + c] + K[c * {n} + r])*q[r]*q[c];
        }}
    }}
    o[0] = 0.5*t;
    o[2] = 0.5*v;
}}
"""


def layout_functions(size: int, inputs: int, parameters: int, values: int,
                     block_entries: int) -> str:
    """Return ``sd_layout``, ``sd_vector_width`` and ``sd_vector_math`` (every backend's)."""
    return f"""void sd_layout(long *o)
{{
    o[0] = {size}; o[1] = {inputs}; o[2] = {parameters}; o[3] = {values}; o[4] = {block_entries};
    o[5] = {int(CODEGEN_VERSION)};
}}

int sd_vector_width(void)
{{
    return SD_W;
}}

int sd_vector_math(void)
{{
#if defined(SD_LIBMVEC) && defined(__GLIBC__)
    return 1;
#else
    return 0;
#endif
}}
"""

def generate(model, parameter_symbols: Sequence[se.Basic],
             constant_symbols: Sequence[se.Basic]) -> GeneratedSource:
    """
    Return the C source of all kernels of ``model`` (a :class:`SystemModel`).

    ``p`` is ``parameter_symbols`` (the system parameters, then the gravity symbols, then
    ``constant_symbols``); ``sd_prepare`` computes p from the parameter values alone.
    """
    n = model.size
    q, qd = list(model.q), list(model.qd)
    params = list(parameter_symbols)
    nv = len(model.parameter_names)
    subs, names = _fresh_inputs([('q', q), ('qd', qd), ('p', params)])
    value_subs, value_names = _fresh_inputs([('v', params[:nv])])

    def tr(expr):
        return _subs(expr, subs)

    M = [[tr(model.M[r, c]) for c in range(n)] for r in range(n)]
    G = [tr(model.G[r, 0]) for r in range(n)]
    K = [[tr(model.K[r, c]) for c in range(n)] for r in range(n)]
    qsym = [subs[s] for s in q]
    D = [[[M[r][c].diff(x) if c >= r else None for c in range(n)] for r in range(n)]
         for x in qsym]
    nj = model.B.cols
    blocks = tuple((name, b.rows, b.cols) for name, b in model.blocks.items())
    out: List[str] = [
        '/* Generated by serialdyn_ros.core.codegen; do not edit. */',
        f'/* N = {n}, n_j = {nj}, P = {len(params)}, values = {nv} */',
        HEADER,
        '#if SD_PART1',
    ]

    # sd_prepare: parameter values -> p.
    g_exprs = [_subs(e, value_subs) for e in model.gravity]
    prep: List[Tuple[str, se.Basic]] = []
    for k in range(nv):
        prep.append((f'p[{k}]', _subs(params[k], value_subs)))
    for k, e in enumerate(g_exprs):
        prep.append((f'p[{nv + k}]', e))
    for k, c in enumerate(constant_symbols):
        prep.append((f'p[{nv + 3 + k}]', _subs(model.constants[c], value_subs)))
    out.append('void sd_prepare(const double *v, double *p)\n{')
    out += _straight_line(prep, value_names)
    out.append('}\n')

    # sd_constant: K, B.
    const = [(f'o[{r * n + c}]', K[r][c]) for r in range(n) for c in range(n)]
    const += [(f'o[{n * n + r * nj + c}]', tr(model.B[r, c]))
              for r in range(n) for c in range(nj)]
    out.append('void sd_constant(const double *p, double *o)\n{')
    out += _straight_line(const, names)
    out.append('}\n')

    # mass and gravity.
    mg = [(f'M[{r * n + c}]', M[r][c]) for r in range(n) for c in range(r, n)]
    mg += [(f'G[{r}]', G[r]) for r in range(n)]
    mirror = [f'    M[{c * n + r}] = M[{r * n + c}];'
              for r in range(n) for c in range(r + 1, n)]
    out.append('static inline void mass_gravity(const double *q, const double *p, '
               'double *M, double *G)\n{')
    out += _straight_line(mg, names)
    out += mirror
    out.append('}\n')

    # terms: M, dM -> C, G, K q, tau.
    dnames: Dict[Tuple[int, int, int], str] = {}
    terms = list(mg)
    for i in range(n):
        for r in range(n):
            for c in range(r, n):
                e = D[i][r][c]
                if e is not None and e != 0:
                    name = f'd{i}_{r}_{c}'
                    dnames[(i, r, c)] = name
                    terms.append((f'const double {name}', e))
    kq = []
    for r in range(n):
        parts = [(K[r][c], c) for c in range(n) if K[r][c] != 0]
        terms += [(f'const double k{r}_{c}', e) for e, c in parts]
        kq.append(' + '.join(f'k{r}_{c}*q[{c}]' for _, c in parts))
    shared = _cse(terms)

    def d(i: int, a: int, b: int) -> Optional[str]:
        return dnames.get((i, min(a, b), max(a, b)))

    def contraction(entries) -> str:
        pieces = [f'{name}*qd[{i}]' for name, i in entries if name is not None]
        return ' + '.join(pieces) if pieces else ''

    def terms_body(vector: bool) -> List[str]:
        real = 'vd' if vector else 'double'
        zero = 'ZV' if vector else '0.0'
        body = _straight_line(terms, names, shared=shared, vector=vector)
        body += mirror
        # C = (Mdot + W^T - W) / 2, Mdot = sum_i D_i qd_i, W_ab = sum_i (D_a)_bi qd_i.
        mdot: Dict[Tuple[int, int], str] = {}
        for k in range(n):
            for j in range(k, n):
                text = contraction([(d(i, k, j), i) for i in range(n)])
                if text:
                    mdot[(k, j)] = f'md{k}_{j}'
                    body.append(f'    const {real} md{k}_{j} = {text};')
        w: Dict[Tuple[int, int], str] = {}
        for a in range(n):
            for b in range(n):
                text = contraction([(d(a, b, i), i) for i in range(n)])
                if text:
                    w[(a, b)] = f'w{a}_{b}'
                    body.append(f'    const {real} w{a}_{b} = {text};')
        for k in range(n):
            for j in range(n):
                parts = []
                m = mdot.get((min(k, j), max(k, j)))
                if m:
                    parts.append(f'+ {m}')
                if (j, k) in w:
                    parts.append(f'+ {w[(j, k)]}')
                if (k, j) in w:
                    parts.append(f'- {w[(k, j)]}')
                value = ('0.5*(' + ' '.join(parts).lstrip('+ ') + ')') if parts else zero
                body.append(f'    C[{k * n + j}] = {value};')
        for r in range(n):
            body.append(f'    Kq[{r}] = {kq[r] or zero};')
        body.append(f"""    for (int r = 0; r < {n}; ++r) {{
        {real} s = G[r] + Kq[r];
        for (int c = 0; c < {n}; ++c) s += C[r * {n} + c]*qd[c];
        if (qdd)
            for (int c = 0; c < {n}; ++c) s += M[r * {n} + c]*qdd[c];
        tau[r] = s;
    }}""")
        return body

    out.append(MASS_GRAVITY_TEMPLATE.replace('@N@', str(n)).replace('@NN@', str(n * n)))
    out.append('#endif /* part 1 */\n')
    out.append('#if SD_PART2 && SD_VECTOR')
    out.append('static inline void terms_v(const vd *q, const vd *qd, const vd *qdd, '
               'const double *p,\n                           vd *M, vd *C, vd *G, vd *Kq, '
               'vd *tau)\n{')
    out += terms_body(True)
    out.append('}\n')
    out.append(BLOCK_TEMPLATE.replace('@N@', str(n)).replace('@NN@', str(n * n)))
    out.append('#endif /* part 2 */\n')
    out.append('#if SD_PART3')
    out.append('static inline void terms(const double *q, const double *qd, const double *qdd,'
               '\n                         const double *p, double *M, double *C, double *G,'
               ' double *Kq,\n                         double *tau)\n{')
    out += terms_body(False)
    out.append('}\n')

    # Exported entry points.
    out.append(TERMS_TEMPLATE.replace('@N@', str(n)).replace('@NN@', str(n * n)))
    out.append('#endif /* part 3 */\n')

    # Blocks.
    out.append('#if SD_PART1')
    block_out: List[Tuple[str, se.Basic]] = []
    start = 0
    for name, b in model.blocks.items():
        block_out += [(f'o[{start + r * b.cols + c}]', tr(b[r, c]))
                      for r in range(b.rows) for c in range(b.cols)]
        start += b.rows * b.cols
    out.append('void sd_blocks(const double *q, const double *p, double *o)\n{')
    out += _straight_line(block_out, names)
    out.append('}\n')

    # Energies: T = qd^T M qd / 2 from M, V_g, V_e = q^T K q / 2.
    energy = [(f'M[{r * n + c}]', M[r][c]) for r in range(n) for c in range(r, n)]
    energy.append(('o[1]', tr(model.gravity_potential)))
    energy += [(f'K[{r * n + c}]', K[r][c]) for r in range(n) for c in range(n)]
    out.append('void sd_energy(const double *q, const double *qd, const double *p, double *o)'
               f'\n{{\n    double M[{n * n}], K[{n * n}];')
    out += _straight_line(energy, names)
    out.append(quadratic_energies(n))
    layout = Layout(size=n, inputs=nj, parameters=len(params), values=nv, blocks=blocks)
    total = sum(r * c for _, r, c in blocks)
    out.append(layout_functions(n, nj, len(params), nv, total))
    out.append('#endif /* part 1 */')
    return GeneratedSource('\n'.join(out), layout)
