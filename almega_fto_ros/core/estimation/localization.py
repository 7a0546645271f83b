"""Where the arm was hit: the contact link, the point on its surface and the force there.

The identification phase of collision handling (Haddadin, De Luca, Albu-Schaeffer, "Robot
collisions: a survey on detection, isolation, and identification", IEEE T-RO 33(6), 2017):
from the estimated external torque tau_d_hat [N·m] and the model, find the single contact
force F [N] at a point p [m] of the arm's surface with

    tau_d_hat = J_c(p)^T F,        J_c(p) = J_v,j - [p - o_j]_x J_w,j

J_c the linear Jacobian of the point p of the body moved by joint j (o_j its origin; J_v,j and
J_w,j the rows of that joint's 6 x n Jacobian, base-aligned axes), F pushing into the
surface: inside the friction cone of the inward normal -n(p), |F_t| <= mu (-F . n) (so
F . n <= 0). With the 6-vector w(p, F) = [F; (p - o_j) x F] (the wrench at o_j) that is
tau = J_j^T w, and with S = J_j J_j^T and c = J_j tau_d_hat the squared residual of a point is

    r^2(p, F) = |tau|^2 - 2 F . b(p) + F^T N(p) F,   N = T^T S T,  b = T^T c,  T = [I; [r]_x]

(a 3 x 3 problem per point). The search, after the contact particle filter of Manuelli &
Tedrake ("Localizing external contact using proprioceptive sensors: the contact particle
filter", IROS 2016) without its motion model (each flagged state is solved on its own):

1. Candidate bodies: the isolated one (:attr:`~.collision.CollisionState.isolated_link`, the
   most distal joint whose residual exceeds its threshold) and every body beyond it (a force
   on a distal link whose line of action meets the distal axes leaves their torques at zero).
2. For every sample point of every candidate body's collision surface
   (:mod:`~..dynamics.geometry`, about ``spacing`` apart), the best F in the cone: the
   unconstrained minimizer N^-1 b when it is in the cone, else the better of the force along
   the inward normal and along the cone's edge nearest to N^-1 b (each scaled optimally).
3. On every candidate body, around its best sample, the same search on the surface sampled
   ``refine`` times finer; the best of these refined points over the bodies (a body whose own
   joint does not feel the force, e.g. a normal force on a cylinder around its joint's axis,
   is mimicked by the body before it: step 4 then finds the two and reports no point). Each
   body is refined, not only the best one: a sample ``spacing`` / 2 off the optimum costs up
   to about |F| ``spacing`` / 2 of residual (0.9 N·m at 180 N and 1 cm), more than the
   margin, so the coarse samples alone can hide a body that explains the torque as well.
4. Determination: the samples (and the bodies' refined points) whose squared residual is
   within margin^2 of the best one
   (margin = ``tolerance`` + ``relative_tolerance`` |tau_d_hat|: the estimate's error, noise and
   model error) form the set of points that explain the torque as well. When that
   set lies within ``ambiguity_radius`` of the best point, the point is determined (kind
   ``point``). Otherwise no point is reported: when the joints up to the body span all six
   wrench directions (rank of J_j = 6) the wrench and thus the line of action of F are
   determined (Likar & Zlajpah, "External joint torque-based estimation of contact
   information", IJARS 11(7), 2014): kind ``line`` with the line's point nearest to o_j and
   its direction; else only the link is (kind ``link``; e.g. any contact before the wrist of
   a 6-axis arm, where fewer than six joints feel it).

Pure numpy + Pinocchio: no rclpy.
"""

from dataclasses import dataclass, field
from typing import List, Optional, Sequence

import numpy as np
import pinocchio as pin

from ...errors import MessageError, ParameterError
from ..dynamics.geometry import BodySurface, CellIndex, body_surfaces, thin
from ..dynamics.model import RobotModel

KINDS = ('point', 'line', 'link', 'none')
#: Relative size of a singular value of J_j counted in its rank.
RANK_TOL = 1e-6


@dataclass
class ContactEstimate:
    """One localization.

    Attributes:
        kind: ``point`` (link, point and force determined), ``line`` (the link and the force's
            line of action), ``link`` (the link only) or ``none`` (no torque to explain, or no
            collision geometry).
        link: The URDF link hit ('' for ``none``).
        joint: 0-based index of the joint that moves that link (-1 for ``none``).
        point: The contact point, base frame [m] (``point`` only, else None).
        normal: The surface's outward unit normal there (``point`` only, else None).
        force: The force the environment exerts on the arm there, base axes [N] (``point``
            and ``line``, else None).
        residual: |tau_d_hat - J_c(p)^T F| at the best point found [N·m].
        torque_norm: |tau_d_hat| [N·m].
        spread: Largest distance from the best point of the points explaining the torque as
            well (step 4 of the module docstring) [m].
        rank: Rank of the 6 x n Jacobian of the link's joint (6: the wrench is determined).
        line_point: A point of the line of action, base frame [m] (``line`` and ``point`` when
            rank 6, else None).
        line_direction: Its unit direction (along F), or None.
        candidates: The 0-based joints whose bodies were searched.
        local_point: The best point found in the joint's frame [m] (whatever the kind; a
            point only for kind ``point``), for :meth:`ContactLocalizer.force_at`.
        local_normal: Its outward normal in that frame.
        links: Every link with a point that explains the torque as well (step 4), base first,
            ``link`` always among them: for kind ``link``, where the contact may be.
    """

    kind: str
    link: str = ''
    joint: int = -1
    point: Optional[np.ndarray] = None
    normal: Optional[np.ndarray] = None
    force: Optional[np.ndarray] = None
    residual: float = float('nan')
    torque_norm: float = 0.0
    spread: float = float('nan')
    rank: int = 0
    line_point: Optional[np.ndarray] = None
    line_direction: Optional[np.ndarray] = None
    candidates: List[int] = field(default_factory=list)
    local_point: Optional[np.ndarray] = None
    local_normal: Optional[np.ndarray] = None
    links: List[str] = field(default_factory=list)

    @property
    def fit(self) -> float:
        """Return the residual relative to |tau_d_hat| (0: exact) [-]."""
        return self.residual / self.torque_norm if self.torque_norm > 0 else float('nan')


def monomials(p: np.ndarray) -> np.ndarray:
    """Return the quadratic monomials [1, x, y, z, x², y², z², xy, xz, yz] of (P, 3) points."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    return np.column_stack([np.ones(len(p)), x, y, z, x * x, y * y, z * z, x * y, x * z, y * z])


#: Ten points that determine a quadratic polynomial of p (the origin, +-0.5 m on each axis,
#: and the three diagonals of the positive quadrant) and the inverse of their monomials.
_BASIS = 0.5 * np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1],
                         [0, 0, -1], [1, 1, 0], [1, 0, 1], [0, 1, 1]], dtype=float)
_BASIS_INV = np.linalg.inv(monomials(_BASIS))


def _entries(N: np.ndarray) -> np.ndarray:
    """Return the six entries (N00, N11, N22, N01, N02, N12) of (P, 3, 3) symmetric N."""
    return np.column_stack([N[:, 0, 0], N[:, 1, 1], N[:, 2, 2], N[:, 0, 1], N[:, 0, 2],
                            N[:, 1, 2]])


def normal_coefficients(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Return the (10, 6) coefficients of N(p) = J_c(p) J_c(p)^T in :func:`monomials`.

    With the joint's Jacobian columns v_i, w_i (3 x m, the joint's frame), the contact
    Jacobian's column i at the point p of that frame is v_i + w_i x p, linear in p, so each
    entry of N(p) is a quadratic polynomial of p: its coefficients follow exactly from N at
    the ten :data:`_BASIS` points, and N at P points is then one (P, 10) x (10, 6) product.
    """
    cols = v[None, :, :] + _cross_columns(w, _BASIS)
    N = np.einsum('kai,kbi->kab', cols, cols)
    return _BASIS_INV @ _entries(N)


def _cross_columns(w: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Return w_i x p_k for the columns w_i of w (3, m) and points p_k (P, 3): (P, 3, m)."""
    x, y, z = (p[:, i, None] for i in range(3))
    return np.stack([w[1] * z - w[2] * y, w[2] * x - w[0] * z, w[0] * y - w[1] * x], axis=1)


def _cross(a: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Return a x p_k for a vector a (3,) and points p (P, 3): (P, 3)."""
    return np.column_stack([a[1] * p[:, 2] - a[2] * p[:, 1], a[2] * p[:, 0] - a[0] * p[:, 2],
                            a[0] * p[:, 1] - a[1] * p[:, 0]])


def _solve3(N: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return (N + eps I)^-1 b for P symmetric positive semi-definite N given by their
    entries (P, 6) (:func:`_entries`) and (P, 3) b, by cofactors; eps = 1e-10 trace(N) makes a
    singular N (a body moved by fewer than three joints) give nearly the minimum-norm
    least-squares solution."""
    eps = 1e-10 * np.maximum(N[:, 0] + N[:, 1] + N[:, 2], 1e-300)
    a, d, e = N[:, 0] + eps, N[:, 1] + eps, N[:, 2] + eps
    f, g, h = N[:, 3], N[:, 4], N[:, 5]
    c00, c11, c22 = d * e - h * h, a * e - g * g, a * d - f * f
    c01, c02, c12 = g * h - f * e, f * h - g * d, f * g - a * h
    det = a * c00 + f * c01 + g * c02
    x = np.empty_like(b)
    x[:, 0] = (c00 * b[:, 0] + c01 * b[:, 1] + c02 * b[:, 2]) / det
    x[:, 1] = (c01 * b[:, 0] + c11 * b[:, 1] + c12 * b[:, 2]) / det
    x[:, 2] = (c02 * b[:, 0] + c12 * b[:, 1] + c22 * b[:, 2]) / det
    return x


def _quadratic(N: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Return d^T N d for P symmetric N by entries (P, 6) and vectors d (P, 3)."""
    return (N[:, 0] * d[:, 0] ** 2 + N[:, 1] * d[:, 1] ** 2 + N[:, 2] * d[:, 2] ** 2
            + 2.0 * (N[:, 3] * d[:, 0] * d[:, 1] + N[:, 4] * d[:, 0] * d[:, 2]
                     + N[:, 5] * d[:, 1] * d[:, 2]))


def cone_fit(N: np.ndarray, b: np.ndarray, tau2: float, inward: np.ndarray,
             mu: float) -> tuple:
    """Return (F (P, 3), residual^2 (P,)) of step 2 of the module docstring.

    Args:
        N: Normal matrices J_c J_c^T, (P, 3, 3) or their entries (P, 6) (:func:`_entries`).
        b: J_c tau, (P, 3). tau2: |tau|^2 [N²·m²].
        inward: (P, 3) inward unit normals. mu: friction coefficient of the cone [-].
    """
    if N.ndim == 3:
        N = _entries(N)
    F = _solve3(N, b)
    fn = np.einsum('pi,pi->p', F, inward)
    ft = F - fn[:, None] * inward
    ftn = np.sqrt(np.einsum('pi,pi->p', ft, ft))
    inside = (fn >= 0) & (ftn <= mu * fn + 1e-12)
    # the residual of F as it is (tau2 - 2 F.b + F^T N F), not tau2 - F.b, which holds only
    # where N F = b: where N is nearly singular (a body moved by two joints) the cofactor
    # solve is off and the short form gave 0 N·m for a residual of 5 N·m
    r2 = tau2 - 2.0 * np.einsum('pi,pi->p', F, b) + _quadratic(N, F)
    best = np.where(inside, r2, np.inf)
    if inside.all():
        return F, np.maximum(best, 0.0)
    best_F = F.copy()
    # directions on the cone (every point, cheaper than gathering the outside ones): the
    # inward normal, and the edge nearest to F
    edge = inward + mu * ft / np.maximum(ftn, 1e-300)[:, None]
    for d in (inward, edge):
        dNd = _quadratic(N, d)
        db = np.einsum('pi,pi->p', d, b)
        f = np.maximum(0.0, db) / np.maximum(dNd, 1e-300)
        r2 = tau2 - f * (2.0 * db - f * dNd)
        better = r2 < best
        best = np.where(better, r2, best)
        best_F = np.where(better[:, None], f[:, None] * d, best_F)
    return best_F, np.maximum(best, 0.0)


class ContactLocalizer:
    """Localize a single contact on the collision surfaces of ``model`` (module docstring).

    Attributes:
        model: Its own copy of the robot model (Jacobians are evaluated on it).
        surfaces: The sampled bodies (:func:`~..dynamics.geometry.body_surfaces`).
        fine: The same sampled ``refine`` times finer (for step 3).
        friction: mu of the friction cone [-], >= 0.
        tolerance: The residual margin of the determination test [N·m] (step 4; with
            ``relative_tolerance`` [-] times |tau_d_hat| added). The default, 0.2 N·m, is
            about the residual at the true contact with an identified model
            (docs/CONTACT_LOCALIZATION.md).
        ambiguity_radius: Largest spread of a determined point [m].
        min_torque: Below this |tau_d_hat| [N·m] there is nothing to localize (``none``).
    """

    def __init__(self, model: RobotModel, spacing: float = 0.01, refine: int = 4,
                 friction: float = 0.5, tolerance: float = 0.2, relative_tolerance: float = 0.0,
                 ambiguity_radius: float = 0.03, min_torque: float = 1e-6,
                 package_dirs: Optional[Sequence[str]] = None,
                 surfaces: Optional[List[Optional[BodySurface]]] = None) -> None:
        """Sample the surfaces and validate the parameters.

        Raises:
            ParameterError: On a non-positive spacing, refine < 1, or a negative friction,
                tolerance or radius.
            ModelError: When the collision geometry cannot be read.
        """
        checks = {'friction': friction, 'tolerance': tolerance,
                  'relative_tolerance': relative_tolerance,
                  'ambiguity_radius': ambiguity_radius, 'min_torque': min_torque}
        for name, value in checks.items():
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ParameterError(f'localization.{name}', value, 'a finite number >= 0')
        if isinstance(refine, bool) or not isinstance(refine, int) or refine < 1:
            raise ParameterError('localization.refine', refine, 'an integer >= 1')
        self.model = model.copy()
        self.fine = surfaces if surfaces is not None else body_surfaces(
            model, spacing / refine, package_dirs)
        self.surfaces = [None if s is None else s.subset(thin(s.points, spacing))
                         for s in self.fine]
        self.spacing = float(spacing)
        self.friction = float(friction)
        self.tolerance = float(tolerance)
        self.relative_tolerance = float(relative_tolerance)
        self.ambiguity_radius = float(ambiguity_radius)
        self.min_torque = float(min_torque)
        pm = self.model.pin_model
        self._joint_ids = [pm.getJointId(name) for name in self.model.joint_names]
        self._mono = [None if s is None else monomials(s.points) for s in self.surfaces]
        self._cells = [None if s is None else CellIndex(s.points, 1.5 * self.spacing)
                       for s in self.fine]

    def _evaluate(self, surface: BodySurface, J: np.ndarray, tau: np.ndarray, tau2: float,
                  mono: Optional[np.ndarray] = None) -> tuple:
        """Return (F, residual^2) at the points of a surface, in the joint's frame.

        Args:
            surface: The body's samples (joint frame).
            J: The joint's 6 x n Jacobian in its own frame (Pinocchio's LOCAL); only the
                columns up to the body's joint j are nonzero.
            mono: :func:`monomials` of the points, if precomputed.
        """
        j = surface.joint
        v, w = J[:3, :j + 1], J[3:, :j + 1]
        if mono is None:
            mono = monomials(surface.points)
        N = mono @ normal_coefficients(v, w)
        b = (v @ tau[:j + 1]) + _cross(w @ tau[:j + 1], surface.points)
        return cone_fit(N, b, tau2, -surface.normals, self.friction)

    def localize(self, q, tau_hat, isolated: Optional[int] = None) -> ContactEstimate:
        """Localize the contact that explains ``tau_hat`` at ``q``.

        Args:
            q: Joint positions, shape (n,) [rad].
            tau_hat: Estimated external joint torque tau_d_hat, shape (n,) [N·m].
            isolated: 0-based isolated joint (the detector's ``isolated_link``); None: every
                body is a candidate.

        Returns:
            The :class:`ContactEstimate`.

        Raises:
            MessageError: On a wrong-length or non-finite ``q`` or ``tau_hat``, or an
                isolated joint out of range.
        """
        n = self.model.n
        q, tau = _vector('q', q, n), _vector('tau_hat', tau_hat, n)
        tau_norm = float(np.linalg.norm(tau))
        if tau_norm <= self.min_torque:
            return ContactEstimate('none', torque_norm=tau_norm)
        if isolated is None:
            isolated = 0
        if isinstance(isolated, bool) or not 0 <= int(isolated) < n:
            raise MessageError(f'localization: isolated joint {isolated!r} is not in [0, {n})')
        candidates = [j for j in range(int(isolated), n) if self.surfaces[j] is not None]
        if not candidates:
            return ContactEstimate('none', torque_norm=tau_norm)
        pm, pd = self.model.pin_model, self.model.pin_data
        pin.computeJointJacobians(pm, pd, q)
        tau2 = tau_norm ** 2
        found = []
        for j in candidates:
            jid = self._joint_ids[j]
            J = pin.getJointJacobian(pm, pd, jid, pin.ReferenceFrame.LOCAL)
            F, r2 = self._evaluate(self.surfaces[j], J, tau, tau2, self._mono[j])
            found.append((j, J, pd.oMi[jid], r2))
        margin = self.tolerance + self.relative_tolerance * tau_norm
        # step 3: on every candidate body, the fine samples around its best sample (the
        # coarse grid's own error, up to |F| times half its spacing, would decide otherwise)
        refined = []
        for jb, Jb, _, r2b in found:
            near = self._cells[jb].within(self.surfaces[jb].points[int(np.argmin(r2b))],
                                          1.5 * self.spacing)
            sub = self.fine[jb].subset(near)
            F_f, r2_f = self._evaluate(sub, Jb, tau, tau2)
            kf = int(np.argmin(r2_f))
            refined.append((float(r2_f[kf]), sub, kf, F_f[kf]))
        best = min(range(len(found)), key=lambda i: refined[i][0])
        j, J, M, _ = found[best]
        r2_best, sub, kf, F_best = refined[best]
        residual = float(np.sqrt(r2_best))
        R, o = M.rotation, M.translation
        point, normal, force = M.act(sub.points[kf]), R @ sub.normals[kf], R @ F_best
        link = sub.links[int(sub.link_index[kf])]
        # step 4: the points that explain the torque as well, on every candidate body: its
        # samples within the limit and its refined best point
        limit = residual ** 2 + margin ** 2
        spread = 0.0
        links: List[str] = []
        for (jb, _, Mb, r2b), (r2_fb, sub_b, kb, _) in zip(found, refined):
            close = r2b <= limit
            sb = self.surfaces[jb]
            names = [sb.links[i] for i in np.unique(sb.link_index[close])]
            pts = sb.points[close]
            if r2_fb <= limit:
                names.append(sub_b.links[int(sub_b.link_index[kb])])
                pts = np.vstack([pts, sub_b.points[kb]])
            links += [name for name in dict.fromkeys(names) if name not in links]
            if len(pts):
                world = pts @ Mb.rotation.T + Mb.translation
                spread = max(spread, float(np.linalg.norm(world - point, axis=1).max()))
        J = pin.getJointJacobian(pm, pd, self._joint_ids[j],
                                 pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        sv = np.linalg.svd(J, compute_uv=False)
        rank = int(np.sum(sv > RANK_TOL * max(float(sv[0]), 1e-300)))
        line_point = line_dir = None
        if rank == 6:
            w = np.linalg.lstsq(J.T, tau, rcond=None)[0]
            f_line, m_line = w[:3], w[3:]
            f2 = float(f_line @ f_line)
            if f2 > 0:
                line_point = o + np.cross(f_line, m_line) / f2
                line_dir = f_line / np.sqrt(f2)
        est = ContactEstimate('point', link, j, point, normal, force, residual, tau_norm,
                              spread, rank, line_point, line_dir, candidates,
                              sub.points[kf].copy(), sub.normals[kf].copy(), links)
        if spread <= self.ambiguity_radius:
            return est
        if line_dir is not None:
            est.kind, est.point, est.normal = 'line', None, None
            return est
        est.kind, est.point, est.normal, est.force = 'link', None, None, None
        return est

    def body_points(self, q, joint: int, spacing: float = 0.02) -> Optional[np.ndarray]:
        """Return the surface samples of the body of ``joint``, thinned to ``spacing`` [m],
        in the base frame at ``q`` [m] (None without geometry): to draw the link."""
        surface = self.surfaces[joint]
        if surface is None:
            return None
        pm, pd = self.model.pin_model, self.model.pin_data
        pin.forwardKinematics(pm, pd, _vector('q', q, self.model.n))
        M = pd.oMi[self._joint_ids[joint]]
        return surface.points[thin(surface.points, spacing)] @ M.rotation.T + M.translation

    def force_at(self, q, tau_hat, joint: int, local_point, local_normal) -> tuple:
        """Return (F [N], residual [N·m]) of the best force in the cone at a given point of
        the body of ``joint`` (its frame's coordinates): the force of a contact whose point is
        known, e.g. located once and followed over the contact's samples.

        Raises:
            MessageError: On a wrong-length or non-finite ``q`` or ``tau_hat``.
        """
        n = self.model.n
        q, tau = _vector('q', q, n), _vector('tau_hat', tau_hat, n)
        pm, pd = self.model.pin_model, self.model.pin_data
        jid = self._joint_ids[joint]
        pin.computeJointJacobians(pm, pd, q)
        J = pin.getJointJacobian(pm, pd, jid, pin.ReferenceFrame.LOCAL)
        surface = BodySurface(joint, [''], np.reshape(local_point, (1, 3)),
                              np.reshape(local_normal, (1, 3)), np.zeros(1, dtype=int), 0.0)
        F, r2 = self._evaluate(surface, J, tau, float(tau @ tau))
        return pd.oMi[jid].rotation @ F[0], float(np.sqrt(r2[0]))


def contact_events(localizer: ContactLocalizer, stamp_ns: np.ndarray, q: np.ndarray,
                   tau_hat: np.ndarray, used: np.ndarray, detector,
                   rate_hz: float) -> List[dict]:
    """Localize a recorded stream's contacts as ``fto_observer`` does and summarize each.

    The detector is run again over the used states' estimates (for the isolated joints);
    while its contact level is active a state is localized when its stamp is at least 0.9 /
    ``rate_hz`` after the last localized one (the node's rule, restarted at each contact).

    Args:
        stamp_ns: Stamps [ns], (N,). q: Positions [rad], (N, n). tau_hat: Estimates [N·m],
            (N, n). used: Whether each state was used, (N,).
        detector: A fresh :class:`~.collision.CollisionDetector` of the observer's thresholds.
        rate_hz: ``localization.rate_hz`` [Hz].

    Returns:
        Per contact (a run of states at the contact level): ``start_s``, ``end_s``,
        ``localizations``, ``kind`` / ``link`` / ``point`` [m] / ``force`` [N] /
        ``peak_force`` [N] / ``at_s`` of the localization with the largest force (else the
        first one's kind and link), and ``links``: every link that explained a localization
        (:attr:`ContactEstimate.links`) with its count.
    """
    period = int(0.9e9 / rate_hz)
    events: List[dict] = []
    current: Optional[dict] = None
    next_ns = -1
    for k in np.flatnonzero(used):
        ns = int(stamp_ns[k])
        state = detector.update(ns / 1e9, tau_hat[k])
        if not state.contact:
            if current is not None:
                events.append(current)
                current, next_ns = None, -1
            continue
        if current is None:
            current = {'start_s': ns / 1e9, 'end_s': ns / 1e9, 'localizations': 0,
                       'kind': 'none', 'link': '', 'point': None, 'force': None,
                       'peak_force': 0.0, 'at_s': None, 'links': {}}
        current['end_s'] = ns / 1e9
        if ns < next_ns:
            continue
        next_ns = ns + period
        est = localizer.localize(q[k], tau_hat[k], state.contact_joints[-1])
        current['localizations'] += 1
        for link in est.links or [est.link]:
            current['links'][link] = current['links'].get(link, 0) + 1
        magnitude = float(np.linalg.norm(est.force)) if est.force is not None else 0.0
        if magnitude > current['peak_force'] or (current['at_s'] is None and
                                                 current['peak_force'] == 0.0):
            current.update(kind=est.kind, link=est.link, peak_force=magnitude, at_s=ns / 1e9,
                           point=None if est.point is None else est.point.tolist(),
                           force=None if est.force is None else est.force.tolist())
    if current is not None:
        events.append(current)
    return events


def localizer_from_params(values: dict, model: RobotModel) -> Optional[ContactLocalizer]:
    """Build the localizer of ``fto_observer``'s ``localization.*`` parameters (None when
    ``localization.enabled`` is false).

    Raises:
        ParameterError: On an invalid value.
        ModelError: When the collision geometry cannot be read.
    """
    if not values.get('localization.enabled', True):
        return None
    return ContactLocalizer(model, spacing=values['localization.spacing'],
                            friction=values['localization.friction'],
                            tolerance=values['localization.tolerance'],
                            relative_tolerance=values['localization.relative_tolerance'],
                            ambiguity_radius=values['localization.ambiguity_radius'])


def _vector(name: str, value, n: int) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``n`` or raise MessageError."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise MessageError(f'localization: {name} {value!r} is not numeric') from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise MessageError(f'localization: {name} must be {n} finite numbers, got '
                           f'{arr.tolist()}')
    return arr
