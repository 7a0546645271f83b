"""``report``: the metrics tables and figures of a recorded run, read back from its MCAP bag.

Reads a bag that ``bringup --record``, ``ros2 bag record -s mcap`` or ``write_run_bag`` (an
offline run) wrote, and scores the run (:mod:`almega_fto_ros.offline.report`) with the same
code as ``simulate`` (:func:`~almega_fto_ros.core.analysis.evaluation.evaluate`),
so a lockstep ROS run and the ``simulate`` run of the same configuration print the same
numbers. Per sample (one ``header.stamp`` of the simulator) it reads the primary observer's
estimate tau_hat_d (``/fto_observer/external_joint_torques``), the ground truth tau_d
(``/almega_sim/true_disturbance``), the measured q and applied tau (``/joint_states``) and,
if recorded, the latched collision flag (``/fto_observer/collision``). Reading, the mapping
by joint name, the alignment by stamp, the attribution of the unstamped flags and the sample
times are :mod:`almega_fto_ros.recording.samples`'s (see there). The reference q_des is
recomputed from the ``effort_controller`` parameters stored in the bag, at the sample times.

With a contact body (``/almega_sim/contact_wrench`` recorded) the report adds the contact table
of ``simulate`` (peak force, impulse, duration, penetration from
``/almega_sim/contact_penetration``, detection delay, and the flag-to-reaction time of the
controller's first reaction on ``/effort_controller/reaction``), against the ISO/TS 15066
limits of the region in the bag's parameters.

The bag's ``almega_fto_ros`` Metadata record (scenario, mode, rate, ``params_yaml``: the
merged parameters of the three nodes) gives the reference, the scenario's events and the
primary observer's name. A bag without it (e.g. rosbag2's) is reported with defaults: the
packaged system parameters for the reference, no events, the joint names of the messages,
and the label ``fto_observer`` for the estimate.

Examples::

    report run.mcap                            # tables; figures into run_report/
    report run.mcap --json metrics.json --out figures/
    report rosbag2_2025_01_01-12_00_00/        # a rosbag2 directory (its .mcap files in order)

Exit status: 0 on success; 2 when nothing can be reported (not a bag, missing topics, no
complete sample, unusable metadata, bad arguments); 3 when the bag is truncated or damaged
(a killed recorder): the metrics of what was recovered are printed and written anyway, with a
warning naming what was recovered, and the status says they cover part of the run only.
"""

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import List, Optional, Sequence, TextIO

import numpy as np

from ..core.analysis.evaluation import TRANSIENT
from ..errors import AlmegaFtoError, BagConfigError
from ..offline.report import (align, contact_metrics_table, contact_series, metrics_tables,
                              ReportData, ReportError, UNKNOWN_OBSERVER)
from ..recording.samples import (COLLISION, load_contents, PROGRESS_MIN_MESSAGES, SampleError,
                                 TOPICS)
from ..recording.writer import METADATA_NAME

EXIT_OK, EXIT_ERROR, EXIT_TRUNCATED = 0, 2, 3


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line (``argv`` without the program name; None: ``sys.argv``)."""
    ap = argparse.ArgumentParser(prog='report', description=__doc__.split('\n\n')[0])
    ap.add_argument('bag', help='the .mcap file (or a rosbag2 directory)')
    ap.add_argument('--out', metavar='DIR',
                    help='write the PNG figures here (default: <bag>_report next to the bag)')
    ap.add_argument('--json', metavar='FILE', help='write the metrics tables as JSON')
    ap.add_argument('--t-from', type=float, default=TRANSIENT, metavar='S',
                    help=f'start of the scored estimation window [s] (default {TRANSIENT:g}: '
                         "the observer's initial transient is not scored)")
    ap.add_argument('--no-plot', action='store_true', help='write no figures')
    bar = ap.add_mutually_exclusive_group()
    bar.add_argument('--progress', dest='progress', action='store_true', default=None,
                     help='always show the progress bar on stderr, even when it is not a '
                          'terminal')
    bar.add_argument('--no-progress', dest='progress', action='store_false',
                     help=f'never show it (default: on a terminal, from '
                          f'{PROGRESS_MIN_MESSAGES} messages on)')
    ap.set_defaults(progress=None)
    return ap.parse_args(argv)


def default_out_dir(bag: Path) -> Path:
    """Return the default figures directory of a bag file or directory (not created here).

    It is ``<bag stem>_report`` next to the bag.
    """
    name = bag.name if bag.is_dir() else bag.stem
    return bag.parent / f'{name}_report'


def _describe(data: ReportData, files: Sequence[Path]) -> List[str]:
    """Return the header lines of the report."""
    c = data.contents
    cfg = data.config
    size = sum(p.stat().st_size for p in files)
    lines = [f'bag {", ".join(str(p) for p in files)} ({size / 1e6:.2f} MB): '
             f'{c.stats.messages} messages of {len(TOPICS)} topics in {c.stats.chunks} chunks '
             f'read in {c.seconds:.2f} s']
    if cfg.from_metadata:
        lines.append(f'scenario {cfg.scenario or "?"}; mode {cfg.mode or "?"}; '
                     f'{cfg.rate_hz:g} Hz; observer {cfg.observer}; events '
                     f'{[e.name for e in data.events] or "none"}')
    lines.append(f'joints {data.samples.joint_names}; {data.t.size} samples, t = '
                 f'{data.t[0]:g} .. {data.t[-1]:g} s; per topic: '
                 + ', '.join(f'{t} {c.counts[t]}' for t in TOPICS))
    return lines


def _warnings(data: ReportData) -> List[str]:
    """Return the warnings about what the bag lacks."""
    c = data.contents
    out = []
    if not data.config.from_metadata:
        out.append(f'the bag has no {METADATA_NAME} metadata (not written by bringup '
                   '--record): reference q_des from the packaged system parameters, no '
                   f'scenario events, estimate labelled {UNKNOWN_OBSERVER}')
    if data.samples.collision is None:
        out.append(f'no {COLLISION} messages: no collision table')
    dropped = {t: n for t, n in data.samples.unmatched.items() if n}
    if dropped:
        out.append('messages without a partner of the same stamp on the other topics, not '
                   'scored: ' + ', '.join(f'{t} {n}' for t, n in dropped.items()))
    for reason, count in c.skipped.items():
        out.append(f'{count} messages set aside ({reason})')
    return out


def run(args: argparse.Namespace, out: Optional[TextIO] = None,
        err: Optional[TextIO] = None) -> int:
    """Report one bag; return the exit status.

    Args:
        args: The command line.
        out: Where the tables go (None: stdout).
        err: Where warnings and the progress bar go (None: stderr).

    Returns:
        :data:`EXIT_OK`, or :data:`EXIT_TRUNCATED` when the bag is truncated or damaged.

    Raises:
        BagError: Not a bag; SampleError (a BagError): topics missing, no complete sample.
        BagConfigError: The bag's run configuration is unusable.
        ReportError: Nothing can be reported (reference, scored window).
    """
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    bag = Path(args.bag)
    files, contents = load_contents(bag, args.progress, file=err,
                                    label=f'report: reading {bag.name}')
    truncated = not contents.stats.complete
    if truncated:
        why = f' ({contents.stats.error})' if contents.stats.error else ''
        print(f'report: warning: {bag}: recovered {contents.stats.messages} messages in '
              f'{contents.stats.chunks} chunks; the file is truncated{why}', file=err,
              flush=True)
    try:
        data = align(contents, bag)
        contact = contact_series(files, data)
        if contact is not None:
            from ..core.sim.contact import contact_event
            data.events = list(data.events) + contact_event(data.t, contact[0])
        tables = metrics_tables(data, args.t_from)
        if contact is not None:
            tables['contact'] = contact_metrics_table(data, *contact)
    except (BagConfigError, ReportError, SampleError) as exc:
        if truncated:
            raise type(exc)(f'{exc}, in what the truncated file holds') from None
        raise
    for line in _describe(data, files):
        print(line, file=out)
    warnings = _warnings(data)
    if not np.any(data.t >= args.t_from):
        warnings.append(f'no sample at or after --t-from {args.t_from:g} s (the samples span '
                        f't = {data.t[0]:g} .. {data.t[-1]:g} s): the estimation errors are '
                        'NaN; pass a smaller --t-from')
    for line in warnings:
        print(f'report: warning: {line}', file=err)
    for table in tables.values():
        print(file=out)
        print(table.to_text(), file=out)
    if args.json:
        Path(args.json).write_text(json.dumps({k: t.to_dict() for k, t in tables.items()},
                                              indent=2))
        print(f'\nmetrics written to {args.json}', file=out)
    if not args.no_plot:
        from .plotting import plot_series
        out_dir = Path(args.out) if args.out else default_out_dir(bag)
        title = data.config.scenario or bag.stem
        s = data.samples
        figures = plot_series(out_dir, s.joint_names, data.t, data.q_des, s.q, s.tau, s.tau_d,
                              data.tau_hat, s.collision, title=title)
        print(f'{len(figures)} figures written to {out_dir}/', file=out)
    out.flush()
    return EXIT_TRUNCATED if truncated else EXIT_OK


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point: report a bag; return the exit status (module docstring).

    Errors are one line on stderr. ``argv``: arguments without the program name (None:
    ``sys.argv``).
    """
    args = parse_args(argv)
    # The reader logs the truncation; the report says it in its own words (and the counts).
    logging.getLogger('almega_fto_ros.recording.reader').setLevel(logging.ERROR)
    try:
        return run(args)
    except AlmegaFtoError as exc:  # BagError, SampleError, BagConfigError, ReportError, ...
        print(f'report: error: {exc}', file=sys.stderr)
        return EXIT_ERROR


if __name__ == '__main__':
    sys.exit(main())
