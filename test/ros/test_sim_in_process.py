"""``almega_sim`` built in the test process (``test_parameters_in_process``'s fixture): a
lockstep run that stops stepping says what it waits for, once per stall. Nothing spins; the
log lines are what rcutils writes to stderr (``capfd``)."""

import time

import numpy as np

from almega_fto_ros.nodes import sim_node
from almega_fto_ros.nodes.sim_node import AlmegaSim

from test_parameters_in_process import ros  # noqa: F401  (the fixture)

STALL = 'lockstep: no step for'


def test_a_stalled_lockstep_run_says_what_it_waits_for(ros, capfd):  # noqa: F811
    """No step for LOCKSTEP_STALL after the first state: one warning naming the command the
    state waits for (not repeated while the stall lasts); a step ends the stall; waiting on
    the observer's estimate or on a gate, the warning names it (the gate's progress against
    the states published)."""
    node = AlmegaSim(context=ros[0], cli_args=['--ros-args', '-p', 'mode:=lockstep'])
    try:
        node.check_stall()                      # not started: the start handshake waits
        assert node.waiting_for() == 'its peers (start handshake)'
        node.started = True
        node.last_step_wall = time.monotonic() - sim_node.LOCKSTEP_STALL - 1.0
        node.check_stall()
        node.check_stall()
        err = capfd.readouterr().err
        assert err.count(STALL) == 1, err
        assert 'waiting for the command answering the state at t = 0 s (0 commands ' \
               'received)' in err, err
        node.step(np.zeros(node.n))             # a step ends the stall
        node.check_stall()
        assert STALL not in capfd.readouterr().err
        node.command_pending = True             # the command came; the estimate did not
        node.last_step_wall -= sim_node.LOCKSTEP_STALL + 1.0
        node.check_stall()
        err = capfd.readouterr().err
        assert 'waiting for the estimate of the state at t = 0.001 s (no estimate yet)' in err
        node.step(np.zeros(node.n))
        node.estimate_ns = 2_000_000            # the estimate came; a gate holds the step
        node.gate_progress = {'/mcap_recorder/progress': 100}
        node.published = 200
        node.last_step_wall -= sim_node.LOCKSTEP_STALL + 1.0
        node.check_stall()
        err = capfd.readouterr().err
        assert 'waiting for /mcap_recorder/progress: 100 of 200 states' in err, err
    finally:
        node.destroy_node()
