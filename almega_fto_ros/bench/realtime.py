"""Real-time runs: the highest sustained rate and the CPU per step, ours next to the floor.

Section ``realtime`` of ``bench_ros``. For each configuration (``processes``: the
simulator, the controller and the observer in three processes, as ``bringup``; ``recorder``:
plus ``mcap_recorder`` recording every topic as ``bringup --record`` does; ``composed``: the
three in one process, :mod:`almega_fto_ros.bench.composed`), :func:`rate_search` finds the
highest rate of ``--rates`` at which they run for ``--window`` seconds *sustained*: zero lost
messages and fewer than 2 % of the timer slots missed beyond those the machine alone missed
(below); next to it the FLOOR in the same run of the tool
(:mod:`almega_fto_ros.bench.floor_nodes`: the same graph of topics, types, QoS and processes
with empty callbacks). Rates are tried in ascending order and each side stops at its first
failure. Every node runs in a :mod:`~almega_fto_ros.bench.composed` container (one node per
process in the ``processes`` layout: the same class on the same ``SingleThreadedExecutor`` as
``python -m almega_fto_ros.nodes.<node>``, plus the signals that give exact counters). Per run
(:func:`realtime_run`):

- CPU per control step: the sum over the run's processes of ``utime + stime`` from
  ``/proc/<pid>/stat`` (10 ms ticks) over the window, divided by the steps in the window.
  The window runs from one simulator diagnostics message to the one ``--window`` seconds
  later; the CPU is read when each of them arrives, the steps are their ``steps`` values.
- Missed slots: rcl skips the timer slots already past when a tick starts more than one
  period late, so ``rate * (stamp_end - stamp_start) - (steps_end - steps_start)`` from the
  simulator's diagnostics is the number of periods without a step (resolution one tick);
  ``overruns`` are the simulator's own count of ticks that started more than one period
  late (the issue's deadline figure, target < 0.1 %). The machine's share: a stall probe
  (:mod:`almega_fto_ros.bench.stall_probe`, a plain loop at SCHED_FIFO priority, no ROS)
  ticks at the same rate in the same window; on these VMs the host deschedules a vCPU for
  10-100 ms several times a second, so the probe alone misses 1-10 % of the slots and the
  issue's 0.1 % cannot be met by any process; the sustained criterion therefore counts the
  slots missed beyond the probe's (2 %: about 4 standard deviations of that difference on
  a 30 s window at 250 Hz, while a saturated pipeline misses 5-30 %).
- Lost messages, exact: after the window every container is quiesced (SIGUSR1: timers
  cancelled, the simulator stops, messages in flight are processed), asked for its
  counters (SIGUSR2: every node publishes its ``/diagnostics`` status, while every process
  still runs), then stopped (SIGINT). Lost = (states published - observer updates) +
  (states published - controller states received) + (commands published - commands
  received by the simulator), plus, with the recorder, the difference between what was
  published and what the recorder wrote on every per-sample topic (its printed counts).
- Other load: CPU used on the machine by processes outside the run during the window
  (every process's CPU, ``accounting.machine_busy_s``, minus the run, the probe and this
  tool).
"""

import math
import re
import signal
import sys
import time
from typing import Callable, Dict, List, Sequence

from .accounting import CpuSnapshots, probe_figures, wait_quiet, window_figures
from .common import CONFIGS, DRAIN, NS, BenchError, node_names
from .harness import Harness, Record, measured_run
from .processes import SCHED, Domains, Proc, harness_priority
from .results import MAX_EXCESS_MISSED, MAX_MISSED_FRACTION
from .topology import realtime_spec, start_processes

#: Per-sample topics and the counter that says how many messages each should carry.
RECORDED_EXPECTED = {
    '/joint_states': 'states', '/almega_sim/true_disturbance': 'states',
    '/effort_controller/commands': 'commands', '/fto_observer/external_torque': 'updates',
    '/fto_observer/external_joint_torques': 'updates', '/fto_observer/external_wrench': 'updates',
    '/fto_observer/collision': 'updates',
}
COUNT_LINE = re.compile(r'^(/\S+): (\d+)$')


def recorder_counts(text: str) -> Dict[str, int]:
    """Parse ``mcap_recorder``'s ``<topic>: <count>`` lines."""
    counts = {}
    for line in text.splitlines():
        match = COUNT_LINE.match(line.strip())
        if match:
            counts[match.group(1)] = int(match.group(2))
    return counts


def stop_and_count(procs: List[Proc], harness: Harness, names: Dict[str, str],
                   record: bool, kind: str, drain: float = DRAIN) -> Dict[str, object]:
    """Quiesce, drain, stop; return the final counters and the lost messages.

    Raises:
        BenchError: A node's final counters did not arrive.
    """
    containers = [p for p in procs if p.container]
    for p in containers:
        p.signal(signal.SIGUSR1)
    time.sleep(drain)
    # Final counters while every process still runs (SIGUSR2: report now), asked again every
    # second for up to 15 s from the containers whose report has not arrived yet.
    t_stop = time.monotonic()
    stop_ns = time.time_ns()  # a report asked for now carries a later stamp than any before
    wanted = dict(names, **({'recorder': '/floor_recorder'} if record and kind == 'floor'
                            else {}))
    final: Dict[str, Record] = {}
    deadline = t_stop + 15.0
    while len(final) < len(wanted) and time.monotonic() < deadline:
        for p in containers:
            p.signal(signal.SIGUSR2)
        until = time.monotonic() + 1.0
        while len(final) < len(wanted) and time.monotonic() < until:
            for role, name in wanted.items():
                recs = [r for r in harness.of(name) if r.stamp >= stop_ns]
                if recs and role not in final:
                    final[role] = recs[0]
            time.sleep(0.02)
    missing = [wanted[r] for r in wanted if r not in final]
    for p in procs:
        p.signal(signal.SIGINT)
    codes = {p.name: p.wait(30.0 if not p.container else 10.0) for p in procs}
    if missing:
        raise BenchError(f'no final diagnostics from {", ".join(missing)} in 15 s')
    states = int(final['sim'].num('states_published'))
    counts = {
        'states': states,
        'commands_received': int(final['sim'].num('commands_received')),
        'controller_states': int(final['controller'].num('states_received')),
        'commands': int(final['controller'].num('commands_published')),
        'updates': int(final['observer'].num('updates')),
    }
    lost = {
        'observer': counts['states'] - counts['updates'],
        'controller': counts['states'] - counts['controller_states'],
        'commands': counts['commands'] - counts['commands_received'],
    }
    recorded: Dict[str, int] = {}
    if record:
        if kind == 'ours':
            rec = next(p for p in procs if p.name == 'mcap_recorder')
            recorded = recorder_counts(rec.text())
        else:
            recorded = {k[len('recorded['):-1]: int(v) for k, v in final['recorder'].values.items()
                        if k.startswith('recorded[')}
        lost['recorder'] = sum(abs(counts[want] - recorded.get(topic, 0))
                               for topic, want in RECORDED_EXPECTED.items())
    # A negative difference (more received than published) means a foreign publisher on the
    # run's domain: counted as lost too, so that the run cannot pass.
    result = {'counts': counts, 'lost_detail': lost,
              'lost': int(sum(abs(v) for v in lost.values())),
              'exit_codes': codes, 'recorded': recorded}
    return result


def realtime_run(kind: str, config: str, rate: float, window: float, warmup: float,
                 domains: Domains, log: Callable[[str], None] = print,
                 quiet_timeout: float = 0.0, drain: float = DRAIN) -> Dict[str, object]:
    """Run one configuration at one rate; return its row (see the module docstring).

    Args:
        kind: ``'ours'`` or ``'floor'``.
        config: Key of :data:`~almega_fto_ros.bench.common.CONFIGS`.
        rate: Control rate [Hz].
        window: Measured window [s].
        warmup: Time from the first state to the window's start [s].
        domains: Source of the run's domain id.
        log: Called with the run's log line.
        quiet_timeout: Wait up to this long for a quiet machine first [s] (0: do not).
        drain: Pipeline drain after quiescing [s].
    """
    label, layout, record = CONFIGS[config]
    domain = domains()
    row: Dict[str, object] = {'config': config, 'label': label, 'kind': kind,
                              'rate_hz': float(rate), 'domain': domain}
    if quiet_timeout > 0:
        row['load_before_cores'] = wait_quiet(quiet_timeout)
    names = node_names(kind)
    with measured_run(row, 'bench_ros_', domain, names['sim'], priority=harness_priority(),
                      ok_key='passed',
                      keep_logs_as=f"{config}_{kind}_{rate:g}Hz_domain{domain}") as run:
        workdir, env, harness, procs = run.workdir, run.env, run.harness, run.procs
        spec, names = realtime_spec(kind, layout, record, rate, workdir)
        probe = Proc('stall_probe', [sys.executable, '-m', 'almega_fto_ros.bench.stall_probe',
                                     '--rate', repr(float(rate)),
                                     '--priority', str(SCHED['probe_priority']),
                                     '--out', str(workdir / 'probe.json')],
                     env, workdir / 'stall_probe.log', container=False, under_test=False)
        run.instruments.append(probe)
        start_processes(spec, env, workdir, procs, 'ours' if record else None,
                        harness.node)
        harness.snapshot = CpuSnapshots({p.name: [p.pid] for p in procs}, [probe.pid])
        first = harness.wait_record(names['sim'], lambda r: r.num('states_published') > 0,
                                    60.0, procs, 'the first state')
        w0 = harness.wait_record(names['sim'], lambda r: r.recv >= first.recv + warmup,
                                 warmup + 10.0, procs, 'the window start')
        w1 = harness.wait_record(
            names['sim'], lambda r: r.stamp >= w0.stamp + (window - 0.5) * NS,
            window + 30.0, procs, 'the window end')
        alive = all(p.alive() for p in procs)
        row.update(window_figures(w0, w1, rate))
        row.update(probe_figures(probe, workdir / 'probe.json', w0, w1, rate))
        row.update(stop_and_count(procs, harness, names, record, kind, drain))
        row['all_alive'] = alive
        judge(row, rate, alive)
    log(format_run(row))
    return row


def judge(row: Dict[str, object], rate: float, alive: bool) -> None:
    """Set the row's verdict: ``passed``, ``reason``, the excess missed slots and whether the
    issue's strict deadline figure is met."""
    reasons = []
    if not alive:
        reasons.append('a process died')
    if row['lost']:
        reasons.append(f"{row['lost']} lost ({row['lost_detail']})")
    excess = row['missed_ticks'] - row['machine_missed_ticks']
    row['excess_missed_ticks'] = excess
    row['excess_missed_fraction'] = max(excess, 0.0) / (row['window_s'] * rate)
    row['meets_strict_deadline'] = row['missed_fraction'] < MAX_MISSED_FRACTION
    if row['excess_missed_fraction'] >= MAX_EXCESS_MISSED:
        reasons.append(f"{excess:.0f} slots missed beyond the machine's "
                       f"({100 * row['excess_missed_fraction']:.1f} %)")
    row['passed'] = not reasons
    row['reason'] = '; '.join(reasons) or 'ok'


def format_run(row: Dict[str, object]) -> str:
    """Return one log line for a run."""
    if 'cpu_per_step_ms' not in row:
        return (f"{row['label']:<24} {row['kind']:<5} {row['rate_hz']:6.0f} Hz  FAILED: "
                f"{row['reason']}")
    return (f"{row['label']:<24} {row['kind']:<5} {row['rate_hz']:6.0f} Hz  "
            f"{'pass' if row['passed'] else 'FAIL'}  {row['achieved_rate_hz']:7.1f} steps/s  "
            f"{row['cpu_per_step_ms']:.3f} ms CPU/step  {row['cores']:.2f} cores  "
            f"lost {row.get('lost', '?')}  missed {row['missed_ticks']:.0f} "
            f"(machine {row.get('machine_missed_ticks', math.nan):.0f}) overruns "
            f"{row['overruns']:.0f} (machine {row.get('machine_overruns', math.nan):.0f})  "
            f"other load {row['other_load_cores']:.2f} irq {row['irq_cores']:.2f}  "
            f"({row['reason']})")


def rate_search(config: str, rates: Sequence[float], window: float, warmup: float,
                domains: Domains, log: Callable[[str], None] = print,
                quiet_timeout: float = 0.0, drain: float = DRAIN) -> List[dict]:
    """Run ours and the floor at ascending rates; each side stops at its first failure.

    In the full run (``quiet_timeout > 0``) a failure counts only when it repeats: a failed
    run is run once more (after waiting for a quiet machine) and the second run decides; both
    rows are kept, the first marked ``superseded``. One 30 s window misses 1-2 % of its slots
    to the host alone, with outliers near the 2 % criterion at any rate (the first full run
    stopped ours with the recorder at 100 Hz on 2.3 %, with 0.6 core in use).
    """
    rows = []
    going = {'floor': True, 'ours': True}
    for rate in rates:
        for kind in ('floor', 'ours'):
            if going[kind]:
                row = realtime_run(kind, config, rate, window, warmup, domains, log,
                                   quiet_timeout, drain)
                if not row['passed'] and quiet_timeout > 0:
                    row['superseded'] = True
                    rows.append(row)
                    log('  (failed: once more, the second run counts)')
                    row = realtime_run(kind, config, rate, window, warmup, domains, log,
                                       quiet_timeout, drain)
                rows.append(row)
                going[kind] = bool(row['passed'])
        if not any(going.values()):
            break
    return rows
