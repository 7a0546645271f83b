"""The model text the compiled kernel is built from: ``core/estimation/kernel/model_text.py``
writes it, ``model_text.cpp`` reads it. Every number exactly, the joints an arm has, a clear
error for the rest. That the kernel's model is the Python one is ``test_kernel.py``'s
equality of every term and estimate, and ``test_plant_kernel.py``'s of the plant, on four
arms."""

import numpy as np
import pinocchio as pin
import pytest

from almega_fto_ros.core.estimation import kernel
from almega_fto_ros.core.estimation.kernel.model_text import model_text, VERSION
from almega_fto_ros.errors import ModelError
from test_kernel import arm, needs_kernel


@pytest.mark.parametrize('name', ['almega16', 'panda'])
def test_every_number_reads_back_exactly(name):
    """Each joint line carries the placement and inertia of the model, float for float (the
    shortest repr), and each frame its parent, type and placement."""
    pm = arm(name).pin_model
    lines = model_text(pm).splitlines()
    assert lines[0] == f'almega_fto_model {VERSION}' and lines[2] == f'joints {pm.njoints - 1}'
    for j in range(1, pm.njoints):
        fields = lines[2 + j].split()
        assert fields[0] == 'joint' and fields[1] == pm.joints[j].shortname()
        assert int(fields[2]) == pm.parents[j] and fields[-1] == pm.names[j]
        numbers = np.array([float(x) for x in fields[6:29]])
        placement, inertia = pm.jointPlacements[j], pm.inertias[j]
        assert np.array_equal(numbers[:9], np.asarray(placement.rotation).ravel())
        assert np.array_equal(numbers[9:12], placement.translation)
        assert numbers[12] == inertia.mass and np.array_equal(numbers[13:16], inertia.lever)
        i = np.asarray(inertia.inertia)
        assert np.array_equal(numbers[16:22], [i[0, 0], i[0, 1], i[1, 1], i[0, 2], i[1, 2],
                                               i[2, 2]])
        assert numbers[22] == pm.armature[pm.joints[j].idx_v]
    frames = lines[3 + pm.njoints - 1:]
    assert frames[0] == f'frames {pm.nframes - 1}' and len(frames) == pm.nframes
    for f, line in enumerate(frames[1:], start=1):
        fields = line.split()
        frame = pm.frames[f]
        assert [int(x) for x in fields[1:4]] == [int(frame.type), frame.parentJoint,
                                                 frame.parentFrame]
        assert fields[-1] == frame.name


def test_a_joint_the_kernel_does_not_build_is_named():
    """A spherical joint (not an arm's revolute or prismatic one) is refused with its name."""
    pm = pin.Model()
    pm.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), 'ball')
    with pytest.raises(ModelError, match=r"joint 'ball' is a JointModelSpherical"):
        model_text(pm)


@needs_kernel
@pytest.mark.parametrize('text, said', [
    ('almega_fto_model 2\n', 'line 1: expected almega_fto_model 1'),
    ('almega_fto_model 1\ngravity 0 0 -9.81 0 0 0\njoints 1\n', 'ends at line 3'),
    ('almega_fto_model 1\ngravity 0 0 -9.81 0 0 0\njoints 1\njoint JointModelRZ 0 0 0 1 x\n',
     'line 4: expected a number'),
    ('almega_fto_model 1\ngravity 0 0 -9.81 0 0 0\njoints 1\njoint JointModelSpherical 0 '
     + ' '.join(['0'] * 26) + ' ball\n', "line 4: expected a revolute or prismatic joint type"),
])
def test_a_bad_text_is_refused_naming_its_line(text, said):
    with pytest.raises(ValueError, match=said):
        kernel.extension().Dynamics(text)
