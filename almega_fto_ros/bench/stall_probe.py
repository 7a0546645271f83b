"""``stall_probe``: how many timer slots the machine alone takes away (no ROS, no work).

A plain Python loop that sleeps to a fixed schedule at ``--rate`` Hz and counts the slots it
misses the way an rcl timer does (a tick that starts more than one period late skips to the
next slot in phase). It runs at ``SCHED_FIFO`` priority when allowed, so that on a loaded
machine it is never delayed by the processes under test: what it still misses is taken by the
kernel or the hypervisor (on the 2-vCPU VMs used here, the host deschedules a vCPU for 10-100 ms
several times a second, so even a busy loop loses a few % of the wall time). ``bench_ros``
runs it beside every real-time run as the machine's own floor for deadline overruns.

On SIGINT/SIGTERM it writes the monotonic start time of every executed tick
(``time.monotonic()``, the same clock in every process) as one JSON list to ``--out`` and
exits 0.

Example::

    python -m almega_fto_ros.bench.stall_probe --rate 250 --out ticks.json
"""

import argparse
import json
import os
import signal
import sys
import time
from typing import Dict, List, Optional


def _realtime_priority(priority: int) -> bool:
    """Try to switch this process to SCHED_FIFO; return whether it worked."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (AttributeError, OSError):
        return False


def run(rate: float, out: str, priority: int = 10) -> int:
    """Tick at ``rate`` until SIGINT/SIGTERM, then write the tick times to ``out``.

    Args:
        rate: Tick rate [Hz].
        out: Output JSON file (list of tick start times [s], monotonic clock).
        priority: SCHED_FIFO priority (1-99; ignored when not permitted).

    Returns:
        The exit status (0).
    """
    stop = []
    signal.signal(signal.SIGINT, lambda s, f: stop.append(s))
    signal.signal(signal.SIGTERM, lambda s, f: stop.append(s))
    fifo = _realtime_priority(priority)
    period = 1.0 / rate
    ticks: List[float] = []
    overruns: List[float] = []
    t0 = time.monotonic()
    slot = 1
    while not stop:
        due = t0 + slot * period
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
            now = time.monotonic()
        ticks.append(now)
        if now - due > period:
            overruns.append(now)  # this tick started more than one period late
        # rcl's rule: the next slot in phase after now (skip the ones already past)
        slot = max(slot + 1, int((now - t0) / period) + 1)
    with open(out, 'w') as f:
        json.dump({'rate_hz': rate, 'sched_fifo': fifo, 'start': t0, 'ticks': ticks,
                   'overruns': overruns}, f)
    return 0


def window_counts(data: dict, t_start: float, t_end: float) -> Dict[str, float]:
    """Return the probe's figures between two monotonic times [s].

    Args:
        data: The probe's JSON output.
        t_start: Window start (monotonic clock) [s].
        t_end: Window end [s].

    Returns:
        ``ticks`` executed, ``expected`` slots, ``missed`` slots (expected - ticks) and
        ``overruns`` (ticks that started more than one period late).
    """
    executed = sum(1 for t in data['ticks'] if t_start < t <= t_end)
    expected = (t_end - t_start) * data['rate_hz']
    return {'ticks': executed, 'expected': expected, 'missed': expected - executed,
            'overruns': sum(1 for t in data['overruns'] if t_start < t <= t_end)}


def main(argv: Optional[List[str]] = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(prog='stall_probe', description=__doc__.split('\n\n')[0])
    ap.add_argument('--rate', type=float, required=True, help='tick rate [Hz]')
    ap.add_argument('--out', required=True, help='JSON file written on SIGINT/SIGTERM')
    ap.add_argument('--priority', type=int, default=10, help='SCHED_FIFO priority (1-99)')
    args = ap.parse_args(argv)
    if not args.rate > 0:
        print('stall_probe: error: --rate > 0 expected', file=sys.stderr)
        return 2
    return run(args.rate, args.out, args.priority)


if __name__ == '__main__':
    sys.exit(main())
