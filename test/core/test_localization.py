"""Contact localization (core/estimation/localization.py) and the sampled collision surfaces
(core/dynamics/geometry.py): each geometry type, the unobservable cases, the cone, inputs.

No compiled path exists for the localization (the Python reference is the only one), so there
is no reference-equality test to run.
"""

import math

import numpy as np
import pinocchio as pin
import pytest

from almega_fto_ros.core.dynamics.geometry import (BodySurface, body_surfaces, sample_box,
                                                   sample_capsule, sample_cylinder, sample_mesh,
                                                   sample_sphere)
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.estimation.localization import ContactLocalizer, cone_fit
from almega_fto_ros.core.sim.contact import ContactBody
from almega_fto_ros.errors import MessageError, ParameterError

#: A 6-axis chain (the Almega's axes: z, y, y, x, y, x) whose last link carries the shape under
#: test; the other links have no collision geometry, so the last body is the only candidate.
CHAIN = '''<?xml version="1.0"?>
<robot name="chain">
  <link name="base_link"/>
  {joints}
  <link name="tool0"/>
  <joint name="tool_joint" type="fixed"><parent link="l6"/><child link="tool0"/>
    <origin xyz="0.3 0 0"/></joint>
</robot>'''
AXES = ['0 0 1', '0 1 0', '0 1 0', '1 0 0', '0 1 0', '1 0 0']
ORIGINS = ['0 0 0', '0 0 0.4', '0 0 0.6', '0.2 0 0', '0.4 0 0', '0.1 0 0']
INERTIAL = ('<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" '
            'iyz="0" izz="0.01"/></inertial>')


def chain_urdf(geometry: str) -> str:
    """Return the chain with ``geometry`` (a URDF <geometry> body) on its last link."""
    parts = []
    for i in range(6):
        parent = 'base_link' if i == 0 else f'l{i}'
        collision = (f'<collision><origin xyz="0.12 0.02 0" rpy="0.3 0.2 0.1"/><geometry>'
                     f'{geometry}</geometry></collision>' if i == 5 else '')
        parts.append(f'<joint name="j{i + 1}" type="revolute"><parent link="{parent}"/>'
                     f'<child link="l{i + 1}"/><origin xyz="{ORIGINS[i]}"/>'
                     f'<axis xyz="{AXES[i]}"/><limit lower="-3" upper="3" effort="100" '
                     f'velocity="3"/></joint>')
        parts.append(f'<link name="l{i + 1}">{INERTIAL}{collision}</link>')
    return CHAIN.format(joints='\n  '.join(parts))


def cube_stl(path, half: float = 0.05) -> str:
    """Write an ASCII STL cube of half side ``half`` [m] (faces counter-clockwise from
    outside) and return its path."""
    v = np.array([[x, y, z] for x in (-half, half) for y in (-half, half)
                  for z in (-half, half)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4),
             (1, 5, 7, 3)]
    lines = ['solid cube']
    for a, b, c, d in quads:
        for tri in ((a, b, c), (a, c, d)):
            p = v[list(tri)]
            n = np.cross(p[1] - p[0], p[2] - p[0])
            n /= np.linalg.norm(n)
            lines.append(f'facet normal {n[0]} {n[1]} {n[2]}\nouter loop')
            lines += [f'vertex {x} {y} {z}' for x, y, z in p]
            lines.append('endloop\nendfacet')
    lines.append('endsolid cube')
    path.write_text('\n'.join(lines))
    return str(path)


Q = np.array([0.3, -0.4, 0.7, 0.5, 0.9, -0.6])


def true_torque(model: RobotModel, q, joint: int, point_local, force_dir, magnitude=80.0):
    """Return (tau = J_c^T F, p [m], F [N]) for a force at ``point_local`` (joint frame) of
    the body of ``joint``, ``force_dir`` given in the joint frame too."""
    pm, pd = model.pin_model, model.pin_data
    jid = pm.getJointId(model.joint_names[joint])
    pin.computeJointJacobians(pm, pd, q)
    M = pd.oMi[jid]
    p = M.act(np.asarray(point_local, dtype=float))
    F = magnitude * (M.rotation @ np.asarray(force_dir, dtype=float))
    J = pin.getJointJacobian(pm, pd, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return (J[:3] - pin.skew(p - M.translation) @ J[3:]).T @ F, p, F


def check_sampling(points, normals, on_surface, spacing):
    """Unit normals, every sample on the surface, no gap wider than the spacing allows."""
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert np.max(np.abs(on_surface(points))) < 1e-9
    return points


@pytest.mark.parametrize('spacing', [0.02, 0.007])
def test_primitive_samples_lie_on_their_surfaces_with_outward_normals(spacing):
    """Box, cylinder, sphere, capsule: each sample on the surface, its normal the outward
    gradient there, and the surface covered (about area / spacing^2 samples)."""
    half = np.array([0.1, 0.05, 0.03])
    p, n = sample_box(half, spacing)
    on_face = np.isclose(np.abs(p), half, atol=1e-12)
    assert on_face.sum(axis=1).min() >= 1 and np.all(np.abs(p) <= half + 1e-12)
    np.testing.assert_allclose(np.abs(n).sum(axis=1), 1.0)
    assert np.all((n * p).sum(axis=1) > 0)
    area = 8 * (half[0] * half[1] + half[1] * half[2] + half[0] * half[2])
    assert 0.7 < len(p) * spacing ** 2 / area < 1.6

    r, h = 0.06, 0.13
    p, n = sample_cylinder(r, h, spacing)
    radial = np.hypot(p[:, 0], p[:, 1])
    side = np.isclose(radial, r, atol=1e-12)
    cap = np.isclose(np.abs(p[:, 2]), h, atol=1e-12)
    assert np.all(side | cap) and np.all(radial <= r + 1e-12)
    np.testing.assert_allclose(n[side], np.column_stack([p[side, :2] / r, 0 * p[side, 2]]),
                               atol=1e-12)
    np.testing.assert_allclose(n[cap & ~side, 2], np.sign(p[cap & ~side, 2]))
    area = 2 * math.pi * r * 2 * h + 2 * math.pi * r * r
    assert 0.7 < len(p) * spacing ** 2 / area < 1.6

    p, n = sample_sphere(0.08, spacing)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 0.08, atol=1e-12)
    np.testing.assert_allclose(n, p / 0.08, atol=1e-12)

    p, n = sample_capsule(0.04, 0.1, spacing)
    axis = np.clip(p[:, 2], -0.1, 0.1)
    d = p - np.column_stack([0 * axis, 0 * axis, axis])
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 0.04, atol=1e-12)
    np.testing.assert_allclose(n, d / 0.04, atol=1e-12)


def test_mesh_samples_cover_a_cube_with_outward_normals(tmp_path):
    """A 12-triangle cube: samples on its faces, normals outward, every face covered and a
    random surface point within a spacing of a sample."""
    half, spacing = 0.05, 0.01
    tri_v = []
    v = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    for a, b, c, d in quads:
        tri_v += [(a, b, c), (a, c, d)]
    p, n = sample_mesh(v, np.array(tri_v), spacing)
    assert np.all(np.isclose(np.abs(p), half, atol=1e-12).any(axis=1))
    assert np.all((n * p).sum(axis=1) > 0)
    rng = np.random.default_rng(3)
    probe = rng.uniform(-half, half, (200, 3))
    axis = rng.integers(0, 3, 200)
    probe[np.arange(200), axis] = half * rng.choice([-1.0, 1.0], 200)
    nearest = np.min(np.linalg.norm(probe[:, None] - p[None], axis=2), axis=1)
    assert nearest.max() < 1.5 * spacing


GEOMETRIES = {
    'box': ('<box size="0.3 0.12 0.08"/>', [0.02, 0.06, 0.01], [0.0, -1.0, 0.1]),
    'cylinder': ('<cylinder radius="0.06" length="0.25"/>', [0.0, 0.06, 0.05],
                 [0.1, -1.0, 0.0]),
    'sphere': ('<sphere radius="0.07"/>', [0.07 / math.sqrt(2), 0.07 / math.sqrt(2), 0.0],
               [-0.7, -0.7, 0.1]),
    # urdfdom does not read <capsule>: the capsule's surface is given to the localizer
    'capsule': (None, [0.0, 0.05, -0.04], [0.0, -1.0, 0.15]),
}


@pytest.mark.parametrize('shape', sorted(GEOMETRIES) + ['mesh'])
def test_each_geometry_type_localizes_the_contact_point_and_force(shape, tmp_path):
    """On each geometry type (URDF box, cylinder, sphere, capsule, an STL mesh) a force
    pushing into the surface of the last link of a 6-axis chain, from the exact torque:
    kind point, that link, the point within 5 mm and the force within 2 %."""
    if shape == 'mesh':
        geometry = f'<mesh filename="{cube_stl(tmp_path / "cube.stl")}"/>'
        local, direction = [0.05, 0.01, -0.02], [-1.0, 0.1, 0.0]
    else:
        geometry, local, direction = GEOMETRIES[shape]
    shape_frame = pin.SE3(pin.rpy.rpyToMatrix(0.3, 0.2, 0.1), np.array([0.12, 0.02, 0.0]))
    surfaces = None
    if geometry is None:
        geometry = '<sphere radius="0.05"/>'
        p, n = sample_capsule(0.05, 0.1, 0.0025)
        surfaces = [None] * 5 + [BodySurface(5, ['l6'], p @ shape_frame.rotation.T
                                             + shape_frame.translation,
                                             n @ shape_frame.rotation.T,
                                             np.zeros(len(p), dtype=int), 0.0025)]
    model = RobotModel.from_urdf_xml(chain_urdf(geometry), None, tool_frame='tool0')
    loc = ContactLocalizer(model, spacing=0.01, surfaces=surfaces)
    assert [s is None for s in loc.surfaces] == [True] * 5 + [False]
    p_local = shape_frame.act(np.array(local))
    d_local = shape_frame.rotation @ (np.array(direction) / np.linalg.norm(direction))
    tau, p, F = true_torque(model, Q, 5, p_local, d_local)
    est = loc.localize(Q, tau, 5)
    assert est.kind == 'point' and est.link == 'l6' and est.joint == 5
    assert np.linalg.norm(est.point - p) < 0.005
    assert np.linalg.norm(est.force - F) < 0.02 * np.linalg.norm(F)
    assert est.residual < 0.02 * np.linalg.norm(tau)
    assert est.rank == 6 and np.linalg.norm(np.cross(est.line_direction, F)) < 1e-6 * 80
    assert float(est.force @ est.normal) < 0       # pushes into the surface


@pytest.fixture(scope='module')
def almega():
    model = RobotModel.from_name('almega16')
    return model, ContactLocalizer(model)


def test_a_contact_before_the_wrist_gives_the_link_only(almega):
    """Contacts on links 3 and 4 of the 6-axis Almega: 3 and 4 joints feel them, fewer than a
    point and a force need: kind link, the right link, no point and no force."""
    model, loc = almega
    for joint, local, direction in ((2, [0.1, 0.1, 0.05], [0, -1, 0]),
                                    (3, [0.15, 0.0, 0.06], [0, 0, -1])):
        tau, p, F = true_torque(model, Q, joint, local, direction)
        est = loc.localize(Q, tau, joint)
        assert est.kind == 'link' and est.joint == joint
        assert f'link_{joint + 1}' in est.links
        assert est.point is None and est.force is None and est.rank < 6
        assert est.spread > loc.ambiguity_radius


def test_a_wrist_singularity_never_gives_a_wrong_point(almega):
    """Link 6 with q5 = 0 (axes 4 and 6 aligned: its Jacobian has rank 5): the wrench is not
    determined; whatever the kind, a reported point is the true one."""
    model, loc = almega
    q = Q.copy()
    q[4] = 0.0
    rng = np.random.default_rng(5)
    surface = loc.surfaces[5]
    for k in rng.choice(len(surface.points), 10, replace=False):
        tau, p, F = true_torque(model, q, 5, surface.points[k], -surface.normals[k], 60.0)
        est = loc.localize(q, tau, 4)
        assert est.rank == 5 or est.joint != 5
        assert est.kind != 'line'
        if est.kind == 'point':
            assert np.linalg.norm(est.point - p) < 0.02


def test_the_panda_meshes_localize_on_the_last_links():
    """The Panda's collision meshes (example-robot-data): contacts on links 6 and 7 from the
    exact torque give the point within 1 cm when determined, and most are."""
    from arm_recordings import nominal
    model = nominal('panda')
    loc = ContactLocalizer(model)
    q = np.array([0.1, -0.6, 0.2, -2.2, 0.3, 1.6, 0.5])
    rng = np.random.default_rng(2)
    points = 0
    for joint in (5, 6):
        s = loc.surfaces[joint]
        for k in rng.choice(len(s.points), 6, replace=False):
            tau, p, F = true_torque(model, q, joint, s.points[k], -s.normals[k], 50.0)
            est = loc.localize(q, tau, joint - 1)
            if est.kind == 'point':
                points += 1
                assert np.linalg.norm(est.point - p) < 0.01
    assert points >= 8


def test_the_cone_never_pulls():
    """cone_fit: where the unconstrained force would pull, the returned one is in the cone;
    inside the cone it is the exact least-squares solution."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(50, 6, 3))
    N = np.einsum('pia,pib->pab', A, A)
    inward = np.tile([0.0, 0.0, 1.0], (50, 1))
    F_true = np.column_stack([rng.normal(0, 0.2, 50), rng.normal(0, 0.2, 50),
                              rng.choice([-1.0, 1.0], 50)])
    tau = np.einsum('pia,pa->pi', A, F_true)
    for i in range(50):
        F, r2 = cone_fit(N[i:i + 1], (A[i].T @ tau[i])[None], float(tau[i] @ tau[i]),
                         inward[i:i + 1], 0.5)
        assert F[0, 2] >= 0 and np.hypot(F[0, 0], F[0, 1]) <= 0.5 * F[0, 2] + 1e-9
        tau2 = float(tau[i] @ tau[i])
        assert r2[0] == pytest.approx(np.sum((A[i] @ F[0] - tau[i]) ** 2), abs=1e-7 * tau2)
        if F_true[i, 2] > 0 and np.hypot(*F_true[i, :2]) <= 0.5:
            np.testing.assert_allclose(F[0], F_true[i], atol=1e-9)


def test_the_surfaces_of_the_almega(almega):
    """Every body of the 6-axis Almega has its URDF collision primitive sampled; the base's
    cylinder (no joint moves it) is left out."""
    model, loc = almega
    assert [s.links for s in loc.surfaces] == [[f'link_{i}'] for i in range(1, 7)]
    assert all(len(s.points) > 100 for s in loc.surfaces)
    fine = body_surfaces(model, 0.005)
    assert len(fine[1].points) > 3 * len(loc.surfaces[1].points)


def test_bad_inputs_and_parameters(almega):
    """Wrong-length or non-finite inputs raise MessageError; bad parameters ParameterError
    naming them; no torque gives kind none."""
    model, loc = almega
    with pytest.raises(MessageError, match='tau_hat'):
        loc.localize(Q, np.zeros(5), 2)
    with pytest.raises(MessageError, match='q'):
        loc.localize(np.full(6, np.nan), np.ones(6), 2)
    with pytest.raises(MessageError, match='isolated'):
        loc.localize(Q, np.ones(6), 6)
    assert loc.localize(Q, np.zeros(6), 2).kind == 'none'
    with pytest.raises(ParameterError, match='localization.friction'):
        ContactLocalizer(model, friction=-1.0, surfaces=loc.fine)
    with pytest.raises(ParameterError, match='localization.spacing'):
        body_surfaces(model, 0.0)


def test_the_contact_body_hits_any_point_of_any_link(almega):
    """contact.offset: the point is the link frame's placement of the offset, and its
    Jacobian the point's (finite differences); the force's torque is J_c^T F."""
    model, _ = almega
    offset = np.array([0.1, 0.05, -0.03])
    body = ContactBody('plane', np.zeros(3), [0, 0, 1.0], frame='link_4', offset=offset)
    p, jv = body.kinematics(Q, model)
    pm, pd = model.pin_model, model.pin_data
    pin.framesForwardKinematics(pm, pd, Q)
    np.testing.assert_allclose(p, pd.oMf[pm.getFrameId('link_4')].act(offset), atol=1e-12)
    eps = 1e-7
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = eps
        p2, _ = body.kinematics(Q + dq, model)
        np.testing.assert_allclose((p2 - p) / eps, jv[:, i], atol=1e-5)
    assert np.all(jv[:, 4:] == 0)
    with pytest.raises(ParameterError, match='contact.offset'):
        ContactBody('plane', np.zeros(3), [0, 0, 1.0], offset=[0.0, 1.0])


def test_a_simulated_push_on_the_flange_is_one_contact_event_at_the_right_point():
    """The contact_links motion on contact_almega16 (exact model, sensor noise): a point of
    link_6's cylinder runs into a plane at 0.1 m/s; the stream's contact events (what replay
    reports, the node's rule) are one event on link_6, its point within 2 cm of the true one
    at the peak and its peak force within 15 % of the true peak."""
    from almega_fto_ros.core import params as P
    from almega_fto_ros.core.analysis.contact_links import ContactCase, case_overrides
    from almega_fto_ros.core.closed_loop import run_closed_loop
    from almega_fto_ros.core.estimation.localization import contact_events
    from almega_fto_ros.core.scenario import build_detector, load_scenario
    model = RobotModel.from_name('almega16')
    q0 = np.array([0.0, 0.3, 0.4, 0.3, 1.0, 0.0])
    case = ContactCase(5, 'link_6', np.array([0.01, 0.0, 0.045]), np.array([0.0, 0.0, 1.0]),
                       3.0)
    over, t_c, speed = case_overrides(model, case, q0)
    assert speed == pytest.approx(0.1 * 3.0 * math.cos(math.asin(0.94)))
    scenario = load_scenario('contact_almega16', over)
    r = run_closed_loop(scenario)
    mag = np.linalg.norm(r.contact_force, axis=1)
    assert mag.max() > 30.0 and abs(r.t[np.argmax(mag > 0)] - t_c) < 0.05
    obs = scenario.values[P.OBSERVER]
    events = contact_events(ContactLocalizer(model), np.round(r.stamp * 1e9).astype(int),
                            r.q, r.tau_hat[r.primary], r.received, build_detector(obs, 6),
                            50.0)
    assert len(events) == 1
    e = events[0]
    assert e['kind'] == 'point' and e['link'] == 'link_6' and e['localizations'] >= 5
    k = int(np.argmin(np.abs(r.t - e['at_s'])))
    assert np.linalg.norm(np.array(e['point']) - r.contact_point[k]) < 0.02
    assert e['peak_force'] == pytest.approx(mag.max(), rel=0.15)


def test_the_cell_index_finds_the_points_within_a_radius():
    """CellIndex.within equals the brute-force search at any query point."""
    from almega_fto_ros.core.dynamics.geometry import CellIndex
    rng = np.random.default_rng(4)
    points = rng.uniform(-0.2, 0.3, (3000, 3))
    index = CellIndex(points, 0.03)
    for p in rng.uniform(-0.25, 0.35, (40, 3)):
        brute = np.flatnonzero(np.linalg.norm(points - p, axis=1) <= 0.03)
        np.testing.assert_array_equal(index.within(p, 0.03), brute)


def test_the_study_chooses_exposed_off_grid_points_and_sums_up(almega):
    """contact_cases: per body the asked number of points x speeds, each at least the
    clearance from every other body and none a sample of the localizer; summary counts the
    criteria as documented."""
    from almega_fto_ros.core.analysis.contact_links import (CaseResult, contact_cases,
                                                            summary)
    model, loc = almega
    q0 = np.array([0.0, 0.3, 0.4, 0.3, 1.0, 0.0])
    cases = contact_cases(loc, q0, [2, 5], 2, [1.5, 3.0], seed=1)
    assert [(c.joint, c.omega) for c in cases] == [(2, 1.5), (2, 3.0)] * 2 + [
        (5, 1.5), (5, 3.0)] * 2
    for c in cases:
        assert np.min(np.linalg.norm(loc.fine[c.joint].points - c.point, axis=1)) > 1e-6
        assert c.link == f'link_{c.joint + 1}'
    z = np.zeros(3)

    def result(observable, kind, link_right, perr, ferr, links=('link_3',)):
        from almega_fto_ros.core.estimation.localization import ContactEstimate
        est = ContactEstimate(kind, links[-1], 2, links=list(links))
        return CaseResult(cases[0], observable, True, est, z, z, 0.1, link_right, perr, ferr)
    nan = float('nan')
    both = ('link_3', 'link_4')
    results = [result(True, 'point', True, 0.01, 0.05), result(True, 'point', True, 0.03, 0.2),
               result(True, 'link', False, nan, nan, both),
               result(False, 'point', True, 0.08, 0.0),
               result(False, 'link', False, nan, nan, ('link_4',))]
    assert [r.ambiguous for r in results] == [False, False, True, False, False]
    assert [r.link_wrong for r in results] == [False] * 4 + [True]
    s = summary(results)
    assert s['observable'] == 3 and s['observable_point'] == 2
    assert s['link_right'] == pytest.approx(200 / 3)
    assert s['point_median'] == pytest.approx(0.02)
    assert s['force_within_10'] == pytest.approx(100 / 3)
    assert s['unobservable_as_point'] == 1 and s['wrong_points'] == 1
    assert s['link_right_all'] == pytest.approx(60.0)
    assert s['wrong_links'] == 1 and s['ambiguous'] == s['ambiguous_observable'] == 1


def test_a_wrist_contact_mimicked_by_the_forearm_lists_both_links(almega):
    """The estimate of a study contact on the Almega's wrist housing (link_5, 180 N nearly
    through axis 5: 0.1 N·m on joint 5, under the estimate's error) is explained as well by a
    forearm point: the localizer must list link_5, the true link, among the links (the
    coarse grid's error, |F| times half its spacing, once hid it and the forearm came alone:
    a wrong link), and name no point off link_5."""
    _, loc = almega
    q = [1e-4, 0.3076, 0.3968, 0.2933, 0.9849, 0.0016]
    tau_hat = [-10.60, -110.54, -12.23, -0.59, -0.09, -0.13]
    est = loc.localize(q, tau_hat, 2)
    assert 'link_5' in est.links and est.link in est.links
    assert est.kind != 'point' or est.link == 'link_5'
    for link in est.links:      # every link listed holds a point within the margin
        assert link in ('link_4', 'link_5')


def test_the_cone_fit_residual_is_the_residual_of_its_force(almega):
    """Wherever N = J_c J_c^T is nearly singular (the Almega's link_2, moved by two joints),
    the residual cone_fit returns is |tau - J_c^T F| of the force it returns: the short form
    tau2 - F.b, true only for an exact solve, gave 0 N·m at points of link_2 for a residual
    of 5 N·m (a study contact on link_3 then named link_2, a wrong link)."""
    model, loc = almega
    q = np.array([0.0, 0.31, 0.40, 0.29, 0.98, 0.0])
    tau = np.array([93.81, -1.23, 0.15, -0.07, 0.04, -0.18])
    pm, pd = model.pin_model, model.pin_data
    pin.computeJointJacobians(pm, pd, q)
    J = pin.getJointJacobian(pm, pd, pm.getJointId(model.joint_names[1]),
                             pin.ReferenceFrame.LOCAL)
    v, w, s = J[:3, :2], J[3:, :2], loc.fine[1]
    Jc = v[None] + np.cross(w.T[None, :, :], s.points[:, None, :]).transpose(0, 2, 1)
    F, r2 = cone_fit(np.einsum('pai,pbi->pab', Jc, Jc), np.einsum('pai,i->pa', Jc, tau[:2]),
                     float(tau @ tau), -s.normals, 0.5)
    direct = np.sum((tau[:2] - np.einsum('pai,pa->pi', Jc, F)) ** 2, axis=1) + tau[2:] @ tau[2:]
    np.testing.assert_allclose(np.sqrt(r2), np.sqrt(direct), atol=1e-6)
    assert np.sqrt(r2).min() > 0.24        # |tau| beyond joint 2 and the best fit of joint 2


@pytest.mark.parametrize('link, q, tau_hat, point, force, observable', [
    # the wrist housing, 180 N nearly through axis 5 (0.12 N·m on joint 5): a forearm point
    # explains the exact torque as well; the estimate lists link_5 among its links
    ('link_5', [1e-4, 0.3076, 0.3968, 0.2933, 0.9849, 0.0016],
     [-10.60, -110.54, -12.23, -0.59, -0.09, -0.13], [0.9410, -0.0147, 0.5460],
     [-117.13, -8.91, 136.33], False),
    # the flange's end face, 66 N off axis 6: the point is determined and found
    ('link_6', [0.0049, 0.2995, 0.3995, 0.2665, 0.9794, -0.0141],
     [-55.44, 7.05, 6.85, -4.87, -0.78, -0.09], [0.8941, 0.0676, 0.5226],
     [-3.25, -63.59, -16.07], True)])
def test_observable_means_no_other_body_explains_the_exact_torque(almega, link, q, tau_hat,
                                                                  point, force, observable):
    """evaluate_case (one sample: the study's peak): a contact is observable only when no
    point of any body, the bodies before the true one included, explains the exact torque as
    well; the estimate never names a wrong link (two study contacts, contact_links.yaml)."""
    from almega_fto_ros.core.analysis.contact_links import ContactCase, evaluate_case
    _, loc = almega
    joint = int(link[-1]) - 1
    case = ContactCase(joint, link, np.zeros(3), np.array([0.0, 0.0, 1.0]), 1.5)
    threshold = np.array([4.14, 3.6, 1.58, 2.0, 2.0, 1.5])
    r = evaluate_case(case, loc, np.array([q]), np.array([q]), np.array([tau_hat]),
                      np.array([force]), np.array([point]), threshold, 0.05)
    assert r.observable is observable and not r.link_wrong
    if observable:
        assert r.link_right and r.estimate.kind == 'point' and r.point_error < 0.005
        assert abs(r.force_error) < 0.03
    else:
        assert r.ambiguous and 'link_4' in r.estimate.links


def test_contact_links_refuses_a_too_short_identification_run(capsys):
    """contact_links --observer-model identified (the default) with a 5 s excitation run:
    exit status 2 and an error naming the option, before any run."""
    from almega_fto_ros.cli import contact_links
    assert contact_links.main(['--identification-duration', '5', '--points', '1']) == 2
    err = capsys.readouterr().err
    assert '--identification-duration' in err and '>= 10' in err


def test_the_reported_link_is_always_among_the_links(almega):
    """Random contacts on links 3 to 6 of the Almega (as the bench draws them, 0.2 N·m of
    noise): every estimate lists its own link in ``links`` (the refined best point of a body
    is within the limit; the coarse samples alone once left ``links`` empty)."""
    model, loc = almega
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(0.5 * model.position_lower, 0.5 * model.position_upper)
        j = int(rng.integers(2, model.n))
        s = loc.fine[j]
        k = int(rng.integers(len(s.points)))
        tau, _, _ = true_torque(model, q, j, s.points[k], -s.normals[k], 60.0)
        est = loc.localize(q, tau + rng.normal(0.0, 0.2, model.n), j - 1)
        assert est.kind != 'none' and est.link in est.links, (est.kind, est.link, est.links)
