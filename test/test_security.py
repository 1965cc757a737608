"""
Check that no code path can turn text into code, and that the model cache is private.

The first part parses every Python file of the package (``serialdyn_ros/``), the benchmarks
(``bench/``) and the launch files with :mod:`ast` and fails, with ``file:line``, on any call
that evaluates or unpickles text: ``eval``, ``exec``, the builtin ``compile``,
``__import__``, ``sympify`` (of any module, and ``S(...)``), ``parse_expr``,
``pickle``/``marshal`` loads, unsafe ``yaml`` loading (``yaml.load`` without a safe loader,
``unsafe_load``, ``full_load``, the full/unsafe loader classes), ``os.system``,
``os.popen`` and any call with ``shell=True``.  Names are resolved through the module's
imports (``from pickle import loads as undo`` is still ``pickle.loads``).  A synthetic source
with each forbidden call shows that the scanner does flag them.

The second part checks :mod:`serialdyn_ros.core.cache` from the outside: the cache root is
mode 0700, a corrupted library is rebuilt (never loaded), and a cache directory that cannot
be written does not stop a build (the model is kept in memory and the note says why).
"""

import ast
import os
from pathlib import Path
import stat
from typing import Dict, List, Optional, Set, Tuple

import numpy as np
import pytest

from serialdyn_ros.core import cache
from serialdyn_ros.core.description import system_from_document
from serialdyn_ros.core.pipeline import build_model

REPO = Path(__file__).resolve().parent.parent
SCANNED = ('serialdyn_ros', 'bench', 'launch')

BUILTINS = {'eval', 'exec', 'compile', '__import__'}
FORBIDDEN = {
    'builtins.eval', 'builtins.exec', 'builtins.compile', 'builtins.__import__',
    'importlib.__import__',
    'pickle.load', 'pickle.loads', 'pickle.Unpickler', 'cPickle.load', 'cPickle.loads',
    'dill.load', 'dill.loads', 'marshal.load', 'marshal.loads', 'shelve.open',
    'yaml.unsafe_load', 'yaml.unsafe_load_all', 'yaml.full_load', 'yaml.full_load_all',
    'yaml.Loader', 'yaml.UnsafeLoader', 'yaml.FullLoader', 'yaml.CLoader',
    'yaml.CUnsafeLoader', 'yaml.CFullLoader',
    'os.system', 'os.popen', 'commands.getoutput',
}
# any module's function of these names parses text into expressions
ANY_MODULE = {'sympify', 'parse_expr', 'S'}
SAFE_LOADERS = {'yaml.SafeLoader', 'yaml.CSafeLoader', 'yaml.BaseLoader', 'yaml.CBaseLoader'}
YAML_LOAD = {'yaml.load', 'yaml.load_all'}
UNSAFE_LOADERS = {'yaml.Loader', 'yaml.UnsafeLoader', 'yaml.FullLoader', 'yaml.CLoader',
                  'yaml.CUnsafeLoader', 'yaml.CFullLoader'}


# The one reviewed call site: symengine's sympify behind a helper that refuses text (a
# document's strings go through the whitelisting parser).  Keyed by file and enclosing
# function, so that a new call elsewhere fails.
REVIEWED = {
    ('serialdyn_ros/core/expressions.py', 'as_expression', 'symengine.sympify'),
}


class _Scanner(ast.NodeVisitor):
    """Collect the forbidden calls of one module."""

    def __init__(self) -> None:
        self.aliases: Dict[str, str] = {}
        self.safe_classes: Set[str] = set()
        self.found: List[Tuple[int, str, str, str]] = []
        self.functions: List[str] = ['<module>']

    def visit_FunctionDef(self, node: ast.AST) -> None:
        self.functions.append(node.name)
        self.generic_visit(node)
        self.functions.pop()

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if alias.asname:
                self.aliases[alias.asname] = alias.name
            else:
                top = alias.name.split('.')[0]
                self.aliases[top] = top

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        module = node.module or ''
        for alias in node.names:
            self.aliases[alias.asname or alias.name] = (f'{module}.{alias.name}' if module
                                                        else alias.name)

    def dotted(self, node: ast.AST) -> Optional[str]:
        """Return the import-resolved dotted name of ``node`` (None if not a name)."""
        parts = []
        while isinstance(node, ast.Attribute):
            parts.append(node.attr)
            node = node.value
        if not isinstance(node, ast.Name):
            return None
        head = self.aliases.get(node.id, node.id)
        return '.'.join([head] + parts[::-1])

    def visit_ClassDef(self, node: ast.ClassDef) -> None:
        bases = {self.dotted(b) for b in node.bases}
        if bases & (SAFE_LOADERS | self.safe_classes):
            self.safe_classes.add(node.name)
        if bases & UNSAFE_LOADERS:
            self.found.append((node.lineno, f'class {node.name} derives from an unsafe '
                                            'YAML loader', self.functions[-1], node.name))
        self.generic_visit(node)

    def _loader_is_safe(self, call: ast.Call) -> bool:
        loader = next((k.value for k in call.keywords if k.arg == 'Loader'), None)
        if loader is None and len(call.args) > 1:
            loader = call.args[1]
        if loader is None:
            return False
        name = self.dotted(loader)
        return name in SAFE_LOADERS or name in self.safe_classes

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        name = self.dotted(func)
        last = (func.attr if isinstance(func, ast.Attribute)
                else func.id if isinstance(func, ast.Name) else None)
        problem = None
        if isinstance(func, ast.Name) and func.id in BUILTINS \
                and func.id not in self.aliases:
            problem = f'{func.id}()'
        elif name in FORBIDDEN:
            problem = f'{name}()'
        elif last in ANY_MODULE:
            problem = f'{name or last}() parses text into an expression'
        elif name in YAML_LOAD and not self._loader_is_safe(node):
            problem = f'{name}() without a safe loader'
        for keyword in node.keywords:
            if keyword.arg == 'shell' and not (isinstance(keyword.value, ast.Constant)
                                               and not keyword.value.value):
                problem = f'{name or last}(shell=...)'
        if problem:
            self.found.append((node.lineno, problem, self.functions[-1], name or last))
        self.generic_visit(node)


def scan_source(text: str, filename: str = '<source>',
                reviewed: Set[Tuple[str, str, str]] = frozenset()) -> List[Tuple[int, str]]:
    """
    Return ``(line, what)`` for every forbidden call in the Python source ``text``.

    ``reviewed`` holds ``(filename, function, callee)`` of accepted call sites.
    """
    scanner = _Scanner()
    tree = ast.parse(text, filename)
    # imports first, wherever they are, so that aliases resolve in any order
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            scanner.visit_Import(node)
        elif isinstance(node, ast.ImportFrom):
            scanner.visit_ImportFrom(node)
    scanner.visit(tree)
    return sorted((line, what) for line, what, function, callee in scanner.found
                  if (filename, function, callee) not in reviewed)


def scanned_files() -> List[Path]:
    """Return the Python files that the scan covers."""
    files = []
    for top in SCANNED:
        root = REPO / top
        if root.is_dir():
            files += sorted(p for p in root.rglob('*.py') if '__pycache__' not in p.parts)
    return files


SYNTHETIC = '''\
import builtins, os, pickle, marshal, subprocess, yaml
import sympy, symengine as se
from pickle import loads as undo
from sympy.parsing.sympy_parser import parse_expr
eval('1 + 1')
exec('x = 1')
compile('1', 'f', 'eval')
__import__('os')
builtins.eval('2')
sympy.sympify('x')
se.sympify('x')
sympy.S('x')
parse_expr('x')
pickle.loads(b'')
pickle.load(open('f', 'rb'))
undo(b'')
marshal.loads(b'')
yaml.load('a: 1')
yaml.load('a: 1', Loader=yaml.Loader)
yaml.unsafe_load('a: 1')
yaml.full_load('a: 1')
os.system('ls')
os.popen('ls')
subprocess.run('ls', shell=True)
subprocess.Popen('ls', shell=1)
class Bad(yaml.FullLoader):
    pass
'''
SYNTHETIC_SAFE = '''\
import re, subprocess, yaml
import sympy
class Bounded(yaml.SafeLoader):
    """A documented safe loader."""
yaml.safe_load('a: 1')
yaml.load('a: 1', Loader=yaml.SafeLoader)
yaml.load('a: 1', Loader=Bounded)
re.compile('x')
subprocess.run(['ls'], shell=False)
subprocess.run(['ls'])
zero = sympy.S.Zero
model.evaluate(q)
'''


def test_scanner_flags_every_forbidden_call():
    """Each line after the imports of the synthetic source holds one forbidden call."""
    found = scan_source(SYNTHETIC)
    lines = {line for line, _ in found}
    expected = set(range(5, SYNTHETIC.count('\n') + 1)) - {27}  # 27: the class body
    assert lines == expected, '\n'.join(f'{line}: {what}' for line, what in found)


def test_reviewed_sites_are_exact():
    """A reviewed site is accepted only in its own file and function."""
    text = 'import symengine as se\ndef as_expression(x):\n    return se.sympify(x)\n'
    path = 'serialdyn_ros/core/expressions.py'
    assert scan_source(text, path, REVIEWED) == []
    assert scan_source(text, 'serialdyn_ros/core/other.py', REVIEWED) != []
    assert scan_source(text.replace('as_expression', 'load'), path, REVIEWED) != []


@pytest.mark.parametrize('text', ['x', "__import__('os').system('true')", b'x',
                                  bytearray(b'x')])
def test_the_reviewed_conversion_refuses_text(text):
    """as_expression (the only sympify call) refuses str and bytes before converting."""
    from serialdyn_ros.core.expressions import as_expression
    with pytest.raises(TypeError, match='not text'):
        as_expression(text)


def test_the_reviewed_conversion_keeps_objects():
    """Numbers and expression objects convert to the same symengine value."""
    import symengine as se
    import sympy
    from serialdyn_ros.core.expressions import as_expression
    x = se.Symbol('x')
    assert as_expression(2) == se.Integer(2)
    assert as_expression(0.5) == se.RealDouble(0.5)
    assert as_expression(x + 1) == x + 1
    assert as_expression(sympy.Symbol('x') * 3) == 3 * x


def test_scanner_accepts_safe_calls():
    """Safe loading, re.compile, subprocess without a shell and S.Zero are not flagged."""
    assert scan_source(SYNTHETIC_SAFE) == []


def test_no_code_evaluation_in_sources():
    """No file of the package, the benchmarks or the launch files evaluates text as code."""
    files = scanned_files()
    assert len(files) > 10, files
    problems = []
    for path in files:
        relative = str(path.relative_to(REPO))
        problems += [f'{relative}:{line}: {what}'
                     for line, what in scan_source(path.read_text(), relative, REVIEWED)]
    assert not problems, 'forbidden calls:\n' + '\n'.join(problems)


# -- the model cache ------------------------------------------------------------------------

DOC = {
    'name': 'security_probe',
    'gravity': [0, 0, -9.81],
    'parameters': {'m': 1.5, 'a': 0.4},
    'large_arm': {'name': 'big', 'joints': [
        {'name': 'j1', 'type': 'revolute', 'axis': [0, 0, 1],
         'link': {'name': 'b1', 'mass': 'm', 'com': ['a', 0, 0],
                  'inertia': {'ixx': 0.01, 'iyy': 0.02, 'izz': 0.02}}}],
        'tip': {'xyz': ['a', 0, 0]}},
    'small_arm': {'name': 'small', 'joints': [
        {'name': 'j2', 'type': 'revolute', 'axis': [0, 1, 0],
         'link': {'name': 's1', 'mass': 0.5, 'com': [0.1, 0, 0],
                  'inertia': {'ixx': 0.001, 'iyy': 0.002, 'izz': 0.002}}}]},
}


def _system():
    return system_from_document(DOC)


def _values(model) -> np.ndarray:
    q = np.array([0.3, -0.7])
    return np.concatenate([model.mass_matrix(q).ravel(), model.gravity_vector(q)])


@pytest.fixture
def c_backend():
    """Skip unless the C backend (the only cached one) is available."""
    from serialdyn_ros.core.backends import available_backends
    if 'c' not in available_backends():
        pytest.skip('no C compiler: nothing is cached')


def test_cache_root_is_private(tmp_path, c_backend):
    """The cache root and its entries are mode 0700; a world-writable root is not trusted."""
    root = tmp_path / 'cache'
    report = build_model(_system(), cache_dir=str(root)).report
    assert report.cache_status == 'stored', report.cache_note
    assert stat.S_IMODE(root.stat().st_mode) == 0o700
    for entry in root.iterdir():
        assert stat.S_IMODE(entry.stat().st_mode) & 0o077 == 0, entry
    os.chmod(root, 0o777)
    key = cache.cache_key(_system(), 'composed', 'c')
    assert cache.load(str(root), key).status != 'hit'
    again, report = build_model(_system(), cache_dir=str(root))
    assert report.cache_status != 'hit', report.cache_note
    assert np.all(np.isfinite(_values(again)))


def test_corrupted_entry_is_rebuilt_not_loaded(tmp_path, c_backend):
    """Flipping bytes of the cached library makes a miss: it is rebuilt, then hit."""
    root = tmp_path / 'cache'
    reference = _values(build_model(_system(), cache_dir=str(root)).model)
    key = cache.cache_key(_system(), 'composed', 'c')
    library = root / key / cache.LIBRARY
    data = bytearray(library.read_bytes())
    for offset in range(len(data) // 2, len(data) // 2 + 64):
        data[offset] ^= 0xFF
    library.write_bytes(bytes(data))
    assert cache.load(str(root), key).status != 'hit'
    model, report = build_model(_system(), cache_dir=str(root))
    assert report.cache_status == 'rebuilt', report.cache_note
    np.testing.assert_allclose(_values(model), reference, rtol=1e-12, atol=1e-12)
    assert build_model(_system(), cache_dir=str(root)).report.cache_status == 'hit'


@pytest.mark.parametrize('how', ['read-only parent', 'parent is a file'])
def test_unwritable_cache_dir_falls_back_to_memory(tmp_path, c_backend, how):
    """A cache directory that cannot be created still gives a working model, and says so."""
    if how == 'read-only parent':
        if os.geteuid() == 0:
            pytest.skip('root can write anywhere')
        parent = tmp_path / 'readonly'
        parent.mkdir(mode=0o500)
    else:
        parent = tmp_path / 'a_file'
        parent.write_text('not a directory')
    try:
        model, report = build_model(_system(), cache_dir=str(parent / 'cache'))
    finally:
        if parent.is_dir():
            os.chmod(parent, 0o700)
    assert report.cache_status == 'unwritable', (report.cache_status, report.cache_note)
    assert 'cache' in report.cache_note, report.cache_note
    reference = build_model(_system()).model
    np.testing.assert_allclose(_values(model), _values(reference), rtol=1e-12, atol=1e-12)
