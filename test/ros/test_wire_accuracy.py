"""The short version of the real-time accuracy benchmark (issue 17): one real-time bringup
run at 250 Hz, recorded. The node's estimates equal an offline replay of the states it
received (the real-time path adds nothing to the observer), and the estimate error on the
wire is within twice the offline maximum at the same rate on every joint, or, when other
processes took more than 0.3 core meanwhile (CI runs the ROS tests with one core kept busy),
within half the smallest packaged contact threshold: a loaded machine makes the controller's
answers late, the high-gain loop rings, and the sampled observer lags that motion (up to
~0.3 N·m measured). In the idle stage of ``scripts/test.sh --ci`` the idle bound, twice the
offline maximum, is asserted whatever the load measured. The 20-run
version: scripts/wire_accuracy.sh."""

import pytest

from almega_fto_ros.bench import wire_accuracy as wa

from rostest import assert_idle, idle_stage, unique_domain

pytestmark = pytest.mark.realtime


def test_realtime_estimate_on_the_wire_stays_within_twice_the_offline_maximum(tmp_path):
    offline = wa.offline_max_error('paper_table1', 250.0, 1.0, 5.0)
    assert 0.02 < offline.max() < 0.05, offline  # the bound is the sampled observer's own
    run = wa.realtime_run('paper_table1', 250.0, 5.0, 1.0, unique_domain(), tmp_path)
    assert_idle(run.other_load, 'the real-time run')  # the idle stage's claim needs idleness
    log = next(tmp_path.glob('*.log')).read_text()
    assert run.exit_code == 0, log[-3000:]
    assert run.covered >= 0.8 * 4.0 and run.pairs >= 0.8 * 4.0 * 250, (run, log[-2000:])
    assert run.replay_difference <= 1e-9, run
    # the idle stage asserts the idle claim whatever the load measured (CI's machine is idle
    # then; a failure names the load it ran with)
    bound = wa.bound_for(offline, 0.0 if idle_stage() else run.other_load)
    print(f'\nwire accuracy: max error {run.max_error}, offline {offline}, other load '
          f'{run.other_load} cores, held commands {run.held_steps}, bound {bound}')
    assert (run.max_error <= bound).all(), (run, offline, bound)
