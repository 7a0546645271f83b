"""Checks of the Almega 16 robot descriptions in ``urdf/``.

The six-axis model (``almega16.urdf``) and the paper's three-axis research model
(``almega16_3axis.urdf``) are written by ``urdf/generate_almega16.py``; these tests check the
files against the generator, the paper's data (masses, ranges of axes 1-3), physical validity,
the ROS-Industrial frame conventions, and that the three-axis model is the six-axis model with
joints 4-6 locked at zero.
"""

import importlib.util
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

URDF_DIR = Path(__file__).resolve().parents[2] / 'urdf'
SIX_AXIS = URDF_DIR / 'almega16.urdf'
THREE_AXIS = URDF_DIR / 'almega16_3axis.urdf'
GENERATOR = URDF_DIR / 'generate_almega16.py'
CHECK_URDF = Path(sys.executable).parent / 'check_urdf'

#: Paper, section 2: m0 (fixed base) ... m6, kg.
PAPER_MASSES = {
    'base_link': 100.0, 'link_1': 67.0, 'link_2': 52.0, 'link_3': 16.0,
    'link_4': 10.0, 'link_5': 4.0, 'link_6': 1.0,
}
#: Paper, section 2: ranges of axes 1-3, degrees.
PAPER_RANGES_DEG = {'joint_1': (-135.0, 135.0), 'joint_2': (-135.0, 135.0),
                    'joint_3': (-45.0, 90.0)}
ARM_JOINTS = ['joint_1', 'joint_2', 'joint_3']
WRIST_JOINTS = ['joint_4', 'joint_5', 'joint_6']
TOL = 1e-9


def _load_generator():
    """Import ``urdf/generate_almega16.py`` as a module (it is not part of the package).

    Bytecode writing is switched off meanwhile so no ``urdf/__pycache__`` appears.
    """
    spec = importlib.util.spec_from_file_location('generate_almega16', GENERATOR)
    module = importlib.util.module_from_spec(spec)
    saved, sys.dont_write_bytecode = sys.dont_write_bytecode, True
    try:
        spec.loader.exec_module(module)
    finally:
        sys.dont_write_bytecode = saved
    return module


def _model(path: Path) -> pin.Model:
    """Build the Pinocchio model of a URDF file (fixed base)."""
    return pin.buildModelFromUrdf(str(path))


def _joint_ids(model: pin.Model, names) -> list:
    """Return the Pinocchio joint ids of ``names``, failing if one is missing."""
    ids = []
    for name in names:
        assert model.existJointName(name), f'{name} missing'
        ids.append(model.getJointId(name))
    return ids


def _random_configurations(model: pin.Model, count: int, seed: int) -> list:
    """Return ``count`` seeded configurations drawn uniformly within the joint limits."""
    rng = np.random.default_rng(seed)
    return [rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
            for _ in range(count)]


def _inertia_tensor(inertia: ET.Element) -> np.ndarray:
    """Return the 3x3 tensor of a URDF ``<inertia>`` element."""
    a = {k: float(inertia.get(k, '0')) for k in ('ixx', 'ixy', 'ixz', 'iyy', 'iyz', 'izz')}
    return np.array([[a['ixx'], a['ixy'], a['ixz']],
                     [a['ixy'], a['iyy'], a['iyz']],
                     [a['ixz'], a['iyz'], a['izz']]])


def _assert_physical(name: str, mass: float, tensor: np.ndarray) -> None:
    """Assert positive mass, a symmetric positive-definite tensor and the triangle inequality."""
    assert mass > 0.0, f'{name}: mass {mass}'
    assert np.allclose(tensor, tensor.T, atol=1e-12), f'{name}: tensor not symmetric'
    moments = np.linalg.eigvalsh(tensor)
    assert moments.min() > 0.0, f'{name}: principal moments {moments} not all positive'
    for i in range(3):
        others = moments.sum() - moments[i]
        assert moments[i] <= others * (1.0 + 1e-12), (
            f'{name}: principal moments {moments} violate the triangle inequality')


def _worst_gravity(model: pin.Model) -> np.ndarray:
    """Return max |G(q)| per joint over a grid of the six-axis ranges (q1, q6 do not matter).

    The grid covers q2, q3 at 3 deg steps including the range ends, q5 at 10 deg steps and
    q4 in {0, 90 deg}; 5 000 seeded random configurations within all limits are added.
    """
    data = model.createData()
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    q2s = np.linspace(lo[1], hi[1], 91)
    q3s = np.linspace(lo[2], hi[2], 46)
    q5s = np.linspace(lo[4], hi[4], 29)
    worst = np.zeros(model.nv)
    q = np.zeros(model.nq)
    for q4 in (0.0, math.pi / 2.0):
        q[3] = q4
        for q2 in q2s:
            q[1] = q2
            for q3 in q3s:
                q[2] = q3
                for q5 in q5s:
                    q[4] = q5
                    worst = np.maximum(worst, np.abs(
                        pin.computeGeneralizedGravity(model, data, q)))
    for qr in _random_configurations(model, 5000, seed=7):
        worst = np.maximum(worst, np.abs(pin.computeGeneralizedGravity(model, data, qr)))
    return worst


def test_expected_files_present():
    """Both URDFs and their generator exist in ``urdf/``."""
    for path in (SIX_AXIS, THREE_AXIS, GENERATOR):
        assert path.is_file(), f'missing {path}'


@pytest.mark.parametrize('path', sorted(URDF_DIR.glob('*.urdf')), ids=lambda p: p.name)
def test_check_urdf_accepts(path):
    """``check_urdf`` (urdfdom, next to the Python interpreter) parses every ``urdf/*.urdf``."""
    if not CHECK_URDF.is_file():
        pytest.skip(f'check_urdf not found next to {sys.executable} (expected {CHECK_URDF}); '
                    'install urdfdom tools into this environment')
    result = subprocess.run([str(CHECK_URDF), str(path)], capture_output=True, text=True,
                            timeout=60, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Successfully Parsed XML' in result.stdout, result.stdout


def test_committed_files_equal_generator_output():
    """The committed URDFs are exactly what ``urdf/generate_almega16.py`` writes (no drift)."""
    gen = _load_generator()
    assert set(gen.OUTPUTS) == {SIX_AXIS.name, THREE_AXIS.name}
    for fname, three_axis in gen.OUTPUTS.items():
        committed = (URDF_DIR / fname).read_text(encoding='utf-8')
        assert committed == gen.render(three_axis), (
            f'{fname} is out of date: run python3 urdf/generate_almega16.py')


@pytest.mark.parametrize('path', [SIX_AXIS, THREE_AXIS], ids=lambda p: p.name)
def test_link_masses_match_paper(path):
    """Each link carries the paper's mass m0 ... m6 and the XML total is 250 kg."""
    root = ET.parse(path).getroot()
    masses = {link.get('name'): float(link.find('inertial/mass').get('value'))
              for link in root.findall('link') if link.find('inertial') is not None}
    assert masses == PAPER_MASSES
    assert sum(masses.values()) == pytest.approx(250.0, abs=1e-12)


@pytest.mark.parametrize('path', [SIX_AXIS, THREE_AXIS], ids=lambda p: p.name)
def test_total_mass_in_pinocchio(path):
    """Pinocchio holds all 250 kg: the fixed base_link's 100 kg on the universe body.

    ``pin.computeTotalMass`` sums the bodies of joints 1 ... n only, so it reports the moving
    150 kg; adding ``model.inertias[0]`` (the universe, which receives the root link) gives the
    paper's total.
    """
    model = _model(path)
    assert model.inertias[0].mass == pytest.approx(PAPER_MASSES['base_link'], abs=1e-12)
    assert pin.computeTotalMass(model) == pytest.approx(150.0, abs=1e-12)
    total = sum(inertia.mass for inertia in model.inertias)
    assert total == pytest.approx(250.0, abs=1e-12)


def test_three_axis_lumps_wrist_onto_link_3():
    """In the three-axis model the wrist masses (10 + 4 + 1 kg) merge onto link_3 (16 kg)."""
    model = _model(THREE_AXIS)
    assert model.nq == 3
    joint_3 = model.getJointId('joint_3')
    assert model.inertias[joint_3].mass == pytest.approx(31.0, abs=1e-12)


@pytest.mark.parametrize('path', [SIX_AXIS, THREE_AXIS], ids=lambda p: p.name)
def test_arm_joint_limits_equal_paper(path):
    """Axes 1-3 have the paper's ranges (+/-135, +/-135, -45 ... +90 deg) in radians."""
    model = _model(path)
    for jid, name in zip(_joint_ids(model, ARM_JOINTS), ARM_JOINTS):
        idx = model.joints[jid].idx_q
        lower, upper = (math.radians(v) for v in PAPER_RANGES_DEG[name])
        assert model.lowerPositionLimit[idx] == pytest.approx(lower, abs=1e-12), name
        assert model.upperPositionLimit[idx] == pytest.approx(upper, abs=1e-12), name


def test_joint_names_types_and_axes():
    """Joints follow ROS-Industrial naming; axes: 1 about z, 2 and 3 about y, 4 x, 5 y, 6 x.

    In the three-axis model only joint_1 ... joint_3 move; joint_4 ... joint_6 remain as
    fixed-joint frames.
    """
    six = _model(SIX_AXIS)
    assert list(six.names)[1:] == ARM_JOINTS + WRIST_JOINTS
    kinds = [joint.shortname() for joint in six.joints][1:]
    assert kinds == ['JointModelRZ', 'JointModelRY', 'JointModelRY',
                     'JointModelRX', 'JointModelRY', 'JointModelRX']
    three = _model(THREE_AXIS)
    assert list(three.names)[1:] == ARM_JOINTS
    for name in WRIST_JOINTS:
        assert three.existFrame(name)
        assert three.frames[three.getFrameId(name)].type == pin.FrameType.FIXED_JOINT


@pytest.mark.parametrize('path', [SIX_AXIS, THREE_AXIS], ids=lambda p: p.name)
def test_required_frames_exist(path):
    """``base_link``, ``base``, ``tool0`` and the ``joint_6-tool0`` joint frame exist."""
    model = _model(path)
    for name in ('base_link', 'base', 'tool0', 'joint_6-tool0'):
        assert model.existFrame(name), f'{path.name}: frame {name} missing'
    root = ET.parse(path).getroot()
    tool_joint = [j for j in root.findall('joint') if j.get('name') == 'joint_6-tool0']
    assert len(tool_joint) == 1 and tool_joint[0].get('type') == 'fixed'
    assert tool_joint[0].find('parent').get('link') == 'link_6'
    assert tool_joint[0].find('child').get('link') == 'tool0'


@pytest.mark.parametrize('path', [SIX_AXIS, THREE_AXIS], ids=lambda p: p.name)
def test_link_inertias_physically_valid(path):
    """Every URDF link inertia is positive definite and satisfies the triangle inequality.

    Checked on the XML (every link, wrist links included) and on Pinocchio's bodies (after
    fixed-joint merging, e.g. link_3 with the wrist lumped onto it in the three-axis model).
    """
    root = ET.parse(path).getroot()
    for link in root.findall('link'):
        inertial = link.find('inertial')
        if inertial is None:
            continue
        _assert_physical(link.get('name'), float(inertial.find('mass').get('value')),
                         _inertia_tensor(inertial.find('inertia')))
    model = _model(path)
    for name, inertia in zip(model.names, model.inertias):
        _assert_physical(f'pinocchio body {name}', inertia.mass, np.array(inertia.inertia))


@pytest.mark.parametrize('path', [SIX_AXIS, THREE_AXIS], ids=lambda p: p.name)
def test_visual_and_collision_on_every_massive_link(path):
    """Every link with mass has a primitive (box or cylinder) visual and collision geometry."""
    root = ET.parse(path).getroot()
    for link in root.findall('link'):
        if link.find('inertial') is None:
            continue
        for tag in ('visual', 'collision'):
            geometry = link.find(f'{tag}/geometry')
            assert geometry is not None, f"{link.get('name')}: no {tag}"
            shapes = [child.tag for child in geometry]
            assert shapes in (['box'], ['cylinder']), f"{link.get('name')} {tag}: {shapes}"


def test_three_axis_equals_reduced_six_axis():
    """The three-axis URDF equals the six-axis one with joint_4 ... joint_6 locked at 0.

    On 20 seeded random configurations within the limits, M(q) (``pin.crba``, symmetrised),
    G(q) and the tool0 placement agree to 1e-9 between the three-axis model, the six-axis
    model reduced by ``pin.buildReducedModel``, and the arm block of the full six-axis model
    at q4 = q5 = q6 = 0.
    """
    three = _model(THREE_AXIS)
    six = _model(SIX_AXIS)
    reduced = pin.buildReducedModel(six, _joint_ids(six, WRIST_JOINTS), pin.neutral(six))
    assert reduced.nq == three.nq == 3
    assert list(reduced.names) == list(three.names)
    np.testing.assert_allclose(reduced.lowerPositionLimit, three.lowerPositionLimit, atol=0)
    np.testing.assert_allclose(reduced.upperPositionLimit, three.upperPositionLimit, atol=0)
    data3, datar, data6 = three.createData(), reduced.createData(), six.createData()
    tool3, toolr, tool6 = (m.getFrameId('tool0') for m in (three, reduced, six))

    def sym(mat):
        upper = np.triu(mat)
        return upper + np.triu(mat, 1).T

    for q in _random_configurations(three, 20, seed=20210625):
        q6 = np.concatenate([q, np.zeros(3)])
        m3 = sym(pin.crba(three, data3, q))
        mr = sym(pin.crba(reduced, datar, q))
        m6 = sym(pin.crba(six, data6, q6))[:3, :3]
        np.testing.assert_allclose(m3, mr, rtol=0, atol=TOL)
        np.testing.assert_allclose(m3, m6, rtol=0, atol=TOL)
        g3 = pin.computeGeneralizedGravity(three, data3, q)
        np.testing.assert_allclose(g3, pin.computeGeneralizedGravity(reduced, datar, q),
                                   rtol=0, atol=TOL)
        np.testing.assert_allclose(g3, pin.computeGeneralizedGravity(six, data6, q6)[:3],
                                   rtol=0, atol=TOL)
        for model, data, fid, qq in ((three, data3, tool3, q), (reduced, datar, toolr, q),
                                     (six, data6, tool6, q6)):
            pin.framesForwardKinematics(model, data, qq)
        np.testing.assert_allclose(data3.oMf[tool3].homogeneous, datar.oMf[toolr].homogeneous,
                                   rtol=0, atol=TOL)
        np.testing.assert_allclose(data3.oMf[tool3].homogeneous, data6.oMf[tool6].homogeneous,
                                   rtol=0, atol=TOL)


def test_zero_configuration_and_directions():
    """At q = 0 the upper arm is vertical and the forearm points forward; tool0 z is along +x.

    Elbow (axis 3) at (0.35, 0, 0.28 + 0.65); tool0 at 0.35 + 0.47 + 0.10 m forward, z out of
    the flange (world +x). A small positive joint_2 moves the elbow forward (+x); a small
    positive joint_3 lowers the tool.
    """
    model = _model(SIX_AXIS)
    data = model.createData()
    q = np.zeros(model.nq)
    pin.framesForwardKinematics(model, data, q)
    elbow = data.oMi[model.getJointId('joint_3')].translation
    np.testing.assert_allclose(elbow, [0.35, 0.0, 0.93], atol=1e-12)
    wrist = data.oMi[model.getJointId('joint_5')].translation
    np.testing.assert_allclose(wrist, [0.82, 0.0, 0.93], atol=1e-12)
    tool = data.oMf[model.getFrameId('tool0')]
    np.testing.assert_allclose(tool.translation, [0.92, 0.0, 0.93], atol=1e-12)
    np.testing.assert_allclose(tool.rotation[:, 2], [1.0, 0.0, 0.0], atol=1e-12)
    q[1] = 0.1
    pin.framesForwardKinematics(model, data, q)
    assert data.oMi[model.getJointId('joint_3')].translation[0] > 0.35
    q[1], q[2] = 0.0, 0.1
    pin.framesForwardKinematics(model, data, q)
    assert data.oMf[model.getFrameId('tool0')].translation[2] < 0.93


def test_three_axis_tool_jacobian_not_singular_at_zero():
    """At q = 0 the linear part of the three-axis tool0 Jacobian has full rank.

    The wrist centre is 0.82 m off axis 1 and the elbow is bent 90 deg, so the smallest
    singular value is far from zero (required > 0.1 m).
    """
    model = _model(THREE_AXIS)
    data = model.createData()
    q = np.zeros(model.nq)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    jac = pin.getFrameJacobian(model, data, model.getFrameId('tool0'),
                               pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    singular = np.linalg.svd(jac[:3, :], compute_uv=False)
    assert singular.min() > 0.1, singular


def test_effort_limits_exceed_worst_gravity():
    """Every effort limit is at least twice the worst-case gravity torque within the ranges.

    Also checks that the worst-case figures quoted in the URDF comments (generator table
    ``WORST_GRAVITY``, e.g. about 405 N m on joint_2) match a fresh grid search, and that the
    quoted largest joint_1 inertia ``M11_MAX`` matches too.
    """
    gen = _load_generator()
    model = _model(SIX_AXIS)
    worst = _worst_gravity(model)
    names = ARM_JOINTS + WRIST_JOINTS
    for i, name in enumerate(names):
        assert model.effortLimit[i] >= 2.0 * worst[i], (
            f'{name}: effort {model.effortLimit[i]} < 2 x worst gravity {worst[i]:.1f} N m')
        quoted = gen.WORST_GRAVITY[name]
        # The grid max is a lower bound of the true max, within ~0.2 N m of it here; the
        # quoted figure is the refined max rounded to 0.1 N m (0.01 for the wrist).
        assert quoted - 0.5 <= worst[i] <= quoted + 0.06, (
            f'{name}: quoted worst gravity {quoted} N m, grid search {worst[i]:.3f} N m')
    assert worst[1] > 300.0  # several hundred N m on axis 2, as expected for these masses
    data = model.createData()
    m11 = 0.0
    for q2 in np.linspace(model.lowerPositionLimit[1], model.upperPositionLimit[1], 91):
        for q3 in np.linspace(model.lowerPositionLimit[2], model.upperPositionLimit[2], 46):
            q = np.array([0.0, q2, q3, 0.0, 0.0, 0.0])
            m11 = max(m11, pin.crba(model, data, q)[0, 0])
    assert gen.M11_MAX - 0.5 <= m11 <= gen.M11_MAX + 0.06


@pytest.mark.parametrize('path', [SIX_AXIS, THREE_AXIS], ids=lambda p: p.name)
def test_limits_positive_and_consistent(path):
    """Effort and velocity limits are positive and identical for axes 1-3 in both models."""
    model = _model(path)
    assert np.all(model.effortLimit > 0.0)
    assert np.all(model.velocityLimit > 0.0)
    six = _model(SIX_AXIS)
    np.testing.assert_array_equal(model.effortLimit[:3], six.effortLimit[:3])
    np.testing.assert_array_equal(model.velocityLimit[:3], six.velocityLimit[:3])
