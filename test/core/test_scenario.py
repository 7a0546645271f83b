"""Scenarios, parameters, the simulate command and errors of the package's own hierarchy."""

import json

import numpy as np
import pytest

from almega_fto_ros.cli import simulate
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.params import check_value, read_params_file, with_defaults
from almega_fto_ros.core.scenario import list_scenarios, load_scenario
from almega_fto_ros.errors import ModelError, ParameterError, ScenarioError

import plotted
from conftest import DATA, ROOT


def test_packaged_scenarios_load():
    """Every packaged scenario loads and validates."""
    names = list_scenarios()
    assert {'paper_table1', 'paper_step', 'noise', 'collision', 'default'} <= set(names)
    for name in names:
        sc = load_scenario(name)
        assert sc.values['almega_sim']['rate_hz'] == 1000.0


def test_paper_table1_is_the_paper_exactly():
    """The paper's Table 1 is all the scenario sets of the paper: q_d = sin t, K1 = [200, 200,
    200], K2 = [10000, 10000, 10000], alpha = 1, tau_d = sin t on each joint (the observer
    form, eq. (24)-(25), and the lifted joint stops are the only other settings). The rest of
    the file is the Almega's own (the system file fits any arm): its friction and gains, and
    detection thresholds, which the paper does not give: those are the tuning step's choice
    (the ``default`` scenario's), not the paper's."""
    own = read_params_file(ROOT / 'config' / 'scenarios' / 'paper_table1.yaml')
    paper = {
        'almega_sim': {'duration': 10.0, 'enforce_joint_limits': False,  # sin t < -45 deg
                       'disturbances': ['paper_sin'], 'disturbance.paper_sin.type': 'sin',
                       'disturbance.paper_sin.amplitude': 1.0,
                       'disturbance.paper_sin.omega': 1.0},
        'effort_controller': {'reference.type': 'sin', 'reference.amplitude': 1.0,
                              'reference.omega': 1.0, 'reference.offset': 0.0},
        'fto_observer': {'observer': 'fto_momentum', 'K1': 200.0, 'K2': 10000.0,
                         'alpha': 1.0}}
    almega = {'/**': {'friction.coulomb': [8.0, 8.0, 4.0], 'friction.viscous': [6.0, 6.0, 3.0]},
              'effort_controller': {'kp': [40000.0, 40000.0, 10000.0],
                                    'kd': [2000.0, 2000.0, 400.0]},
              'fto_observer': {'collision.contact_threshold': [4.14, 3.6, 1.58],
                               'collision.collision_threshold': [6.21, 5.41, 2.38]}}
    assert set(own) == set(paper) | set(almega)
    for node in own:
        assert own[node] == {**paper.get(node, {}), **almega.get(node, {})}, node
    sc = load_scenario('paper_table1')
    obs, sim = sc.values['fto_observer'], sc.values['almega_sim']
    assert (obs['K1'], obs['K2'], obs['alpha'], sim['disturbance.paper_sin.amplitude']) == (
        200.0, 10000.0, 1.0, 1.0)
    tuned = load_scenario('default').values['fto_observer']
    for key in ('collision.contact_threshold', 'collision.collision_threshold'):
        assert obs[key] == tuned[key], key


def test_package_default_is_the_tuning_steps_choice():
    """The package default (config/almega_fto.yaml) is what the tuning step chose on the
    realistic plant (docs/REAL_ARM.md, "On a real arm"; not the paper's: it has no thresholds): the
    momentum FTO with alpha = 1 and the paper's K1, K2, and per-joint contact and collision
    thresholds [N·m], pinned here so that a change of the tuned values is deliberate."""
    default = load_scenario('default').values['fto_observer']
    assert (default['observer'], default['alpha'], default['K1'], default['K2']) == \
        ('fto_momentum', 1.0, 200.0, 10000.0)
    assert default['collision.contact_threshold'] == [4.14, 3.6, 1.58]
    assert default['collision.collision_threshold'] == [6.21, 5.41, 2.38]


def test_foreign_urdf_loads_and_simulates_through_the_same_code(monkeypatch):
    """A two-link planar arm (not the Almega) runs the closed loop, tracks, and its observers
    estimate the disturbance and flag the tool-force collision."""
    monkeypatch.chdir(ROOT)
    sc = load_scenario(str(DATA / 'planar2_scenario.yaml'))
    res = run_closed_loop(sc, ['fto_momentum', 'gmo'])
    assert res.joint_names == ['shoulder', 'elbow']
    assert np.abs(res.q_des - res.q_true)[res.t < 1.5].max() < 0.005
    quiet = (res.t > 0.5) & (res.t < 1.5)
    err = np.abs(res.tau_hat['fto_momentum'][quiet] - res.tau_d[quiet]).max()
    assert err < 0.01, err
    assert not res.collision[res.t < 1.5].any() and res.collision[res.t > 1.52].all()


def test_unknown_scenario_is_refused():
    """An unknown scenario name raises ScenarioError listing the packaged ones."""
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'.*paper_table1"):
        load_scenario('nope')


def test_unknown_parameter_is_refused():
    """A parameter no node has is refused with its name and the known ones."""
    with pytest.raises(ParameterError, match="fto_observer.K9"):
        load_scenario('paper_table1', {'fto_observer': {'K9': 1.0}})


@pytest.mark.parametrize('node,name,value,match', [
    ('almega_sim', 'rate_hz', -5.0, ">= 1.0"),
    ('almega_sim', 'integrator', 'rk45', "one of \\['rk4', 'euler'\\]"),
    ('fto_observer', 'observer', 'kalman', 'one of'),
    ('effort_controller', 'feedforward', 'yes', 'true or false'),
    ('effort_controller', 'kp', 'high', 'number or a list'),
])
def test_invalid_values_are_refused_by_name(node, name, value, match):
    """Type, range and choice violations name the node.parameter, the value and the rule."""
    with pytest.raises(ParameterError, match=match) as info:
        load_scenario('paper_table1', {node: {name: value}})
    assert info.value.name == f'{node}.{name}'


@pytest.mark.parametrize('over,exc,match', [
    ({'fto_observer': {'K1': [200.0, 0.0, 200.0]}}, ParameterError, 'K1'),
    ({'effort_controller': {'kp': [1.0, 2.0]}}, ParameterError, "kp.*3 numbers"),
    ({'/**': {'joint_names': ['joint_1', 'joint_9']}}, ModelError, 'joint_9'),
    ({'/**': {'urdf_path': '/nonexistent/robot.urdf', 'joint_names': ['a']}}, ModelError,
     'cannot read URDF file'),
    ({'almega_sim': {'disturbances': ['ghost']}}, ParameterError, 'missing'),
    ({'fto_observer': {'alpha': 0.4}}, ParameterError, 'alpha'),
])
def test_bad_configuration_fails_when_building(over, exc, match):
    """Wrong joint names, a missing URDF, a non-positive gain, a wrong-length array, an
    undeclared disturbance, alpha out of range: each raises the package's own error."""
    with pytest.raises(exc, match=match):
        run_closed_loop(load_scenario('paper_table1', over), duration=0.01)


def test_params_file_errors(tmp_path):
    """A file that is not a ROS params file raises ScenarioError."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('fto_observer: {K1: 3}\n')
    with pytest.raises(ScenarioError, match="no 'ros__parameters'"):
        read_params_file(bad)
    bad.write_text('- 1\n- 2\n')
    with pytest.raises(ScenarioError, match='not a ROS params file'):
        read_params_file(bad)


def test_defaults_are_valid_for_every_node():
    """The schema's own defaults validate."""
    for node in ('almega_sim', 'effort_controller', 'fto_observer'):
        values = with_defaults(node, {})
        # the observer takes its rate from the stamps unless told (core/estimation/stream.py)
        assert values['rate_hz'] == (0.0 if node == 'fto_observer' else 1000.0)
    from almega_fto_ros.core.params import SCHEMA
    for specs in SCHEMA.values():
        for spec in specs:
            check_value(spec, spec.default)


def test_node_only_parameters_are_valid_and_apart_from_the_schema():
    """The parameters only a ROS node has (core/params.py NODE_ONLY) validate with their
    defaults and name none of the node's schema parameters (rclpy would refuse a second
    declaration)."""
    from almega_fto_ros.core.node_params import NODE_ONLY, node_schema
    from almega_fto_ros.core.params import SCHEMA
    assert set(NODE_ONLY) == set(SCHEMA)
    for node, specs in NODE_ONLY.items():
        assert not {s.name for s in specs} & {s.name for s in SCHEMA[node]}, node
        assert node_schema(node) == SCHEMA[node] + specs
        for spec in specs:
            check_value(spec, spec.default)


def test_node_only_choices_are_enforced():
    """A node-only string outside its declared choices (the simulator's ``mode`` as
    ``lockstp``) is refused naming the node.parameter, the value and the choices, as a
    schema parameter's is; every declared choice of every node is accepted."""
    from almega_fto_ros.core.node_params import check_node_only, NODE_ONLY
    with pytest.raises(ParameterError, match="one of \\['realtime', 'lockstep'\\]") as info:
        check_node_only('almega_sim', {'mode': 'lockstp'})
    assert info.value.name == 'almega_sim.mode' and info.value.value == 'lockstp'
    assert "parameter 'almega_sim.mode' = 'lockstp'" in str(info.value)
    with pytest.raises(ParameterError, match='watchdog_action'):
        check_node_only('almega_sim', {'watchdog_action': 'brake'})
    with pytest.raises(ParameterError, match='torque_source'):
        check_node_only('fto_observer', {'torque_source': 'current'})
    checked = 0
    for node, specs in NODE_ONLY.items():
        for spec in (s for s in specs if s.choices):
            for choice in spec.choices:
                assert check_node_only(node, {spec.name: choice}) == {spec.name: choice}
                checked += 1
    assert checked >= 8           # mode x 3 nodes, watchdog_action, torque_source
    # the schema's own names and other nodes' are left to with_defaults
    assert check_node_only('almega_sim', {'rate_hz': 5.0, 'torque_source': 'x'}) == {}


def test_simulate_command_prints_summary_and_writes_series(tmp_path, capsys):
    """simulate runs a scenario, prints per-joint tracking and estimation tables, writes the
    time series (.npz and .csv) and the metrics JSON, and returns 0."""
    out = tmp_path / 'run.npz'
    code = simulate.main(['--scenario', 'paper_step', '--duration', '0.5', '--observers',
                          'fto_momentum,gmo', '--out', str(out), '--json',
                          str(tmp_path / 'm.json')])
    text = capsys.readouterr().out
    assert code == 0
    assert 'tracking error' in text and 'fto_momentum: tau_hat_d - tau_d' in text
    data = np.load(out)
    assert data['t'].shape == (501,) and data['tau_hat/gmo'].shape == (501, 3)
    tables = json.loads((tmp_path / 'm.json').read_text())
    assert set(tables) >= {'tracking', 'fto_momentum', 'gmo', 'collision'}
    csv = tmp_path / 'run.csv'
    assert simulate.main(['--duration', '0.05', '--out', str(csv)]) == 0
    header = csv.read_text().splitlines()[0].split(',')
    assert header[:2] == ['t', 'q[0]'] and 'tau_hat/fto_momentum[2]' in header


def _printed_tables(text: str) -> dict:
    """Return the printed metrics tables: title -> {joint: [cells]}."""
    tables, lines = {}, text.splitlines()
    for i, line in enumerate(lines[2:], 2):
        if set(line) <= set('- ') and '-' in line and lines[i - 1].startswith('joint'):
            rows, k = {}, i + 1
            while k < len(lines) and lines[k].strip():
                cells = lines[k].split()
                rows[cells[0]] = cells[1:]
                k += 1
            tables[lines[i - 2]] = rows
    return tables


def test_simulate_json_holds_the_runs_figures(tmp_path, capsys):
    """``simulate --json``'s figures are the run's, recomputed here from its time series with
    numpy alone (tracking RMS / max / relative over the run; each estimate's RMS and max from
    0.5 s on without 5.0-5.1 s; the 2 % settling of the 20 N·m step at 5 s; the collision
    flag's delay and that it never rose before); the printed tables show the same values, and
    they are near docs/RESULTS.md's (within 1.5x: tracking 0.043 % on axes 1-2 (Table 1);
    momentum FTO alpha = 1 RMS 0.0142 N·m, max 0.0201 N·m, settling 59 ms; GMO 0.0071, 0.01,
    40 ms). 6 s of paper_step, about 2 s."""
    out, js = tmp_path / 'run.npz', tmp_path / 'm.json'
    assert simulate.main(['--scenario', 'paper_step', '--duration', '6', '--observers',
                          'fto_momentum,gmo', '--out', str(out), '--json', str(js)]) == 0
    printed = _printed_tables(capsys.readouterr().out)
    tables, run = json.loads(js.read_text()), np.load(out)
    t = run['t']
    assert len(t) == 6001 and t[-1] == pytest.approx(6.0)

    def column(table, name):
        return np.array([np.nan if v is None else v
                         for v in tables[table]['columns'][name]['values']])

    e = run['q_des'] - run['q_true']
    rms = np.sqrt((e ** 2).mean(0))
    np.testing.assert_allclose(column('tracking', 'rms'), rms, rtol=1e-12)
    np.testing.assert_allclose(column('tracking', 'max'), np.abs(e).max(0), rtol=1e-12)
    relative = 100 * rms / np.sqrt((run['q_des'] ** 2).mean(0))
    np.testing.assert_allclose(column('tracking', 'relative'), relative, rtol=1e-12)
    assert np.all(relative[:2] < 1.5 * 0.043) and np.all(relative[:2] > 0.043 / 1.5)
    steady = (t >= 0.5) & ~((t >= 5.0) & (t < 5.1))
    after = t >= 5.0
    documented = {'fto_momentum': (0.0142, 0.0201, 59.0), 'gmo': (0.0071, 0.01, 40.0)}
    for name, (doc_rms, doc_max, doc_settle) in documented.items():
        err = run[f'tau_hat/{name}'] - run['tau_d']
        np.testing.assert_allclose(column(name, 'rms'), np.sqrt((err[steady] ** 2).mean(0)),
                                   rtol=1e-12)
        np.testing.assert_allclose(column(name, 'max'), np.abs(err[steady]).max(0),
                                   rtol=1e-12)
        outside = np.abs(err[after]) > 0.02 * 20.0
        last = [np.flatnonzero(outside[:, i])[-1] for i in range(3)]
        settle = np.array([1e3 * (t[after][k + 1] - 5.0) for k in last])
        np.testing.assert_allclose(column(name, 'settle 2% step20'), settle, atol=1e-9)
        for got, doc in ((column(name, 'rms'), doc_rms), (column(name, 'max'), doc_max),
                         (settle, doc_settle)):
            assert np.all(got < 1.5 * doc) and np.all(got > doc / 1.5), (name, got, doc)
    flag = run['collision'].astype(bool)
    assert not flag[t < 5.0].any() and flag[-1]
    delay = 1e3 * (t[after][flag[after]][0] - 5.0)
    assert column('collision', 'delay step20')[0] == pytest.approx(delay, abs=1e-9)
    assert 0 < delay <= 15.0        # two hold times of the tuned thresholds, under 1.5 x 10 ms
    assert column('collision', 'false positives')[0] == 0
    assert column('collision', 'flagged outside events')[0] == 0
    # the printed tables: the same values, 4 significant digits
    for key, table in tables.items():
        rows = printed[table['title']]
        for r, joint in enumerate(table['joints']):
            want = [('nan' if c['values'][r] is None else f"{c['values'][r]:.4g}")
                    for c in table['columns'].values()]
            assert rows[joint] == want, (key, joint)


def test_simulate_plots_figures(tmp_path, monkeypatch, capsys):
    """--plot writes the paper's Figures 3-7 and the estimate and collision figures as PNG;
    what they plot is the run's data: the same run offline gives every line's values."""
    figures = plotted.capture(monkeypatch)
    assert simulate.main(['--scenario', 'paper_table1', '--duration', '0.3', '--observers',
                          'all', '--plot', str(tmp_path)]) == 0
    capsys.readouterr()
    names = {p.name for p in tmp_path.glob('*.png')}
    assert names == set(figures)
    assert {'fig3_tracking_error.png', 'fig4_desired_vs_real.png', 'fig5_control_torques.png',
            'fig6_real_vs_estimated_state.png', 'fig7_state_deviation.png',
            'disturbance_estimates.png', 'collision_flag.png'} == names
    for p in tmp_path.glob('*.png'):
        assert p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    sc = load_scenario('paper_table1')
    run = run_closed_loop(sc, simulate.observer_list('all', sc.values['fto_observer'][
        'observer']), 0.3)
    assert len(run.tau_hat) == 4
    plotted.check_run_figures(figures, run.t, run.q_des, run.q_true, run.tau, run.tau_d,
                              run.tau_hat, atol=1e-12)
    for i, axes in enumerate(figures['fig6_real_vs_estimated_state.png']):
        np.testing.assert_allclose(axes[0][2], run.state_true[:, i], atol=1e-12)
        np.testing.assert_allclose(axes[1][2], run.state_hat[:, i], atol=1e-12)
    collision = figures['collision_flag.png'][1][0][2]
    np.testing.assert_array_equal(collision, run.collision.astype(float))


@pytest.mark.parametrize('argv,match', [
    (['--scenario', 'nope'], "unknown scenario 'nope'"),
    (['--set', 'fto_observer.alpha=2.0'], "fto_observer.alpha"),
    (['--observers', 'kalman'], "--observers"),
    (['--set', 'alpha=0.7'], 'node.parameter=value'),
])
def test_simulate_exits_2_with_a_clear_message(argv, match, capsys):
    """A bad scenario, parameter or argument: exit status 2 and one clear line on stderr."""
    assert simulate.main(argv + ['--duration', '0.01']) == 2
    err = capsys.readouterr().err
    assert err.startswith('simulate: error:') and match in err


def test_almega16_scenario_runs_six_axes_inside_their_ranges(capsys):
    """The 6-axis Almega 16 (issue 12, item 6): simulate accepts ``--scenario almega16`` and
    names the model it used; over 10 s every joint stays inside its URDF range with a margin
    (the joint stops, on, never act: tau_d is the scenario's disturbance alone), the momentum
    FTO's error is below 2.5 % of each joint's disturbance amplitude (1 N·m on axes 1-3; 0.2,
    0.2, 0.05 N·m on the wrist; measured 1.4-2.0 %), and nothing is flagged."""
    scenario = load_scenario('almega16')
    run = run_closed_loop(scenario)
    assert run.joint_names == [f'joint_{i}' for i in range(1, 7)]
    model = RobotModel.from_name('almega16')
    margin = 0.05
    assert np.all(run.q_true >= model.position_lower + margin), run.q_true.min(axis=0)
    assert np.all(run.q_true <= model.position_upper - margin), run.q_true.max(axis=0)
    amplitude = np.array([1.0, 1.0, 1.0, 0.2, 0.2, 0.05])
    np.testing.assert_allclose(run.tau_d, amplitude * np.sin(run.t)[:, None], atol=1e-12)
    error = np.abs(run.tau_hat['fto_momentum'] - run.tau_d).max(axis=0)
    assert np.all(error < 0.025 * amplitude), error / amplitude
    assert not run.collision.any() and not run.contact.any()
    assert simulate.main(['--scenario', 'almega16', '--duration', '0.1']) == 0
    out = capsys.readouterr().out
    assert "model almega16: joints ['joint_1', 'joint_2', 'joint_3', 'joint_4', 'joint_5', " \
        "'joint_6']" in out
