"""The short version of the real-time accuracy benchmark (issue 17): one real-time bringup
run at 250 Hz, the estimate on the wire (recorded) within twice the offline maximum error
at the same rate on every joint. The 20-run version: scripts/wire_accuracy.sh."""

from almega_fto_ros.bench import wire_accuracy as wa

from rostest import unique_domain


def test_realtime_estimate_on_the_wire_stays_within_twice_the_offline_maximum(tmp_path):
    offline = wa.offline_max_error('paper_table1', 250.0, 1.0, 5.0)
    assert 0.02 < offline.max() < 0.05, offline  # the bound is the sampled observer's own
    run = wa.realtime_run('paper_table1', 250.0, 5.0, 1.0, unique_domain(), tmp_path)
    log = next(tmp_path.glob('*.log')).read_text()
    assert run.exit_code == 0, log[-3000:]
    assert run.covered >= 0.8 * 4.0 and run.pairs >= 0.8 * 4.0 * 250, (run, log[-2000:])
    assert (run.max_error <= 2.0 * offline).all(), (run.max_error, offline)
