"""The contact body (core/sim/contact.py): geometry, force law, its torque in the simulator,
parameters, and the contact metrics."""

import numpy as np
import pytest

from almega_fto_ros.core import params as P
from almega_fto_ros.core.sim.contact import (BODY_REGIONS, ContactBody, contact_from_params,
                                             contact_metrics)
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.sim.simulator import Simulator
from almega_fto_ros.errors import ParameterError


@pytest.fixture(scope='module')
def arm():
    """The paper's 3-axis model."""
    return RobotModel.from_name('almega16_3axis')


Q0 = np.array([0.2, 0.3, 0.5])


def test_plane_force_is_spring_plus_damper_along_the_normal(arm):
    """A plane 5 mm behind the tool point: F = (k delta + d delta_dot) n, delta = 5 mm."""
    p = arm.tool_position(Q0)
    n = np.array([1.0, 0.0, 0.0])
    body = ContactBody('plane', p + 0.005 * n, n, stiffness=4e4, damping=200.0)
    v = np.array([0.1, -0.2, 0.3])
    state, tau = body.evaluate(Q0, v, arm)
    rate = -float(n @ (arm.tool_jacobian(Q0)[:3] @ v))
    assert state.penetration == pytest.approx(0.005, abs=1e-12)
    assert state.penetration_rate == pytest.approx(rate, rel=1e-12)
    assert state.force == pytest.approx((4e4 * 0.005 + 200.0 * rate) * n, rel=1e-12)
    np.testing.assert_allclose(state.point, p, atol=1e-12)
    np.testing.assert_allclose(tau, arm.tool_jacobian(Q0)[:3].T @ state.force, rtol=1e-12)


def test_no_force_outside_and_no_pull_when_leaving_fast(arm):
    """Outside the body the force is zero; a fast retreat never makes it pull."""
    p = arm.tool_position(Q0)
    n = np.array([0.0, 0.0, 1.0])
    outside = ContactBody('plane', p - 0.01 * n, n, stiffness=4e4, damping=200.0)
    state, tau = outside.evaluate(Q0, np.zeros(3), arm)
    assert state.penetration == pytest.approx(-0.01, abs=1e-12) and not tau.any()
    inside = ContactBody('plane', p + 1e-4 * n, n, stiffness=4e4, damping=1e4)
    jv = arm.tool_jacobian(Q0)[:3]
    v_out = np.linalg.lstsq(jv, 1.0 * n, rcond=None)[0]   # the tool leaves at 1 m/s
    state, tau = inside.evaluate(Q0, v_out, arm)
    assert state.penetration > 0 and state.magnitude == 0.0 and not tau.any()


def test_sphere_pushes_radially(arm):
    """A sphere whose surface is 3 mm past the tool: F = k 3 mm along (p - c) / |p - c|."""
    p = arm.tool_position(Q0)
    u = np.array([0.0, 0.6, 0.8])
    body = ContactBody('sphere', p - 0.2 * u, radius=0.203, stiffness=2.5e4)
    state, _ = body.evaluate(Q0, np.zeros(3), arm)
    assert state.penetration == pytest.approx(0.003, abs=1e-12)
    np.testing.assert_allclose(state.force, 2.5e4 * 0.003 * u, atol=1e-9)


def test_a_chosen_frame_is_the_contact_point(arm):
    """contact.frame names the link whose origin touches: its torque spares distal joints."""
    frame = arm.pin_model.frames[arm.pin_model.getFrameId('link_2')].name
    body = ContactBody('plane', np.array([10.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                       frame=frame)
    state, _ = body.evaluate(Q0, np.zeros(3), arm)
    assert state.penetration > 9.0
    _, tau = body.evaluate(Q0, np.zeros(3), arm)
    assert tau[2] == pytest.approx(0.0, abs=1e-9)   # a force on link 2 moves joints 1-2 only


def test_simulator_reports_contact_and_counts_it_in_tau_d(arm):
    """The arm at rest pressed 2 mm into a plane: tau_d is J^T F and the sample carries F."""
    model = arm.copy()
    p = model.tool_position(Q0)
    n = np.array([-1.0, 0.0, 0.0])
    body = ContactBody('plane', p + 0.002 * n, n, stiffness=4e4, damping=0.0)
    sim = Simulator(model, 1e-3, contact=body)
    s = sim.reset(Q0)
    assert s.contact.penetration == pytest.approx(0.002, abs=1e-12)
    np.testing.assert_allclose(s.tau_d, model.tool_jacobian(Q0)[:3].T @ (80.0 * n),
                               rtol=1e-9)
    # a gravity-compensated arm is pushed out: the force falls as the arm yields
    for _ in range(20):
        s = sim.step(model.gravity(sim.q))
    assert s.contact.magnitude < 80.0


def test_contact_energy_is_not_created(arm):
    """No gravity, no friction, no damping: kinetic + spring energy is conserved (1e-5)."""
    model = RobotModel.from_name('almega16_3axis')
    model.set_gravity([0.0, 0.0, 0.0])
    p = model.tool_position(Q0)
    n = np.array([-1.0, 0.0, 0.0])
    body = ContactBody('plane', p + 0.001 * n, n, stiffness=4e4, damping=0.0)
    sim = Simulator(model, 1e-4, contact=body, enforce_joint_limits=False)
    sim.reset(Q0)

    def energy():
        st, _ = body.evaluate(sim.q, sim.v, model)
        return model.kinetic_energy(sim.q, sim.v) + 0.5 * 4e4 * max(st.penetration, 0.0) ** 2

    e0 = energy()
    for _ in range(2000):
        sim.step(np.zeros(3))
    assert abs(energy() - e0) / e0 < 1e-5


def test_params_build_the_region_stiffness_and_refuse_bad_values():
    """contact.stiffness 0 takes the region's Table A.3 constant; bad values are named."""
    values = P.with_defaults(P.SIM, {'contact.enabled': True})
    body = contact_from_params(values)
    assert body.stiffness == BODY_REGIONS['lower_arm'].stiffness == 4.0e4
    with pytest.raises(ParameterError, match='contact.stiffness'):
        contact_from_params({**values, 'contact.region': ''})
    for name, bad in (('contact.shape', 'cube'), ('contact.damping', -1.0),
                      ('contact.region', 'knee'), ('contact.radius', 0.0)):
        with pytest.raises(ParameterError, match=name):
            P.with_defaults(P.SIM, {'contact.enabled': True, name: bad})
    with pytest.raises(ParameterError, match='contact.normal'):
        contact_from_params({**values, 'contact.normal': [0.0, 0.0, 0.0]})
    with pytest.raises(ParameterError, match='contact.frame'):
        contact_from_params({**values, 'contact.frame': 'no_such_link'}).evaluate(
            Q0, np.zeros(3), RobotModel.from_name('almega16_3axis'))
    assert contact_from_params(P.with_defaults(P.SIM, {})) is None


def test_contact_metrics_of_a_triangle():
    """A 1 s triangle of 100 N peak: impulse 50 N·s, duration 1 s, flag delay measured."""
    t = np.arange(0, 3.0005, 0.001)
    mag = np.clip(100.0 - 200.0 * np.abs(t - 1.5), 0.0, None)
    force = np.column_stack([mag, 0 * t, 0 * t])
    flag = t >= 1.01
    m = contact_metrics(t, force, mag / 4e4, flag, 0.0)
    assert m.peak_force == pytest.approx(100.0, rel=1e-6)
    assert m.impulse == pytest.approx(50.0, rel=1e-4)
    assert m.duration == pytest.approx(0.999, abs=1.5e-3)
    assert m.onset == pytest.approx(1.001, abs=1e-9)
    assert m.detection_delay == pytest.approx(0.009, abs=1e-9)
    assert m.penetration == pytest.approx(100.0 / 4e4, rel=1e-6)


def test_a_run_saves_the_contact_and_the_reaction(tmp_path):
    """simulate's time series carry the contact's ground truth and the reaction state."""
    from almega_fto_ros.core.closed_loop import run_closed_loop
    from almega_fto_ros.core.scenario import load_scenario
    result = run_closed_loop(load_scenario('contact'), duration=0.05)
    data = np.load(result.save(tmp_path / 'run.npz'))
    assert data['contact_force'].shape == (51, 3) and data['penetration'].shape == (51,)
    np.testing.assert_array_equal(data['contact_point'], result.contact_point)
    assert data['penetration'][0] < 0 and not data['reaction_mode'].any()
