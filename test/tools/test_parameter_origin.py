"""An invalid parameter names the layer it came from (issue 36): the scenario, a params file
or ``--set``; a per-joint list of the Almega's length on another arm also names the fix, the
``any_arm`` scenario. Through ``simulate`` (cli/config.py) and ``replay`` (offline/replay.py,
which ``calibrate`` and ``tune`` share)."""

import pytest

from almega_fto_ros.cli import replay, simulate
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.errors import JointCountError, ParameterError
from almega_fto_ros.resources import config_path

UR5 = 'package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf'
ON_UR5 = ['--set', f'/**.urdf_path={UR5}']


@pytest.fixture(autouse=True)
def _needs_the_ur5():
    pytest.importorskip('cmeel')  # the example-robot-data wheel's prefix


def _error(main, argv, capsys) -> str:
    """Run a command that must refuse its configuration; return its one error line."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_the_almega_scenario_on_another_arm_names_itself_and_any_arm(capsys):
    """The issue's case: a UR5 without a scenario gets the default paper_table1, whose
    friction is the Almega's three joints."""
    line = _error(simulate.main, ON_UR5 + ['--duration', '0.01'], capsys)
    assert line.startswith("simulate: error: parameter 'friction.coulomb' = [8.0, 8.0, 4.0]: "
                           'expected a number or a list of 6 numbers'), line
    path = config_path('scenarios/paper_table1')
    assert f'the value comes from scenario paper_table1 ({path})' in line, line
    assert "the Almega's (3 joints) and this arm has 6" in line, line
    assert '--scenario any_arm' in line, line


def test_a_params_file_and_a_set_are_named_with_the_count_to_give(tmp_path, capsys):
    """A wrong list from a params file names the file, from ``--set`` names ``--set``; both
    say how many values to give, neither points at any_arm (the user's own layer)."""
    bad = tmp_path / 'mine.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    friction: {viscous: [1.0, 2.0, 3.0]}\n')
    common = ['--scenario', 'any_arm', *ON_UR5, '--duration', '0.01']
    line = _error(simulate.main, common + ['--params-file', str(bad)], capsys)
    assert "'friction.viscous' = [1.0, 2.0, 3.0]" in line, line
    assert f'the value comes from params file {bad}: give 6 values there' in line, line
    assert 'any_arm' not in line.split('comes from', 1)[1], line
    line = _error(simulate.main, common + ['--set', '/**.friction.viscous=[1.0, 2.0]'], capsys)
    assert 'the value comes from --set: give 6 values there, one per joint' in line, line


def test_replay_names_the_params_file_of_a_bad_list(tmp_path, capsys):
    """``replay`` (and with it calibrate and tune) over a UR5 bag: a params file with three
    thresholds for six joints is named."""
    bag = tmp_path / 'ur5.mcap'
    assert simulate.main(['--scenario', 'ur5_real', '--duration', '0.1', '--out',
                          str(bag)]) == 0
    capsys.readouterr()
    bad = tmp_path / 'thresholds.yaml'
    bad.write_text('fto_observer:\n  ros__parameters:\n    collision:\n'
                   '      contact_threshold: [1.0, 1.0, 1.0]\n'
                   '      collision_threshold: [2.0, 2.0, 2.0]\n')
    line = _error(replay.main, [str(bag), '--params-file', str(bad), '--no-progress'], capsys)
    assert line.startswith('replay: error: parameter'), line
    assert f'the value comes from params file {bad}: give 6 values there' in line, line


def test_any_invalid_value_names_its_layer(tmp_path, capsys):
    """Not only lists: a value out of range, from ``--set`` or a params file."""
    line = _error(simulate.main, ['--set', 'fto_observer.alpha=2', '--duration', '0.01'],
                  capsys)
    assert "'fto_observer.alpha' = 2.0" in line and line.endswith('comes from --set'), line
    mine = tmp_path / 'gains.yaml'
    mine.write_text('fto_observer:\n  ros__parameters: {K1: -3.0}\n')
    line = _error(simulate.main, ['--params-file', str(mine), '--duration', '0.01'], capsys)
    assert "'K1' = -3.0" in line and line.endswith(f'comes from params file {mine}'), line


def test_origin_is_the_last_layer_that_sets_the_value(tmp_path):
    """Scenario.origin: the later layer wins; a schema default has no layer; explain keeps
    the error's class and adds the layer once."""
    mine = tmp_path / 'mine.yaml'
    mine.write_text('fto_observer:\n  ros__parameters: {K1: 300.0}\n')
    sc = load_scenario('paper_table1', {'fto_observer': {'K2': 5.0e3}}, extra_files=[mine])
    assert sc.origin('K1', 300.0) == f'params file {mine}'
    assert sc.origin('K2', 5.0e3) == '--set'
    assert sc.origin('alpha', 1.0).startswith('scenario paper_table1 (')
    assert sc.origin('friction.static', 0.0) is None
    exc = sc.explain(JointCountError('friction.coulomb', [8.0, 8.0, 4.0], 'six', 6))
    assert isinstance(exc, JointCountError) and exc.joints == 6
    assert str(sc.explain(exc)) == str(exc)
    other = ParameterError('friction.static', 0.0, 'a positive number')
    assert sc.explain(other) is other
