"""The closed loop without ROS: simulator -> controller -> observers -> detector, per sample.

Order of one control step k (the ROS lockstep mode follows the same order, so both produce the
same numbers):

1. the controller computes tau_k from the sample at t_k (and, with compensation or a reflex,
   the primary observer's estimate at t_k; with a reaction, its collision flag at t_k);
2. the simulator holds tau_k over (t_k, t_k+1] and returns the sample at t_k+1, whose
   ``tau`` is the torque applied over that interval;
3. every observer updates from (q, q_dot, tau) of that sample; the collision detector reads the
   primary observer's estimate.

A cell program that tells the observers and the controller of a payload (``payload.*``, as
``ros2 param set`` does on the nodes) is a :class:`PayloadTeller`: it sees every state and
may return a payload that every observer and the controller use from the next state on
(``Observer.set_payload``: the estimate carries over continuously). :class:`TellPartCycle`
tells the plant's part cycle at each pick and place (after a lag); an estimator of the payload
at rest is another teller.

The result holds every time series as arrays, one row per sample; :meth:`RunResult.save`
writes them to ``.npz`` (keys as the attribute names, ``tau_hat/<observer>`` per observer) or
``.csv`` (one column per series and joint, e.g. ``q_des[2]``).
"""

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..errors import ParameterError
from . import params as P
from .dynamics.payload import Payload
from .estimation.stream import EstimationStream
from .control.reaction import MODES
from .scenario import (Scenario, build_detector, build_model, build_observer, build_plant,
                       build_reactive_controller, build_simulator, initial_state)


@dataclass
class RunResult:
    """Time series of one closed-loop run (N samples, n joints).

    Attributes:
        joint_names: The joints.
        t: Sample times [s], (N,).
        q: Measured positions [rad], (N, n).
        v: Measured velocities [rad/s], (N, n).
        q_true: True positions [rad], (N, n).
        v_true: True velocities [rad/s], (N, n).
        q_des: Reference positions [rad], (N, n).
        tau: Torque applied over the interval ending at t [N·m], (N, n) (row 0: zeros).
        tau_cmd: Command computed at t, applied over the next interval [N·m], (N, n).
        tau_d: True disturbance [N·m], (N, n).
        effort: The torque as the effort sensor reports it [N·m], (N, n).
        stamp: The stamp each state carries [s], (N,) (``t`` plus the stamp jitter).
        received: Whether the state reached the observer (False: dropped from the stream),
            (N,).
        tau_hat: Estimated disturbance per observer [N·m], each (N, n).
        contact: Contact level of the primary observer's detector, (N,).
        collision: Latched collision flag, (N,).
        primary: Name of the observer that drives compensation and detection.
        wall_time: Wall-clock time of the run [s].
        state_true: The quantity the primary observer's first state estimates, true value
            (momentum forms: p = M q_dot [N·m·s]; reduced: q_dot [rad/s]; full: q [rad]);
            the paper's Figures 6-7 compare it with its estimate.
        state_hat: The primary observer's estimate of it (z1, or p_hat for the GMO).
        state_label: Its name and unit.
        contact_force: The contact body's force on the arm, base axes [N], (N, 3) (None
            without a contact body).
        contact_point: The arm's contact point [m], (N, 3).
        penetration: The penetration delta [m], (N,).
        reaction_mode: The controller's reaction state per sample, an index into
            :data:`~.control.reaction.MODES`, (N,).
        reaction_delay: The last reaction's flag-to-reaction time [s] (NaN: none).
        reactions: Reactions during the run.
        payloads: The payloads a teller declared: (time of the state after which it
            applied [s], payload).
    """

    joint_names: List[str]
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    q_true: np.ndarray
    v_true: np.ndarray
    q_des: np.ndarray
    tau: np.ndarray
    tau_cmd: np.ndarray
    tau_d: np.ndarray
    tau_hat: Dict[str, np.ndarray] = field(default_factory=dict)
    contact: Optional[np.ndarray] = None
    collision: Optional[np.ndarray] = None
    primary: str = ''
    wall_time: float = 0.0
    state_true: Optional[np.ndarray] = None
    state_hat: Optional[np.ndarray] = None
    state_label: str = ''

    effort: Optional[np.ndarray] = None
    stamp: Optional[np.ndarray] = None
    received: Optional[np.ndarray] = None
    contact_force: Optional[np.ndarray] = None
    contact_point: Optional[np.ndarray] = None
    penetration: Optional[np.ndarray] = None
    reaction_mode: Optional[np.ndarray] = None
    reaction_delay: float = float('nan')
    reactions: int = 0
    payloads: List[Tuple[float, Payload]] = field(default_factory=list)

    SERIES = ('t', 'q', 'v', 'q_true', 'v_true', 'q_des', 'tau', 'tau_cmd', 'tau_d', 'effort')

    def save(self, path) -> Path:
        """Write the series to ``path`` (``.npz`` or ``.csv``) and return the path."""
        path = Path(path)
        series = {k: getattr(self, k) for k in self.SERIES}
        series.update({f'tau_hat/{k}': v for k, v in self.tau_hat.items()})
        if self.stamp is not None:
            series['stamp'] = self.stamp
            series['received'] = self.received.astype(float)
        if self.collision is not None:
            series['contact'] = self.contact.astype(float)
            series['collision'] = self.collision.astype(float)
        if self.reaction_mode is not None:
            series['reaction_mode'] = self.reaction_mode.astype(float)
        if self.contact_force is not None:
            series.update(contact_force=self.contact_force, contact_point=self.contact_point,
                          penetration=self.penetration)
        if path.suffix == '.csv':
            cols, names = [], []
            for key, arr in series.items():
                arr = np.asarray(arr, dtype=float)
                if arr.ndim == 1:
                    cols.append(arr)
                    names.append(key)
                else:
                    for j in range(arr.shape[1]):
                        cols.append(arr[:, j])
                        names.append(f'{key}[{j}]')
            np.savetxt(path, np.column_stack(cols), delimiter=',', header=','.join(names),
                       comments='', fmt='%.17g')
        else:
            np.savez_compressed(path, joint_names=np.array(self.joint_names), **series)
            if path.suffix != '.npz':
                path = path.with_name(path.name + '.npz')
        return path


class PayloadTeller:
    """A cell program's declaration of the payload (the hook of :func:`run_closed_loop`).

    :meth:`tell` sees each state as the observers do and returns the payload to declare from
    the next state on (``payload.*`` on ``fto_observer`` and ``effort_controller``), or None
    to keep the current one. Subclasses: :class:`TellPartCycle` (told at each pick and place);
    an estimator (the payload fitted in a rest phase) returns its fit once it has one.
    """

    def tell(self, t: float, q, v, effort, observer) -> Optional[Payload]:
        """Return the payload to declare after the state at t [s] (None: no change).

        Args:
            t: The state's time [s]. q, v, effort: The state as measured (rad, rad/s, N·m).
            observer: The primary observer (its estimate, ``tau_d_hat``, and model).
        """
        return None


class TellPartCycle(PayloadTeller):
    """Tell the plant's part cycle (:class:`~.sim.plant.PartCycle`) at each pick and place,
    ``lag`` [s] after it, as a cell program sets the payload when its gripper closes or opens.

    Args:
        cycle: The plant's part cycle (``plant.part.*``).
        lag: Time from the pick or place to the first state the declaration applies to,
            counted from the state at or after the pick time [s] (0: the same state the
            plant's part appears in).
        tool: The payload declared without a part (the nodes' ``payload.*``: a tool); the
            declaration while the part is held is the tool and the part together
            (:meth:`Payload.plus`).
    """

    def __init__(self, cycle, lag: float = 0.0, tool: Optional[Payload] = None) -> None:
        if not (np.isfinite(lag) and lag >= 0):
            raise ParameterError('lag', lag, 'a time >= 0 [s]')
        self.cycle = cycle
        self.lag = float(lag)
        self.tool = tool if tool is not None else Payload.zero()
        self._held = False

    def tell(self, t, q, v, effort, observer) -> Optional[Payload]:
        """Return tool plus part (or the tool alone) once the pick (or place) is ``lag``
        old; None between them."""
        held = self.cycle.held(t - self.lag)
        if held == self._held:
            return None
        self._held = held
        return self.tool.plus(self.cycle.part) if held else self.tool


#: Per observer: (state key of its estimate of the observed quantity, label, truth).
OBSERVED_STATE = {
    'gmo': ('p_hat', 'momentum p [N·m·s]', 'p'),
    'fto_momentum': ('z1', 'momentum p [N·m·s]', 'p'),
    'fto_reduced': ('z1', 'velocity q_dot [rad/s]', 'v'),
    'fto_full': ('z1', 'position q [rad]', 'q'),
}


def run_closed_loop(scenario: Scenario, observers: Sequence[str] = (),
                    duration: Optional[float] = None,
                    teller: Optional[PayloadTeller] = None,
                    tell_controller: bool = True) -> RunResult:
    """Run the scenario offline and return its time series.

    Args:
        scenario: The loaded scenario.
        observers: Observer forms to run side by side; the first is the primary (drives
            compensation and collision detection). Default: the configured ``observer``.
        duration: Run length [s]; default the scenario's ``duration``.
        teller: The cell program's payload declarations (:class:`PayloadTeller`; none: the
            ``payload.*`` parameters hold for the whole run).
        tell_controller: The teller's payloads go to the controller's model too (else to the
            observers only).

    Raises:
        ParameterError: On an invalid parameter or a non-positive duration.
    """
    sim_v, ctl_v, obs_v = (scenario.values[k] for k in P.NODES)
    duration = scenario.duration if duration is None else duration
    if not (np.isfinite(duration) and duration > 0):
        raise ParameterError('duration', duration, 'a run length > 0 [s]')
    observers = list(observers) or [obs_v['observer']]
    sim = build_simulator(sim_v, build_plant(sim_v))
    ctrl = build_reactive_controller(ctl_v, build_model(ctl_v))
    obs_model = build_model(obs_v)
    obs = {name: build_observer(obs_v, obs_model.copy(), name) for name in observers}
    primary = observers[0]
    streams = {name: EstimationStream(obs[name], build_detector(obs_v, obs_model.n),
                                      sim_v['rate_hz'], obs_v['max_gap'],
                                      obs_v['effort_scale'], obs_v['effort_offset'])
               for name in observers}
    detector = streams[primary].detector
    dt = sim.dt
    steps = int(round(duration / dt))
    n = sim.model.n
    N = steps + 1
    rows = {k: np.zeros((N, n)) for k in RunResult.SERIES if k != 't'}
    (row_q, row_v, row_q_true, row_v_true, row_q_des, row_tau, row_tau_cmd, row_tau_d,
     row_effort) = (rows[k] for k in RunResult.SERIES[1:])
    t_arr = np.zeros(N)
    hat = {name: np.zeros((N, n)) for name in observers}
    contact = np.zeros(N, dtype=bool)
    collision = np.zeros(N, dtype=bool)
    state_key, state_label, truth_kind = OBSERVED_STATE[primary]
    state_hat = np.zeros((N, n))
    stamp = np.zeros(N)
    received = np.ones(N, dtype=bool)
    mode = np.zeros(N, dtype=np.int8)
    touching = sim.contact is not None
    force = np.zeros((N, 3)) if touching else None
    point = np.zeros((N, 3)) if touching else None
    depth = np.zeros(N) if touching else None

    start = time.perf_counter()
    s = sim.reset(*initial_state(sim_v, n))
    tau_hat = np.zeros(n)
    jitter = sim.timing is not None
    last_stamp = s.stamp
    state = detector.state
    told: List[Tuple[float, Payload]] = []
    for k in range(N):
        # Each observer sees the states of the stream (stamps, drops) through the same rules
        # as fto_observer; the controller (the drive) sees every sample.
        if s.received:
            ns = int(round(s.stamp * 1e9))
            for name in observers:
                streams[name].push(ns, s.q, s.v, s.effort)
            state = detector.state
        step = (s.stamp - last_stamp if jitter else dt) if k else 0.0
        last_stamp = s.stamp
        tau_hat = obs[primary].tau_d_hat
        tau_cmd = ctrl.cycle(s.stamp, s.q, s.v, step, tau_hat, state.collision)
        q_des = ctrl.q_des
        mode[k] = MODES.index(ctrl.state.mode)
        if touching:
            force[k], point[k], depth[k] = (s.contact.force, s.contact.point,
                                            s.contact.penetration)
        t_arr[k] = s.t
        stamp[k] = s.stamp
        received[k] = s.received
        row_q[k], row_v[k], row_q_true[k], row_v_true[k] = s.q, s.v, s.q_true, s.v_true
        row_q_des[k], row_tau[k], row_tau_cmd[k] = q_des, s.tau, tau_cmd
        row_tau_d[k], row_effort[k] = s.tau_d, s.effort
        for name in observers:
            hat[name][k] = obs[name].tau_d_hat
        state_hat[k] = obs[primary].state()[state_key]
        contact[k], collision[k] = state.contact, state.collision
        if teller is not None:
            payload = teller.tell(s.t, s.q, s.v, s.effort, obs[primary])
            if payload is not None:        # from the next state on, as a parameter change
                for name in observers:
                    obs[name].set_payload(payload)
                if tell_controller:
                    ctrl.model.set_payload(payload)
                told.append((float(s.t), payload))
        if k == N - 1:
            break
        s = sim.step(tau_cmd)
    wall = time.perf_counter() - start
    if truth_kind == 'p':
        state_true = np.array([obs_model.momentum(q, v)
                               for q, v in zip(rows['q_true'], rows['v_true'])])
    else:
        state_true = rows['q_true' if truth_kind == 'q' else 'v_true'].copy()
    return RunResult(list(sim.model.joint_names), t_arr, tau_hat=hat, contact=contact,
                     collision=collision, primary=primary, wall_time=wall,
                     state_true=state_true, state_hat=state_hat, state_label=state_label,
                     stamp=stamp, received=received, contact_force=force,
                     contact_point=point, penetration=depth, reaction_mode=mode,
                     reaction_delay=ctrl.state.delay, reactions=ctrl.state.reactions,
                     payloads=told, **rows)
