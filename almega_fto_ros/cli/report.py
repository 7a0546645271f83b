"""``report``: the metrics tables and figures of a recorded run, read back from its MCAP bag.

Reads a bag that ``bringup --record`` (this package's ``mcap_recorder``) or ``ros2 bag record
-s mcap`` wrote, and scores the run with the same code as ``simulate``
(:func:`almega_fto_ros.core.evaluation.evaluate`), so a lockstep ROS run and the ``simulate``
run of the same configuration print the same numbers.

What is read, per sample (one sample = one ``header.stamp`` of the simulator):

- ``/fto_observer/external_joint_torques``: the primary observer's estimate tau_hat_d [N·m];
- ``/almega_sim/true_disturbance``: the ground truth tau_d [N·m];
- ``/joint_states``: the measured positions q [rad] and the applied torques tau [N·m];
- ``/fto_observer/collision`` (optional): the latched collision flag.

Every JointState is mapped by joint name. A sample is scored when the estimate, the truth and
the state of its stamp are all in the bag (the observer stamps its outputs with the stamp of
the state they come from). The reference q_des is not on a topic: it is recomputed from the
``effort_controller`` parameters stored in the bag (``Reference.from_params``, as the
controller builds it), at the sample times.

The collision flag (std_msgs/Bool) has no stamp. Each flag is attributed to the latest estimate
*received* before it (by ``log_time``), which is the state it was computed from: the observer
publishes the estimate of a state, then the flag of the same state, both before it can receive
the next state. The approximation: the two topics are separate readers, so a flag that
overtakes its estimate in transit is attributed one sample early (one sample late never), and
a flag whose estimate is missing from the bag is attributed to the estimate before it. Between
flags the last value holds; before the first flag the flag is False.

Sample times: t = k * (1 / rate_hz), exactly as the simulator computes them, when every stamp
lies on that grid (stamps are t rounded to ns); otherwise t = stamp [s], relative to the first
sample if the stamps are wall-clock times (later than 1e6 s).

The bag's ``almega_fto_ros`` Metadata record (written by ``bringup --record``: scenario, mode,
rate, ``params_yaml``, the merged parameters of the three nodes) gives the reference, the
scenario's events (steps, collision windows) and the primary observer's name. A bag without it
(e.g. rosbag2's) is reported with defaults: the packaged system parameters for the reference,
no events, the joint names of the messages, and the label ``fto_observer`` for the estimate.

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
import bisect
import json
import logging
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, TextIO, Tuple

import numpy as np
import yaml

from ..core import params as P
from ..core.controller import Reference
from ..core.evaluation import Event, TRANSIENT, evaluate, events_from_params
from ..core.metrics import MetricsTable
from ..errors import AlmegaFtoError
from ..recording import BagError, read_bag, ReadStats
from ..recording.writer import METADATA_NAME

NS = 1_000_000_000
STATES = '/joint_states'
TRUTH = '/almega_sim/true_disturbance'
ESTIMATES = '/fto_observer/external_joint_torques'
COLLISION = '/fto_observer/collision'
#: Topics without which nothing can be scored.
REQUIRED = (ESTIMATES, TRUTH, STATES)
TOPICS = REQUIRED + (COLLISION,)
#: Label of the estimate when the bag does not say which observer produced it.
UNKNOWN_OBSERVER = 'fto_observer'
#: Stamps later than this are wall-clock times, not simulation time [s].
WALL_CLOCK_STAMP = 1e6
#: Show the progress bar (auto) from this many messages of the read topics on.
PROGRESS_MIN_MESSAGES = 50_000

EXIT_OK, EXIT_ERROR, EXIT_TRUNCATED = 0, 2, 3


class ReportError(AlmegaFtoError):
    """A bag that cannot be reported: topics missing, no complete sample, bad metadata."""


# -- the run's configuration, from the bag's metadata --------------------------------------


@dataclass
class RunConfig:
    """What the bag's metadata says about the run (or the defaults when it says nothing).

    Attributes:
        scenario: Scenario name ('' when unknown).
        mode: ``realtime`` or ``lockstep`` ('' when unknown).
        rate_hz: Control rate [Hz] (None when unknown).
        observer: The primary observer's form, the label of its table.
        values: ``{node: completed parameters}`` of the three nodes; None without metadata.
        controller: ``effort_controller``'s completed parameters (the reference).
        from_metadata: Whether the bag carried ``params_yaml``.
    """

    scenario: str = ''
    mode: str = ''
    rate_hz: Optional[float] = None
    observer: str = UNKNOWN_OBSERVER
    values: Optional[Dict[str, dict]] = None
    controller: dict = field(default_factory=dict)
    from_metadata: bool = False


def _node_values(tree: Any, node: str) -> dict:
    """Return a node's completed parameters from a params-file tree.

    Only the schema's names are kept (and ``disturbance.*`` for the simulator); node-only
    parameters such as ``mode`` or ``wait_subscribers`` do not change the metrics.

    Args:
        tree: ``{node: {'ros__parameters': {...}}}`` as in a ROS params file.
        node: One of :data:`~almega_fto_ros.core.params.NODES`.

    Returns:
        ``{dotted name: value}`` with the schema defaults filled in.

    Raises:
        ParameterError: On an invalid value.
    """
    body = tree.get(node, {}) if isinstance(tree, dict) else {}
    raw = P.flatten(body.get('ros__parameters', {}) if isinstance(body, dict) else {})
    schema = {s.name for s in P.SCHEMA[node]}
    return P.with_defaults(node, {k: v for k, v in raw.items()
                                  if k in schema or (node == P.SIM
                                                     and k.startswith('disturbance.'))})


def run_config(metadata: Dict[str, Dict[str, str]]) -> RunConfig:
    """Rebuild the run's configuration from the bag's Metadata records.

    Args:
        metadata: ``{record name: {key: value}}`` (``ReadStats.metadata``).

    Returns:
        The configuration; the defaults (packaged system parameters for the reference, no
        events) when there is no ``almega_fto_ros`` record with ``params_yaml``.

    Raises:
        ReportError: ``params_yaml`` is there but is not valid parameters.
    """
    record = metadata.get(METADATA_NAME, {})
    text = record.get('params_yaml')
    if not text:
        from ..core.scenario import SYSTEM_FILE
        from ..resources import config_path
        defaults = P.node_params([config_path(SYSTEM_FILE)], P.CONTROLLER)
        tree = {P.CONTROLLER: {'ros__parameters': defaults}}
        return RunConfig(controller=_node_values(tree, P.CONTROLLER))
    try:
        tree = yaml.safe_load(text)
        values = {node: _node_values(tree, node) for node in P.NODES}
    except (yaml.YAMLError, AlmegaFtoError) as exc:
        raise ReportError(f"the bag's {METADATA_NAME} metadata 'params_yaml' is not usable "
                          f'parameters ({type(exc).__name__}: {exc})') from None
    return RunConfig(scenario=record.get('scenario', ''), mode=record.get('mode', ''),
                     rate_hz=float(values[P.SIM]['rate_hz']),
                     observer=str(values[P.OBSERVER]['observer']), values=values,
                     controller=values[P.CONTROLLER], from_metadata=True)


# -- reading -------------------------------------------------------------------------------


def bag_files(path: Path) -> List[Path]:
    """Return the MCAP file(s) of a bag: the file itself, or a rosbag2 directory's files.

    A directory's files come in the order of its ``metadata.yaml`` (``relative_file_paths``),
    else in natural name order (``run_0.mcap``, ``run_1.mcap``, ..., ``run_10.mcap``).

    Args:
        path: A ``.mcap`` file or a rosbag2 bag directory.

    Returns:
        The files to read, in order.

    Raises:
        BagError: The path does not exist, or a directory holds no ``.mcap`` file.
    """
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f'{path} does not exist')
    listed: List[Path] = []
    meta = path / 'metadata.yaml'
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text()) or {}
            names = info.get('rosbag2_bagfile_information', {}).get('relative_file_paths', [])
            listed = [path / n for n in names
                      if str(n).endswith('.mcap') and (path / n).is_file()]
        except (OSError, yaml.YAMLError, AttributeError):
            listed = []
    if not listed:
        def natural(p: Path) -> list:
            return [int(s) if s.isdigit() else s for s in re.split(r'(\d+)', p.name)]
        listed = sorted(path.glob('*.mcap'), key=natural)
    if not listed:
        raise BagError(f'{path} is a directory without .mcap files')
    return listed


def _summary_counts(files: Sequence[Path]) -> Tuple[Optional[Dict[str, int]], List[str]]:
    """Return ``({topic: messages}, [topics])`` from the files' summaries (footer only).

    Args:
        files: The bag's MCAP files.

    Returns:
        ``(None, [])`` if any file has no readable summary (truncated, or not a bag: reading
        the data then tells which).
    """
    from mcap.reader import make_reader
    counts: Dict[str, int] = {}
    for path in files:
        try:
            with open(path, 'rb') as f:
                summary = make_reader(f).get_summary()
        except Exception:  # noqa: BLE001  (mcap raises assorted errors on a bad file)
            return None, []
        if summary is None or summary.statistics is None:
            return None, []
        per_channel = summary.statistics.channel_message_counts
        for cid, channel in summary.channels.items():
            counts[channel.topic] = counts.get(channel.topic, 0) + per_channel.get(cid, 0)
    return counts, sorted(counts)


class Progress:
    """A plain-text progress bar on a stream, redrawn every ``step`` of the total.

    On a terminal the line is redrawn in place; otherwise one line per step is printed.

    Args:
        total: Expected count (None: unknown; then the count is printed every ``every``).
        stream: Where to print (stderr).
        label: Prefix of the line.
        step: Redraw interval as a fraction of the total.
        every: Redraw interval in items when the total is unknown.
    """

    WIDTH = 30

    def __init__(self, total: Optional[int], stream: TextIO, label: str,
                 step: float = 0.05, every: int = 50_000) -> None:
        self.total = total if total else None
        self.stream = stream
        self.label = label
        self.step = step
        self.every = every
        self.tty = bool(getattr(stream, 'isatty', lambda: False)())
        self.next_at = 0.0
        self.shown = False
        self.start = time.perf_counter()

    def update(self, count: int) -> None:
        """Report ``count`` items done (cheap unless a step boundary is crossed).

        Args:
            count: Items done so far.
        """
        if self.total is None:
            if count >= self.next_at + self.every:
                self.next_at = count
                self._print(f'{self.label}: {count} messages')
            return
        fraction = min(count / self.total, 1.0)
        if fraction >= self.next_at:
            self.next_at = (int(fraction / self.step) + 1) * self.step
            bar = '#' * int(round(fraction * self.WIDTH))
            elapsed = time.perf_counter() - self.start
            self._print(f'{self.label}: [{bar:<{self.WIDTH}}] {fraction * 100:3.0f}% '
                        f'({count}/{self.total} messages, {elapsed:.1f} s)')

    def _print(self, text: str) -> None:
        self.shown = True
        if self.tty:
            self.stream.write('\r' + text)
        else:
            self.stream.write(text + '\n')
        self.stream.flush()

    def close(self) -> None:
        """End the redrawn line on a terminal."""
        if self.shown and self.tty:
            self.stream.write('\n')
            self.stream.flush()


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


class _JointMap:
    """Maps JointState arrays to a fixed joint order by name (index lists cached per names).

    Args:
        names: The joint order.
    """

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)
        self._cache: Dict[Tuple[str, ...], Optional[List[int]]] = {}

    def take(self, names: Sequence[str], values: Sequence[float]) -> Optional[np.ndarray]:
        """Return ``values`` in joint order; None if they do not name every joint.

        Args:
            names: The message's ``name`` (empty: positional).
            values: One of its arrays.

        Returns:
            The values of the joints, in joint order, or None.
        """
        if names and len(values) != len(names):
            return None
        key = tuple(names)
        index = self._cache.get(key, False)
        if index is False:
            if not key:
                index = list(range(len(self.names)))
            else:
                try:
                    index = [key.index(j) for j in self.names]
                except ValueError:
                    index = None
            self._cache[key] = index
        if index is None or (not key and len(values) != len(self.names)):
            return None
        return np.asarray(values, dtype=float)[index]


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * NS + int(msg.header.stamp.nanosec)


def read_contents(files: Sequence[Path], progress: Optional[Progress] = None) -> BagContents:
    """Read the estimates, truth, states and collision flags of a bag.

    The joints are those of the first estimate that names them (the observer's joints), else
    of the first named state; every JointState is mapped to them by name.

    Args:
        files: The bag's MCAP files, in order (:func:`bag_files`).
        progress: Updated with the number of messages read, if given.

    Returns:
        The per-stamp series and what the read recovered.

    Raises:
        BagError: A file is not an MCAP bag, or a message cannot be decoded.
    """
    out = BagContents(counts={t: 0 for t in TOPICS}, stats=ReadStats(complete=True))
    raw: Dict[str, List[Tuple[int, Any]]] = {t: [] for t in REQUIRED}
    start = time.perf_counter()
    total = 0
    for path in files:
        stats = ReadStats()
        try:
            for m in read_bag(path, TOPICS, stats):
                out.counts[m.topic] += 1
                total += 1
                if progress is not None:
                    progress.update(total)
                if m.topic == COLLISION:
                    out.flags.append((m.log_time_ns, bool(m.msg.data)))
                else:
                    raw[m.topic].append((m.log_time_ns, m.msg))
        finally:
            _merge_stats(out.stats, stats)
            for name, record in stats.metadata.items():
                out.metadata.setdefault(name, record)
    named = next((list(msg.name) for topic in (ESTIMATES, STATES)
                  for _, msg in raw[topic] if msg.name), None)
    if named is None:
        width = next((len(msg.effort) for topic in REQUIRED for _, msg in raw[topic]), 0)
        named = [f'joint_{i + 1}' for i in range(width)]
    out.joint_names = named
    joints = _JointMap(named)

    def skip(reason: str) -> None:
        out.skipped[reason] = out.skipped.get(reason, 0) + 1

    for log_time, msg in raw[ESTIMATES]:
        stamp = _stamp(msg)
        value = joints.take(msg.name, msg.effort)
        if value is None:
            skip(f'{ESTIMATES}: joint names or effort length')
        elif stamp in out.estimates:
            skip(f'{ESTIMATES}: repeated stamp')
        else:
            out.estimates[stamp] = value
            out.estimate_log.append((log_time, stamp))
    for _, msg in raw[TRUTH]:
        value = joints.take(msg.name, msg.effort)
        if value is None:
            skip(f'{TRUTH}: joint names or effort length')
        else:
            out.truth[_stamp(msg)] = value
    for _, msg in raw[STATES]:
        q = joints.take(msg.name, msg.position)
        tau = joints.take(msg.name, msg.effort)
        if q is None or tau is None:
            skip(f'{STATES}: joint names, position or effort length')
        else:
            out.states[_stamp(msg)] = (q, tau)
    out.seconds = time.perf_counter() - start
    return out


def _merge_stats(total: ReadStats, part: ReadStats) -> None:
    """Add one file's read stats to the bag's (complete only if every file is)."""
    total.profile = total.profile or part.profile
    total.messages += part.messages
    total.chunks += part.chunks
    total.complete = total.complete and part.complete
    total.error = total.error or part.error
    total.topics.update(part.topics)


# -- alignment -----------------------------------------------------------------------------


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


def reference_positions(controller: dict, joint_names: Sequence[str],
                        t: np.ndarray) -> np.ndarray:
    """Return the controller's reference q_des [rad] at ``t``, in ``joint_names`` order.

    Args:
        controller: ``effort_controller``'s completed parameters.
        joint_names: The report's joints.
        t: Sample times [s], (N,).

    Returns:
        q_des, (N, n).

    Raises:
        ParameterError: The reference parameters are invalid.
    """
    names = list(controller.get('joint_names') or [])
    if not names:
        try:
            from ..core.scenario import build_model
            names = list(build_model(controller).joint_names)
        except AlmegaFtoError:
            names = list(joint_names)
    if sorted(names) != sorted(joint_names):
        names = list(joint_names)  # another robot than the controller's: positional
    ref = Reference.from_params(len(names), controller['reference.type'],
                                controller['reference.amplitude'],
                                controller['reference.omega'], controller['reference.phase'],
                                controller['reference.offset'])
    q_des = ref(t[:, None])[0]
    return q_des[:, [names.index(j) for j in joint_names]]


@dataclass
class ReportData:
    """A bag's run, aligned per sample (N samples, n joints): what :func:`evaluate` scores.

    Attributes:
        joint_names: The joints.
        stamps_ns: Sample stamps [ns], (N,).
        t: Sample times [s], (N,).
        q_des: Reference [rad], (N, n).
        q: Measured positions [rad], (N, n).
        tau: Applied torques [N·m], (N, n).
        tau_d: True disturbance [N·m], (N, n).
        tau_hat: ``{primary observer: estimate [N·m], (N, n)}``.
        collision: Collision flag, (N,); None without the collision topic.
        events: The scenario's events.
        config: The run's configuration.
        contents: The raw series and read stats.
        unmatched: Per topic, stamps of the other topics it lacks.
    """

    joint_names: List[str]
    stamps_ns: np.ndarray
    t: np.ndarray
    q_des: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    tau_d: np.ndarray
    tau_hat: Dict[str, np.ndarray]
    collision: Optional[np.ndarray]
    events: List[Event]
    config: RunConfig
    contents: BagContents
    unmatched: Dict[str, int]


def align(contents: BagContents) -> ReportData:
    """Align the series by stamp and rebuild the reference and the events.

    Args:
        contents: From :func:`read_contents`.

    Returns:
        The aligned run.

    Raises:
        ReportError: A required topic is missing or no stamp has all three series; or the
            metadata is unusable.
    """
    missing = [t for t in REQUIRED if t not in contents.stats.topics]
    if missing:
        raise ReportError(_missing_text(missing, sorted(contents.stats.topics)))
    config = run_config(contents.metadata)
    series = {ESTIMATES: contents.estimates, TRUTH: contents.truth, STATES: contents.states}
    common = set(contents.estimates) & set(contents.truth) & set(contents.states)
    if not common:
        counts = ', '.join(f'{t} {len(s)}' for t, s in series.items())
        raise ReportError(f'no sample has an estimate, a ground truth and a state with the '
                          f'same stamp (messages read: {counts})')
    stamps = np.array(sorted(common), dtype=np.int64)
    unmatched = {t: len(s) - len(common) for t, s in series.items()}
    names = contents.joint_names
    t = sample_times(stamps, config.rate_hz)
    q = np.array([contents.states[s][0] for s in stamps])
    tau = np.array([contents.states[s][1] for s in stamps])
    tau_d = np.array([contents.truth[s] for s in stamps])
    tau_hat = {config.observer: np.array([contents.estimates[s] for s in stamps])}
    collision = (collision_at(stamps, contents.estimate_log, contents.flags)
                 if contents.flags else None)
    try:
        q_des = reference_positions(config.controller, names, t)
    except AlmegaFtoError as exc:
        raise ReportError(f'cannot rebuild the reference q_des: {exc}') from None
    events = (events_from_params(config.values[P.SIM], len(names))
              if config.values is not None else [])
    return ReportData(names, stamps, t, q_des, q, tau, tau_d, tau_hat, collision, events,
                      config, contents, unmatched)


def _missing_text(missing: Sequence[str], present: Sequence[str]) -> str:
    return (f'the bag lacks the topic(s) {", ".join(missing)} (it has: '
            f'{", ".join(present) or "no topics"})')


def metrics_tables(data: ReportData, t_from: float = TRANSIENT) -> Dict[str, MetricsTable]:
    """Return the metrics tables of the run, as ``simulate`` computes them.

    Args:
        data: The aligned run.
        t_from: Start of the scored estimation window [s].

    Returns:
        ``{'tracking': table, '<observer>': table, 'collision': table}`` (no collision
        table without the collision topic).

    Raises:
        ReportError: No sample in the scored window.
    """
    try:
        return evaluate(data.joint_names, data.t, data.q_des, data.q, data.tau_d, data.tau_hat,
                        data.events, data.collision, t_from=t_from)
    except AlmegaFtoError as exc:
        raise ReportError(f'cannot score the samples t = {data.t[0]:g} .. {data.t[-1]:g} s '
                          f'from --t-from {t_from:g} s: {exc}') from None


# -- command line --------------------------------------------------------------------------


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Parse the command line.

    Args:
        argv: Arguments without the program name; None for ``sys.argv``.

    Returns:
        The parsed arguments.
    """
    ap = argparse.ArgumentParser(prog='report', description=__doc__.split('\n\n')[0])
    ap.add_argument('bag', help='the .mcap file (or a rosbag2 directory)')
    ap.add_argument('--out', metavar='DIR',
                    help='write the PNG figures here (default: <bag>_report next to the bag)')
    ap.add_argument('--json', metavar='FILE', help='write the metrics tables as JSON')
    ap.add_argument('--t-from', type=float, default=TRANSIENT, metavar='S',
                    help=f'start of the scored estimation window [s] (default {TRANSIENT:g}: '
                         "the observer's initial transient is not scored)")
    ap.add_argument('--no-plot', action='store_true', help='write no figures')
    progress = ap.add_mutually_exclusive_group()
    progress.add_argument('--progress', dest='progress', action='store_true', default=None,
                          help='always show the progress bar on stderr')
    progress.add_argument('--no-progress', dest='progress', action='store_false',
                          help=f'never show it (default: from {PROGRESS_MIN_MESSAGES} '
                               'messages on)')
    ap.set_defaults(progress=None)
    return ap.parse_args(argv)


def default_out_dir(bag: Path) -> Path:
    """Return the default figures directory: ``<bag stem>_report`` next to the bag.

    Args:
        bag: The bag file (or rosbag2 directory).

    Returns:
        The directory path (not created here).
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
    lines.append(f'joints {data.joint_names}; {data.t.size} samples, t = {data.t[0]:g} .. '
                 f'{data.t[-1]:g} s; per topic: '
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
    if data.collision is None:
        out.append(f'no {COLLISION} messages: no collision table')
    dropped = {t: n for t, n in data.unmatched.items() if n}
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
        BagError: Not a bag.
        ReportError: Nothing can be reported.
    """
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    bag = Path(args.bag)
    files = bag_files(bag)
    counts, topics = _summary_counts(files)
    if counts is not None:  # a complete bag: check the topics before decoding anything
        missing = [t for t in REQUIRED if t not in counts]
        if missing:
            raise ReportError(_missing_text(missing, topics))
    total = sum(counts.get(t, 0) for t in TOPICS) if counts is not None else None
    if args.progress is not None:
        show = args.progress
    elif total is not None:
        show = total >= PROGRESS_MIN_MESSAGES
    else:  # no summary (truncated): judge by size, ~100 bytes a message compressed
        show = sum(p.stat().st_size for p in files) >= PROGRESS_MIN_MESSAGES * 100
    progress = Progress(total, err, f'report: reading {bag.name}') if show else None
    try:
        contents = read_contents(files, progress)
    finally:
        if progress is not None:
            progress.close()
    truncated = not contents.stats.complete
    if truncated:
        why = f' ({contents.stats.error})' if contents.stats.error else ''
        print(f'report: warning: {bag}: recovered {contents.stats.messages} messages in '
              f'{contents.stats.chunks} chunks; the file is truncated{why}', file=err,
              flush=True)
    try:
        data = align(contents)
        tables = metrics_tables(data, args.t_from)
    except ReportError as exc:
        if truncated:
            raise ReportError(f'{exc}, in what the truncated file holds') from None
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
        figures = plot_series(out_dir, data.joint_names, data.t, data.q_des, data.q, data.tau,
                              data.tau_d, data.tau_hat, data.collision, title=title)
        print(f'{len(figures)} figures written to {out_dir}/', file=out)
    out.flush()
    return EXIT_TRUNCATED if truncated else EXIT_OK


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point: report a bag; errors are one line on stderr.

    Args:
        argv: Arguments without the program name; None for ``sys.argv``.

    Returns:
        The exit status (see the module docstring).
    """
    args = parse_args(argv)
    # The reader logs the truncation; the report says it in its own words (and the counts).
    logging.getLogger('almega_fto_ros.recording.reader').setLevel(logging.ERROR)
    try:
        return run(args)
    except AlmegaFtoError as exc:  # BagError, ReportError, ParameterError
        print(f'report: error: {exc}', file=sys.stderr)
        return EXIT_ERROR


if __name__ == '__main__':
    sys.exit(main())
