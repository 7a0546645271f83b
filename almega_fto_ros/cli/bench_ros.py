"""``bench_ros``: rates, CPU, latency and lockstep throughput of the ROS 2 system, next to a floor.

Examples::

    python -m almega_fto_ros.cli.bench_ros                   # full run (~40 min), out/bench_ros/
    python -m almega_fto_ros.cli.bench_ros --quick --out /tmp/b   # smoke test (< 1 min)
    python -m almega_fto_ros.cli.bench_ros --sections realtime --rates 250,500 --window 10

What is measured, and how, is described in the library: :mod:`almega_fto_ros.bench.ros_suite`
(the whole run: domains, scheduling, sections, targets) and one module per section,
:mod:`~almega_fto_ros.bench.realtime`, :mod:`~almega_fto_ros.bench.latency`,
:mod:`~almega_fto_ros.bench.lockstep`, :mod:`~almega_fto_ros.bench.profiling`. The results are
written as ``bench_ros.md`` and ``bench_ros.json`` into ``--out``
(:mod:`almega_fto_ros.bench.render`).

Exit status: 0 when the measurements ran (targets missed or not), 2 on a bad argument.
"""

import argparse
import sys
from pathlib import Path
from typing import List, Optional

from ..bench.common import CONFIGS
from ..bench.render import ros_markdown, write_ros_results
from ..bench.results import load_ros
from ..bench.ros_suite import RATES, SECTIONS, Settings, run_ros_benchmark


def _rates(text: str) -> List[float]:
    try:
        rates = sorted(float(x) for x in text.split(',') if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: comma-separated rates in Hz') from None
    if not rates or any(not r > 0 for r in rates):
        raise argparse.ArgumentTypeError(f'{text!r}: positive rates expected')
    return rates


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='bench_ros', description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default='out/bench_ros', type=Path,
                    help='directory for bench_ros.md and bench_ros.json (default: '
                         'out/bench_ros)')
    ap.add_argument('--quick', action='store_true',
                    help='a smoke test (< 1 min): 250 Hz only, 1.5 s windows without warm-up, '
                         '1 s of lockstep through bringup, the latency of the 3-process layout, '
                         'no recorder configuration, no profile, no quiet wait')
    ap.add_argument('--sections',
                    help=f'comma-separated subset of {",".join(SECTIONS)} (default: all; '
                         '--quick: all but profile)')
    ap.add_argument('--configs',
                    help=f'real-time configurations, subset of {",".join(CONFIGS)} (default: '
                         'all; --quick: all but recorder)')
    ap.add_argument('--rates', type=_rates,
                    help='rates to try [Hz], comma-separated (default: '
                         + ','.join(f'{r:g}' for r in RATES) + ')')
    ap.add_argument('--window', type=float, help='measured window per run [s] (default 30)')
    ap.add_argument('--render', type=Path, metavar='JSON',
                    help='measure nothing: rewrite bench_ros.md next to this bench_ros.json '
                         '(recomputing the summaries)')
    ap.add_argument('--nice', type=int, default=-10,
                    help='niceness of the processes under test (ours and the floor alike) and '
                         'of this tool (default -10: the machine is shared; 0 for none)')
    ap.add_argument('--fifo', type=int, default=10,
                    help='run the processes under test (ours and the floor alike) at this '
                         'SCHED_FIFO priority, so that other users of a shared machine do not '
                         'preempt them (default 10; the stall probe runs 10 above; 0: the '
                         'normal policy)')
    ap.add_argument('--lockstep-duration', type=float,
                    help='simulated seconds per lockstep run (default 5)')
    return ap.parse_args(argv)


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    args = parse_args(argv)
    if args.render:
        results = load_ros(args.render)
        md, js = write_ros_results(results, args.render.parent)
    else:
        sections = [x for x in args.sections.split(',') if x] if args.sections else None
        configs = [x for x in args.configs.split(',') if x] if args.configs else None
        bad = [x for x in sections or () if x not in SECTIONS] + \
            [x for x in configs or () if x not in CONFIGS]
        if bad:
            print(f'bench_ros: error: unknown section or configuration {bad}', file=sys.stderr)
            return 2
        if (args.window is not None and not args.window > 1.0) or \
                (args.lockstep_duration is not None and not args.lockstep_duration > 0):
            print('bench_ros: error: --window > 1 and --lockstep-duration > 0 expected',
                  file=sys.stderr)
            return 2
        settings = Settings(args.quick, sections, configs, args.rates, args.window,
                            args.lockstep_duration)
        results = run_ros_benchmark(settings, args.out, args.nice, args.fifo)
        md, js = write_ros_results(results, args.out)
        print()
    print(ros_markdown(results))
    print(f'written: {md}, {js}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
