"""CPU and stall accounting of the ROS benchmark.

- CPU of a process: ``utime + stime`` of ``/proc/<pid>/stat`` (all its threads); of the
  machine: the same of every process, and their reaped children's (:func:`processes_cpu_s`),
  with ``/proc/stat``'s irq + softirq apart (the loopback network of DDS is partly there,
  charged to no process). :class:`CpuSnapshots` reads them
  together; :func:`cpu_between` turns two snapshots into the run's CPU, per process, the
  other processes' ("other load") and the interrupts'.
- The window of a real-time run (:func:`window_figures`): steps, timer slots without a step
  (rcl skips the slots already past when a tick starts more than one period late, so
  ``rate * elapsed - steps`` is the number of periods without a step), the simulator's own
  overrun counter, CPU per step.
- The machine's own stalls (:func:`probe_figures`): the slots the stall probe
  (:mod:`almega_fto_ros.bench.stall_probe`, no ROS) missed in the same window.
"""

import json
import math
import os
import signal
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from .common import NS, QUIET_LOAD, BenchError
from .harness import Record
from .processes import Proc, proc_stats

CLK_TCK = os.sysconf('SC_CLK_TCK')


def proc_cpu_s(pid: int) -> Optional[float]:
    """Return utime + stime of process ``pid`` (all its threads) [s], None if it is gone."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            text = f.read()
    except OSError:
        return None
    fields = text[text.rindex(')') + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def processes_cpu_s() -> float:
    """Return the CPU time every process of the machine has spent since boot [s]: of each
    process in ``/proc`` its own ``utime + stime`` (all its threads, kernel threads too) and
    its reaped children's ``cutime + cstime`` (a process that has exited is in the times of
    the one that reaped it, at worst init's).

    Not ``/proc/stat``'s user + nice + system: those are samples of what runs at each tick,
    and on this VM they were off by a factor 0.5 to 2 over 11 s of a 250 Hz ROS system
    (2.8 s and 13.3 s for 6.1 s and 7.4 s of the processes' CPU, 2026-12-25), the periodic
    wake-ups aliasing with the tick; a process's times are the scheduler's runtime (2 ms to
    read them all here).
    """
    # a process gone meanwhile is skipped: its times are its reaper's now
    return sum(int(f[11]) + int(f[12]) + int(f[13]) + int(f[14])
               for _, f in proc_stats()) / CLK_TCK


def machine_busy_s() -> Tuple[float, float]:
    """Return the CPU time the whole machine spent since boot, all cores [s]: in processes
    (:func:`processes_cpu_s`) and in interrupts (``/proc/stat``'s irq + softirq: the loopback
    network of DDS is partly there, charged to no process)."""
    with open('/proc/stat') as f:
        parts = f.readline().split()[1:]
    irq, softirq = (int(x) for x in parts[5:7])
    return processes_cpu_s(), (irq + softirq) / CLK_TCK


class CpuSnapshots:
    """Reads the CPU time of the run's processes, of the machine and of the instruments.

    Args:
        procs: ``{label: [pid, ...]}`` of the processes under test.
        instruments: Pids of the measuring processes (this tool is always one): neither the
            run nor "other load".
    """

    def __init__(self, procs: Dict[str, List[int]], instruments: Sequence[int] = ()) -> None:
        self.procs = procs
        self.instruments = [os.getpid()] + list(instruments)
        self.last: Dict[int, float] = {}

    def _cpu(self, pid: int) -> float:
        cpu = proc_cpu_s(pid)
        if cpu is None:
            cpu = self.last.get(pid, 0.0)
        self.last[pid] = cpu
        return cpu

    def __call__(self) -> dict:
        """Return ``{'procs': {label: s}, 'machine': (busy s, irq s), 'instruments': s}``."""
        per = {name: sum(self._cpu(pid) for pid in pids) for name, pids in self.procs.items()}
        return {'procs': per, 'machine': machine_busy_s(),
                'instruments': sum(self._cpu(pid) for pid in self.instruments)}


def cpu_between(a: dict, b: dict) -> Tuple[float, Dict[str, float], float, float]:
    """Return the CPU time from snapshot a to b [s]: of the run, per process of the run, of the
    other processes of the machine, and in interrupts (machine-wide)."""
    per = {k: b['procs'][k] - a['procs'][k] for k in a['procs']}
    ours = sum(per.values())
    other = (b['machine'][0] - a['machine'][0]) - ours - (b['instruments'] - a['instruments'])
    return ours, per, max(other, 0.0), b['machine'][1] - a['machine'][1]


def wait_quiet(timeout: float, limit: float = QUIET_LOAD) -> float:
    """Wait until the other processes of the machine use less than ``limit`` cores over one
    second (at most ``timeout`` seconds); return the last load measured [cores]."""
    end = time.monotonic() + timeout
    me = os.getpid()
    while True:
        busy0, me0 = machine_busy_s()[0], proc_cpu_s(me) or 0.0
        time.sleep(1.0)
        load = (machine_busy_s()[0] - busy0) - ((proc_cpu_s(me) or 0.0) - me0)
        if load < limit or time.monotonic() >= end:
            return load


def window_figures(w0: Record, w1: Record, rate: float) -> Dict[str, object]:
    """Return the steps, missed slots and CPU figures of the window from w0 to w1.

    Args:
        w0, w1: The simulator's diagnostics records that bound the window (with their CPU
            snapshots).
        rate: Control rate [Hz].
    """
    elapsed = (w1.stamp - w0.stamp) / NS
    steps = w1.num('steps') - w0.num('steps')
    expected = elapsed * rate
    missed = expected - steps
    cpu, per, other, irq = cpu_between(w0.cpu, w1.cpu)
    # The simulator's own deadline counter, when it has one (ticks > 1 period late).
    overruns = w1.num('overruns') - w0.num('overruns')
    return {
        'overruns': overruns, 'overrun_fraction': overruns / steps if steps > 0 else math.nan,
        'window_s': elapsed, 'steps': steps, 'achieved_rate_hz': steps / elapsed,
        'missed_ticks': max(missed, 0.0),
        'missed_fraction': max(missed - 1.0, 0.0) / expected,
        'cpu_s': cpu, 'cores': cpu / elapsed,
        'cpu_per_step_ms': 1e3 * cpu / steps if steps > 0 else math.nan,
        'cores_per_process': {k: v / elapsed for k, v in per.items()},
        'other_load_cores': other / elapsed, 'irq_cores': irq / elapsed,
    }


def probe_figures(probe: Proc, path: Path, w0: Record, w1: Record,
                  rate: float) -> Dict[str, object]:
    """Stop the stall probe; return its missed slots over the window (receive times of the
    two diagnostics that bound it, monotonic clock).

    Raises:
        BenchError: The probe did not exit cleanly or wrote no ticks.
    """
    from .stall_probe import window_counts
    probe.signal(signal.SIGINT)
    if probe.wait(10.0) != 0 or not path.is_file():
        raise BenchError('the stall probe did not finish: ' + probe.text()[-300:])
    data = json.loads(path.read_text())
    c = window_counts(data, w0.recv, w1.recv)
    return {'machine_missed_ticks': max(c['missed'], 0.0),
            'machine_missed_fraction': max(c['missed'] - 1.0, 0.0) / c['expected'],
            'machine_overruns': c['overruns'],
            'machine_overrun_fraction': c['overruns'] / max(c['ticks'], 1),
            'machine_probe_fifo': bool(data['sched_fifo'])}
