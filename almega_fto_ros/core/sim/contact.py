"""A physical contact: a spring-damper obstacle that a point of the arm runs into.

The obstacle is a half-space (a plane through ``position`` with outward unit ``normal``) or a
sphere (centre ``position``, ``radius``). A contact point p(q) of the arm (the origin of a
chosen frame, the tool point by default) penetrates it by

    plane:   delta = -n . (p - p_0)            sphere:  delta = R - |p - c|

and the body pushes back along the outward normal u (n for the plane, (p - c) / |p - c| for
the sphere) with a Kelvin-Voigt force that never pulls (no adhesion):

    F = max(0, k delta + d delta_dot) u   for delta > 0,  else 0,   delta_dot = -u . J_v(q) q_dot

so the force depends on the arm's motion and a reaction (stop, float, retract) changes it. Its
joint torque is the external torque of eq. (1), tau_d = J_v(q)^T F (docs/MATH.md), with J_v the
linear rows of the contact point's Jacobian in base-aligned axes.

Stiffness: the effective spring constant of an ISO/TS 15066 body region (ISO/TS 15066:2016,
Annex A, Table A.3), with the region's permissible quasi-static contact force of Table A.2 and
the transient limit twice that (A.3.2). The damping is not in the standard: it is a parameter
(tissue modelled as a lightly damped spring).

Pure numpy + Pinocchio: no rclpy.
"""

import math
from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import numpy as np
import pinocchio as pin

from ...errors import ParameterError
from ..dynamics.model import RobotModel

SHAPES = ('plane', 'sphere')


@dataclass(frozen=True)
class BodyRegion:
    """One body region of ISO/TS 15066:2016 Annex A.

    Attributes:
        label: The region as the standard names it.
        stiffness: Effective spring constant K, Table A.3 [N/m].
        quasi_static_force: Permissible quasi-static contact force, Table A.2 [N].
        transient_force: Permissible transient contact force (2x the quasi-static, A.3.2) [N].
    """

    label: str
    stiffness: float
    quasi_static_force: float
    transient_force: float


#: The regions an arm at a workbench most often meets (ISO/TS 15066:2016 Tables A.2 and A.3).
BODY_REGIONS: Dict[str, BodyRegion] = {
    'lower_arm': BodyRegion('lower arms and wrist joints', 40.0e3, 160.0, 320.0),
    'upper_arm': BodyRegion('upper arms and elbow joints', 30.0e3, 150.0, 300.0),
    'hand': BodyRegion('hands and fingers', 75.0e3, 140.0, 280.0),
    'chest': BodyRegion('chest', 25.0e3, 140.0, 280.0),
}


@dataclass
class ContactState:
    """The contact at one instant (the ground truth the simulator reports).

    Attributes:
        force: Force the body exerts on the arm, base axes [N], shape (3,).
        point: The arm's contact point, base frame [m], shape (3,).
        penetration: delta, positive inside the body [m] (negative: the distance to it).
        penetration_rate: delta_dot [m/s].
    """

    force: np.ndarray
    point: np.ndarray
    penetration: float
    penetration_rate: float

    @property
    def magnitude(self) -> float:
        """Return |F| [N]."""
        return float(math.sqrt(float(self.force @ self.force)))


def _vector3(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(name, value, 'three finite numbers [m]') from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ParameterError(name, value, 'three finite numbers [m]')
    return arr


@dataclass
class ContactBody:
    """A spring-damper obstacle (see the module docstring).

    Attributes:
        shape: ``plane`` or ``sphere``.
        position: A point of the plane, or the sphere's centre, base frame [m].
        normal: The plane's outward normal (normalised here) [-]; unused for a sphere.
        radius: The sphere's radius [m]; unused for a plane.
        stiffness: k [N/m].
        damping: d [N·s/m].
        frame: The frame whose origin is the contact point ('' : the model's tool frame).
        region: The ISO/TS 15066 region whose limits the metrics compare with ('' : none).

    Raises:
        ParameterError: On an unknown shape, a zero normal, a non-positive radius or
            stiffness, or a negative damping.
    """

    shape: str = 'plane'
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    radius: float = 0.1
    stiffness: float = BODY_REGIONS['lower_arm'].stiffness
    damping: float = 0.0
    frame: str = ''
    region: str = ''

    def __post_init__(self) -> None:
        """Validate the geometry and the spring-damper."""
        if self.shape not in SHAPES:
            raise ParameterError('contact.shape', self.shape, f'one of {list(SHAPES)}')
        self.position = _vector3('contact.position', self.position)
        normal = _vector3('contact.normal', self.normal)
        norm = float(np.linalg.norm(normal))
        if self.shape == 'plane' and not norm > 0:
            raise ParameterError('contact.normal', list(self.normal), 'a non-zero vector')
        self.normal = normal / norm if norm > 0 else normal
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ParameterError('contact.radius', self.radius, 'a radius > 0 [m]')
        if not (math.isfinite(self.stiffness) and self.stiffness > 0):
            raise ParameterError('contact.stiffness', self.stiffness, 'a stiffness > 0 [N/m]')
        if not (math.isfinite(self.damping) and self.damping >= 0):
            raise ParameterError('contact.damping', self.damping, 'a damping >= 0 [N·s/m]')
        if self.region and self.region not in BODY_REGIONS:
            raise ParameterError('contact.region', self.region,
                                 f"'' or one of {sorted(BODY_REGIONS)}")
        self._frames: Dict[int, int] = {}

    @property
    def limits(self) -> Optional[BodyRegion]:
        """Return the ISO/TS 15066 region of the metrics, or None."""
        return BODY_REGIONS.get(self.region)

    def _frame_id(self, model: RobotModel) -> int:
        key = id(model.pin_model)
        fid = self._frames.get(key)
        if fid is None:
            name = self.frame or model.tool_frame
            if not model.pin_model.existFrame(name):
                raise ParameterError('contact.frame', name, 'a frame of the robot model')
            fid = self._frames[key] = model.pin_model.getFrameId(name)
        return fid

    def kinematics(self, q: np.ndarray, model: RobotModel) -> Tuple[np.ndarray, np.ndarray]:
        """Return the contact point p [m] and its linear Jacobian J_v (3 x n), base axes."""
        fid = self._frame_id(model)
        pm, pd = model.pin_model, model.pin_data
        pin.computeJointJacobians(pm, pd, q)
        pin.updateFramePlacement(pm, pd, fid)
        jac = pin.getFrameJacobian(pm, pd, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return pd.oMf[fid].translation.copy(), jac[:3].copy()

    def evaluate(self, q: np.ndarray, v: np.ndarray,
                 model: RobotModel) -> Tuple[ContactState, np.ndarray]:
        """Return the contact state and its joint torque tau_d = J_v^T F [N·m]."""
        p, jv = self.kinematics(q, model)
        u = self.normal_at(p)
        if self.shape == 'plane':
            delta = -float(u @ (p - self.position))
        else:
            delta = self.radius - float(np.linalg.norm(p - self.position))
        rate = -float(u @ (jv @ v))
        magnitude = self.stiffness * delta + self.damping * rate if delta > 0 else 0.0
        force = max(magnitude, 0.0) * u
        return ContactState(force, p, delta, rate), jv.T @ force

    def normal_at(self, point: np.ndarray) -> np.ndarray:
        """Return the outward unit normal u at the arm's contact point ``point`` [m]."""
        if self.shape == 'plane':
            return self.normal
        r = np.asarray(point, dtype=float) - self.position
        dist = float(np.linalg.norm(r))
        return r / dist if dist > 0 else np.array([0.0, 0.0, 1.0])

    def penetration_vector(self, state: ContactState) -> np.ndarray:
        """Return max(delta, 0) u [m]: the penetration along the outward normal."""
        return max(state.penetration, 0.0) * self.normal_at(state.point)

    def torque(self, q: np.ndarray, v: np.ndarray, model: RobotModel) -> np.ndarray:
        """Return the contact's joint torque J_v(q)^T F [N·m] (zero out of contact)."""
        return self.evaluate(q, v, model)[1]


def contact_from_params(values: dict) -> Optional[ContactBody]:
    """Build the obstacle from ``almega_sim`` parameters (``contact.*``); None if disabled.

    ``contact.stiffness`` 0 takes the region's spring constant (Table A.3).

    Raises:
        ParameterError: On an invalid value, or stiffness 0 without a region.
    """
    if not values.get('contact.enabled', False):
        return None
    region = values['contact.region']
    stiffness = values['contact.stiffness']
    if stiffness == 0:
        if region not in BODY_REGIONS:
            raise ParameterError('contact.stiffness', stiffness,
                                 'a stiffness > 0 [N/m], or 0 with a contact.region')
        stiffness = BODY_REGIONS[region].stiffness
    return ContactBody(values['contact.shape'], values['contact.position'],
                       values['contact.normal'], values['contact.radius'], stiffness,
                       values['contact.damping'], values['contact.frame'], region)


@dataclass
class ContactMetrics:
    """What the arm applied to the body over a run.

    Attributes:
        peak_force: max |F| [N].
        impulse: The integral of |F| over the run (trapezoid) [N·s].
        duration: Total time with |F| > 0 [s].
        penetration: max delta [m].
        onset: Time of the first contact [s] (NaN: none).
        detection_delay: From the onset to the collision flag [s] (NaN: not flagged).
        reaction_delay: From the flag to the first reaction command [s] (NaN: no reaction).
    """

    peak_force: float
    impulse: float
    duration: float
    penetration: float
    onset: float
    detection_delay: float
    reaction_delay: float

    def as_dict(self) -> dict:
        """Return the metrics by name (units in the names' docs above)."""
        return dict(self.__dict__)


def contact_metrics(t: np.ndarray, force: np.ndarray, penetration: np.ndarray,
                    collision: Optional[np.ndarray] = None,
                    reaction_delay: float = float('nan')) -> ContactMetrics:
    """Compute the contact metrics of a run.

    Args:
        t: Sample times [s], (N,).
        force: Contact force [N], (N, 3).
        penetration: delta [m], (N,).
        collision: The collision flag per sample, (N,) (None: no detection figure).
        reaction_delay: The controller's flag-to-reaction time [s].

    Returns:
        The :class:`ContactMetrics`; the duration counts each sample with a force as the
        interval that ends at it.
    """
    t = np.asarray(t, dtype=float)
    mag = np.linalg.norm(np.asarray(force, dtype=float).reshape(len(t), 3), axis=1)
    touching = mag > 0
    dt = np.diff(t, prepend=t[0])
    onset = float(t[np.argmax(touching)]) if touching.any() else float('nan')
    delay = float('nan')
    if collision is not None and touching.any():
        flagged = np.asarray(collision, dtype=bool) & (t >= onset)
        if flagged.any():
            delay = float(t[np.argmax(flagged)] - onset)
    impulse = float(np.sum(0.5 * (mag[1:] + mag[:-1]) * np.diff(t))) if len(t) > 1 else 0.0
    return ContactMetrics(float(mag.max(initial=0.0)), impulse, float(dt[touching].sum()),
                          float(np.max(penetration, initial=-np.inf)), onset, delay,
                          float(reaction_delay))


def contact_table(m: ContactMetrics, region: Optional[BodyRegion] = None):
    """Return the metrics as a one-row table (``simulate`` and ``report`` print the same).

    With the region, its ISO/TS 15066 limits and the peak force as a share of the transient
    limit are columns too.
    """
    from ..analysis.metrics import MetricsTable
    table = (MetricsTable(['all'], 'contact (ground truth)')
             .add('peak force', m.peak_force, 'N').add('impulse', m.impulse, 'N·s')
             .add('duration', m.duration, 's').add('penetration', m.penetration * 1e3, 'mm')
             .add('onset', m.onset, 's')
             .add('detection delay', m.detection_delay * 1e3, 'ms')
             .add('flag-to-reaction', m.reaction_delay * 1e3, 'ms'))
    if region is not None:
        table.add('quasi-static limit', region.quasi_static_force, 'N')
        table.add('transient limit', region.transient_force, 'N')
        table.add('peak / transient limit', 100.0 * m.peak_force / region.transient_force, '%')
    return table


def contact_event(t: np.ndarray, force: np.ndarray) -> list:
    """Return the contact as an evaluation event (``[]`` without contact): from the first to
    the last sample with a force, the window in which a collision flag is expected."""
    from ..analysis.evaluation import Event
    touching = np.linalg.norm(np.asarray(force, dtype=float), axis=1) > 0
    if not touching.any():
        return []
    idx = np.flatnonzero(touching)
    return [Event('contact', 'contact', float(t[idx[0]]), float(t[idx[-1]]))]
