"""External disturbance profiles tau_d(t, q, q_dot) of eq. (1), composable by summation.

Every profile maps time and state to a joint torque [N·m]. Joint-space profiles (sinusoid,
constant, step, pulse) act directly on the joints; tool-space profiles (a force at the tool
over a time window, a weight hung on the tool) act through the Jacobian transpose,
tau_d = J^T F_ext (docs/MATH.md), so a contact on link i excites joints 1..i only.

Every profile is part of the ground truth (``Sample.tau_d``): it is an EXTERNAL torque that the
observer should report. A part the arm picks and holds is not: it is part of the arm (the
plant's payload, ``plant.part.*``, :class:`~.plant.PartCycle`), left out of the truth, and the
observer sees it only as far as its model lacks it. ``tool_weight`` (formerly ``payload``) is
the other reading: a weight counted as an external force.

Build profiles from parameters with :func:`disturbance_from_params`.
"""

from dataclasses import dataclass, field
from typing import List

import numpy as np

from ...errors import ParameterError
from ..dynamics.model import RobotModel, as_vector

#: Standard gravity [m/s²], acting along -z of the base frame.
GRAVITY = 9.81


class Disturbance:
    """Base class: a disturbance torque tau_d(t, q, q_dot) [N·m]."""

    def torque(self, t: float, q: np.ndarray, v: np.ndarray, model: RobotModel) -> np.ndarray:
        """Return tau_d [N·m] at time t [s] and state (q [rad], q_dot [rad/s])."""
        raise NotImplementedError


@dataclass
class Sinusoid(Disturbance):
    """tau_d = offset + amplitude * sin(omega t + phase); the paper's Table 1 uses sin t.

    Attributes:
        amplitude: Per-joint amplitude [N·m].
        omega: Angular frequency [rad/s].
        phase: Phase [rad].
        offset: Per-joint constant offset [N·m].
    """

    amplitude: np.ndarray
    omega: float = 1.0
    phase: float = 0.0
    offset: np.ndarray = 0.0

    def torque(self, t, q, v, model):
        """Return the sinusoid at time t [s]."""
        return self.offset + self.amplitude * np.sin(self.omega * t + self.phase)


@dataclass
class Constant(Disturbance):
    """A constant torque on each joint [N·m]."""

    value: np.ndarray

    def torque(self, t, q, v, model):
        """Return the constant value."""
        return self.value.copy()


@dataclass
class Step(Disturbance):
    """A torque step of ``value`` [N·m] that starts at ``t_start`` [s] and stays."""

    value: np.ndarray
    t_start: float = 0.0

    def torque(self, t, q, v, model):
        """Return ``value`` for t >= t_start, else zero."""
        return self.value.copy() if t >= self.t_start else np.zeros_like(self.value)


@dataclass
class Pulse(Disturbance):
    """A rectangular torque pulse of ``value`` [N·m] on [t_start, t_start + duration) [s]."""

    value: np.ndarray
    t_start: float = 0.0
    duration: float = 0.1

    def torque(self, t, q, v, model):
        """Return ``value`` inside the window, else zero."""
        inside = self.t_start <= t < self.t_start + self.duration
        return self.value.copy() if inside else np.zeros_like(self.value)


@dataclass
class ToolForce(Disturbance):
    """A wrench at the tool point over a time window: a collision; tau_d = J^T [F; T].

    Attributes:
        force: Force the environment exerts on the robot, base axes [N].
        moment: Moment about the tool point, base axes [N·m].
        t_start: Window start [s].
        duration: Window length [s].
    """

    force: np.ndarray
    moment: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t_start: float = 0.0
    duration: float = 0.1

    def torque(self, t, q, v, model):
        """Return J(q)^T [F; T] inside the window, else zero [N·m]."""
        if not (self.t_start <= t < self.t_start + self.duration):
            return np.zeros(model.n)
        wrench = np.concatenate([self.force, self.moment])
        return model.tool_jacobian(q).T @ wrench


@dataclass
class ToolWeight(Disturbance):
    """The weight of a point mass hung on the tool from ``t_start`` [s], counted as an EXTERNAL
    force (part of the ground truth): tau_d = J_v^T m g (profile type ``tool_weight``).

    Not a held part: a part the arm picks is part of the plant (``plant.part.*``), outside the
    ground truth. The mass's inertia is neglected (quasi-static model, valid for slow motions);
    the ground truth is exact for this model.

    Attributes:
        mass: Payload mass [kg].
        t_start: Time the payload is picked up [s].
    """

    mass: float
    t_start: float = 0.0

    def torque(self, t, q, v, model):
        """Return the payload's gravity torque [N·m] (zero before t_start)."""
        if t < self.t_start:
            return np.zeros(model.n)
        weight = np.array([0.0, 0.0, -self.mass * GRAVITY])
        return model.tool_jacobian(q)[:3].T @ weight


@dataclass
class Sum(Disturbance):
    """The sum of several profiles (an empty sum is no disturbance)."""

    parts: List[Disturbance] = field(default_factory=list)

    def torque(self, t, q, v, model):
        """Return the sum of every part's torque [N·m]."""
        total = np.zeros(model.n)
        for part in self.parts:
            total = total + part.torque(t, q, v, model)
        return total


#: Field names each profile type accepts (besides ``type``), with defaults.
_FIELDS = {
    'sin': {'amplitude': 1.0, 'omega': 1.0, 'phase': 0.0, 'offset': 0.0},
    'constant': {'value': 0.0},
    'step': {'value': 0.0, 't_start': 0.0},
    'pulse': {'value': 0.0, 't_start': 0.0, 'duration': 0.1},
    'tool_force': {'force': [0.0, 0.0, 0.0], 'moment': [0.0, 0.0, 0.0], 't_start': 0.0,
                   'duration': 0.1},
    'tool_weight': {'mass': 1.0, 't_start': 0.0},
}
#: Former type names, refused with what to use instead.
_RENAMED = {'payload': "renamed 'tool_weight' (a weight counted as external torque); a part "
                       'the arm picks and holds is plant.part.* (left out of the ground truth)'}

DISTURBANCE_TYPES = sorted(_FIELDS)


def disturbance_fields(kind: str) -> dict:
    """Return the parameter fields (name -> default) of a disturbance type."""
    if kind not in _FIELDS:
        renamed = f': {kind!r} was {_RENAMED[kind]}' if kind in _RENAMED else ''
        raise ParameterError('type', kind, f'one of {DISTURBANCE_TYPES}{renamed}')
    return dict(_FIELDS[kind])


def _scalar(name: str, value, *, nonnegative: bool = False, positive: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, 'a number') from None
    if not np.isfinite(x) or (nonnegative and x < 0) or (positive and x <= 0):
        bound = ' > 0' if positive else ' >= 0' if nonnegative else ''
        raise ParameterError(name, value, 'a finite number' + bound)
    return x


def disturbance_from_params(label: str, params: dict, n: int) -> Disturbance:
    """Build one profile from its parameters.

    Args:
        label: Its name in the configuration (``disturbance.<label>.*``), for messages.
        params: ``{'type': ..., field: value}``; missing fields take their defaults.
        n: Number of joints.

    Raises:
        ParameterError: On an unknown type or field, or an invalid value.
    """
    prefix = f'disturbance.{label}'
    kind = params.get('type')
    if kind in _RENAMED:
        raise ParameterError(f'{prefix}.type', kind, f'one of {DISTURBANCE_TYPES}: '
                             f'{kind!r} was {_RENAMED[kind]}')
    if kind not in _FIELDS:
        raise ParameterError(f'{prefix}.type', kind, f'one of {DISTURBANCE_TYPES}')
    unknown = sorted(set(params) - set(_FIELDS[kind]) - {'type'})
    if unknown:
        raise ParameterError(f'{prefix}.{unknown[0]}', params[unknown[0]],
                             f"a field of a '{kind}' disturbance: {sorted(_FIELDS[kind])}")
    p = {**_FIELDS[kind], **params}
    t_start = _scalar(f'{prefix}.t_start', p.get('t_start', 0.0))
    if kind == 'sin':
        return Sinusoid(as_vector(f'{prefix}.amplitude', p['amplitude'], n),
                        _scalar(f'{prefix}.omega', p['omega']),
                        _scalar(f'{prefix}.phase', p['phase']),
                        as_vector(f'{prefix}.offset', p['offset'], n))
    if kind == 'constant':
        return Constant(as_vector(f'{prefix}.value', p['value'], n))
    if kind == 'step':
        return Step(as_vector(f'{prefix}.value', p['value'], n), t_start)
    if kind == 'pulse':
        return Pulse(as_vector(f'{prefix}.value', p['value'], n), t_start,
                     _scalar(f'{prefix}.duration', p['duration'], positive=True))
    if kind == 'tool_force':
        return ToolForce(as_vector(f'{prefix}.force', p['force'], 3),
                         as_vector(f'{prefix}.moment', p['moment'], 3), t_start,
                         _scalar(f'{prefix}.duration', p['duration'], positive=True))
    return ToolWeight(_scalar(f'{prefix}.mass', p['mass'], nonnegative=True), t_start)
