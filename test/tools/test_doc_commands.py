"""Every command of the package that README.md and docs/*.md show runs as written.

The shell blocks of those pages are read; each line that calls one of the package's commands
(a console script of setup.py, ``python -m almega_fto_ros...``, ``python <file>.py``, ``ros2 run
almega_fto_ros <exe>``, ``bash scripts/<x>.sh``) is checked in a fresh shell whose only set-up
is the activation line the README names (``source .venv/bin/activate``; no PYTHONPATH, no
ALMEGA_FTO_SHARE): the command must be found and ``--help`` must list every flag the line uses.
Node executables (``ros2 run``) are only looked up on PATH, since starting one starts a node.
"""

import functools
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path
from typing import List, NamedTuple, Optional

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / 'README.md'] + sorted((ROOT / 'docs').glob('*.md'))
ACTIVATE = Path(sys.prefix) / 'bin' / 'activate'
#: The activation line the README names, once, near the top.
ACTIVATION_LINE = 'source .venv/bin/activate'
_FENCE = re.compile(r'^```(\w*)\s*$')
_SHELLS = {'', 'bash', 'sh', 'shell', 'console'}
#: The tools' old command names (now verbs of almega-fto): a page that still shows one fails.
GENERIC = ('report', 'replay', 'tune', 'bench', 'simulate', 'compare', 'calibrate', 'excite',
           'identify', 'layout', 'foxglove_layout')


class DocCommand(NamedTuple):
    """One package command of a page: where it is, what to run for help, the flags it uses."""

    where: str
    line: str
    kind: str             # 'help', 'path' (an executable looked up), 'script' (bash scripts/)
    argv: List[str]       # the command without its arguments (a verb included)
    flags: List[str]


def console_scripts() -> List[str]:
    """Return the console-script names setup.py declares."""
    text = (ROOT / 'setup.py').read_text()
    return re.findall(r"['\"]([\w.-]+) = (?:\{PACKAGE\}|almega_fto_ros)\.", text)


def shell_lines(page: Path) -> List[tuple]:
    """Return ``(line number, command line)`` of the page's shell blocks, continuations joined."""
    out, block, pending, start = [], None, '', 0
    for number, raw in enumerate(page.read_text().splitlines(), 1):
        fence = _FENCE.match(raw.strip())
        if fence:
            block = (fence.group(1) in _SHELLS) if block is None else None
            continue
        if not block:
            continue
        line = raw.strip()
        if not pending:
            start = number
        if line.endswith('\\'):
            pending += line[:-1] + ' '
            continue
        out.append((start, pending + line))
        pending = ''
    return out


def _flags(args: List[str]) -> List[str]:
    """Return the long flags of ``args`` (up to ``--ros-args``), without their ``=value``."""
    flags = []
    for arg in args:
        if arg == '--ros-args':
            break
        if arg.startswith('--') and len(arg) > 2:
            flags.append(arg.split('=', 1)[0])
    return flags


def classify(where: str, line: str, scripts: List[str]) -> Optional[DocCommand]:
    """Return the package command of one shell line, or None if it calls none."""
    words = shlex.split(line, comments=True)
    while words and re.match(r'^[A-Za-z_]\w*=', words[0]):   # VAR=value prefixes
        words.pop(0)
    if not words or words[0] in ('export', 'cd', 'source'):
        return None
    head = words[0]
    if head in scripts:
        argv, rest = [head], words[1:]
        if rest and not rest[0].startswith('-') and head == 'almega-fto':
            argv, rest = [head, rest[0]], rest[1:]
        return DocCommand(where, line, 'help', argv, _flags(rest))
    if head == 'python' and len(words) > 2 and words[1] == '-m' \
            and words[2].startswith('almega_fto_ros'):
        return DocCommand(where, line, 'help', words[:3], _flags(words[3:]))
    if head == 'python' and len(words) > 1 and words[1].endswith('.py'):
        return DocCommand(where, line, 'help', words[:2], _flags(words[2:]))
    if head == 'ros2' and words[1:3] == ['run', 'almega_fto_ros']:
        return DocCommand(where, line, 'path', words[3:4], [])
    if head == 'bash' and len(words) > 1 and words[1].startswith('scripts/'):
        return DocCommand(where, line, 'script', words[1:2], _flags(words[2:]))
    return None


def doc_commands() -> List[DocCommand]:
    """Return every package command of README.md and docs/*.md."""
    scripts = console_scripts() + list(GENERIC)
    found = []
    for page in PAGES:
        for number, line in shell_lines(page):
            command = classify(f'{page.relative_to(ROOT)}:{number}', line, scripts)
            if command is not None:
                found.append(command)
    return found


@functools.lru_cache(maxsize=None)
def fresh_shell(command: str) -> subprocess.CompletedProcess:
    """Run ``command`` from the repository root in a clean bash after the activation line.

    Cached: the pages show some commands several times with different flags.
    """
    env = {'HOME': os.environ.get('HOME', '/tmp'), 'PATH': '/usr/local/bin:/usr/bin:/bin',
           'LANG': 'C.UTF-8', 'MPLBACKEND': 'Agg'}
    script = f'cd {shlex.quote(str(ROOT))} && source {shlex.quote(str(ACTIVATE))} && {command}'
    return subprocess.run(['bash', '--noprofile', '--norc', '-c', script], env=env,
                          capture_output=True, text=True, timeout=300)


def test_pages_have_commands_and_the_activation_line() -> None:
    """The pages show package commands, and the README names the activation line."""
    commands = doc_commands()
    assert len(commands) >= 10, [c.line for c in commands]
    assert ACTIVATION_LINE in (ROOT / 'README.md').read_text()


def test_classify_reads_flags_verbs_and_prefixes() -> None:
    """The line reader sees verbs, ``--flag=value``, env prefixes and stops at --ros-args."""
    scripts = ['almega-fto', 'fto_observer']
    cmd = classify('x', 'almega-fto replay b.mcap --from=70% --json  # note', scripts)
    assert cmd.argv == ['almega-fto', 'replay'] and cmd.flags == ['--from', '--json']
    cmd = classify('x', 'PYTHONPATH=. python -m almega_fto_ros.cli.simulate --plot d', scripts)
    assert cmd.argv == ['python', '-m', 'almega_fto_ros.cli.simulate']
    cmd = classify('x', 'ros2 run almega_fto_ros fto_observer --ros-args --params-file a',
                   scripts)
    assert cmd.kind == 'path' and cmd.argv == ['fto_observer'] and cmd.flags == []
    assert classify('x', 'ros2 topic echo /fto_observer/collision', scripts) is None
    assert classify('x', 'export ROS_DOMAIN_ID=42', scripts) is None


@pytest.mark.skipif(not ACTIVATE.is_file(), reason='the tests do not run in a venv')
@pytest.mark.parametrize('command', doc_commands(), ids=lambda c: c.where)
def test_doc_command_runs_as_written(command: DocCommand) -> None:
    """The command is found after the activation line alone and accepts the flags it shows."""
    if command.kind == 'script':
        path = ROOT / command.argv[0]
        assert path.is_file(), f'{command.where}: no file {command.argv[0]}'
        text = path.read_text()
        missing = [f for f in command.flags if f not in text]
        assert not missing, f'{command.where}: {command.argv[0]} has no {missing}'
        return
    if command.kind == 'path':
        result = fresh_shell(f'command -v {shlex.quote(command.argv[0])}')
        assert result.returncode == 0, f'{command.where}: {command.argv[0]} is not on PATH'
        return
    result = fresh_shell(shlex.join(command.argv + ['--help']))
    assert result.returncode == 0, (f'{command.where}: `{command.line}`: '
                                    f'{shlex.join(command.argv)} --help failed:\n'
                                    f'{result.stdout[-1500:]}{result.stderr[-1500:]}')
    missing = [f for f in command.flags if not re.search(re.escape(f) + r'\b', result.stdout)]
    assert not missing, f'{command.where}: `{command.line}`: no flag {missing} in its --help'


@pytest.mark.skipif(not ACTIVATE.is_file(), reason='the tests do not run in a venv')
def test_one_command_for_the_tools() -> None:
    """``almega-fto --help`` lists the verbs; no generic tool name is a console script."""
    from almega_fto_ros.cli.main import VERBS
    scripts = console_scripts()
    assert 'almega-fto' in scripts and not set(GENERIC) & set(scripts), scripts
    result = fresh_shell('almega-fto --help')
    assert result.returncode == 0, result.stderr
    for verb in ('simulate', 'replay', 'identify', 'calibrate', 'tune', 'excite', 'report',
                 'compare', 'bench', 'layout'):
        assert verb in VERBS and f'  {verb} ' in result.stdout, (verb, result.stdout)
    result = fresh_shell('almega-fto calibrate --help')
    assert result.returncode == 0 and '--percentile' in result.stdout, result.stderr
    result = fresh_shell('almega-fto nosuchverb')
    assert result.returncode == 2 and "unknown verb 'nosuchverb'" in result.stderr
