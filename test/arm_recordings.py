"""Simulated contact-free recordings of three arms for the identification tests.

The recordings are simulated, contact free: a perturbed "true plant" (every body's mass and
rotational inertia off by up to ±25 %, its centre of mass by up to 3 cm, a 5 kg payload
lumped into the last body, written as a URDF with :func:`urdf_with_inertials` and loaded back),
sigmoid friction (Gaz et al. 2019), torque-sensor noise (:data:`TORQUE_NOISE`), velocity noise
1e-3 rad/s, stamp jitter 0.1 ms and dropped samples at 1 kHz, in closed loop with
:class:`TrackingController` (nominal model, feedforward) on a random Fourier trajectory.
Shared by test_identification.py and test_any_arm.py.
"""

import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from almega_fto_ros.core.control.controller import TrackingController
from almega_fto_ros.core.dynamics.friction import Friction
from almega_fto_ros.core.identification.excitation import excitation_limits
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.sim.simulator import EffortSensor, SensorNoise, Simulator, StreamTiming
from almega_fto_ros.core.control.trajectories import FourierTrajectory
from almega_fto_ros.core.dynamics.urdf_io import body_inertias, urdf_with_inertials
from almega_fto_ros.resources import resolve_package_uri

ROBOTS = Path(resolve_package_uri('package://example-robot-data/robots/ur_description/urdf/'
                                  'ur5_robot.urdf')).parents[2]
DT = 1e-3

#: Sigmoid friction of each plant: phi1 [N·m], phi2 [s/rad], phi3 [rad/s], F_v, offset.
PLANT_FRICTION = {
    'almega': dict(phi1=[40.0, 50.0, 20.0], phi2=[30.0, 40.0, 50.0], phi3=[0.02, -0.01, 0.03],
                   viscous=[8.0, 10.0, 4.0], offset=[1.0, -2.0, 0.5]),
    'ur5': dict(phi1=[8.0, 8.0, 5.0, 2.0, 2.0, 2.0], phi2=[20.0, 20.0, 25.0, 30.0, 30.0, 30.0],
                phi3=[0.02, -0.02, 0.01, 0.03, -0.01, 0.0],
                viscous=[2.0, 2.0, 1.0, 0.4, 0.4, 0.4], offset=[0.2, -0.3, 0.1, 0.05, 0.0, 0.02]),
    # Values of the order Gaz et al. identified on a Panda.
    'panda': dict(phi1=[0.55, 0.87, 0.64, 1.28, 0.84, 0.30, 0.56],
                  phi2=[5.1, 9.1, 10.1, 5.6, 8.3, 17.1, 10.3],
                  phi3=[0.04, 0.026, -0.046, 0.036, 0.026, -0.021, 0.0036],
                  viscous=[0.1] * 7, offset=[0.0] * 7),
}
#: Recording length per robot [s] (the 6- and 7-axis arms shorter, for the suite's time).
DURATION = {'almega': 40.0, 'ur5': 20.0, 'panda': 20.0}
#: Torque-sensor noise per robot [N·m]: 0.5 (motor-current torque of a large arm), 0.1 for
#: the Panda's link torque sensors (as config/scenarios/panda_real.yaml). With 0.5 N·m on the
#: Panda, joint 7's floor (0.12 N·m of GMO estimate, the true model's too) is a third of the
#: nominal model's error there (0.38 N·m): the 5x criterion is then out of reach whatever
#: the identification (it gives 1.01x the true model's).
TORQUE_NOISE = {'almega': 0.5, 'ur5': 0.5, 'panda': 0.1}


def nominal(name: str) -> RobotModel:
    """Return the nominal model of a test robot (no friction: the URDF's inertias only)."""
    if name == 'almega':
        return RobotModel.from_name('almega16_3axis')
    if name == 'ur5':
        return RobotModel.from_urdf_file(
            ROBOTS / 'ur_description/urdf/ur5_robot.urdf',
            ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
             'wrist_2_joint', 'wrist_3_joint'], base_frame='base_link', tool_frame='tool0')
    return RobotModel.from_urdf_file(ROBOTS / 'panda_description/urdf/panda.urdf',
                                     [f'panda_joint{i}' for i in range(1, 8)],
                                     base_frame='panda_link0', tool_frame='panda_hand_tcp')


def perturbed(model: RobotModel, seed: int = 1, payload: float = 5.0):
    """Return the perturbed body inertias (module docstring) of ``model``."""
    rng = np.random.default_rng(seed)
    out = []
    for body in body_inertias(model):
        fm, fi = rng.uniform(0.75, 1.25, 2)
        out.append(pin.Inertia(body.mass * fm, body.lever + rng.uniform(-0.03, 0.03, 3),
                               body.inertia * fi))
    pm = model.pin_model
    frame = pm.frames[pm.getFrameId(model.tool_frame)]
    load = pin.Inertia(payload, np.array([0.03, -0.02, 0.06]),
                       np.eye(3) * 0.4 * payload * 0.05 ** 2)
    out[frame.parentJoint - 1] = out[frame.parentJoint - 1] + frame.placement.act(load)
    return out


def plant(name: str, model: RobotModel) -> RobotModel:
    """Return the true plant: the perturbed URDF, loaded back, with sigmoid friction."""
    text = urdf_with_inertials(model.urdf_xml, model, perturbed(model))
    out = RobotModel.from_urdf_xml(text, model.joint_names, base_frame=model.base_frame,
                                   tool_frame=model.tool_frame)
    f = PLANT_FRICTION[name]
    out.friction = Friction(np.zeros(model.n), np.array(f['viscous']), model='sigmoid',
                            phi1=f['phi1'], phi2=f['phi2'], phi3=f['phi3'], offset=f['offset'])
    return out


def trajectory(model: RobotModel, seed: int = 0) -> FourierTrajectory:
    """Return a random 5-harmonic Fourier trajectory at 90 % of the excitation limits."""
    limits = excitation_limits(model)
    rng = np.random.default_rng(seed)
    H = 5
    a = rng.standard_normal((model.n, H)) / np.arange(1, H + 1)
    b = rng.standard_normal((model.n, H)) / np.arange(1, H + 1)
    omega = 2.0 * math.pi / 10.0
    scale = 0.9 / limits.violation(FourierTrajectory(omega, a, b, limits.q0).peaks())
    return FourierTrajectory(omega, a * scale, b * scale, limits.q0)


def simulate(model: RobotModel, true_plant: RobotModel, reference, duration: float,
             noise: float = 0.5, seed: int = 3, jitter: float = 1e-4, drop: float = 0.003):
    """Run the closed loop; return the logged stream (t, q, v, tau) and the applied torque.

    The PD gains are kp = w^2 M_eff, kd = 2 w M_eff (w = 20 rad/s) with M_eff the smallest
    1 / (M^-1)_ii along the trajectory: decentralized gains on the diagonal of M would make
    the coupled Panda axes 1 and 3 unstable at 1 kHz.
    """
    sim = Simulator(true_plant, DT, noise=SensorNoise(velocity_stddev=1e-3, seed=seed),
                    effort_sensor=EffortSensor(noise_stddev=noise, seed=seed + 1),
                    timing=StreamTiming(stamp_jitter=jitter, drop_probability=drop,
                                        seed=seed + 2))
    qs = reference.sample(np.linspace(0.0, reference.period, 50))[0]
    m_eff = np.min([1.0 / np.diag(np.linalg.inv(true_plant.mass_matrix(x))) for x in qs],
                   axis=0)
    w = 20.0
    ctrl = TrackingController(model.copy(), reference, kp=w * w * m_eff, kd=2.0 * w * m_eff)
    q0, v0, _ = reference(0.0)
    s = sim.reset(q0, v0)
    steps = int(round(duration / DT))
    rows = {k: np.zeros((steps + 1, model.n)) for k in ('q', 'v', 'effort')}
    stamp = np.zeros(steps + 1)
    received = np.zeros(steps + 1, dtype=bool)
    for k in range(steps + 1):
        stamp[k], received[k] = s.stamp, s.received
        rows['q'][k], rows['v'][k], rows['effort'][k] = s.q, s.v, s.effort
        if k < steps:
            s = sim.step(ctrl.cycle(s.t, s.q, s.v, DT))
    received[0] = False          # the initial state has no torque interval
    return stamp[received], rows['q'][received], rows['v'][received], \
        rows['effort'][received]


_CACHE = {}


def recording(name: str):
    """Return (nominal, plant, t, q, v, tau) of a robot's simulated recording (cached)."""
    if name not in _CACHE:
        model = nominal(name)
        true_plant = plant(name, model)
        t, q, v, tau = simulate(model, true_plant, trajectory(model), DURATION[name],
                                TORQUE_NOISE[name])
        _CACHE[name] = (model, true_plant, t, q, v, tau)
    return _CACHE[name]
