"""
Check the import structure of the package with ``ast`` (no import is executed).

The description front-end (``errors`` -> ``sources`` -> ``documents`` -> ``expressions`` ->
``schema`` -> ``fields`` -> ``links`` -> ``validation`` -> ``urdf*`` -> ``loader`` ->
``description``) has no import cycle, none of its modules is on any cycle of the package,
none is longer than 500 lines, and the core imports no ROS module at module level
(``ament_index_python`` only inside the function that resolves ``package://``).

For the whole package (issue #12): no import cycle at all (an import inside a function is
an edge too, so a cycle hidden behind a "defensive" import counts), no module over 600
lines, and no ``object.__setattr__`` (the way to mutate a frozen dataclass).
"""

import ast
from pathlib import Path
from typing import Dict, List, Set

ROOT = Path(__file__).resolve().parent.parent / 'serialdyn_ros'
FRONT_END = ('errors', 'sources', 'documents', 'expressions', 'schema', 'fields', 'links',
             'validation', 'urdf', 'urdf_chain', 'urdf_frames', 'urdf_xml', 'loader',
             'description')
ROS_MODULES = ('rclpy', 'ament_index_python', 'std_msgs', 'sensor_msgs', 'rcl_interfaces')


def _modules() -> Dict[str, Path]:
    """Return module name -> file of every module of the package."""
    out = {}
    for path in ROOT.rglob('*.py'):
        parts = path.relative_to(ROOT.parent).with_suffix('').parts
        if parts[-1] == '__init__':
            parts = parts[:-1]
        out['.'.join(parts)] = path
    return out


def _imports(name: str, path: Path, modules: Dict[str, Path], top_level: bool = False
             ) -> Set[str]:
    """Return the names imported by a module (every import, or module-level ones only)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == '__init__.py' else name.rsplit('.', 1)[0]
    nodes = tree.body if top_level else ast.walk(tree)
    found = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')[:len(package.split('.')) - node.level + 1]
                module = '.'.join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ''
            for alias in node.names:
                candidate = f'{module}.{alias.name}'
                found.add(candidate if candidate in modules else module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return found


def _cycles(graph: Dict[str, Set[str]]) -> List[List[str]]:
    """Return the cycles met by a depth-first walk of the graph."""
    state: Dict[str, int] = {}
    stack: List[str] = []
    cycles: List[List[str]] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for other in sorted(graph[node]):
            if state.get(other) == 1:
                cycles.append(stack[stack.index(other):] + [other])
            elif other not in state:
                visit(other)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return cycles


def test_the_description_front_end_is_on_no_import_cycle():
    modules = _modules()
    graph = {name: {d for d in _imports(name, path, modules) if d in modules and d != name}
             for name, path in modules.items()}
    front = {f'serialdyn_ros.core.{name}' for name in FRONT_END}
    assert front <= set(modules)
    bad = [cycle for cycle in _cycles(graph) if front & set(cycle)]
    assert not bad, bad
    # errors is a leaf: it imports nothing of the package.
    assert not graph['serialdyn_ros.core.errors']


def test_the_core_imports_no_ros_module_at_module_level():
    modules = _modules()
    for name, path in modules.items():
        if not name.startswith('serialdyn_ros.core'):
            continue
        imported = _imports(name, path, modules, top_level=True)
        ros = sorted(m for m in imported if m.split('.')[0] in ROS_MODULES)
        assert not ros, (name, ros)


def test_front_end_modules_are_short():
    for name in FRONT_END:
        lines = len((ROOT / 'core' / f'{name}.py').read_text().splitlines())
        assert lines <= 500, (name, lines)


MAX_LINES = 600


def _graph() -> Dict[str, Set[str]]:
    modules = _modules()
    return {name: {d for d in _imports(name, path, modules) if d in modules and d != name}
            for name, path in modules.items()}


def test_the_cycle_walk_finds_a_cycle():
    assert _cycles({'a': {'b'}, 'b': {'c'}, 'c': {'a'}}) == [['a', 'b', 'c', 'a']]
    assert _cycles({'a': {'b', 'c'}, 'b': {'c'}, 'c': set()}) == []


def test_the_package_has_no_import_cycle():
    assert not _cycles(_graph()), _cycles(_graph())


def test_function_level_imports_are_edges():
    graph = _graph()
    # cli imports the cache module inside a function only
    assert 'serialdyn_ros.core.cache' in graph['serialdyn_ros.cli']


def test_no_module_is_over_600_lines():
    long = {name: len(path.read_text().splitlines()) for name, path in _modules().items()}
    assert not {k: v for k, v in long.items() if v > MAX_LINES}


def test_no_frozen_object_is_mutated():
    found = []
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Attribute) and node.attr == '__setattr__'
                    and isinstance(node.value, ast.Name) and node.value.id == 'object'):
                found.append(f'{name}:{node.lineno}')
    assert not found
