"""Scenario ``pick``: a part picked at rest, held (a push) and the observer told or not.

Shortened and on an exact plant (the realistic plant with the identified model is measured in
docs/PAYLOAD.md): rest 0.6-1.6 s with the pick at 1 s, the 150 N push at 2.5 s, 3 s in all.
"""

import numpy as np
import pytest

from almega_fto_ros.core.analysis import metrics
from almega_fto_ros.core.closed_loop import TellPartCycle, run_closed_loop
from almega_fto_ros.core.scenario import load_scenario
from almega_fto_ros.core.sim.plant import part_cycle

PUSH = 2.5
#: The pick scenario, shortened, on the nominal model as plant (no noise, no jitter).
FAST = {'almega_sim': {'duration': 3.0, 'plant.inertia_perturbation': 0.0,
                       'plant.com_perturbation': 0.0, 'plant.payload.mass': 0.0,
                       'noise.enabled': False, 'effort_sensor.noise_stddev': 0.0,
                       'timing.stamp_jitter': 0.0, 'timing.drop_probability': 0.0,
                       'friction.model': 'coulomb_viscous', 'plant.part.times': [1.0],
                       'disturbance.push.t_start': PUSH},
        'effort_controller': {'reference.rest_times': [0.6, 1.6]}}


def scenario(**sim):
    over = {node: dict(values) for node, values in FAST.items()}
    over['almega_sim'].update(sim)
    return load_scenario('pick', overrides=over)


@pytest.fixture(scope='module')
def runs():
    """Not told, told at the pick (observer and controller), told the observer only, and
    the same run without a part."""
    sc = scenario()
    cycle = part_cycle(sc.values['almega_sim'])
    return {'none': run_closed_loop(sc),
            'told': run_closed_loop(sc, teller=TellPartCycle(cycle)),
            'observer only': run_closed_loop(sc, teller=TellPartCycle(cycle),
                                             tell_controller=False),
            'no part': run_closed_loop(scenario(**{'plant.part.mass': 0.0})),
            'late': run_closed_loop(sc, teller=TellPartCycle(cycle, 0.1))}


def test_packaged_pick_scenarios_load():
    """The three arms' pick scenarios: a part cycle, rest phases around each pick and place,
    the push while the part is held."""
    for name in ('pick', 'pick_almega16', 'pick_ur5'):
        sc = load_scenario(name)
        cycle = part_cycle(sc.values['almega_sim'])
        rests = sc.values['effort_controller']['reference.rest_times']
        windows = list(zip(rests[::2], rests[1::2]))
        assert cycle.part.mass == 2.0 and np.linalg.norm(cycle.part.com) > 0.05
        assert all(any(a < t < b for a, b in windows) for t in cycle.times), name
        push = sc.values['almega_sim']['disturbance.push.t_start']
        assert cycle.held(push) and push < sc.duration


def test_not_told_the_part_is_a_collision(runs):
    """Not told, the held part flags a collision 12-18 ms after the pick (measured 18 ms
    here, 12 ms on the realistic plant) and keeps it latched."""
    r = runs['none']
    first = r.t[r.collision][0]
    assert 1.0 < first < 1.03
    fp = metrics.false_positives(r.t, r.collision, [(PUSH, r.t[-1])])
    assert fp.count == 1 and fp.duration > 1.4


def test_told_late_the_flag_stays_latched_and_the_estimate_recovers(runs):
    """Told 100 ms after the pick: the collision flagged meanwhile stays latched (the change
    does not touch the detector), and the estimate returns to what it is without a part
    (11.2 N·m on joint 2 before it is told, 0.003 N·m off from 0.3 s after)."""
    r = runs['late']
    first = r.t[r.collision][0]
    assert first < 1.03 and r.collision[r.t >= first].all()
    later = (r.t > 1.4) & (r.t < PUSH)
    base = runs['no part']
    error = np.abs(r.tau_hat[r.primary] - base.tau_hat[base.primary])[later].max()
    assert error < 0.01, error


def test_told_at_the_pick_no_false_positive_and_the_push_as_without_a_part(runs):
    """Told at the pick: no false positive, no flag at the switch, and the push detected as
    fast as without a part (5 ms both; the criterion: within + 2 ms)."""
    for way in ('told', 'observer only', 'no part'):
        r = runs[way]
        assert metrics.false_positives(r.t, r.collision, [(PUSH, r.t[-1])]).count == 0, way
    base = metrics.detection_delay(runs['no part'].t, runs['no part'].collision, PUSH)
    told = metrics.detection_delay(runs['told'].t, runs['told'].collision, PUSH)
    assert base < 0.01 and told <= base + 0.002


def test_the_controller_uses_the_payload(runs):
    """Declared to effort_controller, the part is in its gravity and feedforward terms: the
    static tracking error it leaves at rest after the pick (1.1-1.6 s) shrinks."""
    rest = (runs['told'].t > 1.1) & (runs['told'].t < 1.6)

    def error(way):
        r = runs[way]
        return np.abs(r.q_des - r.q_true)[rest].mean(axis=0)
    told, untold = error('told'), error('observer only')
    assert np.all(told <= untold)
    assert told[1] < 0.5 * untold[1], (told, untold)


def test_simulate_tells_the_payload(capsys):
    """``simulate --tell-payload 0`` on the shortened pick: told after the pick's state, never
    flagged; not told, flagged 18 ms after the pick; a scenario without a part is refused."""
    from almega_fto_ros.cli import simulate
    sets = ['--set', 'almega_sim.plant.inertia_perturbation=0.0',
            '--set', 'almega_sim.plant.com_perturbation=0.0',
            '--set', 'almega_sim.plant.payload.mass=0.0',
            '--set', 'almega_sim.noise.enabled=false',
            '--set', 'almega_sim.effort_sensor.noise_stddev=0.0',
            '--set', 'almega_sim.timing.stamp_jitter=0.0',
            '--set', 'almega_sim.timing.drop_probability=0.0',
            '--set', 'almega_sim.friction.model=coulomb_viscous',
            '--set', 'almega_sim.plant.part.times=[1.0]',
            '--set', f'almega_sim.disturbance.push.t_start={PUSH}',
            '--set', 'effort_controller.reference.rest_times=[0.6,1.6]']
    assert simulate.main(['--scenario', 'pick', '--duration', '2.0', '--tell-payload', '0',
                          *sets]) == 0
    out = capsys.readouterr().out
    assert 'payload told: 2 kg after the state at 1.000 s' in out, out
    assert '(1-2 s): never flagged' in out, out
    assert 'tracking error while the part is held' in out
    assert simulate.main(['--scenario', 'pick', '--duration', '1.2', *sets]) == 0
    out = capsys.readouterr().out
    assert 'payload told: never' in out and 'first 18 ms after the pick' in out, out
    assert simulate.main(['--scenario', 'paper_table1', '--duration', '0.1',
                          '--tell-payload', '0']) == 2
    assert 'plant.part.mass > 0' in capsys.readouterr().err


def test_realistic_plant_true_model_told_as_without_a_part(tmp_path):
    """The pick scenario's realistic plant (noise, friction, jitter, gaps), shortened, with
    the plant's true model (``simulate --export-plant``; an identified model is within 0.1 %
    of it, docs/REAL_ARM.md) and real_arm's thresholds: not told, flagged 18 ms after the
    pick; told, no false positive and the push after 5 ms as without a part; the residual
    before the push 2.4 N·m on joint 2 (threshold 3.6) told and without a part alike."""
    from almega_fto_ros.cli.simulate import export_plant
    over = {'almega_sim': {'duration': 3.0, 'plant.part.times': [1.0],
                           'disturbance.push.t_start': PUSH},
            'effort_controller': {'reference.rest_times': [0.6, 1.6]}}
    true_model = export_plant(load_scenario('pick', overrides=over), tmp_path)[1]
    out = {}
    for way in ('none', 'told', 'no part'):
        o = {node: dict(values) for node, values in over.items()}
        if way == 'no part':
            o['almega_sim']['plant.part.mass'] = 0.0
        sc = load_scenario('pick', overrides=o, extra_files=[true_model])
        teller = TellPartCycle(part_cycle(sc.values['almega_sim'])) if way == 'told' else None
        out[way] = r = run_closed_loop(sc, teller=teller)
        assert r.collision.any()
    r = out['none']
    assert 1.0 < r.t[r.collision][0] < 1.03
    for way in ('told', 'no part'):
        r = out[way]
        assert metrics.false_positives(r.t, r.collision, [(PUSH, r.t[-1])]).count == 0, way
        free = (r.t > 0.5) & (r.t < PUSH)
        assert np.abs(r.tau_hat[r.primary] - r.tau_d)[free].max() < 3.0, way
    delay = {way: metrics.detection_delay(out[way].t, out[way].collision, PUSH)
             for way in ('told', 'no part')}
    assert delay['no part'] < 0.01 and delay['told'] <= delay['no part'] + 0.002
