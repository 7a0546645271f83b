"""Collision reaction: what the controller does once the observer flags a collision.

Reaction is the last phase of collision handling (Haddadin, De Luca, Albu-Schaeffer, "Robot
collisions: a survey on detection, isolation, and identification", IEEE T-RO 33(6), 2017).
:class:`ReactiveController` wraps the tracking controller; on the rising edge of the collision
flag it switches from the tracking law to the strategy's law (q, q_dot measured, tau_hat_ext
the observer's estimate of the external torque, G and tau_f the controller's model):

- ``none``: keep tracking (the baseline);
- ``stop``: brake to a hold of the position at the flag, tau = G(q) + Kp (q_stop - q) - Kd q_dot;
- ``float``: gravity and friction compensation only, tau = G(q) + tau_f(q_dot) - D q_dot: the
  arm yields to the contact force (D, ``damping``, small: it only keeps a light wrist from
  drifting into its stops on the noise of the measured velocity);
- ``reflex``: retract along the estimated external torque for ``reflex_duration`` [s],
  tau = G(q) + tau_f(q_dot) + K_R tau_hat_ext - D q_dot, then hold the position reached, as
  ``stop`` does.

Latched (default): the reaction lasts until :meth:`ReactiveController.reset` (the node's
``~/reset``). Unlatched: tracking resumes once the flag has been clear for ``resume_delay``
[s]; a new reaction needs a new rising edge, so an obstacle still on the path is met again at
the earliest ``resume_delay`` after the flag cleared, and the arm reacts to it again.

The flag-to-reaction time is the time from the state whose flag started the reaction to the
state whose command is the first of the reaction: zero when the controller reads the flag of
the state it answers (offline, lockstep), a period or two in real time.

Pure numpy: no I/O; the node converts messages and calls :meth:`ReactiveController.cycle`.
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ...errors import ParameterError
from .controller import TrackingController
from ..dynamics.model import as_vector

STRATEGIES = ('none', 'stop', 'float', 'reflex')
#: Reaction states: tracking, the strategy's active phase, the hold after stop or reflex.
MODES = ('tracking', 'stopping', 'floating', 'retracting', 'holding')


@dataclass
class ReactionConfig:
    """Parameters of the reaction (schema names ``reaction.*``).

    Attributes:
        strategy: One of :data:`STRATEGIES`.
        latched: Stay in the reaction until reset.
        resume_delay: Unlatched: time the flag must stay clear before tracking resumes [s].
        reflex_gain: K_R per joint [-], shape (n,).
        damping: D per joint, float and reflex [N·m·s/rad], shape (n,).
        reflex_duration: Length of the reflex [s].
    """

    strategy: str = 'none'
    latched: bool = True
    resume_delay: float = 0.5
    reflex_gain: Optional[np.ndarray] = None
    damping: Optional[np.ndarray] = None
    reflex_duration: float = 0.2

    @classmethod
    def from_params(cls, values: dict, n: int) -> 'ReactionConfig':
        """Build and validate the configuration from ``effort_controller`` parameters.

        Raises:
            ParameterError: Naming the parameter, on an unknown strategy, a negative gain or
                damping, a wrong length or a non-positive time.
        """
        strategy = values['reaction.strategy']
        if strategy not in STRATEGIES:
            raise ParameterError('reaction.strategy', strategy, f'one of {list(STRATEGIES)}')
        for name in ('reaction.resume_delay', 'reaction.reflex_duration'):
            x = values[name]
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not (
                    math.isfinite(x) and x > 0):
                raise ParameterError(name, x, 'a time > 0 [s]')
        return cls(strategy, bool(values['reaction.latched']),
                   float(values['reaction.resume_delay']),
                   as_vector('reaction.reflex_gain', values['reaction.reflex_gain'], n,
                             nonnegative=True),
                   as_vector('reaction.damping', values['reaction.damping'], n,
                             nonnegative=True),
                   float(values['reaction.reflex_duration']))


@dataclass
class ReactionState:
    """What the controller reports about its reaction.

    Attributes:
        mode: One of :data:`MODES`.
        flag: The collision flag of the last state [-].
        flag_time: Stamp of the state that raised the flag last [s] (NaN: never).
        reaction_time: Stamp of the state answered by the reaction's first command [s] (NaN).
        reactions: Reactions since the start.
    """

    mode: str = 'tracking'
    flag: bool = False
    flag_time: float = math.nan
    reaction_time: float = math.nan
    reactions: int = 0

    @property
    def delay(self) -> float:
        """Return the flag-to-reaction time of the last reaction [s] (NaN: none)."""
        return self.reaction_time - self.flag_time


class ReactiveController:
    """The tracking controller with a collision reaction (see the module docstring).

    Args:
        tracking: The tracking controller (its model, gains and reference).
        config: The reaction's parameters.
    """

    def __init__(self, tracking: TrackingController, config: ReactionConfig) -> None:
        self.tracking = tracking
        self.model = tracking.model
        n = self.model.n
        self.config = config
        if config.reflex_gain is None:
            config.reflex_gain = np.ones(n)
        if config.damping is None:
            config.damping = np.zeros(n)
        self.state = ReactionState()
        self.q_hold = np.zeros(n)
        self._since = math.nan      # start of the current reaction phase [s]
        self._clear_since = math.nan
        self._pending_flag = math.nan  # flag time of a rising edge not yet answered
        self.engaged = False

    @property
    def q_des(self) -> np.ndarray:
        """Return the position the last command aimed at [rad] (the hold while holding)."""
        if self.state.mode in ('stopping', 'holding'):
            return self.q_hold
        return self.tracking.q_des

    @property
    def reacting(self) -> bool:
        """Return whether the controller is in a reaction (not tracking)."""
        return self.state.mode != 'tracking'

    def reset(self) -> None:
        """Leave the reaction: track again from the next cycle (the node's ``~/reset``)."""
        self.state.mode = 'tracking'
        self.engaged = False
        self._pending_flag = math.nan
        self._since = self._clear_since = math.nan
        self.tracking.reset()

    def flag(self, t_flag: float, collision: bool) -> bool:
        """Take the collision flag of the state stamped ``t_flag`` [s].

        The node calls this when the flag arrives (it may come after the state it belongs to);
        :meth:`cycle` calls it with the flag of the state it answers.

        Returns:
            True on a new collision: a rising edge while not engaged (engaged from a rising
            edge until :meth:`reset`, or, unlatched, until tracking resumes), whatever the
            strategy: the node's real-arm action (a service call) fires on it, once per
            collision.
        """
        rising = bool(collision) and not self.state.flag
        self.state.flag = bool(collision)
        if collision:
            self._clear_since = math.nan
        elif math.isnan(self._clear_since):
            self._clear_since = float(t_flag)
        if not rising or self.engaged:
            return False
        self.engaged = True
        self.state.flag_time = float(t_flag)
        if self.config.strategy != 'none':
            self._pending_flag = float(t_flag)
        return True

    def cycle(self, t: float, q: np.ndarray, v: np.ndarray, dt: float,
              tau_hat: Optional[np.ndarray] = None,
              collision: Optional[bool] = None) -> np.ndarray:
        """Return the torque command [N·m] for the state at ``t`` [s].

        Args:
            t: Stamp of the state [s].
            q: Measured positions [rad].
            v: Measured velocities [rad/s].
            dt: Time since the previous cycle [s].
            tau_hat: The observer's external-torque estimate [N·m] (compensation, reflex).
            collision: The collision flag of this state (None: the last one given to
                :meth:`flag`).
        """
        if collision is not None:
            self.flag(t, collision)
        st, cfg = self.state, self.config
        if not math.isnan(self._pending_flag):
            self._start(t, q)
        elif (self.engaged and not cfg.latched and not st.flag
              and t - self._clear_since >= cfg.resume_delay - 1e-9):
            self.reset()
        if st.mode == 'tracking':
            return self.tracking.cycle(t, q, v, dt, tau_hat)
        if st.mode == 'retracting' and t - self._since >= cfg.reflex_duration - 1e-9:
            st.mode = 'holding'
            self.q_hold = np.array(q, dtype=float)
        terms = self.model.sample_terms(q, v)
        if st.mode in ('stopping', 'holding'):
            tau = terms.G + self.tracking.kp * (self.q_hold - q) - self.tracking.kd * v
        else:
            tau = terms.G + terms.tau_f - cfg.damping * v
            if st.mode == 'retracting':
                est = np.zeros(self.model.n) if tau_hat is None else tau_hat
                tau = tau + cfg.reflex_gain * est
        lim = self.model.effort_limit
        return np.clip(tau, -lim, lim)

    def _start(self, t: float, q: np.ndarray) -> None:
        st = self.state
        st.mode = {'stop': 'stopping', 'float': 'floating', 'reflex': 'retracting'}[
            self.config.strategy]
        st.reaction_time = float(t)
        st.flag_time = self._pending_flag
        st.reactions += 1
        self._pending_flag = math.nan
        self._since = float(t)
        self.q_hold = np.array(q, dtype=float)
