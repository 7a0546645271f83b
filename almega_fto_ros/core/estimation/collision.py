"""Collision detection on the estimated external joint torque tau_d_hat (docs/MATH.md).

Each joint's residual |tau_d_hat_i| [N·m] is compared with two per-joint thresholds, as
industrial arms do: a lower *contact* level and a higher *collision* level. For each level and
joint:

- the level is **entered** when |tau_d_hat_i| > threshold_i on consecutive samples spanning at
  least ``min_duration`` [s]: the time between the first sample of the run and the current one
  is compared, not a sample count, so non-uniform sampling is handled (at a uniform period h
  that takes ceil(min_duration / h) + 1 samples; min_duration = 0 enters on the first one);
- it is **left** only when |tau_d_hat_i| < ``hysteresis_ratio`` x threshold_i, so a signal that
  hovers around the threshold does not toggle the flag.

The collision level is latched until :meth:`CollisionDetector.reset`; the contact level is not.
A new stream of samples (a restarted driver, :meth:`CollisionDetector.new_stream`) restarts
the levels and the time but keeps the latch: only an explicit reset releases it.

Isolation (Haddadin, De Luca, Albu-Schaeffer, "Robot collisions: a survey on detection,
isolation, and identification", IEEE T-RO 33(6), 2017): a contact force on link k can only
produce torque at the joints between the base and that link, i.e. residuals 1..k (1-based).
The highest joint whose residual exceeds its threshold therefore names the most distal link
that can explain the pattern; that is :attr:`CollisionState.isolated_link`. Joint and link
indices in this module are 0-based: ``isolated_link = i`` means the link moved by joint i
(``joint_names[i]``) or a link rigidly attached to it.

Pure numpy: no rclpy. The node converts messages to arrays and calls :meth:`update`.
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ...errors import MessageError, ParameterError
from ..dynamics.model import as_vector

#: Default contact threshold per joint [N·m] (override per robot in the config file).
DEFAULT_CONTACT = 5.0
#: Default collision threshold per joint [N·m] (Franka's defaults are of the 20 N·m class).
DEFAULT_COLLISION = 20.0
#: Tolerance on the min_duration comparison [s], so that 0.003 - 0.001 counts as 0.002.
TIME_EPS = 1e-9


@dataclass
class CollisionState:
    """What the detector reports after a sample.

    Attributes:
        contact: True while at least one joint is at the contact level (not latched).
        collision: True from the first collision-level detection until :meth:`reset`
            (latched).
        contact_joints: 0-based indices of the joints currently at the contact level.
        collision_joints: 0-based indices of the joints that reached the collision level since
            the last reset (latched with the flag).
        isolated_link: 0-based index of the most distal joint exceeding: the highest of
            ``collision_joints`` while a collision is latched, else the highest of
            ``contact_joints``; None when neither level is active.
        first_detection_time: Time the first level (contact or collision) was entered since
            the last reset [s], or None.
        collision_time: Time the collision latch was set [s], or None.
    """

    contact: bool = False
    collision: bool = False
    contact_joints: list = field(default_factory=list)
    collision_joints: list = field(default_factory=list)
    isolated_link: Optional[int] = None
    first_detection_time: Optional[float] = None
    collision_time: Optional[float] = None


class _Level:
    """Per-joint entry/exit state machine of one threshold level (internal).

    Attributes:
        since: Start time of the current run of samples above the threshold, NaN if the last
            sample was not above [s].
        active: Whether each joint is at this level.
    """

    since: np.ndarray
    active: np.ndarray

    def __init__(self, n: int) -> None:
        self.since = np.full(n, np.nan)
        self.active = np.zeros(n, dtype=bool)

    def step(self, t: float, magnitude: np.ndarray, threshold: np.ndarray, ratio: float,
             min_duration: float) -> tuple:
        """Return the new (since, active) after a sample, without modifying self.

        Args:
            t: Sample time [s].
            magnitude: |tau_d_hat| per joint [N·m].
            threshold: Level threshold per joint [N·m].
            ratio: Hysteresis ratio in (0, 1].
            min_duration: Time the signal must stay above the threshold to enter [s].
        """
        above = magnitude > threshold
        since = np.where(above, np.where(np.isnan(self.since), t, self.since), np.nan)
        with np.errstate(invalid='ignore'):
            confirmed = above & (t - since >= min_duration - TIME_EPS)
        released = magnitude < ratio * threshold
        active = (self.active | confirmed) & ~released
        return since, active


class CollisionDetector:
    """Two-level per-joint threshold detector with hysteresis, minimum duration and latch.

    Attributes:
        n: Number of joints.
        contact_threshold: Contact level per joint [N·m].
        collision_threshold: Collision level per joint [N·m], >= contact_threshold.
        hysteresis_ratio: A level is left when |tau_d_hat_i| < ratio x threshold_i; in (0, 1].
        min_duration: Time |tau_d_hat_i| must stay above a threshold to enter the level [s].
        prefix: Parameter-name prefix used in error messages.
    """

    n: int
    contact_threshold: np.ndarray
    collision_threshold: np.ndarray
    hysteresis_ratio: float
    min_duration: float
    prefix: str

    def __init__(self, n: int, contact, collision, hysteresis_ratio: float = 0.8,
                 min_duration: float = 0.002, prefix: str = 'collision') -> None:
        """Build and validate a detector.

        Args:
            n: Number of joints (>= 1).
            contact: Contact threshold, a scalar or one per joint [N·m], > 0.
            collision: Collision threshold, a scalar or one per joint [N·m], >= contact.
            hysteresis_ratio: Exit ratio in (0, 1] (1 means no hysteresis).
            min_duration: Minimum time above a threshold to enter a level [s], >= 0.
            prefix: Parameter-name prefix for error messages (e.g. ``collision``).

        Raises:
            ParameterError: On a non-positive or wrong-length threshold, collision < contact,
                a ratio outside (0, 1] or a negative or non-finite min_duration.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ParameterError('n', n, 'a number of joints >= 1')
        self.n = int(n)
        self.prefix = prefix
        self.contact_threshold, self.collision_threshold, self.hysteresis_ratio, \
            self.min_duration = self.check_thresholds(contact, collision, hysteresis_ratio,
                                                      min_duration)
        self.reset()

    @classmethod
    def from_params(cls, n: int, contact=DEFAULT_CONTACT, collision=DEFAULT_COLLISION,
                    hysteresis_ratio: float = 0.8, min_duration: float = 0.002,
                    prefix: str = 'collision') -> 'CollisionDetector':
        """Build from parameter values, with the package defaults; see :meth:`__init__`.

        Raises:
            ParameterError: On an invalid value (see :meth:`__init__`).
        """
        return cls(n, contact, collision, hysteresis_ratio, min_duration, prefix)

    def check_thresholds(self, contact, collision, hysteresis_ratio, min_duration) -> tuple:
        """Return validated (contact, collision, ratio, min_duration) or raise ParameterError;
        nothing changes (:meth:`set_thresholds` applies them).

        Raises:
            ParameterError: See :meth:`__init__`.
        """
        p = self.prefix
        contact = as_vector(f'{p}.contact_threshold', contact, self.n, positive=True)
        collision = as_vector(f'{p}.collision_threshold', collision, self.n, positive=True)
        if np.any(collision < contact):
            raise ParameterError(f'{p}.collision_threshold', collision.tolist(),
                                 f'every element >= contact_threshold {contact.tolist()}')
        try:
            ratio = float(hysteresis_ratio)
        except (TypeError, ValueError):
            ratio = float('nan')
        if not (0.0 < ratio <= 1.0):
            raise ParameterError(f'{p}.hysteresis_ratio', hysteresis_ratio,
                                 'a number in (0, 1]')
        try:
            duration = float(min_duration)
        except (TypeError, ValueError):
            duration = float('nan')
        if not (np.isfinite(duration) and duration >= 0.0):
            raise ParameterError(f'{p}.min_duration', min_duration, 'a finite time >= 0 [s]')
        return contact, collision, ratio, duration

    def set_thresholds(self, contact=None, collision=None, hysteresis_ratio=None,
                       min_duration=None) -> None:
        """Change thresholds at run time; arguments left as None keep their value.

        The new values are validated together and applied all at once or not at all. Levels
        already active and the latch are kept; the new thresholds apply from the next
        :meth:`update`.

        Raises:
            ParameterError: On an invalid value (see :meth:`__init__`); nothing is changed.
        """
        values = self.check_thresholds(
            self.contact_threshold if contact is None else contact,
            self.collision_threshold if collision is None else collision,
            self.hysteresis_ratio if hysteresis_ratio is None else hysteresis_ratio,
            self.min_duration if min_duration is None else min_duration)
        self.contact_threshold, self.collision_threshold, self.hysteresis_ratio, \
            self.min_duration = values

    def reset(self) -> None:
        """Clear the latch, both levels, the timers and the last sample time."""
        self._contact = _Level(self.n)
        self._collision = _Level(self.n)
        self._latched = np.zeros(self.n, dtype=bool)
        self._last_t: Optional[float] = None
        self._state = CollisionState()
        self._quiet = True  # no level active or running (enables the fast path of update)

    def new_stream(self) -> None:
        """Start a new stream of samples (its times may start earlier): the levels and their
        timers restart, the collision latch and its joints stay as they are."""
        self._contact = _Level(self.n)
        self._collision = _Level(self.n)
        self._last_t = None
        self._quiet = True
        prev = self._state
        joints = np.flatnonzero(self._latched).tolist()
        self._state = CollisionState(False, bool(joints), [], joints,
                                     joints[-1] if joints else None,
                                     prev.first_detection_time, prev.collision_time)

    @property
    def state(self) -> CollisionState:
        """The state after the last :meth:`update` (all clear after construction or reset)."""
        return self._state

    @property
    def last_time(self) -> Optional[float]:
        """The time of the last accepted sample [s]; None after construction, :meth:`reset` or
        :meth:`new_stream`."""
        return self._last_t

    def check_sample(self, t, tau_hat) -> tuple:
        """Return ``(t, tau_hat)`` as a float and a float array, or raise MessageError (the
        checks of :meth:`update`; nothing changes)."""
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise MessageError(f'collision detector: sample time {t!r} is not a number') \
                from None
        if not np.isfinite(t):
            raise MessageError(f'collision detector: non-finite sample time {t}')
        last = self.last_time
        if last is not None and t < last:
            raise MessageError(f'collision detector: sample time {t} s is earlier than the '
                               f'previous one {last} s')
        try:
            tau = np.asarray(tau_hat, dtype=float)
        except (TypeError, ValueError):
            raise MessageError(f'collision detector: tau_hat {tau_hat!r} is not numeric') \
                from None
        if tau.shape != (self.n,):
            raise MessageError(f'collision detector: tau_hat has shape {tau.shape}, expected '
                               f'({self.n},)')
        if not np.all(np.isfinite(tau)):
            raise MessageError(f'collision detector: non-finite tau_hat {tau.tolist()}')

        return t, tau

    def update(self, t: float, tau_hat) -> CollisionState:
        """Process one sample of the estimated external torque.

        Args:
            t: Sample time [s]; must not decrease between calls (until :meth:`reset`).
            tau_hat: Estimated external joint torque tau_d_hat, shape (n,) [N·m].

        Returns:
            The new :class:`CollisionState` (also kept in :attr:`state`).

        Raises:
            MessageError: If ``t`` is non-finite or earlier than the previous sample, or
                ``tau_hat`` has the wrong length or a non-finite value. The detector's state
                is left unchanged.
        """
        t, tau = self.check_sample(t, tau_hat)
        mag = np.abs(tau)
        if self._quiet and (mag <= self.contact_threshold).all():
            # Fast path, exact: no level was active or running and no joint is above either
            # threshold (contact <= collision), so nothing changes but the time.
            self._last_t = t
            return self._state
        c_since, c_active = self._contact.step(t, mag, self.contact_threshold,
                                               self.hysteresis_ratio, self.min_duration)
        k_since, k_active = self._collision.step(t, mag, self.collision_threshold,
                                                 self.hysteresis_ratio, self.min_duration)
        # Commit: nothing above can raise.
        self._contact.since, self._contact.active = c_since, c_active
        self._collision.since, self._collision.active = k_since, k_active
        self._latched |= k_active
        self._last_t = t
        self._quiet = not (c_active.any() or k_active.any()) and bool(
            np.isnan(c_since).all() and np.isnan(k_since).all())

        prev = self._state
        contact = bool(c_active.any())
        collision = bool(self._latched.any())
        contact_joints = np.flatnonzero(c_active).tolist()
        collision_joints = np.flatnonzero(self._latched).tolist()
        if collision:
            isolated = collision_joints[-1]
        elif contact:
            isolated = contact_joints[-1]
        else:
            isolated = None
        first = prev.first_detection_time
        if first is None and (contact or collision):
            first = t
        collision_time = prev.collision_time
        if collision_time is None and collision:
            collision_time = t
        self._state = CollisionState(contact, collision, contact_joints, collision_joints,
                                     isolated, first, collision_time)
        return self._state
