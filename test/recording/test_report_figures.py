"""What ``report``'s collision figure shows is what the bag holds (issue 37).

An offline run's bag (``write_run_bag``, the topics ``bringup --record`` records) is read back
with mcap-ros2-support, independently of the package's reader: the figure's flag line is the
bag's ``/fto_observer/collision`` messages, one per estimate in log order, and its upper axes
the magnitude of each recorded estimate, at the estimates' stamps.
"""

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np

from almega_fto_ros.cli import report
from almega_fto_ros.core import params as P
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.recording.run_bag import write_run_bag

import plotted

NS = 1_000_000_000
ESTIMATES, COLLISION = '/fto_observer/external_joint_torques', '/fto_observer/collision'
#: Low thresholds: the paper's sin t disturbance raises the flag within the 1 s run.
THRESHOLDS = {P.OBSERVER: {'collision.contact_threshold': 0.3,
                           'collision.collision_threshold': 0.5}}


def _bag_contents(bag):
    """Return (estimate stamps [s], estimates (N, n), the flag after each estimate (N,)) as
    mcap-ros2-support decodes the bag: each flag belongs to the estimate logged before it."""
    stamps, estimates, flags = [], [], []
    with open(bag, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages(
                topics=[ESTIMATES, COLLISION], log_time_order=True):
            if channel.topic == ESTIMATES:
                stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec / NS)
                estimates.append(list(msg.effort))
                flags.append(None)
            else:
                assert flags and flags[-1] is None, 'a flag without its estimate before it'
                flags[-1] = bool(msg.data)
    assert None not in flags, 'an estimate without its flag'
    return np.array(stamps), np.array(estimates), np.array(flags)


def test_report_collision_figure_shows_the_bags_flag_and_estimates(
        tmp_path, monkeypatch, capsys):
    """``report BAG`` draws the recorded flag (latched, rising within the run) and |tau_hat|
    of every joint on the bag's stamps (about 2 s)."""
    scenario = load_scenario('paper_table1', THRESHOLDS)
    result = run_closed_loop(scenario, duration=1.0)
    bag = write_run_bag(result, tmp_path / 'run.mcap', scenario)
    figures = plotted.capture(monkeypatch)
    assert report.main([str(bag), '--no-progress', '--out', str(tmp_path / 'fig')]) == 0
    capsys.readouterr()
    stamps, estimates, flags = _bag_contents(bag)
    assert len(flags) == len(result.t) == 1001
    rise = int(np.argmax(flags))
    assert 0 < rise and flags[rise:].all() and not flags[:rise].any()   # rises once, latched
    top, bottom = figures['collision_flag.png']
    assert [line[0] for line in top] == [f'|tau_hat| {j}' for j in result.joint_names]
    t = stamps - stamps[0]
    for i, (_, x, y) in enumerate(top):
        np.testing.assert_allclose(x, t, atol=1e-9)
        np.testing.assert_allclose(y, np.abs(estimates[:, i]), rtol=0, atol=1e-12)
    (label, x, y), = bottom
    assert label == 'collision (latched)'
    np.testing.assert_allclose(x, t, atol=1e-9)
    np.testing.assert_array_equal(y, flags.astype(float))
