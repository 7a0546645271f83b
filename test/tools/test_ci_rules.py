"""The suite's own CI rule (test/conftest.py): under ``CI=true`` a skip is a failure, a test's
skip and a module's (``pytest.importorskip``) alike; elsewhere a skip stays a skip."""

import os
import subprocess
import sys

import pytest

from rostest import ROOT

SKIPS = {
    'test_skips.py': ('import pytest\n\n\ndef test_needs_root():\n'
                      "    pytest.skip('creating network namespaces needs root')\n\n\n"
                      'def test_runs():\n    pass\n'),
    'test_module_skip.py': ("import pytest\n\npytest.importorskip('no_such_module_here')\n\n\n"
                            'def test_never():\n    pass\n'),
}


def run_with_the_suite_rules(folder, ci: str) -> subprocess.CompletedProcess:
    """Run pytest on ``folder`` with test/conftest.py as a plugin and ``CI=ci``."""
    env = dict(os.environ, CI=ci, PYTHONPATH=os.pathsep.join(
        [str(ROOT / 'test'), str(ROOT), os.environ.get('PYTHONPATH', '')]))
    return subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
                           '-p', 'conftest', '--continue-on-collection-errors',
                           '--rootdir', str(folder), str(folder)],
                          env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('ci', ['true', ''])
def test_a_skip_fails_under_ci_true_only(tmp_path, ci):
    for name, text in SKIPS.items():
        (tmp_path / name).write_text(text)
    result = run_with_the_suite_rules(tmp_path, ci)
    out = result.stdout + result.stderr
    if ci:
        assert result.returncode != 0, out
        assert 'CI=true: this must run in CI, and it skipped' in out, out
        assert 'creating network namespaces needs root' in out, out
        assert "could not import 'no_such_module_here'" in out, out
    else:
        assert result.returncode == 0, out
        assert '1 passed, 2 skipped' in out, out
