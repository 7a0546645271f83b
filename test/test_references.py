"""Every reference in the repository's code, tests and docs resolves.

A newcomer has the repository and nothing else: what its text points at must be in it.
Checked in every tracked text file (code, tests, scripts, config, README.md, docs/*.md):

- a repository path (``test/core/test_kernel.py``, ``core/dynamics/friction.py``,
  ``docs/ROS.md``, ``config/scenarios/*.yaml``) names a file or folder that exists: relative
  to the repository, the package, the tests or the citing file's folder; with
  ``::test_name`` the test function exists in that file;
- a page named alone (``MATH.md``) is one of the repository's pages, from where it is cited;
- a section citation, ``README, "Title"`` or ``docs/X.md, "Title"`` (also ``see the README,
  "Title"``), names a heading of that page; in a page, ``see "Title"`` names a heading of
  the page itself;
- a Markdown link or image ``[text](target)`` resolves relative to the page;
- nothing cites what is outside the repository: the design notes, "the seed" (the paper is
  cited by its citation) or a machine path.

:func:`dangling` is the checker; the tests below run it on the repository and on planted
references, so that a checker that finds nothing cannot pass unnoticed.
"""

import re
import subprocess
from functools import lru_cache
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Set

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'almega_fto_ros'
#: Where a relative path may start besides the citing file's folder.
BASES = (ROOT, PACKAGE, ROOT / 'test')
#: Suffixes of the files read.
TEXT = {'.py', '.md', '.cpp', '.hpp', '.h', '.sh', '.yaml', '.yml', '.cfg', '.txt', '.xml',
        '.json', '.toml', ''}
#: Folders whose files are outputs, not the repository's (paths into them are not checked).
OUTPUTS = ('out/', 'build/', 'install/', 'log/', '.venv/', '/', '~', '$')
#: Paths inside other packages (a dependency's file, an example-robot-data URDF).
EXTERNAL = ('rclpy/', 'ur_description/', 'panda_description/', 'robots/')
#: A placeholder folder (``DIR/identified.yaml``, ``OUT/free.mcap``).
_PLACEHOLDER = re.compile(r'^[A-Z_]+/')
#: A folder segment that is a file name (``bench.md/bench.json`` names two files).
_FILE_SEGMENT = re.compile(r'\.' + r'(?:py|md|json|yaml|mcap|txt)/')
_EXT = r'(?:py|md|cpp|hpp|h|sh|yaml|yml|urdf|cfg|txt|xml|json|png|csv|mcap)'
#: A path with a folder: dirs/name.ext or dirs/ (letters, digits, _ - . * and folders).
_PATH = re.compile(r'(?<![\w./@:<{-])((?:[A-Za-z_][\w.*-]*/)+(?:[\w*-][\w.*-]*\.' + _EXT
                   + r'|[\w*-]+/)?)(?:::(\w+))?(?![\w/<{-])')
#: A page named without its folder (``ROS.md``).
_PAGE = re.compile(r'(?<![\w/.-])([A-Z][\w-]*\.md)\b')
_SECTION = re.compile(r'\b(README(?:\.md)?|docs/\w+\.md)(?:\'s)?,?\s+(?:section\s+)?'
                      r'"([^"\n]{2,80})"')
_SEE = re.compile(r'\bsee\s+"([^"\n]{2,80})"|"([^"\n]{2,80})"\s+(?:above|below)\b')
_QUOTED = re.compile(r'"([^"\n]{3,80})"')
#: A comment leader that a citation continues after, on the next line.
_LEADER = re.compile(r'^\s*(?:#+|//|\*|""\")?\s*')
_LINK = re.compile(r'!?\[[^\]\n]*\]\(([^)\s#]+)(?:#[^)]*)?\)')
_HEADING = re.compile(r'^#{1,6}\s+(.+?)\s*$', re.M)
#: What is outside the repository: the design notes, the seed paper by that name, machines.
_OUTSIDE = re.compile(r'/work/|/root/|/home/|\bthe seed\b|\bseed\'s\b|\bseed writes\b'
                      r'|design notes?\b|\b(?:ENVIRONMENT|INTERFACES|STYLE)\.md\b')


def tracked_files() -> List[Path]:
    """Return the repository's tracked text files (git's list; the tree without git)."""
    try:
        names = subprocess.run(['git', 'ls-files'], cwd=ROOT, capture_output=True, text=True,
                               check=True, timeout=60).stdout.split()
    except (OSError, subprocess.SubprocessError):
        names = [p.relative_to(ROOT).as_posix() for p in ROOT.rglob('*') if p.is_file()
                 and not any(part.startswith('.') or part in ('out', 'build')
                             for part in p.relative_to(ROOT).parts)]
    files = [ROOT / n for n in names]
    untracked_self = Path(__file__).resolve()
    if untracked_self not in files:
        files.append(untracked_self)
    return [f for f in files if f.suffix in TEXT and f.is_file() and f.name != 'LICENSE']


def headings(page: Path) -> Set[str]:
    """Return the heading titles of a Markdown page (markup and trailing colons stripped)."""
    text = re.sub(r'^```.*?^```', '', page.read_text(), flags=re.M | re.S)
    return {h.strip('`*').rstrip(':') for h in _HEADING.findall(text)}


def _page_of(name: str) -> Path:
    """Return the page a section citation names (``README`` is README.md)."""
    return ROOT / ('README.md' if name.startswith('README') else name)


def _exists(path: str, where: Path) -> Optional[Path]:
    """Return the first existing file or folder ``path`` names (globs allowed), or None."""
    for base in (where.parent,) + BASES:
        if '*' in path:
            hits = sorted(base.glob(path.rstrip('/')))
            if hits:
                return hits[0]
        elif (base / path).exists():
            return base / path
    return None


@lru_cache(maxsize=None)
def other_titles() -> frozenset:
    """Return every heading title of README.md and docs/*.md."""
    pages = [ROOT / 'README.md'] + sorted((ROOT / 'docs').glob('*.md'))
    return frozenset().union(*(headings(p) for p in pages if p.is_file()))


def tree_folders(text: str) -> Dict[int, str]:
    """Return ``{line number: folder}`` of the lines of a page's indented file trees (a
    4-space-indented block outside fences, each level 2 spaces deeper): the folder a line's
    names are relative to."""
    folders: Dict[int, str] = {}
    stack: List[tuple] = []
    fence = False
    for number, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith('```'):
            fence = not fence
            continue
        if fence or not line.startswith('    ') or not line.strip():
            continue
        indent = len(line) - len(line.lstrip())
        stack = [(i, d) for i, d in stack if i < indent]
        first = line.split()[0]
        if first.endswith('/'):
            stack.append((indent, first))
        folders[number] = ''.join(d for _, d in stack)
    return folders


def dangling(text: str, where: Path) -> List[str]:
    """Return the references of ``text`` (the content of ``where``) that do not resolve.

    Each is ``'LINE: what'``. See the module docstring for what counts as a reference.
    """
    problems = []
    own = headings(where) if where.suffix == '.md' and where.is_file() else set()
    if where.suffix == '.md':
        own |= {h.strip('`*').rstrip(':') for h in _HEADING.findall(text)}
    trees = tree_folders(text) if where.suffix == '.md' else {}
    lines = text.splitlines()
    for number, line in enumerate(lines, 1):
        for match in _OUTSIDE.finditer(line):
            problems.append(f'{number}: cites what is outside the repository: '
                            f'{match.group(0)!r}')
        for match in _PATH.finditer(line):
            path, test = match.group(1), match.group(2)
            if (path.startswith(OUTPUTS + EXTERNAL) or _PLACEHOLDER.match(path)
                    or _FILE_SEGMENT.search(path)
                    or '/' not in path.rstrip('/') and path.endswith('/')):
                continue
            found = _exists(path, where) or (_exists(trees[number] + path, where)
                                             if number in trees else None)
            if found is None:
                problems.append(f'{number}: no file {path}')
            elif test and found.is_file() and not re.search(
                    rf'^\s*(?:async\s+)?def {test}\b', found.read_text(), re.M):
                problems.append(f'{number}: {path} has no test {test}')
        for match in _PAGE.finditer(line):
            if _exists(match.group(1), where) is None:
                problems.append(f'{number}: no page {match.group(1)} (cite docs/... or '
                                'README.md)')
        joined = line + ' ' + _LEADER.sub('', lines[number]) if number < len(lines) else line
        for match in _SECTION.finditer(joined):
            if match.start() >= len(line):
                continue  # the next line's own citation
            page, title = _page_of(match.group(1)), match.group(2)
            if not page.is_file():
                problems.append(f'{number}: no page {match.group(1)}')
            elif title not in headings(page):
                problems.append(f'{number}: {match.group(1)} has no section "{title}"')
        previous = _LEADER.sub('', lines[number - 2]) + ' ' if number > 1 else ''
        for match in _QUOTED.finditer(line):
            title = match.group(1)
            if title not in other_titles() or title in own:
                continue
            before = (previous + line[:match.start()])[-80:]
            cited = [m.group(1) for m in re.finditer(r'\b(README(?:\.md)?|docs/\w+\.md)', before)]
            if not cited and not re.search(r'\bissue\s*$', before):
                problems.append(f'{number}: "{title}" is a section of another page: '
                                'cite it as docs/X.md, "Title" or README, "Title"')
        if where.suffix == '.md':
            for match in _SEE.finditer(line):
                title = match.group(1) or match.group(2)
                if _SECTION.search(line[max(0, match.start() - 60):match.end()]):
                    continue
                if title not in own:
                    problems.append(f'{number}: this page has no section "{title}"')
            for match in _LINK.finditer(line):
                target = match.group(1)
                if '://' not in target and not (where.parent / target).exists():
                    problems.append(f'{number}: link target {target} does not exist '
                                    f'(relative to {where.parent.relative_to(ROOT)}/)')
    return problems


def repository_problems(files: Iterable[Path]) -> Dict[str, List[str]]:
    """Return ``{file: [problem, ...]}`` of every file with a dangling reference (this file's
    planted references apart)."""
    out = {}
    for path in files:
        if path == Path(__file__).resolve():
            continue
        found = dangling(path.read_text(errors='replace'), path)
        if found:
            out[path.relative_to(ROOT).as_posix()] = found
    return out


def test_every_reference_resolves():
    """No file of the repository points at a path, page or section it does not have."""
    files = tracked_files()
    assert len(files) > 100 and ROOT / 'README.md' in files
    problems = repository_problems(files)
    report = '\n'.join(f'{f}:{p}' for f, ps in sorted(problems.items()) for p in ps)
    assert not problems, f'dangling references:\n{report}'


def test_the_checker_finds_planted_references(tmp_path):
    """Each kind of dangling reference is found, and the resolving ones pass."""
    where = PACKAGE / 'core' / 'planted.py'
    cases = {
        'see test/core/test_missing.py': 'no file test/core/test_missing.py',
        'the kernel (test/test_kernel.py)': 'no file test/test_kernel.py',
        'as core/dynamics/friction_x.py says': 'no file core/dynamics/friction_x.py',
        'test/core/test_kernel.py::test_not_there': 'has no test test_not_there',
        'the scheme (MATH.md)': 'no page MATH.md',
        '(README, "No Such Section")': 'README has no section "No Such Section"',
        '(docs/ROS.md, "Nowhere")': 'docs/ROS.md has no section "Nowhere"',
        'see docs/NOPE.md': 'no file docs/NOPE.md',
        "the seed's eq. (5)": 'outside the repository',
        'as INTERFACES.md says': 'outside the repository',
        'read /work/shared/x.txt': 'outside the repository',
        'built in /home/me/almega': 'outside the repository',
    }
    for text, expected in cases.items():
        found = dangling(text, where)
        assert any(expected in p for p in found), (text, found)
    page = ROOT / 'docs' / 'planted.md'
    assert any('no section "Elsewhere"' in p
               for p in dangling('# Here\n\nsee "Elsewhere".\n', page))
    assert any('link target' in p for p in dangling('![x](docs/live_view.png)\n', page))
    fine = ('test/core/test_kernel.py, core/dynamics/friction.py, docs/ROS.md, '
            'config/scenarios/*.yaml, (docs/ROS.md, "Rates and CPU"), (README, "Speed"), '
            'out/run.mcap, docs/MATH.md')
    assert dangling(fine, where) == []
    assert dangling('# Here\n\nsee "Here"; ![x](live_view.png)\n', page) == []
