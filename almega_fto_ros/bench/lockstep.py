"""Lockstep throughput: simulated seconds per wall second of the system in lockstep.

Section ``lockstep`` of ``bench_ros``: simulated seconds per wall second of ``bringup --mode
lockstep`` on ``paper_table1`` at 1 kHz (and with ``--record``, the main job's configuration,
and the composed container), from the simulator's ``first state published`` log line to its
``run complete`` line (start-up excluded; both carry the rclpy log time stamp), with the CPU
per step of the node processes (not bringup's supervisor) sampled every 50 ms.
"""

import math
import re
import sys
import time
from typing import Callable, Dict, List, Optional, Tuple

from .accounting import CpuSnapshots, cpu_between
from .common import NS, OURS, BenchError
from .harness import Harness, Run, measured_run
from .processes import Domains, Proc, container_cmd, group_pids
from .topology import our_params

#: Lockstep runs: key -> label.
LOCKSTEP_RUNS = {
    'bringup': 'bringup --mode lockstep (3 processes)',
    'bringup_record': 'bringup --mode lockstep --record (main job)',
    'composed': 'composed container, lockstep',
}
COMPLETE = re.compile(r'\[(\d+\.\d+)\] \[almega_sim\]: run complete: (\d+) steps, t = (\S+) s')
FIRST_STATE = re.compile(r'\[(\d+\.\d+)\] \[almega_sim\]: first state published')


def lockstep_run(which: str, duration: float, domains: Domains,
                 log: Callable[[str], None] = print) -> Dict[str, object]:
    """Run the system in lockstep on paper_table1 for ``duration`` simulated seconds.

    Args:
        which: Key of :data:`LOCKSTEP_RUNS`.
        duration: Simulated seconds [s].
        domains: Source of the run's domain id.
        log: Called with the run's log line.

    Returns:
        The row: ``x_real_time``, ``steps_per_s``, ``steps``, ``cpu_per_step_ms``,
        ``cores``, ``other_load_cores``, ``irq_cores`` (NaN without two CPU samples inside
        the run), ``start_from``; ``ok`` (and ``reason`` when not).
    """
    domain = domains()
    row: Dict[str, object] = {'run': which, 'label': LOCKSTEP_RUNS[which],
                              'duration_s': duration, 'domain': domain}
    with measured_run(row, 'bench_ros_ls_', domain, OURS['sim']) as run:
        proc = _start(which, duration, domain, run)
        to_mono = time.monotonic() - time.time()  # system clock -> monotonic [s]
        samples = _sample_cpu(proc, 1 if which == 'composed' else
                              3 + (which == 'bringup_record'), duration)
        code = proc.wait(10.0)
        if code is None:
            raise BenchError('the lockstep run did not end')
        text = proc.text()
        match = COMPLETE.search(text)
        if code != 0 or not match:
            raise BenchError(f'the run ended with {code} without "run complete": '
                             + text[-600:].replace('\n', ' | '))
        t_end, steps_end, sim_end = float(match.group(1)), int(match.group(2)), \
            float(match.group(3))
        t_start, sim_first, steps_first = _start_time(text, run.harness, row)
        wall = t_end - t_start
        row['x_real_time'] = (sim_end - sim_first) / wall
        row['steps_per_s'] = (steps_end - steps_first) / wall
        row['steps'] = steps_end
        t_a, t_b = t_start + to_mono, t_end + to_mono
        inside = [x for x in samples if t_a <= x[0] <= t_b]
        if len(inside) >= 2 and inside[-1][0] > inside[0][0]:
            (ta, a), (tb, b) = inside[0], inside[-1]
            cpu, _, other, irq = cpu_between(a, b)
            row['cpu_per_step_ms'] = 1e3 * cpu / ((tb - ta) * row['steps_per_s'])
            row['cores'] = cpu / (tb - ta)
            row['other_load_cores'] = other / (tb - ta)
            row['irq_cores'] = irq / (tb - ta)
        else:
            row['cpu_per_step_ms'] = row['cores'] = math.nan
            row['other_load_cores'] = row['irq_cores'] = math.nan
        row['ok'] = True
    if row.get('ok'):
        log(f"lockstep {which}: {row['x_real_time']:.3f} x real time "
            f"({row['steps_per_s']:.0f} steps/s), {row['cpu_per_step_ms']:.3f} ms CPU/step")
    else:
        log(f"lockstep {which}: FAILED: {row.get('reason')}")
    return row


def _start(which: str, duration: float, domain: int, run: Run) -> Proc:
    """Start the run's one process (the container, or ``bringup``) into ``run.procs``."""
    if which == 'composed':
        params, _ = our_params(run.workdir, mode='lockstep', duration=float(duration))
        proc = Proc('composed', container_cmd(['observer', 'controller', 'sim'], params),
                    run.env, run.workdir / 'composed.log')
    else:
        cmd = [sys.executable, '-m', 'almega_fto_ros.cli.bringup', '--mode', 'lockstep',
               '--duration', repr(duration), '--no-status', '--domain-id', str(domain)]
        if which == 'bringup_record':
            cmd += ['--record', str(run.workdir / 'lockstep.mcap')]
        proc = Proc(which, cmd, run.env, run.workdir / 'bringup.log', container=False)
    run.procs.append(proc)
    return proc


def _sample_cpu(proc: Proc, expected: int, duration: float) -> List[Tuple[float, dict]]:
    """Sample the CPU of the run's node processes every 50 ms until ``proc`` ends.

    Every node exists once the simulator reports (bringup starts it last); the CPU is that of
    the nodes (and the recorder), not of bringup's supervising process: the process group is
    scanned until it holds ``expected`` processes besides ``proc`` (``proc`` itself when
    ``expected`` is 1: the container).

    Returns:
        ``(monotonic time [s], CPU snapshot)`` pairs.
    """
    snap: Optional[CpuSnapshots] = None
    samples = []
    end = time.monotonic() + duration * 20 + 120
    scans = 0
    while proc.alive() and time.monotonic() < end:
        if snap is None and scans % 5 == 0:
            pids = [p for p in group_pids(proc.pid) if p != proc.pid or expected == 1]
            if len(pids) >= expected:
                snap = CpuSnapshots({str(p): [p] for p in pids})
        scans += 1
        if snap is not None:
            samples.append((time.monotonic(), snap()))
        time.sleep(0.05)
    return samples


def _start_time(text: str, harness: Harness, row: Dict[str, object]
                ) -> Tuple[float, float, float]:
    """Return the run's start: wall time [s, system clock], simulated time [s], steps.

    The simulator's "first state published" log line (t = 0), else its first diagnostics
    message with steps > 0; ``row['start_from']`` says which.

    Raises:
        BenchError: Neither is there.
    """
    start = FIRST_STATE.search(text)
    if start:
        row['start_from'] = 'first-state log line'
        return float(start.group(1)), 0.0, 0.0
    firsts = [r for r in harness.of(OURS['sim']) if r.num('steps') > 0]
    if not firsts:
        raise BenchError('no start time: neither a "first state published" line '
                         'nor a diagnostics message during the run')
    row['start_from'] = 'first diagnostics message'
    return firsts[0].stamp / NS, firsts[0].num('sim_time'), firsts[0].num('steps')
