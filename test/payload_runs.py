"""Simulated runs with a part held at the tool, for the payload-estimation tests.

The plant is a scenario's (``real_arm``: perturbed inertials, a 5 kg tool, sigmoid friction,
torque and velocity noise, stamp jitter, drops) with a part added to the body that carries
the tool frame (:func:`~almega_fto_ros.core.sim.plant.add_payload`). The arm rests at a few
poses (a cosine blend between them, then a hold), or follows a Fourier trajectory; the
observer of the scenario's ``fto_observer`` parameters runs on the stream of states
(:class:`~almega_fto_ros.core.estimation.stream.EstimationStream`, as the node), with the
arm's model (the plant without the part, or an identified one) and no payload declared.
The scenario's disturbances are left out: the runs are contact free.
"""

import math
from typing import List, Optional, Sequence

import numpy as np

from almega_fto_ros.core import params as P
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.estimation.stream import EstimationStream
from almega_fto_ros.core.scenario import (build_controller, build_detector, build_model,
                                          build_observer, build_plant, build_simulator,
                                          load_scenario)
from almega_fto_ros.core.sim.plant import add_payload, with_inertias

#: The part of the tests: 2 kg, its centre of mass a few centimetres off the tool point
#: [m, tool frame], a solid sphere of 6 cm radius.
PART = dict(mass=2.0, com=(0.04, -0.03, 0.06), radius=0.06)


class RestPoses:
    """A reference that rests at each pose for ``hold`` seconds after a ``move`` [s] blend.

    Called with t [s], returns (q, q_dot, q_ddot) [rad, rad/s, rad/s²].
    """

    def __init__(self, poses: Sequence[Sequence[float]], hold: float = 2.0,
                 move: float = 2.0) -> None:
        self.poses = [np.asarray(p, dtype=float) for p in poses]
        self.hold, self.move = float(hold), float(move)

    def rest_ends(self) -> List[float]:
        """Return the time each hold ends [s] (the first pose is held from t = 0)."""
        return [self.hold + k * (self.move + self.hold) for k in range(len(self.poses))]

    def __call__(self, t: float):
        period = self.move + self.hold
        k = int(max(t - self.hold, 0.0) // period)
        if k >= len(self.poses) - 1:
            z = np.zeros_like(self.poses[0])
            return self.poses[-1].copy(), z, z.copy()
        s = t - self.hold - k * period
        a, b = self.poses[k], self.poses[k + 1]
        if s < 0.0:
            z = np.zeros_like(a)
            return a.copy(), z, z.copy()
        if s >= self.move:
            z = np.zeros_like(a)
            return b.copy(), z, z.copy()
        w = math.pi / self.move
        blend = 0.5 * (1.0 - math.cos(w * s))
        d = b - a
        return (a + blend * d, 0.5 * w * math.sin(w * s) * d,
                0.5 * w * w * math.cos(w * s) * d)


def part_plant(values: dict, part: Optional[dict] = None) -> RobotModel:
    """Return the scenario's plant (``almega_sim`` values) holding ``part`` (default PART)."""
    part = PART if part is None else part
    plant = build_plant(values)
    inertias = [plant.pin_model.inertias[j] for j in range(1, plant.n + 1)]
    return with_inertias(plant, add_payload(plant, inertias, part['mass'], part['com'],
                                            part['radius']))


def arm_model(values: dict) -> RobotModel:
    """Return the plant without the part, as the observer's arm model ("true model")."""
    return build_plant(values)


def run(scenario, reference, duration: float, observer_model: RobotModel,
        part: Optional[dict] = None, on_state=None, seeds: int = 0):
    """Run the plant with the part in closed loop; call ``on_state(t, q, v, tau_hat)`` per
    state the observer used; return the recorded (t, q, v, effort) of the received states.

    Args:
        scenario: A scenario name or path (``load_scenario``).
        reference: The controller's reference (callable t -> (q, q_dot, q_ddot)).
        duration: [s].
        observer_model: The observer's arm model (no payload declared).
        part: The part (default :data:`PART`).
        on_state: Called with each state's time [s], q, q_dot and the estimate.
        seeds: Added to the noise seeds (another run of the same plant).
    """
    sc = load_scenario(scenario)
    sim_v, ctl_v, obs_v = (dict(sc.values[k]) for k in P.NODES)
    for key in ('noise.seed', 'effort_sensor.seed', 'timing.seed'):
        sim_v[key] = int(sim_v[key]) + seeds
    sim_v['disturbances'] = []          # contact free: the part is the only thing unmodelled
    plant = part_plant(sim_v, part)
    sim = build_simulator(sim_v, plant)
    ctrl = build_controller(ctl_v, build_model(ctl_v))
    ctrl.reference = reference
    obs = build_observer(obs_v, observer_model.copy())
    stream = EstimationStream(obs, build_detector(obs_v, observer_model.n), sim_v['rate_hz'],
                              obs_v['max_gap'], obs_v['effort_scale'], obs_v['effort_offset'])
    q0, v0, _ = reference(0.0)
    s = sim.reset(q0, v0)
    steps = int(round(duration / sim.dt))
    rows = []
    last = s.stamp
    for k in range(steps + 1):
        if s.received:
            out = stream.push(int(round(s.stamp * 1e9)), s.q, s.v, s.effort)
            if k:
                rows.append((s.stamp, s.q.copy(), s.v.copy(), s.effort.copy()))
            if out.used and on_state is not None:
                on_state(s.stamp, s.q, s.v, out.tau_hat)
        step = s.stamp - last if k else 0.0
        last = s.stamp
        if k < steps:
            s = sim.step(ctrl.cycle(s.stamp, s.q, s.v, step if step > 0 else sim.dt))
    t = np.array([r[0] for r in rows])
    return t, np.array([r[1] for r in rows]), np.array([r[2] for r in rows]), \
        np.array([r[3] for r in rows])


def write_bag(path, joint_names, t, q, v, effort, values=None):
    """Write states (t, q, v, effort) as the bag an offline run writes (``params_yaml`` of
    ``values``, ``{node: completed parameters}``, if given); return its path."""
    from almega_fto_ros.recording.run_bag import write_run_bag

    class Run:
        pass

    run = Run()
    run.joint_names, run.t, run.stamp = list(joint_names), t, t
    run.q = run.q_true = q
    run.v = run.v_true = v
    run.tau = run.effort = run.tau_cmd = run.q_des = effort
    run.tau_d = np.zeros_like(effort)
    run.tau_hat = {'fto_momentum': np.zeros_like(effort)}
    run.received = np.ones(t.size, dtype=bool)
    run.collision = np.zeros(t.size, dtype=bool)
    run.contact = run.collision
    run.primary = 'fto_momentum'
    return write_run_bag(run, path, values)
