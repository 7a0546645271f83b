"""Start-up time of ``bringup --record``: from its children's start to the first state.

Section ``startup`` of ``bench_ros``. One run is ``bringup --mode MODE --duration 1
--no-status --record BAG`` on ``paper_table1`` at its default rate; measured:

- ``children_to_first_s`` [s]: from the start of bringup's first child process (its start
  time in ``/proc``, read while the run goes on) to the simulator's first state (the rclpy log
  time stamp of its ``first state published`` line): the start-up the user waits for, the
  processes' imports included. Target: <= :data:`TARGET_STARTUP_S`;
- ``launch_to_first_s`` [s]: from the launch of ``bringup`` itself (its own imports and
  option checks too) to the first state;
- ``states_recorded``: the ``/joint_states`` messages in the bag (its summary), and
  ``states_expected`` = rate x duration + 1 (the initial state): in lockstep they are equal,
  in real time a few more are published while the run stops.

The figure depends on how busy the machine is (the processes' imports take most of it): the
row carries the load average at its start and at its end.
"""

import os
import re
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

from ..core.params import REALTIME_RATE
from .common import OURS, BenchError
from .harness import measured_run
from .processes import Domains, Proc, group_pids

#: Start-up runs: key -> (mode, label).
STARTUP_RUNS = {
    'realtime_record': ('realtime', 'bringup --record, real time'),
    'lockstep_record': ('lockstep', 'bringup --record, lockstep'),
}
#: Target: the first state at most this long after bringup's children start [s].
TARGET_STARTUP_S = 1.5
#: The runs' ``--duration`` [s] (simulated: in both modes it counts from the first state).
STARTUP_DURATION = 1.0
#: The simulator's first state (its rclpy log time stamp, system clock [s]).
FIRST_STATE = re.compile(r'\[(\d+\.\d+)\] \[almega_sim\]: first state published')
#: paper_table1's rate in lockstep (its params file) [Hz].
LOCKSTEP_RATE = 1000.0


def process_start_time(pid: int) -> Optional[float]:
    """Return when process ``pid`` started [s, system clock] (None if it is gone).

    ``/proc/PID/stat`` gives the start in clock ticks since boot, ``/proc/uptime`` the time
    since boot now (both to 10 ms)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            text = f.read()
        with open('/proc/uptime') as f:
            uptime = float(f.read().split()[0])
    except OSError:
        return None
    ticks = int(text[text.rindex(')') + 2:].split()[19])
    return time.time() - (uptime - ticks / os.sysconf('SC_CLK_TCK'))


def startup_run(which: str, domains: Domains, log: Callable[[str], None] = print,
                duration: float = STARTUP_DURATION) -> Dict[str, object]:
    """Run ``bringup --record`` once in the mode of ``which``; return the row (module doc).

    Returns:
        The row: ``children_to_first_s``, ``launch_to_first_s``, ``states_recorded``,
        ``states_expected``, ``loadavg``, ``loadavg_end``, ``ok`` (and ``reason``).
    """
    mode, label = STARTUP_RUNS[which]
    domain = domains()
    rate = REALTIME_RATE if mode == 'realtime' else LOCKSTEP_RATE
    row: Dict[str, object] = {'run': which, 'label': label, 'mode': mode, 'domain': domain,
                              'duration_s': duration, 'rate_hz': float(rate),
                              'loadavg': os.getloadavg()[0]}
    with measured_run(row, 'bench_ros_su_', domain, OURS['sim']) as run:
        bag = run.workdir / 'startup.mcap'
        cmd = [sys.executable, '-m', 'almega_fto_ros.cli.bringup', '--mode', mode,
               '--duration', repr(duration), '--no-status', '--domain-id', str(domain),
               '--record', str(bag)]
        launched = time.time()
        proc = Proc('bringup', cmd, run.env, run.workdir / 'bringup.log', container=False)
        run.procs.append(proc)
        starts: Dict[int, float] = {}
        end = time.monotonic() + 120.0
        while proc.alive() and time.monotonic() < end:
            for pid in group_pids(proc.pid):
                if pid != proc.pid and pid not in starts:
                    started = process_start_time(pid)
                    if started is not None:
                        starts[pid] = started
            time.sleep(0.02)
        code = proc.wait(10.0)
        text = proc.text()
        match = FIRST_STATE.search(text)
        if code != 0 or not match or not starts:
            raise BenchError(f'bringup ended with {code}, first state '
                             f'{"seen" if match else "not seen"}, {len(starts)} children: '
                             + text[-600:].replace('\n', ' / '))
        first = float(match.group(1))
        row['children_to_first_s'] = first - min(starts.values())
        row['launch_to_first_s'] = first - launched
        row['children'] = len(starts)
        row['states_recorded'] = joint_states_in(bag)
        row['states_expected'] = int(round(rate * duration)) + 1
        row['loadavg_end'] = os.getloadavg()[0]
        row['ok'] = True
    if row.get('ok'):
        log(f"start-up {which}: first state {row['children_to_first_s']:.2f} s after the "
            f"children start ({row['launch_to_first_s']:.2f} s after the launch), "
            f"{row['states_recorded']} states recorded of {row['states_expected']}")
    else:
        log(f"start-up {which}: FAILED: {row.get('reason')}")
    return row


def joint_states_in(bag: Path) -> int:
    """Return the ``/joint_states`` messages of a finished bag (its summary's statistics)."""
    from mcap.reader import make_reader
    with open(bag, 'rb') as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise BenchError(f'{bag} has no summary')
    counts = summary.statistics.channel_message_counts
    return sum(counts.get(cid, 0) for cid, c in summary.channels.items()
               if c.topic == '/joint_states')


def summarize_startup(rows: List[Dict[str, object]]) -> List[Dict[str, object]]:
    """Return one summary per run kind: the median, lowest and highest start-up [s] of its
    measured runs, against :data:`TARGET_STARTUP_S`."""
    out = []
    for which, (_, label) in STARTUP_RUNS.items():
        values = [r['children_to_first_s'] for r in rows if r['run'] == which and r.get('ok')]
        if values:
            out.append({'run': which, 'label': label, 'runs': len(values),
                        'median_s': statistics.median(values), 'min_s': min(values),
                        'max_s': max(values), 'target_s': TARGET_STARTUP_S,
                        'met': statistics.median(values) <= TARGET_STARTUP_S})
    return out


def render(rows: List[Dict[str, object]], summary: List[Dict[str, object]]) -> str:
    """Return the Markdown of the start-up runs: one line per run, then the medians."""
    lines = [f'Target: the first state <= {TARGET_STARTUP_S:g} s after the children start '
             '(median of the runs).', '',
             '| run | children -> first state [s] | launch -> first state [s] | '
             'states recorded / expected | load average (start, end) |',
             '|---|---:|---:|---:|---|']
    for r in rows:
        if r.get('ok'):
            lines.append(f"| {r['label']} | {r['children_to_first_s']:.2f} | "
                         f"{r['launch_to_first_s']:.2f} | {r['states_recorded']} / "
                         f"{r['states_expected']} | {r['loadavg']:.1f}, "
                         f"{r['loadavg_end']:.1f} |")
        else:
            reason = str(r.get('reason')).replace('|', '/')
            lines.append(f"| {r['label']} | failed: {reason} | - | - | {r['loadavg']:.1f} |")
    for s in summary:
        lines.append(f"| {s['label']}: median of {s['runs']} | {s['median_s']:.2f} | - | - | "
                     f"target {'met' if s['met'] else 'missed'} (range {s['min_s']:.2f} to "
                     f"{s['max_s']:.2f} s) |")
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    """``python -m almega_fto_ros.bench.startup [RUNS [DURATION [KIND,...]]]``: RUNS runs of
    each kind (default 3, every kind of :data:`STARTUP_RUNS`) with ``--duration DURATION``
    (default :data:`STARTUP_DURATION`), one line each and the medians (normal scheduling)."""
    argv = list(argv or [])
    runs = int(argv[0]) if argv else 3
    duration = float(argv[1]) if len(argv) > 1 else STARTUP_DURATION
    kinds = argv[2].split(',') if len(argv) > 2 else list(STARTUP_RUNS)
    domains = Domains()
    rows = [startup_run(which, domains, duration=duration) for _ in range(runs)
            for which in kinds]
    for s in summarize_startup(rows):
        print(f"{s['label']}: median {s['median_s']:.2f} s ({s['min_s']:.2f}-{s['max_s']:.2f} "
              f"s, {s['runs']} runs), target <= {s['target_s']:g} s: "
              f"{'met' if s['met'] else 'missed'}")
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
