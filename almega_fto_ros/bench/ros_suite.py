"""The ROS 2 benchmark as a whole: rates, CPU, latency and lockstep throughput, next to a floor.

Every ROS process gets a fresh ``ROS_DOMAIN_ID`` per run (201..232, away from the test suite)
and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, runs in its own process group and is stopped
when its run ends (:func:`~almega_fto_ros.bench.harness.measured_run`; Ctrl-C and SIGTERM
included). The machine is shared (other users' test suites loaded it with 0.5-1.5 cores during
the first attempts), so the processes under test, ours and the floor alike, run at
``SCHED_FIFO`` priority ``fifo`` (default 10, as a robot's control processes would; ``chrt
-f``) and niceness ``nice`` (default -10) (:func:`run_ros_benchmark`), and in the full run
each run waits up to 20 s for the other processes to use less than 0.25 core; a failed run is
run once more and the second run counts. No CPU affinity. The sections (:data:`SECTIONS`),
each described in its module:

1. ``realtime`` (:mod:`.realtime`): the highest sustained rate and the CPU per step of each
   configuration, ours against the floor topology, with the machine's own missed slots
   (stall probe) subtracted;
2. ``latency`` (:mod:`.latency`): state to estimate, against a bare one-hop relay;
3. ``lockstep`` (:mod:`.lockstep`): ``bringup --mode lockstep`` throughput;
4. ``profile`` (:mod:`.profiling`, full run only): cProfile of the composed container;
5. ``observer`` (:mod:`.observer_alone`): ``fto_observer`` alone fed joint states at 250,
   500 and 1000 Hz (its defaults), and at 1 kHz with every output with every state;
6. ``live`` (:mod:`.live_bridge`): the live view's CPU with one Foxglove client and with
   none, at 250 Hz and 1 kHz, next to the same system without it (``--quick``: 250 Hz, with
   it only);
7. ``startup`` (:mod:`.startup`): ``bringup --record``'s start-up, from its children's start
   to the first state, in real time and in lockstep (3 runs each; ``--quick``: 1).

Targets reported against (issue "Benchmarks", :mod:`.results`): CPU per step <= 1.3 x the
floor's; sustained rate >= 0.8 x the floor's; 1 kHz without recording if the floor sustains
it; latency p99 <= 1.5 x the relay's; the first state <= 1.5 s after bringup's children
start.
"""

import os
import signal
import tempfile
import sys
import time
from pathlib import Path
from typing import Callable, Dict, Optional, Sequence

from .accounting import wait_quiet
from .common import CONFIGS, DEFAULT_RATE, DRAIN, QUIET_LOAD
from .latency import latency_run
from .live_bridge import measure as live_bridge
from .lockstep import LOCKSTEP_RUNS, lockstep_run
from .machine import ros_machine_info
from .observer_alone import measure as observer_alone
from .processes import KEEP_LOGS, Domains, set_scheduling
from .profiling import profile_run
from .realtime import rate_search
from .startup import STARTUP_RUNS, startup_run, summarize_startup
from .results import ros_targets, summarize_realtime

#: Rates tried by the full run [Hz], ascending.
RATES = (100.0, 200.0, 250.0, 300.0, 400.0, 500.0, 600.0, 750.0, 900.0, 1000.0)
QUICK_RATES = (250.0,)
SECTIONS = ('realtime', 'latency', 'lockstep', 'profile', 'observer', 'live', 'startup')
#: The live-view runs' rates [Hz] (``quick``: the first).
LIVE_RATES = (250.0, 1000.0)
#: The observer-alone runs: (rate [Hz], parameters) (``quick``: the first).
OBSERVER_RUNS = ((1000.0, ()), (250.0, ()), (500.0, ()), (1000.0, ('output_rate_hz:=0.0',)))


class Settings:
    """What one benchmark run does (the command line, or ``--quick``'s smaller values).

    Args:
        quick: The smoke-test settings.
        sections: Sections to run (subset of :data:`SECTIONS`); None for all (``quick``: all
            but ``profile``).
        configs: Real-time configurations (subset of
            :data:`~almega_fto_ros.bench.common.CONFIGS`); None for all (``quick``: all but
            ``recorder``).
        rates: Rates to try [Hz]; None for the default.
        window: Measured window per run [s]; None for the default.
        lockstep_duration: Simulated seconds per lockstep run; None for the default.
    """

    def __init__(self, quick: bool, sections: Optional[Sequence[str]] = None,
                 configs: Optional[Sequence[str]] = None,
                 rates: Optional[Sequence[float]] = None, window: Optional[float] = None,
                 lockstep_duration: Optional[float] = None) -> None:
        self.quick = quick
        self.sections = list(sections) if sections is not None else \
            [x for x in SECTIONS if not (quick and x == 'profile')]
        self.configs = list(configs) if configs is not None else \
            [x for x in CONFIGS if not (quick and x == 'recorder')]
        self.rates = sorted(rates or (QUICK_RATES if quick else RATES))
        self.window = window or (1.5 if quick else 30.0)
        self.warmup = 0.0 if quick else 2.0
        self.latency_window = self.window
        self.latency_layouts = ['processes'] if quick else ['processes', 'composed']
        self.lockstep_duration = lockstep_duration or (1.0 if quick else 5.0)
        self.lockstep_runs = ['bringup'] if quick else list(LOCKSTEP_RUNS)
        #: Runs of each start-up kind (:data:`~.startup.STARTUP_RUNS`).
        self.startup_runs = 1 if quick else 3
        #: How long to wait for a quiet machine before each run [s] (0: do not wait).
        self.quiet_timeout = 0.0 if quick else 20.0
        self.drain = 1.0 if quick else DRAIN
        self.reference_rate = DEFAULT_RATE if DEFAULT_RATE in self.rates else self.rates[0]
        #: Niceness and scheduling policy of the processes under test (set by
        #: :func:`run_ros_benchmark`).
        self.nice = 0
        self.scheduling = 'SCHED_OTHER'

    def as_dict(self) -> Dict[str, object]:
        """Return the settings for the JSON output."""
        return {'quick': self.quick, 'sections': self.sections, 'configs': self.configs,
                'rates_hz': self.rates, 'window_s': self.window, 'warmup_s': self.warmup,
                'latency_window_s': self.latency_window, 'latency_layouts': self.latency_layouts,
                'lockstep_duration_s': self.lockstep_duration,
                'lockstep_runs': self.lockstep_runs, 'startup_runs': self.startup_runs,
                'quiet_timeout_s': self.quiet_timeout,
                'quiet_load_cores': QUIET_LOAD, 'reference_rate_hz': self.reference_rate,
                'nice': self.nice, 'scheduling': self.scheduling,
                'drain_s': self.drain}


def run_bench_ros(settings: Settings,
                  log: Callable[[str], None] = print) -> Dict[str, object]:
    """Run the selected sections as they are (no scheduling change); return the results
    (keys in :mod:`.results`)."""
    st = settings
    domains = Domains()
    results: Dict[str, object] = {
        'machine': ros_machine_info(), 'settings': st.as_dict(),
        'targets': ros_targets(),
        'realtime': [], 'realtime_summary': [], 'latency': [], 'lockstep': [],
        'observer': [], 'live': [], 'startup': [], 'startup_summary': [],
    }
    t0 = time.monotonic()

    def quiet() -> None:
        if st.quiet_timeout > 0:
            wait_quiet(st.quiet_timeout)

    if 'realtime' in st.sections:
        for config in st.configs:
            results['realtime'] += rate_search(config, st.rates, st.window, st.warmup, domains,
                                               log, st.quiet_timeout, st.drain)
        results['realtime_summary'] = summarize_realtime(results['realtime'],
                                                         st.reference_rate)
    if 'latency' in st.sections:
        for layout in st.latency_layouts:
            quiet()
            results['latency'].append(latency_run(layout, st.latency_window, st.warmup,
                                                  domains, log))
    if 'lockstep' in st.sections:
        for which in st.lockstep_runs:
            quiet()
            results['lockstep'].append(lockstep_run(which, st.lockstep_duration, domains, log))
    if 'profile' in st.sections:
        quiet()
        results['profile'] = profile_run(st.window, st.warmup, domains, log)
    if 'observer' in st.sections:
        with tempfile.TemporaryDirectory(prefix='bench_observer_') as tmp:
            for rate, sets in OBSERVER_RUNS[:1] if st.quick else OBSERVER_RUNS:
                quiet()
                row = observer_alone(rate, st.window, st.warmup, list(sets), domains(),
                                     Path(tmp))
                results['observer'].append(row)
                log(f"observer alone {rate:g} Hz {' '.join(sets) or '(defaults)'}: "
                    f"{row['observer_cores']:.3f} core, {row['lost']} lost")
    if 'live' in st.sections:
        with tempfile.TemporaryDirectory(prefix='bench_live_') as tmp:
            for rate in LIVE_RATES[:1] if st.quick else LIVE_RATES:
                for live in (True,) if st.quick else (False, True):
                    quiet()
                    rows = live_bridge(rate, st.window, st.warmup, domains(), Path(tmp), live)
                    results['live'] += rows
                    for row in rows:
                        log(f"live view {rate:g} Hz, {row['phase']}: "
                            f"{row['live_cores'] if live else '-'} core, machine "
                            f"{row['machine_cores']} cores")
    if 'startup' in st.sections:
        for _ in range(st.startup_runs):
            for which in STARTUP_RUNS:
                quiet()
                results['startup'].append(startup_run(which, domains, log))
        results['startup_summary'] = summarize_startup(results['startup'])
    results['machine']['loadavg_end'] = os.getloadavg()[0]
    results['settings']['total_wall_s'] = time.monotonic() - t0
    return results


def _terminate(signum, frame) -> None:
    """SIGTERM: unwind like Ctrl-C (so that every started process is stopped)."""
    raise KeyboardInterrupt


def run_ros_benchmark(settings: Settings, out: Path, nice: int = -10, fifo: int = 10,
                      log: Callable[[str], None] = print) -> Dict[str, object]:
    """Run the selected sections with the benchmark's scheduling; return the results.

    Ctrl-C and SIGTERM unwind through every run's cleanup (every process stopped), even when
    started in the background (where SIGINT is ignored). This process and, by inheritance,
    the processes under test (the floor's as ours) get niceness ``nice``, restored at the end;
    the processes under test run at SCHED_FIFO ``fifo`` when that is permitted
    (:func:`~almega_fto_ros.bench.processes.set_scheduling`). The logs of failed real-time
    runs are copied under ``out/logs/``.

    Args:
        settings: What to run; its ``nice`` and ``scheduling`` are set here.
        out: Output directory (for the kept logs; the results are not written here).
        nice: Niceness [-20, 19].
        fifo: SCHED_FIFO priority (0: the normal policy).
        log: Called with one line per run.
    """
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    KEEP_LOGS['dir'] = out
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _terminate)
    niceness = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError as exc:
            print(f'bench_ros: warning: cannot set niceness {nice} ({exc}); running at '
                  f'{niceness}', file=sys.stderr)
        settings.nice = os.getpriority(os.PRIO_PROCESS, 0)
        settings.scheduling = set_scheduling(fifo)
        return run_bench_ros(settings, log)
    finally:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
        except OSError:
            pass
