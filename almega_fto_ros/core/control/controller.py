"""Joint-space tracking controller: PD/PID with gravity compensation and optional feedforward.

Control law, per joint (e = q_d - q, e_dot = q_dot_d - q_dot)::

    tau_ctrl = G(q) + Kp e + Kd e_dot + Ki ∫e dt
               [+ M(q) q_ddot_d + C(q, q_dot) q_dot_d]     (feedforward, optional)

or, with ``computed_torque``, tau_ctrl = M(q) (q_ddot_d + Kp e + Kd e_dot + Ki ∫e dt)
+ C(q, q_dot) q_dot + G(q) (gains then in 1/s², 1/s, 1/s³)
    tau      = sat(tau_ctrl - tau_hat_d)                    (compensation, the paper's Fig. 2)

where tau_hat_d is the observer's disturbance estimate (compensation switchable) and sat clips
at the effort limits. The controller is a pure class: ``cycle(t, q, v, dt, tau_d_hat)`` with
no I/O, so it runs the same offline and inside the ROS node.
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ...errors import ParameterError
from .trajectories import FourierTrajectory, RestWindows
from ..dynamics.model import RobotModel, as_vector

REFERENCE_TYPES = ('sin', 'constant', 'fourier')


@dataclass
class Reference:
    """Desired joint trajectory q_d(t) = offset + amplitude * sin(omega t + phase).

    With ``amplitude`` zero it is a constant reference at ``offset``. The paper's Table 1 uses
    q_d = sin t on every joint (amplitude 1 rad, omega 1 rad/s).

    With ``fourier`` set (type 'fourier') it is that finite Fourier series instead, the
    excitation trajectory of :mod:`..excitation` (fundamental ``omega`` [rad/s], mean position
    ``offset``; ``amplitude`` is zero and ``phase`` unused).

    With ``rests`` (``reference.rest_times``) the trajectory pauses in rest windows
    (:class:`~.trajectories.RestWindows`): the arm holds still there, as a cell cycle does at
    a pick or a place.

    Attributes:
        amplitude: Per-joint amplitude [rad].
        omega: Angular frequency [rad/s].
        phase: Phase [rad].
        offset: Per-joint offset [rad].
        fourier: The Fourier-series trajectory, or None for sin/constant.
        rests: Rest windows, or None.
    """

    amplitude: np.ndarray
    omega: float
    phase: float
    offset: np.ndarray
    fourier: Optional[FourierTrajectory] = None
    rests: Optional[RestWindows] = None

    @classmethod
    def from_params(cls, n: int, type: str = 'sin', amplitude=1.0, omega: float = 1.0,
                    phase: float = 0.0, offset=0.0, harmonics: int = 0, fourier_a=(),
                    fourier_b=(), rest_times=(), rest_ramp: float = 0.5) -> 'Reference':
        """Build and validate a reference from parameters (prefix ``reference.``).

        Args:
            n: Number of joints.
            type: 'sin', 'constant' or 'fourier'.
            amplitude: Per-joint amplitude [rad] (sin).
            omega: Angular frequency [rad/s]; for 'fourier' the fundamental omega_f.
            phase: Phase [rad] (sin).
            offset: Per-joint offset [rad]; for 'fourier' the mean position q0.
            harmonics: Harmonics H >= 1 per joint ('fourier' only; else ignored).
            fourier_a: The n*H sine coefficients a_il [rad/s], row-major per joint (joint
                0's H coefficients first) ('fourier' only).
            fourier_b: The n*H cosine coefficients b_il [rad/s], same layout.
            rest_times: Rest windows, start, end pairs [s] (none if empty or all of zero
                length; :class:`~.trajectories.RestWindows`).
            rest_ramp: Slow-down and start-up time of a rest [s].

        Raises:
            ParameterError: On an unknown type or an invalid value (for 'fourier': naming
                ``reference.harmonics``, ``reference.fourier_a``, ``reference.fourier_b``,
                ``reference.omega`` or ``reference.offset``).
        """
        if type not in REFERENCE_TYPES:
            raise ParameterError('reference.type', type, f'one of {list(REFERENCE_TYPES)}')
        rests = RestWindows.from_flat(rest_times, rest_ramp)
        rests = rests if rests.windows else None
        if type == 'fourier':
            traj = FourierTrajectory.from_flat(n, omega, harmonics, fourier_a, fourier_b,
                                               offset, prefix='reference.')
            return cls(np.zeros(n), traj.omega_f, 0.0, traj.q0.copy(), traj, rests)
        amp = as_vector('reference.amplitude', amplitude, n)
        if type == 'constant':
            amp = np.zeros(n)
        if not np.isfinite(omega) or not np.isfinite(phase):
            raise ParameterError('reference.omega', omega, 'finite omega and phase')
        return cls(amp, float(omega), float(phase), as_vector('reference.offset', offset, n),
                   None, rests)

    def __call__(self, t: float):
        """Return (q_d [rad], q_dot_d [rad/s], q_ddot_d [rad/s²]) at time t [s].

        ``t`` may also be an array: a column (N, 1) or a vector (N,) gives (N, n) arrays.
        """
        if self.rests is None:
            return self._unwarped(t)
        scalar = np.ndim(t) == 0
        s, s_dot, s_ddot = self.rests.warp(t)
        q, d1, d2 = self._unwarped(float(s) if scalar else s)
        if not scalar and np.shape(s)[-1:] != (1,):
            s_dot, s_ddot = s_dot[..., None], s_ddot[..., None]
        return q, d1 * s_dot, d2 * s_dot ** 2 + d1 * s_ddot

    def _unwarped(self, t):
        """Return the trajectory at time(s) t without rests (see :meth:`__call__`)."""
        if self.fourier is not None:
            if np.ndim(t) == 0:
                return self.fourier(t)
            t = np.asarray(t, dtype=float)
            shape = (t.shape[:-1] if t.shape[-1] == 1 else t.shape) + (self.fourier.n,)
            return tuple(x.reshape(shape) for x in self.fourier.sample(t.ravel()))
        x = self.omega * t + self.phase
        if isinstance(t, (float, int)):   # one time (a control cycle): math, not numpy's ufunc
            s, c = math.sin(x), math.cos(x)
        else:
            s, c = np.sin(x), np.cos(x)
        return (self.offset + self.amplitude * s, self.amplitude * self.omega * c,
                -self.amplitude * self.omega ** 2 * s)


class TrackingController:
    """PD/PID + gravity compensation (+ feedforward) with disturbance compensation.

    Args:
        model: The controller's model (its own instance).
        reference: The trajectory to track.
        kp: Proportional gains [N·m/rad] (per joint, > 0).
        kd: Derivative gains [N·m·s/rad] (per joint, >= 0).
        ki: Integral gains [N·m/(rad·s)] (per joint, >= 0).
        feedforward: Add M(q) q_ddot_d + C(q, q_dot) q_dot_d.
        compensate: Subtract the observer's estimate, tau = tau_ctrl - tau_hat_d.
        integral_limit: Anti-windup clamp of Ki ∫e per joint [N·m].
        computed_torque: Inertia-weighted gains instead (computed torque): tau = M(q)
            (q_ddot_d + Kp e + Kd e_dot + Ki ∫e) + C(q, q_dot) q_dot + G(q), with kp [1/s²],
            kd [1/s], ki [1/s³]: the joints are decoupled whatever the configuration (arms
            whose joints couple strongly, e.g. the Panda's axes 1 and 3 at q2 = 0).

    Raises:
        ParameterError: On invalid gains.
    """

    def __init__(self, model: RobotModel, reference: Reference, kp, kd, ki=0.0,
                 feedforward: bool = True, compensate: bool = False,
                 integral_limit=None, computed_torque: bool = False) -> None:
        self.model = model
        self.computed_torque = bool(computed_torque)
        self.reference = reference
        self.feedforward = bool(feedforward)
        self.compensate = bool(compensate)
        self.set_gains(kp=kp, kd=kd, ki=ki, integral_limit=integral_limit)
        self.integral = np.zeros(model.n)
        self.q_des = self.reference(0.0)[0]

    def check_gains(self, kp=None, kd=None, ki=None, integral_limit=None) -> tuple:
        """Return ``(kp, kd, ki, integral_limit)`` validated, omitted ones the current values;
        nothing changes (:meth:`set_gains` applies them).

        Raises:
            ParameterError: On a non-positive kp, negative kd/ki or a wrong length.
        """
        n = self.model.n
        kp = as_vector('kp', kp, n, positive=True) if kp is not None else self.kp
        kd = as_vector('kd', kd, n, nonnegative=True) if kd is not None else self.kd
        ki = as_vector('ki', ki, n, nonnegative=True) if ki is not None else self.ki
        lim = (as_vector('integral_limit', integral_limit, n, positive=True)
               if integral_limit is not None else getattr(self, 'integral_limit',
                                                          self.model.effort_limit.copy()))
        return kp, kd, ki, lim

    def set_gains(self, kp=None, kd=None, ki=None, integral_limit=None) -> None:
        """Set (and validate, :meth:`check_gains`) any of the gains; omitted ones are kept.

        Raises:
            ParameterError: On a non-positive kp, negative kd/ki or a wrong length.
        """
        self.kp, self.kd, self.ki, self.integral_limit = self.check_gains(kp, kd, ki,
                                                                          integral_limit)
        self._integrating = bool(np.any(self.ki > 0))

    def reset(self) -> None:
        """Clear the integral state."""
        self.integral = np.zeros(self.model.n)

    def cycle(self, t: float, q: np.ndarray, v: np.ndarray, dt: float,
              tau_d_hat: Optional[np.ndarray] = None) -> np.ndarray:
        """Return the torque command [N·m] for the measured state at time t.

        Args:
            t: Time of the measurement [s].
            q: Measured joint positions [rad].
            v: Measured joint velocities [rad/s].
            dt: Time since the previous cycle [s] (integral term); 0 on the first cycle.
            tau_d_hat: The observer's disturbance estimate [N·m]; used when ``compensate``.

        Returns:
            The saturated torque command, shape (n,); the reference position used is kept in
            :attr:`q_des` [rad].
        """
        q_d, v_d, a_d = self.reference(t)
        self.q_des = q_d
        e = q_d - q
        if self._integrating:
            self.integral = np.clip(self.integral + self.ki * e * dt, -self.integral_limit,
                                    self.integral_limit)
        if self.computed_torque:
            terms = self.model.sample_terms(q, v, friction=False)
            a = a_d + self.kp * e + self.kd * (v_d - v) + self.integral
            tau = terms.M @ a + terms.C @ v + terms.G
        else:
            if self.feedforward:
                terms = self.model.sample_terms(q, v, friction=False)
                tau = terms.G + terms.M @ a_d + terms.C @ v_d
            else:
                tau = self.model.gravity(q)
            tau = tau + self.kp * e + self.kd * (v_d - v) + self.integral
        if self.compensate and tau_d_hat is not None:
            tau = tau - tau_d_hat
        lim = self.model.effort_limit
        return np.clip(tau, -lim, lim)
