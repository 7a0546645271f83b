"""bringup's options of issue 15 (offline: refused before any child starts, or the children's
command lines and params file): ``--live``, ``--live-host``, ``--only``, ``--peer-recorder``,
``--set`` for the recorder and the live view; of issue 32: ``--duration`` counts the run,
``--start-timeout``, the simulator released by bringup, a bag without a state is not a
complete run."""

import yaml
import pytest

from almega_fto_ros.cli import bringup
from almega_fto_ros.errors import ParameterError
from almega_fto_ros.system import supervisor
from almega_fto_ros.recording.writer import BagWriter
from almega_fto_ros.system.params import (child_commands, RECORD_START_SETTLE, recorder_topics,
                                          released_by_bringup)


def _commands(tmp_path, *argv):
    args = bringup.options(bringup.parse_args(list(argv)))
    cmds = child_commands(args, str(tmp_path))
    params = yaml.safe_load((tmp_path / 'params.yaml').read_text())
    return cmds, params


def test_live_and_only_select_the_children(tmp_path):
    cmds, params = _commands(tmp_path, '--live', '--set', 'live.backlog=64')
    assert list(cmds) == ['almega_sim', 'effort_controller', 'fto_observer', 'live']
    assert cmds['live'][2] == 'almega_fto_ros.nodes.live_node'
    assert params['live']['ros__parameters'] == {
        'port': 8765, 'host': '127.0.0.1', 'discovery_period': 0.1, 'backlog': 64}
    cmds, _ = _commands(tmp_path, '--live', '9000', '--live-host', '0.0.0.0',
                        '--only', 'fto_observer, live')
    assert list(cmds) == ['fto_observer', 'live']
    cmds, params = _commands(tmp_path, '--only', 'almega_sim,effort_controller',
                             '--peer-recorder', '--mode', 'lockstep')
    sim = params['almega_sim']['ros__parameters']
    assert list(cmds) == ['almega_sim', 'effort_controller']
    assert sim['lockstep_gates'] == ['mcap_recorder/progress']  # the remote recorder's gate
    assert sim['wait_subscribers'] == 3 and sim['start_settle'] >= RECORD_START_SETTLE
    assert sim['start_paused'] is True  # released by bringup once the peer recorder is ready


@pytest.mark.parametrize('argv,name,expected', [
    (['--only', 'almega_sim,foo'], '--only', 'comma-separated names'),
    (['--only', 'mcap_recorder'], '--only', 'mcap_recorder only with --record'),
    (['--only', 'live'], '--only', 'live only with --live'),
    (['--record', 'x.mcap', '--only', 'almega_sim'], '--only', 'mcap_recorder among them'),
    (['--live', '--only', 'fto_observer'], '--only', 'live among them'),
    (['--live', '70000'], '--live', 'a TCP port in 0..65535'),
    (['--set', 'live.backlog=3'], '--set', 'live parameters only with --live'),
    (['--set', 'mcap_recorder.qos_depth=300'], '--set', 'only with --record'),
])
def test_bad_options_are_refused(tmp_path, argv, name, expected):
    with pytest.raises(ParameterError) as err:
        _commands(tmp_path, *argv)
    assert err.value.name == name and expected in str(err.value), str(err.value)


def test_peer_recorder_and_record_exclude_each_other(tmp_path, capsys):
    assert bringup.main(['--record', str(tmp_path / 'a.mcap'), '--peer-recorder']) == 2
    assert "'--peer-recorder'" in capsys.readouterr().err


def test_a_wide_live_host_is_said_loudly(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(supervisor, 'supervise', lambda *a, **k: 0)
    assert bringup.main(['--live', '--live-host', '0.0.0.0']) == 0
    assert 'readable from the network, without authentication' in capsys.readouterr().out


def test_bringup_releases_the_simulator_only_with_a_recorder_and_no_start_paused_of_yours(
        tmp_path):
    """With --record bringup starts the simulator paused (it releases it once the graph shows
    the recorder ready); without a recorder, or with the user's own start_paused, not."""
    _, params = _commands(tmp_path, '--record', str(tmp_path / 'a.mcap'))
    sim = params['almega_sim']['ros__parameters']
    # the settle counts from the peers' match: the release comes once the graph shows the
    # recorder's subscriptions
    assert sim['start_paused'] is True and sim['start_settle_from_call'] is False
    for argv in ([], ['--record', str(tmp_path / 'b.mcap'), '--set',
                      'almega_sim.start_paused=false']):
        _, params = _commands(tmp_path, *argv)
        sim = params['almega_sim']['ros__parameters']
        assert sim.get('start_paused', False) is False and 'start_settle_from_call' not in sim
        assert not released_by_bringup(bringup.options(bringup.parse_args(argv)))
    args = bringup.options(bringup.parse_args(
        ['--namespace', '/left', '--set', 'mcap_recorder.topics=[joint_states, /clock]']))
    assert recorder_topics(args) == ['/left/joint_states', '/clock']
    assert recorder_topics(bringup.options(bringup.parse_args([]))) is None


def test_help_says_what_duration_counts(capsys):
    """--help: the duration is simulated time from the first state; wall clock only where
    bringup runs no simulator."""
    with pytest.raises(SystemExit):
        bringup.parse_args(['--help'])
    text = ' '.join(capsys.readouterr().out.split()).replace('- ', '-')  # argparse's wrapping
    assert 'simulated time from the first state' in text
    assert "where bringup runs no simulator (--only without almega_sim: a driver's system), " \
        'wall-clock time from the start of its children' in text


def test_start_timeout_must_be_positive(capsys):
    assert bringup.main(['--duration', '1', '--start-timeout', '0']) == 2
    assert "'--start-timeout'" in capsys.readouterr().err


def test_a_recorded_run_with_a_duration_and_a_bag_without_states_exits_1(tmp_path, capsys,
                                                                         monkeypatch):
    """The bag check names the states the bag holds; a run with --duration whose (finished)
    bag holds none exits 1 and says so; without --duration it is the user's stop (exit 0)."""
    bag = tmp_path / 'run.mcap'

    def no_states(*args, **kwargs):
        writer = BagWriter(str(bag), overwrite=True)
        writer.close()
        return 0
    monkeypatch.setattr(supervisor, 'supervise', no_states)
    assert bringup.main(['--duration', '2', '--record', str(bag), '--overwrite']) == 1
    out = capsys.readouterr().out
    assert 'complete; 0 states (/joint_states)' in out
    assert 'the run asked for --duration 2 s and the bag holds no state' in out
    assert bringup.main(['--record', str(bag), '--overwrite']) == 0
    assert 'complete; 0 states (/joint_states)' in capsys.readouterr().out


def _readers(tmp_path, *argv) -> dict:
    """Return each node's ``lockstep_readers`` of a bringup run (None where not set)."""
    _, params = _commands(tmp_path, *argv)
    sections = {name.rsplit('/', 1)[-1]: section for name, section in params.items()}
    return {node: sections[node]['ros__parameters'].get('lockstep_readers')
            for node in ('almega_sim', 'effort_controller', 'fto_observer')}


def test_lockstep_writers_are_told_the_readers_bringup_starts(tmp_path):
    """Each lockstep writer gets the count of the readers bringup starts
    (system/params.lockstep_readers): the simulator of the commands and of the
    estimate, the status line of the estimate and the flag, the controller of the flag (a
    reaction) and of the estimate (compensation, the reflex), the observer of the commands
    (torque_source command), the recorder of every per-state output it records (the
    simulator's ground truth, clock and contact outputs too; its ground truth also has
    bringup's own watch); never in real time; an explicit --set wins. The recorder's first
    progress waits for the simulator's gate."""
    lock = ('--mode', 'lockstep')
    assert _readers(tmp_path, *lock) == {
        'almega_sim': ['true_disturbance=1'], 'effort_controller': ['commands=1'],
        'fto_observer': ['external_joint_torques=2', 'collision=1']}
    assert _readers(tmp_path, *lock, '--no-status')['fto_observer'] == [
        'external_joint_torques=1']
    # the hang's topology: contact, reaction float, recorded, no status line
    record = ('--record', str(tmp_path / 'run.mcap'), '--no-status', '--scenario', 'contact')
    got = _readers(tmp_path, *lock, *record, '--set', 'effort_controller.reaction.strategy=float')
    assert got['effort_controller'] == ['commands=2']
    assert got['fto_observer'] == ['external_joint_torques=2', 'external_torque=1',
                                   'external_wrench=1', 'collision=2']
    assert got['almega_sim'] == ['true_disturbance=2', 'clock=1', 'contact_wrench=1',
                                 'contact_point=1', 'contact_penetration=1']
    _, params = _commands(tmp_path, *lock, *record)   # the recorder's progress: the gate
    assert params['mcap_recorder']['ros__parameters']['progress_readers'] == 1
    got = _readers(tmp_path, *lock, '--no-status', '--set',
                   'effort_controller.reaction.strategy=reflex', '--set',
                   'fto_observer.torque_source=command', '--set',
                   'almega_sim.lockstep_wait_observer=false')
    assert got['effort_controller'] == ['commands=2']
    assert got['fto_observer'] == ['external_joint_torques=1', 'collision=1']
    got = _readers(tmp_path, *lock, '--no-status', '--set',
                   'effort_controller.compensate_disturbance=true', '--set',
                   'mcap_recorder.topics=[/joint_states, /effort_controller/commands]',
                   '--record', str(tmp_path / 'run2.mcap'))
    assert got['effort_controller'] == ['commands=2']
    assert got['fto_observer'] == ['external_joint_torques=2']
    # the other host's recorder; another namespace
    assert _readers(tmp_path, *lock, '--only', 'almega_sim,effort_controller',
                    '--peer-recorder')['effort_controller'] == ['commands=2']
    assert _readers(tmp_path, *lock, '--namespace', 'left_arm')['fto_observer'] == [
        'external_joint_torques=2', 'collision=1']
    assert _readers(tmp_path, *lock, '--set', 'effort_controller.lockstep_readers=[commands=7]'
                    )['effort_controller'] == ['commands=7']
    assert set(_readers(tmp_path).values()) == {None}
