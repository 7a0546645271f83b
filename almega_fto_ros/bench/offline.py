"""Offline micro-benchmarks: cost of the observer updates and speed of the closed loop.

What is measured, each in one run (nothing of the environment is changed: the garbage
collector stays on, no CPU affinity, the timer is ``time.perf_counter_ns``):

1. **Observer update cost**: the wall time of one ``Observer.update()`` call [µs], median and
   99th percentile over ``calls`` consecutive calls after ``warmup`` calls, for the GMO and
   each FTO form at alpha = 1 and alpha = 0.7, on the three-axis and the six-axis Almega
   models. The samples are a recorded closed-loop trajectory (see
   :func:`record_trajectory`), not constant inputs, so the implicit solve sees the iteration
   counts of a real run (including a disturbance step inside the timed window). Next to it
   the FLOOR of the same run: the Pinocchio calls that no update can avoid for one sample
   (M by ``crba``, C by ``computeCoriolisMatrix``, G by ``computeGeneralizedGravity``, called
   directly on a preallocated ``pinocchio.Data``), timed on the same samples, once for the
   model's row and again after each update's row; the ratio of an update's median to the
   mean of the floor medians just before and just after it is reported (a shared machine's
   speed drifts within seconds: one run on 2026-12-25 put the Panda's FTO at 1.7 x a floor
   timed seconds earlier, 1.3-1.4 x in the runs before and after).
2. **Component cost** of one offline closed-loop step: ``Simulator.step`` (RK4, one substep;
   the compiled plant where the kernel is built, and the Python reference) and
   ``TrackingController.cycle`` on the same trajectory.
3. **Offline closed loop**: simulated seconds per wall second of
   ``run_closed_loop(load_scenario('paper_table1'), ['fto_momentum'])``, and of the same
   scenario with ``fto_observer.alpha = 0.7``, the fastest of :data:`CLOSED_LOOP_REPEATS`
   runs. The wall time is the loop's own (``RunResult.wall_time``); the time to build the
   objects is reported beside it.

:func:`run_offline` runs all three; the ``bench`` command (:mod:`almega_fto_ros.cli.bench`)
renders them (:mod:`.render`) next to the ROS part (:mod:`.ros_suite`).
"""

import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin

from ..core.closed_loop import run_closed_loop
from ..core.control.controller import Reference, TrackingController
from ..core.sim.disturbances import Sinusoid, Step, Sum
from ..core.dynamics.model import Friction, RobotModel
from ..core.estimation.kernel import describe as describe_kernel
from ..core.estimation.kernel.plant import describe_plant
from ..core.estimation.observers import make_observer, OBSERVERS
from ..core.scenario import load_scenario, resolve_package_uri
from ..core.sim.simulator import Simulator
from .machine import machine_info

#: Models benchmarked: name (packaged, or ``panda`` from example-robot-data) -> label.
MODELS = {'almega16_3axis': '3-axis', 'almega16': '6-axis', 'panda': '7-axis (Panda)'}
#: The Panda's URDF (a 7-axis arm; the package has none of its own).
PANDA_URDF = 'package://example-robot-data/robots/panda_description/urdf/panda.urdf'
#: Observer variants benchmarked: (label, observer name, gains); a label ending in
#: ``(Python)`` times the Python reference class where the compiled kernel has one.
VARIANTS: Tuple[Tuple[str, str, dict], ...] = (
    ('gmo', 'gmo', {}),
    ('gmo (Python)', 'gmo', {}),
    ('fto_full α=1', 'fto_full', {'alpha': 1.0}),
    ('fto_full α=0.7', 'fto_full', {'alpha': 0.7}),
    ('fto_reduced α=1', 'fto_reduced', {'alpha': 1.0}),
    ('fto_reduced α=0.7', 'fto_reduced', {'alpha': 0.7}),
    ('fto_momentum α=1', 'fto_momentum', {'alpha': 1.0}),
    ('fto_momentum α=0.7', 'fto_momentum', {'alpha': 0.7}),
    ('fto_momentum α=1 (Python)', 'fto_momentum', {'alpha': 1.0}),
    ('fto_momentum α=0.7 (Python)', 'fto_momentum', {'alpha': 0.7}),
)
#: Closed-loop runs: (label, scenario, overrides).
CLOSED_LOOP = (
    ('paper_table1, fto_momentum α=1', 'paper_table1', None),
    ('paper_table1, fto_momentum α=0.7', 'paper_table1', {'fto_observer': {'alpha': 0.7}}),
)
#: Runs of each closed loop; the fastest is reported (see :func:`time_closed_loop`).
CLOSED_LOOP_REPEATS = 3
#: Sample interval of the recorded trajectories [s] (the system's 1 kHz).
DT = 1e-3
#: Joint friction of the recorded plant and of the observers' model (the system params
#: file's values for axes 1-3, smaller ones for the wrist) [N·m], [N·m·s/rad].
COULOMB = (8.0, 8.0, 4.0, 2.0, 2.0, 1.0, 1.0)
VISCOUS = (6.0, 6.0, 3.0, 1.0, 1.0, 0.5, 0.5)


# --- samples ---------------------------------------------------------------------------------


def bench_model(name: str) -> RobotModel:
    """Return model ``name`` (see :data:`MODELS`) with the benchmark's joint friction."""
    if name == 'panda':
        model = RobotModel.from_urdf_file(resolve_package_uri(PANDA_URDF), [],
                                          base_frame='panda_link0', tool_frame='panda_hand')
    else:
        model = RobotModel.from_name(name)
    model.friction = Friction(np.array(COULOMB[:model.n]), np.array(VISCOUS[:model.n]), 0.01)
    return model


def record_trajectory(name: str, samples: int, step_at: int) -> Tuple[np.ndarray, ...]:
    """Record a closed-loop trajectory of packaged model ``name`` at 1 kHz.

    The paper's Table 1 setting transferred to any arm: each joint tracks
    ``q_d = offset + 0.5 sin t`` [rad] around the middle of its range (PD + gravity +
    feedforward, a critically damped 50 rad/s loop per joint), with friction and the
    disturbance ``tau_d = sin t`` [N·m] on every joint, plus a 5 N·m step on every joint at
    sample ``step_at`` (a transient inside the timed window).

    Args:
        name: Packaged model name.
        samples: Number of samples after the initial one.
        step_at: Sample index of the disturbance step.

    Returns:
        ``(Q [rad], V [rad/s], TAU [N·m])``, each of shape ``(samples + 1, n)``, in the
        observers' convention (``TAU[k]`` held over the interval that ends at sample k).
    """
    plant, ctrl_model = bench_model(name), bench_model(name)
    n = plant.n
    mid = 0.5 * (plant.position_lower + plant.position_upper)
    ref = Reference(np.full(n, 0.5), 1.0, 0.0, mid)
    inertia = np.diag(ctrl_model.mass_matrix(mid))
    ctrl = TrackingController(ctrl_model, ref, kp=inertia * 50.0 ** 2, kd=inertia * 100.0)
    dist = Sum([Sinusoid(np.ones(n)), Step(np.full(n, 5.0), step_at * DT)])
    sim = Simulator(plant, DT, disturbance=dist)
    s = sim.reset(ref(0.0)[0], ref(0.0)[1])
    Q, V, TAU = [s.q], [s.v], [s.tau]
    for k in range(samples):
        s = sim.step(ctrl.cycle(s.t, s.q, s.v, DT if k else 0.0))
        Q.append(s.q)
        V.append(s.v)
        TAU.append(s.tau)
    return np.array(Q), np.array(V), np.array(TAU)


def _stats(ns: Sequence[int]) -> Dict[str, float]:
    """Return median and 99th percentile of durations given in ns, in µs."""
    arr = np.asarray(ns, dtype=float) * 1e-3
    return {'median_us': float(np.median(arr)), 'p99_us': float(np.percentile(arr, 99))}


# --- measurements ----------------------------------------------------------------------------


def time_floor(model: RobotModel, Q: np.ndarray, V: np.ndarray,
               first: int) -> Dict[str, float]:
    """Time M, C, G by direct Pinocchio calls on a preallocated Data, per sample.

    Args:
        model: The model timed.
        Q, V: Samples [rad], [rad/s], one row each (as :func:`record_trajectory`).
        first: Samples 1..first are the untimed warm-up.

    Returns:
        ``median_us``, ``p99_us`` [µs].
    """
    pm = model.pin_model
    data = pm.createData()
    crba, coriolis, gravity = pin.crba, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity
    clock = time.perf_counter_ns
    times = []
    for k in range(1, len(Q)):
        q, v = Q[k], V[k]
        t0 = clock()
        crba(pm, data, q)
        coriolis(pm, data, q, v)
        gravity(pm, data, q)
        t1 = clock()
        if k > first:
            times.append(t1 - t0)
    return _stats(times)


def time_observer(model: RobotModel, name: str, gains: dict, Q: np.ndarray, V: np.ndarray,
                  TAU: np.ndarray, first: int, python: bool = False) -> Dict[str, float]:
    """Time ``update()`` along the samples; the first ``first`` calls are the warm-up.

    Args:
        model: Model of the observer (copied).
        name, gains: Observer name and gains for :func:`make_observer`.
        python: Time the Python reference class (:data:`OBSERVERS`) even where
            :func:`make_observer` gives the compiled kernel's.
        Q, V, TAU: Samples [rad], [rad/s], [N·m] (as :func:`record_trajectory`).
        first: Number of untimed calls.

    Returns:
        ``median_us``, ``p99_us`` [µs].

    Raises:
        RuntimeError: The estimate is not finite at the end.
    """
    obs = (OBSERVERS[name](model.copy(), **gains) if python
           else make_observer(name, model.copy(), **gains))
    obs.reset(Q[0], V[0])
    clock = time.perf_counter_ns
    update = obs.update
    times = []
    for k in range(1, len(Q)):
        q, v, tau = Q[k], V[k], TAU[k]
        t0 = clock()
        update(q, v, tau, DT)
        t1 = clock()
        if k > first:
            times.append(t1 - t0)
    if not np.all(np.isfinite(obs.tau_d_hat)):
        raise RuntimeError(f'{name} {gains}: non-finite estimate')
    return _stats(times)


def time_components(model_name: str, Q: np.ndarray, V: np.ndarray,
                    first: int) -> List[Dict[str, object]]:
    """Time ``Simulator.step`` (the compiled plant where the kernel is built, and the Python
    reference) and ``TrackingController.cycle`` per call.

    Returns:
        One row each: ``component``, ``median_us``, ``p99_us`` [µs].
    """
    plant, ctrl_model = bench_model(model_name), bench_model(model_name)
    n = plant.n
    ref = Reference(np.full(n, 0.5), 1.0, 0.0, np.zeros(n))
    ctrl = TrackingController(ctrl_model, ref, kp=1e4, kd=1e2)
    sims = [Simulator(plant.copy(), DT, disturbance=Sum([Sinusoid(np.ones(n))]),
                      compiled=compiled) for compiled in (None, False)]
    clock = time.perf_counter_ns
    step_ns, python_ns, cycle_ns = [], [], []
    for k in range(1, len(Q)):
        t0 = clock()
        tau = ctrl.cycle(k * DT, Q[k], V[k], DT)
        t1 = clock()
        if k > first:
            cycle_ns.append(t1 - t0)
        for sim, times in zip(sims, (step_ns, python_ns)):
            sim.q, sim.v = Q[k - 1].copy(), V[k - 1].copy()
            t1 = clock()
            sim.step(tau)
            t2 = clock()
            if k > first:
                times.append(t2 - t1)
    path = 'compiled' if sims[0].compiled else 'Python'
    return [dict(component=f'Simulator.step (rk4, 1 substep, {path})', **_stats(step_ns)),
            dict(component='Simulator.step (rk4, 1 substep, Python reference)',
                 **_stats(python_ns)),
            dict(component='TrackingController.cycle (feedforward)', **_stats(cycle_ns))]


def time_closed_loop(scenario: str, overrides: Optional[dict], duration: Optional[float],
                     repeats: int = CLOSED_LOOP_REPEATS) -> Dict[str, float]:
    """Run the offline closed loop ``repeats`` times; report the fastest run (the load of a
    shared machine only ever slows a run down).

    Returns:
        ``sim_s`` (simulated [s]), ``wall_s`` (the loop's own wall time [s]), ``setup_s``
        (building the objects [s]), ``x_real_time`` (``sim_s / wall_s``), ``rate_hz``,
        ``repeats``.
    """
    best = None
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        result = run_closed_loop(load_scenario(scenario, overrides), ['fto_momentum'], duration)
        total = (time.perf_counter_ns() - t0) * 1e-9
        if best is None or result.wall_time < best[0].wall_time:
            best = (result, total)
    result, total = best
    sim_s = float(result.t[-1])
    return {'sim_s': sim_s, 'wall_s': result.wall_time, 'setup_s': total - result.wall_time,
            'x_real_time': sim_s / result.wall_time,
            'rate_hz': float(round(1.0 / (result.t[1] - result.t[0]))), 'repeats': repeats}


def run_offline(calls: int, warmup: int, duration: Optional[float],
                log: Callable[[str], None] = print) -> Dict[str, object]:
    """Run every measurement; return the results (keys in :mod:`.results`).

    Args:
        calls: Timed ``update()`` calls per row.
        warmup: Untimed calls before them.
        duration: Closed-loop run length [s]; None for the scenario's.
        log: Called with one progress line per row.
    """
    results: Dict[str, object] = {
        'machine': dict(machine_info(), kernel=describe_kernel(), plant=describe_plant()),
        'settings': {'calls': calls, 'warmup': warmup, 'dt_s': DT,
                     'closed_loop_duration_s': duration},
        'floor': [], 'observers': [], 'components': [], 'closed_loop': [],
    }
    for model_name, label in MODELS.items():
        samples = warmup + calls
        Q, V, TAU = record_trajectory(model_name, samples, warmup + calls // 2)
        model = bench_model(model_name)
        floor = time_floor(model, Q, V, warmup)
        results['floor'].append(dict(model=label, n=model.n, **floor))
        log(f'{label}: floor {floor["median_us"]:.2f} µs')
        before = floor['median_us']
        for variant, name, gains in VARIANTS:
            # the floor timed just before (the previous row's after, the model's floor for the
            # first) and just after the row: a shared machine's speed drifts within seconds,
            # and the ratio is to compare like with like
            stats = time_observer(model, name, gains, Q, V, TAU, warmup,
                                  python=variant.endswith('(Python)'))
            after = time_floor(model, Q, V, warmup)['median_us']
            adjacent = 0.5 * (before + after)
            before = after
            row = dict(model=label, n=model.n, observer=variant, **stats,
                       floor_median_us=adjacent,
                       ratio_to_floor=stats['median_us'] / adjacent)
            results['observers'].append(row)
            log(f'{label}: {variant}: {stats["median_us"]:.2f} µs '
                f'(p99 {stats["p99_us"]:.2f}, {row["ratio_to_floor"]:.2f} x floor)')
        for row in time_components(model_name, Q, V, warmup):
            results['components'].append(dict(model=label, n=model.n, **row))
    for label, scenario, overrides in CLOSED_LOOP:
        row = dict(run=label, **time_closed_loop(scenario, overrides, duration))
        results['closed_loop'].append(row)
        log(f'{label}: {row["x_real_time"]:.1f} x real time')
    return results
