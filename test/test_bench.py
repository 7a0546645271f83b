"""Smoke test of the ``bench`` command: it runs, and its tables are complete and finite.

No timing is asserted: the figures depend on the machine and its load.
"""

import json
import math
import re

from almega_fto_ros.cli import bench


def test_quick_bench_writes_complete_tables(tmp_path):
    """Check that ``bench --quick --skip-ros`` writes bench.md and bench.json, every row finite.

    Every observer variant appears on both models next to that model's floor, both
    closed-loop runs are there, each figure is a finite positive number, the header names
    the machine, and the targets table has a verdict for each momentum-FTO row and each
    closed-loop run. (The quick offline run takes about a second; nothing about time is
    asserted. ``test_bench_ros`` runs the whole command, the ROS part included.)
    """
    assert bench.main(['--quick', '--skip-ros', '--out', str(tmp_path)]) == 0
    md, js = tmp_path / 'bench.md', tmp_path / 'bench.json'
    assert md.is_file() and js.is_file()
    doc = json.loads(js.read_text())
    assert doc['ros'] is None
    results = doc['offline']

    machine = results['machine']
    for key in ('cores', 'cpu', 'python', 'numpy', 'pinocchio'):
        assert machine[key], key
    labels = [label for label, _, _ in bench.VARIANTS]
    models = list(bench.MODELS.values())
    assert [f['model'] for f in results['floor']] == models
    assert sorted((r['model'], r['observer']) for r in results['observers']) == \
        sorted((m, label) for m in models for label in labels)
    assert len(results['components']) == 2 * len(models)
    assert [r['run'] for r in results['closed_loop']] == [c[0] for c in bench.CLOSED_LOOP]

    def positive(row, keys):
        for key in keys:
            assert isinstance(row[key], float) and math.isfinite(row[key]) and row[key] > 0, \
                (row, key)

    for row in results['floor'] + results['components']:
        positive(row, ('median_us', 'p99_us'))
    for row in results['observers']:
        positive(row, ('median_us', 'p99_us', 'floor_median_us', 'ratio_to_floor'))
    for row in results['closed_loop']:
        positive(row, ('sim_s', 'wall_s', 'x_real_time', 'rate_hz'))

    momentum = [r for r in results['observers'] if r['observer'].startswith('fto_momentum')]
    targets = doc['targets']
    assert len(targets) == len(momentum) + len(bench.CLOSED_LOOP)
    for row, obs in zip(targets, momentum):
        assert row['met'] == (obs['ratio_to_floor'] <= bench.TARGET_UPDATE_RATIO), row
        assert f"{obs['ratio_to_floor']:.1f} x" in row['measured'], row
    for row, run in zip(targets[len(momentum):], results['closed_loop']):
        assert row['met'] == (run['x_real_time'] >= bench.TARGET_X_REAL_TIME), row

    text = md.read_text()
    assert machine['cpu'] in text and f"numpy {machine['numpy']}" in text
    assert text.count('| momentum FTO update()') == len(momentum)
    rows = [line for line in text.splitlines() if line.startswith('| ')
            and not line.startswith(('| model', '| run', '| measure', '| momentum', '| offline'))]
    expected = len(models) * (1 + len(labels)) + 2 * len(models) + len(bench.CLOSED_LOOP)
    assert len(rows) == expected
    for line in rows:
        cells = [c.strip() for c in line.strip('|').split('|')]
        numbers = [c for c in cells if re.fullmatch(r'-?\d+(\.\d+)?', c)]
        assert numbers, line
        assert all(math.isfinite(float(c)) for c in numbers), line
