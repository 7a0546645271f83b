"""Smoke test of the whole ``bench`` command, its ROS part (``bench_ros``) in particular: it
runs, and its tables are complete and finite; and the cleanup every run shares.

No timing is asserted (not even whether a rate is sustained): the figures depend on the
machine and on what else runs on it. The quick run takes about 30-40 s.
"""

import json
import math
import re
import sys
import time
from contextlib import nullcontext

import pytest

from almega_fto_ros.bench import harness
from almega_fto_ros.bench import results as model
from almega_fto_ros.bench.common import BenchError
from almega_fto_ros.bench.processes import KEEP_LOGS, Proc, group_pids
from almega_fto_ros.cli import bench

FIGURES = ('window_s', 'steps', 'achieved_rate_hz', 'missed_ticks', 'machine_missed_ticks',
           'excess_missed_fraction', 'overruns', 'machine_overruns', 'cpu_s', 'cores',
           'cpu_per_step_ms', 'other_load_cores')


def finite(value) -> bool:
    """Return whether ``value`` is a finite int or float (not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value)


def test_quick_bench_ros_writes_complete_tables(tmp_path):
    """Check that ``bench_ros --quick`` writes bench_ros.md and bench_ros.json in which every
    run was measured: ours and the floor in both layouts at 250 Hz with exact message counts,
    the latency of the estimate and of the bare relay, one lockstep run; every figure finite,
    every Markdown table row holding finite numbers only, the machine named in the header;
    and the combined bench.md/bench.json carry a verdict for every ROS target."""
    assert bench.main(['--quick', '--out', str(tmp_path)]) == 0
    md, js = tmp_path / 'bench_ros.md', tmp_path / 'bench_ros.json'
    assert md.is_file() and js.is_file()
    results = json.loads(js.read_text())

    machine = results['machine']
    for key in ('cores', 'cpu', 'python', 'rclpy', 'numpy', 'pinocchio'):
        assert machine[key], key

    rows = results['realtime']
    assert sorted((r['config'], r['kind']) for r in rows if not r.get('superseded')) == \
        sorted((c, k) for c in ('processes', 'composed') for k in ('ours', 'floor'))
    for row in rows:
        assert row['rate_hz'] == 250.0
        for key in FIGURES:
            assert finite(row[key]), (row['config'], row['kind'], key, row.get('reason'))
        assert row['steps'] > 0 and row['cpu_per_step_ms'] > 0
        assert isinstance(row['lost'], int) and row['lost'] >= 0
        counts = row['counts']
        assert counts['states'] > 0 and counts['updates'] > 0, counts
        assert isinstance(row['passed'], bool)
    summary = results['realtime_summary']
    assert [s['config'] for s in summary] == ['processes', 'composed']
    for s in summary:
        assert finite(s['cpu_ratio']) and s['cpu_ratio'] > 0, s

    (latency,) = results['latency']
    assert latency['ok'], latency.get('reason')
    for path in ('estimate', 'relay', 'estimate_delivery', 'relay_delivery'):
        stats = latency[path]
        assert stats['count'] > 0, path
        assert all(finite(stats[k]) for k in ('p50_ms', 'p90_ms', 'p99_ms', 'max_ms')), path
    assert finite(latency['p99_ratio'])

    (lockstep,) = results['lockstep']
    assert lockstep['ok'], lockstep.get('reason')
    assert finite(lockstep['x_real_time']) and lockstep['x_real_time'] > 0
    assert finite(lockstep['steps_per_s']) and lockstep['steps'] == 1000

    text = md.read_text()
    assert machine['cpu'] in text and f"rclpy {machine['rclpy']}" in text
    (observer,) = results['observer']  # --quick: the observer alone at 1 kHz, its defaults
    assert observer['rate_hz'] == 1000.0 and observer['states_sent'] > 0
    assert 0 < observer['observer_cores'] < 2 and observer['per_output_hz'], observer
    table_rows = [line for line in text.splitlines() if line.startswith('| ')
                  and not line.startswith(('| configuration', '| layout', '| run |',
                                           '| rate [Hz]'))]
    live = results['live']  # --quick: 250 Hz with the live view, one client then none
    assert [r['phase'] for r in live] == ['1 client', 'no client']
    assert all(0 < r['live_cores'] < 2 for r in live), live
    assert live[0]['forwarded_per_s'] > 0 and live[1]['forwarded_per_s'] == 0, live
    startup, startup_summary = results['startup'], results['startup_summary']
    assert [r['run'] for r in startup] == ['realtime_record', 'lockstep_record'], startup
    for r in startup:   # --quick: one run of each; the bag holds every state from the first
        assert r['ok'] and 0 < r['children_to_first_s'] < r['launch_to_first_s'], r
        assert r['states_recorded'] >= r['states_expected'], r
    assert [s['runs'] for s in startup_summary] == [1, 1], startup_summary
    assert len(table_rows) == len(summary) + len(rows) + 2 + 1 + 1 + len(live) + \
        len(startup) + len(startup_summary)
    for line in table_rows:
        cells = [c.strip() for c in line.strip('|').split('|')]
        assert not any(re.search(r'\b(nan|inf)\b', c) for c in cells), line
        numbers = [c for c in cells if re.fullmatch(r'-?\d+(\.\d+)?', c)]
        assert numbers, line
        assert all(math.isfinite(float(c)) for c in numbers), line

    doc = json.loads((tmp_path / 'bench.json').read_text())
    assert doc['ros'] == results
    ros_rows = [r for r in doc['targets'] if r['measure'].startswith(('ROS', 'latency'))]
    # CPU and rate per configuration, 1 kHz for the 3-process one, one latency row.
    assert len(ros_rows) == 2 * len(summary) + 1 + 1, ros_rows
    for row in ros_rows:
        assert row['measured'] and row['met'] in (True, False, None), row
        if row['measure'].startswith('ROS CPU'):   # both sides always run at the 250 Hz
            assert isinstance(row['met'], bool), row
        if row['measure'].startswith('ROS sustained rate'):
            assert ' Hz vs ' in row['measured'], row
    (alone,) = [r for r in doc['targets'] if r['measure'].startswith('observer alone')]
    assert isinstance(alone['met'], bool) and 'core' in alone['measured'], alone
    # the simulator's rate over the live run: a target row with its verdict
    (sim_rate,) = [r for r in doc['targets'] if r['measure'].startswith('simulator rate')]
    assert sim_rate['measured'] == f"{live[0]['sim_wall_rate_hz']:.1f} Hz", sim_rate
    assert sim_rate['met'] == (live[0]['sim_wall_rate_hz']
                               >= model.TARGET_LIVE_RATE_FRACTION * 250.0), sim_rate
    starts = [r for r in doc['targets'] if r['measure'].startswith('start-up')]
    assert len(starts) == 2 and all(isinstance(r['met'], bool) for r in starts), starts
    combined = (tmp_path / 'bench.md').read_text()
    assert '## Targets' in combined and '### Latency' in combined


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
