"""The results model of the benchmarks: targets, summaries, the targets table, saved files.

Results are plain dicts, written as JSON as they are (``bench.json``, ``bench_ros.json``) and
rendered by :mod:`.render`:

- offline (:func:`almega_fto_ros.bench.offline.run_offline`): ``machine``, ``settings``
  (``calls``, ``warmup``, ``dt_s``, ``closed_loop_duration_s``), ``floor``, ``observers``,
  ``components``, ``closed_loop`` (lists of rows; times in µs, durations in s), and from
  :func:`almega_fto_ros.bench.tools.run_tools` ``tools`` (the offline tools' wall times [s]);
- ROS (:func:`almega_fto_ros.bench.ros_suite.run_bench_ros`): ``machine``, ``settings``,
  ``targets`` (:func:`ros_targets`), ``realtime`` (one row per run), ``realtime_summary``
  (:func:`summarize_realtime`), ``latency``, ``lockstep`` (one row per run; ``ok`` and, when
  not, ``reason``), ``profile`` (full run only), ``live`` (:mod:`.live_bridge`), ``startup``
  and ``startup_summary`` (:mod:`.startup`);
- ``bench.json``: ``{'offline': ..., 'ros': ... or None, 'targets': targets_table(...)}``.
"""

import json
import math
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from .common import CONFIGS

#: Targets (ratios to the floor measured in the same run): the momentum FTO's update() against
#: M, C, G, and the offline loop [x real time] (20 until the plant was compiled, then 30).
TARGET_UPDATE_RATIO = 1.5
TARGET_X_REAL_TIME = 30.0
#: ROS targets: CPU per step and sustained rate against the floor, latency p99 against the
#: bare relay, and the issue's deadline figure [fraction of the slots].
TARGET_CPU_RATIO = 1.3
TARGET_RATE_RATIO = 0.8
TARGET_LATENCY_RATIO = 1.5
#: The observer alone, fed 1 kHz joint states, uses at most this many cores (issue 12).
TARGET_OBSERVER_CORES = 0.5
MAX_MISSED_FRACTION = 1e-3
#: The simulator keeps this fraction of its rate while the live view forwards to clients.
TARGET_LIVE_RATE_FRACTION = 0.8
#: The search's deadline criterion: slots missed beyond those the machine alone missed
#: (stall probe, same window) [fraction of the slots]. See :mod:`.realtime` for why the
#: issue's 0.1 % cannot be the criterion on this machine.
MAX_EXCESS_MISSED = 0.02


def ros_targets() -> Dict[str, float]:
    """Return the ``targets`` entry of the ROS results."""
    return {'cpu_ratio_max': TARGET_CPU_RATIO, 'rate_ratio_min': TARGET_RATE_RATIO,
            'latency_p99_ratio_max': TARGET_LATENCY_RATIO,
            'missed_fraction_max': MAX_MISSED_FRACTION,
            'excess_missed_fraction_max': MAX_EXCESS_MISSED}


def summarize_realtime(rows: List[Dict[str, object]], reference_rate: float) -> List[dict]:
    """Return one summary per configuration: sustained rates and CPU per step vs the floor."""
    out = []
    for config, (label, _, _) in CONFIGS.items():
        mine = [r for r in rows if r['config'] == config and not r.get('superseded')]
        if not mine:
            continue
        best = {}
        for kind in ('ours', 'floor'):
            passed = [r['rate_hz'] for r in mine if r['kind'] == kind and r['passed']]
            best[kind] = max(passed) if passed else 0.0
        ref = {}
        for kind in ('ours', 'floor'):
            at = [r for r in mine if r['kind'] == kind and r['rate_hz'] == reference_rate
                  and 'cpu_per_step_ms' in r]
            ref[kind] = at[0]['cpu_per_step_ms'] if at else math.nan
        both = [r['rate_hz'] for r in mine if r['kind'] == 'ours' and r['passed']
                and any(f['kind'] == 'floor' and f['passed'] and f['rate_hz'] == r['rate_hz']
                        for f in mine)]
        by_rate = {}
        for r in mine:
            f = [x for x in mine if x['kind'] == 'floor' and x['rate_hz'] == r['rate_hz']
                 and 'cpu_per_step_ms' in x]
            if r['kind'] == 'ours' and 'cpu_per_step_ms' in r and f:
                by_rate[r['rate_hz']] = r['cpu_per_step_ms'] / f[0]['cpu_per_step_ms']
        out.append({
            'config': config, 'label': label,
            'ours_max_rate_hz': best['ours'], 'floor_max_rate_hz': best['floor'],
            'rate_ratio': best['ours'] / best['floor'] if best['floor'] else math.nan,
            'reference_rate_hz': reference_rate,
            'ours_cpu_per_step_ms': ref['ours'], 'floor_cpu_per_step_ms': ref['floor'],
            'cpu_ratio': ref['ours'] / ref['floor'],
            'highest_rate_both_pass_hz': max(both) if both else 0.0,
            'cpu_ratio_by_rate': {f'{k:g}': v for k, v in sorted(by_rate.items())},
            # The CPU of one run varies by +-20 % with the load of the host (see
            # docs/BENCHMARKS.md):
            # the median over every rate both sides ran is the robust figure.
            'cpu_ratio_median': float(np.median(list(by_rate.values()))) if by_rate
            else math.nan,
            'tried_up_to_hz': max(r['rate_hz'] for r in mine),
        })
    return out


def _x(ratio: float) -> str:
    """Return a ratio as ``'1.23 x'``, or ``'not measured'``."""
    return f'{ratio:.2f} x' if math.isfinite(ratio) else 'not measured'


def _row(measure: str, target: str, measured: str, met: Optional[bool]) -> Dict[str, object]:
    """Return one row of the targets table."""
    return {'measure': measure, 'target': target, 'measured': measured, 'met': met}


def target_label(variant: str) -> str:
    """Return the target row's label of an observer variant of the offline table ('' for a
    variant without a target: the other forms, and the Python reference rows)."""
    if variant.endswith('(Python)'):
        return ''
    if variant.startswith('fto_momentum'):
        return f'momentum FTO update(), {variant.split()[-1]}'
    return 'GMO update()' if variant == 'gmo' else ''


def targets_table(offline: Dict[str, object],
                  ros: Optional[Dict[str, object]]) -> List[Dict[str, object]]:
    """Return one row per target of the issue: what was measured and whether it is met.

    ``met`` is None where the issue sets no target (lockstep throughput) or where the figure
    could not be measured.
    """
    rows = []
    for r in offline['observers']:
        label = target_label(r['observer'])
        if label:
            rows.append(_row(f"{label}, {r['model']}",
                             f'<= {TARGET_UPDATE_RATIO:g} x floor (M, C, G)',
                             f"{r['median_us']:.1f} µs = {r['ratio_to_floor']:.1f} x "
                             f"{r['floor_median_us']:.1f} µs",
                             r['ratio_to_floor'] <= TARGET_UPDATE_RATIO))
    for r in offline['closed_loop']:
        rows.append(_row(f"offline closed loop, {r['run']}, {r['rate_hz']:.0f} Hz",
                         f'>= {TARGET_X_REAL_TIME:g} x real time',
                         f"{r['x_real_time']:.1f} x", r['x_real_time'] >= TARGET_X_REAL_TIME))
    for r in offline.get('localization', []):
        rows.append(_row(f"contact localization per flagged state, {r['model']}",
                         f"<= {r['target_ms']:g} ms CPU (median)",
                         f"{r['cpu_median_ms']:.2f} ms CPU (p99 {r['cpu_p99_ms']:.2f}; wall "
                         f"{r['median_ms']:.2f})", r['cpu_median_ms'] <= r['target_ms']))
    for r in offline.get('tools', []):
        if r['target_s'] is not None:
            rows.append(_row(r['tool'], f"< {r['target_s']:g} s", f"{r['seconds']:.2f} s",
                             r['seconds'] < r['target_s']))
    if ros is None:
        return rows
    t = ros['targets']
    for s in ros['realtime_summary']:
        ratio = s['cpu_ratio_median']
        rows.append(_row(f"ROS CPU per step, {s['label']} (median over rates)",
                         f"<= {t['cpu_ratio_max']:g} x floor",
                         f"{ratio:.2f} x (at {s['reference_rate_hz']:g} Hz: "
                         f"{_x(s['cpu_ratio'])})" if math.isfinite(ratio) else 'not measured',
                         ratio <= t['cpu_ratio_max'] if math.isfinite(ratio) else None))
        rate = s['rate_ratio']
        rows.append(_row(f"ROS sustained rate, {s['label']}",
                         f">= {t['rate_ratio_min']:g} x floor",
                         f"{s['ours_max_rate_hz']:.0f} Hz vs {s['floor_max_rate_hz']:.0f} Hz"
                         + (f" = {rate:.2f} x" if math.isfinite(rate) else
                            ' (the floor sustained none of the rates tried)'),
                         rate >= t['rate_ratio_min'] if math.isfinite(rate) else None))
        if s['config'] == 'processes':
            floor_1k = s['floor_max_rate_hz'] >= 1000.0
            rows.append(_row('ROS 1 kHz without recording', '1 kHz sustained if the floor is',
                             f"ours {s['ours_max_rate_hz']:.0f} Hz, floor "
                             f"{s['floor_max_rate_hz']:.0f} Hz",
                             s['ours_max_rate_hz'] >= 1000.0 if floor_1k else None))
    for r in ros['latency']:
        if r.get('ok'):
            rows.append(_row(f"latency p99, {r['layout']} at {r['rate_hz']:g} Hz",
                             f"<= {t['latency_p99_ratio_max']:g} x bare relay",
                             f"{r['estimate']['p99_ms']:.2f} ms vs {r['relay']['p99_ms']:.2f} ms"
                             f" = {r['p99_ratio']:.2f} x",
                             r['p99_ratio'] <= t['latency_p99_ratio_max']))
    for r in ros['lockstep']:
        if r.get('ok'):
            rows.append(_row(f"lockstep throughput, {r['label']}", '(none)',
                             f"{r['x_real_time']:.2f} x real time", None))
    for r in ros.get('observer', []):
        if r['rate_hz'] == 1000.0:
            label = ' '.join(r['set']) or 'defaults'
            rows.append(_row(f'observer alone fed 1 kHz joint states ({label})',
                             f'<= {TARGET_OBSERVER_CORES:g} core' if not r['set'] else '(none)',
                             f"{r['observer_cores']:.2f} core, {r['lost']} without estimate",
                             r['observer_cores'] <= TARGET_OBSERVER_CORES and r['lost'] == 0
                             if not r['set'] else None))
    for r in ros.get('startup_summary', []):
        rows.append(_row(f"start-up, {r['label']}: bringup's children start -> first state "
                         f"(median of {r['runs']})", f"<= {r['target_s']:g} s",
                         f"{r['median_s']:.2f} s ({r['min_s']:.2f}-{r['max_s']:.2f} s)",
                         r['met']))
    for r in ros.get('live', []):
        if r['phase'] == '1 client' and r.get('sim_wall_rate_hz') is not None:
            rows.append(_row(f"simulator rate over a --live run (a client, then none), "
                             f"{r['rate_hz']:g} Hz",
                             f">= {TARGET_LIVE_RATE_FRACTION:g} x {r['rate_hz']:g} Hz",
                             f"{r['sim_wall_rate_hz']:.1f} Hz",
                             r['sim_wall_rate_hz'] >= TARGET_LIVE_RATE_FRACTION * r['rate_hz']))
    return rows


def dump_json(doc: object, path: Path) -> None:
    """Write ``doc`` as indented UTF-8 JSON (anything else as its ``str``) to ``path``."""
    path.write_text(json.dumps(doc, indent=2, ensure_ascii=False, default=str) + '\n')


def load_saved(out: Path) -> Tuple[Dict[str, object], Optional[Dict[str, object]]]:
    """Return the offline results of ``out/bench.json`` and the ROS results of
    ``out/bench_ros.json`` (None when that file does not exist)."""
    offline = json.loads((out / 'bench.json').read_text())['offline']
    ros_json = out / 'bench_ros.json'
    ros = json.loads(ros_json.read_text()) if ros_json.is_file() else None
    return offline, ros


def load_ros(path: Path) -> Dict[str, object]:
    """Return the ROS results saved in ``path`` with their summaries recomputed."""
    results = json.loads(path.read_text())
    results['realtime_summary'] = summarize_realtime(
        results['realtime'], results['settings']['reference_rate_hz'])
    return results
