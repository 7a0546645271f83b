"""The cleanup every ``bench`` run shares (its harness closed once, its process groups
stopped), for a run that ends normally, with a BenchError and with Ctrl-C. The quick bench
itself and its tables: ``test/tools/test_installed_package.py`` runs it from the installed
copy and checks it with ``bench_tables.check_quick_bench``.
"""

import sys
import time
from contextlib import nullcontext

import pytest

from almega_fto_ros.bench import harness
from almega_fto_ros.bench.common import BenchError
from almega_fto_ros.bench.processes import KEEP_LOGS, Proc, group_pids


class FakeHarness:
    """Stands for :class:`~almega_fto_ros.bench.harness.Harness` (no ROS): counts closes."""

    closed = 0

    def __init__(self, domain: int, sim_name: str, probe: bool = False,
                 priority: int = 0) -> None:
        self.domain, self.sim_name = domain, sim_name

    def close(self) -> None:
        FakeHarness.closed += 1


#: A process with a child in its process group: the child must be stopped with it.
PARENT = ('import subprocess, time; subprocess.Popen(["sleep", "60"]); '
          'print("started", flush=True); time.sleep(60)')


def running(pid: int) -> bool:
    """Return whether ``pid`` exists and is not a zombie."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def start_group(run: harness.Run) -> list:
    """Start PARENT into ``run.procs``; return the pids of its group once the child runs."""
    proc = Proc('parent', [sys.executable, '-c', PARENT], run.env, run.workdir / 'parent.log',
                container=False, under_test=False)
    run.procs.append(proc)
    deadline = time.monotonic() + 30.0
    while 'started' not in proc.text() or len(group_pids(proc.pid)) < 2:
        assert time.monotonic() < deadline, proc.text()
        time.sleep(0.05)
    return group_pids(proc.pid)


@pytest.mark.parametrize('ending', ['ok', 'bench_error', 'interrupt'])
def test_measured_run_cleans_up_once(tmp_path, monkeypatch, ending):
    """Check the one cleanup of every kind of run: however the body ends, every process of
    the run's group (a child included) is stopped, the harness is closed once and the
    working directory removed; a BenchError becomes a failed row (and the logs are kept), a
    KeyboardInterrupt goes on after the cleanup, a success keeps no logs."""
    monkeypatch.setattr(harness, 'Harness', FakeHarness)
    monkeypatch.setitem(KEEP_LOGS, 'dir', tmp_path)
    FakeHarness.closed = 0
    row: dict = {}
    with pytest.raises(KeyboardInterrupt) if ending == 'interrupt' else nullcontext():
        with harness.measured_run(row, 'test_bench_', 231, '/sim', ok_key='passed',
                                  keep_logs_as='the_run') as run:
            assert run.env['ROS_DOMAIN_ID'] == '231' and run.harness.sim_name == '/sim'
            pids = start_group(run)
            if ending == 'bench_error':
                raise BenchError('no final diagnostics')
            if ending == 'interrupt':
                raise KeyboardInterrupt
            row['passed'] = True
    assert FakeHarness.closed == 1
    assert not run.workdir.exists()
    deadline = time.monotonic() + 10.0
    while any(running(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(running(pid) for pid in pids), pids
    kept = tmp_path / 'logs' / 'the_run' / 'parent.log'
    if ending == 'ok':
        assert row == {'passed': True} and not kept.exists()
    else:
        assert 'started' in kept.read_text()
        assert row == ({'passed': False, 'reason': 'no final diagnostics'}
                       if ending == 'bench_error' else {})
