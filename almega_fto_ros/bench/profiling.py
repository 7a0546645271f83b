"""Profile: where the time of the composed container goes, under cProfile.

Section ``profile`` of ``bench_ros`` (full run only): ``cProfile`` of the composed
container at 250 Hz (``ALMEGA_BENCH_PROFILE``, timer: the executor thread's CPU time; see
:mod:`almega_fto_ros.bench.composed`): where the time goes (executor, taking messages,
publishing, our numerics, our node code) and the functions with the largest own time.
cProfile's per-call overhead inflates code made of many small Python calls (the executor)
relative to C code, so read the shares as an upper bound for the executor.
"""

import pstats
import signal
from pathlib import Path
from typing import Callable, Dict

from .common import DEFAULT_RATE, OURS, BenchError
from .harness import measured_run
from .processes import Domains
from .topology import realtime_spec, start_processes


def classify(filename: str, func: str) -> str:
    """Return the group of a profiled function: rclpy, numerics, node adapters, messages."""
    if '/rclpy/' in filename or '_rclpy_pybind11' in func or 'contextlib' in filename:
        return 'rclpy (executor, bindings; contextlib is its ExitStack)'
    if '/almega_fto_ros/core/' in filename or 'pinocchio' in func or '/numpy/' in filename:
        return 'numerics (core, numpy, pinocchio)'
    if '/almega_fto_ros/nodes/' in filename:
        return 'node adapters (conversion, callbacks)'
    if '/msg/_' in filename:
        return 'message classes (field setters)'
    return 'other (builtins, ...)'


def profile_breakdown(stats: pstats.Stats) -> Dict[str, float]:
    """Split the profiled time of the container into where it goes [s].

    - ``callbacks``: cumulative time of the functions the executor calls (their callers
      include rclpy's ``await_or_execute``): our timer and subscription callbacks;
    - ``publish``: cumulative time of ``Publisher.publish`` (serialization, DDS write);
    - ``numerics``: cumulative time of the ``almega_fto_ros/core`` functions called from
      outside the core (simulator step, controller cycle, observer update, detector, wrench);
    - ``take``: cumulative time of taking messages (``take_message``: DDS read and
      deserialization);
    - ``executor``: the rest of the total: building and waiting on the wait set, scheduling.
    """
    total = sum(v[2] for v in stats.stats.values())
    callbacks = publish = numerics = take = 0.0
    for (filename, _line, func), (_cc, _nc, _tt, ct, callers) in stats.stats.items():
        if any(c[2] == 'await_or_execute' for c in callers):
            callbacks += ct
        if filename.endswith('rclpy/publisher.py') and func == 'publish':
            publish += ct
        if '/almega_fto_ros/core/' in filename and any(
                '/almega_fto_ros/core/' not in c[0] for c in callers):
            numerics += ct
        if 'take_message' in func:
            take += ct
    return {'total_s': total, 'callbacks_s': callbacks, 'publish_s': publish,
            'numerics_s': numerics, 'take_s': take,
            'node_code_s': max(callbacks - publish - numerics, 0.0),
            'executor_s': max(total - callbacks - take, 0.0)}


def profile_run(window: float, warmup: float, domains: Domains,
                log: Callable[[str], None] = print) -> Dict[str, object]:
    """cProfile the composed container at the default rate; return the top functions.

    Args:
        window: Profiled time after the warm-up [s].
        warmup: Time from the first state to the profiled window [s].
        domains: Source of the run's domain id.
        log: Called with the run's log line.

    Returns:
        The row: ``total_own_s``, ``breakdown`` (:func:`profile_breakdown`), ``groups``
        (own time and share per :func:`classify` group), ``top`` (the 15 functions with the
        largest own time); ``ok`` (and ``reason`` when not).
    """
    domain = domains()
    row: Dict[str, object] = {'rate_hz': DEFAULT_RATE, 'window_s': window}
    with measured_run(row, 'bench_ros_prof_', domain, OURS['sim'],
                      errors=(BenchError, OSError)) as run:
        harness, procs = run.harness, run.procs
        spec, names = realtime_spec('ours', 'composed', False, DEFAULT_RATE, run.workdir)
        prof = run.workdir / 'composed.prof'
        run.env['ALMEGA_BENCH_PROFILE'] = str(prof)
        start_processes(spec, run.env, run.workdir, procs, None)
        first = harness.wait_record(names['sim'], lambda r: r.num('states_published') > 0,
                                    60.0, procs, 'the first state')
        harness.wait_record(names['sim'], lambda r: r.recv >= first.recv + warmup + window,
                            warmup + window + 30.0, procs, 'the end of the profile')
        for p in procs:
            p.signal(signal.SIGINT)
            p.wait(15.0)
        row.update(profile_figures(pstats.Stats(str(prof))))
        row['ok'] = True
    if row.get('ok'):
        log('profile: ' + ', '.join(f"{g} {100 * v['share']:.0f} %"
                                    for g, v in row['groups'].items()))
    else:
        log(f"profile: FAILED: {row.get('reason')}")
    return row


def profile_figures(stats: pstats.Stats) -> Dict[str, object]:
    """Return ``total_own_s`` [s], ``breakdown``, ``groups`` and ``top`` of a profile."""
    total = sum(v[2] for v in stats.stats.values())  # own time of every function
    groups: Dict[str, float] = {}
    top = []
    for (filename, line, func), (_cc, calls, tt, ct, _) in stats.stats.items():
        group = classify(filename, func)
        groups[group] = groups.get(group, 0.0) + tt
        top.append((tt, ct, calls, f'{Path(filename).name}:{line}({func})', group))
    top.sort(reverse=True)
    return {
        'total_own_s': total,
        'breakdown': profile_breakdown(stats),
        'groups': {g: {'own_s': t, 'share': t / total}
                   for g, t in sorted(groups.items(), key=lambda kv: -kv[1])},
        'top': [{'function': name, 'group': group, 'own_s': tt, 'cum_s': ct,
                 'calls': calls, 'share': tt / total}
                for tt, ct, calls, name, group in top[:15]],
    }
