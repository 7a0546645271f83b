"""Rigid-body model of a serial manipulator loaded from a URDF: M, C, G, friction, Jacobian.

The joint-space dynamics of the paper, eq. (1)::

    tau + tau_d = M(q) q_ddot + C(q, q_dot) q_dot + G(q) + tau_f

with the Coulomb + viscous friction of eq. (2)::

    tau_f = F_c sgn(q_dot) + F_v q_dot

Pinocchio computes M (CRBA), the Christoffel-symbol Coriolis matrix C (so that Property 1,
eq. (3), M_dot = C + C^T holds), G and the Jacobians. Any serial-chain URDF works: the
actuated joints are named in ``joint_names``; every other movable joint is locked at its zero
position (Pinocchio merges the locked subtree's inertia into its parent).

Each :class:`RobotModel` owns one ``pinocchio.Data``: give the simulator and the observer their
own instance.

A payload (a tool or a held part, :class:`~.payload.Payload`) is part of the model:
:meth:`RobotModel.set_payload` adds it to the body that carries ``tool_frame``, on a Pinocchio
model of the instance's own (copied on the first change), so that a payload set on one model
(the observer's) never reaches another (the simulator's plant), even one made by
:meth:`RobotModel.copy`.

Per-sample users (observers, the simulator's integrator) call :meth:`RobotModel.sample_terms`
and :meth:`RobotModel.forward_dynamics`: one Pinocchio call per term and as few numpy calls as
possible, because on arms of 3-6 joints the Python and numpy call overhead (a fixed cost per
call, whatever the length) costs more than the dynamics algorithms themselves.
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, Optional, Sequence

import numpy as np
import pinocchio as pin

from ...errors import ModelError, ParameterError
from ...resources import urdf_path
from .friction import Friction
from .payload import Payload
from ..validation import as_vector

#: Packaged robot descriptions selectable by name: name -> (URDF file, actuated joints).
PACKAGED_MODELS = {
    'almega16': ('almega16.urdf', ['joint_1', 'joint_2', 'joint_3', 'joint_4', 'joint_5',
                                   'joint_6']),
    'almega16_3axis': ('almega16_3axis.urdf', ['joint_1', 'joint_2', 'joint_3']),
}


class DynamicsTerms(NamedTuple):
    """The model terms at one state (q, q_dot), each for the n actuated joints.

    Attributes:
        M: Inertia matrix M(q), symmetric, shape (n, n) [kg·m²].
        C: Coriolis/centripetal matrix C(q, q_dot) (Christoffel form), shape (n, n) [N·m·s].
        G: Gravity torque G(q), shape (n,) [N·m].
        tau_f: Friction torque tau_f(q_dot) of eq. (2), shape (n,) [N·m]; None from
            :meth:`RobotModel.sample_terms` when not requested (``friction=False``).
        M_inv: M(q)^-1, symmetric, shape (n, n) [1/(kg·m²)], when requested from
            :meth:`RobotModel.sample_terms`; else None.
    """

    M: np.ndarray
    C: np.ndarray
    G: np.ndarray
    tau_f: np.ndarray
    M_inv: Optional[np.ndarray] = None


def chain_joint_names(full: 'pin.Model', tool_frame: str) -> list:
    """Return the default actuated joints of a URDF: its one-degree-of-freedom joints on the
    chain from the root to ``tool_frame``, base first (a gripper's fingers on a side branch are
    left out); every such joint, in tree order, when the URDF has no ``tool_frame``.

    Args:
        full: The URDF's full Pinocchio model.
        tool_frame: The tool link name.
    """
    def one_dof(j: int) -> bool:
        return full.joints[j].nv == 1 and full.joints[j].nq == 1

    if full.existFrame(tool_frame):
        chain, j = [], full.frames[full.getFrameId(tool_frame)].parentJoint
        while j > 0:
            chain.append(j)
            j = full.parents[j]
        return [full.names[j] for j in reversed(chain) if one_dof(j)]
    return [full.names[j] for j in range(1, full.njoints) if one_dof(j)]


@dataclass
class RobotModel:
    """Joint-space dynamics of the actuated joints of a URDF robot.

    Build with :meth:`from_urdf_xml`, :meth:`from_urdf_file` or :meth:`from_name`.

    Attributes:
        joint_names: The actuated joints, in command order.
        n: Number of actuated joints.
        pin_model: The reduced Pinocchio model (only the actuated joints move).
        pin_data: Its data (one per user).
        base_frame: Link name the wrench is expressed in.
        tool_frame: Link name of the tool point.
        friction: The friction model of eq. (2).
        position_lower: Lower joint limits [rad].
        position_upper: Upper joint limits [rad].
        velocity_limit: Joint speed limits [rad/s].
        effort_limit: Actuator torque limits [N·m].
        payload: The payload at the tool (:meth:`set_payload`; zero after loading).
    """

    joint_names: list
    n: int
    pin_model: pin.Model
    pin_data: pin.Data
    base_frame: str
    tool_frame: str
    friction: Friction
    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray
    urdf_xml: str = field(repr=False, default='')
    _tool_id: int = field(repr=False, default=0)
    _base_id: int = field(repr=False, default=0)
    _upper: Optional[np.ndarray] = field(repr=False, default=None)
    _payload: Payload = field(repr=False, default_factory=Payload.zero)
    #: (the payload-carrying body's parameters as set_payload left them, its parameters
    #: without the payload), to restore the bare body exactly; None before the first payload.
    _bare: Optional[tuple] = field(repr=False, default=None)

    def __post_init__(self) -> None:
        """Build the mask that symmetrizes Pinocchio's upper-triangular M (once per model)."""
        if self._upper is None:
            self._upper = np.triu(np.ones((self.n, self.n), dtype=bool))

    @classmethod
    def from_urdf_xml(cls, urdf_xml: str, joint_names: Optional[Sequence[str]],
                      base_frame: str = 'base_link', tool_frame: str = 'tool0',
                      friction: Optional[Friction] = None,
                      source: str = 'robot_description') -> 'RobotModel':
        """Load a URDF text and reduce it to the named actuated joints.

        Args:
            urdf_xml: URDF XML text.
            joint_names: Actuated joints, in command order; other movable joints are locked
                at zero. Empty or None: the movable joints from the root to ``tool_frame``
                (every movable joint if there is no such frame), see
                :func:`chain_joint_names`.
            base_frame: Link name used as the wrench frame.
            tool_frame: Link name of the tool point.
            friction: Friction model; none if omitted.
            source: Where the text came from, for error messages.

        Raises:
            ModelError: If the URDF does not parse, a joint or frame is missing, or a joint is
                not a one-degree-of-freedom joint.
            ParameterError: If ``joint_names`` is empty or has duplicates.
        """
        try:
            full = pin.buildModelFromXML(urdf_xml)
        except (RuntimeError, ValueError) as exc:
            raise ModelError(f'cannot parse URDF from {source}: {exc}') from None
        joint_names = list(joint_names or []) or chain_joint_names(full, tool_frame)
        if not joint_names or len(set(joint_names)) != len(joint_names):
            raise ParameterError('joint_names', joint_names,
                                 'a non-empty list of distinct joint names')
        movable = [full.names[i] for i in range(1, full.njoints)]
        missing = [j for j in joint_names if j not in movable]
        if missing:
            raise ModelError(f"URDF from {source} has no movable joint(s) {missing}; "
                             f"its movable joints are {movable}")
        for j in joint_names:
            jid = full.getJointId(j)
            if full.joints[jid].nv != 1 or full.joints[jid].nq != 1:
                raise ModelError(f"joint '{j}' in {source} is not a revolute or prismatic joint")
        lock = [full.getJointId(j) for j in movable if j not in joint_names]
        model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        for frame in (base_frame, tool_frame):
            if not model.existFrame(frame):
                raise ModelError(f"URDF from {source} has no frame '{frame}'")
        # Pinocchio orders joints along the tree; map to the requested command order.
        order = [model.getJointId(j) for j in joint_names]
        idx_v = [model.joints[j].idx_v for j in order]
        if idx_v != list(range(len(idx_v))):
            tree = [model.names[i] for i in range(1, model.njoints)]
            raise ModelError(f'joint_names {joint_names} must be listed from the base to the '
                             f'tip (URDF tree order {tree})')
        n = model.nv
        if friction is None:
            friction = Friction.zero(n)
        effort = np.array(model.effortLimit, dtype=float)
        velocity = np.array(model.velocityLimit, dtype=float)
        self = cls(joint_names=joint_names, n=n, pin_model=model, pin_data=model.createData(),
                   base_frame=base_frame, tool_frame=tool_frame, friction=friction,
                   position_lower=np.array(model.lowerPositionLimit, dtype=float),
                   position_upper=np.array(model.upperPositionLimit, dtype=float),
                   velocity_limit=velocity, effort_limit=effort, urdf_xml=urdf_xml)
        self._tool_id = model.getFrameId(tool_frame)
        self._base_id = model.getFrameId(base_frame)
        return self

    @classmethod
    def from_urdf_file(cls, path, joint_names: Sequence[str], **kwargs) -> 'RobotModel':
        """Load a URDF file; see :meth:`from_urdf_xml`.

        Raises:
            ModelError: If the file does not exist or cannot be read.
        """
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ModelError(f'cannot read URDF file {path}: {exc.strerror}') from None
        return cls.from_urdf_xml(text, joint_names, source=str(path), **kwargs)

    @classmethod
    def from_name(cls, name: str, joint_names: Optional[Sequence[str]] = None,
                  **kwargs) -> 'RobotModel':
        """Load a packaged model by name (see :data:`PACKAGED_MODELS`).

        Raises:
            ParameterError: If the name is unknown.
        """
        if name not in PACKAGED_MODELS:
            raise ParameterError('model', name, f'one of {sorted(PACKAGED_MODELS)}')
        fname, default_joints = PACKAGED_MODELS[name]
        return cls.from_urdf_file(urdf_path(fname), joint_names or default_joints, **kwargs)

    def set_gravity(self, gravity: Sequence[float]) -> None:
        """Set the gravity vector in the base (world) frame [m/s²], e.g. (9.81, 0, 0) for an
        arm mounted on a wall whose base z axis is horizontal.

        Raises:
            ParameterError: Unless three finite numbers.
        """
        g = np.asarray(gravity, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ParameterError('gravity', list(gravity), 'three finite numbers [m/s²] in the '
                                 'base frame, e.g. [0, 0, -9.81]')
        self.pin_model.gravity.linear = g

    def copy(self) -> 'RobotModel':
        """Return a model sharing the Pinocchio model but with its own data and friction.

        The payload is copied too; a later :meth:`set_payload` on either model gives that
        model a Pinocchio model of its own first, so the other one keeps its payload.
        """
        other = RobotModel(**{k: getattr(self, k) for k in self.__dataclass_fields__})
        other.pin_data = self.pin_model.createData()
        other.friction = self.friction.copy()
        return other

    # --- payload ---------------------------------------------------------------------------

    @property
    def payload(self) -> Payload:
        """The payload at the tool that the model includes (zero unless :meth:`set_payload`)."""
        return self._payload

    def payload_joint(self) -> int:
        """Return the Pinocchio index of the joint whose body carries ``tool_frame``.

        Raises:
            ParameterError: If ``tool_frame`` is on the fixed base (no body to carry it).
        """
        joint = int(self.pin_model.frames[self._tool_id].parentJoint)
        if joint == 0:
            raise ParameterError('tool_frame', self.tool_frame,
                                 'a frame on a moving link (to carry a payload)')
        return joint

    def set_payload(self, payload: Payload) -> None:
        """Carry ``payload`` at the tool: add it to the body of :meth:`payload_joint`.

        The payload is placed at the tool frame's placement on that body; it replaces the
        previous payload (the body without payload is kept and restored exactly by
        ``Payload.zero()``). The change is made on a copy of the Pinocchio model (and a new
        data), so models that shared it (:meth:`copy`) are unchanged. The compiled observers
        rebuild their C++ model from it (``kernel.dynamics_of``) when told of the change
        (``Observer.set_payload``).

        Args:
            payload: A validated :class:`~.payload.Payload` (``Payload.from_values``).

        Raises:
            ParameterError: If ``payload`` is not a Payload, or ``tool_frame`` is on the base.
        """
        if not isinstance(payload, Payload):
            raise ParameterError('payload', payload, 'a Payload (Payload.from_values)')
        joint = self.payload_joint()
        current = self.pin_model.inertias[joint].toDynamicParameters()
        if self._bare is not None and np.array_equal(self._bare[0], current):
            bare = self._bare[1]
        else:       # first payload, or the bodies were replaced since: subtract the old one
            bare = current - self._placed(self._payload)
        params = bare + self._placed(payload)
        model = pin.Model(self.pin_model)
        model.inertias[joint] = (pin.Inertia.FromDynamicParameters(params) if params[0] > 0
                                 else pin.Inertia.Zero())
        self.pin_model = model
        self.pin_data = model.createData()
        self._bare = (model.inertias[joint].toDynamicParameters(), bare)
        self._payload = payload

    def _placed(self, payload: Payload) -> np.ndarray:
        """Return the dynamic parameters of ``payload`` in the frame of its body's joint."""
        if payload.is_zero:
            return np.zeros(10)
        placement = self.pin_model.frames[self._tool_id].placement
        return placement.act(payload.spatial_inertia()).toDynamicParameters()

    # --- dynamics terms --------------------------------------------------------------------

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Return M(q) of eq. (1), symmetric (n, n) [kg·m²]."""
        return self._symmetric(pin.crba(self.pin_model, self.pin_data, q))

    def _symmetric(self, upper: np.ndarray) -> np.ndarray:
        """Return the symmetric matrix whose upper triangle is that of ``upper`` (a new array).

        Pinocchio's CRBA fills only the upper triangle of M; the lower one is copied from it.
        """
        return np.where(self._upper, upper, upper.T)

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return C(q, q_dot) of eq. (1) in Christoffel form (M_dot = C + C^T) [N·m·s]."""
        return pin.computeCoriolisMatrix(self.pin_model, self.pin_data, q, v).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Return G(q) of eq. (1) [N·m]."""
        return pin.computeGeneralizedGravity(self.pin_model, self.pin_data, q).copy()

    def friction_torque(self, v: np.ndarray) -> np.ndarray:
        """Return tau_f(q_dot) of eq. (2) [N·m]."""
        return self.friction.torque(v)

    def terms(self, q: np.ndarray, v: np.ndarray) -> DynamicsTerms:
        """Return M, C, G and tau_f at (q, q_dot) in one call."""
        return DynamicsTerms(self.mass_matrix(q), self.coriolis_matrix(q, v), self.gravity(q),
                             self.friction.torque(v))

    def sample_terms(self, q: np.ndarray, v: np.ndarray, inverse: bool = False,
                     friction: bool = True) -> DynamicsTerms:
        """Return M, C, G, tau_f (and M^-1) at (q, q_dot), one Pinocchio call each.

        The same values as :meth:`terms`, for callers that evaluate the model once per sample:
        ``q`` and ``v`` are not validated (the caller has), and no array is copied twice.
        M^-1 comes from Pinocchio's sparse Cholesky factorization of the M just computed
        (``pinocchio.cholesky``), equal to ``np.linalg.inv(M)`` to roundoff at a fifth of the
        cost.

        Args:
            q: Joint positions [rad], a float array of shape (n,).
            v: Joint velocities [rad/s], a float array of shape (n,).
            inverse: Also return M^-1(q).
            friction: Also return tau_f(q_dot) (the controller's laws do not use it).

        Returns:
            The :class:`DynamicsTerms` (``M_inv`` None unless ``inverse``, ``tau_f`` None
            unless ``friction``).
        """
        model, data = self.pin_model, self.pin_data
        M = pin.crba(model, data, q)
        M_inv = None
        if inverse:
            pin.cholesky.decompose(model, data)
            M_inv = pin.cholesky.computeMinv(model, data)
        return DynamicsTerms(self._symmetric(M),
                             pin.computeCoriolisMatrix(model, data, q, v),
                             pin.computeGeneralizedGravity(model, data, q),
                             self.friction.torque(v) if friction else None, M_inv)

    def momentum(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return the generalized momentum p = M(q) q_dot of eq. (4) [N·m·s]."""
        return self.mass_matrix(q) @ v

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau_total: np.ndarray) -> np.ndarray:
        """Return q_ddot [rad/s²] from eq. (1) for the total torque tau + tau_d (friction added).

        Args:
            q: Joint positions [rad].
            v: Joint velocities [rad/s].
            tau_total: Actuator plus disturbance torque tau + tau_d [N·m]; tau_f is
                subtracted here.
        """
        return pin.aba(self.pin_model, self.pin_data, q, v, tau_total - self.friction.torque(v))

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Return M q_ddot + C q_dot + G (+ tau_f) = tau + tau_d [N·m] (eq. (1) read backwards)."""
        return pin.rnea(self.pin_model, self.pin_data, q, v, a) + self.friction.torque(v)

    def kinetic_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """Return the kinetic energy 1/2 q_dot^T M q_dot [J]."""
        return float(0.5 * v @ self.mass_matrix(q) @ v)

    def potential_energy(self, q: np.ndarray) -> float:
        """Return the gravitational potential energy [J] (zero level at the base origin)."""
        return float(pin.computePotentialEnergy(self.pin_model, self.pin_data, q))

    # --- kinematics ------------------------------------------------------------------------

    def tool_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Return the 6 x n geometric Jacobian of the tool point, base-aligned axes.

        Rows are [linear; angular] velocity of ``tool_frame``'s origin expressed in axes
        parallel to ``base_frame`` (Pinocchio's LOCAL_WORLD_ALIGNED; the base link is the URDF
        root here, so world and base axes coincide).
        """
        return pin.computeFrameJacobian(self.pin_model, self.pin_data, q, self._tool_id,
                                        pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy()

    def tool_position(self, q: np.ndarray) -> np.ndarray:
        """Return the tool point's position in the base frame [m]."""
        pin.framesForwardKinematics(self.pin_model, self.pin_data, q)
        return self.pin_data.oMf[self._tool_id].translation.copy()

    def check_state(self, q, v) -> None:
        """Raise ParameterError unless q and v are finite vectors of length n."""
        as_vector('q', q, self.n)
        as_vector('v', v, self.n)
