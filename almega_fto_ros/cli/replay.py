"""``replay``: any observer and the collision detector over the joint states of a recorded bag.

The bag is a rosbag2 MCAP (``bringup --record``, ``simulate --out run.mcap``, ``ros2 bag
record -s mcap`` on any robot). Its JointState messages (``--topic``, mapped by joint name)
go through the same pipeline as ``fto_observer`` (:mod:`almega_fto_ros.core.estimation`): the
step h from the stamps, gaps bridged up to ``max_gap`` seconds, restarts detected, the effort
converted with ``effort_scale``/``effort_offset``. So replaying a bag gives exactly what
``fto_observer`` publishes for the same messages.

Configuration (as ``simulate``): ``--scenario``, ``--params-file`` (repeatable, e.g. the output
of ``identify`` and ``calibrate``), ``--set NODE.PARAM=VALUE``. Without ``--scenario`` the
bag's own parameters are used when it carries them (bags of ``bringup --record`` and
``simulate --out``), else the packaged ``any_arm`` scenario (the system file's defaults,
which fit any number of joints: no friction, no thresholds). The observer's nominal rate (the
on-grid step rule and gap counting) is ``--rate``, by default the median step of the stamps
rounded to 1 Hz.

Printed (and written with ``--json FILE``), over the scored part (``--from``/``--to``): per
joint the residual's RMS, max and 99.9th percentile (the phantom torque when the motion is
contact-free), and, when the bag has the ground truth (our simulator's
``/almega_sim/true_disturbance``), the estimation error ``tau_hat - tau_d``. ``--out BAG``
writes the estimates as the observer's topics; ``--plot DIR`` writes figures.

Examples::

    replay run.mcap
    replay franka.mcap --params-file panda.yaml --set fto_observer.observer=gmo --from 70%
    replay run.mcap --params-file out/ident/identified.yaml --json residual.json

Exit status: 0 on success; 2 on bad input (no such bag, topic or joints, bad parameters).
"""

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import yaml

from ..core import params as P
from ..core.estimation import StreamResult, build_stream, run_stream
from ..core.kernel import describe as describe_kernel
from ..core.metrics import MetricsTable, estimation_error_stats, residual_stats
from ..core.model import RobotModel
from ..core.scenario import ANY_ARM, Scenario, build_model, thresholds_set
from ..errors import ParameterError
from ..recording.samples import JointStream, parse_time_bound, read_joint_stream
from ..recording.writer import METADATA_NAME
from .config import add_config_arguments, run_command, scenario_from_args

NS = 1_000_000_000


def add_stream_arguments(ap: argparse.ArgumentParser, default_from: str = '0.5s') -> None:
    """Add the options that select the recorded stream and its scored part."""
    ap.add_argument('bag', help='MCAP file or rosbag2 directory')
    ap.add_argument('--topic', default='/joint_states', help='JointState topic')
    ap.add_argument('--joints', default='',
                    help="comma-separated joints (default: the observer's joint_names, else "
                         "the bag's)")
    ap.add_argument('--torque', default='effort',
                    help="'effort' (JointState.effort) or a Float64MultiArray command topic "
                         '(zero-order hold), e.g. /effort_controller/commands')
    ap.add_argument('--rate', type=float,
                    help='nominal state rate [Hz] (default: from the stamps)')
    ap.add_argument('--from', dest='t_from', default=default_from,
                    help='start of the scored part, with its unit: seconds (12s, 1500ms) or a '
                         'percentage of the recording (70%%); a bare number other than 0 is '
                         f'refused (0.7: 0.7s or 70%%?); default {default_from}')
    ap.add_argument('--to', dest='t_to', default='',
                    help='end of the scored part (same forms; default the end)')
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    add_config_arguments(ap, default_scenario=None)


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line."""
    ap = argparse.ArgumentParser(prog='replay', description=__doc__.split('\n\n')[0])
    add_stream_arguments(ap)
    ap.add_argument('--observer', default='', help='observer form (default: configured)')
    ap.add_argument('--json', help='write the figures as JSON')
    ap.add_argument('--out', help='write the estimates as the observer topics to this MCAP')
    ap.add_argument('--plot', metavar='DIR', help='write PNG figures into DIR')
    ap.add_argument('--overwrite', action='store_true', help='replace existing outputs')
    return ap.parse_args(argv)


@dataclass
class Replay:
    """A replayed recording.

    Attributes:
        stream: The recorded states.
        scenario: The configuration used.
        observer: The observer form.
        rate_hz: The nominal rate [Hz].
        result: The estimates.
        scored: Mask of the scored states (used and within --from/--to).
        seconds: Wall time from the start of the bag read to the last estimate [s]
            (interpreter start and imports apart).
        cpu_seconds: The process's CPU time over the same part [s].
    """

    stream: JointStream
    scenario: Scenario
    observer: str
    rate_hz: float
    result: StreamResult
    scored: np.ndarray
    seconds: float
    cpu_seconds: float = 0.0


def configuration(args: argparse.Namespace, metadata: Dict[str, Dict[str, str]]) -> Scenario:
    """Return the scenario of the options, or of the bag's own parameters (see docstring)."""
    if args.scenario:
        return scenario_from_args(args)
    text = metadata.get(METADATA_NAME, {}).get('params_yaml')
    if not text:
        return scenario_from_args(args, ANY_ARM)
    try:
        tree = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ParameterError('bag metadata params_yaml', '...', f'a params file ({exc})') from None
    if not isinstance(tree, dict):
        raise ParameterError('bag metadata params_yaml', str(tree)[:40], 'a params file')
    # The nodes' schema parameters only: node-only ones (mode, wait_subscribers, ...) and the
    # recorder's section do not configure the observer.
    kept = {}
    for node in P.NODES:
        flat = P.flatten((tree.get(node) or {}).get('ros__parameters', {}))
        names = {spec.name for spec in P.SCHEMA[node]}
        kept[node] = {'ros__parameters': {
            k: v for k, v in flat.items()
            if k in names or (node == P.SIM and k.startswith('disturbance.'))}}
    with tempfile.TemporaryDirectory(prefix='almega_replay_') as tmp:
        path = Path(tmp) / 'bag_params.yaml'
        path.write_text(yaml.safe_dump(kept))
        return scenario_from_args(args, str(path))


def nominal_rate(stamp_ns: np.ndarray) -> float:
    """Return the rate of the stamps [Hz], rounded to 1 Hz.

    The mean of the steps within 0.5..1.5 times the median step (gaps left out): with jittered
    stamps the mean telescopes, so it is far more precise than the median.
    """
    steps = np.diff(np.asarray(stamp_ns, dtype=np.int64))
    steps = steps[steps > 0]
    if not len(steps):
        raise ParameterError('bag', 'one state', 'at least two states with increasing stamps')
    median = float(np.median(steps))
    regular = steps[(steps > 0.5 * median) & (steps < 1.5 * median)]
    return float(max(round(NS / float(np.mean(regular))), 1))


def load(args: argparse.Namespace) -> Tuple[JointStream, Scenario, dict, RobotModel]:
    """Read the bag and configure the observer's model (replay, calibrate and tune).

    Returns:
        (the stream mapped to the model's joints, the scenario, the observer's completed
        parameters with ``joint_names`` and ``rate_hz`` set, the nominal model).

    Raises:
        AlmegaFtoError: Bad bag, topic, joints or parameters (one-line message).
    """
    joints = [j.strip() for j in args.joints.split(',') if j.strip()] or None
    probe = read_joint_stream(args.bag, args.topic, joints, args.torque,
                              progress=not args.no_progress)
    scenario = configuration(args, probe.metadata)
    values = dict(scenario.values[P.OBSERVER])
    if joints:
        values['joint_names'] = joints
    elif not values['joint_names'] and (values['urdf_path'] or values['robot_description']):
        values['joint_names'] = list(probe.joint_names)   # a foreign arm: the bag's joints
    model = build_model(values)
    stream = probe
    if list(model.joint_names) != list(probe.joint_names):
        stream = read_joint_stream(args.bag, args.topic, list(model.joint_names), args.torque,
                                   progress=not args.no_progress)
    values['rate_hz'] = float(args.rate or nominal_rate(stream.stamp_ns))
    return stream, scenario, values, model


def replay(args: argparse.Namespace) -> Replay:
    """Read the bag, configure the observer and run it over every state.

    Raises:
        AlmegaFtoError: Bad bag, topic, joints or parameters (one-line message).
    """
    start, cpu = time.perf_counter(), time.process_time()
    stream, scenario, values, model = load(args)
    observer = args.observer if getattr(args, 'observer', '') else values['observer']
    pipeline = build_stream(values, model, observer)
    result = run_stream(pipeline, stream.stamp_ns, stream.q, stream.v, stream.effort,
                        convert=args.torque == 'effort')
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    duration = float(stream.t[-1]) if len(stream.t) else 0.0
    t_from = parse_time_bound(args.t_from, duration) if args.t_from else 0.0
    t_to = parse_time_bound(args.t_to, duration) if args.t_to else np.inf
    scored = result.used & (stream.t >= t_from) & (stream.t <= t_to)
    if not scored.any():
        raise ParameterError('--from/--to', f'{args.t_from}..{args.t_to or "end"}',
                             f'a part of the {duration:g} s recording with states')
    return Replay(stream, scenario, observer, values['rate_hz'], result, scored, seconds, cpu)


def figures(rep: Replay) -> dict:
    """Return the figures of a replay: ``{"joints", "samples", "residual", ["error"]}``."""
    res = residual_stats(rep.result.tau_hat[rep.scored])
    out = {'joints': list(rep.stream.joint_names), 'samples': int(res.samples),
           'residual': {'rms': res.rms.tolist(), 'max': res.max_abs.tolist(),
                        'p999': res.p999.tolist()}}
    truth = rep.stream.truth
    if truth is not None:
        mask = rep.scored & np.all(np.isfinite(truth), axis=1)
        if mask.any():
            err = estimation_error_stats(rep.stream.t[mask], truth[mask],
                                         rep.result.tau_hat[mask])
            out['error'] = {'rms': err.rms.tolist(), 'max': err.max_abs.tolist()}
    out['collision'] = {'flagged_states': int(rep.result.collision[rep.scored].sum()),
                        'first_flag_s': _first(rep.stream.t, rep.result.collision, rep.scored),
                        'detector': 'on' if thresholds_set(rep.scenario.values[P.OBSERVER])
                        else 'off',
                        'levels': {'contact': _level(rep, rep.result.contact),
                                   'collision': _level(rep, rep.result.collision)}}
    return out


def _level(rep: Replay, flag: np.ndarray) -> dict:
    """Return one detector level's figures over the scored part.

    ``events``: how often the level was entered (a state flagged after one that was not, or
    the first scored state flagged); ``flagged_s``: the time at the level [s], each flagged
    state counting the interval that ended at its stamp (the first state: the median step);
    ``flagged_states`` and ``first_s`` (None if never).
    """
    t = rep.stream.t
    mask = rep.scored
    on = np.asarray(flag, bool) & mask
    idx = np.flatnonzero(mask)
    scored_on = on[idx]
    entered = int(scored_on[0]) + int(np.sum(scored_on[1:] & ~scored_on[:-1])) if len(idx) \
        else 0
    steps = np.diff(t, prepend=t[0]) if len(t) else np.zeros(0)
    if len(t) > 1:
        steps[0] = float(np.median(np.diff(t)))
    return {'events': entered, 'flagged_s': round(float(steps[on].sum()), 6),
            'flagged_states': int(on.sum()), 'first_s': _first(t, on, mask)}


def _first(t: np.ndarray, flag: np.ndarray, mask: np.ndarray) -> Optional[float]:
    idx = np.flatnonzero(flag & mask)
    return float(t[idx[0]]) if len(idx) else None


def tables(rep: Replay, fig: dict) -> List[MetricsTable]:
    """Return the printed tables of a replay."""
    names = fig['joints']
    r = fig['residual']
    res = (MetricsTable(names, f'{rep.observer}: residual tau_hat_d (phantom torque when '
                               'contact-free)')
           .add('rms', np.array(r['rms']), 'N·m').add('max', np.array(r['max']), 'N·m')
           .add('p99.9', np.array(r['p999']), 'N·m'))
    out = [res]
    if 'error' in fig:
        e = fig['error']
        out.append(MetricsTable(names, f'{rep.observer}: tau_hat_d - tau_d (ground truth)')
                   .add('rms', np.array(e['rms']), 'N·m').add('max', np.array(e['max']), 'N·m'))
    return out


def write_estimates(rep: Replay, path: Path, overwrite: bool) -> Path:
    """Write the estimates as ``/fto_observer/external_joint_torques`` and ``.../collision``.

    Each estimate carries the stamp of its state; log times are the stamps.
    """
    from ..recording.run_bag import bool_cdr, joint_state_cdr
    from ..recording.writer import BagWriter
    tmp = path.with_name(path.name + '.partial')
    names = list(rep.stream.joint_names)
    with BagWriter(tmp, overwrite=True, metadata={'created_by': 'replay',
                                                  'observer': rep.observer}) as bag:
        bag.add_topic('/fto_observer/external_joint_torques', 'sensor_msgs/msg/JointState')
        bag.add_topic('/fto_observer/collision', 'std_msgs/msg/Bool')
        for k in np.flatnonzero(rep.result.used):
            ns = int(rep.stream.stamp_ns[k])
            bag.write('/fto_observer/external_joint_torques',
                      joint_state_cdr(ns, names, effort=rep.result.tau_hat[k]), ns)
            bag.write('/fto_observer/collision', bool_cdr(bool(rep.result.collision[k])), ns)
    if path.exists() and not overwrite:
        tmp.unlink()
        raise ParameterError('--out', str(path), 'a file that does not exist (or --overwrite)')
    tmp.replace(path)
    return path


def plot(rep: Replay, directory: Path) -> List[Path]:
    """Write the residual per joint over time (and the truth, if any) as PNG figures."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    directory.mkdir(parents=True, exist_ok=True)
    t, est, n = rep.stream.t, rep.result.tau_hat, len(rep.stream.joint_names)
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.8 * n + 1), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        ax.plot(t, est[:, j], lw=0.6, label='tau_hat_d')
        if rep.stream.truth is not None:
            ax.plot(t, rep.stream.truth[:, j], lw=0.6, label='tau_d (truth)')
        ax.set_ylabel(f'{rep.stream.joint_names[j]}\n[N·m]')
        ax.grid(True, lw=0.3)
    axes[0, 0].legend(loc='upper right', fontsize=8)
    axes[-1, 0].set_xlabel('t [s]')
    fig.suptitle(f'replay: {rep.observer}, residual per joint')
    fig.tight_layout()
    out = directory / 'replay_residual.png'
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return [out]


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse existing outputs before any work (nothing is overwritten without --overwrite)."""
    for name in ('json', 'out'):
        value = getattr(args, name, None)
        if value and Path(value).exists() and not args.overwrite:
            raise ParameterError(f'--{name}', value, 'a path that does not exist (or '
                                 '--overwrite)')


def run(args: argparse.Namespace) -> int:
    """Replay the bag; return the exit status."""
    check_outputs(args)
    rep = replay(args)
    fig = figures(rep)
    s = rep.stream
    n_states = len(s.t)
    print(f'bag {args.bag}: {n_states} states of {args.topic} over {s.t[-1]:.3f} s; joints '
          f'{list(s.joint_names)}; torque from {args.torque}')
    if s.skipped:
        print('skipped: ' + ', '.join(f'{k} {v}' for k, v in sorted(s.skipped.items())))
    c = rep.result.counters
    print(f'observer {rep.observer} at nominal {rep.rate_hz:g} Hz: {c["updates"]} updates, '
          f'{c["gaps"]} gaps ({c["states_missed"]} states missing), {c["gap_resets"]} gap '
          f'resets, {c["restarts_detected"]} restarts, {c["stamp_outliers"]} outlier stamps')
    wall, cpu = max(rep.seconds, 1e-9), max(rep.cpu_seconds, 1e-9)
    print(f'bag read to last estimate: {rep.seconds:.2f} s ({s.t[-1] / wall:.0f}x real time; '
          f'{rep.cpu_seconds:.2f} s of CPU, {s.t[-1] / cpu:.0f}x); {describe_kernel()}')
    print(f'scored: {fig["samples"]} states')
    col = fig['collision']
    if col['detector'] == 'off':
        print('detector off: no collision thresholds for this arm (run calibrate)')
    else:
        print('detector: ' + '; '.join(
            f"{level} level entered {v['events']} time(s), {v['flagged_s']:.3f} s flagged"
            for level, v in col['levels'].items()))
    for table in tables(rep, fig):
        print()
        print(table.to_text())
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=2))
        print(f'\nfigures written to {args.json}')
    if args.out:
        path = write_estimates(rep, Path(args.out), args.overwrite)
        print(f'estimates written to {path}')
    if args.plot:
        files = plot(rep, Path(args.plot))
        print(f'{len(files)} figure(s) written to {args.plot}/')
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    return run_command('replay', parse_args, run, argv)


if __name__ == '__main__':
    sys.exit(main())
