"""Malformed payloads in a bag (issue 37): the recorder records what the wire carried, so a
bag may hold a message that does not decode (a truncated payload, garbage). The readers set
each aside and count it under its topic; the rest of the bag is read as without it.
"""

import json

from mcap.reader import make_reader

from almega_fto_ros.cli import report
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.recording import BagWriter
from almega_fto_ros.recording.run_bag import write_run_bag
from almega_fto_ros.recording.samples import read_joint_stream

from metrics_json import compare_tables

TOPICS = ('/joint_states', '/almega_sim/true_disturbance',
          '/fto_observer/external_joint_torques', '/fto_observer/collision')
#: A truncated payload and one with an unknown encapsulation (a std_msgs/Bool, one byte after
#: the encapsulation, has an empty payload instead: any longer one decodes).
BAD = (b'\x00\x01\x00', b'\x07\x07garbage')


def _with_malformed(source, target, after: int = 100) -> None:
    """Copy ``source`` into ``target`` with both :data:`BAD` payloads on each of
    :data:`TOPICS` after its message number ``after`` (at the same log time)."""
    with open(source, 'rb') as f:
        reader = make_reader(f)
        (meta,) = [m for m in reader.iter_metadata() if m.name == 'almega_fto_ros']
        seen = dict.fromkeys(TOPICS, 0)
        with BagWriter(target, metadata=dict(meta.metadata)) as writer:
            for schema, channel, message in reader.iter_messages():
                if writer.channel_id(channel.topic) is None:
                    writer.add_topic(channel.topic, schema.name)
                writer.write(channel.topic, message.data, message.log_time,
                             message.publish_time)
                if channel.topic in seen:
                    seen[channel.topic] += 1
                    if seen[channel.topic] == after:
                        for bad in BAD:
                            if channel.topic == TOPICS[3] and bad == BAD[1]:
                                bad = b''
                            writer.write(channel.topic, bad, message.log_time)


def test_malformed_payloads_are_set_aside_and_counted(tmp_path, capsys):
    """Two malformed payloads on each of the four sample topics of a 0.3 s run's bag: the
    stream reader skips the states' two as ``malformed CDR`` (the truth topic's under its
    name) and keeps every other sample; ``report`` exits 0, warns of each topic's two, and
    its tables equal those of the clean bag (about 1 s)."""
    scenario = load_scenario('paper_table1')
    result = run_closed_loop(scenario, duration=0.3)
    clean = write_run_bag(result, tmp_path / 'clean.mcap', scenario)
    bag = tmp_path / 'bad.mcap'
    _with_malformed(clean, bag)
    stream = read_joint_stream(bag, progress=False, truth_topic=TOPICS[1])
    want = read_joint_stream(clean, progress=False, truth_topic=TOPICS[1])
    assert stream.skipped == {'malformed CDR': 2, f'{TOPICS[1]}: malformed CDR': 2}
    assert len(stream.t) == len(want.t) == 301
    assert (stream.q == want.q).all() and (stream.truth == want.truth).all()
    for path, name in ((clean, 'clean.json'), (bag, 'bad.json')):
        assert report.main([str(path), '--no-plot', '--no-progress', '--t-from', '0.1',
                            '--json', str(tmp_path / name)]) == 0
    err = capsys.readouterr().err
    for topic in TOPICS:
        assert f'2 messages set aside ({topic}: malformed CDR)' in err, err
    compare_tables(json.loads((tmp_path / 'bad.json').read_text()),
                   json.loads((tmp_path / 'clean.json').read_text()), atol=0.0)
