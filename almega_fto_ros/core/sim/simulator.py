"""Plant simulator: integrates eq. (1) with friction, joint stops and a disturbance.

Each control interval of length ``dt`` holds the commanded torque constant (zero-order hold,
like a real drive), saturated at the URDF effort limits. Within the interval the state
(q, q_dot) is integrated with ``substeps`` fixed steps of an explicit integrator:

- ``rk4``: classical fourth-order Runge-Kutta (default);
- ``euler``: semi-implicit (symplectic) Euler, first order, for comparison.

Joint limits: with ``enforce_joint_limits`` the mechanical stops act as stiff spring-dampers
beyond the URDF position limits, tau_stop = -k (q - q_lim) - d q_dot (only while outside).
That torque comes from the environment (the stop), so it is part of the true disturbance
tau_d that the observer should see and that :class:`Sample` reports. Without it the joints move
freely (the paper's simulation ignores joint limits).

Contact (optional): a spring-damper obstacle (:class:`~.contact.ContactBody`) whose force
depends on the state; its joint torque J_v^T F is part of the true tau_d as the stops' is, and
each sample carries the contact's ground truth (force, point, penetration).

Picks (optional, :class:`~.plant.PartCycle`): the plant's own payload changes at given times,
as a cell cycle picks and places a part; the part is then part of the arm (its model), not a
disturbance: the ground truth leaves it out. A pick or place takes effect from the first
control interval that starts at or after its time.

Sensor noise (optional, seeded): encoder quantization of q and additive Gaussian noise on
q_dot. The observer and controller see the measured values; the samples also carry the truth.

Cost: a control interval with RK4 evaluates eq. (1) four times per substep (``pin.aba`` plus
friction) and the disturbance five times (four stages and the sample). A disturbance that
depends on time only (:func:`time_only`) is evaluated once per distinct time within an
interval (the two mid-point stages share one time, the last stage and the sample another),
and RK4 combines the stages on the stacked state ``[q; q_dot]``: the same floating-point
operations, in the same order, as stage by stage on q and q_dot, so the trajectory is the
same to the last bit.

Compiled: with the kernel built (``pip install``, ``colcon build``), :meth:`Simulator.step`
runs the interval's integration, the profiles, the stops, the contact and the sample's tau_d
in one C++ call (:class:`~..estimation.kernel.plant.CompiledPlant`), in this module's order of
operations; this Python code stays the reference (``compiled=False``, or
``ALMEGA_FTO_KERNEL=python``) and both agree to roundoff on every packaged scenario
(``test/core/test_plant_kernel.py``).
"""

import math
import operator
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np

from ...errors import ParameterError
from ..estimation import kernel
from ..estimation.kernel.plant import CompiledPlant
from .contact import ContactBody, ContactState
from .disturbances import Constant, Disturbance, Pulse, Sinusoid, Step, Sum
from .plant import PartCycle
from ..dynamics.model import RobotModel, as_vector

INTEGRATORS = ('rk4', 'euler')
#: Disturbance profiles whose torque depends on the time alone, not on (q, q_dot).
TIME_ONLY_PROFILES = (Sinusoid, Constant, Step, Pulse)


@dataclass
class SensorNoise:
    """Measurement model of the joint sensors.

    Attributes:
        position_resolution: Encoder quantum on the joint side [rad] (0: none).
        velocity_stddev: Standard deviation of additive velocity noise [rad/s].
        seed: Seed of the noise generator (runs are reproducible).
    """

    position_resolution: float = 0.0
    velocity_stddev: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        """Validate and create the generator."""
        for name in ('position_resolution', 'velocity_stddev'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ParameterError(f'noise.{name}', value, 'a number >= 0')
        self._rng = np.random.default_rng(int(self.seed))

    def measure(self, q: np.ndarray, v: np.ndarray):
        """Return (q_measured [rad], v_measured [rad/s])."""
        qm = q if self.position_resolution == 0 else (
            np.round(q / self.position_resolution) * self.position_resolution)
        vm = v if self.velocity_stddev == 0 else (
            v + self._rng.normal(0.0, self.velocity_stddev, size=v.shape))
        return qm, vm


@dataclass
class EffortSensor:
    """Measurement model of the reported joint torque (``JointState.effort``).

    ``effort = scale * tau + bias + noise``, then quantized to ``resolution``: a link-side
    torque sensor (noise, offset) or a torque computed from the motor current (the scale is the
    error of the torque constant times the gear ratio). The observer converts back with its
    ``effort_scale`` and ``effort_offset`` parameters.

    Attributes:
        noise_stddev: Standard deviation of the additive Gaussian noise [N·m].
        resolution: Quantum of the reported value [N·m] (0: none).
        bias: Per-joint offset [N·m], shape (n,).
        scale: Per-joint scale [-], shape (n,).
        seed: Seed of the noise generator.
    """

    noise_stddev: float = 0.0
    resolution: float = 0.0
    bias: Optional[np.ndarray] = None
    scale: Optional[np.ndarray] = None
    seed: int = 1

    def __post_init__(self) -> None:
        """Validate and create the generator."""
        for name in ('noise_stddev', 'resolution'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ParameterError(f'effort_sensor.{name}', value, 'a number >= 0')
        self._rng = np.random.default_rng(int(self.seed))

    def measure(self, tau: np.ndarray) -> np.ndarray:
        """Return the reported effort [N·m] for the applied torque ``tau`` [N·m]."""
        out = tau if self.scale is None else self.scale * tau
        if self.bias is not None:
            out = out + self.bias
        if self.noise_stddev > 0:
            out = out + self._rng.normal(0.0, self.noise_stddev, size=tau.shape)
        if self.resolution > 0:
            out = np.round(out / self.resolution) * self.resolution
        return out


@dataclass
class StreamTiming:
    """Timing of the state stream as a logger or a driver delivers it (the plant keeps its
    own regular clock).

    - Stamp jitter: the stamp of sample k is ``t_k + e_k``, e_k Gaussian with standard
      deviation ``stamp_jitter``, clipped to ±0.4 dt so that stamps keep increasing.
    - Drops: at each sample a gap starts with probability ``drop_probability``; it removes
      1 to ``max_dropped`` consecutive samples (uniform) from the stream. Real 1 kHz logs
      show steps of 1 to 9 ms, i.e. up to 8 consecutive samples missing.
    - Late commands (the real-time loop's timing, offline): at each step a stall of the
      controller starts with probability ``late_command_probability``; for 1 to
      ``max_late_steps`` steps (uniform) the plant holds the command it applied last, as the
      ROS simulator holds the latest command when the answer to a state comes after its next
      tick. The effort reports the torque actually applied.

    Attributes:
        stamp_jitter: Standard deviation of the stamp error [s].
        drop_probability: Probability that a gap starts at a sample [-].
        max_dropped: Longest run of dropped samples.
        seed: Seed of the generator.
        late_command_probability: Probability that a stall of the commands starts at a
            step [-].
        max_late_steps: Longest stall [steps].
    """

    stamp_jitter: float = 0.0
    drop_probability: float = 0.0
    max_dropped: int = 8
    seed: int = 2
    late_command_probability: float = 0.0
    max_late_steps: int = 25

    def __post_init__(self) -> None:
        """Validate and create the generator."""
        if not (np.isfinite(self.stamp_jitter) and self.stamp_jitter >= 0):
            raise ParameterError('timing.stamp_jitter', self.stamp_jitter, 'a number >= 0 [s]')
        if not 0 <= self.drop_probability <= 0.5:
            raise ParameterError('timing.drop_probability', self.drop_probability,
                                 'a probability in [0, 0.5]')
        if int(self.max_dropped) < 1:
            raise ParameterError('timing.max_dropped', self.max_dropped, 'an integer >= 1')
        if not 0 <= self.late_command_probability <= 0.5:
            raise ParameterError('timing.late_command_probability',
                                 self.late_command_probability, 'a probability in [0, 0.5]')
        if int(self.max_late_steps) < 1:
            raise ParameterError('timing.max_late_steps', self.max_late_steps,
                                 'an integer >= 1')
        self._rng = np.random.default_rng(int(self.seed))
        self._to_drop = 0
        self._after_gap = False
        self._late = 0
        self._applied: Optional[np.ndarray] = None

    def command(self, tau_cmd: np.ndarray) -> np.ndarray:
        """Return the command the plant applies at this step [N·m] (see the class docstring)."""
        if self.late_command_probability > 0 and self._applied is not None:
            if self._late > 0:
                self._late -= 1
                return self._applied
            if self._rng.random() < self.late_command_probability:
                self._late = int(self._rng.integers(1, int(self.max_late_steps) + 1)) - 1
                return self._applied
        self._applied = tau_cmd
        return tau_cmd

    def next(self, t: float, dt: float, first: bool) -> Tuple[float, bool]:
        """Return (stamp [s], received) of the sample at true time ``t`` [s]."""
        stamp = t
        if self.stamp_jitter > 0:
            stamp = t + float(np.clip(self._rng.normal(0.0, self.stamp_jitter),
                                      -0.4 * dt, 0.4 * dt))
        if first:
            return stamp, True
        if self._to_drop > 0:
            self._to_drop -= 1
            return stamp, False
        if self._after_gap:              # the sample that ends a gap arrives
            self._after_gap = False
            return stamp, True
        if self.drop_probability > 0 and self._rng.random() < self.drop_probability:
            self._to_drop = int(self._rng.integers(1, int(self.max_dropped) + 1)) - 1
            self._after_gap = True
            return stamp, False
        return stamp, True


@dataclass
class JointStops:
    """Spring-damper model of the mechanical joint stops.

    Attributes:
        stiffness: Stop stiffness [N·m/rad].
        damping: Stop damping [N·m·s/rad].
    """

    stiffness: float = 2.0e4
    damping: float = 2.0e2

    def torque(self, q: np.ndarray, v: np.ndarray, lower: np.ndarray,
               upper: np.ndarray) -> np.ndarray:
        """Return the stop torque [N·m] (zero inside the limits)."""
        if all(lo <= x <= up for lo, x, up in zip(lower.tolist(), q.tolist(), upper.tolist())):
            return np.zeros(q.shape)  # inside every limit: the common case (plain floats)
        over = np.maximum(q - upper, 0.0)
        under = np.minimum(q - lower, 0.0)
        outside = (over > 0) | (under < 0)
        return -self.stiffness * (over + under) - self.damping * v * outside


@dataclass
class Sample:
    """One sample of the plant at time t, at the end of a control interval.

    Attributes:
        t: Time [s].
        q: Measured joint positions [rad].
        v: Measured joint velocities [rad/s].
        tau: Torque the actuators applied over the interval that ended at t (after
            saturation; excludes the disturbance) [N·m]; zeros for the initial sample.
        tau_d: True disturbance torque at t (profiles + joint stops) [N·m].
        q_true: True joint positions [rad].
        v_true: True joint velocities [rad/s].
        saturated: Which joints' commands were clipped at the effort limit.
        effort: The torque as the effort sensor reports it [N·m] (``tau`` without a sensor
            model).
        stamp: The stamp the state carries [s] (``t`` without stamp jitter).
        received: False when the sample is dropped from the state stream.
        contact: The contact's ground truth at t (None without an obstacle).
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    tau_d: np.ndarray
    q_true: np.ndarray
    v_true: np.ndarray
    saturated: np.ndarray
    effort: Optional[np.ndarray] = None
    stamp: Optional[float] = None
    received: bool = True
    contact: Optional[ContactState] = None


class Simulator:
    """Fixed-step simulator of eq. (1) under zero-order-hold torque.

    Args:
        model: The plant model (give the simulator its own instance; its friction is the
            plant's true friction).
        dt: Control interval [s].
        substeps: Integration steps per control interval.
        integrator: One of :data:`INTEGRATORS`.
        disturbance: The external disturbance profile (none if omitted).
        enforce_joint_limits: Model the mechanical stops (see module docstring).
        stops: Stop parameters.
        noise: Sensor noise model (none if omitted).
        effort_sensor: Model of the reported effort (exact if omitted).
        timing: Stamp jitter and drops of the state stream (none if omitted).
        contact: A spring-damper obstacle (none if omitted).
        picks: The part the plant picks and places (none if omitted); it changes the payload
            of ``model`` (give the simulator a model of its own).
        compiled: Integrate in the compiled kernel (:class:`~..estimation.kernel.plant.
            CompiledPlant`, the same results to roundoff); None: when the kernel is available
            (``ALMEGA_FTO_KERNEL`` not ``python``); False: the Python reference.

    Raises:
        ParameterError: On a non-positive dt or substeps, or an unknown integrator.
    """

    def __init__(self, model: RobotModel, dt: float, substeps: int = 1,
                 integrator: str = 'rk4', disturbance: Optional[Disturbance] = None,
                 enforce_joint_limits: bool = False, stops: Optional[JointStops] = None,
                 noise: Optional[SensorNoise] = None,
                 effort_sensor: Optional[EffortSensor] = None,
                 timing: Optional[StreamTiming] = None,
                 contact: Optional[ContactBody] = None,
                 picks: Optional[PartCycle] = None,
                 compiled: Optional[bool] = None) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ParameterError('dt', dt, 'a control interval > 0 [s]')
        if int(substeps) != substeps or substeps < 1:
            raise ParameterError('substeps', substeps, 'an integer >= 1')
        if integrator not in INTEGRATORS:
            raise ParameterError('integrator', integrator, f'one of {list(INTEGRATORS)}')
        self.model = model
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.integrator = integrator
        self.disturbance = disturbance if disturbance is not None else Sum()
        self.enforce_joint_limits = bool(enforce_joint_limits)
        self.stops = stops if stops is not None else JointStops()
        self.noise = noise
        self.effort_sensor = effort_sensor
        self.timing = timing
        self.contact = contact
        self.picks = picks
        if compiled and not kernel.built():
            raise ParameterError('compiled', compiled, f'False or None: {kernel.describe()}')
        #: Whether :meth:`step` integrates in the compiled kernel.
        self.compiled = kernel.available() if compiled is None else bool(compiled)
        self._plant: Optional[CompiledPlant] = None
        self._next_pick = -math.inf
        self.t = 0.0
        self.k = 0
        self.q = np.zeros(model.n)
        self.v = np.zeros(model.n)

    def external_torque(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return the true tau_d [N·m]: the profiles, the joint stops and the contact."""
        return self._external_torque(t, q, v, None)

    def _external_torque(self, t: float, q: np.ndarray, v: np.ndarray,
                         cache: Optional[Dict[float, np.ndarray]]) -> np.ndarray:
        """Return :meth:`external_torque`, the profiles' part taken from ``cache`` if there.

        ``cache`` maps t to the profiles' torque within one interval, for a disturbance that
        depends on time only (see :func:`time_only`); None: no reuse.
        """
        if cache is None:
            tau_d = self.disturbance.torque(t, q, v, self.model)
        else:
            tau_d = cache.get(t)
            if tau_d is None:
                tau_d = cache[t] = self.disturbance.torque(t, q, v, self.model)
        if self.enforce_joint_limits:
            tau_d = tau_d + self.stops.torque(q, v, self.model.position_lower,
                                              self.model.position_upper)
        if self.contact is not None:
            tau_d = tau_d + self.contact.torque(q, v, self.model)
        return tau_d

    def saturate(self, tau: np.ndarray):
        """Clip a command at the effort limits; return (torque [N·m], saturated mask)."""
        lim = self.model.effort_limit
        clipped = np.minimum(np.maximum(tau, -lim), lim)     # np.clip, at a third of its cost
        return clipped, clipped != tau

    def reset(self, q0, v0=None, t0: float = 0.0) -> Sample:
        """Set the initial state; return the initial sample (tau = 0).

        Raises:
            ParameterError: On a wrong-length or non-finite state.
        """
        self.q = as_vector('initial_position', q0, self.model.n)
        self.v = as_vector('initial_velocity', 0.0 if v0 is None else v0, self.model.n)
        self.t = float(t0)
        self.k = 0
        self._next_pick = -math.inf
        self._pick(self.t)
        return self._sample(np.zeros(self.model.n), np.zeros(self.model.n, dtype=bool))

    def _accel(self, t, q, v, tau, cache=None):
        """Return q_ddot [rad/s²] of eq. (1) under ``tau`` plus the true disturbance at t."""
        return self.model.forward_dynamics(q, v, tau + self._external_torque(t, q, v, cache))

    def step(self, tau_cmd) -> Sample:
        """Apply ``tau_cmd`` (held over one interval, saturated) and return the next sample.

        RK4 stage by stage (h the substep, x = [q; q_dot], k_i = [q_dot_i; q_ddot_i])::

            k1 = f(t, x),  k2 = f(t + h/2, x + h/2 k1),  k3 = f(t + h/2, x + h/2 k2),
            k4 = f(t + h, x + h k3),  x <- x + h/6 (k1 + 2 k2 + 2 k3 + k4)

        Raises:
            ParameterError: On a wrong-length or non-finite command.
        """
        tau_cmd = _command(tau_cmd, self.model.n)
        if self.timing is not None:
            tau_cmd = self.timing.command(tau_cmd)
        t0 = self.k * self.dt
        if t0 >= self._next_pick:
            self._pick(t0)
        if self.compiled:            # saturate, integrate, tau_d and contact in one call
            self.k += 1
            self.t = self.k * self.dt
            self.q, self.v, tau, saturated, tau_d, contact = self.compiled_plant().step(
                self.q, self.v, tau_cmd, t0, self.t)
            return self._sample(tau, saturated, tau_d=tau_d,
                                contact=None if contact is None else ContactState(*contact))
        tau, saturated = self.saturate(tau_cmd)
        h = self.dt / self.substeps
        q, v = self.q, self.v
        cache: Optional[Dict[float, np.ndarray]] = {} if time_only(self.disturbance) else None
        for i in range(self.substeps):
            t = t0 + i * h
            if self.integrator == 'rk4':
                x = np.array((q, v))
                k1 = np.array((v, self._accel(t, q, v, tau, cache)))
                x2 = x + 0.5 * h * k1
                k2 = np.array((x2[1], self._accel(t + 0.5 * h, x2[0], x2[1], tau, cache)))
                x3 = x + 0.5 * h * k2
                k3 = np.array((x3[1], self._accel(t + 0.5 * h, x3[0], x3[1], tau, cache)))
                x4 = x + h * k3
                k4 = np.array((x4[1], self._accel(t + h, x4[0], x4[1], tau, cache)))
                x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
                q, v = x[0], x[1]
            else:
                v = v + h * self._accel(t, q, v, tau, cache)
                q = q + h * v
        self.k += 1
        self.t = self.k * self.dt
        self.q, self.v = q, v
        return self._sample(tau, saturated, cache)

    def compiled_plant(self) -> CompiledPlant:
        """Return the compiled plant of the current configuration (built again when the model's
        Pinocchio model, friction or effort limits, the disturbance, the stops or the contact
        is another object than at the last build: a pick or place gives the model a new
        Pinocchio model)."""
        stops = self.stops if self.enforce_joint_limits else None
        key = CompiledPlant.key_of(self.model, self.disturbance, stops, self.contact)
        plant = self._plant
        if plant is None or not all(map(operator.is_, key, plant.key)):
            plant = self._plant = CompiledPlant(self.model, self.dt, self.substeps,
                                                self.integrator, self.disturbance, stops,
                                                self.contact)
        return plant

    def _pick(self, t: float) -> None:
        """Give the plant the payload of the part cycle at time t [s] (a pick or a place)."""
        if self.picks is None:
            self._next_pick = math.inf
            return
        payload = self.picks.payload_at(t)
        if payload != self.model.payload:
            self.model.set_payload(payload)
        self._next_pick = self.picks.next_change(t)

    def _sample(self, tau, saturated, cache=None, tau_d=None, contact=None) -> Sample:
        """The sample at the current state; ``tau_d`` and ``contact`` there if known (the
        compiled plant's), else computed."""
        qm, vm = (self.q, self.v) if self.noise is None else self.noise.measure(self.q, self.v)
        effort = tau.copy() if self.effort_sensor is None else self.effort_sensor.measure(tau)
        stamp, received = ((self.t, True) if self.timing is None
                           else self.timing.next(self.t, self.dt, self.k == 0))
        if tau_d is None:
            tau_d = self._external_torque(self.t, self.q, self.v, cache)
            contact = (None if self.contact is None
                       else self.contact.evaluate(self.q, self.v, self.model)[0])
        return Sample(t=self.t, q=qm.copy(), v=vm.copy(), tau=tau.copy(), tau_d=tau_d,
                      q_true=self.q.copy(), v_true=self.v.copy(), saturated=saturated,
                      effort=effort, stamp=stamp, received=received, contact=contact)


def time_only(disturbance: Disturbance) -> bool:
    """Return whether a disturbance's torque depends on the time alone (not on q, q_dot).

    True for the profiles of :data:`TIME_ONLY_PROFILES` and sums of them; the simulator then
    evaluates it once per distinct time of an interval. The result is the same: a profile
    evaluated twice at the same time gives the same value.
    """
    if type(disturbance) is Sum:
        return all(isinstance(part, TIME_ONLY_PROFILES) for part in disturbance.parts)
    return isinstance(disturbance, TIME_ONLY_PROFILES)


def _command(tau_cmd, n: int) -> np.ndarray:
    """Return the command as a finite float vector of length n (see ``as_vector``).

    A float array of that shape whose values are all finite is taken as it is (the simulator
    only reads it): the sum of its values in Python floats is finite exactly then, or on
    overflow of values near 1e308, which :func:`as_vector` then checks.

    Raises:
        ParameterError: Naming ``tau``, on a wrong length or a non-finite value.
    """
    if (type(tau_cmd) is np.ndarray and tau_cmd.dtype is _FLOAT and tau_cmd.shape == (n,)
            and math.isfinite(sum(tau_cmd.tolist()))):
        return tau_cmd
    return as_vector('tau', tau_cmd, n)


#: The dtype of a command that needs no conversion.
_FLOAT = np.dtype(float)
