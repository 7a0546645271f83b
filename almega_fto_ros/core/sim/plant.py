"""A realistic plant: rigid-body parameters that differ from the observer's nominal model.

On a real arm the model an observer uses is wrong: CAD or guessed inertias, a payload the
URDF lacks. The simulator's plant can therefore differ from the nodes' nominal model:

- its own URDF (``plant.urdf_path``), e.g. an identified or a deliberately wrong one;
- a seeded perturbation of every body (``plant.inertia_perturbation`` p,
  ``plant.com_perturbation`` d): mass and rotational inertia (about the centre of mass) each
  scaled by a factor drawn uniformly in [1 - p, 1 + p], the centre of mass shifted by a vector
  drawn uniformly in [-d, d]^3 [m]. Scaling the rotational inertia about the COM by a positive
  factor keeps it positive definite and within the triangle inequalities, so the perturbed
  body is physically consistent;
- a payload at the tool frame (``plant.payload.mass`` [kg] at ``plant.payload.com`` [m] in
  the tool frame, a solid sphere of ``plant.payload.radius`` [m]), added to the body that
  carries the tool frame.

The perturbed model is a new Pinocchio model; the nominal one is untouched.

A cell cycle (:class:`PartCycle`, ``plant.part.*``): the arm picks a part (mass, centre of
mass, inertia in the tool frame) and places it again at given times. The simulator sets the
part as its plant model's payload (``RobotModel.set_payload``) from the first control interval
that starts at or after each time, and removes it at the place. A held part is part of the arm,
not a contact: the ground truth (``Sample.tau_d``) leaves it out, so an observer that is not
told of the part reports it as a disturbance (false positives), and an observer told of it
(``payload.*`` on ``fto_observer``) does not.
"""

import dataclasses
from typing import Optional, Sequence

import numpy as np
import pinocchio as pin

from ...errors import ParameterError
from ..dynamics.model import RobotModel
from ..dynamics.payload import Payload


def with_inertias(model: RobotModel, inertias: Sequence[pin.Inertia]) -> RobotModel:
    """Return a copy of ``model`` (its own Pinocchio model and data) with body inertias replaced.

    Args:
        model: The model to copy.
        inertias: One ``pinocchio.Inertia`` per actuated joint, expressed in its joint frame.
    """
    pm = pin.Model(model.pin_model)
    for j, inertia in enumerate(inertias, start=1):
        pm.inertias[j] = pin.Inertia(inertia)
    return dataclasses.replace(model, pin_model=pm, pin_data=pm.createData(),
                               friction=model.friction.copy())


def perturbed_inertias(model: RobotModel, inertia_perturbation: float = 0.0,
                       com_perturbation: float = 0.0, seed: int = 0):
    """Return the model's body inertias, each perturbed as in the module docstring.

    Args:
        model: The nominal model.
        inertia_perturbation: p, relative half-width of the mass and inertia factors [-].
        com_perturbation: d, half-width of the COM shift per axis [m].
        seed: Seed of the draws.

    Raises:
        ParameterError: On p outside [0, 0.9] or a negative d.
    """
    if not 0.0 <= inertia_perturbation <= 0.9:
        raise ParameterError('plant.inertia_perturbation', inertia_perturbation,
                             'a relative half-width in [0, 0.9]')
    if not (np.isfinite(com_perturbation) and com_perturbation >= 0):
        raise ParameterError('plant.com_perturbation', com_perturbation, 'a length >= 0 [m]')
    rng = np.random.default_rng(int(seed))
    out = []
    for j in range(1, model.pin_model.njoints):
        body = model.pin_model.inertias[j]
        fm, fi = rng.uniform(1 - inertia_perturbation, 1 + inertia_perturbation, 2)
        shift = rng.uniform(-com_perturbation, com_perturbation, 3)
        out.append(pin.Inertia(body.mass * fm, body.lever + shift, body.inertia * fi))
    return out


def add_payload(model: RobotModel, inertias, mass: float, com: Sequence[float],
                radius: float = 0.05):
    """Return ``inertias`` with a payload added to the body that carries the tool frame.

    Args:
        model: The model (for the tool frame's placement).
        inertias: Body inertias, one per actuated joint (joint frames).
        mass: Payload mass [kg] (>= 0).
        com: Payload centre of mass in the tool frame [m], 3 numbers.
        radius: The payload is a solid sphere of this radius [m].

    Raises:
        ParameterError: On a negative mass or radius or a COM that is not 3 numbers.
    """
    if not (np.isfinite(mass) and mass >= 0):
        raise ParameterError('plant.payload.mass', mass, 'a mass >= 0 [kg]')
    com = np.asarray(com, dtype=float)
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise ParameterError('plant.payload.com', list(com), '3 finite numbers [m]')
    if not (np.isfinite(radius) and radius >= 0):
        raise ParameterError('plant.payload.radius', radius, 'a radius >= 0 [m]')
    inertias = [pin.Inertia(i) for i in inertias]
    if mass == 0:
        return inertias
    frame = model.pin_model.frames[model.pin_model.getFrameId(model.tool_frame)]
    payload = pin.Inertia(mass, com, np.eye(3) * 0.4 * mass * radius ** 2)
    if frame.parentJoint == 0:
        raise ParameterError('tool_frame', model.tool_frame, 'a frame on a moving link')
    inertias[frame.parentJoint - 1] = (inertias[frame.parentJoint - 1]
                                       + frame.placement.act(payload))
    return inertias


def plant_model(values: dict, nominal: RobotModel,
                urdf_model: Optional[RobotModel] = None) -> RobotModel:
    """Return the plant model of ``almega_sim`` parameters.

    Args:
        values: The simulator's completed parameters (``plant.*``).
        nominal: The nominal model built from the same parameters (its friction is the
            plant's).
        urdf_model: The model of ``plant.urdf_path``, if set (built by the caller).

    Returns:
        ``nominal`` itself when nothing differs, else a new model.
    """
    base = urdf_model if urdf_model is not None else nominal
    p, d = values['plant.inertia_perturbation'], values['plant.com_perturbation']
    mass = values['plant.payload.mass']
    if urdf_model is None and p == 0 and d == 0 and mass == 0:
        return nominal
    inertias = perturbed_inertias(base, p, d, values['plant.seed'])
    inertias = add_payload(base, inertias, mass, values['plant.payload.com'],
                           values['plant.payload.radius'])
    plant = with_inertias(base, inertias)
    plant.friction = nominal.friction.copy()
    return plant


@dataclasses.dataclass(frozen=True)
class PartCycle:
    """Picks and places of one part by the plant (module docstring).

    Attributes:
        part: The part, as a payload in the tool frame.
        times: Pick, place, pick, place, ... times [s], increasing: the part is held from each
            pick to the next place (after the last pick of an odd count, to the end).
        base: The plant's payload when no part is held (zero: the plant's fixed payload
            ``plant.payload.*`` is in its bodies already).
    """

    part: Payload
    times: tuple
    base: Payload = dataclasses.field(default_factory=Payload.zero)

    def __post_init__(self) -> None:
        """Check the times (finite, strictly increasing)."""
        times = tuple(float(t) for t in self.times)
        if not all(np.isfinite(times)) or any(b <= a for a, b in zip(times, times[1:])):
            raise ParameterError('plant.part.times', list(self.times),
                                 'finite times [s], strictly increasing: pick, place, pick, ...')
        object.__setattr__(self, 'times', times)

    def held(self, t: float) -> bool:
        """Whether the part is held at time t [s] (picked at or before t, not yet placed)."""
        return sum(1 for x in self.times if x <= t) % 2 == 1

    def payload_at(self, t: float) -> Payload:
        """Return the plant's payload at time t [s]: the part while held, else ``base``."""
        return self.part if self.held(t) else self.base

    def next_change(self, t: float) -> float:
        """Return the first pick or place time after t [s] (inf: none)."""
        return next((x for x in self.times if x > t), float('inf'))


def part_cycle(values: dict) -> Optional[PartCycle]:
    """Return the :class:`PartCycle` of ``almega_sim`` parameters (None when
    ``plant.part.mass`` is 0).

    Raises:
        ParameterError: Naming ``plant.part.mass``, ``.com``, ``.inertia`` or ``.times``.
    """
    if not values.get('plant.part.mass'):
        return None
    try:
        part = Payload.from_values(values['plant.part.mass'], values['plant.part.com'],
                                   values['plant.part.inertia'])
    except ParameterError as exc:
        raise ParameterError('plant.' + exc.name.replace('payload.', 'part.'), exc.value,
                             exc.expected) from None
    return PartCycle(part, tuple(values['plant.part.times']))
