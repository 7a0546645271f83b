"""Trajectories the controller tracks: finite Fourier series (Swevers et al. 1997).

After Swevers, Ganseman, Tükel, De Schutter and Van Brussel, "Optimal robot excitation and
identification", IEEE Trans. Robotics and Automation 13(5), 1997. Per joint i, with the
fundamental pulsation omega_f [rad/s] and H harmonics::

    q_i(t)      = q_i0 + sum_l a_il/(omega_f l) sin(omega_f l t) - b_il/(omega_f l) cos(...)
    q_dot_i(t)  =        sum_l a_il cos(omega_f l t) + b_il sin(omega_f l t)
    q_ddot_i(t) =        sum_l omega_f l (b_il cos(omega_f l t) - a_il sin(omega_f l t))


The trajectory is periodic (period 2 pi / omega_f) and its mean position is q_i0. The
identification chooses its coefficients (:mod:`...identification.excitation`); the controller
evaluates it at the control rate (no scipy here).
"""

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Tuple

import numpy as np

from ...errors import ParameterError
from ..validation import as_vector, integer_at_least


class TrajectoryPeaks(NamedTuple):
    """Extreme values of a trajectory over one period, per joint.

    Attributes:
        q_min: Lowest position [rad].
        q_max: Highest position [rad].
        amplitude: Largest |q - q0| [rad].
        qd: Largest |q_dot| [rad/s].
        qdd: Largest |q_ddot| [rad/s²].
    """

    q_min: np.ndarray
    q_max: np.ndarray
    amplitude: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


@dataclass(eq=False)
class FourierTrajectory:
    """A finite-Fourier-series joint trajectory (module docstring).

    The arrays are copied and made read-only on construction, because :meth:`__call__` uses
    coefficient matrices precomputed from them.

    Attributes:
        omega_f: Fundamental pulsation omega_f > 0 [rad/s] (period 2 pi / omega_f).
        a: Sine coefficients a_il of the velocity, shape (n, H) [rad/s].
        b: Cosine coefficients b_il of the velocity, shape (n, H) [rad/s].
        q0: Position offset (the mean position) per joint, shape (n,) [rad].
        info: What produced it (:func:`optimize_excitation` fills condition numbers, times,
            limits); not part of the trajectory.
    """

    omega_f: float
    a: np.ndarray
    b: np.ndarray
    q0: np.ndarray
    info: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        """Validate and precompute the (3n, 2H) map from [sin; cos] to [q; q_dot; q_ddot].

        Raises:
            ParameterError: On omega_f <= 0, shapes that disagree or non-finite values.
        """
        try:
            omega_f = float(self.omega_f)
        except (TypeError, ValueError):
            raise ParameterError('omega_f', self.omega_f, 'a pulsation > 0 [rad/s]') from None
        if not (math.isfinite(omega_f) and omega_f > 0):
            raise ParameterError('omega_f', self.omega_f, 'a pulsation > 0 [rad/s]')
        a = coefficient_matrix('a', self.a)
        b = coefficient_matrix('b', self.b)
        if a.shape != b.shape:
            raise ParameterError('b', self.b, f'the shape of a, {a.shape}')
        n, H = a.shape
        q0 = as_vector('q0', self.q0, n)
        for arr in (a, b, q0):
            arr.setflags(write=False)
        self.omega_f, self.a, self.b, self.q0 = omega_f, a, b, q0
        self._wl = omega_f * np.arange(1, H + 1)
        wl = self._wl
        self._map = np.block([[a / wl, -b / wl], [b, a], [-a * wl, b * wl]])
        self._n = n

    @property
    def n(self) -> int:
        """Number of joints."""
        return self._n

    @property
    def harmonics(self) -> int:
        """Number of harmonics H."""
        return self.a.shape[1]

    @property
    def period(self) -> float:
        """Period 2 pi / omega_f [s]."""
        return 2.0 * math.pi / self.omega_f

    def __call__(self, t: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (q [rad], q_dot [rad/s], q_ddot [rad/s²]) at time t [s], each shape (n,).

        One sin, one cos and one small matrix-vector product: cheap enough for 1 kHz.
        """
        x = self._wl * t
        y = self._map @ np.concatenate((np.sin(x), np.cos(x)))
        n = self._n
        return self.q0 + y[:n], y[n:2 * n], y[2 * n:]

    def sample(self, t) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (q, q_dot, q_ddot) at the times ``t`` [s], each shape (len(t), n)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        x = np.outer(t, self._wl)
        y = np.hstack((np.sin(x), np.cos(x))) @ self._map.T
        n = self._n
        return self.q0 + y[:, :n], y[:, n:2 * n], y[:, 2 * n:]

    def times(self, samples: int) -> np.ndarray:
        """Return ``samples`` equally spaced times over one period, [0, T) [s]."""
        return np.arange(samples) * (self.period / samples)

    def peaks(self, samples: int = 2000) -> TrajectoryPeaks:
        """Return the extreme values over one period, sampled at ``samples`` points."""
        q, qd, qdd = self.sample(self.times(samples))
        return TrajectoryPeaks(q.min(axis=0), q.max(axis=0), np.abs(q - self.q0).max(axis=0),
                               np.abs(qd).max(axis=0), np.abs(qdd).max(axis=0))

    def reference_params(self) -> dict:
        """Return the ``reference.*`` controller parameters of this trajectory (plain lists).

        Keys without the prefix: type, omega, offset, harmonics, fourier_a, fourier_b; the
        coefficients flattened joint by joint (joint 0's H coefficients first).
        """
        return {'type': 'fourier', 'omega': float(self.omega_f),
                'offset': [float(x) for x in self.q0], 'harmonics': int(self.harmonics),
                'fourier_a': [float(x) for x in self.a.ravel()],
                'fourier_b': [float(x) for x in self.b.ravel()]}

    @classmethod
    def from_flat(cls, n: int, omega_f: float, harmonics: int, fourier_a, fourier_b, q0,
                  prefix: str = 'reference.') -> 'FourierTrajectory':
        """Build from flat coefficient lists of n*H numbers, row-major per joint.

        Args:
            n: Number of joints.
            omega_f: Fundamental pulsation [rad/s].
            harmonics: H >= 1.
            fourier_a: The n*H sine coefficients [rad/s], joint 0's first.
            fourier_b: The n*H cosine coefficients [rad/s].
            q0: Offset per joint [rad] (a number applies to every joint).
            prefix: Parameter-name prefix for the error messages.

        Raises:
            ParameterError: Naming ``<prefix>harmonics``, ``<prefix>fourier_a``,
                ``<prefix>fourier_b``, ``<prefix>omega`` or ``<prefix>offset``.
        """
        H = integer_at_least(f'{prefix}harmonics', harmonics, 1, 'an integer H >= 1')
        coeffs = []
        for key, value in (('fourier_a', fourier_a), ('fourier_b', fourier_b)):
            try:
                arr = np.array(value, dtype=float)
            except (TypeError, ValueError):
                arr = None
            if arr is None or arr.shape != (n * H,):
                raise ParameterError(f'{prefix}{key}', value,
                                     f'a list of n*H = {n}*{H} = {n * H} numbers, joint by '
                                     'joint')
            if not np.all(np.isfinite(arr)):
                raise ParameterError(f'{prefix}{key}', value, 'finite numbers [rad/s]')
            coeffs.append(arr.reshape(n, H))
        try:
            w = float(omega_f)
        except (TypeError, ValueError):
            w = float('nan')
        if not (math.isfinite(w) and w > 0):
            raise ParameterError(f'{prefix}omega', omega_f,
                                 'the fundamental pulsation omega_f > 0 [rad/s]')
        return cls(w, coeffs[0], coeffs[1], as_vector(f'{prefix}offset', q0, n))


def coefficient_matrix(name: str, value) -> np.ndarray:
    """Return ``value`` as a new finite float array of shape (n, H), n, H >= 1."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, value, 'an array of shape (n, H)') from None
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ParameterError(name, value, 'an array of shape (n, H), n, H >= 1')
    if not np.all(np.isfinite(arr)):
        raise ParameterError(name, value, 'finite numbers [rad/s]')
    return arr


@dataclass(frozen=True)
class RestWindows:
    """Rest phases of a trajectory: its time slowed smoothly to a stop and started again.

    The trajectory is evaluated at a warped time s(t) whose rate ds/dt is 1 outside the
    windows, 0 inside each rest window [a, b] (the arm holds still where it was), and passes
    between the two over ``ramp`` seconds before a and after b along a half cosine
    (``ds/dt = (1 + cos(pi u / ramp)) / 2`` going down), so that the desired velocity and
    acceleration stay continuous. With q_d(t) = f(s(t)) the chain rule gives
    ``q_dot_d = f'(s) s_dot`` and ``q_ddot_d = f''(s) s_dot^2 + f'(s) s_ddot``.

    Attributes:
        windows: ((a, b), ...) rest windows [s], increasing, each b > a, at least 2 ramp apart.
        ramp: Length of the slow-down and of the start-up [s], > 0.
    """

    windows: Tuple[Tuple[float, float], ...]
    ramp: float = 0.5

    @classmethod
    def from_flat(cls, times, ramp: float, prefix: str = 'reference.') -> 'RestWindows':
        """Return the windows of ``[a1, b1, a2, b2, ...]`` [s]; pairs with b == a are none.

        Raises:
            ParameterError: Naming ``<prefix>rest_times`` (odd count, not finite, b < a,
                windows closer than 2 ramp) or ``<prefix>rest_ramp`` (not > 0).
        """
        name = f'{prefix}rest_times'
        try:
            flat = np.array(times, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ParameterError(name, times, 'start, end pairs [s]') from None
        if flat.size % 2 or not np.all(np.isfinite(flat)):
            raise ParameterError(name, times, 'an even count of finite times: start, end '
                                 'pairs [s]')
        if not (np.isfinite(ramp) and ramp > 0):
            raise ParameterError(f'{prefix}rest_ramp', ramp, 'a ramp length > 0 [s]')
        pairs = [(float(a), float(b)) for a, b in flat.reshape(-1, 2) if b != a]
        for k, (a, b) in enumerate(pairs):
            if b < a or (k and a - pairs[k - 1][1] < 2.0 * ramp):
                raise ParameterError(name, times, f'start, end pairs [s], each end > start, '
                                     f'the windows at least 2 rest_ramp = {2 * ramp:g} s '
                                     'apart')
        return cls(tuple(pairs), float(ramp))

    def warp(self, t):
        """Return (s, s_dot, s_ddot) at time(s) t [s] (arrays of t's shape)."""
        t = np.asarray(t, dtype=float)
        r = self.ramp
        lost = np.zeros(t.shape)
        rate = np.zeros(t.shape)     # d lost / dt
        curv = np.zeros(t.shape)     # d^2 lost / dt^2
        w = math.pi / r
        for a, b in self.windows:
            down = (t > a - r) & (t <= a)
            u = t - (a - r)
            lost = lost + np.where(down, 0.5 * u - 0.5 / w * np.sin(w * u), 0.0)
            rate = rate + np.where(down, 0.5 * (1.0 - np.cos(w * u)), 0.0)
            curv = curv + np.where(down, 0.5 * w * np.sin(w * u), 0.0)
            rest = (t > a) & (t <= b)
            lost = lost + np.where(rest, 0.5 * r + (t - a), 0.0)
            rate = rate + np.where(rest, 1.0, 0.0)
            up = (t > b) & (t <= b + r)
            u = t - b
            lost = lost + np.where(up, 0.5 * r + (b - a) + 0.5 * u + 0.5 / w * np.sin(w * u),
                                   0.0)
            rate = rate + np.where(up, 0.5 * (1.0 + np.cos(w * u)), 0.0)
            curv = curv + np.where(up, -0.5 * w * np.sin(w * u), 0.0)
            lost = lost + np.where(t > b + r, r + (b - a), 0.0)
        return t - lost, 1.0 - rate, -curv

    def at_rest(self, t: float) -> bool:
        """Whether t [s] is inside a rest window (the desired motion is still)."""
        return any(a <= t <= b for a, b in self.windows)
