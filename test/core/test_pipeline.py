"""The path from a real arm's recording to a calibrated observer, end to end, on three arms.

For the Almega 16 (the packaged ``identification`` and ``real_arm`` scenarios) and for a
perturbed UR5 and Panda (public URDFs of the ``example-robot-data`` wheel, the packaged
``ur5_real`` and ``panda_real`` scenarios), with the commands a user runs:

1. ``excite`` (UR5, Panda; the Almega's trajectory is packaged) -> an excitation trajectory;
2. ``simulate --out ident.mcap`` on the realistic plant (model error, payload, sigmoid friction,
   torque and velocity noise, stamp jitter, drops) -> the contact-free recording;
3. ``identify`` -> identified URDF + params;
4. ``replay --from 70%`` on the held-out part with the nominal, the identified and the TRUE
   plant model (``simulate --export-plant``): the identified residual is within 1.2x of the
   true model's (the floor the noise sets) and at least 5x below the nominal one, every joint;
5. ``calibrate`` on another contact-free run (other noise seeds) -> thresholds;
6. ``simulate`` contact-free, then a 150 N push on the tool, with the identified model and the
   thresholds: no false positive, the push detected within 1.5 x the arm's measured delay
   (4-7 ms, :data:`PUSH_DELAY_FACTOR`).
"""

import json

import numpy as np
import pytest
import yaml

from almega_fto_ros.cli import calibrate, excite, identify, replay, simulate

pytest.importorskip('cmeel')
OTHER_SEEDS = ['--set', 'almega_sim.noise.seed=11', '--set', 'almega_sim.effort_sensor.seed=12',
               '--set', 'almega_sim.timing.seed=13']
#: The observers compared; the 5x criterion is asserted for the momentum FTO at alpha = 1 (the
#: GMO's floor on a heavy axis is its K0 M q_dot-noise, see docs/REAL_ARM.md, "On a real arm").
OBSERVERS = {'gmo': ['--set', 'fto_observer.observer=gmo'],
             'fto_momentum_a1': ['--set', 'fto_observer.observer=fto_momentum',
                                 '--set', 'fto_observer.alpha=1.0']}

ARMS = {
    'almega16': dict(scenario='real_arm', ident='identification',
                     model=['--model', 'almega16_3axis'],
                     ident_duration=40.0, free_duration=20.0, test_duration=30.5, push=30.0,
                     push_delay_ms=7.0),
    'ur5': dict(scenario='ur5_real', ident=None,
                model=['--urdf', 'package://example-robot-data/robots/ur_description/urdf/'
                       'ur5_robot.urdf', '--joints', 'shoulder_pan_joint,shoulder_lift_joint,'
                       'elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint',
                       '--tool-frame', 'tool0'],
                ident_duration=30.0, free_duration=15.0, test_duration=20.5, push=20.0,
                push_delay_ms=5.0),
    'panda': dict(scenario='panda_real', ident=None,
                  model=['--urdf', 'package://example-robot-data/robots/panda_description/urdf/'
                         'panda.urdf', '--joints', ','.join(f'panda_joint{i}'
                                                            for i in range(1, 8)),
                         '--base-frame', 'panda_link0', '--tool-frame', 'panda_hand_tcp'],
                  ident_duration=30.0, free_duration=15.0, test_duration=20.5, push=20.0,
                  push_delay_ms=4.0),
}
#: Each arm's ``push_delay_ms`` is its measured detection delay of the push (2026-12-25; the
#: 1 ms grid: Almega 7, UR5 5, Panda 4 ms; docs/REAL_ARM.md has the Almega's 6 ms after its
#: longer calibration run); the test allows 1.5 x of it.
PUSH_DELAY_FACTOR = 1.5


def _run(main, argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    assert code == 0, f'{main.__module__} {argv}\n{out.out}\n{out.err}'
    return out.out


def _residual(bag, params, sets, tmp, capsys, name):
    # the residual alone: no contact localization of the states the detector flags (the
    # nominal model's residual flags many; localizing them was 40 % of this test's time)
    path = tmp / f'{name}.json'
    argv = [str(bag), '--no-progress', '--from', '70%', '--json', str(path), '--overwrite', *sets,
            '--set', 'fto_observer.localization.enabled=false']
    for p in params:
        argv += ['--params-file', str(p)]
    _run(replay.main, argv, capsys)
    return np.array(json.loads(path.read_text())['residual']['rms'])


@pytest.fixture(scope='module', params=sorted(ARMS))
def arm(request, tmp_path_factory):
    return request.param, ARMS[request.param], tmp_path_factory.mktemp(request.param)


def test_excite_record_identify_replay_calibrate_detect(arm, capsys):
    name, cfg, tmp = arm
    # 1. the excitation trajectory (the Almega's is packaged in the identification scenario)
    ident_scenario = cfg['ident'] or cfg['scenario']
    layers = []
    if cfg['ident'] is None:
        _run(excite.main, cfg['model'] + ['--harmonics', '4', '--restarts', '1',
                                          '--max-iter', '40', '--out', str(tmp / 'exc')],
             capsys)
        exc = yaml.safe_load((tmp / 'exc' / 'excitation.yaml').read_text())
        # contact-free identification run: no push
        exc['almega_sim']['ros__parameters']['disturbances'] = ['']
        (tmp / 'exc.yaml').write_text(yaml.safe_dump(exc))
        layers = ['--params-file', str(tmp / 'exc.yaml')]
    # 2. the contact-free recording on the realistic plant, and the true plant for the floor
    ident = tmp / 'ident.mcap'
    _run(simulate.main, ['--scenario', ident_scenario, *layers, '--duration',
                         str(cfg['ident_duration']), '--out', str(ident),
                         '--export-plant', str(tmp / 'plant')], capsys)
    # 3. identification
    out = _run(identify.main, [str(ident), *cfg['model'], '--out', str(tmp / 'id')], capsys)
    assert 'condition' in out
    identified = tmp / 'id' / 'identified.yaml'
    # 4. the phantom torque on the held-out part: nominal, identified, true plant
    ratios = {}
    for observer, sets in OBSERVERS.items():
        nominal = _residual(ident, [], sets, tmp, capsys, 'nominal')
        ided = _residual(ident, [identified], sets, tmp, capsys, 'identified')
        true = _residual(ident, [tmp / 'plant' / 'plant.yaml'], sets, tmp, capsys, 'true')
        with capsys.disabled():     # the figures, for the record (pytest -s)
            print(f'\n{name} {observer}: held-out residual RMS nominal {np.round(nominal, 3)}, '
                  f'identified {np.round(ided, 3)}, true {np.round(true, 3)}')
        ratios[observer] = (ided / true, nominal / ided)
    for observer in OBSERVERS:
        assert np.all(ratios[observer][0] <= 1.2), (observer, ratios[observer])
    assert np.all(ratios['fto_momentum_a1'][1] >= 5.0), ratios
    # 5. thresholds from another contact-free run with the identified model
    free = tmp / 'free.mcap'
    _run(simulate.main, ['--scenario', cfg['scenario'], '--params-file', str(identified),
                         *OTHER_SEEDS, '--duration', str(cfg['free_duration']),
                         '--out', str(free)], capsys)
    thresholds = tmp / 'thresholds.yaml'
    # margin 2 (calibrate's default is 1.5): the test's calibration runs are 15-20 s only
    _run(calibrate.main, [str(free), '--no-progress', '--params-file', str(identified),
                          '--margin', '2.0', '--out', str(thresholds)], capsys)
    # 6. contact-free, then the 150 N push: identified model and calibrated thresholds
    _run(simulate.main, ['--scenario', cfg['scenario'], '--params-file', str(identified),
                         '--params-file', str(thresholds), '--duration',
                         str(cfg['test_duration']), '--set',
                         f"almega_sim.disturbance.push.t_start={cfg['push']}",
                         '--json', str(tmp / 'test.json')], capsys)
    tables = json.loads((tmp / 'test.json').read_text())
    if name == 'almega16':
        _tune_picks_the_packaged_default(free, identified, tmp, capsys)
    col = tables['collision']
    with capsys.disabled():
        print(f"\n{name}: thresholds {yaml.safe_load(thresholds.read_text())}; "
              f"collision {col['columns']}")
    assert _value(col, 'false positives') == 0
    assert _value(col, 'delay push') <= PUSH_DELAY_FACTOR * cfg['push_delay_ms'], col


def _value(table: dict, prefix: str) -> float:
    """Return the 'all' row's value of the first column whose name starts with ``prefix``."""
    for column, cell in table['columns'].items():
        if column.startswith(prefix):
            value = cell['values'][0]
            return np.inf if value is None else float(value)
    raise KeyError(f'{prefix} not in {list(table["columns"])}')


#: The hand-picked candidates of the Almega's tune check (a part of tune's default grid).
TUNE_GRID = ['gmo:K0=25,100', 'fto_momentum:alpha=0.7,0.9,1:K1/K2=100/2500,200/1e4']


def _tune_picks_the_packaged_default(free, identified, tmp, capsys):
    """Issue 16: on the realistic plant after identification, ``tune`` chooses a candidate
    with no false positive and the shortest worst delay, and the packaged default (momentum
    FTO, alpha = 1, K1 = 200, K2 = 1e4) is that choice or within 1 ms of it."""
    from almega_fto_ros.cli import tune
    from almega_fto_ros.core.scenario import load_scenario
    grid = [arg for spec in TUNE_GRID for arg in ('--grid', spec)]
    _run(tune.main, [str(free), '--no-progress', '--params-file', str(identified), *grid,
                     '--out', str(tmp / 'tuned.yaml'), '--json', str(tmp / 'tune.json')],
         capsys)
    table = json.loads((tmp / 'tune.json').read_text())
    rows = table['candidates']
    assert len(rows) == 8
    chosen = next(r for r in rows if r['chosen'])
    admissible = [r for r in rows if r['admissible']]
    assert chosen['false_positives'] == 0 and chosen['undetected'] == 0
    assert chosen['worst_delay_s'] <= min(r['worst_delay_s'] for r in admissible) + 1e-6
    default = load_scenario('default').values['fto_observer']
    packaged = next(r for r in rows if r['observer'] == default['observer']
                    and r['gains'].get('alpha') == default['alpha']
                    and r['gains'].get('K1') == default['K1'])
    with capsys.disabled():
        print(f"\nalmega16 tune: chosen {chosen['label']} ({chosen['worst_delay_s'] * 1e3:.1f} "
              f"ms), packaged default {packaged['label']} "
              f"({packaged['worst_delay_s'] * 1e3:.1f} ms)")
    assert packaged['admissible']
    assert packaged['worst_delay_s'] <= chosen['worst_delay_s'] + 0.001
