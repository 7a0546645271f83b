"""The report's series of a bag, per stamp, and their alignment into scored samples.

:func:`read_contents` / :func:`load_contents` read the estimates, ground truth, states and
collision flags of a bag (:class:`BagContents`); :func:`align_contents` keeps the samples that
have all three series (:class:`AlignedSamples`).

Report alignment (:func:`align_contents`): a sample is scored when the estimate, the ground
truth and the state of its stamp are all in the bag (the observer stamps its outputs with the
stamp of the state they come from). The collision flag (std_msgs/Bool) has no stamp: each
flag is attributed to the latest estimate *received* before it (by ``log_time``), the state it
was computed from: the observer publishes the estimate of a state, then its flag, both before
it can receive the next state. The approximation: the two topics are separate readers, so a
flag that overtakes its estimate in transit is attributed one sample early (one sample late
never), and a flag whose estimate is missing from the bag is attributed to the estimate before
it. Between flags the last value holds; before the first flag the flag is False. Sample times
(:func:`sample_times`): ``k * (1 / rate_hz)`` exactly as the simulator computes them when every
stamp lies on that grid, else the stamps in seconds (relative to the first if wall-clock).
"""

import bisect
from dataclasses import dataclass, field
import os
from pathlib import Path
import time
from typing import Dict, List, Optional, Sequence, TextIO, Tuple, Union

import numpy as np
from tqdm import tqdm

from .cdr import BOOL, JOINT_STATE, NS
from .columns import read_columns
from .messages import (bag_files, COLLISION, ESTIMATES, JointMap, progress,
                       SampleError, STATES, summary_counts, TRUTH)
from .reader import ReadStats

#: Topics without which the report can score nothing.
REQUIRED = (ESTIMATES, TRUTH, STATES)
#: The topics the report reads.
TOPICS = REQUIRED + (COLLISION,)
#: Stamps later than this are wall-clock times, not simulation time [s].
WALL_CLOCK_STAMP = 1e6
#: :func:`load_contents` shows its progress bar (on a terminal) from this many messages on.
PROGRESS_MIN_MESSAGES = 50_000


@dataclass
class BagContents:
    """The series of a bag, per stamp, before alignment.

    Attributes:
        joint_names: The estimated joints (names of the estimate, else of the state).
        states: ``{stamp [ns]: (q [rad], tau [N·m])}``.
        truth: ``{stamp [ns]: tau_d [N·m]}``.
        estimates: ``{stamp [ns]: tau_hat_d [N·m]}``.
        estimate_log: ``(log_time [ns], stamp [ns])`` of every estimate, in file order.
        flags: ``(log_time [ns], flag)`` of every collision message, in file order.
        counts: Messages read per topic.
        skipped: Messages set aside per reason (unknown joint names, wrong lengths, repeats).
        stats: What the read recovered, summed over the files.
        metadata: The Metadata records of the files.
        seconds: Time spent reading [s].
        namespace: The namespace of the system recorded (bringup --namespace), or ''.
    """

    joint_names: List[str] = field(default_factory=list)
    states: Dict[int, Tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    truth: Dict[int, np.ndarray] = field(default_factory=dict)
    estimates: Dict[int, np.ndarray] = field(default_factory=dict)
    estimate_log: List[Tuple[int, int]] = field(default_factory=list)
    flags: List[Tuple[int, bool]] = field(default_factory=list)
    counts: Dict[str, int] = field(default_factory=dict)
    skipped: Dict[str, int] = field(default_factory=dict)
    stats: ReadStats = field(default_factory=ReadStats)
    metadata: Dict[str, Dict[str, str]] = field(default_factory=dict)
    seconds: float = 0.0
    namespace: str = ''


def bag_namespace(topics: Sequence[str]) -> str:
    """Return the namespace of the one system a bag holds: '' for the root namespace, else
    the prefix ``/NS`` under which every topic of :data:`REQUIRED` is (``bringup --namespace``).
    ''  when there is none or more than one.
    """
    present = set(topics)
    if all(t in present for t in REQUIRED):
        return ''
    found = {t[:-len(STATES)] for t in present if t.endswith(STATES) and t != STATES}
    found = {ns for ns in found if all(ns + t in present for t in REQUIRED)}
    return found.pop() if len(found) == 1 else ''


def read_contents(files: Sequence[Path], bar: Optional[tqdm] = None,
                  namespace: str = '') -> BagContents:
    """Read the estimates, truth, states and collision flags of a bag (the report's topics).

    The joints are those of the first estimate that names them (the observer's joints), else
    of the first named state; every JointState is mapped to them by name.

    Args:
        files: The bag's MCAP files, in order (:func:`bag_files`).
        bar: Advanced by the number of messages read, if given (:func:`progress`).
        namespace: The system's namespace (:func:`bag_namespace`): its topics are read under
            their root-namespace names.

    Returns:
        The per-stamp series and what the read recovered.

    Raises:
        BagError: A file is not an MCAP bag, or a message cannot be decoded.
    """
    start = time.perf_counter()
    expected = {STATES: JOINT_STATE, TRUTH: JOINT_STATE, ESTIMATES: JOINT_STATE,
                COLLISION: BOOL}
    name = {namespace + t: t for t in TOPICS}
    columns, others, stats, metadata = read_columns(
        files, list(name), bar, {namespace + t: v for t, v in expected.items()})
    out = BagContents(counts={t: 0 for t in TOPICS}, stats=stats, metadata=metadata,
                      namespace=namespace)
    raw = {name[t]: c for t, c in columns.items()}
    for t, c in raw.items():
        out.counts[t] = len(c)
    for m in others:            # the collision flags
        out.counts[name[m.topic]] += 1
        out.flags.append((m.log_time_ns, bool(m.value)))
    named = next((list(first) for first in (raw[t].first_names() for t in (ESTIMATES, STATES)
                                            if t in raw) if first), None)
    if named is None:
        width = next((int(raw[t].layouts[raw[t].layout[0]].counts[2]) for t in REQUIRED
                      if t in raw), 0)
        named = [f'joint_{i + 1}' for i in range(width)]
    out.joint_names = named
    joints = JointMap(named)

    def skip(reason: str, count: int = 1) -> None:
        out.skipped[reason] = out.skipped.get(reason, 0) + count

    for topic, count in stats.malformed.items():   # payloads that did not decode
        skip(f'{name[topic]}: malformed CDR', count)

    if ESTIMATES in raw:
        c = raw[ESTIMATES]
        ok, values = c.take(joints, 2)
        for i, (stamp, log_time, good) in enumerate(zip(c.stamp_ns.tolist(), c.log_ns.tolist(),
                                                        ok.tolist())):
            if not good:
                skip(f'{ESTIMATES}: joint names or effort length')
            elif stamp in out.estimates:
                skip(f'{ESTIMATES}: repeated stamp')
            else:
                out.estimates[stamp] = values[i]
                out.estimate_log.append((log_time, stamp))
    if TRUTH in raw:
        c = raw[TRUTH]
        ok, values = c.take(joints, 2)
        for i, (stamp, good) in enumerate(zip(c.stamp_ns.tolist(), ok.tolist())):
            if good:
                out.truth[stamp] = values[i]
            else:
                skip(f'{TRUTH}: joint names or effort length')
    if STATES in raw:
        c = raw[STATES]
        ok_q, q = c.take(joints, 0)
        ok_tau, tau = c.take(joints, 2)
        for i, (stamp, good) in enumerate(zip(c.stamp_ns.tolist(), (ok_q & ok_tau).tolist())):
            if good:
                out.states[stamp] = (q[i], tau[i])
            else:
                skip(f'{STATES}: joint names, position or effort length')
    out.seconds = time.perf_counter() - start
    return out


def load_contents(path: Union[str, os.PathLike], progress_enabled: Optional[bool] = None,
                  file: Optional[TextIO] = None,
                  label: str = 'reading') -> Tuple[List[Path], BagContents]:
    """Read the report's series of a bag, checking its topics first when it has a summary.

    Args:
        path: A ``.mcap`` file or a rosbag2 directory.
        progress_enabled: True: always show the progress bar; False: never; None: on a
            terminal, for a bag of :data:`PROGRESS_MIN_MESSAGES` messages or more (judged by
            size, ~100 bytes a message, when it has no summary).
        file: Where the bar goes (None: stderr).
        label: The bar's description.

    Returns:
        ``(the bag's files, what they hold)``.

    Raises:
        BagError: Not a bag, or a message cannot be decoded.
        SampleError: A complete bag lacks a topic of :data:`REQUIRED` (before any decoding).
    """
    files = bag_files(path)
    counts, topics = summary_counts(files)
    namespace = bag_namespace(topics) if counts is not None else ''
    if counts is not None:  # a complete bag: check the topics before decoding anything
        missing = [t for t in REQUIRED if namespace + t not in counts]
        if missing:
            raise SampleError(missing_topics_message(missing, topics))
    total = (sum(counts.get(namespace + t, 0) for t in TOPICS) if counts is not None
             else None)
    if progress_enabled is None:
        big = (total >= PROGRESS_MIN_MESSAGES if total is not None
               else sum(p.stat().st_size for p in files) >= PROGRESS_MIN_MESSAGES * 100)
        progress_enabled = None if big else False
    bar = progress(total, label, progress_enabled, file=file)
    try:
        return files, read_contents(files, bar, namespace)
    finally:
        bar.close()


def missing_topics_message(missing: Sequence[str], present: Sequence[str]) -> str:
    """Return the one-line text of a bag that lacks topics."""
    return (f'the bag lacks the topic(s) {", ".join(missing)} (it has: '
            f'{", ".join(present) or "no topics"})')


def sample_times(stamps_ns: np.ndarray, rate_hz: Optional[float]) -> np.ndarray:
    """Return the sample times [s] of the stamps, as the simulator computes them if possible.

    Args:
        stamps_ns: Sorted stamps [ns].
        rate_hz: The control rate [Hz], if known.

    Returns:
        ``k * (1 / rate_hz)`` when every stamp is ``round(k * dt * 1e9)`` for an integer k
        (the simulator's ``t = k * dt``, bit for bit); else the stamps in seconds, relative to
        the first one if they are wall-clock times.
    """
    if rate_hz:
        dt = 1.0 / rate_hz
        k = np.rint(stamps_ns * (rate_hz / NS)).astype(np.int64)
        t = k * dt
        if np.array_equal(np.rint(t * NS).astype(np.int64), stamps_ns):
            return t
    t = stamps_ns.astype(float) / NS
    if t.size and t[0] > WALL_CLOCK_STAMP:
        t = (stamps_ns - stamps_ns[0]).astype(float) / NS
    return t


def collision_at(stamps_ns: np.ndarray, estimate_log: Sequence[Tuple[int, int]],
                 flags: Sequence[Tuple[int, bool]]) -> np.ndarray:
    """Return the collision flag at each stamp, each flag attributed by receive order.

    A flag belongs to the latest estimate received before it (``log_time``); between flags the
    last value holds, before the first one the flag is False (see the module docstring for
    the approximation).

    Args:
        stamps_ns: The sorted sample stamps [ns].
        estimate_log: ``(log_time [ns], stamp [ns])`` of every estimate.
        flags: ``(log_time [ns], value)`` of every flag.

    Returns:
        The flag per stamp, shape (N,).
    """
    received = sorted(estimate_log)
    times = [lt for lt, _ in received]
    at_stamp: Dict[int, bool] = {}
    for log_time, value in flags:
        i = bisect.bisect_right(times, log_time) - 1
        if i >= 0:
            at_stamp[received[i][1]] = value  # later flags of the same estimate win
    every = sorted({s for _, s in received} | set(int(s) for s in stamps_ns))
    held, current = {}, False
    for s in every:
        current = at_stamp.get(s, current)
        held[s] = current
    return np.array([held[int(s)] for s in stamps_ns], dtype=bool)


@dataclass
class AlignedSamples:
    """The report's samples: those whose stamp has an estimate, a truth and a state.

    Attributes:
        joint_names: The joints.
        stamps_ns: Sample stamps [ns], sorted, (N,).
        q: Measured positions [rad], (N, n).
        tau: Applied torques [N·m], (N, n).
        tau_d: True disturbance [N·m], (N, n).
        tau_hat: The primary observer's estimate [N·m], (N, n).
        collision: Collision flag, (N,); None without collision messages.
        unmatched: Per topic, messages without a partner of the same stamp on the others.
    """

    joint_names: List[str]
    stamps_ns: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    tau_d: np.ndarray
    tau_hat: np.ndarray
    collision: Optional[np.ndarray]
    unmatched: Dict[str, int]


def check_topics(contents: BagContents) -> None:
    """Raise unless the bag had every topic of :data:`REQUIRED`.

    Raises:
        SampleError: Naming the missing topics and those the bag has.
    """
    missing = [t for t in REQUIRED if contents.namespace + t not in contents.stats.topics]
    if missing:
        raise SampleError(missing_topics_message(missing, sorted(contents.stats.topics)))


def align_contents(contents: BagContents) -> AlignedSamples:
    """Align the report's series by stamp (see the module docstring).

    Args:
        contents: From :func:`read_contents`.

    Returns:
        The samples that have all three series.

    Raises:
        SampleError: A required topic is missing, or no stamp has all three series.
    """
    check_topics(contents)
    series = {ESTIMATES: contents.estimates, TRUTH: contents.truth, STATES: contents.states}
    common = set(contents.estimates) & set(contents.truth) & set(contents.states)
    if not common:
        counts = ', '.join(f'{t} {len(s)}' for t, s in series.items())
        raise SampleError(f'no sample has an estimate, a ground truth and a state with the '
                          f'same stamp (messages read: {counts})')
    stamps = np.array(sorted(common), dtype=np.int64)
    return AlignedSamples(
        joint_names=list(contents.joint_names), stamps_ns=stamps,
        q=np.array([contents.states[s][0] for s in stamps]),
        tau=np.array([contents.states[s][1] for s in stamps]),
        tau_d=np.array([contents.truth[s] for s in stamps]),
        tau_hat=np.array([contents.estimates[s] for s in stamps]),
        collision=(collision_at(stamps, contents.estimate_log, contents.flags)
                   if contents.flags else None),
        unmatched={t: len(s) - len(common) for t, s in series.items()})


__all__ = ['AlignedSamples', 'BagContents', 'PROGRESS_MIN_MESSAGES', 'REQUIRED', 'TOPICS',
           'WALL_CLOCK_STAMP', 'align_contents', 'check_topics', 'collision_at',
           'load_contents', 'missing_topics_message', 'read_contents', 'sample_times']
