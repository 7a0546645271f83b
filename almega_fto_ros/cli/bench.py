"""``bench``: cost of the observer updates and speed of the offline closed loop.

Examples::

    bench                          # everything (~40 min), tables into out/bench/
    bench --skip-ros               # the offline part only (~1 min)
    bench --quick --out /tmp/b     # smoke test: a few hundred calls, the ROS part briefly
    python -m almega_fto_ros.cli.bench --calls 5000

The offline part (observer update cost against a Pinocchio floor, the closed loop's
components, the offline closed loop) is described in :mod:`almega_fto_ros.bench.offline`,
the contact localization's cost per flagged state in :mod:`almega_fto_ros.bench.localization`,
the offline tools' wall times (a long bag read, ``report``) in
:mod:`almega_fto_ros.bench.tools`. The
ROS pipeline (real-time rates and CPU per step against a floor topology, latency against a
bare relay, lockstep throughput, a profile) is :mod:`almega_fto_ros.bench.ros_suite`, run by
this command after the offline part (``--skip-ros``: not) with the defaults of
:mod:`almega_fto_ros.cli.bench_ros` (``--quick``: its smoke test). For a subset of it (one
configuration, other rates) run ``python -m almega_fto_ros.cli.bench_ros`` directly.

The results are written into ``--out`` (:mod:`almega_fto_ros.bench.render`): ``bench.md``
(the targets of the issue "Benchmarks" against what was measured, then every table, the
machine in the header) and ``bench.json`` (``offline``, ``ros``, ``targets``); the ROS part
also as ``bench_ros.md`` and ``bench_ros.json``.

Exit status: 0 on success, 2 on a bad argument or parameter.
"""

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

from ..bench.localization import time_localization
from ..bench.offline import run_offline
from ..bench.render import ros_markdown, targets_markdown, write_results, write_ros_results
from ..bench.results import load_saved, targets_table
from ..bench.ros_suite import Settings, run_ros_benchmark
from ..bench.tools import run_tools
from ..errors import AlmegaFtoError


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='bench', description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default='out/bench', type=Path,
                    help='directory for bench.md and bench.json (default: out/bench)')
    ap.add_argument('--quick', action='store_true',
                    help='run everything briefly (200 calls, 0.2 s closed loop): a smoke test')
    ap.add_argument('--calls', type=int, default=2000,
                    help='timed update() calls per row (default: 2000)')
    ap.add_argument('--warmup', type=int, default=500,
                    help='untimed calls before them (default: 500)')
    ap.add_argument('--duration', type=float,
                    help='closed-loop run length [s] (default: the scenario, 10 s)')
    ap.add_argument('--skip-ros', action='store_true',
                    help='measure the offline part only (no bench_ros)')
    ap.add_argument('--render', action='store_true',
                    help='measure nothing: rewrite bench.md and bench.json from the '
                         'bench.json and bench_ros.json already in --out')
    return ap.parse_args(argv)


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    args = parse_args(argv)
    if args.render:
        offline, ros = load_saved(args.out)
        md, js = write_results(offline, args.out, ros)
        print(md.read_text())
        print(f'written: {md}, {js}')
        return 0
    calls, warmup, duration = args.calls, args.warmup, args.duration
    if args.quick:
        calls, warmup, duration = min(calls, 200), min(warmup, 50), duration or 0.2
    if calls < 1 or warmup < 0 or (duration is not None and not duration > 0):
        print('bench: error: --calls >= 1, --warmup >= 0 and --duration > 0 expected',
              file=sys.stderr)
        return 2
    try:
        results = run_offline(calls, warmup, duration)
        results['localization'] = time_localization(max(20, calls // 10))
        results['tools'] = run_tools(args.quick)
    except AlmegaFtoError as exc:
        print(f'bench: error: {exc}', file=sys.stderr)
        return 2
    ros = None
    if not args.skip_ros:
        ros_results = run_ros_benchmark(Settings(args.quick), args.out)
        ros_md, ros_js = write_ros_results(ros_results, args.out)
        print()
        print(ros_markdown(ros_results))
        print(f'written: {ros_md}, {ros_js}')
        ros = json.loads(ros_js.read_text())  # as --render reads it
    md, js = write_results(results, args.out, ros)
    print()
    print(targets_markdown(targets_table(results, ros)))
    print(f'written: {md}, {js}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
