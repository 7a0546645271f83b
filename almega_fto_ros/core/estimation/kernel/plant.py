"""The simulator's plant in compiled code: :class:`CompiledPlant` runs ``Simulator.step``'s
integration in C++ (``include/almega_fto/plant.hpp``).

One kernel call per control interval does what :meth:`Simulator.step
<almega_fto_ros.core.sim.simulator.Simulator.step>` does between the command and the sample:
the command's saturation at the effort limits, the ``substeps`` RK4 (or semi-implicit Euler)
steps of eq. (1) with Pinocchio's ABA, the plant's friction (all three models,
:meth:`Friction.torque <almega_fto_ros.core.dynamics.friction.Friction.torque>`), the
disturbance profiles of
:mod:`~almega_fto_ros.core.sim.disturbances` (``sin``, ``constant``, ``step``, ``pulse``,
``tool_force``, ``tool_weight`` and their sum), the joint stops and the contact body
(:mod:`~almega_fto_ros.core.sim.contact`), then the true tau_d and the contact's state at the
sample. A profile of any other class (a user's :class:`Disturbance` subclass, a nested sum)
stays Python: the C++ calls its ``torque`` at each stage, in its place in the sum. A pick or
place of the part cycle gives the model a new Pinocchio model, and the simulator a new build
(:meth:`CompiledPlant.key_of`).

The Python simulator stays the reference: the C++ keeps its order of floating-point operations
(numpy's BLAS products and its vectorized ``tanh``, ``exp`` and ``sin`` may differ from the C
library's in the last bit); ``test/core/test_plant_kernel.py`` runs both on every packaged
scenario. The simulator takes this path when the kernel is available (:func:`.available`,
``ALMEGA_FTO_KERNEL=python`` selects the Python one); :func:`describe_plant` says which.
"""

from typing import Optional

import numpy as np

from ....errors import ParameterError
from ...dynamics.model import RobotModel
from ...sim.contact import ContactBody
from ...sim.disturbances import (Constant, Disturbance, GRAVITY, Pulse, Sinusoid, Step, Sum,
                                 ToolForce, ToolWeight)
from . import _push_friction, available, describe
from .model_text import model_text

try:
    from . import _kernel
except ImportError:                  # not built: the simulator runs the Python plant
    _kernel = None


def describe_plant() -> str:
    """Return one line saying which implementation of the simulator's plant runs."""
    if available():
        return 'compiled plant (C++, Pinocchio ABA): RK4/Euler, friction, profiles, contact'
    return 'Python plant: ' + describe()


def _vector(value, n: int) -> np.ndarray:
    """A profile's per-joint field (a scalar broadcasts, as in the Python torque)."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=float), (n,)))


def _contact_frame(body: ContactBody, model: RobotModel) -> int:
    """The index of the frame the contact point is fixed in (the tool frame by default).

    Raises:
        ParameterError: Naming ``contact.frame``, if the model has no such frame.
    """
    name = body.frame or model.tool_frame
    if not model.pin_model.existFrame(name):
        raise ParameterError('contact.frame', name, 'a frame of the robot model')
    return model.pin_model.getFrameId(name)


class CompiledPlant:
    """The C++ plant of one simulator, built from its configuration.

    Args:
        model: The plant model (its Pinocchio model, gravity and friction).
        dt: Control interval [s]. substeps, integrator: As the simulator's.
        disturbance: The simulator's profiles. stops: Its :class:`JointStops` when
            ``enforce_joint_limits``, else None. contact: Its contact body, or None.

    The configuration is read once: the simulator builds a new one when its model's
    Pinocchio model (a pick or place gives it a new one), its friction or effort limits, the
    disturbance, the stops or the contact is another object than at the build
    (:meth:`key_of`).
    """

    def __init__(self, model: RobotModel, dt: float, substeps: int, integrator: str,
                 disturbance: Disturbance, stops=None,
                 contact: Optional[ContactBody] = None) -> None:
        self.key = self.key_of(model, disturbance, stops, contact)
        k = _kernel.Plant(model=model_text(model.pin_model), dt=float(dt),
                          substeps=int(substeps),
                          integrator=_kernel.Integrator.__members__[integrator])
        _push_friction(k, model.friction)
        k.set_effort_limit(limit=model.effort_limit)
        n = model.n
        parts = disturbance.parts if type(disturbance) is Sum else [disturbance]
        tool = model.pin_model.getFrameId(model.tool_frame)
        for part in parts:
            kind = type(part)
            if kind is Sinusoid:
                k.add_sinusoid(amplitude=_vector(part.amplitude, n), omega=float(part.omega),
                               phase=float(part.phase), offset=_vector(part.offset, n))
            elif kind is Constant:
                k.add_constant(value=_vector(part.value, n))
            elif kind is Step:
                k.add_step(value=_vector(part.value, n), t_start=float(part.t_start))
            elif kind is Pulse:
                k.add_pulse(value=_vector(part.value, n), t_start=float(part.t_start),
                            duration=float(part.duration))
            elif kind is ToolForce:
                k.add_tool_force(frame=tool, force=_vector(part.force, 3),
                                 moment=_vector(part.moment, 3), t_start=float(part.t_start),
                                 duration=float(part.duration))
            elif kind is ToolWeight:
                k.add_tool_weight(frame=tool, weight=np.array([0.0, 0.0,
                                                               -part.mass * GRAVITY]),
                                  t_start=float(part.t_start))
            else:                    # not in the C++: its own torque, called from there
                k.add_callback(torque=lambda t, q, v, part=part: np.asarray(
                    part.torque(t, q, v, model), dtype=float))
        if stops is not None:
            k.set_stops(lower=model.position_lower, upper=model.position_upper,
                        stiffness=float(stops.stiffness), damping=float(stops.damping))
        if contact is not None:
            k.set_contact(shape=_kernel.ContactShape.__members__[contact.shape],
                          position=contact.position, normal=contact.normal,
                          radius=float(contact.radius), stiffness=float(contact.stiffness),
                          damping=float(contact.damping), frame=_contact_frame(contact, model),
                          offset=contact.offset)
        self._k = k
        #: One control interval, the C++ call itself: ``step(q, v, tau_cmd, t0, t_sample)``
        #: returns ``(q, q_dot, tau, saturated, tau_d, contact)`` (the command clipped at the
        #: effort limits and held from t0 [s]; tau_d at t_sample [s]; contact None without a
        #: contact body, else ``(force [N], point [m], penetration [m], rate [m/s])``).
        self.step = k.step

    @staticmethod
    def key_of(model: RobotModel, disturbance, stops, contact) -> tuple:
        """The objects a build reads: another object in any of them needs a new build."""
        return (model.pin_model, model.friction, model.effort_limit, disturbance, stops, contact)

    def external_torque(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The true tau_d [N·m] at t [s] and (q, q_dot), as ``Simulator.external_torque``."""
        return self._k.external_torque(t, q, v)
