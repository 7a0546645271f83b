"""Tuning: the observer, its gains and the collision thresholds chosen on a recording.

Every candidate of a grid (an observer form and its gains) is scored on a contact-free
recording (stamps, q, q_dot, joint torque) with the robot model, through the observer node's
own stream rules (:class:`~..estimation.stream.EstimationStream`):

1. **Thresholds** from the *threshold part* (before the split, by default the first half):
   the residual there is the phantom torque, and calibrate's rule (``contact = max(margin x
   peak, floor)``, ``collision = ratio x contact``: :attr:`TuningSettings.thresholds`) sets
   the candidate's thresholds.
2. **False positives** on the *validation part* (from the split on), which the thresholds
   never saw: every collision-level flag of the candidate's detector there (the latch is
   re-armed after each, so all are counted; contact-level entries are counted as
   ``contact_alarms``, for information).
3. **Detection delay** of reference contacts, without re-simulating the plant: with the motion
   unchanged, an external torque ``tau_ext`` is equivalent to a motor torque lower by
   ``tau_ext`` (eq. (1): ``tau + tau_ext`` drives the motion), so the stream fed with
   ``tau - tau_ext`` gives the residual = phantom + the observer's response to the contact.
   A contact starts at the stamp of a state k0 of the validation part: the stream, run
   unchanged up to k0, is copied (``copy.deepcopy``, the copy's detector reset so that an
   earlier false positive does not read as a zero delay) and the copy continues ``window``
   seconds with the modified torque; the delay is the time from k0 to the first
   collision-level flag (infinite if none in the window). State k carries the torque held
   over (k-1, k], so the contact acts from state k0 + 1 on, as a simulator step starting at
   t_k0. Reference contacts, each at ``starts`` instants
   ``t_split + (i + 1/2) (t_end - window - t_split) / starts``:

   - a step of ``+-step`` [N·m] on each joint separately (both signs: the phantom has a bias);
   - a force of ``force`` [N] at the tool along each of ``directions`` (base axes) through the
     model's tool Jacobian along the recorded motion: ``(J(q_k-1) + J(q_k))^T F / 2`` for
     state k (the interval's trapezoid, as the observer integrates the held torque).
4. **Choice**: among the *admissible* candidates (no false positive, every reference contact
   detected) the smallest worst-case delay (steps and tool forces together, compared to
   1 us); ties go to the larger margin, min over the joints of collision threshold /
   validation peak.

Speed: compiled (:mod:`..estimation.kernel`), a candidate's threshold part is one call; in Python
the terms of each state are computed once for all candidates (:class:`TermsCache`, the observers'
model). Either way a candidate's estimates are ``replay``'s, bit for bit, and a reference window
stops at its first collision flag. Pure: no rclpy, no bag."""
import copy
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from ...errors import ParameterError
from ..estimation.stream import EstimationStream
from ..estimation.kernel import detector_class, run_batch
from ..dynamics.model import DynamicsTerms, RobotModel
from ..scenario import OBSERVER_GAINS, build_observer

#: The default grid (see :func:`parse_grid`): the GMO's bandwidth, and the momentum FTO's alpha
#: with critically damped gain pairs (K2 = K1^2 / 4: a double pole at -K1/2 for alpha = 1).
DEFAULT_GRID = ('gmo:K0=25,50,100,200,400',
                'fto_momentum:alpha=0.6,0.7,0.8,0.9,1.0:K1/K2=100/2500,200/1e4,400/4e4')
#: Default tool-force directions: horizontal pushes from the four sides (base axes).
DEFAULT_DIRECTIONS = ('x', '-x', 'y', '-y')
#: A threshold no residual reaches: the detector of the threshold part (its output unused).
_UNREACHABLE = 1e12
#: Delays are compared to this resolution [s] (stamp differences carry round-off).
DELAY_RESOLUTION = 1e-6
#: calibrate's rule: residual (N, n) [N·m] -> (peak, contact, collision) per joint [N·m].
ThresholdRule = Callable[[np.ndarray], Tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass
class Candidate:
    """One observer configuration of the grid.

    Attributes:
        observer: Observer form (``gmo``, ``fto_momentum``, ...).
        gains: Every gain of the form (:data:`~..scenario.OBSERVER_GAINS`): a number or one
            per joint; those the grid does not vary are the configured ones.
    """

    observer: str
    gains: Dict[str, Any]

    @property
    def label(self) -> str:
        """Return e.g. ``fto_momentum alpha=0.7 K1=200 K2=10000``."""
        def fmt(x) -> str:
            return (f'[{",".join(fmt(y) for y in x)}]' if isinstance(x, (list, tuple))
                    else f'{float(x):g}')
        order = sorted(self.gains, key=lambda g: (g != 'alpha', g))
        return ' '.join([self.observer] + [f'{g}={fmt(self.gains[g])}' for g in order])


def parse_grid(specs: Sequence[str], values: dict) -> List[Candidate]:
    """Return the candidates of grid specs (duplicates dropped, order kept).

    A spec is one observer's grid, ``OBSERVER:AXIS[:AXIS...]``; an axis is ``GAIN=V1,V2,...``
    or, for gains varied together, ``G1/G2=V1/W1,V2/W2,...``; the candidates are the Cartesian
    product of the axes. Gains the spec leaves out take the configured ``values``. Example:
    ``fto_momentum:alpha=0.7,1:K1/K2=200/1e4,400/4e4`` (4 candidates).

    Args:
        specs: The specs (e.g. :data:`DEFAULT_GRID`).
        values: The observer's completed parameters (the gains not in a spec).

    Raises:
        ParameterError: An unknown observer or gain, a gain given twice, a value that is not
            a number or a group of the wrong size (``--grid``, naming the spec).
    """
    out: List[Candidate] = []
    seen = set()
    for spec in specs:
        expected = ('OBSERVER:GAIN=V1,V2,...[:G1/G2=V1/W1,...] with OBSERVER one of '
                    f'{sorted(OBSERVER_GAINS)} and the gains of that form')
        name, *axes_text = [part.strip() for part in str(spec).split(':')]
        if name not in OBSERVER_GAINS or not axes_text:
            raise ParameterError('--grid', spec, expected)
        allowed = OBSERVER_GAINS[name]
        axes: List[Tuple[Tuple[str, ...], List[Tuple[float, ...]]]] = []
        used: List[str] = []
        for axis in axes_text:
            keys, eq, points = axis.partition('=')
            gains = tuple(g.strip() for g in keys.split('/'))
            if not eq or any(g not in allowed for g in gains) or set(gains) & set(used) \
                    or len(set(gains)) != len(gains):
                raise ParameterError('--grid', spec, f'{expected}; gains of {name}: '
                                     f'{list(allowed)}, each once')
            used.extend(gains)
            try:
                rows = [tuple(float(x) for x in p.split('/')) for p in points.split(',')]
            except ValueError:
                raise ParameterError('--grid', spec, f'{expected}: numbers') from None
            if not rows or any(len(r) != len(gains) or not all(map(math.isfinite, r))
                               for r in rows):
                raise ParameterError('--grid', spec, f'{expected}: {len(gains)} finite '
                                     f'number(s) per point of {"/".join(gains)}')
            axes.append((gains, rows))
        for combo in itertools.product(*(rows for _, rows in axes)):
            gains = {g: values[g] for g in allowed}
            for (keys, _), point in zip(axes, combo):
                gains.update(zip(keys, point))
            cand = Candidate(name, gains)
            if cand.label not in seen:
                seen.add(cand.label)
                out.append(cand)
    if not out:
        raise ParameterError('--grid', list(specs), 'at least one candidate')
    return out


def parse_directions(text: Sequence[str]) -> List[Tuple[str, np.ndarray]]:
    """Return ``[(label, unit vector)]`` of direction names (``x``, ``-x``, ``+y``, ``z``...).

    Raises:
        ParameterError: A name that is not an optionally signed base axis (``--force-dirs``).
    """
    out = []
    for item in text:
        name = str(item).strip().lower()
        sign = -1.0 if name.startswith('-') else 1.0
        axis = name.lstrip('+-')
        if axis not in ('x', 'y', 'z') or len(name) - len(axis) > 1:
            raise ParameterError('--force-dirs', list(text), "signed base axes, e.g. 'x,-x,y'")
        vec = np.zeros(3)
        vec['xyz'.index(axis)] = sign
        out.append((('-' if sign < 0 else '+') + axis, vec))
    return out


@dataclass
class Recording:
    """A contact-free recording as the stream consumes it (N states, n joints).

    Attributes:
        joint_names: The joints. stamp_ns: Stamps [ns], (N,), strictly increasing.
        t: Times from the first state [s], (N,).
        q, v: Positions [rad] and velocities [rad/s], (N, n).
        tau: Joint torque [N·m], (N, n): the effort already converted with
            ``effort_scale``/``effort_offset`` (the stream is fed with ``convert=False``).
    """

    joint_names: List[str]
    stamp_ns: np.ndarray
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    q_rows: list = field(init=False, repr=False)
    v_rows: list = field(init=False, repr=False)
    tau_rows: list = field(init=False, repr=False)
    stamps: list = field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Keep one row object per state: the stream is fed these (see :class:`TermsCache`)."""
        self.q = np.ascontiguousarray(self.q, dtype=float)
        self.v = np.ascontiguousarray(self.v, dtype=float)
        self.tau = np.ascontiguousarray(self.tau, dtype=float)
        self.q_rows, self.v_rows, self.tau_rows = list(self.q), list(self.v), list(self.tau)
        self.stamps = [int(x) for x in self.stamp_ns]

    def __len__(self) -> int:
        """Return the number of states."""
        return len(self.stamps)


class TermsCache:
    """The model, with the terms at each recorded state computed once for all candidates.

    Give it to the observers as their model: :meth:`sample_terms` of a state of the recording
    (recognised by its row objects, :attr:`Recording.q_rows` / ``v_rows``) returns the terms
    the model computed for it the first time; any other state is passed to the model. The
    reference contacts leave the motion unchanged, so their states hit the cache too. Every
    other attribute is the model's.
    """

    def __init__(self, model: RobotModel, recording: Recording) -> None:
        self._model = model
        self._rec = recording
        self._index = {id(row): k for k, row in enumerate(recording.q_rows)}
        self._terms: List[Optional[DynamicsTerms]] = [None] * len(recording)
        self.hits = 0

    def __getattr__(self, name: str):
        """Delegate everything but :meth:`sample_terms` to the model."""
        if name.startswith('__'):
            raise AttributeError(name)
        return getattr(self._model, name)

    def sample_terms(self, q: np.ndarray, v: np.ndarray,
                     inverse: bool = False) -> DynamicsTerms:
        """Return the model's :meth:`~..dynamics.model.RobotModel.sample_terms` at (q, q_dot)."""
        k = self._index.get(id(q))
        if k is None or self._rec.q_rows[k] is not q or self._rec.v_rows[k] is not v:
            return self._model.sample_terms(q, v, inverse)
        terms = self._terms[k]
        if terms is None or (inverse and terms.M_inv is None):
            t = self._model.sample_terms(q, v, inverse)
            terms = self._terms[k] = DynamicsTerms(t.M.copy(), np.array(t.C), np.array(t.G),
                                                   np.array(t.tau_f),
                                                   None if t.M_inv is None
                                                   else np.array(t.M_inv))
        else:
            self.hits += 1
        return terms


@dataclass
class TuningSettings:
    """What the tuning measures (see the module docstring).

    Attributes:
        thresholds: calibrate's rule, residual -> (peak, contact, collision) per joint.
        step: Size of the reference joint-torque steps [N·m], > 0.
        force: Size of the reference tool force [N], > 0 (0: no tool-force contact).
        directions: Tool-force directions (base axes), e.g. ``('x', '-x')``.
        starts: Start instants per reference contact, >= 1.
        window: Time a reference contact is watched [s], > 0.
    """

    thresholds: ThresholdRule
    step: float = 20.0
    force: float = 150.0
    directions: Sequence[str] = DEFAULT_DIRECTIONS
    starts: int = 5
    window: float = 0.3

    def __post_init__(self) -> None:
        """Validate the values."""
        if not (math.isfinite(self.step) and self.step > 0):
            raise ParameterError('--step', self.step, 'a joint torque > 0 [N·m]')
        if not (math.isfinite(self.force) and self.force >= 0):
            raise ParameterError('--force', self.force, 'a force >= 0 [N] (0: none)')
        if isinstance(self.starts, bool) or int(self.starts) != self.starts or self.starts < 1:
            raise ParameterError('--starts', self.starts, 'an integer >= 1')
        if not (math.isfinite(self.window) and self.window > 0):
            raise ParameterError('--window', self.window, 'a duration > 0 [s]')
        parse_directions(self.directions)


class Parts(NamedTuple):
    """State indices: the threshold part is k_from .. k_split - 1, the validation part
    k_split .. k_end - 1 (the stream runs from state 0 to k_end - 1)."""

    k_from: int
    k_split: int
    k_end: int


def split_parts(t: np.ndarray, t_from: float, t_split: float, t_to: float) -> Parts:
    """Return the :class:`Parts` of times ``[t_from, t_split)`` and ``[t_split, t_to]`` [s].

    Raises:
        ParameterError: Unless ``t_from < t_split < t_to`` with states in both parts.
    """
    k_from = int(np.searchsorted(t, t_from, 'left'))
    k_split = int(np.searchsorted(t, t_split, 'left'))
    k_end = int(np.searchsorted(t, t_to, 'right'))
    if not (t_from < t_split < t_to and k_from < k_split < k_end):
        raise ParameterError('--split', t_split, f'a time inside the part used, {t_from:g} .. '
                             f'{min(t_to, float(t[-1])):g} s, with states on both sides')
    return Parts(k_from, k_split, k_end)


@dataclass
class ReferenceContact:
    """One reference contact: where it starts and the torque fed while it acts.

    Attributes:
        kind, label: ``'step'`` or ``'tool'``; e.g. ``joint_2 -20 N·m``, ``tool +x 150 N``.
        k0: The state the contact starts at (its stamp is the start time).
        torque: The modified torque ``tau - tau_ext`` of states k0 + 1 .. k0 + len [N·m].
    """

    kind: str
    label: str
    k0: int
    torque: List[np.ndarray]


def reference_contacts(rec: Recording, model: RobotModel, parts: Parts,
                       settings: TuningSettings) -> List[ReferenceContact]:
    """Return the reference contacts (steps on each joint, tool forces) of the module docstring.

    Raises:
        ParameterError: If the validation part is shorter than the window (``--window``).
    """
    t = rec.t
    t_split, t_end = float(t[parts.k_split]), float(t[parts.k_end - 1])
    span = t_end - settings.window - t_split
    if span < 0:
        raise ParameterError('--window', settings.window, f'a window shorter than the '
                             f'validation part ({t_end - t_split:g} s)')
    starts = [int(np.searchsorted(t, t_split + (i + 0.5) * span / settings.starts))
              for i in range(settings.starts)]
    out: List[ReferenceContact] = []
    n = len(rec.joint_names)
    for k0 in starts:
        k_stop = int(np.searchsorted(t, t[k0] + settings.window + DELAY_RESOLUTION, 'right'))
        ks = range(k0 + 1, min(k_stop, parts.k_end))
        J = {k: model.tool_jacobian(rec.q[k])[:3] for k in range(k0, ks.stop)
             if settings.force > 0}
        for j, sign in itertools.product(range(n), (1.0, -1.0)):
            ext = np.zeros(n)
            ext[j] = sign * settings.step
            out.append(ReferenceContact('step', f'{rec.joint_names[j]} {sign * settings.step:+g}'
                                        ' N·m', k0, [rec.tau[k] - ext for k in ks]))
        if settings.force > 0:
            for label, unit in parse_directions(settings.directions):
                f = settings.force * unit
                out.append(ReferenceContact(
                    'tool', f'tool {label} {settings.force:g} N', k0,
                    [rec.tau[k] - 0.5 * (J[k - 1] + J[k]).T @ f for k in ks]))
    return out


@dataclass
class ContactOutcome:
    """The response of a candidate to one reference contact.

    Attributes:
        kind, label: Of the :class:`ReferenceContact`. t_start: Its start [s].
        delay, contact_delay: Time to the first collision- / contact-level flag [s] (inf:
            none in the window).
        estimates: With ``full``: tau_hat of states k0 + 1 .. [N·m] (NaN where rejected).
    """

    kind: str
    label: str
    t_start: float
    delay: float
    contact_delay: float
    estimates: Optional[np.ndarray] = None


def contact_response(stream: EstimationStream, rec: Recording, contact: ReferenceContact,
                     shared: Sequence[Any] = (), full: bool = False) -> ContactOutcome:
    """Continue a copy of ``stream`` (which has just processed state ``contact.k0``) under the
    contact and return its :class:`ContactOutcome`; ``stream`` itself is left unchanged.

    Args:
        stream, rec, contact: The candidate's stream right after state k0, the recording,
            the contact.
        shared: Objects the copy shares instead of copying (the :class:`TermsCache`).
        full: Run the whole window, keeping the estimates (else stop at the first flag).
    """
    s = copy.deepcopy(stream, {id(o): o for o in shared})
    s.detector.reset()
    k0, t0 = contact.k0, float(rec.t[contact.k0])
    delays = [math.inf, math.inf]          # contact level, collision level
    est = np.full((len(contact.torque), len(rec.joint_names)), np.nan) if full else None
    for i, tau in enumerate(contact.torque):
        k = k0 + 1 + i
        out = s.push(rec.stamps[k], rec.q_rows[k], rec.v_rows[k], tau, False)
        if not out.used:
            continue
        if full:
            est[i] = out.tau_hat
        for level, flag in enumerate((out.detector.contact, out.detector.collision)):
            if flag and delays[level] == math.inf:
                delays[level] = float(rec.t[k]) - t0
        if delays[1] < math.inf and not full:
            break
    return ContactOutcome(contact.kind, contact.label, t0, delays[1], min(delays), est)


@dataclass
class CandidateResult:
    """A candidate's figures on the recording (per-joint arrays [N·m]).

    Attributes:
        candidate: The candidate.
        peak: Residual peak of the threshold part (calibrate's rule's ``peak``).
        contact, collision: The thresholds.
        validation_peak: Residual peak |tau_hat| of the validation part.
        false_positives, contact_alarms: Collision- and contact-level flags there.
        first_false_positive: Time of the first false positive [s] or None.
        outcomes: One per reference contact. seconds: Wall time of the candidate [s].
    """

    candidate: Candidate
    peak: np.ndarray
    contact: np.ndarray
    collision: np.ndarray
    validation_peak: np.ndarray
    false_positives: int
    contact_alarms: int
    first_false_positive: Optional[float]
    outcomes: List[ContactOutcome]
    seconds: float

    def worst(self, kind: Optional[str] = None) -> float:
        """Return the largest delay [s] of the contacts of ``kind`` (all: None); nan if none."""
        delays = [o.delay for o in self.outcomes if kind is None or o.kind == kind]
        return max(delays) if delays else math.nan

    @property
    def undetected(self) -> int:
        """Return the number of reference contacts not detected within the window."""
        return sum(o.delay == math.inf for o in self.outcomes)

    @property
    def admissible(self) -> bool:
        """No false positive and every reference contact detected."""
        return self.false_positives == 0 and self.undetected == 0 and bool(self.outcomes)

    @property
    def margin(self) -> float:
        """Return min over joints of collision threshold / validation peak [-]."""
        with np.errstate(divide='ignore'):
            return float(np.min(np.where(self.validation_peak > 0,
                                         self.collision / self.validation_peak, math.inf)))

    def sort_key(self) -> tuple:
        """Return the table's order: worst delay, contacts missed, false positives, then the
        larger margin."""
        worst = self.worst()
        return (round(worst / DELAY_RESOLUTION) if math.isfinite(worst) else math.inf,
                self.undetected, self.false_positives, -self.margin)


def evaluate(candidate: Candidate, rec: Recording, model: TermsCache, values: dict,
             parts: Parts, contacts: Sequence[ReferenceContact],
             settings: TuningSettings) -> CandidateResult:
    """Score one candidate on the recording (module docstring, steps 1-3); ``model`` is the
    shared :class:`TermsCache`, the other arguments are those of :func:`tune`.

    The thresholds are used as the params file gives them (rounded to 1e-4 N·m).

    Raises:
        ParameterError: A gain of the candidate is invalid, or the threshold part has no
            estimate.
    """
    start = time.perf_counter()
    n = len(rec.joint_names)
    observer = build_observer({**values, **candidate.gains}, model, candidate.observer)
    detector = detector_class()(n, _UNREACHABLE, _UNREACHABLE,
                                values['collision.hysteresis_ratio'],
                                values['collision.min_duration'])
    stream = EstimationStream(observer, detector, values['rate_hz'], values['max_gap'])
    est = np.full((parts.k_end, n), np.nan)
    push, stamps, qs, vs, taus = (stream.push, rec.stamps, rec.q_rows, rec.v_rows,
                                  rec.tau_rows)
    k = parts.k_split      # the threshold part in one kernel call where it is compiled
    batch = run_batch(stream, rec.stamp_ns[:k], rec.q[:k], rec.v[:k], rec.tau[:k], False,
                      final=False)
    est[:k] = batch[0] if batch is not None else est[:k]
    for k in range(parts.k_split if batch is None else 0):
        out = push(stamps[k], qs[k], vs[k], taus[k], False)
        est[k] = out.tau_hat if out.used else est[k]
    peak, contact, collision = settings.thresholds(est[parts.k_from:parts.k_split])
    contact, collision = np.round(contact, 4), np.round(collision, 4)
    detector.set_thresholds(contact, collision)
    by_start: Dict[int, List[ReferenceContact]] = {}
    for c in contacts:
        by_start.setdefault(c.k0, []).append(c)
    outcomes: List[ContactOutcome] = []
    false_positives = alarms = 0
    first_fp: Optional[float] = None
    was_contact = False
    for k in range(parts.k_split, parts.k_end):
        out = push(stamps[k], qs[k], vs[k], taus[k], False)
        if out.used:
            est[k] = out.tau_hat
            state = out.detector
            if state.contact and not was_contact:
                alarms += 1
            was_contact = state.contact
            if state.collision:
                false_positives += 1
                first_fp = float(rec.t[k]) if first_fp is None else first_fp
                detector.reset()
                was_contact = False
        for c in by_start.get(k, ()):
            outcomes.append(contact_response(stream, rec, c, (model,)))
    validation = np.abs(est[parts.k_split:])
    validation_peak = np.where(np.isfinite(validation), validation, 0.0).max(axis=0)
    return CandidateResult(candidate, peak, contact, collision, validation_peak,
                           false_positives, alarms, first_fp, outcomes,
                           time.perf_counter() - start)


@dataclass
class TuningResult:
    """The whole table.

    Attributes:
        results: One per candidate, sorted by :meth:`CandidateResult.sort_key`.
        chosen: Index of the chosen candidate in ``results``; None if none is admissible.
        parts, contacts: The parts and the reference contacts. seconds: Wall time [s].
        cache_hits: Model terms reused from the cache (the rest were computed once).
    """

    results: List[CandidateResult]
    chosen: Optional[int]
    parts: Parts
    contacts: List[ReferenceContact]
    seconds: float
    cache_hits: int = 0

    @property
    def best(self) -> Optional[CandidateResult]:
        """Return the chosen candidate's result (None if none is admissible)."""
        return None if self.chosen is None else self.results[self.chosen]


def choose(results: Sequence[CandidateResult]) -> Optional[int]:
    """Return the index of the admissible result with the smallest worst-case delay (ties: the
    larger margin, then the first); None if no result is admissible."""
    ok = [i for i, r in enumerate(results) if r.admissible]
    if not ok:
        return None
    return min(ok, key=lambda i: (round(results[i].worst() / DELAY_RESOLUTION),
                                  -results[i].margin, i))


def tune(rec: Recording, model: RobotModel, values: dict, candidates: Sequence[Candidate],
         parts: Parts, settings: TuningSettings,
         progress: Optional[Callable[[int, int, CandidateResult], None]] = None
         ) -> TuningResult:
    """Score every candidate and choose one (module docstring).

    Args:
        rec: The contact-free recording.
        model: The robot model of the observers (the nominal or identified one).
        values: The observer's completed parameters: the gains a candidate leaves out,
            ``rate_hz``, ``max_gap``, ``collision.hysteresis_ratio`` and ``.min_duration``.
        candidates: The grid (:func:`parse_grid`).
        parts: The parts (:func:`split_parts`).
        settings: The settings.
        progress: Called after each candidate with (index, total, result).

    Raises:
        ParameterError: An invalid gain (before any candidate runs), window or part.
    """
    start = time.perf_counter()
    cache = TermsCache(model, rec)
    for cand in candidates:     # refuse a bad gain before the first long run
        build_observer({**values, **cand.gains}, model, cand.observer)
    contacts = reference_contacts(rec, model, parts, settings)
    results = []
    for i, cand in enumerate(candidates):
        results.append(evaluate(cand, rec, cache, values, parts, contacts, settings))
        if progress is not None:
            progress(i, len(candidates), results[-1])
    results.sort(key=CandidateResult.sort_key)
    return TuningResult(results, choose(results), parts, contacts,
                        time.perf_counter() - start, cache.hits)


def params_tree(result: CandidateResult, values: dict, node: str = 'fto_observer') -> dict:
    """Return the ``fto_observer`` params tree of a result (calibrate's layout)."""
    body: Dict[str, Any] = {'observer': result.candidate.observer}
    for gain, value in result.candidate.gains.items():
        body[gain] = ([float(x) for x in value] if isinstance(value, (list, tuple))
                      else float(value))
    body['collision'] = {
        'contact_threshold': [float(x) for x in result.contact],
        'collision_threshold': [float(x) for x in result.collision],
        'hysteresis_ratio': float(values['collision.hysteresis_ratio']),
        'min_duration': float(values['collision.min_duration'])}
    return {node: {'ros__parameters': body}}
