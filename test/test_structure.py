"""The package's shape: no import circle, every module importable alone, no oversized file.

- Import graph: every ``import`` / ``from ... import`` of an ``almega_fto_ros`` module, at
  module level or inside a function (a lazy import is still a dependency), read from the
  sources with :mod:`ast`; ``from pkg import name`` counts as an edge to ``pkg.name`` when
  that is a module, else to ``pkg``. The graph must have no cycle (strongly connected
  component of more than one module).
- Every module imports on its own, in a fresh interpreter (a forked child of one that has
  loaded only third-party libraries, so the check costs a few seconds, not a minute).
- Floors (:data:`FLOORS`): a subpackage imports only the floors before it in that order, so
  the core imports none of recording, offline, nodes, system, bench and cli, and nothing but
  cli imports cli (commands parse arguments and call the library); neither the core nor
  recording imports rclpy, even inside a function (:data:`NO_ROS`).
- No file of the package or the tests is longer than :data:`MAX_LINES` (split it instead),
  and the benchmark commands stay commands.
- Public rclpy only: the package reads and writes no private attribute of rclpy's objects
  (``node._parameter_overrides``, ``subscription._callback_type``), imports no private rclpy
  module or name, and a class derived from rclpy's ``Node`` uses none of the private
  attributes rclpy's ``Node`` keeps (``self._clock``: shadowing one breaks rclpy)
  (:func:`private_rclpy_uses`).
- No test bounds a wall-clock time unless it is marked a stated deadline: test_wall_clock_rule.py.
- The compiled kernel's Python side (:data:`PUBLIC_ONLY`) reads no private attribute of
  another module and patches nothing onto the objects it is given
  (:func:`public_names.private_access`).
"""

import ast
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Set, Tuple

from public_names import private_access

ROOT = Path(__file__).resolve().parents[1]
TEST_DIR = ROOT / 'test'
PACKAGE = 'almega_fto_ros'
#: Longest file of the package and the tests [lines].
MAX_LINES = 600
#: The subpackages from the bottom up: each imports only those before it (the package's
#: top-level modules, errors and resources, are below them all).
FLOORS = ('core', 'recording', 'offline', 'nodes', 'system', 'bench', 'cli')
#: Subpackages that never import rclpy (usable without ROS).
NO_ROS = ('core', 'recording')
#: Import cycles known and not yet removed (none: keep it that way).
KNOWN_CYCLES: list = []
#: Commands that must stay a page long (argument parsing and calls into the library).
THIN_COMMANDS = {'almega_fto_ros/cli/bench.py': 150, 'almega_fto_ros/cli/bench_ros.py': 150}
#: Third-party libraries loaded before the fork in the import-alone check.
PRELOAD = ('numpy', 'yaml', 'pinocchio', 'scipy', 'matplotlib', 'rclpy', 'mcap')


def package_modules() -> Dict[str, Tuple[Path, bool]]:
    """Return ``{module name: (path, is_package)}`` for every module of the package."""
    modules = {}
    for path in sorted((ROOT / PACKAGE).rglob('*.py')):
        parts = list(path.relative_to(ROOT).with_suffix('').parts)
        is_package = parts[-1] == '__init__'
        if is_package:
            parts = parts[:-1]
        modules['.'.join(parts)] = (path, is_package)
    return modules


def import_graph(top_level_only: bool = False) -> Dict[str, Set[str]]:
    """Return ``{module: modules of the package it imports}``.

    Args:
        top_level_only: Count only the imports executed when the module is imported (not
            those inside a function or a class body's methods).
    """
    modules = package_modules()
    graph: Dict[str, Set[str]] = {}
    for name, (path, is_package) in modules.items():
        here = name.split('.') if is_package else name.split('.')[:-1]
        tree = ast.parse(path.read_text(), str(path))
        nodes = tree.body if top_level_only else ast.walk(tree)
        targets: Set[str] = set()
        for node in nodes:
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here[:len(here) - node.level + 1]
                    source = '.'.join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ''
                for alias in node.names:
                    sub = f'{source}.{alias.name}'
                    targets.add(sub if sub in modules else source)
        graph[name] = {t for t in targets if t in modules and t != name}
    return graph


def cycles(graph: Dict[str, Set[str]]) -> List[Set[str]]:
    """Return the strongly connected components of more than one module (Tarjan)."""
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on_stack: Set[str] = set()
    found: List[Set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(component)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle():
    """Check that no modules of the package import each other, directly or in a circle,
    counting imports inside functions too (only the commented known cycles are allowed)."""
    found = cycles(import_graph())
    unknown = [sorted(c) for c in found if c not in KNOWN_CYCLES]
    assert not unknown, f'import cycles: {unknown}'


def test_no_import_time_cycle():
    """Check that the imports run at import time form no cycle at all (no allow-list)."""
    assert not cycles(import_graph(top_level_only=True))


def test_the_cycle_finder_finds_cycles():
    """Check the finder on a small graph: a -> b -> c -> a and d -> a is one cycle."""
    graph = {'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}}
    assert cycles(graph) == [{'a', 'b', 'c'}]
    assert cycles({'a': {'b'}, 'b': set()}) == []


#: Run by a fresh interpreter: preload third-party libraries, then import each module given
#: on the command line in its own forked child; print one ``FAIL <module>`` line and the
#: traceback for each that does not import; exit status 1 if any.
ALONE = r'''
import importlib, os, sys, traceback
for lib in sys.argv[1].split(','):
    try:
        importlib.import_module(lib)
    except ImportError:
        pass
failed = 0
for module in sys.argv[2:]:
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        try:
            importlib.import_module(module)
        except BaseException:
            print('FAIL', module)
            traceback.print_exc(file=sys.stdout)
            sys.stdout.flush()
            os._exit(1)
        sys.stdout.flush()
        os._exit(0)
    _, status = os.waitpid(pid, 0)
    failed += status != 0
sys.exit(1 if failed else 0)
'''


def test_every_module_imports_alone():
    """Check that each module of the package imports in an interpreter that has imported
    nothing of the package before (so that no module works only thanks to an import order).
    """
    modules = sorted(package_modules())
    proc = subprocess.run([sys.executable, '-c', ALONE, ','.join(PRELOAD)] + modules,
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]


def subpackage(module: str) -> str:
    """Return the first-level subpackage of a module name (``core`` of ``PKG.core.x.y``)."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else ''


def layering_violations(graph: Dict[str, Set[str]]) -> List[str]:
    """Return ``'<module> -> <module>'`` for each import of a floor above the importer's
    (:data:`FLOORS`)."""
    found = []
    for module, targets in sorted(graph.items()):
        here = subpackage(module)
        for target in sorted(targets):
            there = subpackage(target)
            if (here in FLOORS and there in FLOORS
                    and FLOORS.index(there) > FLOORS.index(here)):
                found.append(f'{module} -> {target}')
    return found


def external_imports(path: Path) -> Set[str]:
    """Return the top-level names of the modules outside the package that ``path`` imports
    (at module level or inside a function)."""
    names: Set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name.split('.')[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module.split('.')[0])
    return names - {PACKAGE}


def test_layers_are_kept():
    """Check that no subpackage imports a floor above its own (so the core imports none of the
    others and nothing but a command imports a command), counting imports inside functions."""
    assert layering_violations(import_graph()) == []


def test_the_layer_rule_finds_violations():
    """Check the rule on a small graph: core -> recording and bench -> cli are found, cli ->
    system, recording -> core and an import within a floor are not."""
    p = PACKAGE
    graph = {f'{p}.core.a': {f'{p}.recording.b', f'{p}.core.c'}, f'{p}.bench.x': {f'{p}.cli.y'},
             f'{p}.cli.y': {f'{p}.system.z'}, f'{p}.recording.b': {f'{p}.core.c'}}
    assert layering_violations(graph) == [f'{p}.bench.x -> {p}.cli.y',
                                          f'{p}.core.a -> {p}.recording.b']


def test_core_and_recording_never_import_rclpy():
    """Check that no module of :data:`NO_ROS` imports rclpy, even lazily: the core and the
    bag tools run where ROS is not installed."""
    offenders = [name for name, (path, _) in sorted(package_modules().items())
                 if subpackage(name) in NO_ROS and 'rclpy' in external_imports(path)]
    assert offenders == []


def _private(name: str) -> bool:
    return name.startswith('_') and not name.startswith('__')


def rclpy_private_names() -> Tuple[Set[str], Set[str]]:
    """Return the private names of rclpy's installed sources: every ``_name`` attribute or
    method of any of its modules, and those its ``Node`` keeps on ``self``."""
    import rclpy
    root = Path(rclpy.__file__).parent
    names: Set[str] = set()
    for path in root.rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and _private(node.attr):
                names.add(node.attr)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _private(
                    node.name):
                names.add(node.name)
    own = {node.attr for node in ast.walk(ast.parse((root / 'node.py').read_text()))
           if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
           and node.value.id == 'self' and _private(node.attr)}
    return names, own


def private_rclpy_uses(source: str, names: Set[str], node_names: Set[str]) -> List[str]:
    """Return the uses of rclpy's private API in one module's ``source`` (``'line: code'``).

    - ``x._name`` with ``_name`` among rclpy's private names (:func:`rclpy_private_names`) on
      anything but ``self``/``cls`` (the package's own objects use no such name);
    - ``self._name`` in a class derived from rclpy's ``Node`` with ``_name`` among the
      attributes rclpy's Node keeps (``node_names``);
    - an import of a private rclpy module or name (``rclpy._rclpy_pybind11``).
    """
    tree = ast.parse(source)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or '').split('.')[0] == 'rclpy':
            if any(_private(part) for part in node.module.split('.')) or any(
                    _private(alias.name) for alias in node.names):
                found.append(f'{node.lineno}: {ast.unparse(node)}')
        elif isinstance(node, ast.Import):
            found += [f'{node.lineno}: {ast.unparse(node)}' for alias in node.names
                      if alias.name.split('.')[0] == 'rclpy'
                      and any(_private(part) for part in alias.name.split('.'))]
        elif isinstance(node, ast.ClassDef) and any(
                (isinstance(b, ast.Name) and b.id == 'Node')
                or (isinstance(b, ast.Attribute) and b.attr == 'Node') for b in node.bases):
            found += [f'{n.lineno}: {ast.unparse(n)}' for n in ast.walk(node)
                      if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
                      and n.value.id == 'self' and n.attr in node_names]
        elif (isinstance(node, ast.Attribute) and node.attr in names
              and not (isinstance(node.value, ast.Name) and node.value.id in ('self', 'cls'))):
            found.append(f'{node.lineno}: {ast.unparse(node)}')
    return sorted(found, key=lambda use: int(use.split(':')[0]))


def test_no_private_rclpy_api():
    """Check that no module of the package uses a private attribute, module or name of rclpy
    (:func:`private_rclpy_uses`)."""
    names, node_names = rclpy_private_names()
    assert '_parameter_overrides' in names and '_clock' in node_names
    offenders = {str(path.relative_to(ROOT)): found
                 for path, _ in package_modules().values()
                 if (found := private_rclpy_uses(path.read_text(), names, node_names))}
    assert offenders == {}


def test_the_private_rclpy_rule_finds_uses():
    """The rule catches a planted ``node._parameter_overrides`` (the uses it replaced), a
    subscription's ``_callback_type``, a Node subclass's ``self._clock`` and a private rclpy
    import; the package's own private names and a Node subclass's own attributes pass."""
    names, node_names = rclpy_private_names()
    planted = (
        'from rclpy.node import Node\n'
        'from rclpy._rclpy_pybind11 import RCLError\n'
        'def given(node, name):\n'
        '    return node._parameter_overrides.get(name)\n'
        'def kind(sub):\n'
        '    return sub._callback_type\n'
        'class Recorder(Node):\n'
        '    def __init__(self):\n'
        '        self._clock = self.get_clock()\n'
        '        self._depth = 10\n'
        'def mine(friction):\n'
        '    return friction._sigmoid0\n')
    assert private_rclpy_uses(planted, names, node_names) == [
        '2: from rclpy._rclpy_pybind11 import RCLError',
        '4: node._parameter_overrides', '6: sub._callback_type', '9: self._clock']


def test_no_oversized_file():
    """Check that no file of the package or of the tests has more than MAX_LINES lines; print
    every file's length, longest first, as information (``pytest -s``)."""
    lengths = {}
    paths = [path for path, _ in package_modules().values()] + sorted(TEST_DIR.rglob('*.py'))
    for path in paths:
        lengths[path.relative_to(ROOT).as_posix()] = len(path.read_text().splitlines())
    for rel, n in sorted(lengths.items(), key=lambda kv: -kv[1]):
        print(f'{n:6d} {rel}')
    too_long = [f'{rel} ({n} lines)' for rel, n in lengths.items() if n > MAX_LINES]
    assert not too_long, f'longer than {MAX_LINES} lines: {too_long}'


def test_benchmark_commands_are_thin():
    """Check that ``cli/bench.py`` and ``cli/bench_ros.py`` stay commands (a page each) that
    import only the library, not each other."""
    graph = import_graph()
    for rel, limit in THIN_COMMANDS.items():
        path = ROOT / rel
        assert len(path.read_text().splitlines()) < limit, rel
        name = rel[:-len('.py')].replace('/', '.')
        commands = {m for m in graph[name] if m.startswith(f'{PACKAGE}.cli.')}
        assert not commands, (rel, commands)


#: Directories whose modules talk to the rest of the package through public names only.
PUBLIC_ONLY = ('almega_fto_ros/core/estimation/kernel',)


def test_kernel_uses_public_names_of_other_modules():
    """Check that the compiled kernel's Python side (:data:`PUBLIC_ONLY`) reads no private
    attribute of another module and patches nothing onto the objects it is given: it talks
    to the observers, the detector, the stream and the model through their public methods."""
    for directory in PUBLIC_ONLY:
        sources = {p.name: p.read_text() for p in sorted((ROOT / directory).glob('*.py'))}
        assert sources, directory
        assert private_access(sources) == [], directory


def test_the_private_access_rule_finds_violations():
    """Check the rule on a small module: a private attribute of a parameter, of another
    module, an imported private name and an attribute patched onto an argument are found; the
    module's own private methods, attributes and its extension are not."""
    found = private_access({'k.py': (
        'from . import _ext\n'
        'from ..friction import _GAUSS, FRICTION_MODELS\n'
        'from .. import friction\n'
        'class A:\n'
        '    def __init__(self, model):\n'
        '        self._k = _ext.Thing()\n'
        '        self._sync()\n'
        '        model._cache = self._k\n'
        '    def _sync(self):\n'
        '        return friction._SHORT, self._k, self.__class__\n'
        'def run(stream, observer):\n'
        '    return stream._held, observer._k, observer._initialized\n')})
    assert [f.split(' ', 1)[1] for f in found] == [
        'imports _GAUSS from friction', 'sets _cache on another object', 'reads _SHORT',
        'reads _held', 'reads _initialized']
