"""A capture of the live view: what a Foxglove client receives, plotted as the layout shows it.

Runs ``bringup --scenario SCENARIO --live 0`` in real time, connects a Foxglove WebSocket
client (:class:`~almega_fto_ros.bench.live_bridge.LiveClient`) that subscribes every channel,
keeps the estimate, the truth, the collision flag and the wrench for ``--duration`` seconds,
decodes them from the advertised ``ros2msg`` schemas (``mcap_ros2``'s decoder) and draws the
panels of ``config/foxglove_layout.json`` (τ̂_i and τ_d,i per joint on their header stamps,
the flag, the wrench) with matplotlib. The figure of docs/ROS.md, "Live view (Foxglove)" is made
this way: a real capture of the wire, not a mock-up (Foxglove itself draws the same series).

Usage::

    python -m almega_fto_ros.bench.live_capture --scenario collision --duration 8 \
        --output docs/live_view.png
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

import numpy as np

from .live_bridge import LiveClient, URL, wait_log
from .processes import child_env, Proc
from ..recording.messages import COLLISION, ESTIMATES, TRUTH, WRENCH

NS = 1e9


def _t(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec / NS


def capture(scenario: str, duration: float, domain: int, workdir: Path) -> dict:
    """Run the system with ``--live`` and return the decoded series (t [s], values)."""
    log = workdir / 'bringup.log'
    proc = Proc('bringup', [sys.executable, '-m', 'almega_fto_ros.cli.bringup', '--scenario',
                            scenario, '--live', '0', '--no-status'], child_env(domain), log,
                container=False)
    try:
        client = LiveClient(wait_log(log, URL, 120).group(1),
                            keep=(ESTIMATES, TRUTH, COLLISION, WRENCH))
        end = time.monotonic() + 120
        while not client.payloads[ESTIMATES] and time.monotonic() < end:
            time.sleep(0.05)
        t0 = time.monotonic()
        while time.monotonic() - t0 < duration:
            time.sleep(0.1)
        client.close()
    finally:
        proc.kill_group()
    est, truth = client.decoded(ESTIMATES), client.decoded(TRUTH)
    wrench = client.decoded(WRENCH)
    flags = client.decoded(COLLISION)
    return {'estimate': (np.array([_t(m) for m in est]), np.array([m.effort for m in est])),
            'truth': (np.array([_t(m) for m in truth]), np.array([m.effort for m in truth])),
            'wrench': (np.array([_t(m) for m in wrench]),
                       np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]
                                 for m in wrench])),
            'collision': np.array([bool(m.data) for m in flags]),
            'messages': {t: len(client.payloads[t]) for t in client.keep}}


def plot(series: dict, output: Path, title: str) -> None:
    """Draw the layout's panels from a capture."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    t_hat, hat = series['estimate']
    t_d, tau_d = series['truth']
    n = hat.shape[1]
    fig, axes = plt.subplots(n + 1, 1, figsize=(9, 2.1 * (n + 1)), sharex=True)
    start = min(t_hat[0], t_d[0])
    for i in range(n):
        ax = axes[i]
        ax.plot(t_hat - start, hat[:, i], color='#1f77b4', label=f'τ̂_{i + 1} (estimate)')
        ax.plot(t_d - start, tau_d[:, i], color='#d62728', ls='--',
                label=f'τ_d,{i + 1} (disturbance)')
        ax.set_ylabel('N·m')
        ax.legend(loc='upper right', fontsize=8)
        ax.set_title(f'joint {i + 1}: estimate vs disturbance', fontsize=9)
    t_w, force = series['wrench']
    ax = axes[n]
    for k, axis in enumerate('xyz'):
        ax.plot(t_w - start, force[:, k], label=f'F{axis}')
    ax.set_ylabel('N')
    ax.set_xlabel('header stamp [s]')
    ax.set_title(f'wrench at the tool frame (force); collision flag raised: '
                 f'{bool(series["collision"].any())}', fontsize=9)
    ax.legend(loc='upper right', fontsize=8)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)


def main(argv: Optional[List[str]] = None) -> int:
    """Console entry point."""
    ap = argparse.ArgumentParser(prog='live_capture', description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default='collision')
    ap.add_argument('--duration', type=float, default=8.0, help='seconds captured')
    ap.add_argument('--domain-id', type=int, default=92)
    ap.add_argument('--output', default='out/live_view.png')
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='live_capture_') as tmp:
        series = capture(args.scenario, args.duration, args.domain_id, Path(tmp))
    counts = ', '.join(f'{t} {n}' for t, n in sorted(series['messages'].items()))
    plot(series, Path(args.output),
         f'bringup --scenario {args.scenario} --live: {args.duration:g} s captured from the '
         f'WebSocket by a Foxglove client\nmessages: {counts}')
    print(f'{args.output}: {counts}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
