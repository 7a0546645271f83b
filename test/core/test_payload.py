"""Payload at the tool: validation by name, the model with a payload, and isolation of copies."""

import numpy as np
import pinocchio as pin
import pytest

from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.dynamics.payload import Payload
from almega_fto_ros.core.sim.plant import add_payload
from almega_fto_ros.core.dynamics.urdf_io import body_inertias
from almega_fto_ros.errors import ParameterError

import arm_recordings

#: A 2 kg part with its centre of mass 3 cm, -2 cm, 8 cm from the tool point.
PART = Payload.from_values(2.0, [0.03, -0.02, 0.08], [0.004, 0.005, 0.003, 0.0002, 0.0, 0.0])


def models():
    """The Almega 3- and 6-axis and the UR5 (example-robot-data)."""
    return [RobotModel.from_name('almega16_3axis'), RobotModel.from_name('almega16'),
            arm_recordings.nominal('ur5')]


@pytest.mark.parametrize('name, args, expected', [
    ('payload.mass', (-1.0,), 'mass >= 0'),
    ('payload.mass', (float('nan'),), 'finite'),
    ('payload.mass', (True,), 'finite'),
    ('payload.mass', ('heavy',), 'finite'),
    ('payload.com', (1.0, [0.0, 0.1]), 'three finite'),
    ('payload.com', (1.0, [0.0, float('inf'), 0.0]), 'three finite'),
    ('payload.inertia', (1.0, [0.0] * 3, [0.1, 0.1, 0.1]), 'six finite'),
    ('payload.inertia', (1.0, [0.0] * 3, [-0.1, 0.1, 0.1, 0, 0, 0]), 'semi-definite'),
    ('payload.inertia', (1.0, [0.0] * 3, [0.1, 0.1, 0.1, 0.2, 0, 0]), 'smallest principal'),
    ('payload.inertia', (1.0, [0.0] * 3, [0.1, 0.1, 0.3, 0, 0, 0]), 'triangle'),
    ('payload.inertia', (0.0, [0.0] * 3, [0.1, 0.1, 0.1, 0, 0, 0]), 'no inertia without'),
])
def test_bad_values_are_refused_by_name(name, args, expected):
    """Each bad value names its parameter, its value and what was expected."""
    with pytest.raises(ParameterError) as err:
        Payload.from_values(*args)
    assert err.value.name == name
    assert expected in str(err.value)


def test_payload_values():
    """Valid values: a point mass, a flat body (a triangle equality), the zero payload."""
    point = Payload.from_values(1.5, (0, 0, 0.1))
    assert point.mass == 1.5 and not point.is_zero
    flat = Payload.from_values(1.0, (0, 0, 0), (0.1, 0.1, 0.2, 0, 0, 0))
    np.testing.assert_array_equal(flat.inertia_matrix(), np.diag([0.1, 0.1, 0.2]))
    assert Payload.zero().is_zero and Payload.zero() == Payload.from_values(0)
    assert PART == Payload.from_values(**{k.split('.')[1]: v for k, v in PART.values().items()})
    with pytest.raises(ValueError):
        PART.com[0] = 1.0                       # a value: its arrays are read-only
    inertia = PART.spatial_inertia()
    assert inertia.mass == 2.0
    np.testing.assert_array_equal(inertia.lever, PART.com)
    np.testing.assert_allclose(inertia.inertia, PART.inertia_matrix(), atol=1e-15)


@pytest.mark.parametrize('model', models(), ids=['almega3', 'almega6', 'ur5'])
def test_model_with_payload(model):
    """The payload is in M, G: its potential energy is that of its centre of mass, the model
    equals the simulator's independent ``add_payload`` for a sphere, and zero restores the
    payload-free body exactly."""
    bare = body_inertias(model)
    rng = np.random.default_rng(1)
    q = rng.uniform(model.position_lower, model.position_upper)
    v = rng.uniform(-1, 1, model.n)
    V0 = model.potential_energy(q)
    M0 = model.mass_matrix(q)
    model.set_payload(PART)
    assert model.payload == PART
    pin.framesForwardKinematics(model.pin_model, model.pin_data, q)
    com = model.pin_data.oMf[model._tool_id].act(PART.com)
    g = model.pin_model.gravity.linear
    assert model.potential_energy(q) - V0 == pytest.approx(-2.0 * g @ com, rel=1e-9)
    # Kinetic energy of the part: 1/2 m |v_com|^2 + 1/2 w^T I w (rotation about its COM).
    pin.forwardKinematics(model.pin_model, model.pin_data, q, v)
    pin.updateFramePlacements(model.pin_model, model.pin_data)
    vel = pin.getFrameVelocity(model.pin_model, model.pin_data, model._tool_id,
                               pin.ReferenceFrame.LOCAL)
    w = vel.angular
    v_com = vel.linear + np.cross(w, PART.com)
    kinetic = 0.5 * 2.0 * v_com @ v_com + 0.5 * w @ PART.inertia_matrix() @ w
    assert 0.5 * v @ (model.mass_matrix(q) - M0) @ v == pytest.approx(kinetic, rel=1e-9)
    # The simulator's plant payload (a sphere) is the same body.
    sphere = Payload.from_values(2.0, PART.com, [0.4 * 2.0 * 0.05 ** 2] * 3 + [0.0] * 3)
    model.set_payload(sphere)        # replaces PART
    expected = add_payload(model, bare, 2.0, PART.com, 0.05)
    for a, b in zip(body_inertias(model), expected):
        np.testing.assert_allclose(a.toDynamicParameters(), b.toDynamicParameters(),
                                   rtol=1e-12, atol=1e-12)
    model.set_payload(Payload.zero())
    assert model.payload.is_zero
    for a, b in zip(body_inertias(model), bare):
        np.testing.assert_array_equal(a.toDynamicParameters(), b.toDynamicParameters())


def test_payload_never_leaks_into_copies():
    """The observer's model and the simulator's plant share their Pinocchio model after
    ``copy()``; a payload set on either leaves the other as it was."""
    plant = RobotModel.from_name('almega16')
    observer = plant.copy()
    q = np.array([0.3, -0.4, 0.5, 0.2, 0.6, -0.1])
    G0 = plant.gravity(q)
    plant.set_payload(PART)
    np.testing.assert_array_equal(observer.gravity(q), G0)
    assert observer.payload.is_zero
    third = plant.copy()
    observer.set_payload(Payload.from_values(1.0, (0, 0, 0.05)))
    np.testing.assert_allclose(third.gravity(q), plant.gravity(q), atol=0)
    assert third.payload == PART
    third.set_payload(Payload.zero())
    np.testing.assert_allclose(third.gravity(q), G0, atol=1e-9)
    assert plant.payload == PART and np.abs(plant.gravity(q) - G0).max() > 1.0


def test_replaced_bodies_keep_the_payload_consistent():
    """After the bodies are replaced by others that include the payload (identified with the
    part held), removing the payload subtracts it from the new bodies."""
    model = RobotModel.from_name('almega16_3axis')
    bare = body_inertias(model)[-1].toDynamicParameters()
    model.set_payload(PART)
    extra = pin.Inertia(0.5, np.array([0.0, 0.0, 0.1]), np.eye(3) * 1e-3)
    j = model.payload_joint()
    model.pin_model = pin.Model(model.pin_model)
    model.pin_model.inertias[j] = model.pin_model.inertias[j] + extra
    model.pin_data = model.pin_model.createData()
    model.set_payload(Payload.zero())
    np.testing.assert_allclose(body_inertias(model)[-1].toDynamicParameters(),
                               bare + extra.toDynamicParameters(), atol=1e-12)


def test_tool_frame_on_the_base_is_refused():
    """A tool frame on the fixed base has no body to carry a payload."""
    model = RobotModel.from_name('almega16_3axis', tool_frame='base_link')
    with pytest.raises(ParameterError, match='tool_frame'):
        model.set_payload(PART)
    with pytest.raises(ParameterError, match='payload'):
        RobotModel.from_name('almega16_3axis').set_payload({'mass': 1.0})
