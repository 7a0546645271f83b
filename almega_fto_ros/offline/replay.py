"""Replay: any observer and the collision detector over the joint states of a recorded bag.

The bag's JointState messages (mapped by joint name) go through the same pipeline as
``fto_observer`` (:mod:`almega_fto_ros.core.estimation.stream`): the step h from the stamps, gaps
bridged up to ``max_gap`` seconds, restarts detected, the effort converted with
``effort_scale``/``effort_offset``. So replaying a bag gives exactly what ``fto_observer``
publishes for the same messages.

Configuration (:func:`configuration`): the options' scenario, else the bag's own parameters
(:func:`~almega_fto_ros.recording.run_config.run_parameters`) when it carries them, else the
packaged ``any_arm`` scenario (the system file's defaults, which fit any number of joints: no
friction, no thresholds); the options' params files and overrides over it. The observer's
nominal rate (the on-grid step rule and gap counting) is the options' rate, by default the
rate of the stamps (:func:`nominal_rate`).

Used by the commands ``replay``, ``calibrate`` and ``tune``.
"""

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..core import params as P
from ..core.estimation.stream import StreamResult, build_stream, run_stream
from ..core.analysis.metrics import MetricsTable, estimation_error_stats, residual_stats
from ..core.dynamics.model import RobotModel
from ..core.scenario import (ANY_ARM, build_model, load_scenario, overrides_from, Scenario,
                             thresholds_set)
from ..errors import ParameterError
from ..recording.messages import COLLISION, ESTIMATES
from ..recording.run_config import run_parameters
from ..recording.samples import JointStream, parse_time_bound, read_joint_stream

NS = 1_000_000_000
#: The name of the scenario made of a bag's own parameters.
BAG_SCENARIO = 'bag_params'


@dataclass
class ReplayOptions:
    """What to replay and how (the options of ``replay``, ``calibrate`` and ``tune``).

    Attributes:
        bag: MCAP file or rosbag2 directory.
        topic: The JointState topic.
        joints: The joints (empty: the observer's ``joint_names``, else the bag's).
        torque: ``effort`` (JointState.effort) or a Float64MultiArray command topic (held).
        rate: Nominal state rate [Hz] (None: from the stamps).
        t_from: Start of the scored part: seconds (``12s``, ``1500ms``) or a percentage of
            the recording (``70%``); '' for the start.
        t_to: End of the scored part (same forms; '' for the end).
        progress: Show the bag read's progress bar.
        observer: Observer form ('' for the configured one).
        scenario: Packaged scenario name or params file (None: the bag's parameters, else
            ``any_arm``).
        params_file: Params files layered over the scenario (later wins).
        system_file: The system params file under the scenario (None: the packaged one).
        set: ``NODE.PARAM=VALUE`` overrides (YAML values), applied last.
    """

    bag: str
    topic: str = '/joint_states'
    joints: List[str] = field(default_factory=list)
    torque: str = 'effort'
    rate: Optional[float] = None
    t_from: str = '0.5s'
    t_to: str = ''
    progress: bool = True
    observer: str = ''
    scenario: Optional[str] = None
    params_file: List[str] = field(default_factory=list)
    system_file: Optional[str] = None
    set: List[str] = field(default_factory=list)


@dataclass
class Replay:
    """A replayed recording.

    Attributes:
        stream: The recorded states.
        scenario: The configuration used.
        observer: The observer form.
        rate_hz: The nominal rate [Hz].
        result: The estimates.
        scored: Mask of the scored states (used and within ``t_from``/``t_to``).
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


def configuration(options: ReplayOptions, metadata: Dict[str, Dict[str, str]]) -> Scenario:
    """Return the scenario of the options, or of the bag's own parameters (module docstring).

    Args:
        options: The replay's options.
        metadata: The bag's Metadata records (``JointStream.metadata``).

    Raises:
        BagConfigError: The bag's configuration is there but unusable.
        ScenarioError, ParameterError: A file or a value of the options.
    """
    overrides = overrides_from(options.set)
    if options.scenario:
        return load_scenario(options.scenario, overrides, options.system_file,
                             options.params_file)
    recorded = run_parameters(metadata, options.bag)
    if recorded is None:
        return load_scenario(ANY_ARM, overrides, options.system_file, options.params_file)
    layer = {node: {'ros__parameters': values} for node, values in recorded.items()}
    return load_scenario(layer, overrides, options.system_file, options.params_file,
                         name=BAG_SCENARIO)


def nominal_rate(stamp_ns: np.ndarray) -> float:
    """Return the rate of the stamps [Hz], rounded to 1 Hz.

    The mean of the steps within 0.5..1.5 times the median step (gaps left out): with jittered
    stamps the mean telescopes, so it is far more precise than the median.

    Raises:
        ParameterError: Fewer than two states with increasing stamps.
    """
    steps = np.diff(np.asarray(stamp_ns, dtype=np.int64))
    steps = steps[steps > 0]
    if not len(steps):
        raise ParameterError('bag', 'one state', 'at least two states with increasing stamps')
    median = float(np.median(steps))
    regular = steps[(steps > 0.5 * median) & (steps < 1.5 * median)]
    return float(max(round(NS / float(np.mean(regular))), 1))


def load(options: ReplayOptions) -> Tuple[JointStream, Scenario, dict, RobotModel]:
    """Read the bag and configure the observer's model (replay, calibrate and tune).

    Returns:
        (the stream mapped to the model's joints, the scenario, the observer's completed
        parameters with ``joint_names`` and ``rate_hz`` set, the nominal model).

    Raises:
        AlmegaFtoError: Bad bag, topic, joints or parameters (one-line message).
    """
    joints = list(options.joints) or None
    probe = read_joint_stream(options.bag, options.topic, joints, options.torque,
                              progress=options.progress)
    scenario = configuration(options, probe.metadata)
    values = dict(scenario.values[P.OBSERVER])
    if joints:
        values['joint_names'] = joints
    elif not values['joint_names'] and (values['urdf_path'] or values['robot_description']):
        values['joint_names'] = list(probe.joint_names)   # a foreign arm: the bag's joints
    with scenario.naming_layers():
        model = build_model(values)
    stream = probe
    if list(model.joint_names) != list(probe.joint_names):
        stream = read_joint_stream(options.bag, options.topic, list(model.joint_names),
                                   options.torque, progress=options.progress)
    values['rate_hz'] = float(options.rate or nominal_rate(stream.stamp_ns))
    return stream, scenario, values, model


def replay(options: ReplayOptions) -> Replay:
    """Read the bag, configure the observer and run it over every state.

    Raises:
        AlmegaFtoError: Bad bag, topic, joints or parameters (one-line message).
    """
    start, cpu = time.perf_counter(), time.process_time()
    stream, scenario, values, model = load(options)
    observer = options.observer or values['observer']
    with scenario.naming_layers():
        pipeline = build_stream(values, model, observer)
    result = run_stream(pipeline, stream.stamp_ns, stream.q, stream.v, stream.effort,
                        convert=options.torque == 'effort')
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    duration = float(stream.t[-1]) if len(stream.t) else 0.0
    t_from = parse_time_bound(options.t_from, duration) if options.t_from else 0.0
    t_to = parse_time_bound(options.t_to, duration) if options.t_to else np.inf
    scored = result.used & (stream.t >= t_from) & (stream.t <= t_to)
    if not scored.any():
        raise ParameterError('--from/--to', f'{options.t_from}..{options.t_to or "end"}',
                             f'a part of the {duration:g} s recording with states')
    return Replay(stream, scenario, observer, values['rate_hz'], result, scored, seconds, cpu)


def figures(rep: Replay) -> dict:
    """Return the figures of a replay: ``{"joints", "samples", "residual", ["error"],
    "collision"}`` (torques [N·m], times [s])."""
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
    """Return the time [s] of the first state flagged within ``mask`` (None if none)."""
    idx = np.flatnonzero(flag & mask)
    return float(t[idx[0]]) if len(idx) else None


def tables(rep: Replay, fig: dict) -> List[MetricsTable]:
    """Return the printed tables of a replay (:func:`figures`)."""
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

    Raises:
        ParameterError: ``path`` exists and ``overwrite`` is False.
    """
    from ..recording.run_bag import bool_cdr, joint_state_cdr
    from ..recording.writer import BagWriter
    tmp = path.with_name(path.name + '.partial')
    names = list(rep.stream.joint_names)
    with BagWriter(tmp, overwrite=True, metadata={'created_by': 'replay',
                                                  'observer': rep.observer}) as bag:
        bag.add_topic(ESTIMATES, 'sensor_msgs/msg/JointState')
        bag.add_topic(COLLISION, 'std_msgs/msg/Bool')
        for k in np.flatnonzero(rep.result.used):
            ns = int(rep.stream.stamp_ns[k])
            bag.write(ESTIMATES, joint_state_cdr(ns, names, effort=rep.result.tau_hat[k]), ns)
            bag.write(COLLISION, bool_cdr(bool(rep.result.collision[k])), ns)
    if path.exists() and not overwrite:
        tmp.unlink()
        raise ParameterError('--out', str(path), 'a file that does not exist (or --overwrite)')
    tmp.replace(path)
    return path


def plot(rep: Replay, directory: Path) -> List[Path]:
    """Write the residual [N·m] per joint over time [s] (and the truth, if any) as PNG
    figures into ``directory``; return their paths."""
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


__all__ = ['BAG_SCENARIO', 'Replay', 'ReplayOptions', 'configuration', 'figures', 'load',
           'nominal_rate', 'plot', 'replay', 'tables', 'write_estimates']
