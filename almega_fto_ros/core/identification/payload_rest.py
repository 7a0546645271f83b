"""The online rest estimate of the payload: a window of recent states and the poses kept.

:class:`RestEstimator` is what ``fto_observer``'s ``~/estimate_payload`` calls (the method is
in :mod:`.payload`: stillness, the pose of a window, the least squares over the poses);
:class:`EstimateAtRest` is the same estimate as a cell program's payload declaration for the
offline closed loop (a ``PayloadTeller`` of :func:`~..closed_loop.run_closed_loop`): at given
times it estimates from the last window and declares the result.

Plain numpy + Pinocchio; no rclpy.
"""

from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ...errors import ParameterError
from ..dynamics.model import RobotModel
from ..dynamics.payload import Payload
from .payload import (bare, declared_parameters, ESTIMATE_WINDOW, fit_static, MAX_CONDITION,
                      PayloadEstimate, PayloadEstimateError, rest_pose, RestPose, STILL_SPEED)


@dataclass
class RestEstimator:
    """The online rest estimate: a window of recent states and the poses kept.

    :meth:`push` each state's (t, q, tau_d_hat) (a fixed ring buffer: no allocation per
    state); :meth:`estimate` takes the last ``window`` seconds as a pose, adds it to the
    poses kept (replacing a kept pose within ``same_pose`` of it, dropping the oldest beyond
    ``max_poses``) and fits them all (:func:`fit_static`).

    Attributes:
        model: The arm without payload (its own copy: its data are used).
        window: payload.estimate_window [s].
        still_speed: payload.still_speed [rad/s].
        max_poses: Poses kept.
        capacity: States the ring buffer holds (longer than a window at the state rate).
        same_pose: Joint distance under which a new pose replaces a kept one [rad].
    """

    model: RobotModel
    window: float = ESTIMATE_WINDOW
    still_speed: float = STILL_SPEED
    max_poses: int = 8
    capacity: int = 16384
    same_pose: float = 0.01
    max_condition: float = MAX_CONDITION
    poses: List[RestPose] = field(default_factory=list)

    def __post_init__(self) -> None:
        """Allocate the ring buffer and validate the settings."""
        for name, param in (('window', 'estimate_window'), ('still_speed', 'still_speed')):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ParameterError(f'payload.{param}', value, 'a number > 0')
        n = self.model.n
        self._t = np.zeros(self.capacity)
        self._q = np.zeros((self.capacity, n))
        self._tau = np.zeros((self.capacity, n))
        self._count = 0
        self._ever = False

    def push(self, t: float, q: np.ndarray, tau_hat: np.ndarray) -> None:
        """Keep one state: its time [s], positions [rad] and the observer's estimate [N·m]."""
        i = self._count % self.capacity
        self._t[i] = t
        self._q[i] = q
        self._tau[i] = tau_hat
        self._count += 1
        self._ever = True

    def clear_window(self) -> None:
        """Forget the states (the observer restarted: its estimate had a transient)."""
        self._count = 0

    def clear(self) -> None:
        """Forget the states and the poses (a new payload)."""
        self.clear_window()
        self.poses.clear()

    def window_states(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (t, q, tau_hat) of the states of the last ``window`` seconds, in order.

        Raises:
            PayloadEstimateError: If the states kept span less than the window.
        """
        count = min(self._count, self.capacity)
        if count == 0 and not self._ever:
            raise PayloadEstimateError('no state received yet (the model is known only once '
                                       'states arrive)')
        order = (np.arange(self._count - count, self._count)) % self.capacity
        t = self._t[order]
        span = t[-1] - t[0] if count else 0.0
        if count == self.capacity and span < 0.99 * self.window:
            raise PayloadEstimateError(f'payload.estimate_window = {self.window:g} s holds more '
                                       f'than the {self.capacity} states kept at this rate')
        if span < 0.99 * self.window:            # a period short of it is fine
            raise PayloadEstimateError(f'{span:.3g} s of states since the observer started or '
                                       'the payload changed: payload.estimate_window = '
                                       f'{self.window:g} s needed')
        take = order[t >= t[-1] - self.window]
        return self._t[take], self._q[take], self._tau[take]

    def measure(self, declared) -> RestPose:
        """Return the pose of the last window (not kept; see :meth:`estimate`).

        Raises:
            PayloadEstimateError: If the window is not full or the arm moves.
        """
        t, q, tau = self.window_states()
        return rest_pose(self.model, t, q, tau, declared, self.still_speed)

    def add(self, pose: RestPose) -> None:
        """Keep a pose (replacing one within ``same_pose``; at most ``max_poses``)."""
        self.poses = [p for p in self.poses
                      if np.max(np.abs(p.q - pose.q)) >= self.same_pose] + [pose]
        del self.poses[:-self.max_poses]

    def estimate(self, declared) -> PayloadEstimate:
        """Measure the current window as a pose, keep it, and fit the poses kept.

        Args:
            declared: The payload pi_0 (10,) the observer's model holds now.

        Raises:
            PayloadEstimateError: If the window is not full or the arm moves (no pose is
                kept), or if the poses do not determine the mass (the pose is kept: a
                further orientation may complete it).
        """
        self.add(self.measure(declared))
        return fit_static(self.model, self.poses, declared, self.max_condition)


class EstimateAtRest:
    """Estimate the payload at rest at given times and declare it (a ``PayloadTeller``).

    Each state the observers see is pushed (its time, q and the primary observer's
    estimate); at the first state at or after each of ``times`` the last ``window`` seconds
    are a pose (:meth:`RestEstimator.estimate`) and the fit is declared from the next state
    on; each estimate is one pose (the poses of earlier times are dropped: between two times
    the part may have been placed or another picked). A refused estimate (moving,
    ill-conditioned) declares nothing; every outcome is kept in ``outcomes`` as (time [s],
    estimate or None, the refusal's text or '').

    Args:
        times: When to estimate [s], increasing.
        window: payload.estimate_window [s].
        still_speed: payload.still_speed [rad/s].
    """

    def __init__(self, times: Sequence[float], window: float = ESTIMATE_WINDOW,
                 still_speed: float = STILL_SPEED) -> None:
        self.times = sorted(float(t) for t in times)
        self.window, self.still_speed = float(window), float(still_speed)
        self.rest: Optional[RestEstimator] = None
        self.outcomes: List[Tuple[float, Optional[PayloadEstimate], str]] = []

    def tell(self, t: float, q, v, effort, observer) -> Optional[Payload]:
        """Push the state; at an estimation time, return the estimated payload (else None)."""
        if self.rest is None:
            self.rest = RestEstimator(bare(observer.model), self.window, self.still_speed)
        self.rest.push(t, q, observer.tau_d_hat)
        if not self.times or t < self.times[0]:
            return None
        self.times.pop(0)
        self.rest.poses.clear()         # each time stands alone: the part may have changed
        try:
            est = self.rest.estimate(declared_parameters(observer.model.payload))
            payload = est.payload()
        except (PayloadEstimateError, ParameterError) as exc:
            self.outcomes.append((t, None, str(exc)))
            return None
        self.outcomes.append((t, est, ''))
        self.rest.clear_window()        # the observer's model changes from the next state
        return payload
