"""A payload carried at the tool: a tool mounted on the flange or a part held in the gripper.

A payload is a rigid body fixed to the link of ``tool_frame``: its mass m [kg], its centre of
mass c [m] in ``tool_frame`` and its rotational inertia about that centre of mass [kg·m²]
(the parameters ``payload.mass``, ``payload.com``, ``payload.inertia``; the inertia as six
numbers Ixx, Iyy, Izz, Ixy, Ixz, Iyz, the products being the entries of the matrix, not their
negatives). :meth:`RobotModel.set_payload <..model.RobotModel.set_payload>` adds it to the
body that carries ``tool_frame``: the joint-space model of eq. (1) then includes it, so that a
held part is no disturbance.

A physical body has m >= 0, an inertia matrix that is positive semi-definite and whose
principal moments satisfy the triangle inequalities ``I_i <= I_j + I_k`` (equality for a
flat body), and no inertia without mass (Wensing, Kim, Slotine, "Linear matrix inequalities for
physically consistent inertial parameter identification", IEEE RA-L 3(1), 2018).
"""

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pinocchio as pin

from ...errors import ParameterError

#: Relative tolerance of the consistency checks (scaled by the trace of the inertia).
_TOL = 1e-9


def inertia_matrix(inertia: np.ndarray) -> np.ndarray:
    """Return the symmetric 3x3 matrix of the six numbers Ixx, Iyy, Izz, Ixy, Ixz, Iyz."""
    ixx, iyy, izz, ixy, ixz, iyz = (float(x) for x in inertia)
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def _finite(name: str, value, size: int, expected: str) -> np.ndarray:
    """Return ``value`` as finite floats of shape (size,) (a scalar when size is 0)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, value, expected) from None
    if arr.shape != ((size,) if size else ()) or not np.all(np.isfinite(arr)):
        raise ParameterError(name, value, expected)
    return arr


@dataclass(frozen=True)
class Payload:
    """A rigid payload at the tool (module docstring).

    Build with :meth:`from_values` (validated) or :meth:`zero`.

    Attributes:
        mass: m [kg], >= 0.
        com: Centre of mass in ``tool_frame``, shape (3,) [m].
        inertia: Rotational inertia about the centre of mass, (Ixx, Iyy, Izz, Ixy, Ixz, Iyz)
            [kg·m²], shape (6,).
    """

    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        """Keep private read-only copies of the arrays (the payload is a value)."""
        for name, size in (('com', 3), ('inertia', 6)):
            arr = np.array(getattr(self, name), dtype=float).reshape(size)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, 'mass', float(self.mass))

    @classmethod
    def zero(cls) -> 'Payload':
        """Return the empty payload (no tool, no part)."""
        return cls(0.0, np.zeros(3), np.zeros(6))

    @classmethod
    def from_values(cls, mass, com: Sequence[float] = (0.0, 0.0, 0.0),
                    inertia: Sequence[float] = (0.0,) * 6) -> 'Payload':
        """Return the payload of the parameter values, validated.

        Args:
            mass: ``payload.mass`` [kg].
            com: ``payload.com`` [m], three numbers in ``tool_frame``.
            inertia: ``payload.inertia`` [kg·m²], Ixx, Iyy, Izz, Ixy, Ixz, Iyz about the
                centre of mass.

        Raises:
            ParameterError: Naming ``payload.mass``, ``payload.com`` or ``payload.inertia``,
                with the value and what was expected.
        """
        if isinstance(mass, (bool, np.bool_)):
            raise ParameterError('payload.mass', mass, 'a finite mass >= 0 [kg]')
        m = float(_finite('payload.mass', mass, 0, 'a finite mass >= 0 [kg]'))
        if m < 0:
            raise ParameterError('payload.mass', mass, 'a finite mass >= 0 [kg]')
        c = _finite('payload.com', com, 3,
                    'three finite numbers [m]: the centre of mass in tool_frame')
        expected = ('six finite numbers Ixx, Iyy, Izz, Ixy, Ixz, Iyz [kg·m²] about the centre '
                    'of mass, positive semi-definite with principal moments satisfying the '
                    'triangle inequalities')
        i6 = _finite('payload.inertia', inertia, 6, expected)
        matrix = inertia_matrix(i6)
        scale = max(float(np.trace(matrix)), 0.0)
        moments = np.linalg.eigvalsh(matrix)
        tol = _TOL * max(scale, 1e-12)
        if moments.min() < -tol:
            raise ParameterError('payload.inertia', i6.tolist(),
                                 f'{expected} (smallest principal moment {moments.min():.6g})')
        if (moments.sum() - 2.0 * moments).min() < -tol:
            raise ParameterError('payload.inertia', i6.tolist(),
                                 f'{expected} (principal moments {moments.round(9).tolist()} '
                                 'break a triangle inequality)')
        if m == 0 and scale > 0:
            raise ParameterError('payload.inertia', i6.tolist(),
                                 'zero when payload.mass is 0 (no inertia without mass)')
        return cls(m, c, i6)

    @property
    def is_zero(self) -> bool:
        """Whether this is the empty payload (zero mass)."""
        return self.mass == 0.0

    def inertia_matrix(self) -> np.ndarray:
        """Return the 3x3 rotational inertia about the centre of mass [kg·m²]."""
        return inertia_matrix(self.inertia)

    def spatial_inertia(self) -> pin.Inertia:
        """Return the payload as a ``pinocchio.Inertia`` expressed in ``tool_frame``."""
        return pin.Inertia(float(self.mass), np.array(self.com, dtype=float),
                           self.inertia_matrix())

    def plus(self, other: 'Payload') -> 'Payload':
        """Return the rigid combination of two payloads in the same tool frame (a tool and the
        part it holds): masses added, the common centre of mass, the inertia about it
        (parallel-axis theorem, by Pinocchio's sum of spatial inertias)."""
        if other.is_zero:
            return self
        if self.is_zero:
            return other
        both = self.spatial_inertia() + other.spatial_inertia()
        rot = np.array(both.inertia)
        six = [rot[0, 0], rot[1, 1], rot[2, 2], rot[0, 1], rot[0, 2], rot[1, 2]]
        return Payload(float(both.mass), np.array(both.lever), np.array(six))

    def values(self) -> dict:
        """Return the parameter values ``{'payload.mass': m, 'payload.com': [...],
        'payload.inertia': [...]}`` (plain floats, as a params file holds them)."""
        return {'payload.mass': float(self.mass),
                'payload.com': [float(x) for x in self.com],
                'payload.inertia': [float(x) for x in self.inertia]}

    def __eq__(self, other) -> bool:
        if not isinstance(other, Payload):
            return NotImplemented
        return (self.mass == other.mass and np.array_equal(self.com, other.com)
                and np.array_equal(self.inertia, other.inertia))

    def __hash__(self) -> int:
        return hash((self.mass, tuple(self.com), tuple(self.inertia)))
