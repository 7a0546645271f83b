"""The compiled plant against the Python reference: the same trajectories, tau_d and contact.

Two simulators of the same configuration, one on the Python path (``compiled=False``) and one
on the compiled plant (``core/estimation/kernel/plant.py``), each in closed loop with its own
tracking controller, step side by side; every sample's true state, applied torque, saturation,
true tau_d and contact state must agree.

- Every packaged scenario (``config/scenarios/``: the Almega 3- and 6-axis, the UR5 and the
  Panda ones), over :data:`SECONDS` of simulated time: 1 s (the contact scenarios touch at
  0.93 s), not the 10 s of issue 34, to keep the Python reference's cost to a few seconds
  (``ALMEGA_FTO_PLANT_SECONDS=10`` runs the 10 s: it passes, in 40 s on 2026-12-25; largest
  state difference then 8.7e-14, on ``contact_almega16``).
- Configurations that put what the scenarios' first seconds lack inside a short window: every
  profile type active (a tool force, a tool weight, a pulse, a step), a Python profile (a
  class the C++ does not implement) called back, a nested sum, every friction model, Euler and
  RK4 with substeps, the joint stops reached, a sphere and a plane contact on a point off a
  link's frame, a pick and a place of a part, on the 3-axis Almega, a UR5 and a Panda.

Bound: the C++ follows the Python's order of operations, but numpy's vectorized ``tanh`` and
``exp`` (and its BLAS products) differ from the C library's in the last bit for some inputs;
the closed loop carries these differences. Measured over 10 s: <= 8.7e-14 of the state's scale;
the test allows :data:`TOL` (1e-12) of max(1, |x|) for the state, and 1e-12 of the run's
largest value for tau_d and the contact force (stiff contacts, 4e4 N/m, scale the state's
roundoff by the stiffness).
"""

import os
from dataclasses import dataclass

import numpy as np
import pytest

from almega_fto_ros.core import params as P
from almega_fto_ros.core.control.controller import Reference, TrackingController
from almega_fto_ros.core.dynamics.friction import Friction
from almega_fto_ros.core.dynamics.model import RobotModel
from almega_fto_ros.core.dynamics.payload import Payload
from almega_fto_ros.core.estimation import kernel
from almega_fto_ros.core.estimation.kernel.plant import describe_plant
from almega_fto_ros.core.scenario import (build_model, build_plant, build_reactive_controller,
                                          build_simulator, initial_state, list_scenarios,
                                          load_scenario)
from almega_fto_ros.core.sim.contact import ContactBody
from almega_fto_ros.core.sim.disturbances import (Constant, Disturbance, Pulse, Sinusoid, Step,
                                                  Sum, ToolForce, ToolWeight)
from almega_fto_ros.core.sim.plant import PartCycle
from almega_fto_ros.core.sim.simulator import JointStops, Simulator
from almega_fto_ros.errors import ParameterError

from test_kernel import arm  # the 3-axis Almega, the UR5 and the Panda as the kernel's tests

TOL = 1e-12
SECONDS = float(os.environ.get('ALMEGA_FTO_PLANT_SECONDS', '1.0'))
#: Set by ``scripts/test.sh --ci``: a kernel that is not built fails these tests.
needs_kernel = pytest.mark.skipif(not kernel.available()
                                  and not os.environ.get('ALMEGA_FTO_REQUIRE_KERNEL'),
                                  reason=kernel.describe())


class Worst:
    """The largest differences of a run, each relative to its scale."""

    def __init__(self) -> None:
        self.state = 0.0
        self.peak_tau_d = 1.0
        self.tau_d = 0.0
        self.peak_force = 1.0
        self.force = 0.0
        self.contacts = 0

    def add(self, a, b) -> None:
        """Compare sample ``b`` (compiled) with ``a`` (Python)."""
        for x, y in ((a.q_true, b.q_true), (a.v_true, b.v_true)):
            self.state = max(self.state, float(np.max(np.abs(x - y) / np.maximum(1.0, abs(x)))))
        assert np.array_equal(a.tau, b.tau) or np.allclose(a.tau, b.tau, rtol=1e-9, atol=1e-9)
        assert np.array_equal(a.saturated, b.saturated)
        self.peak_tau_d = max(self.peak_tau_d, float(np.max(np.abs(a.tau_d))))
        self.tau_d = max(self.tau_d, float(np.max(np.abs(a.tau_d - b.tau_d))))
        assert (a.contact is None) == (b.contact is None)
        if a.contact is not None:
            self.contacts += a.contact.magnitude > 0
            self.peak_force = max(self.peak_force, a.contact.magnitude)
            self.force = max(self.force, float(np.max(np.abs(a.contact.force - b.contact.force))),
                             float(np.max(np.abs(a.contact.point - b.contact.point))),
                             abs(a.contact.penetration - b.contact.penetration))

    def check(self, what: str) -> None:
        assert self.state <= TOL, (what, self.state)
        assert self.tau_d <= TOL * self.peak_tau_d, (what, self.tau_d, self.peak_tau_d)
        assert self.force <= TOL * self.peak_force, (what, self.force, self.peak_force)


def lockstep(sims, controllers, q0, v0, steps: int) -> Worst:
    """Run the Python and the compiled simulator side by side, each in closed loop."""
    assert not sims[0].compiled and sims[1].compiled
    samples = [sim.reset(q0, v0) for sim in sims]
    dt = sims[0].dt
    worst = Worst()
    for k in range(steps):
        commands = [c.cycle(s.t, s.q, s.v, dt if k else 0.0)
                    for c, s in zip(controllers, samples)]
        samples = [sim.step(tau) for sim, tau in zip(sims, commands)]
        worst.add(*samples)
    return worst


@needs_kernel
@pytest.mark.parametrize('name', list_scenarios())
def test_every_packaged_scenario(name):
    """The packaged scenario's plant, noise, stops, contact and picks, both paths in lockstep."""
    values = load_scenario(name).values
    sim_v, ctl_v = values[P.NODES[0]], values[P.NODES[1]]
    sims = [build_simulator(sim_v, build_plant(sim_v)) for _ in range(2)]
    sims[0].compiled, sims[1].compiled = False, True
    controllers = [build_reactive_controller(ctl_v, build_model(ctl_v)) for _ in range(2)]
    worst = lockstep(sims, controllers, *initial_state(sim_v, sims[0].model.n),
                     int(round(SECONDS * sim_v['rate_hz'])))
    worst.check(name)


class Drag(Disturbance):
    """A profile the C++ does not have: a state-dependent drag, called back from the C++."""

    def torque(self, t, q, v, model):
        return -0.5 * v + 0.1 * np.sin(q)


@dataclass
class Case:
    arm: str
    friction: str
    integrator: str = 'rk4'
    substeps: int = 1
    contact: str = ''


def case_simulator(case: Case, compiled: bool, q0: np.ndarray, v0: np.ndarray) -> Simulator:
    model = arm(case.arm)
    n = model.n
    # levels in proportion to each joint's inertia: the friction's slope F / eps stays well
    # inside RK4's stability region at 1 kHz (5 M_ii / 0.01 = 0.5 M_ii / h)
    level = 5.0 * np.diag(model.mass_matrix(q0))
    model.friction = Friction.from_params(n, coulomb=level, viscous=0.2 * level,
                                          model=case.friction, static=1.2 * level,
                                          stribeck_velocity=0.2, phi1=1.3 * level, phi2=30.0,
                                          phi3=0.01, offset=0.05 * level, epsilon=0.01)
    model.effort_limit = np.minimum(model.effort_limit, 60.0)   # some commands saturate
    model.position_upper = q0 + 0.04      # inside the reference's swing: the stops act
    profiles = Sum([Sinusoid(np.full(n, 2.0), 3.0, 0.5, np.full(n, 0.3)),
                    Constant(np.linspace(-1.0, 1.0, n)), Step(np.full(n, 4.0), 0.05),
                    Pulse(np.full(n, -6.0), 0.1, 0.05),
                    ToolForce(np.array([30.0, -20.0, 40.0]), np.array([1.0, 2.0, -1.5]), 0.12,
                              0.08),
                    ToolWeight(2.0, 0.15), Drag(),
                    Sum([Constant(np.full(n, 0.25)), Sinusoid(np.ones(n), 7.0)])])
    contact = None
    if case.contact:      # the body 2 mm ahead of the contact point as it starts to move
        frame = model.pin_model.frames[model.pin_model.getFrameId(model.tool_frame)]
        link = model.pin_model.frames[frame.parentFrame].name if case.contact == 'sphere' else ''
        offset = np.array([0.02, -0.01, 0.03])
        point, jv = ContactBody(frame=link, offset=offset).kinematics(q0, model)
        ahead = jv @ v0 / np.linalg.norm(jv @ v0)
        contact = (ContactBody('sphere', point + 0.102 * ahead, radius=0.1, stiffness=4e4,
                               damping=50.0, frame=link, offset=offset)
                   if case.contact == 'sphere' else
                   ContactBody('plane', point + 0.002 * ahead, -ahead, stiffness=3e4,
                               damping=20.0, offset=offset))
    part = Payload.from_values(3.0, [0.0, 0.0, 0.05], [0.01, 0.01, 0.01, 0.0, 0.0, 0.0])
    picks = PartCycle(part, (0.08, 0.16))
    return Simulator(model, 1e-3, case.substeps, case.integrator, profiles,
                     enforce_joint_limits=True, stops=JointStops(2e3, 5.0), contact=contact,
                     picks=picks, compiled=compiled)


CASES = [Case('almega16_3axis', 'coulomb_viscous', contact='plane'),
         Case('almega16_3axis', 'stribeck', 'euler', 2, contact='sphere'),
         Case('ur5', 'sigmoid', 'rk4', 3, contact='sphere'),
         Case('panda', 'coulomb_viscous', 'rk4', 2)]   # its contacts: contact_links_panda


@needs_kernel
@pytest.mark.parametrize('case', CASES, ids=lambda c: f'{c.arm}-{c.friction}-{c.integrator}')
def test_every_part_of_the_plant(case):
    """Every profile type, a callback, each friction model, both integrators, stops, contact
    and picks inside 0.25 s at 1 kHz: the two paths agree."""
    model = arm(case.arm)
    n = model.n
    mid = 0.5 * (model.position_lower + model.position_upper)
    ref = Reference(np.full(n, 0.3), 2.0, 0.0, mid)
    inertia = np.diag(model.mass_matrix(mid))   # a critically damped 50 rad/s loop per joint
    sims = [case_simulator(case, compiled, *ref(0.0)[:2]) for compiled in (False, True)]
    controllers = [TrackingController(arm(case.arm), ref, kp=inertia * 50.0 ** 2,
                                      kd=inertia * 100.0) for _ in range(2)]
    worst = lockstep(sims, controllers, *ref(0.0)[:2], 250)
    worst.check(str(case))
    q, v = sims[0].q, sims[0].v
    np.testing.assert_allclose(sims[1].compiled_plant().external_torque(0.14, q, v),
                               sims[0].external_torque(0.14, q, v), rtol=0, atol=1e-9)
    assert worst.peak_tau_d > 10.0
    if case.contact:
        assert worst.contacts > 0, 'the contact body was never touched'


@needs_kernel
def test_the_path_is_chosen_and_said(monkeypatch):
    """The simulator takes the compiled plant when the kernel is available, the Python one with
    ``ALMEGA_FTO_KERNEL=python`` or ``compiled=False``; :func:`describe_plant` says which."""
    model = RobotModel.from_name('almega16_3axis')
    assert Simulator(model, 1e-3).compiled
    assert describe_plant().startswith('compiled plant')
    assert not Simulator(model, 1e-3, compiled=False).compiled
    monkeypatch.setenv(kernel.ENV, 'python')
    assert not Simulator(model, 1e-3).compiled
    assert describe_plant().startswith('Python plant')


def test_compiled_without_the_kernel_is_refused(monkeypatch):
    """``compiled=True`` where the kernel is not built is a ParameterError naming it."""
    monkeypatch.setattr(kernel, 'built', lambda: False)
    with pytest.raises(ParameterError, match='compiled'):
        Simulator(RobotModel.from_name('almega16_3axis'), 1e-3, compiled=True)
