"""The path from a real arm's recording to a calibrated observer, end to end, on the Almega 16.

For the Almega 16 (the packaged ``identification`` and ``real_arm`` scenarios), with the commands
a user runs (the same path on a perturbed UR5 and Panda, public URDFs of the
``example-robot-data`` wheel and the packaged ``ur5_real`` and ``panda_real`` scenarios, is
``test/ros/test_first_hour.py``'s :func:`test_identified_residual_and_calibrated_push`, on the
identification of the README's five commands):

1. the excitation trajectory is the packaged one;
2. ``simulate --out ident.mcap`` on the realistic plant (model error, payload, sigmoid friction,
   torque and velocity noise, stamp jitter, drops) -> the contact-free recording;
3. ``identify`` -> identified URDF + params;
4. ``replay --from 70%`` on the held-out part with the nominal, the identified and the TRUE
   plant model (``simulate --export-plant``): the identified residual is within 1.2x of the
   true model's (the floor the noise sets) and at least 5x below the nominal one, every joint;
5. ``calibrate`` on another contact-free run (other noise seeds) -> thresholds;
6. ``simulate`` contact-free, then a 150 N push on the tool, with the identified model and the
   thresholds: no false positive, the push detected within 1.5 x the arm's measured delay
   (7 ms, :data:`PUSH_DELAY_FACTOR`).
"""

import json

import pytest
import yaml

from cli_runs import check_held_out_residuals, OTHER_SEEDS, table_value, tool

pytest.importorskip('cmeel')
ARMS = {
    'almega16': dict(scenario='real_arm', ident='identification',
                     model=['--model', 'almega16_3axis'],
                     ident_duration=40.0, free_duration=20.0, test_duration=30.5, push=30.0,
                     push_delay_ms=7.0),
}
#: ``push_delay_ms`` is the measured detection delay of the push (2026-12-25, on the 1 ms grid;
#: docs/REAL_ARM.md has the Almega's 6 ms after its longer calibration run); the test allows
#: 1.5 x of it.
PUSH_DELAY_FACTOR = 1.5


@pytest.fixture(scope='module', params=sorted(ARMS))
def arm(request, tmp_path_factory):
    return request.param, ARMS[request.param], tmp_path_factory.mktemp(request.param)


def test_excite_record_identify_replay_calibrate_detect(arm, capsys):
    name, cfg, tmp = arm
    # 1. the excitation trajectory is packaged in the identification scenario; 2. the
    # contact-free recording on the realistic plant, and the true plant for the floor
    ident = tmp / 'ident.mcap'
    tool(['simulate', '--scenario', cfg['ident'], '--duration', cfg['ident_duration'],
          '--out', ident, '--export-plant', tmp / 'plant'])
    # 3. identification
    out = tool(['identify', ident, *cfg['model'], '--out', tmp / 'id'])
    assert 'condition' in out
    identified = tmp / 'id' / 'identified.yaml'
    # 4. the phantom torque on the held-out part: nominal, identified, true plant
    check_held_out_residuals(name, ident, identified, tmp / 'plant' / 'plant.yaml', tmp)
    # 5. thresholds from another contact-free run with the identified model
    free = tmp / 'free.mcap'
    tool(['simulate', '--scenario', cfg['scenario'], '--params-file', identified, *OTHER_SEEDS,
          '--duration', cfg['free_duration'], '--out', free])
    thresholds = tmp / 'thresholds.yaml'
    # margin 2 (calibrate's default is 1.5): the test's calibration runs are 15-20 s only
    tool(['calibrate', free, '--no-progress', '--params-file', identified, '--margin', '2.0',
          '--out', thresholds])
    # 6. contact-free, then the 150 N push: identified model and calibrated thresholds
    tool(['simulate', '--scenario', cfg['scenario'], '--params-file', identified,
          '--params-file', thresholds, '--duration', cfg['test_duration'], '--set',
          f"almega_sim.disturbance.push.t_start={cfg['push']}", '--json', tmp / 'test.json'])
    tables = json.loads((tmp / 'test.json').read_text())
    if name == 'almega16':
        _tune_picks_the_packaged_default(free, identified, tmp, capsys)
    col = tables['collision']
    with capsys.disabled():
        print(f"\n{name}: thresholds {yaml.safe_load(thresholds.read_text())}; "
              f"collision {col['columns']}")
    assert table_value(col, 'false positives') == 0
    assert table_value(col, 'delay push') <= PUSH_DELAY_FACTOR * cfg['push_delay_ms'], col


#: The hand-picked candidates of the Almega's tune check (a part of tune's default grid).
TUNE_GRID = ['gmo:K0=25,100', 'fto_momentum:alpha=0.7,0.9,1:K1/K2=100/2500,200/1e4']


def _tune_picks_the_packaged_default(free, identified, tmp, capsys):
    """Issue 16: on the realistic plant after identification, ``tune`` chooses a candidate
    with no false positive and the shortest worst delay, and the packaged default (momentum
    FTO, alpha = 1, K1 = 200, K2 = 1e4) is that choice or within 1 ms of it."""
    from almega_fto_ros.core.scenario import load_scenario
    grid = [arg for spec in TUNE_GRID for arg in ('--grid', spec)]
    tool(['tune', free, '--no-progress', '--params-file', identified, *grid,
          '--out', tmp / 'tuned.yaml', '--json', tmp / 'tune.json'])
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
