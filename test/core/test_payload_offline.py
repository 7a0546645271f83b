"""``almega-fto payload BAG`` (offline/payload.py, core/identification/payload_fit.py): the
mass, centre of mass and inertia of a part held during a recording with motion, on the
Almega 16 of the ``identification`` scenario and a UR5 (config/scenarios/ur5_real.yaml), each with
a 2 kg part (test/payload_runs.py), the arm's model the true plant's (``simulate
--export-plant``); the params file written is one the nodes and replay take.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from almega_fto_ros.cli import main as cli_main
from almega_fto_ros.cli import payload as payload_cli
from almega_fto_ros.cli import simulate
from almega_fto_ros.core import params as P
from almega_fto_ros.core.scenario import build_model, build_reference, load_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from payload_runs import arm_model, PART, run, write_bag  # noqa: E402

#: The runs and the bounds asserted (the issue's: 3 % and 1 cm; these are 1.5-4x the figures
#: measured, docs/PAYLOAD.md).
ARMS = {'almega3': dict(scenario='identification', duration=15.0, mass_tol=0.005, com_tol=0.006),
        'ur5': dict(scenario='ur5_real', duration=10.0, mass_tol=0.002,
                    com_tol=0.001)}


@pytest.fixture(scope='module', params=sorted(ARMS))
def recording(request, tmp_path_factory):
    """A bag of the arm moving with the part, and the arm's true-model params file."""
    name, cfg = request.param, ARMS[request.param]
    tmp = tmp_path_factory.mktemp(name)
    sc = load_scenario(cfg['scenario'])
    arm = arm_model(sc.values[P.SIM])
    ref = build_reference(sc.values[P.CONTROLLER], arm.n)
    t, q, v, effort = run(cfg['scenario'], ref, cfg['duration'], arm)
    bag = write_bag(tmp / 'held.mcap', arm.joint_names, t, q, v, effort)
    assert simulate.main(['--scenario', cfg['scenario'], '--duration', '0.01',
                          '--export-plant', str(tmp / 'plant')]) == 0
    return name, tmp, bag, tmp / 'plant' / 'plant.yaml'


def test_payload_from_a_recording_with_motion(recording, capsys):
    """Mass within 3 % and com within 1 cm of the 2 kg part (measured: docs/PAYLOAD.md),
    physically consistent; the params file builds a model that carries the estimate."""
    name, tmp, bag, plant = recording
    cfg = ARMS[name]
    out, js = tmp / 'payload.yaml', tmp / 'payload.json'
    code = cli_main.main(['payload', str(bag), '--params-file', str(plant), '--start', '1s',
                          '--out', str(out), '--json', str(js)])
    text = capsys.readouterr()
    assert code == 0, text.err
    print(f'\n{name}: {text.out}')
    est = json.loads(js.read_text())
    values = est['values']
    com = np.array([values['com_x'], values['com_y'], values['com_z']])
    assert abs(values['mass'] - 2.0) <= cfg['mass_tol'] * 2.0
    assert np.all(np.abs(com - PART['com']) <= cfg['com_tol'])
    assert all(est['std'][k] is not None for k in ('mass', 'com_x', 'com_y', 'com_z'))
    mass, lowest, triangle = est['consistency']
    assert mass > 0 and lowest > 0 and triangle > 0
    doc = yaml.safe_load(out.read_text())
    for node in (P.OBSERVER, P.CONTROLLER):
        body = doc[node]['ros__parameters']['payload']
        assert body['mass'] == pytest.approx(values['mass'], rel=1e-5)
    # the written file is a params file the nodes take: layered after the arm's
    values = P.with_defaults(P.OBSERVER, P.node_params([str(plant), str(out)], P.OBSERVER))
    model = build_model(values)
    assert model.payload.mass == pytest.approx(est['values']['mass'], rel=1e-5)


def test_refusals(recording, capsys):
    """A segment too short, a segment outside the recording, an existing output."""
    name, tmp, bag, plant = recording
    out = tmp / 'short.yaml'
    base = ['payload', str(bag), '--params-file', str(plant), '--out', str(out)]
    assert cli_main.main(base + ['--start', '1s', '--end', '1.3s']) == 2
    assert 'data rows after filtering' in capsys.readouterr().err
    assert cli_main.main(base + ['--start', '100s']) == 2
    assert "'--start/--end'" in capsys.readouterr().err
    out.write_text('x')
    assert cli_main.main(base) == 2
    assert 'use --overwrite' in capsys.readouterr().err
    assert payload_cli.parse_args([str(bag), '--out', 'x']).start == ''
