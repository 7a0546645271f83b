"""Soak test of the real-time ROS system: memory, message loss and deadline overruns.

Runs ``bringup`` in real time (default 250 Hz, the paper scenario, the status line on) with
``--record`` for a given time, samples every second the resident memory (``VmRSS`` of
``/proc/<pid>/status``) and the CPU time of bringup and of each child, stops bringup with
SIGINT, and compares what the simulator says it published (its ``final counts:`` log line)
with what the recorder wrote (the bag's Statistics record). Prints a table and, with
``--json``, writes the figures.

Usage (from the repository root, in the project's environment)::

    python test/soak.py --minutes 10
    python test/soak.py --seconds 30 --json out/soak.json --set effort_controller.ki=0.0

The pass/fail bounds (exit status 1 when one is exceeded) are the module constants
:data:`RSS_GROWTH_BOUND_KB`, :data:`OVERRUN_RATE_BOUND` and "no message lost";
``test/ros/test_robustness.py`` runs a short version with the same code.
"""

import argparse
import json
import os
import re
import signal
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

sys.path.insert(0, str(Path(__file__).resolve().parent))

from almega_fto_ros.bench.accounting import machine_busy_s  # noqa: E402
from rostest import IDLE_LOAD, ros_env, start, stop, unique_domain  # noqa: E402

#: Resident-memory growth allowed per process after the warm-up [kB].
RSS_GROWTH_BOUND_KB = 5 * 1024
#: Largest allowed fraction of simulator ticks that start more than one period late.
OVERRUN_RATE_BOUND = 0.10
#: Cores that processes outside the run may take before the real-time bounds are relaxed:
#: on an otherwise idle machine the simulator must sustain RATE_FRACTION of its rate with at
#: most OVERRUN_RATE_BOUND of its ticks late; with more load (a busy laptop, CI's load mode)
#: the rate and the deadlines are the machine's, and the bounds are those of LOADED_BOUNDS
#: (the system keeps running; what must not change under load is memory and loss).
#: (IDLE_LOAD: rostest's, the idle claims' one threshold.)
RATE_FRACTION = 0.8
LOADED_BOUNDS = (0.4, 0.5)
#: Time after the first state before the memory baseline is taken [s].
WARMUP = 5.0
#: Topics with one message per simulator state.
PER_STATE_TOPICS = ('/joint_states', '/almega_sim/true_disturbance')
STARTED = re.compile(r'\[bringup\] started (.*); mode')
PID = re.compile(r'(\w+) \(pid (\d+)\)')
FINAL = re.compile(r'\[almega_sim\].*final counts: (.*)$', re.M)
FIRST_STATE = '[almega_sim]'  # followed by 'first state published'
CLK_TCK = os.sysconf('SC_CLK_TCK')


@dataclass
class SoakResult:
    """What one soak run measured.

    Attributes:
        seconds: Length of the run after the first state [s].
        exit_code: bringup's exit status.
        stop_seconds: From the stop signal until bringup exited [s].
        survivors: Child pids still alive after bringup exited (should be empty).
        pids: ``{name: pid}`` of bringup and its children.
        rss_kb: ``{name: [(t [s after the first state], VmRSS [kB])]}``.
        cpu_s: ``{name: CPU time user+system over the run [s]}``.
        sim_counts: The simulator's ``final counts`` (``{key: value}``).
        bag_counts: ``{topic: messages}`` from the bag's Statistics (empty if unfinished).
        bag_complete: Whether the bag has its summary and Statistics record.
        log: bringup's output.
        other_load: Cores used by processes outside the run during it (every process's CPU,
            ``accounting.machine_busy_s``, minus the run's processes and this one) [cores].
    """

    seconds: float
    exit_code: Optional[int] = None
    stop_seconds: float = float('nan')
    survivors: List[int] = field(default_factory=list)
    pids: Dict[str, int] = field(default_factory=dict)
    rss_kb: Dict[str, List[Tuple[float, int]]] = field(default_factory=dict)
    cpu_s: Dict[str, float] = field(default_factory=dict)
    sim_counts: Dict[str, str] = field(default_factory=dict)
    bag_counts: Dict[str, int] = field(default_factory=dict)
    bag_complete: bool = False
    log: str = ''
    other_load: float = float('nan')

    def realtime_bounds(self) -> Tuple[float, float]:
        """Return (smallest fraction of the nominal rate, largest overrun rate) that this
        run must meet, given the load other processes put on the machine (see IDLE_LOAD)."""
        if self.other_load < IDLE_LOAD:
            return RATE_FRACTION, OVERRUN_RATE_BOUND
        return LOADED_BOUNDS

    def rss_growth_kb(self, warmup: float = WARMUP) -> Dict[str, int]:
        """Return each process's VmRSS growth after ``warmup`` [kB].

        Growth = mean of the last three samples minus the mean of the first three samples
        taken after the warm-up (robust to one-sample allocator swings).
        """
        growth = {}
        for name, samples in self.rss_kb.items():
            values = [kb for t, kb in samples if t >= warmup]
            if len(values) >= 6:
                growth[name] = int(round(sum(values[-3:]) / 3 - sum(values[:3]) / 3))
        return growth

    def overrun_rate(self) -> float:
        """Return the simulator's overrun rate (ticks > one period late / ticks)."""
        return float(self.sim_counts.get('overrun_rate', 'nan'))

    def states_published(self) -> int:
        """Return the states the simulator published (its final counts; -1 if missing)."""
        return int(self.sim_counts.get('states_published', -1))

    def lost(self) -> Dict[str, int]:
        """Return ``{topic: states published - messages recorded}`` per per-state topic."""
        published = self.states_published()
        return {t: published - self.bag_counts.get(t, 0) for t in PER_STATE_TOPICS}


def rss_kb(pid: int) -> Optional[int]:
    """Return the resident memory of a process [kB] (None if it is gone)."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def cpu_seconds(pid: int) -> Optional[float]:
    """Return the CPU time (user + system) of a process [s] (None if it is gone)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def alive(pid: int) -> bool:
    """Return whether a process exists and is not a zombie."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def child_pids(log: str) -> Dict[str, int]:
    """Return ``{name: pid}`` from bringup's ``started ... (pid N)`` line."""
    match = STARTED.search(log)
    return {} if match is None else {n: int(p) for n, p in PID.findall(match.group(1))}


def parse_counts(text: str) -> Dict[str, str]:
    """Return the ``key=value`` pairs of the simulator's last ``final counts:`` line."""
    lines = FINAL.findall(text)
    return dict(item.split('=', 1) for item in lines[-1].split()) if lines else {}


def bag_counts(path: Path) -> Tuple[bool, Dict[str, int]]:
    """Return (complete, ``{topic: messages}``) from a bag's summary."""
    from mcap.reader import make_reader
    try:
        with open(path, 'rb') as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001  (an unfinished or missing file)
        return False, {}
    if summary is None or summary.statistics is None:
        return False, {}
    st = summary.statistics
    return True, {c.topic: st.channel_message_counts.get(cid, 0)
                  for cid, c in summary.channels.items()}


def wait_for(predicate, timeout: float, proc=None, period: float = 0.05) -> bool:
    """Wait until ``predicate()`` is true (False on timeout or when ``proc`` exited)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        if proc is not None and proc.poll() is not None:
            return predicate()
        time.sleep(period)
    return False


def run_soak(seconds: float, workdir: Path, *, args: Sequence[str] = (),
             env: Optional[Dict[str, str]] = None, stop_signal: int = signal.SIGINT,
             start_timeout: float = 60.0, on_started=None) -> SoakResult:
    """Run bringup in real time with ``--record`` for ``seconds`` after its first state.

    Args:
        seconds: Run length after the simulator's first state [s].
        workdir: Where the bag (``soak.mcap``) and the log (``bringup.log``) go.
        args: Extra bringup arguments (``--rate``, ``--set``, ``--no-status``...).
        env: The environment (default: a fresh localhost-only domain).
        stop_signal: Sent to bringup's pid (not its group) to stop the run.
        start_timeout: Give up if the first state is not published by then [s].
        on_started: Called with (result, proc) once the pids are known (e.g. to read
            ``/proc/<pid>/environ``).

    Returns:
        The measurements (also when the run failed: then ``exit_code`` tells).
    """
    workdir.mkdir(parents=True, exist_ok=True)
    bag = workdir / 'soak.mcap'
    log_path = workdir / 'bringup.log'
    env = ros_env(unique_domain()) if env is None else env
    result = SoakResult(seconds=seconds)
    proc = start(['-m', 'almega_fto_ros.cli.bringup', '--record', str(bag), *args],
                 env, log_path)

    def log() -> str:
        return log_path.read_text(errors='replace')

    try:
        first = wait_for(lambda: 'first state published' in log(), start_timeout, proc)
        result.pids = {'bringup': proc.pid, **child_pids(log())}
        if not first or len(result.pids) < 5:
            return result
        if on_started is not None:
            on_started(result, proc)
        cpu0 = {n: cpu_seconds(p) for n, p in result.pids.items()}
        busy0, own0 = sum(machine_busy_s()), time.process_time()
        t0 = time.monotonic()
        result.rss_kb = {n: [] for n in result.pids}
        while proc.poll() is None and time.monotonic() - t0 < seconds:
            now = time.monotonic() - t0
            for name, pid in result.pids.items():
                kb = rss_kb(pid)
                if kb is not None:
                    result.rss_kb[name].append((round(now, 2), kb))
            time.sleep(max(0.0, 1.0 - (time.monotonic() - t0 - now)))
        for name, pid in result.pids.items():
            c1 = cpu_seconds(pid)
            if c1 is not None and cpu0.get(name) is not None:
                result.cpu_s[name] = round(c1 - cpu0[name], 2)
        window = time.monotonic() - t0
        others = (sum(machine_busy_s()) - busy0 - sum(result.cpu_s.values())
                  - (time.process_time() - own0))
        result.other_load = round(max(others, 0.0) / max(window, 1e-9), 2)
        t_stop = time.monotonic()
        if proc.poll() is None:
            os.kill(proc.pid, stop_signal)
        try:
            proc.wait(30)
        except Exception:  # noqa: BLE001  (subprocess.TimeoutExpired: stop() below kills)
            pass
        result.stop_seconds = round(time.monotonic() - t_stop, 3)
        result.survivors = [p for n, p in result.pids.items() if n != 'bringup' and alive(p)]
    finally:
        result.exit_code = stop(proc)
        text = log()
        result.log = text
        result.sim_counts = parse_counts(text)
        result.bag_complete, result.bag_counts = bag_counts(bag)
    return result


def failures(result: SoakResult) -> List[str]:
    """Return the bounds a soak result violates (empty: it passed)."""
    out = []
    if result.exit_code != 0:
        out.append(f'bringup exit status {result.exit_code}')
    if result.survivors:
        out.append(f'children alive after bringup exited: {result.survivors}')
    if not result.bag_complete:
        out.append('the bag is not finished')
    for name, kb in result.rss_growth_kb().items():
        if kb > RSS_GROWTH_BOUND_KB:
            out.append(f'{name} VmRSS grew {kb} kB (bound {RSS_GROWTH_BOUND_KB} kB)')
    _, overrun_bound = result.realtime_bounds()
    if not result.overrun_rate() <= overrun_bound:
        out.append(f'overrun rate {result.overrun_rate()} (bound {overrun_bound}, other '
                   f'load {result.other_load} cores)')
    lost = {t: n for t, n in result.lost().items() if n != 0}
    if result.states_published() < 0 or lost:
        out.append(f'states published {result.states_published()}, lost per topic {lost}')
    return out


def report(result: SoakResult) -> str:
    """Return the human-readable summary of a soak run."""
    lines = [f'soak: {result.seconds:g} s after the first state; bringup exit '
             f'{result.exit_code}; stopped in {result.stop_seconds:g} s; survivors '
             f'{result.survivors or "none"}; other load {result.other_load:g} cores']
    growth = result.rss_growth_kb()
    lines.append(f'{"process":18s} {"pid":>7s} {"VmRSS start":>12s} {"VmRSS end":>10s} '
                 f'{"growth":>9s} {"CPU":>7s}')
    for name, pid in result.pids.items():
        samples = result.rss_kb.get(name) or [(0, 0)]
        cpu = result.cpu_s.get(name)
        core = f'{cpu / result.seconds * 100:5.1f} %' if cpu is not None else '    ?'
        lines.append(f'{name:18s} {pid:7d} {samples[0][1]:9d} kB {samples[-1][1]:7d} kB '
                     f'{growth.get(name, 0):6d} kB {core}')
    c = result.sim_counts
    lines.append(f'simulator: states_published {c.get("states_published")}, ticks '
                 f'{c.get("ticks")}, overruns {c.get("overruns")} (rate '
                 f'{c.get("overrun_rate")}), missed periods {c.get("missed_periods")}, max '
                 f'lateness {c.get("max_lateness_ms")} ms, wall rate {c.get("wall_rate_hz")} '
                 f'Hz, watchdog trips {c.get("watchdog_trips")}, saturated steps '
                 f'{c.get("saturated_steps")}')
    lines.append('bag: ' + ('complete' if result.bag_complete else 'NOT finished') + '; '
                 + ', '.join(f'{t} {result.bag_counts.get(t, 0)} (lost {n})'
                             for t, n in result.lost().items()))
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    """Command line: run one soak, print the summary, exit 1 if a bound is exceeded."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    length = ap.add_mutually_exclusive_group()
    length.add_argument('--minutes', type=float, help='run length after the first state')
    length.add_argument('--seconds', type=float, help='run length after the first state')
    ap.add_argument('--rate', type=float, help='control rate [Hz] (default: bringup\'s 250)')
    ap.add_argument('--scenario', default='paper_table1')
    ap.add_argument('--no-status', action='store_true', help='pass --no-status to bringup')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE')
    ap.add_argument('--out', help='directory for the bag and the log (default: a temporary '
                                  'one, removed afterwards)')
    ap.add_argument('--json', help='write the measurements to this file')
    opts = ap.parse_args(argv)
    seconds = (opts.minutes * 60 if opts.minutes else opts.seconds) or 600.0
    extra = ['--scenario', opts.scenario] + [a for s in opts.set for a in ('--set', s)]
    if opts.rate:
        extra += ['--rate', str(opts.rate)]
    if opts.no_status:
        extra.append('--no-status')
    with tempfile.TemporaryDirectory(prefix='almega_soak_') as tmp:
        workdir = Path(opts.out) if opts.out else Path(tmp)
        result = run_soak(seconds, workdir, args=extra)
        print(report(result))
        if opts.json:
            data = asdict(result)
            data.pop('log')
            data.update(rss_growth_kb=result.rss_growth_kb(), lost=result.lost(),
                        bounds={'rss_growth_kb': RSS_GROWTH_BOUND_KB,
                                'overrun_rate': OVERRUN_RATE_BOUND})
            Path(opts.json).parent.mkdir(parents=True, exist_ok=True)
            Path(opts.json).write_text(json.dumps(data, indent=1))
    bad = failures(result)
    for line in bad:
        print(f'FAIL: {line}')
    if bad and result.log:
        print(result.log[-3000:], file=sys.stderr)
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
