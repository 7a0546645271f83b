"""bringup's options of issue 15 (offline: refused before any child starts, or the children's
command lines and params file): ``--live``, ``--live-host``, ``--only``, ``--peer-recorder``,
``--set`` for the recorder and the live view."""

import yaml
import pytest

from almega_fto_ros.cli import bringup
from almega_fto_ros.errors import ParameterError
from almega_fto_ros.system import supervisor
from almega_fto_ros.system.params import child_commands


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
    assert sim['wait_subscribers'] == 3 and sim['start_settle'] >= 2.0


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
