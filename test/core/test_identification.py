"""Dynamic identification (core/identification/), the URDF writer (core/dynamics/urdf_io.py), the
CLI.

The recordings are simulated, contact free (:mod:`arm_recordings`: a perturbed "true plant",
sigmoid friction, sensor noise, stamp jitter and dropped samples at 1 kHz, in closed loop).

The acceptance criterion of the project is checked per joint on the holdout part: the GMO
(K0 = 100 /s) phantom torque with the identified model is within 1.2x of that with the TRUE
plant model, and at least 5x below the nominal model's.
"""

import importlib
import math
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from almega_fto_ros.core.dynamics.friction import Friction
from almega_fto_ros.core.identification import (friction_columns, identify,
                                                LINEAR_COEFFICIENTS, observer_residual,
                                                prepare)
from almega_fto_ros.core.dynamics.inertia import (log_cholesky_to_parameters,
                                                  parameters_to_log_cholesky,
                                                  physical_consistency, pseudo_inertia)
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.dynamics.regressor import model_parameters
from almega_fto_ros.core.dynamics.urdf_io import body_inertias, urdf_with_inertials
from almega_fto_ros.core.estimation.observers import make_observer
from almega_fto_ros.errors import IdentificationError, ModelError, ParameterError
from arm_recordings import DT, nominal, perturbed, recording, TORQUE_NOISE

CHECK_URDF = Path(sys.executable).parent / 'check_urdf'


_RESULTS = {}


def identified(name: str):
    """Return the :class:`Identification` of a robot's recording (cached)."""
    if name not in _RESULTS:
        model, _, t, q, v, tau = recording(name)
        _RESULTS[name] = identify(model, t, q, v, tau)
    return _RESULTS[name]


# --- urdf_io ---------------------------------------------------------------------------------


def _xml(elements) -> list:
    """Return the elements' XML without the whitespace that follows each."""
    out = []
    for element in elements:
        tail, element.tail = element.tail, None
        out.append(ET.tostring(element))
        element.tail = tail
    return out


def _models():
    """Nominal models covering fixed-joint lumping and locked movable joints."""
    return [nominal('almega'), nominal('ur5'), nominal('panda'),
            RobotModel.from_name('almega16', ['joint_1', 'joint_2', 'joint_3', 'joint_5'])]


@pytest.mark.parametrize('model', _models(), ids=['almega3', 'ur5', 'panda', 'almega6_locked'])
def test_urdf_with_inertials_round_trip(model, tmp_path):
    """The written URDF loads back with exactly the given bodies; everything else is kept."""
    given = perturbed(model, seed=4, payload=2.0)
    text = urdf_with_inertials(model.urdf_xml, model, given)
    back = RobotModel.from_urdf_xml(text, model.joint_names, base_frame=model.base_frame,
                                    tool_frame=model.tool_frame)
    for a, b in zip(given, body_inertias(back)):
        np.testing.assert_allclose(b.toDynamicParameters(), a.toDynamicParameters(),
                                   rtol=0, atol=1e-9)
    old, new = (ET.fromstring(x.encode()) for x in (model.urdf_xml, text))
    assert new.get('name') == old.get('name')
    assert _xml(new.findall('joint')) == _xml(old.findall('joint'))
    assert [link.get('name') for link in new.findall('link')] == \
        [link.get('name') for link in old.findall('link')]
    for link_old, link_new in zip(old.findall('link'), new.findall('link')):
        for tag in ('visual', 'collision'):
            assert _xml(link_new.findall(tag)) == _xml(link_old.findall(tag))
    # The kinematics are untouched: the same tool placement everywhere.
    q = np.linspace(-0.5, 0.5, model.n)
    np.testing.assert_allclose(back.tool_position(q), model.tool_position(q), atol=1e-12)
    if CHECK_URDF.is_file():
        path = tmp_path / 'out.urdf'
        path.write_text(text)
        result = subprocess.run([str(CHECK_URDF), str(path)], capture_output=True, text=True,
                                timeout=60, check=False)
        assert result.returncode == 0 and 'Successfully Parsed XML' in result.stdout


def test_urdf_with_inertials_keeps_text_outside_inertials():
    """Outside the inertial elements the text is byte for byte the original (comments too)."""
    model = nominal('almega')
    text = urdf_with_inertials(model.urdf_xml, model, perturbed(model))

    def strip(xml):
        out, inside = [], False
        for line in xml.splitlines():
            if '<inertial>' in line:
                inside = True
            if not inside:
                out.append(line)
            if '</inertial>' in line:
                inside = False
        return out

    assert strip(text) == strip(model.urdf_xml)
    assert text.startswith('<?xml version="1.0"?>\n<!-- GENERATED')


def test_urdf_with_inertials_locked_links():
    """Panda fingers (locked prismatic joints) keep their inertials; 'lump' removes them."""
    model = nominal('panda')
    given = perturbed(model, payload=1.0)
    kept = ET.fromstring(urdf_with_inertials(model.urdf_xml, model, given).encode())
    lumped = ET.fromstring(urdf_with_inertials(model.urdf_xml, model, given,
                                               locked='lump').encode())
    links = {link.get('name'): link for link in kept.findall('link')}
    assert links['panda_leftfinger'].find('inertial') is not None
    assert links['panda_hand'].find('inertial') is None        # merged by a fixed joint
    links = {link.get('name'): link for link in lumped.findall('link')}
    assert links['panda_leftfinger'].find('inertial') is None
    # The fingers weigh 2 x 0.015 kg: a body lighter than them cannot keep them.
    light = list(body_inertias(model))
    light[-1] = pin.Inertia(0.02, np.zeros(3), np.eye(3) * 1e-5)
    with pytest.raises(ModelError, match='locked'):
        urdf_with_inertials(model.urdf_xml, model, light, locked='keep')
    auto = urdf_with_inertials(model.urdf_xml, model, light)      # falls back to lumping
    back = RobotModel.from_urdf_xml(auto, model.joint_names, base_frame=model.base_frame,
                                    tool_frame=model.tool_frame)
    assert body_inertias(back)[-1].mass == pytest.approx(0.02, abs=1e-12)
    with pytest.raises(ParameterError):
        urdf_with_inertials(model.urdf_xml, model, light[:3])


# --- parametrization and columns --------------------------------------------------------------


def test_log_cholesky_parametrization():
    """theta -> psi -> theta round trip, the pseudo-inertia, and the analytic Jacobian."""
    rng = np.random.default_rng(0)
    bodies = [pin.Inertia.FromBox(m, *rng.uniform(0.05, 0.5, 3)) for m in (0.5, 3.0, 40.0)]
    bodies = [pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-1, 1, 3)),
                      rng.uniform(-0.3, 0.3, 3)).act(b) for b in bodies]
    theta = np.array([b.toDynamicParameters() for b in bodies])
    for b, p in zip(bodies, theta):
        np.testing.assert_allclose(pseudo_inertia(p), b.toPseudoInertia().toMatrix(),
                                   atol=1e-12)
    psi = parameters_to_log_cholesky(theta)
    back, dtheta = log_cholesky_to_parameters(psi)
    np.testing.assert_allclose(back, theta, rtol=1e-12, atol=1e-12)
    step = 1e-6
    for k in range(10):
        e = np.zeros_like(psi)
        e[:, k] = step
        fd = (log_cholesky_to_parameters(psi + e)[0] - log_cholesky_to_parameters(psi - e)[0])
        np.testing.assert_allclose(dtheta[:, k], fd / (2 * step), rtol=1e-6, atol=1e-7)
    # Any psi is a physical body.
    for x in rng.normal(0.0, 1.0, (20, 1, 10)):
        assert np.all(physical_consistency(log_cholesky_to_parameters(x)[0])[:, :3] > -1e-12)


@pytest.mark.parametrize('name', ['coulomb_viscous', 'stribeck', 'sigmoid'])
def test_friction_columns_match_friction_class(name):
    """The regression columns times the coefficients are the Friction model's torque."""
    v = np.linspace(-2.0, 2.0, 401)
    rng = np.random.default_rng(1)
    lin = dict(zip(LINEAR_COEFFICIENTS[name], rng.uniform(0.1, 2.0, 4)))
    if name == 'coulomb_viscous':
        params, kw = (0.03,), dict(coulomb=[lin['coulomb']], epsilon=0.03)
    elif name == 'stribeck':
        params = (0.02, 0.3)
        kw = dict(coulomb=[lin['coulomb']], static=[lin['static']], epsilon=0.02,
                  stribeck_velocity=[0.3])
    else:
        params, kw = (12.0, 0.04), dict(coulomb=[0.0], phi1=[lin['phi1']], phi2=[12.0],
                                        phi3=[0.04])
    friction = Friction(viscous=[lin['viscous']], offset=[lin['offset']], model=name, **kw)
    columns = friction_columns(name, v, params)
    coefficients = np.array([lin[c] for c in LINEAR_COEFFICIENTS[name]])
    np.testing.assert_allclose(columns @ coefficients, friction.torque(v[:, None])[:, 0],
                               atol=1e-12)


def test_prepare_differentiates_without_lag():
    """Jittered stamps and dropped samples: q_dot, q_ddot and tau come out in phase."""
    rng = np.random.default_rng(2)
    t_true = np.arange(0.0, 12.0, DT)
    keep = rng.random(t_true.size) > 0.01
    keep[::7] = True
    t_true = t_true[keep]
    stamps = t_true + np.clip(rng.normal(0.0, 1e-4, t_true.size), -4e-4, 4e-4)
    w = 2.0 * math.pi * 0.7
    q = np.column_stack([np.sin(w * t_true), 0.5 * np.cos(2 * w * t_true)])
    v = np.column_stack([w * np.cos(w * t_true), -w * np.sin(2 * w * t_true)])
    # The torque of the interval ending at each sample (zero-order hold of a sine's mean).
    tau = np.column_stack([np.cos(w * (t_true - DT / 2)), np.sin(w * (t_true - DT / 2))])
    prep = prepare(stamps, q, v, tau)
    assert prep.stamp_mode == 'grid' and prep.gaps > 0
    tr = prep.t
    np.testing.assert_allclose(prep.q[:, 0], np.sin(w * tr), atol=2e-4)
    np.testing.assert_allclose(prep.v[:, 0], w * np.cos(w * tr), atol=2e-3)
    np.testing.assert_allclose(prep.a[:, 0], -w * w * np.sin(w * tr), atol=2e-2)
    np.testing.assert_allclose(prep.a[:, 1], -2 * w * w * np.cos(2 * w * tr), atol=5e-2)
    np.testing.assert_allclose(prep.tau[:, 0], np.cos(w * tr), atol=2e-4)
    exact = prepare(stamps, q, v, tau, stamps='exact')
    assert exact.stamp_mode == 'exact'
    np.testing.assert_allclose(exact.v[:, 0], w * np.cos(w * exact.t), atol=2e-2)
    # A gap longer than max_gap (50 ms) splits the recording: no row inside it or near it.
    late = stamps > 6.0
    split = prepare(np.where(late, stamps + 0.2, stamps), q, v, tau)
    assert split.splits == 1 and len(split.segments) == 2
    assert not np.any((split.t > 6.0 - 5.0 / 20.0) & (split.t < 6.2 + 5.0 / 20.0))
    with pytest.raises(ParameterError):
        prepare(stamps, q, v, tau, cutoff=400.0)


# --- identification --------------------------------------------------------------------------


@pytest.mark.parametrize('name', ['almega', 'ur5', 'panda'])
def test_identification_meets_acceptance(name):
    """Holdout: inverse dynamics at the noise floor; GMO within 1.2x of the truth, 5x below the
    nominal model on every joint; physically consistent bodies."""
    model, true_plant, t, q, v, tau = recording(name)
    result = identified(name)
    n = model.n
    # The torque noise through the 20 Hz zero-phase filter: sigma sqrt(2 fc h) = 0.2 sigma.
    floor = 0.2 * TORQUE_NOISE[name]
    assert np.all(result.rms_holdout < 1.25 * floor + 0.01), result.summary()
    gains = dict(K0=100.0)
    truth = observer_residual(true_plant, t, q, v, tau, 'gmo', t_from=result.t_split, **gains)
    before = observer_residual(model, t, q, v, tau, 'gmo', t_from=result.t_split, **gains)
    after = observer_residual(result.model, t, q, v, tau, 'gmo', t_from=result.t_split,
                              **gains)
    table = '\n'.join(f'{j}: true {a:.4g} nominal {b:.4g} identified {c:.4g}'
                      for j, a, b, c in zip(model.joint_names, truth.rms, before.rms,
                                            after.rms))
    print(table)
    assert np.all(after.rms <= 1.2 * truth.rms), table
    assert np.all(before.rms >= 5.0 * after.rms), table
    consistency = physical_consistency(result.theta)
    assert np.all(consistency[:, 0] > 0) and np.all(consistency[:, 1] > 0)
    assert np.all(consistency[:, 2] >= 0)
    assert result.rank > 0 and math.isfinite(result.condition)
    assert len(result.friction_per_joint) == n
    assert result.model.friction.model == result.friction_model
    # The URDF holds the identified bodies.
    back = RobotModel.from_urdf_xml(result.urdf_xml, model.joint_names,
                                    base_frame=model.base_frame, tool_frame=model.tool_frame)
    np.testing.assert_allclose(model_parameters(back), result.theta, atol=1e-9)


def test_unexcited_directions_stay_at_urdf():
    """Parameters the torques do not see keep the URDF value: link_1's mass on the Almega."""
    model = recording('almega')[0]
    result = identified('almega')
    assert result.theta[0] == pytest.approx(model_parameters(model)[0], rel=1e-2)


def test_refuses_unexciting_recording():
    """A constant-velocity motion of one joint excites almost nothing: refused, named."""
    model = nominal('almega')
    t = np.arange(0.0, 20.0, DT)
    q = np.zeros((t.size, 3))
    q[:, 0] = 0.3 * t - 3.0
    v = np.zeros_like(q)
    v[:, 0] = 0.3
    tau = np.zeros_like(q)
    tau[:, 0] = 45.0
    tau[:, 1] = model.gravity(np.zeros(3))[1]
    with pytest.raises(IdentificationError, match='does not excite|excites too weakly') as exc:
        identify(model, t, q, v, tau)
    message = str(exc.value)
    assert '\n' not in message and 'least excited' in message and 'link_' in message


def test_refuses_short_recording():
    """Two seconds of an exciting motion are too short."""
    model, _, t, q, v, tau = recording('almega')
    sel = t < t[0] + 2.0
    with pytest.raises(IdentificationError, match='too short'):
        identify(model, t[sel], q[sel], v[sel], tau[sel])


def test_observer_residual_follows_stream_rules():
    """observer_residual = the observer fed by EstimationStream (gaps bridged or reset)."""
    from almega_fto_ros.core.estimation.collision import CollisionDetector
    from almega_fto_ros.core.estimation.stream import EstimationStream
    from almega_fto_ros.core.estimation.observers import make_observer
    model, true_plant, t, q, v, tau = recording('almega')
    sel = slice(0, 3000)
    t, q, v, tau = t[sel].copy(), q[sel], v[sel], tau[sel]
    t[1500:] += 0.08                      # one gap longer than max_gap: a reset
    res = observer_residual(true_plant, t, q, v, tau, 'gmo', rate_hz=1000.0, K0=100.0)
    stream = EstimationStream(make_observer('gmo', true_plant.copy(), K0=100.0),
                              CollisionDetector(model.n, 1e9, 1e9), rate_hz=1000.0)
    ref = []
    for x, a, b, c in zip(t, q, v, tau):       # the gap's state is decided by the next one
        out = stream.push(int(round(x * 1e9)), a, b, c)
        ref += [o.tau_hat for o in (out.earlier, out) if o is not None and not o.held]
    ref = np.array(ref)
    np.testing.assert_allclose(res.tau_hat, ref, atol=1e-9)
    assert res.resets == 2


# --- command line ----------------------------------------------------------------------------


def test_params_document_and_atomic_write(tmp_path):
    """identified.yaml: fto_observer and effort_controller only, loadable by the nodes."""
    from almega_fto_ros.offline import identify as ident
    from almega_fto_ros.core import params as P
    from almega_fto_ros.core.scenario import build_model
    result = identified('almega')
    urdf = tmp_path / 'almega16_3axis_identified.urdf'
    text = ident._yaml_text(result, urdf, 'run.mcap')
    ident.write_outputs({urdf: result.urdf_xml, tmp_path / ident.PARAMS_FILE: text})
    doc = yaml.safe_load((tmp_path / ident.PARAMS_FILE).read_text())
    assert set(doc) == {'fto_observer', 'effort_controller'}
    values = P.with_defaults(P.OBSERVER, P.node_params([tmp_path / ident.PARAMS_FILE],
                                                       P.OBSERVER))
    model = build_model(values)
    np.testing.assert_allclose(model_parameters(model), result.theta, atol=1e-9)
    v = np.linspace(-1, 1, 5)[:, None] * np.ones(3)
    np.testing.assert_allclose(model.friction.torque(v), result.model.friction.torque(v),
                               atol=1e-12)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [urdf.name, ident.PARAMS_FILE])                     # no temporary files left


def _write_bag(path, name='almega', seconds=None):
    """Write the cached recording as the bag an offline run writes (params_yaml included)."""
    from almega_fto_ros.core import params as P
    from almega_fto_ros.recording.run_bag import write_run_bag
    model, _, t, q, v, tau = recording(name)
    if seconds is not None:
        sel = t < t[0] + seconds
        t, q, v, tau = t[sel], q[sel], v[sel], tau[sel]

    class Run:
        pass

    run = Run()
    n = model.n
    run.joint_names, run.t, run.stamp = list(model.joint_names), t, t
    run.q = run.q_true = q
    run.v = run.v_true = v
    run.tau = run.effort = run.tau_cmd = run.q_des = tau
    run.tau_d = np.zeros_like(tau)
    run.tau_hat = {'gmo': np.zeros_like(tau)}
    run.received = np.ones(t.size, dtype=bool)
    run.collision = np.zeros(t.size, dtype=bool)
    run.contact = run.collision
    run.primary = 'gmo'
    values = {node: P.with_defaults(node, {}) for node in P.NODES}
    values[P.OBSERVER]['observer'] = 'gmo'
    assert n == 3
    return write_run_bag(run, path, values)


def test_cli_round_trip_needs_bag_reader(tmp_path, capsys):
    """CLI: bag in, URDF and params out; bad inputs exit 2 with one line, nothing written.

    Needs ``recording.samples.read_joint_stream`` (the bag reader being written); skipped
    until it exists.
    """
    samples = importlib.import_module('almega_fto_ros.recording.samples')
    if not hasattr(samples, 'read_joint_stream'):
        pytest.skip('almega_fto_ros.recording.samples.read_joint_stream does not exist yet')
    from almega_fto_ros.cli.identify import main
    bag = _write_bag(tmp_path / 'run.mcap')
    out = tmp_path / 'out'
    assert main([str(bag), '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'condition number' in printed and 'obs after' in printed
    urdf = out / 'almega16_3axis_identified.urdf'
    doc = yaml.safe_load((out / 'identified.yaml').read_text())
    assert set(doc) == {'fto_observer', 'effort_controller'}
    body = doc['fto_observer']['ros__parameters']
    assert body['urdf_path'] == str(urdf.resolve()) and Path(body['urdf_path']).is_file()
    assert body['joint_names'] == ['joint_1', 'joint_2', 'joint_3']
    assert body['friction']['model'] in ('coulomb_viscous', 'stribeck', 'sigmoid')
    first = (urdf.read_text(), doc)
    # An existing output without --overwrite, a missing topic, a too short bag: exit 2.
    assert main([str(bag), '--out', str(out)]) == 2
    assert capsys.readouterr().err.startswith('identify: error: ')
    assert main([str(bag), '--out', str(tmp_path / 'x'), '--topic', '/nothing']) == 2
    err = capsys.readouterr().err
    assert err.startswith('identify: error: ') and err.count('\n') == 1
    short = _write_bag(tmp_path / 'short.mcap', seconds=2.0)
    assert main([str(short), '--out', str(tmp_path / 'y')]) == 2
    assert 'too short' in capsys.readouterr().err
    assert not (tmp_path / 'x').exists() or not any((tmp_path / 'x').iterdir())
    assert not (tmp_path / 'y').exists() or not any((tmp_path / 'y').iterdir())
    # the packaged model as the nominal one (the bag's): the same identification, written
    # again (--overwrite); the residuals reported for the observer asked for
    capsys.readouterr()
    assert main([str(bag), '--out', str(out), '--overwrite', '--model', 'almega16_3axis',
                 '--observer', 'fto_momentum']) == 0
    printed = capsys.readouterr().out
    assert 'nominal model: packaged model almega16_3axis' in printed, printed
    assert 'fto_momentum' in printed, printed
    # (the same files but for the date in the YAML's comment)
    assert (urdf.read_text(), yaml.safe_load((out / 'identified.yaml').read_text())) == first
    shutil.rmtree(out)


@pytest.mark.parametrize('observer', ['gmo', 'fto_momentum'])
def test_identify_reports_the_residuals_replay_finds(tmp_path, observer):
    """``identify``'s holdout table, on the path that runs (the compiled kernel where it is
    built): its observer figures are replay's RMS of the same bag on the same holdout, with
    the nominal model ("obs before") and with the identified files ("obs after"); non-zero,
    and the identified model's smaller. The rows ``read_inputs`` passes on are columns picked
    from the bag's table (strided): the compiled observer skipped them and reported 0."""
    from almega_fto_ros.core.estimation import kernel
    from almega_fto_ros.offline import identify as ident
    from almega_fto_ros.offline.replay import replay, ReplayOptions
    bag = _write_bag(tmp_path / 'run.mcap')
    inputs = ident.read_inputs(ident.IdentifyOptions(str(bag), str(tmp_path / 'out'),
                                                     observer=observer))
    assert not inputs.q[0].flags.c_contiguous       # the layout of the issue
    if kernel.available():
        assert isinstance(make_observer(observer, inputs.model), kernel.COMPILED[observer])
    run = ident.fit(inputs)
    table = ident.report(run.result, run.before, run.after, observer, run.gains)
    rows = [line.split() for line in table.splitlines()[-inputs.model.n:]]
    printed = np.array([[float(r[3]), float(r[4])] for r in rows])
    ident.write_results(run)

    def replayed(*params) -> np.ndarray:
        rep = replay(ReplayOptions(str(bag), t_from=f'{run.result.t_split!r}s', progress=False,
                                   observer=observer, params_file=list(params)))
        scored = rep.result.tau_hat[rep.scored]
        assert len(scored) == run.before.samples
        return np.sqrt(np.mean(scored ** 2, axis=0))

    before, after = replayed(), replayed(str(inputs.params_path))
    np.testing.assert_allclose(run.before.rms, before, rtol=1e-6)
    np.testing.assert_allclose(run.after.rms, after, rtol=1e-6)
    np.testing.assert_allclose(printed, np.c_[before, after], rtol=1e-3)
    assert np.all(after > 1e-3) and np.all(before > 2.0 * after), (before, after)
