r"""
The recursive route: C kernels of a rigid system from :mod:`serialdyn_ros.core.recursive`.

No closed form is derived: the recursive algorithms (world-frame CRBA for ``M``, gravity
from the composite first moments for ``G``, Echeandia & Wensing's Christoffel-consistent
``C``) run once on symbolic temporaries, specialised to the robot's numbers, and print as
straight-line C with the ABI and the translation units of
:mod:`serialdyn_ros.core.codegen` (``sd_prepare``, ``sd_constant``, ``sd_mass_gravity``,
``sd_terms``, the batch kernels, ``sd_blocks``, ``sd_energy``, ``sd_layout``), so
:class:`~serialdyn_ros.core.backends.c.CompiledKernels` and
:class:`~serialdyn_ros.core.evaluate.NumericModel` use it unchanged.  ``K = 0`` and
``B = 1`` (rigid chains: every coordinate is a joint).

========================  =============================================================
Call                      Returns
========================  =============================================================
``generate(system)``      ``(GeneratedSource, ModelInfo)``; refuses a flexible link with
                          :class:`~serialdyn_ros.core.recursive.RecursiveUnsupported`
``build(system, ...)``    a :class:`~serialdyn_ros.core.backends.KernelBuild`
========================  =============================================================
"""

from __future__ import annotations

import os
import tempfile
import time
from typing import Dict, List, Optional, Sequence, Tuple

import symengine as se

from . import c, KernelBuild, Progress
from .. import codegen, compiler, recursive
from ..c_runtime import BLOCK_TEMPLATE, HEADER, MASS_GRAVITY_TEMPLATE, TERMS_TEMPLATE
from ..description import System
from ..expressions import symbol
from ..model_info import ModelInfo

def model_info(system: System, method: str = 'composed') -> ModelInfo:
    """Return the :class:`ModelInfo` of ``system`` built by the recursive route."""
    names = tuple(sorted(system.parameters))
    nL = len(system.large_arm.coordinate_names)
    nS = len(system.small_arm.coordinate_names)
    return ModelInfo(
        name=system.name, method=method, coordinates=tuple(system.coordinate_names),
        actuated=tuple(system.coordinate_names),
        large_coordinates=tuple(system.large_arm.coordinate_names), parameter_names=names,
        defaults=tuple(float(system.parameters[k]) for k in names),
        blocks=(('M_L', nL, nL), ('M_LS', nL, nL), ('M_cp', nL, nS), ('M_S', nS, nS)),
        parameters=len(names) + 3)


def _early_outputs(statements: Sequence[Tuple[object, se.Basic]]
                   ) -> List[Tuple[object, se.Basic]]:
    """
    Return ``statements`` with each output moved up to just after the temporaries it reads.

    The passes record their outputs (``S[..]``, ``F2[..]``, ``G[..]``) at the end, which keeps
    every one of those values live across the whole function.  Stored early, with GCC's
    register allocator bounded (:data:`~serialdyn_ros.core.compiler.ALLOCATOR_FLAGS`), the
    18-DOF terms kernels compile in 9.5 s of CPU instead of 12.9 s (best of 3, either
    change alone gains nothing).  Outputs are never read by a temporary: the order is free.
    """
    position: Dict[se.Basic, int] = {}
    temporaries: List[Tuple[object, se.Basic]] = []
    after: Dict[int, List[Tuple[object, se.Basic]]] = {}
    for target, expr in statements:
        if isinstance(target, str):
            last = max((position.get(s, -1) for s in expr.free_symbols), default=-1)
            after.setdefault(last, []).append((target, expr))
        else:
            position[target] = len(temporaries)
            temporaries.append((target, expr))
    out = list(after.get(-1, []))
    for k, statement in enumerate(temporaries):
        out.append(statement)
        out.extend(after.get(k, []))
    return out


def _emit(tape: recursive.Tape, names: Dict[se.Basic, str], vector: bool = False,
          indent: str = '    ') -> List[str]:
    printer = codegen.Printer(names, vector)
    real = 'vd' if vector else 'double'
    widen = 'ZV + ' if vector else ''
    lines = []
    count = 0
    for target, expr in _early_outputs(tape.statements):
        text = printer(expr)
        if isinstance(target, str):
            lines.append(f'{indent}{target} = {widen}{text};')
        else:
            name = f't{count}'
            count += 1
            lines.append(f'{indent}const {real} {name} = {widen}{text};')
            printer.names[target] = name
    return lines


class _Inputs:
    """The kernels' input symbols and their C names."""

    def __init__(self, system: System) -> None:
        n = len(system.coordinate_names)
        self.q = [se.Dummy(f'q{k}') for k in range(n)]
        self.qd = [se.Dummy(f'qd{k}') for k in range(n)]
        self.gravity = [se.Dummy(f'g{k}') for k in range(3)]
        self.parameters = sorted(system.parameters)
        nv = len(self.parameters)
        self.names: Dict[se.Basic, str] = {}
        self.names.update({s: f'q[{k}]' for k, s in enumerate(self.q)})
        self.names.update({s: f'qd[{k}]' for k, s in enumerate(self.qd)})
        self.names.update({symbol(p): f'p[{k}]' for k, p in enumerate(self.parameters)})
        self.names.update({s: f'p[{nv + k}]' for k, s in enumerate(self.gravity)})


def _arrays(tape: recursive.Tape, name: str, vectors: Sequence[Sequence[se.Basic]]) -> None:
    for j, vector in enumerate(vectors):
        for r, value in enumerate(vector):
            tape.output(f'{name}[{6 * j + r}]', value)


# M_kj = S_k . F2_j (k <= j), mirrored; C_kj = S_k . F1_j (k <= j), Sd_j . F2_k + S_j . F3_k.
MASS_LOOP = """    for (int j = 0; j < @N@; ++j)
        for (int k = 0; k <= j; ++k) {
            @R@ m = @Z@;
            for (int r = 0; r < 6; ++r) m += S[6 * k + r]*F2[6 * j + r];
            M[k * @N@ + j] = m;
            M[j * @N@ + k] = m;
        }
"""
CORIOLIS_LOOP = """    for (int j = 0; j < @N@; ++j) {
        for (int k = 0; k <= j; ++k) {
            @R@ c = @Z@;
            for (int r = 0; r < 6; ++r) c += S[6 * k + r]*F1[6 * j + r];
            C[k * @N@ + j] = c;
        }
        for (int k = j + 1; k < @N@; ++k) {
            @R@ c = @Z@;
            for (int r = 0; r < 6; ++r)
                c += Sd[6 * j + r]*F2[6 * k + r] + S[6 * j + r]*F3[6 * k + r];
            C[k * @N@ + j] = c;
        }
    }
"""
TAU_LOOP = """    for (int r = 0; r < @N@; ++r) {
        @R@ s = G[r];
        Kq[r] = @Z@;
        for (int c = 0; c < @N@; ++c) s += C[r * @N@ + c]*qd[c];
        if (qdd)
            for (int c = 0; c < @N@; ++c) s += M[r * @N@ + c]*qdd[c];
        tau[r] = s;
    }
"""


def _fill(text: str, n: int, vector: bool) -> str:
    return (text.replace('@N@', str(n)).replace('@R@', 'vd' if vector else 'double')
            .replace('@Z@', 'ZV' if vector else '0.0'))


def _armature(chain: recursive.Chain, names: Dict[se.Basic, str], vector: bool) -> List[str]:
    printer = codegen.Printer(names, vector)
    n = len(chain.bodies)
    return [f'    M[{j * n + j}] += {printer(recursive.fold(body.armature))};'
            for j, body in enumerate(chain.bodies) if recursive.fold(body.armature) != 0]


def _mass_gravity(chain: recursive.Chain, inputs: _Inputs, vector: bool = False,
                  gravity: bool = True) -> List[str]:
    """Return the body of ``mass_gravity(q, p, M, G)`` (M and G, arrays S, F2 local)."""
    n = len(chain.bodies)
    real = 'vd' if vector else 'double'
    tape = recursive.Tape()
    kin = recursive.forward(tape, chain, inputs.q)
    comp = recursive.composites(tape, kin)
    F, G = recursive.mass_gravity(tape, kin, comp, list(inputs.gravity))
    _arrays(tape, 'S', kin.S)
    _arrays(tape, 'F2', F)
    if gravity:
        for r in range(n):
            tape.output(f'G[{r}]', G[r])
    return ([f'    {real} S[{6 * n}], F2[{6 * n}];'] + _emit(tape, inputs.names, vector)
            + [_fill(MASS_LOOP, n, vector)] + _armature(chain, inputs.names, vector))


def _terms_tape(chain: recursive.Chain, inputs: _Inputs) -> recursive.Tape:
    """Return the straight-line part of ``terms``: arrays S, Sd, F1, F2, F3 and G."""
    n = len(chain.bodies)
    tape = recursive.Tape()
    kin = recursive.forward(tape, chain, inputs.q, inputs.qd)
    comp = recursive.composites(tape, kin)
    F, G = recursive.mass_gravity(tape, kin, comp, list(inputs.gravity))
    f1, f3 = recursive.coriolis(tape, kin, comp)
    for name, vectors in (('S', kin.S), ('Sd', kin.Sdot), ('F1', f1), ('F2', F), ('F3', f3)):
        _arrays(tape, name, vectors)
    for r in range(n):
        tape.output(f'G[{r}]', G[r])
    return tape


def _terms(chain: recursive.Chain, inputs: _Inputs, tape: recursive.Tape,
           vector: bool) -> List[str]:
    """Return the body of ``terms``: M, C, G, K q, tau."""
    n = len(chain.bodies)
    real = 'vd' if vector else 'double'
    return ([f'    {real} S[{6 * n}], Sd[{6 * n}], F1[{6 * n}], F2[{6 * n}], F3[{6 * n}];']
            + _emit(tape, inputs.names, vector) + [_fill(MASS_LOOP, n, vector)]
            + _armature(chain, inputs.names, vector) + [_fill(CORIOLIS_LOOP, n, vector)]
            + [_fill(TAU_LOOP, n, vector)])


def _statics(chain: recursive.Chain, inputs: _Inputs) -> List[str]:
    """Return the body of ``statics(q, p, M, MLS, moment)``: M, M_L/S, the first moment."""
    n, nL = len(chain.bodies), chain.large_size
    tape = recursive.Tape()
    kin = recursive.forward(tape, chain, inputs.q)
    comp = recursive.composites(tape, kin)
    F, _ = recursive.mass_gravity(tape, kin, comp, [se.Integer(0)] * 3)
    _arrays(tape, 'S', kin.S)
    _arrays(tape, 'F2', F)
    _arrays(tape, 'FS', recursive.small_load(tape, chain, kin, comp))
    for r, value in enumerate(recursive.first_moment(chain, kin)):
        tape.output(f'moment[{r}]', value)
    loop = f"""    for (int j = 0; j < {nL}; ++j)
        for (int k = 0; k < {nL}; ++k) {{
            double m = 0.0;
            for (int r = 0; r < 6; ++r) m += S[6 * k + r]*FS[6 * j + r];
            MLS[k * {nL} + j] = m;
        }}
"""
    return ([f'    double S[{6 * n}], F2[{6 * n}], FS[{6 * max(nL, 1)}];']
            + _emit(tape, inputs.names) + [_fill(MASS_LOOP, n, False), loop]
            + _armature(chain, inputs.names, False))


def _terms_function(lines: Sequence[str], vector: bool) -> List[str]:
    real = 'vd' if vector else 'double'
    name = 'terms_v' if vector else 'terms'
    head = (f'static inline void {name}(const {real} *q, const {real} *qd, '
            f'const {real} *qdd, const double *p,\n    {real} *M, {real} *C, {real} *G, '
            f'{real} *Kq, {real} *tau)\n{{')
    return [head, *lines, '}\n']


def generate(system: System,
             method: str = 'composed') -> Tuple[codegen.GeneratedSource, ModelInfo]:
    """
    Return the C source of ``system``'s kernels by the recursive route and its info.

    ``method`` only names the model (``ModelInfo.method``): the equations are the same.
    """
    chain = recursive.rigid_chain(system)
    info = model_info(system, method)
    inputs = _Inputs(system)
    n = len(chain.bodies)
    nn = n * n
    nv = len(inputs.parameters)
    out: List[str] = [
        '/* Generated by serialdyn_ros.core.backends.recursive; do not edit. */',
        f'/* N = {n}, n_j = {n}, P = {nv + 3}, values = {nv}, recursive route */',
        HEADER, '#if SD_PART1']
    # sd_prepare: p = (v, g).
    value_names = {symbol(name): f'v[{k}]' for k, name in enumerate(inputs.parameters)}
    prepare = recursive.Tape()
    for k in range(nv):
        prepare.output(f'p[{k}]', symbol(inputs.parameters[k]))
    for k, g in enumerate(system.gravity):
        prepare.output(f'p[{nv + k}]', g)
    out.append('void sd_prepare(const double *v, double *p)\n{')
    out += _emit(prepare, value_names)
    out.append('}\n')
    out.append('void sd_constant(const double *p, double *o)\n{')
    out.append(f'    for (int k = 0; k < {2 * nn}; ++k) o[k] = 0.0;')
    out.append(f'    for (int k = 0; k < {n}; ++k) o[{nn} + k * {n + 1}] = 1.0;')
    out.append('}\n')
    out.append('static inline void mass_gravity(const double *q, const double *p, '
               'double *M, double *G)\n{')
    out += _mass_gravity(chain, inputs)
    out.append('}\n')
    out.append(MASS_GRAVITY_TEMPLATE.replace('@N@', str(n)).replace('@NN@', str(nn)))
    out.append('#endif /* part 1 */\n')
    tape = _terms_tape(chain, inputs)
    out.append('#if SD_PART2 && SD_VECTOR')
    out += _terms_function(_terms(chain, inputs, tape, vector=True), vector=True)
    out.append(BLOCK_TEMPLATE.replace('@N@', str(n)).replace('@NN@', str(nn)))
    out.append('#endif /* part 2 */\n')
    out.append('#if SD_PART3')
    out += _terms_function(_terms(chain, inputs, tape, vector=False), vector=False)
    out.append(TERMS_TEMPLATE.replace('@N@', str(n)).replace('@NN@', str(nn)))
    out.append('#endif /* part 3 */\n')
    out.append('#if SD_PART1')
    nL = chain.large_size
    out.append('static void statics(const double *q, const double *p, double *M, double *MLS,'
               ' double *moment)\n{')
    out += _statics(chain, inputs)
    out.append('}\n')
    out.append(f"""void sd_blocks(const double *q, const double *p, double *o)
{{
    double M[{nn}], MLS[{max(nL * nL, 1)}], moment[3];
    statics(q, p, M, MLS, moment);
    long k = 0;
    for (int r = 0; r < {nL}; ++r)
        for (int c = 0; c < {nL}; ++c) o[k++] = M[r * {n} + c] - MLS[r * {nL} + c];
    for (int r = 0; r < {nL * nL}; ++r) o[k++] = MLS[r];
    for (int r = 0; r < {nL}; ++r)
        for (int c = {nL}; c < {n}; ++c) o[k++] = M[r * {n} + c];
    for (int r = {nL}; r < {n}; ++r)
        for (int c = {nL}; c < {n}; ++c) o[k++] = M[r * {n} + c];
}}

void sd_energy(const double *q, const double *qd, const double *p, double *o)
{{
    double M[{nn}], MLS[{max(nL * nL, 1)}], moment[3];
    statics(q, p, M, MLS, moment);
    double t = 0.0;
    for (int r = 0; r < {n}; ++r)
        for (int c = 0; c < {n}; ++c)
            t += M[r * {n} + c]*qd[r]*qd[c];
    o[0] = 0.5*t;
    o[1] = -(p[{nv}]*moment[0] + p[{nv + 1}]*moment[1] + p[{nv + 2}]*moment[2]);
    o[2] = 0.0;
}}
""")
    total = sum(r * k for _, r, k in info.blocks)
    out.append(codegen.layout_functions(n, n, nv + 3, nv, total) + '#endif /* part 1 */')
    layout = codegen.Layout(size=n, inputs=n, parameters=nv + 3, values=nv,
                            blocks=info.blocks)
    return codegen.GeneratedSource('\n'.join(out), layout), info


def build(system: System, method: str = 'composed', progress: Optional[Progress] = None,
          levels: Sequence[str] = ()) -> KernelBuild:
    """
    Return the :class:`KernelBuild` of ``system`` by the recursive route (C backend).

    ``levels`` (default: the compiler's ladder) forces optimisation levels, e.g.
    ``('-O0',)`` where only the numbers matter; such a library is not shared.
    """
    progress = progress or (lambda stage, seconds: None)
    seconds: Dict[str, float] = {}
    mark = time.perf_counter()
    progress('generate', None)
    source, info = generate(system, method)
    seconds['generate'] = time.perf_counter() - mark
    progress('generate', seconds['generate'])
    mark = time.perf_counter()
    progress('compile', None)
    if levels:
        fd, path = tempfile.mkstemp(prefix=f'{source.sha256[:16]}-', suffix='.so',
                                    dir=c.private_dir())
        os.close(fd)
        compiled = compiler.compile_source(source.text, path, levels=tuple(levels))
        library = c.SharedLibrary(path, owned=True)
    else:
        library, compiled = c.compile_library(source)
    seconds['compile'] = time.perf_counter() - mark
    progress('compile', seconds['compile'])
    return KernelBuild(c.CompiledKernels(library, info), info, source, compiled,
                       compiled.note, seconds)
