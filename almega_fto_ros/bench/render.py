"""Rendering of the benchmark results: Markdown tables and the files they are written to.

- ``bench.md`` (:func:`combined_markdown`): the targets table (:func:`targets_markdown` of
  :func:`~almega_fto_ros.bench.results.targets_table`), then the offline tables
  (:func:`offline_markdown`) and the ROS tables (:func:`ros_markdown`), headings one level
  deeper; ``bench.json`` beside it (:func:`write_results`);
- ``bench_ros.md`` and ``bench_ros.json``: the ROS part alone (:func:`write_ros_results`).

Pure functions of the results dicts (:mod:`.results`): a saved JSON renders to the same
Markdown as the run that wrote it (``bench --render``, ``bench_ros --render``).
"""

import math
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from .common import DEFAULT_RATE
from .results import dump_json, targets_table


# --- offline ---------------------------------------------------------------------------------


def offline_markdown(results: Dict[str, object]) -> str:
    """Return the offline results as a Markdown document (machine header, then one table
    each): the body of ``bench.md`` after the targets."""
    m = results['machine']
    s = results['settings']
    lines = ['# almega_fto_ros benchmark', '',
             f"- machine: {m['cores']} cores, {m['cpu']}; {m['platform']}",
             f"- Python {m['python']}, numpy {m['numpy']}, pinocchio {m['pinocchio']}",
             f"- {m['date']}; timer: time.perf_counter_ns (a pair costs "
             f"{m['timer_overhead_ns']:.0f} ns, not subtracted)",
             f"- {s['calls']} timed calls after {s['warmup']} warm-up calls per row, "
             f"on a recorded 1 kHz closed-loop trajectory", '',
             '## Observer update() [µs per call]', '',
             'Floor: crba + computeCoriolisMatrix + computeGeneralizedGravity, direct Pinocchio '
             'calls on preallocated data, same samples.', '',
             '| model | observer | median [µs] | p99 [µs] | floor median [µs] | '
             'median / floor |',
             '|---|---|---:|---:|---:|---:|']
    for f in results['floor']:
        lines.append(f"| {f['model']} | FLOOR (M, C, G) | {f['median_us']:.2f} | "
                     f"{f['p99_us']:.2f} | {f['median_us']:.2f} | 1.00 |")
        for r in results['observers']:
            if r['model'] == f['model']:
                lines.append(f"| {r['model']} | {r['observer']} | {r['median_us']:.2f} | "
                             f"{r['p99_us']:.2f} | {r['floor_median_us']:.2f} | "
                             f"{r['ratio_to_floor']:.2f} |")
    lines += ['', '## Closed-loop components [µs per call]', '',
              '| model | component | median [µs] | p99 [µs] |', '|---|---|---:|---:|']
    for r in results['components']:
        lines.append(f"| {r['model']} | {r['component']} | {r['median_us']:.2f} | "
                     f"{r['p99_us']:.2f} |")
    lines += ['', '## Offline closed loop (run_closed_loop, one observer)', '',
              '| run | rate [Hz] | simulated [s] | wall [s] | setup [s] | × real time |',
              '|---|---:|---:|---:|---:|---:|']
    for r in results['closed_loop']:
        lines.append(f"| {r['run']} | {r['rate_hz']:.0f} | {r['sim_s']:.3f} | "
                     f"{r['wall_s']:.3f} | {r['setup_s']:.3f} | {r['x_real_time']:.1f} |")
    if results.get('localization'):
        lines += ['', '## Contact localization per flagged state (ContactLocalizer.localize)',
                  '', '| model | calls | CPU median [ms] | CPU p99 [ms] | wall median [ms] | '
                  'wall p99 [ms] | surfaces sampled [s] |', '|---|---:|---:|---:|---:|---:|---:|']
        for r in results['localization']:
            lines.append(f"| {r['model']} | {r['calls']} | {r['cpu_median_ms']:.2f} | "
                         f"{r['cpu_p99_ms']:.2f} | {r['median_ms']:.2f} | {r['p99_ms']:.2f} | "
                         f"{r['setup_s']:.2f} |")
    if results.get('tools'):
        lines += ['', '## Offline tools (wall time)', '',
                  '| tool | bag [MB] | wall [s] | CPU [s] | target [s] |',
                  '|---|---:|---:|---:|---:|']
        for r in results['tools']:
            lines.append(f"| {r['tool']} | {r['size_mb']:.1f} | {r['seconds']:.2f} | "
                         f"{_f(r.get('cpu_s'))} | {_f(r['target_s'], 'g')} |")
    return '\n'.join(lines) + '\n'


# --- ROS -------------------------------------------------------------------------------------


def _f(x: Optional[float], fmt: str = '.3f') -> str:
    """Return ``x`` formatted, ``'-'`` for None or NaN."""
    return '-' if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def ros_markdown(results: Dict[str, object]) -> str:
    """Return the ROS results as a Markdown document (machine header, then one table each):
    ``bench_ros.md``."""
    m, s, t = results['machine'], results['settings'], results['targets']
    lines = ['# almega_fto_ros ROS 2 benchmark (bench_ros)', '',
             f"- machine: {m['cores']} cores, {m['cpu']}; {m['platform']}",
             f"- Python {m['python']}, rclpy {m['rclpy']}, {m['rmw']}, numpy {m['numpy']}, "
             f"pinocchio {m['pinocchio']}",
             f"- {m['date']}; load average {m['loadavg_start']:.2f} at the start, "
             f"{m.get('loadavg_end', math.nan):.2f} at the end (shared machine: see the "
             "'other load' columns)",
             f"- {'quick run; ' if s['quick'] else ''}window {s['window_s']:g} s after "
             f"{s['warmup_s']:g} s warm-up per run; rates tried "
             f"{', '.join(f'{r:g}' for r in s['rates_hz'])} Hz; reference rate "
             f"{s['reference_rate_hz']:g} Hz; processes under test: {s['scheduling']}, "
             f"nice {s['nice']}; "
             f"whole benchmark {s['total_wall_s']:.0f} s", '']
    if results['realtime']:
        lines += ['## Real time: sustained rate and CPU per step, ours vs the floor', '',
                  f"Sustained = zero lost messages and fewer than "
                  f"{100 * t['excess_missed_fraction_max']:g} % of the timer slots missed "
                  "beyond those the machine alone missed (stall probe, same window). Targets: "
                  f"CPU per step <= {t['cpu_ratio_max']:g} x the floor's, sustained rate >= "
                  f"{t['rate_ratio_min']:g} x the floor's.", '',
                  '| configuration | ours: max rate [Hz] | floor: max rate [Hz] | rate ratio | '
                  'ours: CPU/step at ref [ms] | floor: CPU/step at ref [ms] | CPU ratio at ref | '
                  'CPU ratio, median over rates | CPU ratio at each rate |',
                  '|---|---:|---:|---:|---:|---:|---:|---:|---|']
        for r in results['realtime_summary']:
            each = ', '.join(f'{k}: {v:.2f}' for k, v in r['cpu_ratio_by_rate'].items())
            lines.append(f"| {r['label']} | {r['ours_max_rate_hz']:.0f} | "
                         f"{r['floor_max_rate_hz']:.0f} | {_f(r['rate_ratio'], '.2f')} | "
                         f"{_f(r['ours_cpu_per_step_ms'])} | {_f(r['floor_cpu_per_step_ms'])} | "
                         f"{_f(r['cpu_ratio'], '.2f')} | {_f(r['cpu_ratio_median'], '.2f')} | "
                         f"{each} |")
        lines += ['', '### Every run', '',
                  'missed: timer slots without a step (rate x window - steps), the simulator\'s '
                  'and the stall probe\'s; overruns: ticks that started more than one period '
                  'late (the simulator\'s counter; the issue\'s target is < '
                  f"{100 * t['missed_fraction_max']:g} %).", '',
                  '| configuration | side | rate [Hz] | sustained | steps/s | missed | '
                  'machine missed | excess [%] | overruns [%] | machine overruns [%] | lost | '
                  'CPU/step [ms] | cores | other load [cores] | why |',
                  '|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|']
        for r in results['realtime']:
            if 'cpu_per_step_ms' in r and 'excess_missed_fraction' in r:
                verdict = 'yes' if r['passed'] else 'no'
                if r.get('superseded'):
                    verdict = 'no (retried)'
                lines.append(
                    f"| {r['label']} | {r['kind']} | {r['rate_hz']:.0f} | "
                    f"{verdict} | {r['achieved_rate_hz']:.1f} | "
                    f"{r['missed_ticks']:.0f} | {r['machine_missed_ticks']:.0f} | "
                    f"{100 * r['excess_missed_fraction']:.2f} | "
                    f"{_f(100 * r['overrun_fraction'], '.2f')} | "
                    f"{100 * r['machine_overrun_fraction']:.2f} | {r['lost']} | "
                    f"{r['cpu_per_step_ms']:.3f} | {r['cores']:.2f} | "
                    f"{r['other_load_cores']:.2f} | {r['reason']} |")
            else:
                lines.append(f"| {r['label']} | {r['kind']} | {r['rate_hz']:.0f} | no | - | - | "
                             f"- | - | - | - | - | - | - | - | {r['reason']} |")
    if results['latency']:
        lines += ['', '## Latency, real time at '
                  f"{DEFAULT_RATE:g} Hz (publish to publish, DDS source timestamps)", '',
                  f"Target: the estimate's p99 <= {t['latency_p99_ratio_max']:g} x the bare "
                  'relay\'s p99, both measured in the same run.', '',
                  '| layout | path | samples | p50 [ms] | p90 [ms] | p99 [ms] | max [ms] | '
                  'delivery to probe p50 [ms] | p99 ratio |',
                  '|---|---|---:|---:|---:|---:|---:|---:|---:|']
        for r in results['latency']:
            if not r.get('ok'):
                lines.append(f"| {r['layout']} | failed: {r.get('reason')} | - | - | - | - | - "
                             '| - | - |')
                continue
            for path, label in (('estimate', '/joint_states -> external_joint_torques'),
                                ('relay', '/joint_states -> bare relay')):
                st, dl = r[path], r[f'{path}_delivery']
                ratio = _f(r['p99_ratio'], '.2f') if path == 'estimate' else ''
                lines.append(f"| {r['layout']} | {label} | {st['count']} | {st['p50_ms']:.3f} | "
                             f"{st['p90_ms']:.3f} | {st['p99_ms']:.3f} | {st['max_ms']:.3f} | "
                             f"{dl['p50_ms']:.3f} | {ratio} |")
    if results['lockstep']:
        lines += ['', '## Lockstep throughput (paper_table1, 1 kHz)', '',
                  '| run | simulated [s] | × real time | steps/s | CPU/step [ms] | cores | '
                  'other load [cores] |', '|---|---:|---:|---:|---:|---:|---:|']
        for r in results['lockstep']:
            if r.get('ok'):
                lines.append(f"| {r['label']} | {r['duration_s']:g} | {r['x_real_time']:.3f} | "
                             f"{r['steps_per_s']:.0f} | {_f(r['cpu_per_step_ms'])} | "
                             f"{_f(r['cores'], '.2f')} | {_f(r['other_load_cores'], '.2f')} |")
            else:
                lines.append(f"| {r['label']} | {r['duration_s']:g} | failed: {r.get('reason')} "
                             '| - | - | - | - |')
    if results.get('startup'):
        from .startup import render as render_startup
        lines += ['', '## Start-up (bringup --record: its children start -> the first state)',
                  '', render_startup(results['startup'], results.get('startup_summary', []))]
    if results.get('observer'):
        lines += ['', '## The observer alone (fed joint states at a rate)', '',
                  '| rate [Hz] | parameters | states sent [Hz] | observer [cores] | '
                  'CPU/state [ms] | without estimate | outputs [Hz] |',
                  '|---:|---|---:|---:|---:|---:|---|']
        for r in results['observer']:
            outs = ', '.join(f'{k} {v:g}' for k, v in r['per_output_hz'].items())
            lines.append(f"| {r['rate_hz']:g} | {' '.join(r['set']) or 'defaults'} | "
                         f"{r['sent_rate_hz']:g} | {r['observer_cores']:.3f} | "
                         f"{r['cpu_per_state_ms']:.3f} | {r['lost']} | {outs} |")
    if results.get('live'):
        from .live_bridge import render as render_live
        lines += ['', '## The live view (bringup --live, one Foxglove client)',
                  '', render_live(results['live'])]
    prof = results.get('profile')
    if prof and prof.get('ok'):
        b = prof['breakdown']
        tot = b['total_s']
        lines += ['', f"## Profile: composed container at {prof['rate_hz']:g} Hz (cProfile)", '',
                  'Where the time goes (cumulative times; see `profile_breakdown`):', '',
                  '| part | time [s] | share |', '|---|---:|---:|']
        for key, label in (('executor_s', 'rclpy executor: wait set, scheduling (outside '
                            'callbacks)'), ('take_s', 'taking messages (DDS read, '
                                                      'deserialization)'),
                           ('publish_s', 'publishing (serialization, DDS write)'),
                           ('numerics_s', 'our numerics (simulator, controller, observer, '
                                          'detector, wrench)'),
                           ('node_code_s', 'our node code (conversions, message fields)')):
            lines.append(f"| {label} | {b[key]:.3f} | {100 * b[key] / tot:.1f} % |")
        lines += ['', 'Own time by group:', '',
                  '| group | own time [s] | share |', '|---|---:|---:|']
        for g, v in prof['groups'].items():
            lines.append(f"| {g} | {v['own_s']:.3f} | {100 * v['share']:.1f} % |")
        lines += ['', '| function | group | calls | own [s] | cumulative [s] | share |',
                  '|---|---|---:|---:|---:|---:|']
        for r in prof['top']:
            lines.append(f"| `{r['function']}` | {r['group']} | {r['calls']} | "
                         f"{r['own_s']:.3f} | {r['cum_s']:.3f} | {100 * r['share']:.1f} % |")
    return '\n'.join(lines) + '\n'


# --- targets and bench.md --------------------------------------------------------------------


def targets_markdown(rows: List[Dict[str, object]]) -> str:
    """Return the targets table as Markdown."""
    verdict = {True: 'met', False: '**missed**', None: '-'}
    lines = ['| measure | target | measured | |', '|---|---|---|---|']
    lines += [f"| {r['measure']} | {r['target']} | {r['measured']} | {verdict[r['met']]} |"
              for r in rows]
    return '\n'.join(lines) + '\n'


def _demote(markdown: str) -> str:
    """Return ``markdown`` with every heading one level deeper."""
    return '\n'.join('#' + line if line.startswith('#') else line
                     for line in markdown.splitlines()) + '\n'


def combined_markdown(offline: Dict[str, object], ros: Optional[Dict[str, object]]) -> str:
    """Return bench.md: the targets, then the offline and the ROS tables."""
    parts = ['# almega_fto_ros benchmarks', '',
             f"{offline['machine']['cores']} cores, {offline['machine']['cpu']}; "
             f"{offline['machine']['date']}", '', '## Targets', '',
             targets_markdown(targets_table(offline, ros)), _demote(offline_markdown(offline))]
    if ros is not None:
        parts.append(_demote(ros_markdown(ros)))
    return '\n'.join(parts)


# --- files -----------------------------------------------------------------------------------


def write_results(offline: Dict[str, object], out: Path,
                  ros: Optional[Dict[str, object]] = None) -> Tuple[Path, Path]:
    """Write ``bench.md`` and ``bench.json`` into ``out``; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / 'bench.md', out / 'bench.json'
    md.write_text(combined_markdown(offline, ros))
    dump_json({'offline': offline, 'ros': ros, 'targets': targets_table(offline, ros)}, js)
    return md, js


def write_ros_results(results: Dict[str, object], out: Path) -> Tuple[Path, Path]:
    """Write ``bench_ros.md`` and ``bench_ros.json`` into ``out``; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / 'bench_ros.md', out / 'bench_ros.json'
    md.write_text(ros_markdown(results))
    dump_json(results, js)
    return md, js
