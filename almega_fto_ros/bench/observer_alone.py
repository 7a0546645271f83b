"""The observer alone fed joint states at a rate: its CPU share, what it published, what it lost.

A driver feeds ``fto_observer`` joint states (issue 12, item 5: "the observer alone, fed 1 kHz
joint states, uses <= 0.5 core"). This tool is that driver: one rclpy node that publishes a
pre-serialized ``/joint_states`` stream (q = 0.5 sin t on the packaged 3-axis model, effort
from its inverse dynamics and friction, stamps on the rate's grid) from a wall-clock timer
(a late tick sends every state due), and subscribes (raw, no decode) to the observer's four
outputs so that every publish of the observer has a matched reader, as it would with a
user's tools. The observer is
``python -m almega_fto_ros.nodes.observer_node`` with the packaged system file and any
``--set name:=value`` parameters.

The observer runs at the normal scheduling policy, as a user's would (not the real-time
section's SCHED_FIFO). Per rate: the observer's CPU (``utime + stime`` of its process over
the window, divided by the window: cores), the states sent at the achieved rate, and the
messages received per output topic; ``lost`` = states sent in the window that produced no
estimate.

Usage::

    python -m almega_fto_ros.bench.observer_alone --rates 250,500,1000 --window 10
    python -m almega_fto_ros.bench.observer_alone --rates 1000 \
        --set output_rate_hz:=100.0 --set collision_heartbeat:=0.1
"""

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from ..core.scenario import build_model, load_scenario
from ..resources import config_path
from .accounting import proc_cpu_s
from .processes import Proc, child_env

NS = 1_000_000_000
#: Most states one late timer tick sends (a longer stall of the driver skips states).
MAX_BURST = 5
#: The observer's outputs the driver subscribes to (raw).
OUTPUTS = ('external_joint_torques', 'external_torque', 'external_wrench', 'collision')


def _states(rate: float, count: int) -> List[bytes]:
    """Return ``count`` serialized JointState messages on the ``rate`` grid: a contact-free
    motion of the packaged model (effort = M q_ddot + C q_dot + G + tau_f, eq. 1 with the
    packaged friction), so that the detector sees what it sees on a free motion."""
    import pinocchio as pin
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    model = build_model(load_scenario('default').values['fto_observer'])
    out = []
    msg = JointState(name=list(model.joint_names))
    for k in range(count):
        t = k / rate
        q, v, a = (0.5 * f(t) * np.ones(model.n) for f in (np.sin, np.cos, lambda x: -np.sin(x)))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(round(t * NS)), NS)
        msg.position, msg.velocity = q.tolist(), v.tolist()
        msg.effort = (pin.rnea(model.pin_model, model.pin_data, q, v, a)
                      + model.friction_torque(v)).tolist()
        out.append(serialize_message(msg))
    return out


def measure(rate: float, window: float, warmup: float, sets: List[str], domain: int,
            workdir: Path, profile: str = '') -> Dict[str, object]:
    """Run the observer fed ``rate`` Hz for ``warmup + window`` seconds; return the figures
    (``profile``: run it under cProfile, stats to this file)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Float64MultiArray

    from ..nodes.qos import STATE_QOS
    types = {'external_joint_torques': JointState, 'external_torque': Float64MultiArray,
             'external_wrench': WrenchStamped, 'collision': Bool}
    states = _states(rate, int(math.ceil((warmup + window + 5.0) * rate)))
    cmd = [sys.executable, *(['-m', 'cProfile', '-o', profile] if profile else []),
           '-m', 'almega_fto_ros.nodes.observer_node', '--ros-args',
           '--params-file', str(config_path('almega_fto')), '-p', f'rate_hz:={rate}']
    for s in sets:
        cmd += ['-p', s]
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    proc = Proc('fto_observer', cmd, child_env(domain), workdir / f'observer_{rate:g}.log',
                container=False, under_test=False)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('observer_alone_driver', context=context)
    counts = {t: 0 for t in OUTPUTS}
    diag: Dict[str, str] = {}

    def counter(topic):
        def cb(_):
            counts[topic] += 1
        return cb

    def on_diag(msg):
        for status in msg.status:
            if status.name == '/fto_observer':
                diag.update({kv.key: kv.value for kv in status.values})
    subs = [node.create_subscription(types[t], f'/fto_observer/{t}', counter(t), STATE_QOS,
                                     raw=True) for t in OUTPUTS]
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    pub = node.create_publisher(JointState, '/joint_states', STATE_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    sent = [0]
    start = [0.0]

    def tick():  # every state due by the wall clock: a late timer catches up with a short
        due = min(int((time.monotonic() - start[0]) * rate) + 1, len(states))  # burst, as a
        burst = 0  # driver's stamps jump after a stall; a longer stall skips states
        while sent[0] < due and burst < MAX_BURST:
            pub.publish(states[sent[0]])
            sent[0] += 1
            burst += 1
        if sent[0] < due:
            start[0] += (due - sent[0]) / rate
    try:
        end = time.monotonic() + 60.0
        while (pub.get_subscription_count() < 1
               or any(s.get_publisher_count() < 1 for s in subs)):
            if time.monotonic() > end or not proc.alive():
                raise RuntimeError(f'the observer did not match: {proc.text()[-2000:]}')
            executor.spin_once(timeout_sec=0.05)
        start[0] = time.monotonic()
        timer = node.create_timer(1.0 / rate, tick)
        t0 = time.monotonic()
        while time.monotonic() - t0 < warmup:
            executor.spin_once(timeout_sec=0.01)
        c0, s0, e0, w0 = (proc_cpu_s(proc.pid), sent[0], counts['external_joint_torques'],
                          time.monotonic())
        out0 = dict(counts)
        while time.monotonic() - w0 < window:
            executor.spin_once(timeout_sec=0.01)
        c1, s1, w1 = proc_cpu_s(proc.pid), sent[0], time.monotonic()
        node.destroy_timer(timer)
        drain = time.monotonic() + 2.0
        while time.monotonic() < drain:
            executor.spin_once(timeout_sec=0.05)
        e1 = counts['external_joint_torques']
    finally:
        proc.signal(2)
        proc.wait(5.0)
        proc.kill_group()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    elapsed = w1 - w0
    return {
        'rate_hz': rate, 'set': list(sets), 'window_s': round(elapsed, 3),
        'observer_cores': round((c1 - c0) / elapsed, 3),
        'cpu_per_state_ms': round((c1 - c0) / max(s1 - s0, 1) * 1e3, 3),
        'states_sent': s1 - s0, 'sent_rate_hz': round((s1 - s0) / elapsed, 1),
        'estimates': e1 - e0,
        'lost': max((s1 - s0) - (e1 - e0), 0),
        'per_output_hz': {t: round((counts[t] - out0[t]) / elapsed, 1) for t in OUTPUTS},
        'states_missed': diag.get('states_missed'),
    }


def main(argv: Optional[List[str]] = None) -> int:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(prog='observer_alone', description=__doc__.split('\n\n')[0])
    ap.add_argument('--rates', default='250,500,1000', help='state rates [Hz]')
    ap.add_argument('--window', type=float, default=10.0, help='measured window [s]')
    ap.add_argument('--warmup', type=float, default=3.0, help='unmeasured start [s]')
    ap.add_argument('--set', action='append', default=[], metavar='NAME:=VALUE',
                    help='an observer parameter (repeatable)')
    ap.add_argument('--domain-id', type=int, default=97)
    ap.add_argument('--json', metavar='FILE', help='also write the rows as JSON')
    ap.add_argument('--profile', metavar='FILE', default='',
                    help='run the observer under cProfile (the last rate), stats to FILE')
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix='observer_alone_') as tmp:
        for rate in (float(r) for r in args.rates.split(',')):
            row = measure(rate, args.window, args.warmup, args.set, args.domain_id, Path(tmp),
                          args.profile)
            rows.append(row)
            print(f"{rate:6g} Hz {' '.join(args.set) or '(defaults)'}: observer "
                  f"{row['observer_cores']:.3f} core ({row['cpu_per_state_ms']:.3f} ms/state), "
                  f"{row['states_sent']} states at {row['sent_rate_hz']:g} Hz, "
                  f"{row['lost']} without estimate; outputs [Hz] {row['per_output_hz']}",
                  flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
