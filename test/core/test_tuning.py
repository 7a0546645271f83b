"""``tune`` (issue 16): observer, gains and thresholds chosen on a contact-free recording.

The method's key step is checked against the simulator: replaying a contact-free run with the
torque lowered by a step gives the estimate of a run with that step as an external
disturbance (to the simulator's own smearing of the discontinuity, measured below). Then the
command on a realistic-plant recording with the true plant as the model: every candidate in
the table, the chosen one admissible and the fastest of those, its params file loading into
``replay`` with no false flag, and bad input refused with one line.
"""

import json
import math

import numpy as np
import pytest
import yaml

from almega_fto_ros.cli import replay as replay_cli
from almega_fto_ros.cli import tune as tune_cli
from almega_fto_ros.cli.simulate import export_plant
from almega_fto_ros.offline.thresholds import thresholds
from almega_fto_ros.offline.replay import load, ReplayOptions
from almega_fto_ros.offline.tune import FIGURE
from almega_fto_ros.core.analysis import tuning as T
from almega_fto_ros.core.closed_loop import run_closed_loop
from almega_fto_ros.core.dynamics.model import as_vector
from almega_fto_ros.core.estimation import kernel
from almega_fto_ros.core.estimation.stream import build_stream, run_stream
from almega_fto_ros.core.scenario import build_model, load_scenario
from almega_fto_ros.errors import ParameterError
from almega_fto_ros.recording.run_bag import write_run_bag
from almega_fto_ros.recording.samples import read_joint_stream

import plotted

#: A small grid for the command tests (5 candidates, both forms, alpha < 1 and = 1).
GRID = ['--grid', 'gmo:K0=25,100,400', '--grid', 'fto_momentum:alpha=0.7,1:K1/K2=200/1e4']
#: Exact-simulation check: contact at state K0 (0.5 s), watched W states (0.3 s).
K0, W = 500, 300
#: RK4 substeps of that check: the simulator smears a discontinuity over the first substep.
SUBSTEPS = 10


# -- the equivalence: torque lowered by tau_ext == external torque tau_ext -----------------


def _exact(disturbance=None):
    """The default scenario (exact model, no noise), 0.8 s, with an optional disturbance; the
    FTO at alpha = 0.7 (the finite-time form, whatever the package default)."""
    sim = {'duration': 0.8, 'disturbances': [''], 'substeps': SUBSTEPS}
    if disturbance:
        sim['disturbances'] = ['kick']
        sim.update({f'disturbance.kick.{k}': v for k, v in disturbance.items()})
    return load_scenario('default', {'almega_sim': sim, 'fto_observer': {'alpha': 0.7}})


@pytest.fixture(scope='module')
def exact_runs():
    """A contact-free run, one with a 20 N·m step on joint 2 and one with a 150 N tool push,
    both starting just after state K0 (gmo and fto_momentum alpha = 0.7 side by side)."""
    observers = ['gmo', 'fto_momentum']
    free = run_closed_loop(_exact(), observers)
    t_start = float(free.t[K0]) + 1e-9
    step = run_closed_loop(_exact({'type': 'step', 'value': [0.0, 20.0, 0.0],
                                   't_start': t_start}), observers)
    push = run_closed_loop(_exact({'type': 'tool_force', 'force': [-150.0, 0.0, 0.0],
                                   't_start': t_start, 'duration': 10.0}), observers)
    return free, step, push


def _recording(run) -> T.Recording:
    return T.Recording(list(run.joint_names), np.round(run.stamp * 1e9).astype(np.int64),
                       run.t, run.q, run.v, run.effort)


@pytest.mark.parametrize('kind', ['step', 'tool'])
def test_replayed_contact_equals_a_simulated_one(exact_runs, kind):
    """The estimate of the contact-free run replayed with ``tau - tau_ext`` equals the
    estimate of the simulated contact: for the step to 0.04 N·m (measured 0.032 N·m for the
    GMO, 0.024 for the FTO: the simulator's RK4 misses 1/6 of the step's first substep, an
    impulse of 20 N·m x h / (6 x 10); 0.32 N·m with one substep); for the tool force to the
    torque difference the changed motion makes (J(q) along another path, 0.17-0.23 N·m here)
    plus 0.04 N·m."""
    free, step, push = exact_runs
    hit = step if kind == 'step' else push
    rec = _recording(free)
    values = dict(_exact().values['fto_observer'], rate_hz=1000.0)
    model = build_model(values)
    settings = T.TuningSettings(thresholds, directions=['-x'], starts=1, window=0.3)
    ks = range(K0 + 1, K0 + 1 + W)
    if kind == 'step':
        torque = [rec.tau[k] - np.array([0.0, 20.0, 0.0]) for k in ks]
    else:
        # the tuning's own reference contact, moved to K0
        parts = T.Parts(0, K0 - 100, K0 + 1 + W)
        made = T.reference_contacts(rec, model, parts, settings)
        tool = [c for c in made if c.kind == 'tool']
        assert len(tool) == 1 and tool[0].label == 'tool -x 150 N'
        J = {k: model.tool_jacobian(rec.q[k])[:3] for k in range(K0, ks.stop)}
        torque = [rec.tau[k] - 0.5 * (J[k - 1] + J[k]).T @ np.array([-150.0, 0.0, 0.0])
                  for k in ks]
    contact = T.ReferenceContact(kind, kind, K0, torque)
    ext = rec.tau[K0 + 1:K0 + 1 + W] - np.array(torque)
    motion = np.abs(ext - hit.tau_d[K0 + 1:K0 + 1 + W]).max()
    if kind == 'step':
        assert motion < 1e-12
    for name, gains in (('gmo', {}), ('fto_momentum', {'alpha': 0.7})):
        stream = build_stream({**values, **gains}, model, name)
        for k in range(K0 + 1):
            stream.push(rec.stamps[k], rec.q_rows[k], rec.v_rows[k], rec.tau_rows[k], False)
        before = stream.observer.tau_d_hat
        out = T.contact_response(stream, rec, contact, full=True)
        assert np.array_equal(stream.observer.tau_d_hat, before)    # the original is intact
        simulated = hit.tau_hat[name][K0 + 1:K0 + 1 + W]
        err = np.abs(out.estimates - simulated).max()
        print(f'FIGURE replayed vs simulated {kind} ({name}): max |difference| {err:.4f} N·m, '
              f'torque difference of the changed motion {motion:.4f} N·m, response peak '
              f'{np.abs(simulated).max():.1f} N·m')
        assert err < motion + 0.04


# -- the grid --------------------------------------------------------------------------------


def test_default_grid_and_specs():
    values = dict(load_scenario('default').values['fto_observer'])
    grid = T.parse_grid(T.DEFAULT_GRID, values)
    assert len(grid) == 20 and len({c.label for c in grid}) == 20
    gmo = [c for c in grid if c.observer == 'gmo']
    assert [c.gains['K0'] for c in gmo] == [25, 50, 100, 200, 400]
    fto = [c for c in grid if c.observer == 'fto_momentum']
    assert {(c.gains['K1'], c.gains['K2']) for c in fto} == {(100, 2500), (200, 1e4),
                                                             (400, 4e4)}
    assert sorted({c.gains['alpha'] for c in fto}) == [0.6, 0.7, 0.8, 0.9, 1.0]
    assert grid[7].label == 'fto_momentum alpha=0.6 K1=400 K2=40000'
    # gains left out are the configured ones; duplicates are dropped
    (one,) = T.parse_grid(['fto_momentum:alpha=0.8', 'fto_momentum:alpha=0.8'], values)
    assert one.gains == {'K1': values['K1'], 'K2': values['K2'], 'alpha': 0.8}
    for bad in ('nope:K0=1', 'gmo', 'gmo:K1=1', 'gmo:K0=a', 'gmo:K0=1:K0=2',
                'fto_momentum:K1/K2=1', 'gmo:K0=nan', 'gmo:K0'):
        with pytest.raises(ParameterError) as info:
            T.parse_grid([bad], values)
        assert info.value.name == '--grid'


def _result(label, fp=0, delays=(0.01,), margin=2.0):
    peak = np.array([1.0])
    return T.CandidateResult(T.Candidate('gmo', {'K0': label}), peak, 1.5 * peak,
                             margin * peak, peak, fp, fp, None,
                             [T.ContactOutcome('step', 's', 0.0, d, d) for d in delays], 0.0)


def test_choice_rule():
    """Admissible: no false positive and every contact detected; then the smallest worst
    delay; ties (to 1 us) go to the larger margin."""
    rs = [_result(1, fp=1, delays=(0.001,)), _result(2, delays=(0.002, math.inf)),
          _result(3, delays=(0.004, 0.009)), _result(4, delays=(0.009 + 1e-9,), margin=3.0),
          _result(5, delays=(0.005, 0.012))]
    assert T.choose(rs) == 3
    assert not rs[0].admissible and not rs[1].admissible and rs[1].undetected == 1
    assert T.choose(rs[:2]) is None
    assert sorted(rs, key=T.CandidateResult.sort_key)[0] is rs[0]


# -- on a realistic plant --------------------------------------------------------------------


@pytest.fixture(scope='module')
def real_bag(tmp_path_factory):
    """A 12 s contact-free real_arm run (model error, torque noise, jitter, drops) as a bag,
    and the true plant as a params file."""
    tmp = tmp_path_factory.mktemp('tune')
    sc = load_scenario('real_arm', {'almega_sim': {'duration': 12.0, 'disturbances': ['']}})
    result = run_closed_loop(sc, ['gmo'])
    bag = write_run_bag(result, tmp / 'free.mcap', values=sc)
    _, plant = export_plant(sc, tmp / 'plant')
    return bag, plant


@pytest.mark.parametrize('path', ['python', 'compiled'])
def test_estimates_are_replays_bit_for_bit(real_bag, monkeypatch, path):
    """A candidate's residual in the tuning is what replay's pipeline computes (the shared
    model terms change nothing), and a low threshold gives counted false positives; on the
    Python path the candidates read the terms from the cache (the compiled kernel computes
    them in C++ itself, cheaper than a lookup)."""
    if path == 'python':
        monkeypatch.setenv(kernel.ENV, 'python')
    elif not kernel.available():
        pytest.skip(kernel.describe())
    bag, plant = real_bag
    stream = read_joint_stream(bag, progress=False)
    values = dict(load_scenario('real_arm', extra_files=[str(plant)]).values['fto_observer'])
    values.update(rate_hz=1000.0, observer='gmo', K0=100.0)
    model = build_model(values)
    rec = T.Recording(list(stream.joint_names), stream.stamp_ns, stream.t, stream.q,
                      stream.v, stream.effort)
    parts = T.split_parts(rec.t, 0.0, 6.0, rec.t[-1])
    settings = T.TuningSettings(lambda r: (np.abs(r).max(0), 0.3 * np.abs(r).max(0),
                                           0.3 * np.abs(r).max(0)), starts=2)
    contacts = T.reference_contacts(rec, model, parts, settings)
    assert len(contacts) == 2 * (6 + 4)
    assert all(parts.k_split <= c.k0 and rec.t[c.k0] + 0.3 <= rec.t[-1] for c in contacts)
    cache = T.TermsCache(model, rec)
    (cand,) = T.parse_grid(['gmo:K0=100'], values)
    r = T.evaluate(cand, rec, cache, values, parts, contacts, settings)
    ref = run_stream(build_stream(values, build_model(values)), stream.stamp_ns, stream.q,
                     stream.v, stream.effort).tau_hat
    assert np.array_equal(r.peak, np.abs(ref[:parts.k_split]).max(0))
    assert np.array_equal(r.validation_peak, np.abs(ref[parts.k_split:]).max(0))
    assert r.false_positives >= 2 and r.first_false_positive >= rec.t[parts.k_split]
    assert not r.admissible
    # a second candidate reads every state's terms from the cache, windows included
    hits = cache.hits
    again = T.evaluate(cand, rec, cache, values, parts, contacts, settings)
    if path == 'python':
        assert cache.hits - hits >= len(rec)
    assert [o.delay for o in again.outcomes] == [o.delay for o in r.outcomes]
    assert np.array_equal(again.validation_peak, r.validation_peak)


def test_tune_command_on_the_real_arm(real_bag, tmp_path, capsys, monkeypatch):
    bag, plant = real_bag
    points = plotted.capture_points(monkeypatch)
    out, js = tmp_path / 'tuned.yaml', tmp_path / 'tune.json'
    code = tune_cli.main([str(bag), '--no-progress', '--params-file', str(plant), *GRID,
                          '--out', str(out), '--json', str(js), '--plot', str(tmp_path)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    data = json.loads(js.read_text())
    labels = [c['label'] for c in data['candidates']]
    assert sorted(labels) == sorted(['gmo K0=25', 'gmo K0=100', 'gmo K0=400',
                                     'fto_momentum alpha=0.7 K1=200 K2=10000',
                                     'fto_momentum alpha=1 K1=200 K2=10000'])
    assert all(label in printed.out for label in labels)
    (chosen,) = [c for c in data['candidates'] if c['chosen']]
    assert chosen['label'] == data['chosen']
    assert chosen['false_positives'] == 0 and chosen['undetected'] == 0
    ok = [c['worst_delay_s'] for c in data['candidates'] if c['admissible']]
    assert chosen['worst_delay_s'] == min(ok)
    assert len(chosen['contacts']) == 5 * (6 + 4)
    # the figure plots each candidate's worst delay [ms] against its mean contact threshold
    # (one point per candidate and reference kind, the chosen one ringed once more)
    assert (tmp_path / FIGURE).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    step_axes, tool_axes, _ = points[FIGURE]
    for drawn, key in ((step_axes, 'worst_step_delay_s'), (tool_axes, 'worst_tool_delay_s')):
        assert len(drawn) == len(data['candidates']) + 1, drawn
        for c in data['candidates']:
            x = np.mean(c['contact_threshold'])
            at = drawn[np.isclose(drawn[:, 0], x, rtol=1e-12)]
            assert len(at) == (2 if c['chosen'] else 1), (c['label'], at)
            if c[key] is not None:
                np.testing.assert_allclose(at[:, 1], 1e3 * c[key], rtol=1e-12)
    # every figure of the table is what replay's pipeline gives on the bag (not the tuning's
    # own loop); the chosen row's as printed
    figures = _check_table_against_replays(data, bag, plant)
    with capsys.disabled():
        print(f'\nFIGURE {figures}')
    (line,) = [x for x in printed.out.splitlines() if x[4:5] == '*']
    assert chosen['label'] in line and f"{1e3 * chosen['worst_step_delay_s']:.1f}" in line
    tree = yaml.safe_load(out.read_text())['fto_observer']['ros__parameters']
    assert tree['observer'] == chosen['observer']
    assert tree['collision']['collision_threshold'] == chosen['collision_threshold']
    # the params file loads as it is, and replay over the whole run raises no flag
    assert replay_cli.main([str(bag), '--no-progress', '--from', '0', '--params-file',
                            str(plant), '--params-file', str(out), '--json',
                            str(tmp_path / 'replay.json')]) == 0
    assert f'observer {chosen["observer"]} ' in capsys.readouterr().out
    assert json.loads((tmp_path / 'replay.json').read_text())['collision'][
        'flagged_states'] == 0


def _check_table_against_replays(data: dict, bag, plant) -> None:
    """Recompute tune's JSON from replays of the bag through ``run_stream`` (replay's pipeline,
    from state 0, each row's observer, gains and thresholds): every row's residual peaks,
    thresholds (calibrate's defaults: margin 1.5, ratio 1.5, floor 0.5 N·m, 4 decimals),
    margin and first false positive; the chosen row's delay for every reference contact, the
    bag's torque lowered by the contact over its window (module docstring of
    ``core/analysis/tuning.py``)."""
    stream, _, values, model = load(ReplayOptions(str(bag), progress=False,
                                                  params_file=[str(plant)]))
    t, n = stream.t, len(stream.joint_names)
    tau = (as_vector('effort_scale', values['effort_scale'], n) * stream.effort
           + as_vector('effort_offset', values['effort_offset'], n))

    def replayed(row, torque, end=len(t)):
        v = {**values, **row['gains'], 'collision.contact_threshold': row['contact_threshold'],
             'collision.collision_threshold': row['collision_threshold']}
        return run_stream(build_stream(v, model, row['observer']), stream.stamp_ns[:end],
                          stream.q[:end], stream.v[:end], torque[:end], convert=False)

    kf, ks, ke = (data['parts'][k] for k in ('k_from', 'k_split', 'k_end'))
    assert 0 <= kf < ks < ke == len(t)
    for row in data['candidates']:
        r = replayed(row, tau)
        peak = np.nanmax(np.abs(r.tau_hat[kf:ks]), axis=0)
        np.testing.assert_allclose(row['peak'], peak, rtol=1e-9, err_msg=row['label'])
        contact = np.maximum(1.5 * peak, 0.5)
        np.testing.assert_allclose(row['contact_threshold'], contact, atol=5.1e-5)
        np.testing.assert_allclose(row['collision_threshold'], 1.5 * contact, atol=1.1e-4)
        validation = np.nanmax(np.abs(r.tau_hat[ks:ke]), axis=0)
        np.testing.assert_allclose(row['validation_peak'], validation, rtol=1e-9)
        assert row['margin'] == pytest.approx(
            np.min(np.array(row['collision_threshold']) / validation), rel=1e-12)
        assert not r.collision[:ks].any(), row['label']
        flagged = np.flatnonzero(r.collision[ks:ke])
        assert (row['false_positives'] > 0) == (len(flagged) > 0), row['label']
        assert row['first_false_positive_s'] == (float(t[ks + flagged[0]]) if len(flagged)
                                                 else None), row['label']
    (chosen,) = [row for row in data['candidates'] if row['chosen']]
    names = list(stream.joint_names)
    for c in chosen['contacts']:
        k0 = int(np.searchsorted(t, c['t_start']))
        assert t[k0] == c['t_start']
        stop = min(int(np.searchsorted(t, t[k0] + 0.3 + 1e-6, 'right')), ke)
        torque = tau.copy()
        what, sign_size = c['label'].split(' ')[:2]
        if c['kind'] == 'step':
            torque[k0 + 1:stop, names.index(what)] -= float(sign_size)
        else:
            axis = 'xyz'.index(sign_size[1])
            f = np.zeros(3)
            f[axis] = 150.0 if sign_size[0] == '+' else -150.0
            J = [model.tool_jacobian(stream.q[k])[:3] for k in range(k0, stop)]
            for k in range(k0 + 1, stop):
                torque[k] -= 0.5 * (J[k - 1 - k0] + J[k - k0]).T @ f
        r = replayed(chosen, torque, stop)
        for key, flags in (('delay_s', r.collision), ('contact_delay_s',
                                                      r.contact | r.collision)):
            hit = np.flatnonzero(flags[k0 + 1:stop])
            want = float(t[k0 + 1 + hit[0]] - t[k0]) if len(hit) else None
            assert c[key] == (None if want is None else pytest.approx(want, abs=1e-9)), \
                (c['label'], key, c[key], want)
    return (f"tune's chosen {chosen['label']}: contact thresholds "
            f"{chosen['contact_threshold']}, worst step / tool delay "
            f"{1e3 * chosen['worst_step_delay_s']:.1f} / "
            f"{1e3 * chosen['worst_tool_delay_s']:.1f} ms")


def test_no_admissible_candidate_exits_1(real_bag, tmp_path, capsys):
    bag, plant = real_bag
    code = tune_cli.main([str(bag), '--no-progress', '--params-file', str(plant), '--grid',
                          'gmo:K0=100', '--step', '0.5', '--force', '0', '--starts', '2',
                          '--out', str(tmp_path / 'x.yaml'), '--json', str(tmp_path / 'x.json')])
    err = capsys.readouterr().err
    assert code == 1 and '0 with false positives' in err and '1 missing a reference' in err
    assert not (tmp_path / 'x.yaml').exists()
    assert json.loads((tmp_path / 'x.json').read_text())['chosen'] is None


@pytest.mark.parametrize('extra', [
    ['--grid', 'gmo:K9=1'], ['--split', '150%'], ['--split', '11.99'], ['--step', '-1'],
    ['--force-dirs=w'], ['--margin', '0.5'], ['--window', '20'], ['--starts', '0'],
    ['--grid', 'fto_momentum:alpha=0.3'], 'existing', 'no bag'])
def test_bad_input_exits_2_with_one_line(real_bag, tmp_path, capsys, extra):
    bag, plant = real_bag
    out = tmp_path / 'tuned.yaml'
    if extra == 'existing':
        out.write_text('keep')
        extra = []
    if extra == 'no bag':
        bag, extra = tmp_path / 'none.mcap', []
    code = tune_cli.main([str(bag), '--no-progress', '--params-file', str(plant),
                          '--out', str(out), *extra])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith('tune: error: ') and err.count('\n') == 1, err
    assert not out.exists() or out.read_text() == 'keep'
