"""The text of a Pinocchio model that the compiled kernel reads (``model_text.cpp``).

The kernel's C++ objects are built from the Python side's ``pinocchio.Model`` (the reduced
model of a :class:`~almega_fto_ros.core.dynamics.model.RobotModel`, with its payload and
identified inertias): its gravity, every joint (type, parent, axis, placement, inertia,
armature) and every frame, one per line, each float as ``repr`` writes it (the shortest
text that reads back as the same double: the model read is the one written, bit for bit).
The joints are those of an arm's reduced model, revolute and prismatic (:data:`JOINT_TYPES`).
It replaced Pinocchio's Boost.Serialization text, whose templates took 13 s of the kernel's
80 s of compile.

Format, version 1::

    almega_fto_model 1
    gravity  LINEAR(3) ANGULAR(3)
    joints N
    joint TYPE PARENT AXIS(3) PLACEMENT(12) INERTIA(10) ARMATURE NAME      (N lines)
    frames F
    frame TYPE PARENT_JOINT PARENT_FRAME PLACEMENT(12) INERTIA(10) NAME    (F lines)

PLACEMENT is the rotation row by row and the translation [m]; INERTIA the mass [kg], the
centre of mass [m] and the rotational inertia about it [kg·m²] as xx xy yy xz yz zz. The
universe joint and frame are implicit; NAME is the rest of the line.
"""

from typing import List

import numpy as np
import pinocchio as pin

from ....errors import ModelError

MAGIC = 'almega_fto_model'
VERSION = 1
#: The joint types the kernel builds (``pinocchio.JointModel.shortname()``).
JOINT_TYPES = frozenset({'JointModelRX', 'JointModelRY', 'JointModelRZ', 'JointModelPX',
                         'JointModelPY', 'JointModelPZ', 'JointModelRevoluteUnaligned',
                         'JointModelPrismaticUnaligned'})


def _numbers(values) -> str:
    return ' '.join(repr(float(x)) for x in values)


def _placement(m: pin.SE3) -> str:
    return _numbers(list(np.asarray(m.rotation).ravel()) + list(m.translation))


def _inertia(inertia: pin.Inertia) -> str:
    i = np.asarray(inertia.inertia)
    return _numbers([inertia.mass, *inertia.lever, i[0, 0], i[0, 1], i[1, 1], i[0, 2], i[1, 2],
                     i[2, 2]])


def _axis(joint: pin.JointModel) -> np.ndarray:
    """The joint's unit axis in its frame: the motion subspace's angular (revolute) or linear
    (prismatic) part."""
    data = joint.createData()
    joint.calc(data, np.zeros(joint.nq))
    s = np.asarray(data.S).ravel()
    return s[3:] if np.any(s[3:]) else s[:3]


def model_text(model: pin.Model) -> str:
    """Return the text of ``model`` (module docstring).

    Raises:
        ModelError: A joint is not of :data:`JOINT_TYPES` (its name and type said).
    """
    lines: List[str] = [f'{MAGIC} {VERSION}',
                        f'gravity {_numbers(model.gravity.linear)} '
                        f'{_numbers(model.gravity.angular)}',
                        f'joints {model.njoints - 1}']
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = joint.shortname()
        if kind not in JOINT_TYPES:
            raise ModelError(f"joint '{model.names[j]}' is a {kind}: the compiled kernel builds "
                             f'only {sorted(JOINT_TYPES)}')
        lines.append(f'joint {kind} {model.parents[j]} {_numbers(_axis(joint))} '
                     f'{_placement(model.jointPlacements[j])} {_inertia(model.inertias[j])} '
                     f'{repr(float(model.armature[joint.idx_v]))} {model.names[j]}')
    lines.append(f'frames {model.nframes - 1}')
    for f in range(1, model.nframes):
        frame = model.frames[f]
        lines.append(f'frame {int(frame.type)} {frame.parentJoint} {frame.parentFrame} '
                     f'{_placement(frame.placement)} {_inertia(frame.inertia)} {frame.name}')
    return '\n'.join(lines) + '\n'
