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

The tanh replaces sgn so that a fixed-step integrator does not chatter at q_dot = 0 (MATH.md);
as ``eps -> 0`` it is the sign function.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import ParameterError
from .validation import as_vector

FRICTION_MODELS = ('coulomb_viscous', 'stribeck', 'sigmoid')


def _vector(name: str, value, n: int, nonnegative: bool = False) -> np.ndarray:
    return as_vector(name, value, n, nonnegative=nonnegative)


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
