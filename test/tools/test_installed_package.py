"""The package installed outside the checkout has every file its tools read (issue 36).

The tracked sources are copied to a temporary directory and installed from there with
``pip install --no-deps --target`` (the wheel pip builds, with its data files; built without
the compiled kernel, ``ALMEGA_FTO_NO_KERNEL=1``, to keep the test short, and the extension the
set-up built copied into it: the bench then runs what a user's install runs, 17 s of CPU less
than the Python reference's 70 s; measured 2026-12-25). The commands then
run from another directory, with ``ALMEGA_FTO_SHARE`` unset and no ``PYTHONPATH`` or other
variable naming the checkout. The development environment's editable install of the checkout
is switched off in those processes (a ``sitecustomize`` that drops its import hook): without
that, a module the installed copy lacks (the kernel's extension) would quietly come from the
checkout. ``almega-fto bench --quick`` reads the Panda scenario it records, the URDFs and the
scenarios through :mod:`almega_fto_ros.resources`; its ROS part starts nodes, hence the mark.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench_tables import check_quick_bench

ROOT = Path(__file__).resolve().parents[2]
#: The compiled kernel's folder in the package.
KERNEL = Path('almega_fto_ros', 'core', 'estimation', 'kernel')
#: What setup.py installs from (the tracked files of these, as a release would have them).
SOURCES = ['setup.py', 'setup.cfg', 'package.xml', 'resource', 'almega_fto_ros', 'urdf',
           'config']
#: Drops the editable install's import hook (setuptools' ``__editable__`` finder).
NO_EDITABLE = ('import sys\n'
               "sys.meta_path[:] = [f for f in sys.meta_path\n"
               "                    if not getattr(f, '__module__', '').startswith("
               "'__editable__')]\n")
#: Imports every module of the installed package; prints where each came from and the share.
PROBE = ('import importlib, json, pkgutil, almega_fto_ros\n'
         'from almega_fto_ros.resources import share_dir\n'
         'files = {}\n'
         'for m in pkgutil.walk_packages(almega_fto_ros.__path__, "almega_fto_ros."):\n'
         '    if m.name.endswith("__main__"):\n'
         '        continue\n'
         '    files[m.name] = getattr(importlib.import_module(m.name), "__file__", None)\n'
         'print(json.dumps({"share": str(share_dir()), "files": files}))\n')


def _install(tmp: Path) -> Path:
    """Install the tracked sources into ``tmp/site``; return it."""
    names = subprocess.run(['git', 'ls-files', '-z', *SOURCES], cwd=ROOT, check=True,
                           capture_output=True, timeout=60).stdout.decode().split('\0')
    src = tmp / 'src'
    for name in filter(None, names):
        target = src / name
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes((ROOT / name).read_bytes())
    env = {**os.environ, 'ALMEGA_FTO_NO_KERNEL': '1'}
    subprocess.run([sys.executable, '-m', 'pip', 'install', '--quiet', '--no-deps',
                    '--no-build-isolation', '--target', str(tmp / 'site'), str(src)],
                   cwd=tmp, env=env, check=True, capture_output=True, timeout=600)
    for built in (ROOT / KERNEL).glob('_kernel*.so'):
        shutil.copyfile(built, tmp / 'site' / KERNEL / built.name)
    return tmp / 'site'


def _outside_env(site: Path, hooks: Path) -> dict:
    """Return the environment of a user of the installed copy: no entry of a variable names
    the checkout (its interpreter's environment, ``sys.prefix``, apart: the dependencies)."""
    def foreign(entry: str) -> bool:
        return entry.startswith(str(ROOT)) and not entry.startswith(sys.prefix)
    env = {}
    for key, value in os.environ.items():
        if key in ('ALMEGA_FTO_SHARE', 'PYTHONPATH'):
            continue
        entries = value.split(os.pathsep)
        if any(foreign(e) for e in entries):
            value = os.pathsep.join(e for e in entries if not foreign(e))
        env[key] = value
    env['PYTHONPATH'] = os.pathsep.join([str(site), str(hooks)])
    return env


@pytest.mark.ros
def test_bench_quick_runs_from_a_package_installed_outside_the_checkout(tmp_path):
    """``almega-fto bench --quick`` of the installed copy exits 0 with every table complete
    and finite (:func:`bench_tables.check_quick_bench`: the one quick bench run of the suite),
    the 7-axis replay and tune rows included; every module and the share directory it uses
    are the installed ones."""
    site = _install(tmp_path)
    assert (site / 'share' / 'almega_fto_ros' / 'config' / 'scenarios' / 'panda_real.yaml'
            ).is_file()
    hooks = tmp_path / 'hooks'
    hooks.mkdir()
    (hooks / 'sitecustomize.py').write_text(NO_EDITABLE)
    env = _outside_env(site, hooks)
    work = tmp_path / 'elsewhere'
    work.mkdir()
    probe = subprocess.run([sys.executable, '-c', PROBE], cwd=work, env=env,
                           capture_output=True, text=True, timeout=300)
    assert probe.returncode == 0, probe.stderr[-3000:]
    seen = json.loads(probe.stdout.strip().splitlines()[-1])
    assert seen['share'] == str(site / 'share' / 'almega_fto_ros')
    assert len(seen['files']) > 100
    stray = {m: f for m, f in seen['files'].items() if f and not f.startswith(str(site))}
    assert not stray, f'modules not from the installed copy: {stray}'
    if any((ROOT / KERNEL).glob('_kernel*.so')):     # the copied extension is the one used
        assert 'almega_fto_ros.core.estimation.kernel._kernel' in seen['files'], seen['files']

    out = tmp_path / 'bench'
    proc = subprocess.run([str(site / 'bin' / 'almega-fto'), 'bench', '--quick', '--out',
                           str(out)], cwd=work, env=env, capture_output=True, text=True,
                          timeout=1200)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads((out / 'bench.json').read_text())
    tools = [row['tool'] for row in results['offline']['tools']]
    assert any(t.startswith('replay fto_momentum') and '7-axis' in t for t in tools), tools
    assert any(t.startswith('tune') for t in tools), tools
    assert (out / 'bench.md').is_file() and (out / 'bench_ros.json').is_file()
    check_quick_bench(out)
