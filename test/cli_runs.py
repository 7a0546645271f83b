"""The command-line steps the real-arm path tests share (test/core/test_pipeline.py, the Almega;
test/ros/test_first_hour.py, the UR5 and the Panda): a tool run in-process, the held-out
residual of a recording as ``replay`` reports it and the identification's criteria on it, a
value of a simulate table."""

import contextlib
import io
import json
from pathlib import Path
from typing import Iterable, List

import numpy as np

from almega_fto_ros.cli.main import main as almega_fto

#: Noise and timing seeds of the second contact-free run (calibrate's), not the first's.
OTHER_SEEDS = ['--set', 'almega_sim.noise.seed=11', '--set', 'almega_sim.effort_sensor.seed=12',
               '--set', 'almega_sim.timing.seed=13']
#: The observers compared; the 5x criterion is asserted for the momentum FTO at alpha = 1 (the
#: GMO's floor on a heavy axis is its K0 M q_dot-noise, see docs/REAL_ARM.md, "On a real arm").
OBSERVERS = {'gmo': ['--set', 'fto_observer.observer=gmo'],
             'fto_momentum_a1': ['--set', 'fto_observer.observer=fto_momentum',
                                 '--set', 'fto_observer.alpha=1.0']}


def tool(argv: Iterable) -> str:
    """Run ``almega-fto ARGV`` and return what it printed; fail with its output otherwise."""
    argv = [str(a) for a in argv]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = almega_fto(argv)
    assert code == 0, f'almega-fto {argv}\n{out.getvalue()[-3000:]}\n{err.getvalue()[-3000:]}'
    return out.getvalue()


def residual_rms(bag: Path, params: List[Path], sets: List[str], tmp: Path,
                 name: str) -> np.ndarray:
    """The residual RMS per joint [N·m] of ``replay --from 70%`` (the held-out part) of ``bag``
    with the ``params`` files and ``sets``. The residual alone: no contact localization of the
    states the detector flags (the nominal model's residual flags many; localizing them was
    40 % of the pipeline test's time)."""
    path = tmp / f'{name}.json'
    argv = ['replay', bag, '--no-progress', '--from', '70%', '--json', path, '--overwrite',
            *sets, '--set', 'fto_observer.localization.enabled=false']
    for p in params:
        argv += ['--params-file', p]
    tool(argv)
    return np.array(json.loads(path.read_text())['residual']['rms'])


def check_held_out_residuals(label: str, bag: Path, identified: Path, plant: Path,
                             tmp: Path) -> None:
    """The identification's criteria on the held-out 30 % of ``bag`` (docs/REAL_ARM.md): for
    each observer of :data:`OBSERVERS` the residual with the ``identified`` params within 1.2x
    of the one with the TRUE ``plant`` model's (the floor the noise sets), and for the momentum
    FTO at alpha = 1 at least 5x below the nominal one, on every joint. The figures are printed
    (``pytest -s``)."""
    ratios = {}
    for observer, sets in OBSERVERS.items():
        nominal = residual_rms(bag, [], sets, tmp, 'nominal')
        ided = residual_rms(bag, [identified], sets, tmp, 'identified')
        true = residual_rms(bag, [plant], sets, tmp, 'true')
        print(f'\n{label} {observer}: held-out residual RMS nominal {np.round(nominal, 3)}, '
              f'identified {np.round(ided, 3)}, true {np.round(true, 3)}')
        ratios[observer] = (ided / true, nominal / ided)
    for observer in OBSERVERS:
        assert np.all(ratios[observer][0] <= 1.2), (observer, ratios[observer])
    assert np.all(ratios['fto_momentum_a1'][1] >= 5.0), ratios


def table_value(table: dict, prefix: str) -> float:
    """Return the 'all' row's value of the first column of a simulate table whose name starts
    with ``prefix`` (inf for none)."""
    for column, cell in table['columns'].items():
        if column.startswith(prefix):
            value = cell['values'][0]
            return np.inf if value is None else float(value)
    raise KeyError(f'{prefix} not in {list(table["columns"])}')
