"""``bench``: cost of the observer updates and speed of the offline closed loop.

Examples::

    bench                          # everything (~40 min), tables into out/bench/
    bench --skip-ros               # the offline part only (~1 min)
    bench --quick --out /tmp/b     # smoke test: a few hundred calls, the ROS part briefly
    python -m almega_fto_ros.cli.bench --calls 5000

What is measured, each in one run (nothing of the environment is changed: the garbage
collector stays on, no CPU affinity, the timer is ``time.perf_counter_ns``):

1. **Observer update cost**: the wall time of one ``Observer.update()`` call [µs], median and
   99th percentile over ``--calls`` consecutive calls after ``--warmup`` calls, for the GMO and
   each FTO form at alpha = 1 and alpha = 0.7, on the three-axis and the six-axis Almega
   models. The samples are a recorded closed-loop trajectory (see
   :func:`record_trajectory`), not constant inputs, so the implicit solve sees the iteration
   counts of a real run (including a disturbance step inside the timed window). Next to it
   the FLOOR of the same run: the Pinocchio calls that no update can avoid for one sample
   (M by ``crba``, C by ``computeCoriolisMatrix``, G by ``computeGeneralizedGravity``, called
   directly on a preallocated ``pinocchio.Data``), timed on the same samples; the ratio of
   the update's median to the floor's median is reported.
2. **Component cost** of one offline closed-loop step: ``Simulator.step`` (RK4, one substep)
   and ``TrackingController.cycle`` on the same trajectory.
3. **Offline closed loop**: simulated seconds per wall second of
   ``run_closed_loop(load_scenario('paper_table1'), ['fto_momentum'])``, and of the same
   scenario with ``fto_observer.alpha = 0.7``. The wall time is the loop's own
   (``RunResult.wall_time``); the time to build the objects is reported beside it.

4. **The ROS pipeline** (real-time rates and CPU per step against a floor topology, latency
   against a bare relay, lockstep throughput, a profile): :mod:`almega_fto_ros.cli.bench_ros`,
   run by this command after the offline part (``--skip-ros``: not), with its defaults
   (``--quick``: its smoke test). For a subset of it (one configuration, other rates) run
   ``python -m almega_fto_ros.cli.bench_ros`` directly.

The results are written into ``--out``: ``bench.md`` (the targets of the issue "Benchmarks"
against what was measured, then every table, the machine in the header) and ``bench.json``
(``offline``, ``ros``, ``targets``); the ROS part also as ``bench_ros.md`` and
``bench_ros.json``.

Exit status: 0 on success, 2 on a bad argument or parameter.
"""

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin

from ..core.closed_loop import run_closed_loop
from ..core.controller import Reference, TrackingController
from ..core.disturbances import Sinusoid, Step, Sum
from ..core.model import Friction, RobotModel
from ..core.observers import make_observer
from ..core.scenario import load_scenario
from ..core.simulator import Simulator
from ..errors import AlmegaFtoError

#: Models benchmarked: packaged name -> label.
MODELS = {'almega16_3axis': '3-axis', 'almega16': '6-axis'}
#: Observer variants benchmarked: (label, observer name, gains).
VARIANTS: Tuple[Tuple[str, str, dict], ...] = (
    ('gmo', 'gmo', {}),
    ('fto_full α=1', 'fto_full', {'alpha': 1.0}),
    ('fto_full α=0.7', 'fto_full', {'alpha': 0.7}),
    ('fto_reduced α=1', 'fto_reduced', {'alpha': 1.0}),
    ('fto_reduced α=0.7', 'fto_reduced', {'alpha': 0.7}),
    ('fto_momentum α=1', 'fto_momentum', {'alpha': 1.0}),
    ('fto_momentum α=0.7', 'fto_momentum', {'alpha': 0.7}),
)
#: Closed-loop runs: (label, scenario, overrides).
CLOSED_LOOP = (
    ('paper_table1, fto_momentum α=1', 'paper_table1', None),
    ('paper_table1, fto_momentum α=0.7', 'paper_table1', {'fto_observer': {'alpha': 0.7}}),
)
#: Sample interval of the recorded trajectories [s] (the system's 1 kHz).
DT = 1e-3
#: Joint friction of the recorded plant and of the observers' model (the system params
#: file's values for axes 1-3, smaller ones for the wrist) [N·m], [N·m·s/rad].
COULOMB = (8.0, 8.0, 4.0, 2.0, 2.0, 1.0)
VISCOUS = (6.0, 6.0, 3.0, 1.0, 1.0, 0.5)


# --- machine ---------------------------------------------------------------------------------


def machine_info() -> Dict[str, object]:
    """Return the machine and software versions the numbers were measured on."""
    cpu = 'unknown'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return {
        'cores': os.cpu_count(),
        'cpu': cpu,
        'python': platform.python_version(),
        'numpy': np.__version__,
        'pinocchio': pin.__version__,
        'platform': platform.platform(),
        'timer_overhead_ns': timer_overhead_ns(),
        'date': time.strftime('%Y-%m-%d %H:%M:%S %z'),
    }


def timer_overhead_ns(count: int = 2000) -> float:
    """Return the median cost of one ``perf_counter_ns`` pair [ns] (not subtracted below)."""
    clock = time.perf_counter_ns
    samples = []
    for _ in range(count):
        t0 = clock()
        samples.append(clock() - t0)
    return float(np.median(samples))


# --- samples ---------------------------------------------------------------------------------


def bench_model(name: str) -> RobotModel:
    """Return packaged model ``name`` with the benchmark's joint friction."""
    model = RobotModel.from_name(name)
    model.friction = Friction(np.array(COULOMB[:model.n]), np.array(VISCOUS[:model.n]), 0.01)
    return model


def record_trajectory(name: str, samples: int, step_at: int) -> Tuple[np.ndarray, ...]:
    """Record a closed-loop trajectory of packaged model ``name`` at 1 kHz.

    The paper's Table 1 setting transferred to any arm: each joint tracks
    ``q_d = offset + 0.5 sin t`` [rad] around the middle of its range (PD + gravity +
    feedforward, a critically damped 50 rad/s loop per joint), with friction and the
    disturbance ``tau_d = sin t`` [N·m] on every joint, plus a 5 N·m step on every joint at
    sample ``step_at`` (a transient inside the timed window).

    Args:
        name: Packaged model name.
        samples: Number of samples after the initial one.
        step_at: Sample index of the disturbance step.

    Returns:
        ``(Q [rad], V [rad/s], TAU [N·m])``, each of shape ``(samples + 1, n)``, in the
        observers' convention (``TAU[k]`` held over the interval that ends at sample k).
    """
    plant, ctrl_model = bench_model(name), bench_model(name)
    n = plant.n
    mid = 0.5 * (plant.position_lower + plant.position_upper)
    ref = Reference(np.full(n, 0.5), 1.0, 0.0, mid)
    inertia = np.diag(ctrl_model.mass_matrix(mid))
    ctrl = TrackingController(ctrl_model, ref, kp=inertia * 50.0 ** 2, kd=inertia * 100.0)
    dist = Sum([Sinusoid(np.ones(n)), Step(np.full(n, 5.0), step_at * DT)])
    sim = Simulator(plant, DT, disturbance=dist)
    s = sim.reset(ref(0.0)[0], ref(0.0)[1])
    Q, V, TAU = [s.q], [s.v], [s.tau]
    for k in range(samples):
        s = sim.step(ctrl.cycle(s.t, s.q, s.v, DT if k else 0.0))
        Q.append(s.q)
        V.append(s.v)
        TAU.append(s.tau)
    return np.array(Q), np.array(V), np.array(TAU)


def _stats(ns: Sequence[int]) -> Dict[str, float]:
    """Return median and 99th percentile of durations given in ns, in µs."""
    arr = np.asarray(ns, dtype=float) * 1e-3
    return {'median_us': float(np.median(arr)), 'p99_us': float(np.percentile(arr, 99))}


# --- measurements ----------------------------------------------------------------------------


def time_floor(model: RobotModel, Q, V, first: int) -> Dict[str, float]:
    """Time M, C, G by direct Pinocchio calls on a preallocated Data, per sample [µs]."""
    pm = model.pin_model
    data = pm.createData()
    crba, coriolis, gravity = pin.crba, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity
    clock = time.perf_counter_ns
    times = []
    for k in range(1, len(Q)):
        q, v = Q[k], V[k]
        t0 = clock()
        crba(pm, data, q)
        coriolis(pm, data, q, v)
        gravity(pm, data, q)
        t1 = clock()
        if k > first:
            times.append(t1 - t0)
    return _stats(times)


def time_observer(model: RobotModel, name: str, gains: dict, Q, V, TAU,
                  first: int) -> Dict[str, float]:
    """Time ``update()`` along the samples; the first ``first`` calls are the warm-up [µs]."""
    obs = make_observer(name, model.copy(), **gains)
    obs.reset(Q[0], V[0])
    clock = time.perf_counter_ns
    update = obs.update
    times = []
    for k in range(1, len(Q)):
        q, v, tau = Q[k], V[k], TAU[k]
        t0 = clock()
        update(q, v, tau, DT)
        t1 = clock()
        if k > first:
            times.append(t1 - t0)
    if not np.all(np.isfinite(obs.tau_d_hat)):
        raise RuntimeError(f'{name} {gains}: non-finite estimate')
    return _stats(times)


def time_components(model_name: str, Q, V, first: int) -> List[Dict[str, object]]:
    """Time ``Simulator.step`` and ``TrackingController.cycle`` per call [µs]."""
    plant, ctrl_model = bench_model(model_name), bench_model(model_name)
    n = plant.n
    ref = Reference(np.full(n, 0.5), 1.0, 0.0, np.zeros(n))
    ctrl = TrackingController(ctrl_model, ref, kp=1e4, kd=1e2)
    sim = Simulator(plant, DT, disturbance=Sum([Sinusoid(np.ones(n))]))
    clock = time.perf_counter_ns
    step_ns, cycle_ns = [], []
    for k in range(1, len(Q)):
        sim.q, sim.v = Q[k - 1].copy(), V[k - 1].copy()
        t0 = clock()
        tau = ctrl.cycle(k * DT, Q[k], V[k], DT)
        t1 = clock()
        sim.step(tau)
        t2 = clock()
        if k > first:
            cycle_ns.append(t1 - t0)
            step_ns.append(t2 - t1)
    return [dict(component='Simulator.step (rk4, 1 substep)', **_stats(step_ns)),
            dict(component='TrackingController.cycle (feedforward)', **_stats(cycle_ns))]


def time_closed_loop(scenario: str, overrides: Optional[dict],
                     duration: Optional[float]) -> Dict[str, float]:
    """Run the offline closed loop once; return simulated and wall seconds and their ratio."""
    t0 = time.perf_counter_ns()
    result = run_closed_loop(load_scenario(scenario, overrides), ['fto_momentum'], duration)
    total = (time.perf_counter_ns() - t0) * 1e-9
    sim_s = float(result.t[-1])
    return {'sim_s': sim_s, 'wall_s': result.wall_time, 'setup_s': total - result.wall_time,
            'x_real_time': sim_s / result.wall_time,
            'rate_hz': float(round(1.0 / (result.t[1] - result.t[0])))}


def run_bench(calls: int, warmup: int, duration: Optional[float],
              log=print) -> Dict[str, object]:
    """Run every measurement and return the results (see the module docstring)."""
    results: Dict[str, object] = {
        'machine': machine_info(),
        'settings': {'calls': calls, 'warmup': warmup, 'dt_s': DT,
                     'closed_loop_duration_s': duration},
        'floor': [], 'observers': [], 'components': [], 'closed_loop': [],
    }
    for model_name, label in MODELS.items():
        samples = warmup + calls
        Q, V, TAU = record_trajectory(model_name, samples, warmup + calls // 2)
        model = bench_model(model_name)
        floor = time_floor(model, Q, V, warmup)
        results['floor'].append(dict(model=label, n=model.n, **floor))
        log(f'{label}: floor {floor["median_us"]:.2f} µs')
        for variant, name, gains in VARIANTS:
            stats = time_observer(model, name, gains, Q, V, TAU, warmup)
            row = dict(model=label, n=model.n, observer=variant, **stats,
                       floor_median_us=floor['median_us'],
                       ratio_to_floor=stats['median_us'] / floor['median_us'])
            results['observers'].append(row)
            log(f'{label}: {variant}: {stats["median_us"]:.2f} µs '
                f'(p99 {stats["p99_us"]:.2f}, {row["ratio_to_floor"]:.2f} x floor)')
        for row in time_components(model_name, Q, V, warmup):
            results['components'].append(dict(model=label, n=model.n, **row))
    for label, scenario, overrides in CLOSED_LOOP:
        row = dict(run=label, **time_closed_loop(scenario, overrides, duration))
        results['closed_loop'].append(row)
        log(f'{label}: {row["x_real_time"]:.1f} x real time')
    return results


# --- output ----------------------------------------------------------------------------------


def to_markdown(results: Dict[str, object]) -> str:
    """Return the results as a Markdown document (machine header, then one table each)."""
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
    return '\n'.join(lines) + '\n'


#: Targets of the issue "Benchmarks" (ratios to the floor measured in the same run).
TARGET_UPDATE_RATIO = 1.5
TARGET_X_REAL_TIME = 20.0


def _x(ratio: float) -> str:
    return f'{ratio:.2f} x' if math.isfinite(ratio) else 'not measured'


def _row(measure: str, target: str, measured: str, met: Optional[bool]) -> Dict[str, object]:
    return {'measure': measure, 'target': target, 'measured': measured, 'met': met}


def targets_table(offline: Dict[str, object],
                  ros: Optional[Dict[str, object]]) -> List[Dict[str, object]]:
    """Return one row per target of the issue: what was measured and whether it is met.

    ``met`` is None where the issue sets no target (lockstep throughput) or where the figure
    could not be measured.
    """
    rows = []
    for r in offline['observers']:
        if r['observer'].startswith('fto_momentum'):
            rows.append(_row(f"momentum FTO update(), {r['observer'].split()[-1]}, "
                             f"{r['model']}", f'<= {TARGET_UPDATE_RATIO:g} x floor (M, C, G)',
                             f"{r['median_us']:.1f} µs = {r['ratio_to_floor']:.1f} x "
                             f"{r['floor_median_us']:.1f} µs",
                             r['ratio_to_floor'] <= TARGET_UPDATE_RATIO))
    for r in offline['closed_loop']:
        rows.append(_row(f"offline closed loop, {r['run']}, {r['rate_hz']:.0f} Hz",
                         f'>= {TARGET_X_REAL_TIME:g} x real time',
                         f"{r['x_real_time']:.1f} x", r['x_real_time'] >= TARGET_X_REAL_TIME))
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
    return rows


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
    from . import bench_ros
    parts = ['# almega_fto_ros benchmarks', '',
             f"{offline['machine']['cores']} cores, {offline['machine']['cpu']}; "
             f"{offline['machine']['date']}", '', '## Targets', '',
             targets_markdown(targets_table(offline, ros)), _demote(to_markdown(offline))]
    if ros is not None:
        parts.append(_demote(bench_ros.to_markdown(ros)))
    return '\n'.join(parts)


def write_results(offline: Dict[str, object], out: Path,
                  ros: Optional[Dict[str, object]] = None) -> Tuple[Path, Path]:
    """Write ``bench.md`` and ``bench.json`` into ``out``; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / 'bench.md', out / 'bench.json'
    md.write_text(combined_markdown(offline, ros))
    doc = {'offline': offline, 'ros': ros, 'targets': targets_table(offline, ros)}
    js.write_text(json.dumps(doc, indent=2, ensure_ascii=False, default=str) + '\n')
    return md, js


# --- command line ----------------------------------------------------------------------------


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='bench', description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default='out/bench', type=Path,
                    help='directory for bench.md and bench.json (default: out/bench)')
    ap.add_argument('--quick', action='store_true',
                    help='run everything briefly (200 calls, 0.2 s closed loop): a smoke test')
    ap.add_argument('--calls', type=int, default=2000,
                    help='timed update() calls per row (default: 2000)')
    ap.add_argument('--warmup', type=int, default=500,
                    help='untimed calls before them (default: 500)')
    ap.add_argument('--duration', type=float,
                    help='closed-loop run length [s] (default: the scenario, 10 s)')
    ap.add_argument('--skip-ros', action='store_true',
                    help='measure the offline part only (no bench_ros)')
    ap.add_argument('--render', action='store_true',
                    help='measure nothing: rewrite bench.md and bench.json from the '
                         'bench.json and bench_ros.json already in --out')
    return ap.parse_args(argv)


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    args = parse_args(argv)
    if args.render:
        offline = json.loads((args.out / 'bench.json').read_text())['offline']
        ros_json = args.out / 'bench_ros.json'
        ros = json.loads(ros_json.read_text()) if ros_json.is_file() else None
        md, js = write_results(offline, args.out, ros)
        print(md.read_text())
        print(f'written: {md}, {js}')
        return 0
    calls, warmup, duration = args.calls, args.warmup, args.duration
    if args.quick:
        calls, warmup, duration = min(calls, 200), min(warmup, 50), duration or 0.2
    if calls < 1 or warmup < 0 or (duration is not None and not duration > 0):
        print('bench: error: --calls >= 1, --warmup >= 0 and --duration > 0 expected',
              file=sys.stderr)
        return 2
    try:
        results = run_bench(calls, warmup, duration)
    except AlmegaFtoError as exc:
        print(f'bench: error: {exc}', file=sys.stderr)
        return 2
    ros = None
    if not args.skip_ros:
        from . import bench_ros
        code = bench_ros.main(['--out', str(args.out)] + (['--quick'] if args.quick else []))
        if code != 0:
            return code
        ros = json.loads((args.out / 'bench_ros.json').read_text())
    md, js = write_results(results, args.out, ros)
    print()
    print(targets_markdown(targets_table(results, ros)))
    print(f'written: {md}, {js}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
