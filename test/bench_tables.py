"""The checks of a ``bench --quick`` run's tables (``bench.md``/``bench.json``,
``bench_ros.md``/``bench_ros.json``): every run measured, every figure finite, a verdict for
every ROS target. No timing is asserted (not even whether a rate is sustained): the figures
depend on the machine and on what else runs on it. ``test_installed_package`` runs the quick
bench from the installed copy (about 40 s) and checks it with :func:`check_quick_bench`."""

import json
import math
import re
from pathlib import Path

from almega_fto_ros.bench import results as model

FIGURES = ('window_s', 'steps', 'achieved_rate_hz', 'missed_ticks', 'machine_missed_ticks',
           'excess_missed_fraction', 'overruns', 'machine_overruns', 'cpu_s', 'cores',
           'cpu_per_step_ms', 'other_load_cores')


def finite(value) -> bool:
    """Return whether ``value`` is a finite int or float (not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value)


def check_quick_bench(out: Path) -> None:
    """Check that ``bench --quick --out OUT`` wrote bench_ros.md and bench_ros.json (its ROS
    part) in which every run was measured: ours and the floor in both layouts at 250 Hz with
    exact message counts, the latency of the estimate and of the bare relay, one lockstep
    run; every figure finite, every Markdown table row holding finite numbers only, the
    machine named in the header; and the combined bench.md/bench.json carry a verdict for
    every ROS target."""
    md, js = out / 'bench_ros.md', out / 'bench_ros.json'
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

    doc = json.loads((out / 'bench.json').read_text())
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
    combined = (out / 'bench.md').read_text()
    assert '## Targets' in combined and '### Latency' in combined
