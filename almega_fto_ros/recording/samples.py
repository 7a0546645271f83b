"""From a bag to samples: the one module that reads joint data out of rosbag2 MCAP bags.

Shared by ``report``, ``replay``, ``identify`` and ``calibrate``. Two readers:

- :func:`read_joint_stream`: every ``sensor_msgs/JointState`` of one topic of any rosbag2 MCAP
  bag (ours, rosbag2's, any robot driver's), mapped by joint name to a fixed joint order, with
  the torque from ``effort`` or from a command topic (zero-order hold), validated sample by
  sample, and the simulator's ground truth when the bag has it: a :class:`JointStream`;
- :func:`read_contents` and :func:`align_contents`: the report's series (estimates, ground
  truth, states, collision flags), per stamp, then the samples that have all three.

Layout: the bag's files, progress bar, decoded messages and :class:`JointMap` are in
:mod:`.messages`, the fast CDR decoders in :mod:`.cdr`, the JointState topics as per-layout
tables (read by the compiled kernel, or by the Python reference) in :mod:`.columns`, the
report's per-stamp series and their alignment in :mod:`.contents`; this module has the joint stream
(:func:`read_joint_stream`, :func:`parse_time_bound`) and re-exports the others' public names,
so that ``from almega_fto_ros.recording.samples import ...`` keeps working.

Joint mapping: every JointState is mapped by ``name`` (:class:`JointMap`), never by order: a
driver's message may carry more joints (a gripper) in any order. A message without names is
taken positionally when its arrays have exactly one value per joint.

Decoding: the JointStates are decoded by the compiled kernel into per-layout tables
(:func:`~.columns.read_columns`, the names mapped once per name list) when it is built; the
Python reference, and every payload the kernel leaves, decode the CDR payloads of JointState,
Float64MultiArray and Bool (plain CDR, either byte order) with :mod:`.cdr`, straight into
numpy arrays; any other encoding or type goes through mcap-ros2-support's decoder (from the
schema in the bag), as :func:`~.reader.read_bag` does. A truncated bag (killed recorder) is
read up to its last complete chunk; :class:`~.reader.ReadStats` says how much was recovered.
"""

from dataclasses import dataclass, replace
import math
import os
from pathlib import Path
import re
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
from tqdm import tqdm

from ..errors import ParameterError
from .cdr import BOOL, FLOAT64_MULTI_ARRAY, JOINT_STATE, JointStateMsg, NS  # noqa: F401
from .columns import JointStateColumns, read_columns
from .contents import (align_contents, AlignedSamples, BagContents, check_topics,  # noqa: F401
                       collision_at, load_contents, missing_topics_message,
                       PROGRESS_MIN_MESSAGES, read_contents, REQUIRED, sample_times, TOPICS,
                       WALL_CLOCK_STAMP)
from .messages import (_ChannelDecoder, bag_files, COLLISION,  # noqa: F401
                       COMMANDS, ESTIMATES, iter_messages, JointMap, merge_stats, progress,
                       RawMessage, SampleError, STATES, summary_counts, TRUTH)
from .reader import ReadStats

#: ``torque`` value of :func:`read_joint_stream` that takes the torque from ``effort``.
EFFORT = 'effort'

#: Reasons a JointState sample is skipped (keys of :attr:`JointStream.skipped`), in the order
#: they are checked: a sample is counted once, under the first that applies.
SKIP_MALFORMED = 'malformed CDR'  # the payload does not decode (set aside while reading)
SKIP_MISSING_JOINTS = 'missing joints'
SKIP_DUPLICATE_NAMES = 'duplicate joint names'
SKIP_LENGTHS = 'wrong array lengths'
SKIP_NON_FINITE = 'non-finite values'  # in q, v or effort; later: in the command held
SKIP_NO_COMMAND = 'before the first command'
SKIP_REPEATED = 'repeated stamp'
SKIP_BACKWARDS = 'backwards stamp'


# -- the joint stream ------------------------------------------------------------------------


_BOUND_RE = re.compile(r'^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(%|ms|s)?\s*$')


def parse_time_bound(text: Union[str, float, int], duration: float) -> float:
    """Return a time bound [s from the first sample] given as seconds or as a percentage.

    The rule: typed text states its unit, so that ``0.7`` can be read neither as 0.7 s nor as
    70 %: ``s`` for seconds (``12s``), ``ms`` for milliseconds (``1500ms``), ``%`` for that
    percentage of ``duration`` (``70%``: 0.7 * duration). A bare number is refused, except 0
    (the start, whatever the unit). A float or int passed by code is seconds. Bounds are
    non-negative; a percentage is at most 100.

    Args:
        text: The bound as typed (a float or int is seconds).
        duration: The run's duration [s] (for percentages).

    Returns:
        The bound [s].

    Raises:
        ParameterError: Not of those forms, negative, or a percentage above 100.
    """
    expected = ("a time with its unit: seconds ('12s', '1500ms') or a percentage of the "
                "recording ('70%'), >= 0")
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        value = float(text)
        if not (math.isfinite(value) and value >= 0):
            raise ParameterError('time bound', text, expected)
        return value
    match = _BOUND_RE.match(str(text))
    if match is None:
        raise ParameterError('time bound', text, expected)
    value, unit = float(match.group(1)), match.group(2)
    if unit is None and value != 0:
        raise ParameterError('time bound', text, f"a unit: '{match.group(1)}s' (seconds) or "
                             f"'{value * 100 if value <= 1 else value:g}%' (of the recording)")
    if unit == '%':
        if value > 100:
            raise ParameterError('time bound', text, 'a percentage of the duration <= 100%')
        return value / 100.0 * float(duration)
    return value / 1000.0 if unit == 'ms' else value


@dataclass
class JointStream:
    """The JointState samples of one topic of a bag, mapped by name (N samples, n joints).

    Attributes:
        joint_names: The joints, in the order of the arrays' columns.
        stamp_ns: ``header.stamp`` [ns], strictly increasing, int64 (N,).
        t: Sample times [s] (N,): the stamps relative to the first sample read.
        q: Positions [rad] (N, n).
        v: Velocities [rad/s] (N, n); NaN rows for messages without velocity.
        effort: The torque [N·m] (N, n): ``JointState.effort``, or the command held.
        has_velocity: True when every sample carries a velocity.
        truth: The ground truth tau_d [N·m] (N, n) aligned by stamp (NaN rows where the truth
            topic has no message of that stamp); None when the bag has no truth topic.
        skipped: Samples (and truth or command messages) set aside, per reason.
        counts: Messages read per topic.
        stats: What the read recovered (messages, chunks, complete, topics, ...).
        metadata: The bag's Metadata records, ``{name: {key: value}}``.
        topic: The JointState topic.
        torque: Where ``effort`` comes from: ``'effort'`` or the command topic.
        path: The bag.
    """

    joint_names: List[str]
    stamp_ns: np.ndarray
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    effort: np.ndarray
    has_velocity: bool
    truth: Optional[np.ndarray]
    skipped: Dict[str, int]
    counts: Dict[str, int]
    stats: ReadStats
    metadata: Dict[str, Dict[str, str]]
    topic: str = STATES
    torque: str = EFFORT
    path: str = ''

    def __len__(self) -> int:
        """Return the number of samples."""
        return int(self.t.size)

    @property
    def duration(self) -> float:
        """The time the samples span [s] (0 for fewer than two)."""
        return float(self.t[-1] - self.t[0]) if self.t.size > 1 else 0.0

    def select(self, t_from: Union[str, float, None] = None,
               t_to: Union[str, float, None] = None) -> 'JointStream':
        """Return the samples with ``t_from <= t <= t_to`` (same time base, ``t`` unchanged).

        Args:
            t_from: First time kept: seconds or a percentage of the duration, see
                :func:`parse_time_bound` (``'70%'``, ``'12s'``, ``12.0``); None: from the start.
            t_to: Last time kept, likewise; None: to the end.

        Returns:
            A new stream (arrays copied; counts, skips, stats and metadata shared).

        Raises:
            ParameterError: A bound cannot be parsed, or ``t_from`` is after ``t_to``.
            SampleError: No sample in the interval.
        """
        t0 = float(self.t[0]) if self.t.size else 0.0
        lo = -math.inf if t_from is None else t0 + parse_time_bound(t_from, self.duration)
        hi = math.inf if t_to is None else t0 + parse_time_bound(t_to, self.duration)
        if lo > hi:
            raise ParameterError('time bounds', (t_from, t_to), 'from <= to')
        keep = (self.t >= lo) & (self.t <= hi)
        if not keep.any():
            raise SampleError(f'{self.path}: no sample between {t_from} and {t_to} (the samples '
                              f'span t = {t0:g} .. {t0 + self.duration:g} s)')
        return replace(self, stamp_ns=self.stamp_ns[keep], t=self.t[keep], q=self.q[keep],
                       v=self.v[keep], effort=self.effort[keep],
                       truth=None if self.truth is None else self.truth[keep])


def _add(skipped: Dict[str, int], reason: str, count: int = 1) -> None:
    if count:
        skipped[reason] = skipped.get(reason, 0) + int(count)


def _map_states(states: JointStateColumns, joints: JointMap, need_effort: bool,
                skipped: Dict[str, int]) -> Tuple[np.ndarray, ...]:
    """Map the state messages by name (once per layout) and check them; return the rows
    kept, in file order.

    Returns:
        ``(message index, q, v, effort or None, has velocity)`` of the messages kept.
    """
    n = len(joints.names)
    rows, qs, vs, es, hv = [], [], [], [], []
    for layout in states.layouts:
        names, (n_pos, n_vel, n_eff), members = layout.names, layout.counts, layout.rows
        index = joints.index(names)
        width = len(names) if names else n
        if index is None:
            _add(skipped, SKIP_MISSING_JOINTS, members.size)
            continue
        if len(set(names)) != len(names):
            _add(skipped, SKIP_DUPLICATE_NAMES, members.size)
            continue
        if n_pos != width or n_vel not in (0, width) or (need_effort and n_eff != width):
            _add(skipped, SKIP_LENGTHS, members.size)
            continue
        q = layout.field(0)[:, index]
        v = layout.field(1)[:, index] if n_vel else np.full((members.size, n), np.nan)
        e = layout.field(2)[:, index] if need_effort else np.zeros((members.size, n))
        ok = np.isfinite(q).all(axis=1) & np.isfinite(e).all(axis=1)
        if n_vel:
            ok &= np.isfinite(v).all(axis=1)
        _add(skipped, SKIP_NON_FINITE, int((~ok).sum()))
        rows.append(members[ok].astype(np.intp))
        qs.append(q[ok])
        vs.append(v[ok])
        es.append(e[ok])
        hv.append(np.full(int(ok.sum()), bool(n_vel)))
    if not rows:
        empty = np.zeros((0, n))
        return np.zeros(0, dtype=np.intp), empty, empty, empty, np.zeros(0, dtype=bool)
    if len(rows) == 1:          # one layout: its rows are in file order already
        return rows[0], qs[0], vs[0], es[0], hv[0]
    order = np.argsort(np.concatenate(rows), kind='stable')
    return tuple(np.concatenate(a)[order] for a in (rows, qs, vs, es, hv))


def _add_in_order(skipped: Dict[str, int], found: Sequence[Tuple[str, np.ndarray]]) -> None:
    """Count ``(reason, indices)`` pairs, the reasons in the order of their first index (as a
    message-by-message count would have met them)."""
    for reason, where in sorted((f for f in found if f[1].size), key=lambda f: f[1][0]):
        _add(skipped, reason, where.size)


def _increasing(stamps: np.ndarray, skipped: Dict[str, int]) -> np.ndarray:
    """Return which stamps are kept: each above every stamp before it (the stamps of the
    stream increase strictly); count the others as repeated or backwards."""
    before = np.empty_like(stamps)
    if stamps.size:
        before[0] = np.iinfo(np.int64).min
        np.maximum.accumulate(stamps[:-1], out=before[1:])
    keep = stamps > before
    _add_in_order(skipped, [(SKIP_REPEATED, np.flatnonzero(stamps == before)),
                            (SKIP_BACKWARDS, np.flatnonzero(stamps < before))])
    return keep


def read_joint_stream(path: Union[str, os.PathLike], topic: str = STATES,
                      joints: Optional[Sequence[str]] = None, torque: str = EFFORT,
                      truth_topic: Optional[str] = TRUTH,
                      progress: Optional[bool] = None) -> JointStream:
    """Read every ``sensor_msgs/JointState`` of ``topic`` of a bag as samples.

    Each message is mapped by name to ``joints`` (extra joints, any order; a message without
    names is positional). The torque is ``JointState.effort`` (``torque='effort'``), or the
    commands of a ``std_msgs/Float64MultiArray`` topic (ros2_control's
    ``<controller>/commands``, ``data`` in ``joints`` order), held zero-order: each state gets
    the last command received (by log time) strictly before it.

    A sample is skipped, and counted in ``skipped`` under the first reason that applies, in
    this order (the ``SKIP_*`` keys): a payload that does not decode (``'malformed CDR'``;
    on the torque or truth topic ``'<topic>: malformed CDR'``), a joint missing from its
    names, a name listed twice, an array whose length is not that of the names (velocity
    may be empty; effort is not read with a command topic), a NaN or infinite value in q, v
    or effort, no command received before it, a non-finite command held, a stamp equal to
    or before that of the last sample kept (the stamps of the stream increase strictly).
    Commands whose length is not ``len(joints)`` are set aside (the previous one holds),
    counted as ``'<torque topic>: wrong length'``; truth messages that do not name every joint as
    ``'<truth topic>: missing joints or wrong length'``, a repeated truth stamp as
    ``'<truth topic>: repeated stamp'`` (the first wins).

    Args:
        path: A ``.mcap`` file or a rosbag2 directory (:func:`bag_files`).
        topic: The JointState topic.
        joints: The joints, in the order wanted; None: the names of the first message that has
            names, in its order (or ``joint_1 .. joint_n`` if no message names its joints).
        torque: ``'effort'``, or the command topic.
        truth_topic: The ground-truth topic (JointState, effort = tau_d); None or '' for none.
            ``truth`` is None when the bag lacks it.
        progress: True: always show a progress bar on stderr; False: never; None: on a
            terminal.

    Returns:
        The samples.

    Raises:
        BagError: The path is not a bag, or a message cannot be decoded.
        SampleError: The bag lacks ``topic`` (or the command topic), ``topic`` or the command
            topic has another type, a joint of ``joints`` is in no message, or no sample is
            usable; each a one-line message naming what the bag has.
    """
    files = bag_files(path)
    commands = torque != EFFORT
    wanted = [topic] + ([torque] if commands else [])
    truth_topic = truth_topic or None
    truth_read = bool(truth_topic) and truth_topic not in wanted
    if truth_read:
        wanted.append(truth_topic)
    counts_summary, present = summary_counts(files)

    def lacks(name: str, have: Sequence[str]) -> SampleError:
        return SampleError(f'{path}: no topic {name} in the bag (it has: '
                           f'{", ".join(have) or "no topics"})')

    if counts_summary is not None:
        for name in wanted[:2 if commands else 1]:
            if name not in counts_summary:
                raise lacks(name, present)
    total = (sum(counts_summary.get(t, 0) for t in wanted)
             if counts_summary is not None else None)
    expected = {topic: JOINT_STATE}
    if commands:
        expected[torque] = FLOAT64_MULTI_ARRAY
    if truth_topic:
        expected.setdefault(truth_topic, JOINT_STATE)
    bar = _progress(total, f'reading {Path(path).name}', progress)
    try:
        columns, others, stats, metadata = read_columns(files, wanted, bar, expected)
    finally:
        bar.close()
    for name in wanted[:2 if commands else 1]:
        if name not in stats.topics:
            raise lacks(name, sorted(stats.topics))
    counts = {t: 0 for t in wanted if t in stats.topics}
    for t, c in columns.items():
        counts[t] = len(c)
    command_log: List[int] = []
    command_values: List[np.ndarray] = []
    for m in others:
        counts[m.topic] += 1
        command_log.append(m.log_time_ns)
        command_values.append(m.value)
    states = columns.get(topic)
    if states is None:
        raise SampleError(f'{path}: no message on {topic}')
    seen: Dict[str, None] = {}
    for names in states.distinct_names():
        seen.update(dict.fromkeys(names))
    if joints is None:
        first = states.first_names()
        width = states.layouts[states.layout[0]].counts[0]
        joint_names = list(first) if first else [f'joint_{i + 1}' for i in range(width)]
    else:
        joint_names = [str(j) for j in joints]
        missing = [j for j in joint_names if j not in seen]
        if missing and seen:
            raise SampleError(f'{path}: {topic} has no joint(s) {", ".join(missing)} (it has: '
                              f'{", ".join(seen)})')
    n = len(joint_names)
    joint_map = JointMap(joint_names)
    skipped: Dict[str, int] = {}
    for name in wanted:
        if stats.malformed.get(name):
            _add(skipped, SKIP_MALFORMED if name == topic else f'{name}: {SKIP_MALFORMED}',
                 stats.malformed[name])
    rows, q, v, effort, has_v = _map_states(states, joint_map, not commands, skipped)
    log = states.log_ns[rows]
    stamps = states.stamp_ns[rows]
    if commands:
        ok = [i for i, c in enumerate(command_values) if c.size == n]
        _add(skipped, f'{torque}: wrong length', len(command_values) - len(ok))
        cmd_log = np.asarray([command_log[i] for i in ok], dtype=np.int64)
        cmd = (np.stack([command_values[i] for i in ok]).astype(float) if ok
               else np.zeros((0, n)))
        order = np.argsort(cmd_log, kind='stable')
        cmd_log, cmd = cmd_log[order], cmd[order]
        held = np.searchsorted(cmd_log, log, side='left') - 1  # last command strictly before
        after = held >= 0
        _add(skipped, SKIP_NO_COMMAND, int((~after).sum()))
        rows, q, v, has_v, log, stamps, held = (a[after] for a in
                                                (rows, q, v, has_v, log, stamps, held))
        effort = cmd[held]
        finite = np.isfinite(effort).all(axis=1)
        _add(skipped, SKIP_NON_FINITE, int((~finite).sum()))
        rows, q, v, has_v, stamps, effort = (a[finite] for a in
                                             (rows, q, v, has_v, stamps, effort))
    keep = _increasing(stamps, skipped)
    stamps, q, v, effort, has_v = stamps[keep], q[keep], v[keep], effort[keep], has_v[keep]
    if stamps.size == 0:
        why = ', '.join(f'{r} {c}' for r, c in skipped.items()) or 'none'
        raise SampleError(f'{path}: no usable sample on {topic} ({len(states)} messages, '
                          f'joints {joint_names}; skipped: {why})')
    truth = None
    if truth_topic and truth_topic in stats.topics:
        truths = columns.get(truth_topic) if truth_read else None
        truth = _align_truth(truths, joint_map, stamps, truth_topic, skipped)
    return JointStream(joint_names=joint_names, stamp_ns=stamps,
                       t=(stamps - stamps[0]).astype(float) / NS, q=q, v=v, effort=effort,
                       has_velocity=bool(has_v.all()), truth=truth, skipped=skipped,
                       counts=counts, stats=stats, metadata=metadata, topic=topic,
                       torque=torque, path=str(path))


def _progress(total: Optional[int], label: str, enabled: Optional[bool]) -> tqdm:
    """Return :func:`progress` (whose name a parameter of :func:`read_joint_stream` hides)."""
    return progress(total, label, enabled)


def _align_truth(truths: Optional[JointStateColumns], joints: JointMap, stamps: np.ndarray,
                 topic: str, skipped: Dict[str, int]) -> np.ndarray:
    """Return the truth effort at each sample stamp (NaN rows where there is none); the first
    truth message of a stamp counts, the later ones are counted as repeated."""
    out = np.full((stamps.size, len(joints.names)), np.nan)
    if truths is None or not len(truths):
        return out
    ok, values = truths.take(joints, 2)
    good = np.flatnonzero(ok)
    unique, first = np.unique(truths.stamp_ns[good], return_index=True)
    repeated = np.ones(good.size, dtype=bool)
    repeated[first] = False
    _add_in_order(skipped, [(f'{topic}: missing joints or wrong length', np.flatnonzero(~ok)),
                            (f'{topic}: repeated stamp', good[repeated])])
    if unique.size:
        at = np.minimum(np.searchsorted(unique, stamps), unique.size - 1)
        hit = unique[at] == stamps
        out[hit] = values[good[first[at[hit]]]]
    return out


__all__ = ['AlignedSamples', 'BagContents', 'COLLISION', 'COMMANDS', 'ESTIMATES', 'JointMap',
           'JointStateMsg', 'JointStream', 'REQUIRED', 'STATES', 'SampleError', 'TOPICS',
           'TRUTH', 'align_contents', 'bag_files', 'check_topics', 'collision_at',
           'iter_messages', 'load_contents', 'merge_stats', 'missing_topics_message',
           'parse_time_bound', 'progress', 'read_contents', 'read_joint_stream', 'sample_times',
           'summary_counts']
