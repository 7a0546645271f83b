"""The package's shape: no import circle, every module importable alone, no oversized file.

- Import graph: every ``import`` / ``from ... import`` of an ``almega_fto_ros`` module, at
  module level or inside a function (a lazy import is still a dependency), read from the
  sources with :mod:`ast`; ``from pkg import name`` counts as an edge to ``pkg.name`` when
  that is a module, else to ``pkg``. The graph must have no cycle (strongly connected
  component of more than one module).
- Every module imports on its own, in a fresh interpreter (a forked child of one that has
  loaded only third-party libraries, so the check costs a few seconds, not a minute).
- No file of the package is longer than :data:`MAX_LINES` unless its module docstring says
  why (a line containing :data:`LONG_FILE_MARK`), and the benchmark commands stay commands.
"""

import ast
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Set, Tuple

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'almega_fto_ros'
#: Longest file without a reason in its docstring [lines].
MAX_LINES = 600
#: What a longer file's module docstring must contain, followed by the reason.
LONG_FILE_MARK = 'Why this file is long:'
#: Files allowed above MAX_LINES without a written reason (none: keep it that way).
LONG_FILE_ALLOWED: set = set()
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


def module_docstring(path: Path) -> str:
    """Return the module docstring of ``path`` ('' if none)."""
    return ast.get_docstring(ast.parse(path.read_text(), str(path))) or ''


def test_no_oversized_file():
    """Check that no file of the package has more than MAX_LINES lines unless its module
    docstring says why (LONG_FILE_MARK) or it is on the commented allow-list; print every
    file's length, longest first, as information (``pytest -s``)."""
    lengths = {}
    for path, _ in package_modules().values():
        lengths[path.relative_to(ROOT).as_posix()] = len(path.read_text().splitlines())
    for rel, n in sorted(lengths.items(), key=lambda kv: -kv[1]):
        print(f'{n:6d} {rel}')
    too_long = [f'{rel} ({n} lines)' for rel, n in lengths.items()
                if n > MAX_LINES and rel not in LONG_FILE_ALLOWED
                and LONG_FILE_MARK not in module_docstring(ROOT / rel)]
    assert not too_long, f'longer than {MAX_LINES} lines without a reason: {too_long}'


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
