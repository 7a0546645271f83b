"""Joint friction models shared by the plant (simulator) and the observers' nominal model.

The paper's eq. (2) is Coulomb + viscous friction, ``tau_f = F_c sgn(q_dot) + F_v q_dot``.
Real joints (harmonic drives, RV reducers) show more: a static (breakaway) torque above the
Coulomb level at low speed (Stribeck effect) and an asymmetric, offset characteristic. Three
models, selected by ``friction.model``; ``friction.viscous`` (F_v) and ``friction.offset``
(a constant torque, e.g. an unmodelled spring or a torque-sensor offset) add to each:

- ``coulomb_viscous`` (eq. (2), sgn smoothed)::

      tau_f = F_c tanh(q_dot / eps) + F_v q_dot + offset

- ``stribeck`` (Armstrong-Hélouvry, Dupont, Canudas de Wit, Automatica 30(7), 1994)::

      tau_f = (F_c + (F_s - F_c) exp(-(q_dot / v_s)^2)) tanh(q_dot / eps) + F_v q_dot + offset

- ``sigmoid`` (Gaz, Cognetti, Oliva, Robuffo Giordano, De Luca, IEEE RA-L 4(4) 2019, the
  identified model of the Franka Emika Panda, eq. (5) there)::

      tau_f = phi1 / (1 + exp(-phi2 (q_dot + phi3))) - phi1 / (1 + exp(-phi2 phi3))
              + F_v q_dot + offset

  (phi1 [N·m] the level, phi2 [s/rad] the steepness, phi3 [rad/s] the shift; the second term
  makes tau_f(0) = offset).

The tanh replaces sgn so that a fixed-step integrator does not chatter at q_dot = 0 (docs/MATH.md);
as ``eps -> 0`` it is the sign function.

Over a sample interval the momentum observers need the integral of tau_f, not its values at
the two samples: :meth:`Friction.interval_mean` is the mean of tau_f along the straight
velocity path from q_dot_{k-1} to q_dot_k, in closed form (the mean of ``tanh(v / eps)`` over
``[v0, v1]`` is ``eps (ln cosh(v1 / eps) - ln cosh(v0 / eps)) / (v1 - v0)``, that of the
logistic function a difference of softplus values; the Stribeck bump by composite
Gauss-Legendre quadrature). Where the velocity crosses zero within
one interval faster than ``eps`` per sample (a reversal after a late command, a hard stop),
the trapezoid of the two end values misses most of the Coulomb swing ``2 F_c``; the mean
does not (test_reversal.py checks the difference on such a reversal).
"""

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ...errors import ParameterError
from ..validation import as_vector

FRICTION_MODELS = ('coulomb_viscous', 'stribeck', 'sigmoid')
#: Steps of the scaled velocity (v / eps, or phi2 v for the sigmoid) shorter than this are
#: averaged by the midpoint rule with its second-order correction (error ~1e-14 there), longer
#: ones by the closed form (whose difference of antiderivatives would lose digits below it).
SHORT_STEP = 1e-3
#: Stribeck mean: the factor exp(-(q_dot / v_s)^2) tanh(q_dot / eps) is integrated by
#: 4-point Gauss-Legendre on pieces of at most half the smaller of eps and v_s, over the part
#: of the path where it is not negligible (|q_dot| < 6 v_s), with at most this many pieces.
STRIBECK_REACH = 6.0
STRIBECK_MAX_PIECES = 128
GAUSS_X, GAUSS_W = np.polynomial.legendre.leggauss(4)


def _log_cosh(x: np.ndarray) -> np.ndarray:
    """Return ln cosh(x), without overflow for large |x|."""
    a = np.abs(x)
    return a + np.log1p(np.exp(-2.0 * a)) - np.log(2.0)


def _softplus(x: np.ndarray) -> np.ndarray:
    """Return ln(1 + exp(x)), without overflow for large x."""
    return np.maximum(x, 0.0) + np.log1p(np.exp(-np.abs(x)))


def _tanh_curvature(x: np.ndarray) -> np.ndarray:
    """Return d²/dx² tanh(x)."""
    t = np.tanh(x)
    return -2.0 * t * (1.0 - t * t)


def _logistic(x: np.ndarray) -> np.ndarray:
    """Return 1 / (1 + exp(-x))."""
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def _logistic_curvature(x: np.ndarray) -> np.ndarray:
    """Return d²/dx² of the logistic function."""
    s = _logistic(x)
    return s * (1.0 - s) * (1.0 - 2.0 * s)


def _mean_of(f, antiderivative, curvature, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Return the mean of ``f`` over [x0, x1] (elementwise): the difference of its
    antiderivative over the length, or for a short step ``f(m) + f''(m) d² / 24``."""
    d = x1 - x0
    mid = 0.5 * (x0 + x1)
    short = np.abs(d) < SHORT_STEP
    if short.all():
        return f(mid) + curvature(mid) * d * d / 24.0
    mean = (antiderivative(x1) - antiderivative(x0)) / np.where(short, 1.0, d)
    return np.where(short, f(mid) + curvature(mid) * d * d / 24.0, mean)


def _vector(name: str, value, n: int, nonnegative: bool = False) -> np.ndarray:
    return as_vector(name, value, n, nonnegative=nonnegative)


#: Up to this many joints the tanh mean is computed joint by joint with ``math`` (the numpy
#: expression pays a fixed cost per operation whatever the length; docs/BENCHMARKS.md).
_SCALAR_MAX = 16
_LN2 = math.log(2.0)


def _tanh_mean_scalar(a: float, b: float) -> float:
    """Mean of tanh over [a, b]: the formulas of :func:`_mean_of` for one joint."""
    d = b - a
    if abs(d) < SHORT_STEP:
        t = math.tanh(0.5 * (a + b))
        return t + -2.0 * t * (1.0 - t * t) * d * d / 24.0
    fa, fb = abs(a), abs(b)
    return ((fb + math.log1p(math.exp(-2.0 * fb)) - _LN2)
            - (fa + math.log1p(math.exp(-2.0 * fa)) - _LN2)) / d


def _tanh_mean(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Mean of tanh over [x0, x1] (elementwise)."""
    if x0.ndim == 1 and x0.size <= _SCALAR_MAX:
        return np.array([_tanh_mean_scalar(a, b) for a, b in zip(x0.tolist(), x1.tolist())])
    return _mean_of(np.tanh, _log_cosh, _tanh_curvature, x0, x1)


@dataclass
class Friction:
    """Joint friction per joint; see the module docstring for the three models.

    Attributes:
        coulomb: F_c, Coulomb level per joint [N·m] (coulomb_viscous, stribeck).
        viscous: F_v, viscous coefficient per joint [N·m·s/rad] (every model).
        epsilon: Velocity scale of the smooth sign [rad/s].
        model: One of :data:`FRICTION_MODELS`.
        static: F_s, static (breakaway) level per joint [N·m] (stribeck).
        stribeck_velocity: v_s, Stribeck velocity per joint [rad/s] (stribeck), > 0.
        phi1: Sigmoid level per joint [N·m] (sigmoid).
        phi2: Sigmoid steepness per joint [s/rad] (sigmoid), > 0.
        phi3: Sigmoid shift per joint [rad/s] (sigmoid).
        offset: Constant torque per joint [N·m] (every model).
    """

    coulomb: np.ndarray
    viscous: np.ndarray
    epsilon: float = 0.01
    model: str = 'coulomb_viscous'
    static: Optional[np.ndarray] = None
    stribeck_velocity: Optional[np.ndarray] = None
    phi1: Optional[np.ndarray] = None
    phi2: Optional[np.ndarray] = None
    phi3: Optional[np.ndarray] = None
    offset: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        """Fill the unused coefficients (zeros; v_s = 0.1 rad/s, phi2 = 1 s/rad)."""
        if self.model not in FRICTION_MODELS:
            raise ParameterError('friction.model', self.model, f'one of {list(FRICTION_MODELS)}')
        n = len(self.coulomb)
        self.coulomb = np.asarray(self.coulomb, dtype=float)
        self.viscous = np.asarray(self.viscous, dtype=float)
        for name, default in (('static', 0.0), ('stribeck_velocity', 0.1), ('phi1', 0.0),
                              ('phi2', 1.0), ('phi3', 0.0), ('offset', 0.0)):
            value = getattr(self, name)
            setattr(self, name, np.full(n, default) if value is None
                    else np.asarray(value, dtype=float).copy())
        # Constant of the sigmoid model: its value at q_dot = 0 (so that tau_f(0) = offset).
        self._sigmoid0 = self.phi1 / (1.0 + np.exp(-self.phi2 * self.phi3))
        self._has_offset = bool(np.any(self.offset != 0.0))

    @property
    def sigmoid_at_zero(self) -> np.ndarray:
        """The sigmoid term at q_dot = 0, ``phi1 / (1 + exp(-phi2 phi3))`` [N·m] per joint: the
        sigmoid model subtracts it so that tau_f(0) = offset (a copy)."""
        return self._sigmoid0.copy()

    @property
    def has_offset(self) -> bool:
        """Whether any joint has a non-zero constant torque ``offset``."""
        return self._has_offset

    @classmethod
    def zero(cls, n: int) -> 'Friction':
        """Return a friction model with no friction on ``n`` joints."""
        return cls(np.zeros(n), np.zeros(n))

    @classmethod
    def from_params(cls, n: int, coulomb=0.0, viscous=0.0, epsilon: float = 0.01,
                    model: str = 'coulomb_viscous', static=0.0, stribeck_velocity=0.1,
                    phi1=0.0, phi2=1.0, phi3=0.0, offset=0.0,
                    prefix: str = 'friction') -> 'Friction':
        """Build and validate from parameter values (scalars broadcast to ``n`` joints).

        Raises:
            ParameterError: Naming the parameter, on an unknown model, a negative level or
                coefficient, a non-positive epsilon, v_s or phi2, or a wrong length.
        """
        if model not in FRICTION_MODELS:
            raise ParameterError(f'{prefix}.model', model, f'one of {list(FRICTION_MODELS)}')
        if not (np.isfinite(epsilon) and epsilon > 0):
            raise ParameterError(f'{prefix}.epsilon', epsilon, 'a velocity scale > 0 [rad/s]')
        vs = _vector(f'{prefix}.stribeck_velocity', stribeck_velocity, n)
        if not np.all(vs > 0):
            raise ParameterError(f'{prefix}.stribeck_velocity', stribeck_velocity,
                                 'every element > 0 [rad/s]')
        p2 = _vector(f'{prefix}.phi2', phi2, n)
        if not np.all(p2 > 0):
            raise ParameterError(f'{prefix}.phi2', phi2, 'every element > 0 [s/rad]')
        return cls(_vector(f'{prefix}.coulomb', coulomb, n, nonnegative=True),
                   _vector(f'{prefix}.viscous', viscous, n, nonnegative=True),
                   float(epsilon), model,
                   static=_vector(f'{prefix}.static', static, n, nonnegative=True),
                   stribeck_velocity=vs,
                   phi1=_vector(f'{prefix}.phi1', phi1, n, nonnegative=True), phi2=p2,
                   phi3=_vector(f'{prefix}.phi3', phi3, n),
                   offset=_vector(f'{prefix}.offset', offset, n))

    @classmethod
    def from_values(cls, values: dict, n: int, prefix: str = 'friction') -> 'Friction':
        """Build from a node's completed parameters (``{'friction.coulomb': ..., ...}``)."""
        keys = ('coulomb', 'viscous', 'epsilon', 'model', 'static', 'stribeck_velocity',
                'phi1', 'phi2', 'phi3', 'offset')
        return cls.from_params(n, prefix=prefix, **{k: values[f'{prefix}.{k}'] for k in keys
                                                    if f'{prefix}.{k}' in values})

    def to_params(self, prefix: str = 'friction') -> dict:
        """Return the parameters that rebuild this model (plain floats and lists)."""
        out = {f'{prefix}.model': self.model, f'{prefix}.epsilon': float(self.epsilon)}
        for k in ('coulomb', 'viscous', 'static', 'stribeck_velocity', 'phi1', 'phi2', 'phi3',
                  'offset'):
            out[f'{prefix}.{k}'] = [float(x) for x in getattr(self, k)]
        return out

    def copy(self) -> 'Friction':
        """Return an independent copy."""
        return Friction(self.coulomb.copy(), self.viscous.copy(), self.epsilon, self.model,
                        self.static, self.stribeck_velocity, self.phi1, self.phi2, self.phi3,
                        self.offset)

    def torque(self, v: np.ndarray) -> np.ndarray:
        """Return tau_f(q_dot) [N·m] for joint velocities ``v`` [rad/s] (see module docstring)."""
        if self.model == 'coulomb_viscous':
            tau = self.coulomb * np.tanh(v / self.epsilon) + self.viscous * v
        elif self.model == 'stribeck':
            level = self.coulomb + (self.static - self.coulomb) * np.exp(
                -(v / self.stribeck_velocity) ** 2)
            tau = level * np.tanh(v / self.epsilon) + self.viscous * v
        else:
            tau = (self.phi1 / (1.0 + np.exp(-self.phi2 * (v + self.phi3))) - self._sigmoid0
                   + self.viscous * v)
        return tau + self.offset if self._has_offset else tau

    def interval_mean(self, v0: np.ndarray, v1: np.ndarray) -> np.ndarray:
        """Return the mean of tau_f [N·m] along the straight velocity path from ``v0`` to ``v1``.

        The integral of tau_f over a sample interval of length h, with the velocity linear in
        time between the samples, is ``h * interval_mean(v0, v1)``; see the module docstring.
        Equal to ``torque(v)`` when ``v0 == v1 == v``.

        Args:
            v0: Joint velocities at the start of the interval [rad/s], shape (n,).
            v1: Joint velocities at its end [rad/s], shape (n,).
        """
        eps = self.epsilon
        if self.model == 'coulomb_viscous':
            tau = self.coulomb * _tanh_mean(v0 / eps, v1 / eps)
        elif self.model == 'stribeck':
            tau = self._stribeck_mean(v0, v1)
        else:
            a = self.phi2
            tau = self.phi1 * _mean_of(_logistic, _softplus, _logistic_curvature,
                                       a * (v0 + self.phi3), a * (v1 + self.phi3)) - self._sigmoid0
        tau = tau + self.viscous * 0.5 * (v0 + v1)
        return tau + self.offset if self._has_offset else tau

    def _stribeck_mean(self, v0: np.ndarray, v1: np.ndarray) -> np.ndarray:
        """Stribeck part of :meth:`interval_mean` without the viscous term and the offset:
        ``F_c`` times the exact tanh mean, plus ``F_s - F_c`` times the mean of
        ``exp(-(v / v_s)^2) tanh(v / eps)`` by composite Gauss-Legendre (see the constants)."""
        eps, vs = self.epsilon, self.stribeck_velocity
        d = v1 - v0
        moving = d != 0.0
        step = np.where(moving, d, 1.0)
        reach = STRIBECK_REACH * vs
        ta, tb = (-reach - v0) / step, (reach - v0) / step
        lo = np.where(moving, np.clip(np.minimum(ta, tb), 0.0, 1.0), 0.0)
        hi = np.where(moving, np.clip(np.maximum(ta, tb), 0.0, 1.0), 1.0)
        inside = np.abs(d) * (hi - lo)
        pieces = int(np.clip(np.ceil(np.max(inside) / (0.5 * min(eps, float(vs.min())))),
                             1, STRIBECK_MAX_PIECES))
        x = ((np.arange(pieces)[:, None] + 0.5 * (GAUSS_X + 1.0)) / pieces).ravel()
        w = np.tile(GAUSS_W / (2.0 * pieces), pieces)
        t = lo + (hi - lo) * x[:, None]
        v = v0 + d * t
        bump = w.dot(np.exp(-(v / vs) ** 2) * np.tanh(v / eps)) * (hi - lo)
        return (self.coulomb * _tanh_mean(v0 / eps, v1 / eps)
                + (self.static - self.coulomb) * bump)
