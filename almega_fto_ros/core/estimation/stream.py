"""The estimation pipeline of one state stream: observer + collision detector + stream rules.

This is what ``fto_observer`` does with each joint state, without ROS, so that the node, the
offline closed loop and ``replay`` of a recorded bag compute the same numbers from the same
messages. Per state (stamp [ns], q [rad], q_dot [rad/s], torque [N·m]):

1. The torque input is converted, ``tau = effort_scale * effort + effort_offset`` (a measured
   link torque: scale 1; a motor current: the torque constant times the gear ratio).
2. Stream rules, in seconds of stamp time:

   - a repeated stamp is rejected (the state is not used);
   - a stamp that goes backwards starts a new stream: the observer re-initialises from this
     state (a restarted simulator or driver); a latched collision stays latched (only
     :meth:`EstimationStream.reset`, the node's ``~/reset``, releases it);
   - a step longer than 1.5 nominal periods is a gap: counted (``gaps``, ``states_missed``);
     a gap longer than ``max_gap`` [s] re-initialises the observer (``gap_resets``), a shorter
     one is bridged: the observer integrates over the whole gap with this state's torque held;
   - **outlier stamps**: a state whose stamp would start a new stream (backwards, or more
     than ``max_gap`` ahead) is held back until the next state decides what it was. If the
     next stamp continues the old stream (later than the last used stamp and, for a jump
     ahead, earlier than the held one), the held state was a corrupted stamp: it is rejected
     (``stamp_outliers``) and the stream goes on as if it had not come. Otherwise the jump was
     genuine (the stream continues from the new stamps): the held state is processed as a
     restart or a long gap, then the next one. So at most one state is held, and only a
     state that jumps: its estimate comes one state late (one period, the price of a restart
     or a long gap, never of a regular state). A stamp outlier less than ``max_gap`` ahead is
     bridged as a gap (it cannot be told from a short gap without holding every late state);
     the state after it then goes backwards and is handled as above.

3. The observer's step h is the stamp difference; when the stamps lie on the nominal grid
   (an integer number of periods to 1e-6) h is that integer times the nominal period, so a
   lockstep run is bit-identical to the offline loop. Without a nominal rate (``rate_hz`` 0,
   a driver's stream) the period is learned from the stamps: the median of the first
   :data:`LEARN_STEPS` steps (robust to a few jittered or missing samples); until then no gap
   is counted (``max_gap`` still applies, it is in seconds).
4. A state without velocities (a driver that publishes positions only) gets q_dot from the
   positions: the backward difference (q_k - q_{k-1}) / h through a first-order low-pass of
   time constant ``velocity_filter`` T [s], discretized exactly::

       v_k = a v_{k-1} + (1 - a) (q_k - q_{k-1}) / h,    a = exp(-h / T)   (a = 0 for T = 0)

   Its lag behind the true velocity is h/2 + T for slow motion (the difference is the
   velocity at the middle of the interval; the filter adds its time constant), so the
   estimate lags by as much. The first state of a stream only primes the difference; the
   observer starts on the second.
5. The detector reads the estimate at the state's stamp.
"""

from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from ...errors import ParameterError
from .collision import CollisionDetector, CollisionState
from .kernel import fuses, run_batch
from ..dynamics.model import as_vector
from .observers.base import check_recording, Observer

NS = 1_000_000_000
#: Default of ``max_gap`` [s]: real 1 kHz logs have steps of up to 9 ms; bridge those.
DEFAULT_MAX_GAP = 0.05
#: Stamp steps whose median is the learned period when no nominal rate is given.
LEARN_STEPS = 11
#: :attr:`Plan.action` per state: not used, (re)initialises the observer, updates it.
SKIP, INITIALISE, UPDATE = 0, 1, 2
#: :attr:`Plan.detector` where the stream restarts (the detector's new stream).
NEW_STREAM = 1


@dataclass
class Outcome:
    """What one state did to the stream.

    Attributes:
        used: The state updated (or initialised) the observer.
        initialised: The observer (re)started from this state.
        rejected: Why the state was not used ('' if it was).
        events: Human-readable notes for the log (restart, gap reset).
        tau_hat: The estimate at this state [N·m] (None if rejected).
        detector: The detector's state after this state.
        primed: The state (without velocity) only primed the velocity difference.
        held: The state's stamp jumps; it is held back until the next state decides (its
            outcome then comes as that state's ``earlier``).
        earlier: The outcome of the state held back before this one, decided now (None if
            there was none).
        ns: The state's stamp [ns].
        q: The state's positions [rad] (what the outputs of this state are computed at).
        new_stream: The stamp went backwards: the detector starts a new stream.
    """

    used: bool = False
    held: bool = False
    earlier: Optional['Outcome'] = None
    ns: int = 0
    q: Optional[np.ndarray] = None
    new_stream: bool = False
    primed: bool = False
    initialised: bool = False
    rejected: str = ''
    events: List[str] = field(default_factory=list)
    tau_hat: Optional[np.ndarray] = None
    detector: Optional[CollisionState] = None


class EstimationStream:
    """Observer + detector over a stream of stamped states; see the module docstring.

    Args:
        observer: The disturbance observer (its model is the nominal one).
        detector: The collision detector.
        rate_hz: Nominal state rate [Hz] (gap counting and the on-grid step rule); 0 or
            None: learned from the stamps (module docstring).
        max_gap: Longest gap bridged without re-initialising [s].
        effort_scale: Per-joint scale of the torque input [-].
        effort_offset: Per-joint offset of the torque input [N·m].
        velocity_filter: Time constant T of the velocity difference for states without
            velocities [s] (module docstring).

    Attributes:
        updates: States used. resets: Re-initialisations (all causes, :meth:`reset`
            included). gaps, states_missed, gap_resets, restarts_detected: see the module
            docstring.
    """

    def __init__(self, observer: Observer, detector: CollisionDetector,
                 rate_hz: Optional[float], max_gap: float = DEFAULT_MAX_GAP, effort_scale=1.0,
                 effort_offset=0.0, velocity_filter: float = 0.0) -> None:
        if rate_hz is not None and not (np.isfinite(rate_hz) and rate_hz >= 0):
            raise ParameterError('rate_hz', rate_hz, 'a rate > 0 [Hz], or 0 to take it from '
                                 'the stamps')
        if not (np.isfinite(velocity_filter) and velocity_filter >= 0):
            raise ParameterError('velocity_filter', velocity_filter, 'a time constant >= 0 [s]')
        self.observer = observer
        self.detector = detector
        self.period_ns: Optional[int] = None
        self.nominal_dt = 0.0
        self._steps: List[int] = []
        if rate_hz:
            self._set_period(int(round(NS / rate_hz)))
        self.velocity_filter = float(velocity_filter)
        self._q_prev: Optional[np.ndarray] = None
        self._q_prev_ns = 0
        self._v_filt: Optional[np.ndarray] = None
        self.configure(max_gap, effort_scale, effort_offset)
        self.last_ns: Optional[int] = None
        self.updates = self.resets = self.gaps = self.states_missed = 0
        self.gap_resets = self.restarts_detected = self.stamp_outliers = 0
        #: A state held back because its stamp jumps: (ns, q, v, tau, convert) or None.
        self._held: Optional[tuple] = None
        #: Whether observer and detector are compiled (one kernel call per state).
        self._fused = fuses(observer, detector)

    @property
    def fused(self) -> bool:
        """Whether observer and detector are compiled: one kernel call per state, and a
        recording in one call (:func:`~.kernel.run_batch`)."""
        return self._fused

    @property
    def holding(self) -> bool:
        """Whether a state whose stamp jumps is held back, waiting for the next :meth:`push`
        to decide it (module docstring, outlier stamps)."""
        return self._held is not None

    def hold(self, ns: int, q, v, tau, convert: bool = True) -> None:
        """Hold back a state whose stamp jumps, as :meth:`push` does, for the next push to
        decide (what a batch leaves undecided: :meth:`plan` with ``final=False``)."""
        self._held = (int(ns), np.array(q, dtype=float),
                      None if v is None else np.array(v, dtype=float),
                      None if tau is None else np.array(tau, dtype=float), convert)

    def check_config(self, max_gap: Optional[float] = None, effort_scale=None,
                     effort_offset=None) -> tuple:
        """Return ``(max_gap [s] or None, effort_scale, effort_offset)`` validated, the
        conversion's None completed with the current value; nothing changes
        (:meth:`configure` applies them).

        Raises:
            ParameterError: On a max_gap that is not > 0 [s] or a wrong-length conversion.
        """
        n = self.observer.n
        if max_gap is not None and not (np.isfinite(max_gap) and max_gap > 0):
            raise ParameterError('max_gap', max_gap, 'a duration > 0 [s]')
        scale = (as_vector('effort_scale', effort_scale, n) if effort_scale is not None
                 else self.effort_scale)
        offset = (as_vector('effort_offset', effort_offset, n) if effort_offset is not None
                  else self.effort_offset)
        return (None if max_gap is None else float(max_gap)), scale, offset

    def configure(self, max_gap: Optional[float] = None, effort_scale=None,
                  effort_offset=None) -> None:
        """Set (and validate) the gap rule and the effort conversion; None keeps a value.

        All values are checked (:meth:`check_config`) before any is applied.

        Raises:
            ParameterError: See :meth:`check_config`.
        """
        max_gap, scale, offset = self.check_config(max_gap, effort_scale, effort_offset)
        if max_gap is not None:
            self.max_gap = max_gap
            self.max_gap_ns = int(round(max_gap * NS))
        self.effort_scale, self.effort_offset = scale, offset
        self._identity = bool(np.all(scale == 1.0) and np.all(offset == 0.0))

    def _set_period(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.nominal_dt = period_ns / NS

    @property
    def rate_hz(self) -> float:
        """Return the nominal (or learned) state rate [Hz]; 0 while not learned yet."""
        return NS / self.period_ns if self.period_ns else 0.0

    def _learn(self, step_ns: int) -> None:
        """Collect a stamp step; set the period to the median of the first few."""
        self._steps.append(step_ns)
        if len(self._steps) >= LEARN_STEPS:
            self._set_period(int(np.median(self._steps)))

    def _velocity(self, ns: int, q: np.ndarray) -> Optional[np.ndarray]:
        """Return q_dot from the positions (module docstring, 4); None on a stream's first
        state."""
        q_prev, last = self._q_prev, self._q_prev_ns
        self._q_prev, self._q_prev_ns = q.copy(), ns
        if q_prev is None or ns <= last:
            self._v_filt = None
            return None
        h = (ns - last) / NS
        diff = (q - q_prev) / h
        if self._v_filt is None or self.velocity_filter == 0.0:
            self._v_filt = diff
        else:
            a = np.exp(-h / self.velocity_filter)
            self._v_filt = a * self._v_filt + (1.0 - a) * diff
        return self._v_filt

    def torque(self, effort: np.ndarray) -> np.ndarray:
        """Return the joint torque [N·m] of an effort input (``effort_scale``, ``_offset``)."""
        return effort if self._identity else self.effort_scale * effort + self.effort_offset

    def reset(self) -> None:
        """Forget the observer state (the next state initialises it) and unlatch the flag."""
        self.detector.reset()
        self._held = None
        self._reinit()

    def _reinit(self) -> None:
        self.last_ns = None
        self._q_prev = None
        self.resets += 1

    def push(self, ns: int, q: np.ndarray, v: Optional[np.ndarray], tau: Optional[np.ndarray],
             convert: bool = True) -> Outcome:
        """Process one state.

        Args:
            ns: Stamp [ns].
            q: Joint positions [rad].
            v: Joint velocities [rad/s]; None: differentiated from the positions.
            tau: Torque input over the interval that ended at the stamp: an effort (converted
                with ``effort_scale``/``effort_offset`` when ``convert``) or a torque; None
                when none is known yet (the state is rejected unless it initialises).
            convert: Apply the effort conversion.

        Returns:
            The :class:`Outcome` of this state; when a held state was decided by it, that
            state's outcome is its ``earlier``.
        """
        held = self._held
        earlier = None
        if held is not None:
            self._held = None
            if self._is_outlier(held[0], ns):
                self.stamp_outliers += 1
                earlier = Outcome(rejected='outlier stamp', ns=held[0], q=held[1])
            else:
                earlier = self._process(*held, may_hold=False)
        out = self._process(ns, q, v, tau, convert, may_hold=True)
        out.earlier = earlier
        return out

    def flush(self) -> Optional[Outcome]:
        """Decide a state still held back (the end of a recording): it is taken as genuine.

        Returns:
            Its :class:`Outcome`, or None if no state was held.
        """
        held, self._held = self._held, None
        return None if held is None else self._process(*held, may_hold=False)

    def _is_outlier(self, held_ns: int, ns: int) -> bool:
        """Whether ``ns`` continues the stream the held stamp jumped away from (module
        docstring, outlier stamps)."""
        last = self.last_ns
        return last is not None and ns > last and (held_ns < last or ns < held_ns)

    def _jumps(self, ns: int) -> bool:
        """Whether ``ns`` would start a new stream: backwards, or more than max_gap ahead."""
        last = self.last_ns
        return last is not None and (ns < last or ns - last > self.max_gap_ns)

    def _admit(self, ns: int, out: Outcome) -> Optional[float]:
        """Apply the stamp rules to a state that is not held; return the observer's step.

        Returns:
            0.0 when the state (re)initialises the observer, the step h [s] when it updates
            it, None when it is rejected (``out.rejected``). Counters and notes
            (``out.events``) are updated; ``last_ns`` is not (the caller commits the state).
        """
        last = self.last_ns
        if last is not None and ns <= last:
            if ns == last:
                out.rejected = 'repeated stamp'
                return None
            latched = ' (collision latch kept)' if self.detector.state.collision else ''
            out.new_stream = True
            self.restarts_detected += 1
            self._reinit()
            out.events.append(f'stamp went backwards by {(last - ns) / NS:g} s (simulator '
                              f'restarted?){latched}')
            last = None
        if last is not None and self.period_ns is None:
            self._learn(ns - last)
        if last is not None and ns - last > self.max_gap_ns:
            missed = (max(int(round((ns - last) / self.period_ns)) - 1, 1) if self.period_ns
                      else 1)
            self.gaps += 1
            self.states_missed += missed
            self.gap_resets += 1
            self._reinit()
            out.events.append(f'gap of {(ns - last) / NS:g} s ({missed} states missing) in '
                              f'the state stream, more than max_gap = {self.max_gap:g} s')
            last = None
        elif last is not None and self.period_ns and ns - last > self.period_ns * 3 // 2:
            self.gaps += 1
            self.states_missed += max(int(round((ns - last) / self.period_ns)) - 1, 1)
        if last is None:
            return 0.0
        periods = (ns - last) / self.period_ns if self.period_ns else 0.5
        return (round(periods) * self.nominal_dt if abs(periods - round(periods)) < 1e-6
                else (ns - last) / NS)

    def _process(self, ns: int, q: np.ndarray, v: Optional[np.ndarray],
                 tau: Optional[np.ndarray], convert: bool, may_hold: bool) -> Outcome:
        """Process one state that is not held back (see :meth:`push`)."""
        out = Outcome(ns=ns, q=q)
        if may_hold and self._jumps(ns):
            self._held = (ns, q.copy(), None if v is None else v.copy(),
                          None if tau is None else np.array(tau, dtype=float), convert)
            out.held = True
            return out
        dt = self._admit(ns, out)
        if out.new_stream:
            self.detector.new_stream()
        if dt is None:
            return out
        if v is None:
            v = self._velocity(ns, q)
            if v is None:
                out.primed = True
                return out
        if dt == 0.0:
            self.observer.reset(q, v)
            out.initialised = True
            self._commit(ns, out)
            out.tau_hat = self.observer.tau_d_hat
            out.detector = self.detector.update(ns / NS, out.tau_hat)
            return out
        if tau is None:
            out.rejected = 'no torque input yet'
            return out
        if convert:
            tau = self.torque(tau)
        self._commit(ns, out)
        if self._fused:
            out.tau_hat, out.detector = self.observer.update_detect(self.detector, q, v, tau,
                                                                    dt, ns / NS)
        else:
            self.observer.update(q, v, tau, dt)
            out.tau_hat = self.observer.tau_d_hat
            out.detector = self.detector.update(ns / NS, out.tau_hat)
        return out

    def _commit(self, ns: int, out: Outcome) -> None:
        self.last_ns = ns
        self.updates += 1
        out.used = True

    def plan(self, stamps: List[int], final: bool = True) -> 'Plan':
        """Apply the stamp rules to a whole recording at once, without running the observer.

        The same rules and counters as :meth:`push` state by state (states with velocities
        and a torque input), for a batch run of the observer and the detector afterwards.

        Args:
            stamps: Stamps [ns] of the states, in arrival order.
            final: The recording ends here: a last state whose stamp jumps is taken as
                genuine (:meth:`flush`). Else it stays undecided (``Plan.held``) for the
                states :meth:`push` gets next.

        Returns:
            The :class:`Plan`.
        """
        N = len(stamps)
        plan = Plan(np.zeros(N, dtype=np.int8), np.zeros(N, dtype=np.int8), np.zeros(N), {})

        def decide(k: int) -> None:
            out = Outcome()
            dt = self._admit(stamps[k], out)
            if out.new_stream:
                plan.detector[k] = NEW_STREAM
            if dt is None:
                plan.rejected[out.rejected] = plan.rejected.get(out.rejected, 0) + 1
                return
            plan.action[k] = INITIALISE if dt == 0.0 else UPDATE
            plan.h[k] = dt
            self._commit(stamps[k], out)

        held = None
        for k, ns in enumerate(stamps):
            if held is not None:
                if self._is_outlier(stamps[held], ns):
                    self.stamp_outliers += 1
                    plan.rejected['outlier stamp'] = plan.rejected.get('outlier stamp', 0) + 1
                else:
                    decide(held)
                held = None
            if self._jumps(ns):
                held = k
            else:
                decide(k)
        if held is not None:
            if final:
                decide(held)
            else:
                plan.held = held
        return plan

    def counters(self) -> dict:
        """Return the stream's counters by name (see the class docstring)."""
        return {k: getattr(self, k) for k in COUNTERS}


#: The counters of a stream (:meth:`EstimationStream.counters`).
COUNTERS = ('updates', 'resets', 'gaps', 'states_missed', 'gap_resets', 'restarts_detected',
            'stamp_outliers')


@dataclass
class Plan:
    """The stamp rules' decisions for a recording (:meth:`EstimationStream.plan`).

    Attributes:
        action: Per state: :data:`SKIP` (not used), :data:`INITIALISE` (the observer
            (re)starts there) or :data:`UPDATE`.
        detector: Per state: :data:`NEW_STREAM` where the stream restarts (the detector's new
            stream), else 0.
        h: The observer's step per updating state [s].
        rejected: Rejected states per reason.
        held: Index of a last state left undecided (``plan(final=False)``), else None.
    """

    action: np.ndarray
    detector: np.ndarray
    h: np.ndarray
    rejected: dict
    held: Optional[int] = None

    @property
    def initialises(self) -> np.ndarray:
        """Per state: the observer (re)starts there, (N,) bool."""
        return self.action == INITIALISE

    @property
    def updates(self) -> np.ndarray:
        """Per state: the observer updates over ``h``, (N,) bool."""
        return self.action == UPDATE

    @property
    def new_streams(self) -> np.ndarray:
        """Per state: the detector starts a new stream first, (N,) bool."""
        return self.detector == NEW_STREAM


@dataclass
class StreamResult:
    """The estimates of a whole recorded stream (N states, n joints).

    Attributes:
        tau_hat: Estimate at each state [N·m], (N, n); NaN where the state was rejected.
        used: Whether each state was used, (N,).
        contact: Contact level after each state, (N,).
        collision: Latched collision flag after each state, (N,).
        counters: The stream's counters (updates, resets, gaps, states_missed, gap_resets,
            restarts_detected).
        rejected: Rejected states per reason.
    """

    tau_hat: np.ndarray
    used: np.ndarray
    contact: np.ndarray
    collision: np.ndarray
    counters: dict
    rejected: dict


def run_stream(stream: EstimationStream, stamp_ns: np.ndarray, q: np.ndarray, v: np.ndarray,
               effort: np.ndarray, convert: bool = True) -> StreamResult:
    """Push every state of a recording through ``stream`` (what ``fto_observer`` would do).

    With the compiled kernel (:mod:`.kernel`) the stamp rules run first over all stamps and
    the observer and the detector then run over the whole recording in one call; otherwise
    state by state through :meth:`EstimationStream.push`. Both give the same result.

    Args:
        stream: The pipeline (observer, detector, rules).
        stamp_ns: Stamps [ns], (N,) integers.
        q: Positions [rad], (N, n).
        v: Velocities [rad/s], (N, n).
        effort: Torque input [N·m], (N, n) (converted when ``convert``).
        convert: Apply ``effort_scale``/``effort_offset``.

    Any array layout, integer arrays and nested lists are taken (converted once).

    Raises:
        ParameterError: Naming an argument that is not numeric or not of its shape.

    Returns:
        The :class:`StreamResult`.
    """
    stamp_ns, q, v, effort = check_recording(stream.observer.n, stamp_ns, q, v, effort)
    batch = run_batch(stream, stamp_ns, q, v, effort, convert)
    if batch is not None:
        tau_hat, used, contact, collision, rejected = batch
        return StreamResult(tau_hat, used, contact, collision, stream.counters(), rejected)
    N, n = q.shape
    tau_hat = np.full((N, n), np.nan)
    used = np.zeros(N, dtype=bool)
    contact = np.zeros(N, dtype=bool)
    collision = np.zeros(N, dtype=bool)
    rejected: dict = {}
    state = stream.detector.state
    stamps = [int(x) for x in stamp_ns]
    index = {}

    def record(k: int, out: Outcome) -> None:
        nonlocal state
        if out.rejected:
            rejected[out.rejected] = rejected.get(out.rejected, 0) + 1
        elif out.used:
            tau_hat[k] = out.tau_hat
            used[k] = True
            state = out.detector
        contact[k], collision[k] = state.contact, state.collision

    for k in range(N):
        out = stream.push(stamps[k], q[k], v[k], effort[k], convert)
        if out.earlier is not None:
            record(index.pop('held'), out.earlier)
        if out.held:
            index['held'] = k
        else:
            record(k, out)
    last = stream.flush()
    if last is not None:
        record(index.pop('held'), last)
    return StreamResult(tau_hat, used, contact, collision, stream.counters(), rejected)


def build_stream(values: dict, model, observer: str = '') -> EstimationStream:
    """Build the pipeline of ``fto_observer`` parameters on ``model`` (its own instance).

    Args:
        values: The observer's completed parameters.
        model: The nominal model (scenario.build_model of the same parameters).
        observer: Observer form (default: the configured one).
    """
    from ..scenario import build_detector, build_observer
    return EstimationStream(build_observer(values, model, observer or None),
                            build_detector(values, model.n), values['rate_hz'],
                            values['max_gap'], values['effort_scale'], values['effort_offset'],
                            values.get('velocity_filter', 0.0))
