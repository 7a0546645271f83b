"""Latency: from a state to its estimate, next to a bare one-hop relay in the same run.

Section ``latency`` of ``bench_ros``: real time at the default 250 Hz; the
publish-to-publish latency from a ``/joint_states`` message to the
``/fto_observer/external_joint_torques`` message with the same stamp, next to a bare one-hop
relay (``bench_relay``: JointState in, the same message out, its own process) in the same run.
Method: a probe node in this tool (:class:`~almega_fto_ros.bench.harness.Harness` with
``probe=True``) subscribes raw to the three topics with the message info (rclpy 7.1 passes
``(msg, msg_info)`` to a two-argument callback) and takes the DDS ``source_timestamp`` (the
writer's clock when the message was published) of each: latency = source_timestamp(output) -
source_timestamp(state), independent of the probe's own delay. The delivery latency to the
probe (``received_timestamp`` - source_timestamp(state)) is reported too.
"""

import math
import time
from typing import Callable, Dict, List

import numpy as np

from .common import DEFAULT_RATE, OURS, BenchError
from .harness import measured_run
from .processes import Domains, container_cmd
from .topology import realtime_spec, start_processes


def _latency_stats(values_ns: List[int]) -> Dict[str, float]:
    """Return count, p50, p90, p99 and max of latencies given in ns, in ms (NaN if none)."""
    arr = np.asarray(values_ns, dtype=float) / 1e6
    if not len(arr):
        return {'count': 0, 'p50_ms': math.nan, 'p90_ms': math.nan, 'p99_ms': math.nan,
                'max_ms': math.nan}
    return {'count': int(len(arr)), 'p50_ms': float(np.percentile(arr, 50)),
            'p90_ms': float(np.percentile(arr, 90)), 'p99_ms': float(np.percentile(arr, 99)),
            'max_ms': float(arr.max())}


def latency_run(layout: str, window: float, warmup: float, domains: Domains,
                log: Callable[[str], None] = print) -> Dict[str, object]:
    """Measure the state -> estimate and state -> relay latencies at the default rate.

    Args:
        layout: ``'processes'`` or ``'composed'``.
        window: Measured window [s].
        warmup: Time from the probe's first messages to the window's start [s].
        domains: Source of the run's domain id.
        log: Called with the run's log line.

    Returns:
        The row: ``estimate``, ``relay`` (publish to publish) and ``estimate_delivery``,
        ``relay_delivery`` (to the probe), each ``count``, ``p50_ms``, ``p90_ms``,
        ``p99_ms``, ``max_ms``; ``p99_ratio``; ``ok`` (and ``reason`` when not).
    """
    from .floor_nodes import RELAYED_TOPIC
    domain = domains()
    row: Dict[str, object] = {'layout': layout, 'rate_hz': DEFAULT_RATE, 'domain': domain}
    with measured_run(row, 'bench_ros_lat_', domain, OURS['sim'], probe=True) as run:
        harness, procs = run.harness, run.procs
        spec, names = realtime_spec('ours', layout, False, DEFAULT_RATE, run.workdir)
        spec.insert(0, ('bench_relay', container_cmd(['bench_relay'], None), True))
        start_processes(spec, run.env, run.workdir, procs, None)
        harness.wait_record(names['sim'], lambda r: r.num('states_published') > 0,
                            60.0, procs, 'the first state')
        # The window starts once the probe receives all three topics (its subscriptions
        # match later than the nodes', which the simulator waits for), after the warm-up.
        deadline = time.monotonic() + 30.0
        while not all(harness.samples[t] for t in harness.samples):
            if time.monotonic() > deadline or not all(p.alive() for p in procs):
                raise BenchError('the latency probe received nothing on '
                                 + ', '.join(t for t in harness.samples
                                             if not harness.samples[t]))
            time.sleep(0.05)
        start = time.monotonic() + warmup
        end = start + window
        while time.monotonic() < end + 0.2:
            if not all(p.alive() for p in procs):
                raise BenchError('a process died during the latency window')
            time.sleep(0.1)
        state = {k: v for k, v in list(harness.samples['/joint_states'].items())
                 if start <= v[2] <= end}
        pairs = {'estimate': dict(harness.samples['/fto_observer/external_joint_torques']),
                 'relay': dict(harness.samples[RELAYED_TOPIC])}
        for name, out in pairs.items():
            common = [s for s in out if s in state]
            row[name] = _latency_stats([out[s][0] - state[s][0] for s in common])
            row[f'{name}_delivery'] = _latency_stats([out[s][1] - state[s][0]
                                                      for s in common])
        row['states_seen'] = len(state)
        row['p99_ratio'] = row['estimate']['p99_ms'] / row['relay']['p99_ms']
        row['ok'] = True
    if row.get('ok'):
        log(f"latency ({layout}): estimate p50 {row['estimate']['p50_ms']:.3f} p99 "
            f"{row['estimate']['p99_ms']:.3f} max {row['estimate']['max_ms']:.3f} ms; relay "
            f"p50 {row['relay']['p50_ms']:.3f} p99 {row['relay']['p99_ms']:.3f} max "
            f"{row['relay']['max_ms']:.3f} ms ({row['estimate']['count']} samples)")
    else:
        log(f"latency ({layout}): FAILED: {row.get('reason')}")
    return row
