"""Payload at the tool: validation by name, the model with a payload, and isolation of copies."""

import numpy as np
import pinocchio as pin
import pytest

from almega_fto_ros.core.dynamics.friction import Friction
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.dynamics.payload import Payload
from almega_fto_ros.core.closed_loop import TellPartCycle, run_closed_loop
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.core.sim.plant import add_payload, part_cycle
from almega_fto_ros.core.sim.simulator import Simulator
from almega_fto_ros.core.dynamics.urdf_io import body_inertias
from almega_fto_ros.core.estimation import kernel
from almega_fto_ros.core.estimation.collision import CollisionDetector
from almega_fto_ros.core.estimation.observers import make_observer, OBSERVERS
from almega_fto_ros.core.estimation.stream import EstimationStream, run_stream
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


# --- picks in the simulator, observers told of them ---------------------------------------

#: The part of the tests as ``plant.part.*``, picked at 1 s and placed at 2 s.
PART_PARAMS = {'plant.part.mass': 2.0, 'plant.part.com': [0.03, -0.02, 0.08],
               'plant.part.inertia': [0.004, 0.005, 0.003, 0.0002, 0.0, 0.0],
               'plant.part.times': [1.0, 2.0]}


def test_part_cycle_times_and_validation():
    """The part is held from each pick to the next place; bad values name plant.part.*."""
    cycle = part_cycle(PART_PARAMS)
    assert cycle.part == PART
    assert [cycle.held(t) for t in (0.5, 1.0, 1.5, 2.0, 2.5)] == [False, True, True, False,
                                                                  False]
    assert cycle.next_change(1.0) == 2.0 and cycle.next_change(2.0) == float('inf')
    assert part_cycle({**PART_PARAMS, 'plant.part.mass': 0.0}) is None
    with pytest.raises(ParameterError, match='plant.part.times'):
        part_cycle({**PART_PARAMS, 'plant.part.times': [2.0, 1.0]})
    with pytest.raises(ParameterError, match='plant.part.inertia'):
        part_cycle({**PART_PARAMS, 'plant.part.inertia': [0.1, 0.1, 0.3, 0, 0, 0]})


def test_a_held_part_is_in_the_plant_not_in_the_truth():
    """The simulator's plant carries the part from the pick's interval to the place's; the
    true disturbance leaves it out (zero here), and the plant model's payload follows."""
    model = RobotModel.from_name('almega16_3axis')
    sim = Simulator(model, 1e-3, picks=part_cycle(PART_PARAMS))
    G = model.gravity
    q0 = np.array([0.2, -0.3, 0.5])
    sim.reset(q0)
    held = []
    for k in range(2500):
        s = sim.step(G(sim.q))              # hold against gravity as the plant knows it
        held.append(not model.payload.is_zero)
        assert not s.tau_d.any()
    held = np.array(held)                   # step k integrates (k dt, (k + 1) dt]
    assert not held[:1000].any() and held[1000:2000].all() and not held[2000:].any()


@pytest.fixture(scope='module')
def picked_runs():
    """The paper's Table 1 run (exact plant) with the part picked at 1 s, placed at 2 s:
    per observer form, not told, told at the pick, told 10 ms late, told without the
    re-anchoring (max |tau_hat - tau_d| per joint after 0.5 s)."""
    sc = load_scenario('paper_table1', overrides={'almega_sim': dict(PART_PARAMS,
                                                                     duration=2.2)})
    cycle = part_cycle(sc.values['almega_sim'])
    out = {}
    for name in ('fto_momentum', 'gmo', 'fto_reduced', 'fto_full'):
        for way, teller in (('none', None), ('told', TellPartCycle(cycle)),
                            ('late', TellPartCycle(cycle, 0.01))):
            r = run_closed_loop(sc, [name], teller=teller)
            scored = r.t >= 0.5
            out[name, way] = np.abs(r.tau_hat[name] - r.tau_d)[scored].max(axis=0)
        before = (r.t >= 0.5) & (r.t < 1.0)
        out[name, 'before'] = np.abs(r.tau_hat[name] - r.tau_d)[before].max()
    return out


@pytest.mark.parametrize('name', ['fto_momentum', 'gmo', 'fto_reduced', 'fto_full'])
def test_told_at_the_pick_the_estimate_does_not_move(picked_runs, name):
    """Told at the pick, the error is what it was before the pick (the re-anchoring keeps
    the estimate continuous: measured up to 1.1x, 0.02 N·m); not told, the part reads as
    5-12 N·m of disturbance on joint 2; told 10 ms late, 2.8-5.2 N·m for a moment."""
    told, before = picked_runs[name, 'told'].max(), picked_runs[name, 'before']
    assert told <= 1.5 * before + 1e-3
    assert picked_runs[name, 'none'][1] > 5.0
    assert before < picked_runs[name, 'late'][1] < picked_runs[name, 'none'][1]


# --- the compiled kernel with a payload ------------------------------------------------------

@pytest.mark.skipif(not kernel.available(), reason=kernel.describe())
@pytest.mark.parametrize('model', models(), ids=['almega3', 'almega6', 'ur5'])
def test_kernel_equals_python_with_a_payload(model):
    """The compiled GMO and momentum FTO equal the Python reference with a payload: set before
    the start (the batch path, replay's) and changed while running (picked, replaced,
    placed: the re-anchoring on both sides), to 1e-11 of the largest estimate as
    ``test_kernel.py``; and the part held but not declared shows as a disturbance."""
    n = model.n
    model.friction = Friction.from_params(n, coulomb=3.0, viscous=1.5, epsilon=0.01)
    N = 800
    t = np.arange(N) * 1e-3
    w = 1.0 + 0.5 * np.arange(n)
    q = 0.4 * np.sin(w * t[:, None])
    v = 0.4 * w * np.cos(w * t[:, None])
    a = -0.4 * w * w * np.sin(w * t[:, None])
    plant = model.copy()
    other = Payload.from_values(1.0, [0.0, 0.05, 0.02])
    schedule = {200: PART, 400: other, 600: Payload.zero()}
    tau = np.zeros((N, n))
    for k in range(N):
        if k in schedule:
            plant.set_payload(schedule[k])
        tau[k] = plant.inverse_dynamics(q[k], v[k], a[k])
    for name in ('gmo', 'fto_momentum'):
        py, cc = OBSERVERS[name](model.copy()), make_observer(name, model.copy())
        assert isinstance(cc, kernel.COMPILED[name])
        est_py, est_cc = np.zeros((N, n)), np.zeros((N, n))
        for k in range(N):
            if k in schedule:             # declared after state k - 1, from state k on
                py.set_payload(schedule[k])
                cc.set_payload(schedule[k])
            est_py[k] = py.update(q[k], v[k], tau[k], 1e-3)
            est_cc[k] = cc.update(q[k], v[k], tau[k], 1e-3)
        scale = np.abs(est_py).max()
        np.testing.assert_allclose(est_cc, est_py, rtol=0, atol=1e-11 * max(scale, 1.0))
        assert scale < 0.35    # told: the stream's own error (0.12-0.22 N·m, as without a part)
        # batch path with a payload from the start; not declared, the part is seen
        stamps = (np.arange(N) * 1_000_000).astype(np.int64)
        for declared in (PART, Payload.zero()):
            held = model.copy()
            held.set_payload(PART)
            tau_held = np.array([held.inverse_dynamics(q[k], v[k], a[k]) for k in range(N)])
            results = []
            for make in (OBSERVERS[name], lambda m: make_observer(name, m)):
                m = model.copy()
                m.set_payload(declared)
                det = CollisionDetector(n, 1e3, 2e3)
                if make is not OBSERVERS[name]:
                    det = kernel.CompiledDetector(n, 1e3, 2e3)
                results.append(run_stream(EstimationStream(make(m), det, 1000.0, 0.05),
                                          stamps, q, v, tau_held).tau_hat)
            scale = np.nanmax(np.abs(results[0]))
            np.testing.assert_allclose(results[1], results[0], rtol=0,
                                       atol=1e-11 * max(scale, 1.0))
            assert (scale < 0.35) == (declared == PART)    # not declared: 15 N·m


def test_identify_with_a_declared_tool_writes_the_bodies_without_it():
    """Identified with a tool declared (payload.*), the model keeps it as its payload and the
    URDF gets the bodies without it: loaded again with the same payload, it is the identified
    model (to 1e-9)."""
    from almega_fto_ros.core.dynamics.regressor import model_parameters
    from almega_fto_ros.core.identification import identify
    model, _, t, q, v, tau = arm_recordings.recording('almega')
    tool = Payload.from_values(1.0, [0.0, 0.0, 0.05], [0.002, 0.002, 0.001, 0, 0, 0])
    model = model.copy()
    model.set_payload(tool)
    result = identify(model, t, q, v, tau)
    assert result.model.payload == tool
    back = RobotModel.from_urdf_xml(result.urdf_xml, model.joint_names,
                                    base_frame=model.base_frame, tool_frame=model.tool_frame)
    assert abs(body_inertias(back)[-1].mass - (body_inertias(result.model)[-1].mass - 1.0)) \
        < 1e-9
    back.set_payload(tool)
    np.testing.assert_allclose(model_parameters(back), model_parameters(result.model),
                               atol=1e-9)


def test_tool_plus_part_is_one_rigid_body():
    """``Payload.plus``: the masses add, the centre of mass is the mass-weighted one, and in
    the model the sum equals the tool and the part added one after the other."""
    tool = Payload.from_values(1.0, [0.0, 0.0, 0.05], [0.002, 0.002, 0.001, 0, 0, 0])
    both = tool.plus(PART)
    assert both.mass == 3.0
    np.testing.assert_allclose(both.com, (0.05 * np.array([0, 0, 1.0]) + 2.0 * PART.com) / 3)
    assert tool.plus(Payload.zero()) is tool and Payload.zero().plus(PART) is PART
    model = RobotModel.from_name('almega16_3axis')
    model.set_payload(both)
    combined = body_inertias(model)[-1].toDynamicParameters()
    model.set_payload(Payload.zero())
    expected = (body_inertias(model)[-1].toDynamicParameters() + model._placed(tool)
                + model._placed(PART))
    np.testing.assert_allclose(combined, expected, atol=1e-12)
    Payload.from_values(both.mass, both.com, both.inertia)      # a valid body
