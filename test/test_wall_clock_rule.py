"""No test bounds a wall-clock time (speed belongs in the benchmarks, bench/) unless it is
marked ``@pytest.mark.deadline('<the requirement>')``: a stated deadline of the system, such as
the 3 s stop after SIGINT (:func:`wall_clock_bounds`). A bound is an ``assert``, an ``if`` that
fails the test (``pytest.fail``, ``raise``) or ``np.testing.assert_array_less`` on wall-clock
data: a difference with a clock read (``time.monotonic() - t0``, two reads kept and subtracted
later, the clocks under any import name: ``from time import perf_counter as pc``), a name or
attribute assigned from one, or a log's wall-clock field. The file's own synthetic cases check
each form.
"""

import ast
from pathlib import Path
from typing import Dict, FrozenSet, List, Set, Tuple

ROOT = Path(__file__).resolve().parents[1]


#: The clocks whose differences are wall-clock durations.
CLOCKS = {'perf_counter', 'perf_counter_ns', 'monotonic', 'monotonic_ns', 'time', 'time_ns'}
#: Log fields that report a wall-clock rate or duration (a name assigned from an expression
#: that mentions one is wall-clock data).
WALL_CLOCK_FIELDS = ('wall_rate_hz',)
#: Calls that assert an order between their arguments (numpy's and unittest's).
ORDER_ASSERTS = {'assert_array_less', 'assertLess', 'assertLessEqual', 'assertGreater',
                 'assertGreaterEqual'}
#: The marker that states a deadline requirement, and the test files the rule reads.
DEADLINE_MARK = 'deadline'
TEST_DIR = ROOT / 'test'
#: A file's names for the clocks: (clock functions called bare, names of the time module).
Clocks = Tuple[FrozenSet[str], FrozenSet[str]]


def clock_names(tree: ast.AST) -> Clocks:
    """Return the names a file calls the clocks by: ``perf_counter()`` and the other bare
    clocks, ``from time import perf_counter as pc`` (``pc()``), and ``time.<clock>()`` with
    ``import time`` or ``import time as t`` (``t.monotonic()``)."""
    funcs, modules = set(CLOCKS - {'time'}), {'time'}
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom) and n.module == 'time':
            funcs |= {a.asname or a.name for a in n.names if a.name in CLOCKS}
        elif isinstance(n, ast.Import):
            modules |= {a.asname for a in n.names if a.name == 'time' and a.asname}
    return frozenset(funcs), frozenset(modules)


def _is_clock_call(node: ast.AST, clocks: Clocks) -> bool:
    """Return whether ``node`` calls a clock of :data:`CLOCKS` by one of ``clocks``' names."""
    if not isinstance(node, ast.Call):
        return False
    f, (funcs, modules) = node.func, clocks
    if isinstance(f, ast.Attribute):
        return f.attr in CLOCKS and isinstance(f.value, ast.Name) and f.value.id in modules
    return isinstance(f, ast.Name) and f.id in funcs


_ARITH_CALLS = {'float', 'int', 'round', 'abs', 'min', 'max'}
Leaf = Tuple[str, str]  # ('name', local name) or ('attr', attribute name)


def _leaves(node: ast.AST) -> Set[Leaf]:
    """Return the names and attribute names an arithmetic expression is made of: through
    operators, float/int/round/abs/min/max and method calls (``match.group(1)``), not into
    subscripts or other calls."""
    if isinstance(node, ast.Name):
        return {('name', node.id)}
    if isinstance(node, ast.Attribute):
        return {('attr', node.attr)}
    if isinstance(node, ast.BinOp):
        return _leaves(node.left) | _leaves(node.right)
    if isinstance(node, ast.UnaryOp):
        return _leaves(node.operand)
    if isinstance(node, ast.Call):
        if isinstance(node.func, ast.Name) and node.func.id in _ARITH_CALLS:
            return set().union(*(_leaves(a) for a in node.args))
        if isinstance(node.func, ast.Attribute):
            return _leaves(node.func.value)
    return set()


def _wall_field(node: ast.AST) -> bool:
    """Return whether ``node`` is a call given a string that names a log field of
    :data:`WALL_CLOCK_FIELDS` (``re.search(r'wall_rate_hz=...', log)``)."""
    return isinstance(node, ast.Call) and any(
        isinstance(a, ast.Constant) and isinstance(a.value, str)
        and any(field in a.value for field in WALL_CLOCK_FIELDS) for a in node.args)


class _Taint:
    """Which identifiers hold wall-clock data: local names per function, attribute names
    across every file (a fixture's ``Reported(..., seconds)`` is its test's
    ``reported.seconds``, ``result.stop_seconds = <delta>`` in a helper is the test's).

    A clock read kept for later (``t0 = time.perf_counter()``, ``end = monotonic() + 30``,
    ``self.t0 = pc()``) is an instant; a difference with a clock read or an instant on either
    side (``t1 - t0``) is wall-clock data. Comparing instants (a wait's ``monotonic() < end``)
    is not a duration."""

    def __init__(self, trees: Dict[str, ast.AST]) -> None:
        self.attrs: Set[str] = set()
        self.instant_attrs: Set[str] = set()
        self.local: Dict[ast.AST, Set[str]] = {}
        self.instants: Dict[ast.AST, Set[str]] = {}
        self.clocks: Dict[ast.AST, Clocks] = {}
        scopes = []
        for tree in trees.values():
            clocks = clock_names(tree)
            for n in [tree] + [n for n in ast.walk(tree)
                               if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]:
                self.clocks[n] = clocks
                scopes.append(n)
        while True:
            before = self._size()
            for scope in scopes:
                self._scope(scope)
            if self._size() == before:
                return

    def _size(self) -> Tuple[int, ...]:
        return (len(self.attrs), len(self.instant_attrs),
                sum(map(len, self.local.values())), sum(map(len, self.instants.values())))

    def _instant(self, node: ast.AST, scope: ast.AST) -> bool:
        """Return whether ``node`` reads a clock or mentions an instant (and is no
        difference of them)."""
        names = self.instants.get(scope, set())
        return any(_is_clock_call(n, self.clocks[scope]) for n in ast.walk(node)) or any(
            kind == 'name' and v in names or kind == 'attr' and v in self.instant_attrs
            for kind, v in _leaves(node))

    def _delta(self, node: ast.AST, scope: ast.AST) -> bool:
        """Return whether ``node`` contains a difference with a clock read or an instant."""
        return any(isinstance(n, ast.BinOp) and isinstance(n.op, ast.Sub)
                   and (self._instant(n.left, scope) or self._instant(n.right, scope))
                   for n in ast.walk(node))

    def wall(self, node: ast.AST, scope: ast.AST) -> bool:
        """Return whether ``node``, in ``scope``, is wall-clock data."""
        if self._delta(node, scope) or _wall_field(node):
            return True
        names = self.local.get(scope, set())
        return any(kind == 'name' and v in names or kind == 'attr' and v in self.attrs
                   for kind, v in _leaves(node))

    def _scope(self, scope: ast.AST) -> None:
        names = self.local.setdefault(scope, set())
        instants = self.instants.setdefault(scope, set())
        body = [n for n in ast.walk(scope)] if not isinstance(scope, ast.Module) else [
            n for stmt in scope.body if not isinstance(
                stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            for n in ast.walk(stmt)]
        for n in body:
            if isinstance(n, (ast.Assign, ast.AnnAssign)) and n.value is not None:
                targets = n.targets if isinstance(n, ast.Assign) else [n.target]
                wall = self.wall(n.value, scope)
                instant = not wall and self._instant(n.value, scope)
                for t in targets if wall or instant else []:
                    if isinstance(t, ast.Name):
                        (names if wall else instants).add(t.id)
                    elif isinstance(t, ast.Attribute):
                        (self.attrs if wall else self.instant_attrs).add(t.attr)
            elif isinstance(n, ast.Call):
                self.attrs |= {k.arg for k in n.keywords
                               if k.arg and self.wall(k.value, scope)}
                self.attrs |= {a.id for a in n.args
                               if isinstance(a, ast.Name) and a.id in names}


def _deadline_marked(func: ast.AST) -> bool:
    """Return whether ``func`` carries ``@pytest.mark.deadline('<a reason>')``."""
    for d in getattr(func, 'decorator_list', []):
        if (isinstance(d, ast.Call) and isinstance(d.func, ast.Attribute)
                and d.func.attr == DEADLINE_MARK and d.args
                and isinstance(d.args[0], ast.Constant) and str(d.args[0].value).strip()):
            return True
    return False


def _fails(body: List[ast.AST]) -> bool:
    """Return whether statements ``body`` fail the test: ``pytest.fail(...)``, ``fail(...)``
    or a ``raise``."""
    return any(isinstance(n, ast.Raise) or isinstance(n, ast.Call) and (
        isinstance(n.func, ast.Attribute) and n.func.attr == 'fail'
        or isinstance(n.func, ast.Name) and n.func.id == 'fail')
        for stmt in body for n in ast.walk(stmt))


def _bounds(func: ast.AST, inner: Set[int]) -> List[Tuple[ast.AST, List[ast.AST]]]:
    """Return ``(statement, the expressions it bounds)`` for each bound that ``func`` asserts
    itself (not in its nested functions): an ``assert`` or an ``if`` that fails the test
    (:func:`_fails`) with an ordered comparison (its sides), and a call of
    :data:`ORDER_ASSERTS` (its arguments and everything in them)."""
    found = []
    for node in ast.walk(func):
        if id(node) in inner:
            continue
        test = node.test if isinstance(node, ast.Assert) or isinstance(node, ast.If) and (
            _fails(node.body) or _fails(node.orelse)) else None
        if test is not None:
            sides = [side for cmp in ast.walk(test) if isinstance(cmp, ast.Compare)
                     and any(isinstance(op, (ast.Lt, ast.LtE, ast.Gt, ast.GtE))
                             for op in cmp.ops)
                     for side in [cmp.left] + list(cmp.comparators)]
            found.append((node, sides))
        elif isinstance(node, ast.Call) and (
                isinstance(node.func, ast.Attribute) and node.func.attr in ORDER_ASSERTS
                or isinstance(node.func, ast.Name) and node.func.id in ORDER_ASSERTS):
            found.append((node, [sub for a in node.args for sub in ast.walk(a)]))
    return found


def wall_clock_bounds(sources: Dict[str, str]) -> List[str]:
    """Return ``'<file>:<line> <function>'`` for each bound on wall-clock data
    (:class:`_Taint`; the forms of :func:`_bounds`) outside a top-level function or class
    marked with :data:`DEADLINE_MARK`. ``sources``: file name -> Python source."""
    trees = {name: ast.parse(text, name) for name, text in sources.items()}
    taint = _Taint(trees)
    found = []
    for name, tree in trees.items():
        for top in tree.body:
            if _deadline_marked(top) or not isinstance(
                    top, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                continue
            funcs = [f for f in ast.walk(top)
                     if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))]
            for func in funcs:
                inner = {id(n) for f in ast.walk(func) if f is not func and isinstance(
                    f, (ast.FunctionDef, ast.AsyncFunctionDef)) for n in ast.walk(f)}
                for node, sides in _bounds(func, inner):
                    if any(taint.wall(side, func) for side in sides):
                        found.append(f'{name}:{node.lineno} {func.name}')
    return found


def test_no_wall_clock_bound_in_a_test_without_a_stated_deadline():
    """Check that no test asserts a bound on a wall-clock duration or rate unless it is
    marked as a stated deadline requirement (``@pytest.mark.deadline('...')``): a timed
    assertion fails on a busy machine and belongs in a benchmark row."""
    sources = {p.name: p.read_text() for p in sorted(TEST_DIR.rglob('*.py'))}
    assert len(sources) > 30, sorted(sources)
    assert wall_clock_bounds(sources) == []


def test_the_wall_clock_rule_finds_timed_assertions():
    """Check the rule on small sources: a perf_counter delta, a fixture's timed field, a
    propagated rate, a log's wall rate, two clock reads subtracted later, aliased clocks and
    bounds in ``pytest.fail``/``raise``/``np.testing.assert_array_less`` are found; a wait's
    timeout, a marked deadline and a simulated duration are not."""
    timed = {'a.py': (
        'import time\n'
        'def test_a():\n'
        '    t0 = time.perf_counter()\n'
        '    seconds = time.perf_counter() - t0\n'
        '    assert seconds < 5.0\n'
        'def fixture():\n'
        '    begin = time.monotonic()\n'
        '    return Reported(took=time.monotonic() - begin)\n'
        'def test_b(reported, n):\n'
        '    rate = n / reported.took\n'
        '    assert rate > 100\n'
        'def test_c(text):\n'
        "    sim = re.search(r'wall_rate_hz=([\\d.]+)', text)\n"
        '    assert float(sim.group(1)) > 200\n')}
    assert [f.split()[1] for f in wall_clock_bounds(timed)] == ['test_a', 'test_b', 'test_c']
    later = {'c.py': (  # two clock reads kept and subtracted later, by the bound or before it
        'import time\n'
        'def test_d(work):\n'
        '    t0 = time.perf_counter()\n'
        '    work()\n'
        '    t1 = time.perf_counter()\n'
        '    assert t1 - t0 < 5.0\n'
        'class TestE:\n'
        '    def test_e(self, work):\n'
        '        self.begin = time.monotonic()\n'
        '        work()\n'
        '        self.end = time.monotonic()\n'
        '        took = self.end - self.begin\n'
        '        assert took <= 2\n')}
    assert [f.split()[1] for f in wall_clock_bounds(later)] == ['test_d', 'test_e']
    aliased = {'d.py': (  # the clocks under other names
        'from time import perf_counter as pc, monotonic\n'
        'import time as clock\n'
        'def test_f(work):\n'
        '    t0 = pc()\n'
        '    work()\n'
        '    assert pc() - t0 < 1.0\n'
        'def test_g(work):\n'
        '    t0 = clock.monotonic()\n'
        '    work()\n'
        '    assert clock.monotonic() - t0 < 1.0\n'
        'def test_h(work):\n'
        '    t0 = monotonic()\n'
        '    work()\n'
        '    assert monotonic() - t0 < 1.0\n')}
    assert [f.split()[1] for f in wall_clock_bounds(aliased)] == ['test_f', 'test_g', 'test_h']
    other_forms = {'e.py': (  # bounds that are no assert statement
        'import time\n'
        'import numpy as np\n'
        'import pytest\n'
        'def test_i(work):\n'
        '    t0 = time.monotonic()\n'
        '    work()\n'
        '    if time.monotonic() - t0 > 3.0:\n'
        "        pytest.fail('too slow')\n"
        'def test_j(steps):\n'
        '    t0 = time.perf_counter()\n'
        '    durations = [step() for step in steps]\n'
        '    took = time.perf_counter() - t0\n'
        '    np.testing.assert_array_less(np.array([took]), 0.5)\n'
        'def test_k(work):\n'
        '    t0 = time.monotonic()\n'
        '    work()\n'
        '    elapsed = time.monotonic() - t0\n'
        '    if elapsed >= 3.0:\n'
        "        raise AssertionError(f'{elapsed} s')\n")}
    assert [f.split()[1] for f in wall_clock_bounds(other_forms)] == [
        'test_i', 'test_j', 'test_k']
    fine = {'b.py': (
        'import time\n'
        'import pytest\n'
        'def test_wait(done):\n'
        '    end = time.monotonic() + 30\n'
        '    while not done():\n'
        '        assert time.monotonic() < end\n'
        "@pytest.mark.deadline('the 3 s stop')\n"
        'def test_stop():\n'
        '    t0 = time.monotonic()\n'
        '    elapsed = time.monotonic() - t0\n'
        '    assert elapsed < 3.0\n'
        'def test_sim(run):\n'
        '    duration = run.t[-1] - run.t[0]\n'
        '    assert duration > 9.9\n'
        'def test_wait_later(done):\n'  # instants compared, not subtracted: a wait
        '    t0 = time.monotonic()\n'
        '    end = t0 + 30\n'
        '    while not done():\n'
        '        if time.monotonic() > end:\n'
        "            pytest.fail('not done in 30 s')\n"
        'def test_sim_less(run):\n'
        '    np.testing.assert_array_less(run.t[1:] - run.t[:-1], 0.002)\n')}
    assert wall_clock_bounds(fine) == []
