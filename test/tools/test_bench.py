"""Smoke test of the ``bench`` command: it runs, and its tables are complete and finite; and
its rendering: a saved JSON renders to the very Markdown the command wrote before.

No timing is asserted: the figures depend on the machine and its load.
"""

import json
import math
import re
import shutil
from pathlib import Path

import pytest

from almega_fto_ros.bench import localization, offline, render, tools
from almega_fto_ros.bench import results as model
from almega_fto_ros.cli import bench, bench_ros

#: ``bench --quick`` output of the code before issue 14 split it (``quick/``: bench.json,
#: bench_ros.json as written, bench.md and bench_ros.md as ``--render`` rewrote them), and a
#: variant of that ROS JSON with the branches a quick run does not reach (a profile, failed
#: and superseded real-time runs, a failed latency run, failed and NaN lockstep rows, no
#: end load average), with the four files that code's ``--render`` wrote from it and the
#: quick bench.json (``variants/``).
RENDERED = Path(__file__).resolve().parents[1] / 'data' / 'bench_render'


def test_quick_bench_writes_complete_tables(tmp_path):
    """Check that ``bench --quick --skip-ros`` writes bench.md and bench.json, every row finite.

    Every observer variant appears on both models next to that model's floor, both
    closed-loop runs are there, each figure is a finite positive number, the header names
    the machine, and the targets table has a verdict for each momentum-FTO row and each
    closed-loop run, and the tools' rows (a short bag read, ``report``) are there, the report's
    with its verdict. (The quick offline run takes a few seconds; nothing about time is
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
    labels = [label for label, _, _ in offline.VARIANTS]
    models = list(offline.MODELS.values())
    assert [f['model'] for f in results['floor']] == models
    assert sorted((r['model'], r['observer']) for r in results['observers']) == \
        sorted((m, label) for m in models for label in labels)
    assert len(results['components']) == 3 * len(models)   # compiled, Python plant; controller
    assert [r['run'] for r in results['closed_loop']] == [c[0] for c in offline.CLOSED_LOOP]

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

    # the tools: the quick read (a tenth of the states, no target) and the report (target)
    assert [r['target_s'] for r in results['tools']] == [None, tools.TARGET_REPORT_S, None,
                                                         None, None]
    assert [r['tool'].split(',')[0] for r in results['tools'][2:]] == [
        'replay gmo', 'replay fto_momentum', 'tune']
    assert results['tools'][0]['tool'].startswith(f'read_joint_stream, {tools.READ_ROWS // 10} ')
    for row in results['tools']:
        positive(row, ('seconds', 'size_mb'))

    momentum = [r for r in results['observers'] if model.target_label(r['observer'])]
    targets = doc['targets']
    loc = results['localization']
    assert [r['model'] for r in loc] == list(localization.MODELS.values())
    for row in loc:
        positive(row, ('median_ms', 'p99_ms', 'cpu_median_ms', 'cpu_p99_ms', 'setup_s'))
    assert len(targets) == len(momentum) + len(offline.CLOSED_LOOP) + len(loc) + 1
    for row, r in zip(targets[len(momentum) + len(offline.CLOSED_LOOP):], loc):
        assert row['met'] == (r['cpu_median_ms'] <= localization.TARGET_LOCALIZATION_MS), row
    for row, obs in zip(targets, momentum):
        assert row['met'] == (obs['ratio_to_floor'] <= model.TARGET_UPDATE_RATIO), row
        assert f"{obs['ratio_to_floor']:.1f} x" in row['measured'], row
    for row, run in zip(targets[len(momentum):], results['closed_loop']):
        assert row['met'] == (run['x_real_time'] >= model.TARGET_X_REAL_TIME), row
    report_row, report_target = results['tools'][1], targets[-1]
    assert report_target['measure'] == report_row['tool']
    assert report_target['measured'] == f"{report_row['seconds']:.2f} s"
    assert report_target['met'] == (report_row['seconds'] < tools.TARGET_REPORT_S)

    text = md.read_text()
    assert machine['cpu'] in text and f"numpy {machine['numpy']}" in text
    assert (text.count('| momentum FTO update()') + text.count('| GMO update()')
            == len(momentum))
    rows = [line for line in text.splitlines() if line.startswith('| ')
            and not line.startswith(('| model', '| run', '| measure', '| momentum', '| offline',
                                     '| GMO update()', '| tool |'))
            and not line.endswith(('| met |', '| **missed** |'))]  # the targets table
    expected = (len(models) * (1 + len(labels)) + len(results['components'])
                + len(offline.CLOSED_LOOP)
                + len(loc) + len(results['tools']))
    assert len(rows) == expected
    for line in rows:
        cells = [c.strip() for c in line.strip('|').split('|')]
        numbers = [c for c in cells if re.fullmatch(r'-?\d+(\.\d+)?', c)]
        assert numbers, line
        assert all(math.isfinite(float(c)) for c in numbers), line


@pytest.mark.parametrize('case', ['quick', 'variants'])
def test_render_reproduces_the_saved_markdown(tmp_path, capsys, case):
    """Check that ``bench --render`` and ``bench_ros --render`` rewrite, from a saved
    bench.json and bench_ros.json, exactly the bench.md and bench_ros.md the code before the
    split rendered from them (same tables, rows, figures, headings; every character), rewrite
    bench.json and bench_ros.json byte for byte as it did, and print what they wrote."""
    shutil.copy(RENDERED / 'quick' / 'bench.json', tmp_path)
    shutil.copy(RENDERED / case / 'bench_ros.json', tmp_path)
    assert bench.main(['--render', '--out', str(tmp_path)]) == 0
    assert bench_ros.main(['--render', str(tmp_path / 'bench_ros.json')]) == 0
    for name in ('bench.md', 'bench_ros.md', 'bench.json', 'bench_ros.json'):
        assert (tmp_path / name).read_bytes() == (RENDERED / case / name).read_bytes(), name
    out = capsys.readouterr().out
    assert (RENDERED / case / 'bench.md').read_text() in out
    assert (RENDERED / case / 'bench_ros.md').read_text() in out
    assert f"written: {tmp_path / 'bench.md'}, {tmp_path / 'bench.json'}" in out
    assert f"written: {tmp_path / 'bench_ros.md'}, {tmp_path / 'bench_ros.json'}" in out


def test_render_functions_match_the_saved_markdown():
    """Check the library alone: the ROS Markdown of the variant JSON, with its summaries
    recomputed, and bench.md of both files equal the saved renderings."""
    ros = model.load_ros(RENDERED / 'variants' / 'bench_ros.json')
    assert render.ros_markdown(ros) == (RENDERED / 'variants' / 'bench_ros.md').read_text()
    offline_results = json.loads((RENDERED / 'quick' / 'bench.json').read_text())['offline']
    assert render.combined_markdown(offline_results, ros) == \
        (RENDERED / 'variants' / 'bench.md').read_text()
    assert render.combined_markdown(offline_results, None).startswith(
        '# almega_fto_ros benchmarks')
