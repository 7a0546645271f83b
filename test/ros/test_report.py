"""Tests of ``bringup --record`` (a complete, self-describing bag) and of ``report``.

One lockstep bringup run with the recorder (module fixture, its own ROS domain) gives the bag
that the tests read back with two independent readers (mcap-ros2-support and rosbags) and
report on. The run uses the paper's Table 1 scenario for 1 s with low collision thresholds
(0.3 / 0.5 N·m; they change no estimate) so that the collision flag rises at t ≈ 0.55 s and
the collision columns compare something. Sensor noise is off in this scenario, so the measured
q equals the true q and every column of ``report`` must equal ``simulate``'s to 1e-9.

The pure tests (alignment, sample times, events from the metadata) need no ROS.
"""

import json
import re
from pathlib import Path
import subprocess
import sys
import time
from typing import List, NamedTuple
import warnings

from mcap.reader import make_reader
with warnings.catch_warnings():  # the module's docstring is a DeprecationWarning
    warnings.simplefilter('ignore', DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
import yaml

from almega_fto_ros.cli import bringup, report, simulate
from almega_fto_ros.core import params as P
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.analysis.evaluation import evaluate, events_from_params
from almega_fto_ros.core.scenario import load_scenario, scenario_path, SYSTEM_FILE
from almega_fto_ros.offline.report import reference_positions, run_config
from almega_fto_ros.recording import BagWriter, read_bag, ReadStats, samples
from almega_fto_ros.recording.run_config import METADATA_KEYS
from almega_fto_ros.resources import config_path
from almega_fto_ros.system.params import (lockstep_record_gate, RECORD_PROGRESS_EVERY,
                                          RECORD_START_SETTLE, recorder_params,
                                          RECORDER_PROGRESS, recording_start_params)
from almega_fto_ros.system.supervisor import PER_SAMPLE_TOPICS, SimCounts

import plotted
from metrics_json import compare_tables
from rostest import ros_env, start, stop, unique_domain

NS = 1_000_000_000
DURATION = 1.0
SAMPLES = 1001
#: Detector thresholds low enough for the paper's sin t disturbance to raise the flag.
THRESHOLDS = ['--set', 'fto_observer.collision.contact_threshold=0.3',
              '--set', 'fto_observer.collision.collision_threshold=0.5']
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
JAZZY = get_typestore(Stores.ROS2_JAZZY)


class Recorded(NamedTuple):
    """The lockstep run: exit status, bag, bringup log, its directory, the wall time [s]."""

    code: int
    bag: Path
    log: str
    tmp: Path
    seconds: float


@pytest.fixture(scope='module')
def recorded(tmp_path_factory) -> Recorded:
    """``bringup --mode lockstep --duration 1.0 --no-status --record BAG`` (thresholds set),
    recorded under load: a process of the test keeps one core busy for the whole run (the
    recorder must still get every message: the simulator gates on its progress)."""
    tmp = tmp_path_factory.mktemp('record')
    bag = tmp / 'run.mcap'
    domain = unique_domain()
    begin = time.monotonic()
    load = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
    try:
        proc = start(['-m', 'almega_fto_ros.cli.bringup', '--mode', 'lockstep', '--duration',
                      str(DURATION), '--no-status', '--record', str(bag)] + THRESHOLDS,
                     ros_env(domain), tmp / 'bringup.log')
        try:
            proc.wait(180)
        finally:
            code = stop(proc)
    finally:
        load.kill()
        load.wait()
    return Recorded(code, bag, (tmp / 'bringup.log').read_text(), tmp,
                    time.monotonic() - begin)


@pytest.fixture(scope='module')
def offline():
    """The offline run of the same configuration (``simulate``'s core)."""
    scenario = load_scenario('paper_table1', {P.OBSERVER: {
        'collision.contact_threshold': 0.3, 'collision.collision_threshold': 0.5}})
    return scenario, run_closed_loop(scenario, duration=DURATION)


class Reported(NamedTuple):
    """One ``report`` run: exit status, stdout, stderr, JSON tables, figures dir, time [s]."""

    code: int
    out: str
    err: str
    tables: dict
    figures: Path
    seconds: float


def run_report(capsys, argv: List[str]):
    """Run ``report`` in-process; return (status, stdout, stderr, seconds)."""
    capsys.readouterr()
    begin = time.perf_counter()
    code = report.main(argv)
    seconds = time.perf_counter() - begin
    captured = capsys.readouterr()
    return code, captured.out, captured.err, seconds


@pytest.fixture(scope='module')
def reported(recorded, tmp_path_factory) -> Reported:
    """``report BAG --json FILE --out DIR`` as a subprocess (the console entry, timed)."""
    assert recorded.code == 0, recorded.log[-3000:]
    tmp = tmp_path_factory.mktemp('report')
    begin = time.monotonic()
    env = ros_env(unique_domain())
    proc = subprocess.run([sys.executable, '-m', 'almega_fto_ros.cli.report', str(recorded.bag),
                           '--json', str(tmp / 'report.json'), '--out', str(tmp / 'figures')],
                          env=env, capture_output=True, text=True, timeout=120)
    seconds = time.monotonic() - begin
    tables = json.loads((tmp / 'report.json').read_text()) if proc.returncode == 0 else {}
    return Reported(proc.returncode, proc.stdout, proc.stderr, tables, tmp / 'figures',
                    seconds)


def copy_bag(source: Path, target: Path, keep=lambda topic: True, metadata=None,
             metadata_name: str = 'almega_fto_ros') -> None:
    """Copy the raw messages of ``source`` whose topic ``keep`` accepts into a new bag."""
    with open(source, 'rb') as f, BagWriter(target, metadata=metadata or {},
                                            metadata_name=metadata_name) as writer:
        for schema, channel, message in make_reader(f).iter_messages():
            if not keep(channel.topic):
                continue
            if writer.channel_id(channel.topic) is None:
                writer.add_topic(channel.topic, schema.name)
            writer.write(channel.topic, message.data, message.log_time, message.publish_time)


# -- bringup --record ----------------------------------------------------------------------


def test_bringup_record_leaves_a_complete_self_describing_bag(recorded):
    """bringup exits 0 and the bag is finished (summary with a Statistics record); its
    metadata names the scenario, mode and rate and holds the merged params of the three
    nodes, with the --set values, from which the scenario can be rebuilt."""
    assert recorded.code == 0, recorded.log[-3000:]
    assert 'lockstep run complete' in recorded.log
    assert f'recorded {recorded.bag}' in recorded.log and 'complete' in recorded.log
    assert 'WARNING' not in recorded.log, recorded.log[-3000:]
    with open(recorded.bag, 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count > 8 * SAMPLES
    with open(recorded.bag, 'rb') as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    record = meta['almega_fto_ros']
    assert set(record) == set(METADATA_KEYS)
    assert (record['scenario'], record['mode'], float(record['rate_hz']),
            record['observer']) == ('paper_table1', 'lockstep', 1000.0, 'fto_momentum')
    tree = yaml.safe_load(record['params_yaml'])
    assert sorted(tree) == sorted(P.NODES)
    obs = tree[P.OBSERVER]['ros__parameters']
    assert obs['collision.collision_threshold'] == 0.5 and obs['alpha'] == 1.0
    sim = tree[P.SIM]['ros__parameters']
    assert sim['duration'] == DURATION and sim['wait_subscribers'] == 3
    assert sim['disturbances'] == ['paper_sin']


def test_no_message_is_lost(recorded):
    """Every per-sample topic holds exactly one message per sample (1001), as counted by the
    bag's own statistics, in a run recorded with one core kept busy by another process: the
    recorder was subscribed before the simulator's first state, and the simulator never ran
    more than ``lockstep_window`` states ahead of it (issue 13: under load the publishers'
    keep-last history would otherwise wrap before the recorder read it)."""
    assert recorded.code == 0, recorded.log[-3000:]
    with open(recorded.bag, 'rb') as f:
        summary = make_reader(f).get_summary()
    counts = {c.topic: summary.statistics.channel_message_counts.get(cid, 0)
              for cid, c in summary.channels.items()}
    assert {t: counts.get(t, 0) for t in PER_SAMPLE_TOPICS} == {
        t: SAMPLES for t in PER_SAMPLE_TOPICS}
    # bringup counted it (the simulator's states_published against the bag's statistics),
    # and the simulator was gated on the recorder's progress
    assert (f'published = recorded: {SAMPLES} messages on each of the '
            f'{len(PER_SAMPLE_TOPICS)} per-sample topics') in recorded.log
    assert 'gate_waits=' in recorded.log


def test_independent_readers_decode_every_message_and_match_offline(recorded, offline):
    """mcap-ros2-support and rosbags decode every message of the bag; the estimates they read
    equal the offline run's primary estimate to 1e-9 N·m, matched by stamp, for all samples;
    the ground truth equals the offline tau_d."""
    assert recorded.code == 0, recorded.log[-3000:]
    _, result = offline
    hat = result.tau_hat[result.primary]
    by_reader = {}
    total = 0
    for m in read_ros2_messages(str(recorded.bag)):
        total += 1
        if m.channel.topic == samples.ESTIMATES:
            stamp = m.ros_msg.header.stamp.sec * NS + m.ros_msg.header.stamp.nanosec
            by_reader.setdefault('mcap_ros2', {})[stamp] = np.array(m.ros_msg.effort)
    with open(recorded.bag, 'rb') as f:
        assert total == make_reader(f).get_summary().statistics.message_count
    decoded = 0
    with AnyReader([recorded.bag]) as reader:
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            decoded += 1
            if connection.topic == samples.ESTIMATES:
                stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
                by_reader.setdefault('rosbags', {})[stamp] = np.asarray(msg.effort)
            elif connection.topic == samples.TRUTH:
                stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
                by_reader.setdefault('truth', {})[stamp] = np.asarray(msg.effort)
    assert decoded == total
    for name in ('mcap_ros2', 'rosbags'):
        est = by_reader[name]
        assert len(est) == len(result.t) == SAMPLES, name
        worst = max(np.abs(est[int(round(t * NS))] - hat[k]).max()
                    for k, t in enumerate(result.t))
        assert worst < 1e-9, (name, worst)
    truth = by_reader['truth']
    assert max(np.abs(truth[int(round(t * NS))] - result.tau_d[k]).max()
               for k, t in enumerate(result.t)) < 1e-12


# -- report --------------------------------------------------------------------------------


def test_report_metrics_equal_simulate(reported, tmp_path, capsys):
    """``report BAG --json`` and ``simulate --json`` of the same configuration and duration
    give the same tables, columns and numbers to 1e-9 (tracking: measured q = true q with the
    noise off; estimation; collision delay and false positives, the flag aligned by receive
    order)."""
    assert reported.code == 0, reported.err
    path = tmp_path / 'simulate.json'
    assert simulate.main(['--scenario', 'paper_table1', '--duration', str(DURATION),
                          '--json', str(path)] + THRESHOLDS) == 0
    capsys.readouterr()
    want = json.loads(path.read_text())
    compare_tables(reported.tables, want)
    assert reported.tables['collision']['columns']['false positives']['values'] == [1.0]
    for title in ('tracking error q_des - q', 'fto_momentum: tau_hat_d - tau_d',
                  'collision detection'):
        assert title in reported.out
    assert '1001 samples' in reported.out and 'events none' in reported.out
    assert reported.err == '', reported.err


def test_report_writes_the_figures_of_the_run(recorded, reported, offline, tmp_path,
                                              monkeypatch, capsys):
    """The report writes the five figures of the run as PNG files, and they plot the
    recorded run: the same report in-process plots, line by line, the offline run of the
    same configuration (the lockstep run equals it)."""
    assert reported.code == 0, reported.err
    names = sorted(p.name for p in reported.figures.glob('*.png'))
    assert names == ['collision_flag.png', 'disturbance_estimates.png',
                     'fig3_tracking_error.png', 'fig4_desired_vs_real.png',
                     'fig5_control_torques.png']
    for name in names:
        assert (reported.figures / name).read_bytes()[:8] == PNG_SIGNATURE, name
    figures = plotted.capture(monkeypatch)
    code, _, err, _ = run_report(capsys, [str(recorded.bag), '--no-progress',
                                          '--out', str(tmp_path / 'figures')])
    assert code == 0, err
    assert sorted(figures) == names
    _, run = offline
    plotted.check_run_figures(figures, run.t, run.q_des, run.q_true, run.tau, run.tau_d,
                              {run.primary: run.tau_hat[run.primary]}, atol=1e-6)


def test_report_on_a_file_that_is_not_a_bag_exits_2(tmp_path, capsys):
    """A text file, and a path that does not exist, give status 2 and one clear line."""
    path = tmp_path / 'notes.mcap'
    path.write_text('not a bag\n' * 10)
    code, out, err, _ = run_report(capsys, [str(path), '--no-plot'])
    assert code == 2 and out == ''
    assert err.count('\n') == 1 and 'is not an MCAP bag' in err and str(path) in err
    code, _, err, _ = run_report(capsys, [str(tmp_path / 'missing.mcap')])
    assert code == 2 and 'does not exist' in err and err.count('\n') == 1


def test_report_on_a_bag_without_the_estimates_exits_2(recorded, tmp_path, capsys):
    """A bag without ``/fto_observer/external_joint_torques`` gives status 2 and a message
    naming that topic, before anything is decoded or plotted."""
    assert recorded.code == 0, recorded.log[-3000:]
    bag = tmp_path / 'no_estimates.mcap'
    copy_bag(recorded.bag, bag, keep=lambda topic: topic != samples.ESTIMATES)
    code, out, err, _ = run_report(capsys, [str(bag), '--out', str(tmp_path / 'fig')])
    assert code == 2 and out == ''
    assert 'lacks the topic(s) /fto_observer/external_joint_torques' in err
    assert err.count('\n') == 1
    assert not (tmp_path / 'fig').exists()


def test_report_on_a_truncated_bag_reports_what_it_recovered(recorded, offline, tmp_path,
                                                             capsys):
    """The bag cut at 60 % of its bytes: status 3, a warning with the recovered message and
    chunk counts, and the metrics of the recovered samples, equal to those of the offline
    run's first samples."""
    assert recorded.code == 0, recorded.log[-3000:]
    data = recorded.bag.read_bytes()
    bag = tmp_path / 'cut.mcap'
    bag.write_bytes(data[:int(len(data) * 0.6)])
    stats = ReadStats()
    messages = list(read_bag(bag, samples.TOPICS, stats))
    assert not stats.complete and stats.chunks >= 1

    def stamps(topic):
        return {m.msg.header.stamp.sec * NS + m.msg.header.stamp.nanosec
                for m in messages if m.topic == topic}

    # A sample needs its state, ground truth and estimate: each topic's recovered messages are
    # a prefix of the run (the cut falls at a byte), so the common stamps are the first k.
    # Within one step the recorder may have written the three in any order, so the counts
    # per topic can differ by one at the cut.
    common = stamps(samples.ESTIMATES) & stamps(samples.TRUTH) & stamps(samples.STATES)
    k = len(common)
    assert 100 < k < SAMPLES
    assert common == {round(t * NS) for t in offline[1].t[:k]}
    code, out, err, _ = run_report(capsys, [str(bag), '--no-plot', '--t-from', '0.1',
                                            '--json', str(tmp_path / 'cut.json')])
    assert code == 3, err
    assert (f'recovered {stats.messages} messages in {stats.chunks} chunks; the file is '
            'truncated') in err
    assert f'{k} samples' in out and 'tracking error q_des - q' in out
    scenario, result = offline
    events = events_from_params(scenario.values[P.SIM], 3)
    want = evaluate(result.joint_names, result.t[:k], result.q_des[:k], result.q_true[:k],
                    result.tau_d[:k], {n: h[:k] for n, h in result.tau_hat.items()}, events,
                    result.collision[:k], t_from=0.1)
    compare_tables(json.loads((tmp_path / 'cut.json').read_text()),
                   {name: table.to_dict() for name, table in want.items()})


def test_report_of_a_rosbag2_bag_without_metadata_uses_defaults(recorded, reported,
                                                                tmp_path, capsys):
    """A rosbag2 bag directory written by rosbags (MCAP storage, no almega_fto_ros metadata,
    joint order of the states reversed) is reported with the defaults: the packaged system
    reference (the paper's, here), no events, the estimate labelled ``fto_observer``, joints
    mapped by name; its numbers equal the self-describing bag's."""
    assert reported.code == 0, reported.err
    directory = tmp_path / 'rosbag2_run'
    with open(recorded.bag, 'rb') as f, Writer(directory, version=9,
                                               storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in samples.TOPICS:
                continue
            raw = message.data
            if channel.topic == samples.STATES:  # reorder the joints: the report maps by name
                msg = JAZZY.deserialize_cdr(raw, schema.name)
                for name in ('name', 'position', 'velocity', 'effort'):
                    value = getattr(msg, name)
                    setattr(msg, name, value[::-1] if name == 'name' else value[::-1].copy())
                raw = bytes(JAZZY.serialize_cdr(msg, schema.name))
            if channel.topic not in connections:
                connections[channel.topic] = writer.add_connection(channel.topic, schema.name,
                                                                   typestore=JAZZY)
            writer.write(connections[channel.topic], message.log_time, raw)
    code, out, err, _ = run_report(capsys, [str(directory), '--no-plot', '--json',
                                            str(tmp_path / 'r2.json')])
    assert code == 0, err
    assert 'no almega_fto_ros metadata' in err
    got = json.loads((tmp_path / 'r2.json').read_text())
    compare_tables(got, reported.tables, rename={'fto_observer': 'fto_momentum'}, atol=1e-12)
    assert got['fto_observer']['title'].startswith('fto_observer:')


def test_report_time_and_size_are_printed(recorded, reported):
    """The report's first line gives the bag size, the messages read and the read time (how
    long the report takes is a benchmark row: bench/tools.py)."""
    assert reported.code == 0, reported.err
    first = reported.out.splitlines()[0]
    size = recorded.bag.stat().st_size
    assert f'({size / 1e6:.2f} MB)' in first and f'{4 * SAMPLES} messages' in first
    assert re.search(r'read in \d+\.\d+ s', first), first
    print(f'\nbag {size} bytes; bringup {recorded.seconds:.1f} s; report {reported.seconds:.1f} '
          f's (subprocess, figures included); {first}')


# -- pure parts ----------------------------------------------------------------------------


def test_collision_flags_are_attributed_to_the_latest_estimate_received():
    """A flag belongs to the latest estimate received before it; the value holds between
    flags and is False before the first; a flag that overtakes its estimate lands one sample
    early; a missing flag keeps the previous value."""
    stamps = np.array([0, 10, 20, 30, 40])
    estimates = [(100, 0), (200, 10), (300, 20), (400, 30), (500, 40)]
    flags = [(101, False), (201, False), (299, True), (401, True), (501, False)]
    got = samples.collision_at(stamps, estimates, flags)
    # the flag of stamp 20 (received at 299, before its estimate at 300) lands on stamp 10;
    # stamp 20 has no flag of its own and holds True
    assert got.tolist() == [False, True, True, True, False]
    assert samples.collision_at(stamps, estimates, [(50, True)]).tolist() == [False] * 5


def test_sample_times_are_the_simulators_k_dt():
    """Stamps on the 1 kHz grid give t = k * (1 / rate) bit for bit (the simulator's times);
    off-grid stamps give the stamp in seconds; wall-clock stamps start at 0."""
    k = np.arange(0, 5001)
    dt = 1.0 / 1000.0
    stamps = np.array([int(round(i * dt * NS)) for i in k], dtype=np.int64)
    assert np.array_equal(samples.sample_times(stamps, 1000.0), k * dt)
    odd = stamps + 3
    assert np.array_equal(samples.sample_times(odd, 1000.0), odd / NS)
    wall = stamps + 1_700_000_000 * NS
    np.testing.assert_allclose(samples.sample_times(wall, None), k * dt, atol=1e-9)


def test_events_and_reference_are_rebuilt_from_the_recorded_params(tmp_path):
    """The metadata bringup writes for the collision scenario gives report the scenario's
    events, rate, observer and per-joint reference, as load_scenario gives them."""
    args = bringup.options(bringup.parse_args(['--scenario', 'collision', '--mode', 'lockstep',
                                               '--record',
                                               str(tmp_path / 'never_written.mcap')]))
    system = str(config_path(SYSTEM_FILE))
    scenario = str(scenario_path('collision'))
    merged = {node: {'ros__parameters': P.node_params([system, scenario], node,
                                                      {'mode': 'lockstep'})}
              for node in P.NODES}
    entries = recorder_params(args, merged, scenario, system)['metadata']
    record = dict(e.split('=', 1) for e in entries)
    config = run_config({'almega_fto_ros': record}, 'never_written.mcap')
    want = load_scenario('collision')
    assert config.from_metadata and config.scenario == 'collision'
    assert (config.rate_hz, config.observer) == (want.rate_hz, 'fto_momentum')
    got_events = events_from_params(config.values[P.SIM], 3)
    want_events = events_from_params(want.values[P.SIM], 3)
    assert [(e.kind, e.name, e.t_start, e.t_end) for e in got_events] == \
        [(e.kind, e.name, e.t_start, e.t_end) for e in want_events] == \
        [('tool_force', 'push', 3.0, 3.2)]
    t = np.linspace(0.0, 2.0, 11)
    names = ['joint_1', 'joint_2', 'joint_3']
    q_des = reference_positions(config.controller, names, t)
    np.testing.assert_allclose(q_des[:, 2], 0.4 + 0.8 * np.sin(t), atol=1e-15)
    # a state stream with the joints in another order gets the reference by name
    np.testing.assert_array_equal(reference_positions(config.controller,
                                                      names[::-1], t), q_des[:, ::-1])


def test_record_start_handshake_counts_the_recorder(capsys):
    """With --record the simulator waits for one more /joint_states subscriber (the recorder)
    and settles >= 2 s, unless --set says otherwise; an explicit count that leaves the
    recorder out is kept with a warning."""
    sim = {'duration': 1.0}
    recording_start_params(sim, ['fto_observer.alpha=0.8'])
    assert sim == {'duration': 1.0, 'wait_subscribers': 3,
                   'start_settle': RECORD_START_SETTLE}
    sim = {'wait_subscribers': 2, 'start_settle': 0.2}
    recording_start_params(sim, ['almega_sim.wait_subscribers=2',
                                 'almega_sim.start_settle=0.2'])
    assert sim == {'wait_subscribers': 2, 'start_settle': 0.2}
    assert 'wait_subscribers=2' in capsys.readouterr().err


def test_lockstep_record_gates_the_simulator_on_the_recorder_and_bringup_counts():
    """In lockstep, --record gates the simulator on the recorder's progress (kept beside any
    gate the user gave) and makes the recorder report every few states; bringup reads the
    simulator's final counts to compare published with recorded."""
    sim, rec = {'lockstep_gates': ['/my_tool/progress']}, {}
    lockstep_record_gate(sim, rec)
    assert sim['lockstep_gates'] == ['/my_tool/progress', RECORDER_PROGRESS]
    assert rec['progress_every'] == RECORD_PROGRESS_EVERY < 20  # the sim's window
    sim = {}
    lockstep_record_gate(sim, rec)
    assert sim['lockstep_gates'] == [RECORDER_PROGRESS]
    counts = SimCounts()
    assert counts.states_published is None
    counts.feed('[INFO] [1.0] [almega_sim]: final counts: steps=1000 states_published=1001 '
                'commands_received=1001 gate_waits=3\n')
    assert counts.states_published == 1001 and counts.values['gate_waits'] == '3'
