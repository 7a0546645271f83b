"""The live view's CPU cost: ``bringup --live`` in real time, one Foxglove client subscribed.

Per rate: a real-time ``bringup --rate R --live 0`` (three nodes and ``live``; the scheduling
is this process's: normal when run alone, SCHED_FIFO under ``bench_ros``) runs; after
``--warmup`` a WebSocket client (``websockets``, the Foxglove protocol: subscribe every
advertised channel, count the binary message frames) reads everything for
``--window`` seconds, then disconnects, and the bridge runs ``--window`` seconds more with no
client; and, for comparison, the same system without ``--live``. Figures per phase: the
``live`` process's CPU (``utime + stime`` over the window: cores), the messages it forwarded
per second (the client's count), the states per second the simulator published (the client's
``/joint_states`` frames), the whole machine's busy cores (the client, in this process, is
part of it) and the simulator's own rate over the run (its final ``wall_rate_hz``).

Usage::

    python -m almega_fto_ros.bench.live_bridge --rates 250,1000 --window 10
"""

import argparse
import json
import re
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from .accounting import machine_busy_s, proc_cpu_s
from .processes import child_env, Proc

URL = re.compile(r'live view on (ws://127\.0\.0\.1:\d+)')
_PID = re.compile(r'live \(pid (\d+)\)')
_HEADER = struct.Struct('<BIQ')


class LiveClient:
    """A Foxglove WebSocket client that subscribes every channel and counts frames.

    Args:
        url: ``ws://host:port``.
        keep: Topics whose payloads are kept (``payloads``; ``channels`` has their schemas).
    """

    def __init__(self, url: str, keep: Sequence[str] = ()) -> None:
        from websockets.sync.client import connect
        self.ws = connect(url, subprotocols=['foxglove.sdk.v1', 'foxglove.websocket.v1'],
                          compression=None, max_size=None, legacy=True)
        self.frames = 0
        self.states = 0
        self.keep = set(keep)
        self.channels: Dict[str, dict] = {}
        self.payloads: Dict[str, List[bytes]] = {t: [] for t in self.keep}
        self._topics: Dict[int, str] = {}
        self._state_sub = -1
        self._next = 1
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        try:
            while True:
                frame = self.ws.recv()
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get('op') == 'advertise':
                        subs = []
                        for ch in msg['channels']:
                            subs.append({'id': self._next, 'channelId': ch['id']})
                            self.channels[ch['topic']] = ch
                            self._topics[self._next] = ch['topic']
                            if ch['topic'].endswith('/joint_states'):
                                self._state_sub = self._next
                            self._next += 1
                        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
                elif frame[0] == 1:
                    self.frames += 1
                    sub = _HEADER.unpack_from(frame)[1]
                    if sub == self._state_sub:
                        self.states += 1
                    topic = self._topics.get(sub)
                    if topic in self.keep:
                        self.payloads[topic].append(bytes(frame[_HEADER.size:]))
        except Exception:  # noqa: BLE001  (closed)
            pass

    def decoded(self, topic: str) -> list:
        """Return the kept messages of ``topic``, decoded from the advertised ros2msg schema
        (mcap_ros2's decoder)."""
        from mcap.records import Schema
        from mcap_ros2.decoder import DecoderFactory
        ch = self.channels[topic]
        decode = DecoderFactory().decoder_for('cdr', Schema(
            id=1, name=ch['schemaName'], encoding='ros2msg', data=ch['schema'].encode()))
        return [decode(p) for p in list(self.payloads[topic])]

    def close(self) -> None:
        """Close the connection."""
        self.ws.close()
        self.thread.join(5.0)


def wait_log(log: Path, pattern: re.Pattern, timeout: float) -> re.Match:
    """Wait for ``pattern`` in the file ``log``; return the match."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        match = pattern.search(log.read_text())
        if match:
            return match
        time.sleep(0.1)
    raise RuntimeError(f'{pattern.pattern!r} not in {log} within {timeout} s')


def measure(rate: float, window: float, warmup: float, domain: int,
            workdir: Path, live: bool = True) -> List[Dict[str, object]]:
    """Run the system with ``--live`` at ``rate``; return a row per phase (client, none);
    without ``live``, one row of the system alone."""
    log = workdir / f'bringup_{rate:g}_{live}.log'
    proc = Proc('bringup', [sys.executable, '-m', 'almega_fto_ros.cli.bringup', '--scenario',
                            'default', '--rate', str(rate), '--no-status']
                + (['--live', '0'] if live else []), child_env(domain), log, container=False)
    rows = []
    try:
        if not live:
            wait_log(log, re.compile(r'first command'), 120)
            time.sleep(warmup)
            busy0, t0 = sum(machine_busy_s()), time.monotonic()
            time.sleep(window)
            rows.append({'rate_hz': rate, 'phase': 'without live', 'live_cores': None,
                         'machine_cores': round((sum(machine_busy_s()) - busy0)
                                                / (time.monotonic() - t0), 3),
                         'forwarded_per_s': None, 'states_per_s': None})
            return rows
        url = wait_log(log, URL, 120).group(1)
        pid = int(wait_log(log, _PID, 120).group(1))
        client = LiveClient(url)
        end = time.monotonic() + 60
        while client.states == 0 and time.monotonic() < end:  # subscribed, data flows
            time.sleep(0.05)
        time.sleep(warmup)
        for phase in ('1 client', 'no client'):
            cpu0, busy0, t0 = proc_cpu_s(pid), sum(machine_busy_s()), time.monotonic()
            frames0, states0 = client.frames, client.states
            time.sleep(window)
            cpu1, busy1, t1 = proc_cpu_s(pid), sum(machine_busy_s()), time.monotonic()
            dt = t1 - t0
            rows.append({'rate_hz': rate, 'phase': phase,
                         'live_cores': round((cpu1 - cpu0) / dt, 3),
                         'machine_cores': round((busy1 - busy0) / dt, 3),
                         'forwarded_per_s': round((client.frames - frames0) / dt, 1),
                         'states_per_s': round((client.states - states0) / dt, 1)})
            if phase == '1 client':
                client.close()
                wait_log(log, re.compile(r'unregistered client'), 30)
    finally:
        proc.kill_group()
        sim = re.search(r'wall_rate_hz=([\d.]+)', log.read_text())
        for row in rows:
            row['sim_wall_rate_hz'] = float(sim.group(1)) if sim else None
    return rows


def render(rows: List[Dict[str, object]]) -> str:
    """Return the rows as a Markdown table."""
    lines = ['| rate [Hz] | phase | live [cores] | machine [cores] | forwarded [msg/s] | '
             'states seen [/s] | sim rate [Hz] |', '|---|---|---|---|---|---|---|']
    for r in rows:
        cells = [f"{r['rate_hz']:g}", r['phase']]
        for key, fmt in (('live_cores', '.3f'), ('machine_cores', '.2f'),
                         ('forwarded_per_s', '.0f'), ('states_per_s', '.0f'),
                         ('sim_wall_rate_hz', 'g')):
            cells.append('-' if r.get(key) is None else format(r[key], fmt))
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    """Console entry point."""
    ap = argparse.ArgumentParser(prog='live_bridge', description=__doc__.split('\n\n')[0])
    ap.add_argument('--rates', default='250,1000', help='comma-separated rates [Hz]')
    ap.add_argument('--window', type=float, default=10.0, help='seconds per phase')
    ap.add_argument('--warmup', type=float, default=3.0, help='seconds before measuring')
    ap.add_argument('--domain-id', type=int, default=91)
    ap.add_argument('--json', metavar='FILE', help='also write the rows as JSON')
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix='live_bridge_') as tmp:  # the bringup logs
        for rate in (float(r) for r in args.rates.split(',')):
            for live in (False, True):
                new = measure(rate, args.window, args.warmup, args.domain_id, Path(tmp), live)
                rows += new
                print(render(new).split('\n', 2)[2], flush=True)
    print(render(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
