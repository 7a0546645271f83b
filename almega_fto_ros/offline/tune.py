"""Tune: observer, gains and collision thresholds chosen on a contact-free recording (the
``tune`` command's library; the method: :mod:`almega_fto_ros.core.analysis.tuning`).

The recording is read and the model configured as ``replay`` does (:func:`.replay.load`);
:func:`prepare` gives the tuning's inputs (the recording with the torque converted, the
parts, the candidates, the settings with :func:`.thresholds.thresholds` as the rule),
:func:`~almega_fto_ros.core.analysis.tuning.tune` runs them; :func:`write_params`, :func:`to_dict`
and :func:`plot` give the chosen candidate's params file, the table as data and the figure.
"""

import math
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np
import yaml

from ..core.analysis import tuning as T
from ..core.dynamics.model import as_vector, RobotModel
from ..recording.samples import JointStream, parse_time_bound
from .replay import load, ReplayOptions
from .thresholds import thresholds

#: The figure :func:`plot` writes.
FIGURE = 'tune_delay_vs_threshold.png'


@dataclass
class TuneOptions:
    """The tuning's options (``tune``'s besides the stream's).

    Attributes:
        grid: Candidate specs (:func:`~almega_fto_ros.core.analysis.tuning.parse_grid`).
        margin: Contact threshold = margin x residual peak (>= 1).
        collision_ratio: Collision threshold = ratio x contact threshold (>= 1).
        floor: Smallest contact threshold [N·m].
        split: End of the threshold part, start of the validation part: seconds or a
            percentage of the scored part.
        step: Reference joint-torque step [N·m], both signs.
        force: Reference tool force [N] (0: none).
        force_dirs: Tool-force directions, signed base axes.
        starts: Start instants per reference contact.
        window: Time a reference contact is watched [s].
    """

    grid: Sequence[str] = T.DEFAULT_GRID
    margin: float = 1.5
    collision_ratio: float = 1.5
    floor: float = 0.5
    split: str = '50%'
    step: float = 20.0
    force: float = 150.0
    force_dirs: Sequence[str] = field(default_factory=lambda: list(T.DEFAULT_DIRECTIONS))
    starts: int = 5
    window: float = 0.3


@dataclass
class TuneSetup:
    """What a tuning runs on.

    Attributes:
        recording: The states, the torque converted (:func:`recording`).
        values: The observer's completed parameters with ``rate_hz`` set.
        model: The nominal model.
        label: The configuration: the scenario and the params files.
        parts: The threshold and validation parts.
        candidates: The grid's candidates.
        settings: The thresholds rule and the reference contacts.
    """

    recording: T.Recording
    values: dict
    model: RobotModel
    label: str
    parts: T.Parts
    candidates: List[T.Candidate]
    settings: T.TuningSettings


def prepare(stream: ReplayOptions, options: TuneOptions) -> TuneSetup:
    """Check the options, read the bag and configure the model as ``replay`` does.

    Raises:
        AlmegaFtoError: A bad margin, ratio or floor (before the bag is read), bad bag,
            topic, joints, parameters, grid or parts.
    """
    rule = partial(thresholds, margin=options.margin, collision_ratio=options.collision_ratio,
                   floor=options.floor)
    rule(np.zeros((1, 1)))      # refuse a bad margin, ratio or floor before reading the bag
    settings = T.TuningSettings(rule, options.step, options.force,
                                [d for d in options.force_dirs if d.strip()],
                                options.starts, options.window)
    joint_stream, scenario, values, model = load(stream)
    label = ' + '.join([scenario.name] + [Path(f).name for f in stream.params_file])
    candidates = T.parse_grid(options.grid, values)
    rec = recording(joint_stream, values, stream.torque == 'effort')
    parts = parts_of(stream.t_from, options.split, stream.t_to, rec.t)
    return TuneSetup(rec, values, model, label, parts, candidates, settings)


def recording(stream: JointStream, values: dict, convert: bool) -> T.Recording:
    """Return the stream as a :class:`~.tuning.Recording`, the effort converted to torque."""
    n = len(stream.joint_names)
    tau = stream.effort
    if convert:
        scale = as_vector('effort_scale', values['effort_scale'], n)
        offset = as_vector('effort_offset', values['effort_offset'], n)
        if not (np.all(scale == 1.0) and np.all(offset == 0.0)):
            tau = scale * tau + offset
    return T.Recording(list(stream.joint_names), stream.stamp_ns, stream.t, stream.q,
                       stream.v, tau)


def parts_of(t_from: str, split: str, t_to: str, t: np.ndarray) -> T.Parts:
    """Return the threshold and validation parts of the bounds (seconds or percentages, as
    ``--from``, ``--split``, ``--to``; a percentage of ``split`` is of ``t_from..t_to``) over
    the sample times ``t`` [s]."""
    duration = float(t[-1])
    start = parse_time_bound(t_from, duration) if t_from else 0.0
    end = min(parse_time_bound(t_to, duration), duration) if t_to else duration
    split = str(split).strip()
    if split.endswith('%'):
        t_split = start + parse_time_bound(split, max(end - start, 0.0))
    else:
        t_split = parse_time_bound(split, duration)
    return T.split_parts(t, start, t_split, end)


def ms_text(seconds: float) -> str:
    """Return a delay [s] as milliseconds, ``never`` if infinite, ``-`` if none."""
    if math.isnan(seconds):
        return '-'
    return 'never' if seconds == math.inf else f'{1e3 * seconds:.1f}'


def _number(x: float) -> Optional[float]:
    return float(x) if math.isfinite(x) else None


def to_dict(tuning: T.TuningResult, joint_names: List[str]) -> dict:
    """Return the table as JSON-ready data (delays [s]; never detected: null)."""
    rows = []
    for i, r in enumerate(tuning.results):
        rows.append({
            'label': r.candidate.label, 'observer': r.candidate.observer,
            'gains': r.candidate.gains, 'chosen': i == tuning.chosen,
            'admissible': r.admissible, 'peak': r.peak.tolist(),
            'contact_threshold': r.contact.tolist(), 'collision_threshold': r.collision.tolist(),
            'validation_peak': r.validation_peak.tolist(), 'margin': _number(r.margin),
            'false_positives': r.false_positives, 'contact_alarms': r.contact_alarms,
            'first_false_positive_s': r.first_false_positive,
            'worst_delay_s': _number(r.worst()), 'worst_step_delay_s': _number(r.worst('step')),
            'worst_tool_delay_s': _number(r.worst('tool')), 'undetected': r.undetected,
            'seconds': r.seconds,
            'contacts': [{'label': o.label, 'kind': o.kind, 't_start': o.t_start,
                          'delay_s': _number(o.delay),
                          'contact_delay_s': _number(o.contact_delay)} for o in r.outcomes]})
    best = tuning.best
    return {'joints': list(joint_names), 'chosen': best.candidate.label if best else None,
            'parts': {'k_from': tuning.parts.k_from, 'k_split': tuning.parts.k_split,
                      'k_end': tuning.parts.k_end},
            'seconds': tuning.seconds, 'cache_hits': tuning.cache_hits, 'candidates': rows}


def plot(tuning: T.TuningResult, directory: Path, title: str) -> Path:
    """Write the worst delay against the mean contact threshold of every candidate.

    Each point is numbered as its row of the table (listed on the right); log delay axis,
    never-detected contacts on the dashed line above the others.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.ticker
    import matplotlib.pyplot as plt
    directory.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.5), gridspec_kw={'width_ratios': [1, 1, 0.6]})
    finite = [1e3 * r.worst(k) for r in tuning.results for k in ('step', 'tool')
              if math.isfinite(r.worst(k))]
    top = 1.5 * max(finite) if finite else 1.0
    low = 0.8 * min(finite) if finite else 0.5
    colors = {'gmo': 'tab:blue', 'fto_momentum': 'tab:orange', 'fto_reduced': 'tab:green',
              'fto_full': 'tab:red'}
    for ax, kind in zip(axes[:2], ('step', 'tool')):
        for i, r in enumerate(tuning.results):
            delay = r.worst(kind)
            if math.isnan(delay):
                continue
            x = float(np.mean(r.contact))
            y = 1e3 * delay if math.isfinite(delay) else top
            color = colors.get(r.candidate.observer, 'tab:gray')
            ax.scatter([x], [y], marker='o' if math.isfinite(delay) else '^', s=40,
                       facecolors=color if r.admissible else 'none', edgecolors=color,
                       zorder=3)
            if i == tuning.chosen:
                ax.scatter([x], [y], s=220, facecolors='none', edgecolors='k', zorder=4)
            ax.annotate(str(i + 1), (x, y), fontsize=7, xytext=(3, 3),
                        textcoords='offset points')
        ax.axhline(top, color='0.6', lw=0.6, ls='--')
        ax.set_yscale('log')
        ax.set_ylim(low, 1.3 * top)
        ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_title(f'reference {"joint steps" if kind == "step" else "tool forces"}')
        ax.set_xlabel('mean contact threshold [N·m]')
        ax.grid(True, which='both', lw=0.3)
    axes[0].set_ylabel('worst detection delay [ms] (dashed: never detected)')
    axes[2].axis('off')
    listing = [f'{i + 1:>2} {"*" if i == tuning.chosen else " "} {r.candidate.label}'
               for i, r in enumerate(tuning.results)]
    axes[2].text(0.0, 1.0, '\n'.join(listing), va='top', family='monospace', fontsize=7,
                 transform=axes[2].transAxes)
    fig.suptitle(title + '\nfilled: admissible (no false positive, every contact detected); '
                 'hollow: not; ringed: chosen; blue: GMO, orange: momentum FTO', fontsize=9)
    fig.tight_layout()
    out = directory / FIGURE
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_params(tuning: T.TuningResult, values: dict, options: TuneOptions, bag: str,
                 out: Path, names: List[str]) -> Path:
    """Write the chosen candidate's params YAML to ``out`` (atomically) and return its path;
    the header says where it comes from (``bag``) and by which rule."""
    best = tuning.best
    header = (f'# Chosen by tune from {Path(bag).name} among {len(tuning.results)} '
              f'candidates: {best.candidate.label}.\n# Thresholds: contact = max('
              f'{options.margin:g} x peak, {options.floor:g} N·m) over the first part, '
              f'collision = {options.collision_ratio:g} x contact; no false positive on the '
              f'validation part; worst delay {ms_text(best.worst("step"))} ms (steps of '
              f'{options.step:g} N·m), {ms_text(best.worst("tool"))} ms (tool force of '
              f'{options.force:g} N).\n'
              '# Residual peak per joint [N·m]: '
              + ', '.join(f'{n} {p:.4g}' for n, p in zip(names, best.peak)) + '\n')
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.partial')
    tmp.write_text(header + yaml.safe_dump(T.params_tree(best, values), sort_keys=False))
    tmp.replace(out)
    return out


__all__ = ['FIGURE', 'TuneOptions', 'TuneSetup', 'ms_text', 'parts_of', 'plot', 'prepare',
           'recording', 'to_dict', 'write_params']
