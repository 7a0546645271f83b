"""The ``contact_links`` study: contacts on every link, localized from the observer's estimate.

For each link from the third to the last, several points of its collision surface (seeded,
exposed: at least ``clearance`` from every other body's surface at the pose), each at two
speeds: the arm runs the chosen point along its outward normal n into a spring-damper plane
facing it (``contact.*`` of the simulator, the point fixed in the link with
``contact.offset``), on the scenario's plant (a realistic one: model error, noise, jitter,
drops). The motion: with J_c the point's linear Jacobian at the pose q_0 and
dq = J_c^+ n (the least joint motion that moves the point along n at unit speed),

    q_ref(t) = q_0 + a dq (sin(omega t) - s_c),     q(0) = q_0 - a s_c dq,  q_dot(0) = a omega dq

so the point reaches the plane (through its position at q_0) at sin(omega t_c) = s_c with the
speed a omega cos(omega t_c) and the reference goes a (1 - s_c) [m] beyond it.

At the sample of the largest true force the observer's estimate tau_d_hat is localized
(:class:`~..estimation.localization.ContactLocalizer`, candidates from the isolated joint: the
highest one above its contact threshold) and compared with the truth; the contact is
*observable* when the localizer, given the exact torque J_c(p)^T F of the true contact and
every body as a candidate, determines a point with its margins doubled
(:data:`OBSERVABILITY_MARGIN`: the pose, not the estimate, decides it, with room for the
estimate's error). Every body, not the true one and those beyond it: the estimate's candidates
start at the isolated joint, which can be below the true one (a normal force on a cylinder
around its own joint's axis leaves that joint's torque at zero, and a point of the body before
explains it as well). A right link is a point on the true link, or the true link named
alone; a wrong link is an estimate whose ``links`` do not include the true one; else the
estimate is ambiguous (it lists the true link among others).

Pure numpy + Pinocchio: no rclpy.
"""

import copy
import math
from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np
import pinocchio as pin

from ..dynamics.geometry import BodySurface, body_surfaces
from ..dynamics.model import RobotModel
from ..estimation.localization import ContactEstimate, ContactLocalizer


#: Spacing of the sampling the contact points are drawn from [m] (off the localizer's grids
#: of 10 and 2.5 mm, so a true point is not one of its samples).
CASE_SPACING = 0.0037


#: Largest |J_c^+ n| of a contact point, per joint [rad/m] (2 rad for the study's 0.1 m
#: travel): a point the joints can hardly move along its normal (J_c nearly singular there:
#: 400 rad/m at a point of the Almega's link_3, whose run diverged) is not a case.
MAX_MOTION = 20.0
#: A reported point farther than this from the true one is a wrong point [m].
WRONG_POINT = 0.05
#: The truth's determination test uses the localizer's margins times this: a contact is
#: observable when the exact torque determines its point with that much to spare.
OBSERVABILITY_MARGIN = 2.0


@dataclass
class ContactCase:
    """One contact of the study.

    Attributes:
        joint: 0-based joint whose body is hit.
        link: The URDF link of the point.
        point: The point in the joint's frame [m], (3,).
        normal: Its outward normal in that frame, (3,).
        omega: The reference's frequency [rad/s].
    """

    joint: int
    link: str
    point: np.ndarray
    normal: np.ndarray
    omega: float


@dataclass
class CaseResult:
    """The localization of one contact at its peak force.

    Attributes:
        case: The contact.
        observable: The pose determines the point (module docstring).
        detected: A joint exceeded its contact threshold at the peak.
        estimate: The localization of the observer's estimate (None if not detected).
        true_point: The true contact point, base frame [m].
        true_force: The true force on the arm [N].
        speed: The point's speed when it touched the plane [m/s].
        link_right: The estimate names the true link: kind ``point`` on it (the point is
            determined: its link is, even where a neighbouring link of the same body holds
            points within the margin, all within ``ambiguity_radius``), else the true link
            alone in its ``links``.
        point_error: |p_hat - p| [m] (NaN without a point).
        force_error: (peak |F_hat| - peak |F|) / peak |F| over the contact [-] (NaN without
            a force).
    """

    case: ContactCase
    observable: bool
    detected: bool
    estimate: Optional[ContactEstimate]
    true_point: np.ndarray
    true_force: np.ndarray
    speed: float
    link_right: bool
    point_error: float
    force_error: float

    @property
    def link_wrong(self) -> bool:
        """The estimate does not name the true link among its links (a wrong link; an
        ambiguous estimate that lists it is not)."""
        est = self.estimate
        return (est is not None and est.kind != 'none' and
                self.case.link not in (est.links or [est.link]))

    @property
    def ambiguous(self) -> bool:
        """The estimate lists the true link among others, no point on it (neither right nor
        wrong)."""
        return (self.estimate is not None and self.estimate.kind != 'none' and
                not self.link_right and not self.link_wrong)


def contact_cases(localizer: ContactLocalizer, q0: np.ndarray, joints: Sequence[int],
                  points: int, omegas: Sequence[float], seed: int = 0,
                  clearance: float = 0.015, spacing: float = CASE_SPACING,
                  max_motion: float = MAX_MOTION) -> List[ContactCase]:
    """Choose ``points`` exposed surface points per body of ``joints`` (each at every omega),
    from a sampling of the surfaces at ``spacing`` [m], off the localizer's grids, that the
    joints can run along their normal (:func:`normal_motion` at most ``max_motion`` [rad/m]).

    Raises:
        ValueError: When a body has fewer such points than asked.
    """
    model = localizer.model
    pm, pd = model.pin_model, model.pin_data
    pin.computeJointJacobians(pm, pd, q0)
    surfaces = body_surfaces(model, spacing)
    world = []
    for s in surfaces:
        if s is None:
            world.append(None)
            continue
        placement = pd.oMi[pm.getJointId(model.joint_names[s.joint])]
        world.append(s.points @ placement.rotation.T + placement.translation)
    rng = np.random.default_rng(seed)
    cases = []
    for j in joints:
        s: BodySurface = surfaces[j]
        others = np.vstack([w for k, w in enumerate(world) if w is not None and k != j])
        chosen = []
        for k in rng.permutation(len(s.points)):
            if (np.min(np.linalg.norm(others - world[j][k], axis=1)) >= clearance and
                    np.abs(normal_motion(model, j, s.points[k], s.normals[k])).max()
                    <= max_motion):
                chosen.append(k)
                if len(chosen) == points:
                    break
        if len(chosen) < points:
            raise ValueError(f'body of joint {j} has {len(chosen)} exposed points that the '
                             f'joints can move along their normal, not {points}')
        for k in chosen:
            for omega in omegas:
                cases.append(ContactCase(j, s.links[int(s.link_index[k])], s.points[k].copy(),
                                         s.normals[k].copy(), float(omega)))
    return cases


def normal_motion(model: RobotModel, joint: int, point: np.ndarray,
                  normal: np.ndarray) -> np.ndarray:
    """Return dq = J_c^+ n [rad/m], the least joint motion that moves ``point`` (in the frame
    of ``joint``) along its normal n at unit speed, at the pose of the model's last
    ``computeJointJacobians`` (module docstring)."""
    pm, pd = model.pin_model, model.pin_data
    jid = pm.getJointId(model.joint_names[joint])
    placement = pd.oMi[jid]
    p = placement.act(point)
    J = pin.getJointJacobian(pm, pd, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    jc = J[:3] - pin.skew(p - placement.translation) @ J[3:]
    return np.linalg.pinv(jc) @ (placement.rotation @ normal)


def case_overrides(model: RobotModel, case: ContactCase, q0: np.ndarray,
                   travel: float = 0.1, s_contact: float = 0.94) -> tuple:
    """Return (overrides by node, contact time [s], contact speed [m/s]) of a case (module
    docstring; ``travel`` is a [m], ``s_contact`` is s_c)."""
    pm, pd = model.pin_model, model.pin_data
    pin.computeJointJacobians(pm, pd, q0)
    placement = pd.oMi[pm.getJointId(model.joint_names[case.joint])]
    p = placement.act(case.point)
    n = placement.rotation @ case.normal
    amplitude = travel * normal_motion(model, case.joint, case.point, case.normal)
    q_start = q0 - s_contact * amplitude
    frame = pm.getFrameId(case.link)
    offset = pm.frames[frame].placement.actInv(case.point)   # the frame moves with joint j
    t_c = math.asin(s_contact) / case.omega
    speed = travel * case.omega * math.cos(math.asin(s_contact))
    overrides = {
        'almega_sim': {'contact.frame': case.link, 'contact.offset': offset.tolist(),
                       'contact.position': p.tolist(), 'contact.normal': (-n).tolist(),
                       'initial_position': q_start.tolist(),
                       'initial_velocity': (amplitude * case.omega).tolist(),
                       'duration': round(math.pi / case.omega + 0.05, 3)},
        'effort_controller': {'reference.type': 'sin', 'reference.omega': case.omega,
                              'reference.amplitude': amplitude.tolist(),
                              'reference.offset': q_start.tolist()},
    }
    return overrides, t_c, speed


def isolated_joint(tau_hat: np.ndarray, threshold: np.ndarray) -> Optional[int]:
    """Return the highest joint whose |tau_d_hat| exceeds its threshold, or None."""
    above = np.flatnonzero(np.abs(tau_hat) > threshold)
    return int(above[-1]) if len(above) else None


def evaluate_case(case: ContactCase, localizer: ContactLocalizer, q: np.ndarray,
                  q_true: np.ndarray, tau_hat: np.ndarray, force: np.ndarray,
                  point: np.ndarray, threshold: np.ndarray, speed: float) -> CaseResult:
    """Localize the estimate at the peak of the true force and compare with the truth.

    The force error compares the peaks over the contact: |F| of the truth with |F_hat| at the
    located point (:meth:`~ContactLocalizer.force_at`, the point fixed) over the samples from
    the first touch to 50 samples after the last.

    Args:
        q, q_true: Measured and true positions of the run [rad], (N, n).
        tau_hat: The observer's estimate [N·m], (N, n).
        force, point: The true force [N] and point [m], (N, 3).
        threshold: The contact thresholds per joint [N·m].
        speed: The point's speed at the touch [m/s].
    """
    mag = np.linalg.norm(force, axis=1)
    k = int(np.argmax(mag))
    model = localizer.model
    pm, pd = model.pin_model, model.pin_data
    jid = pm.getJointId(model.joint_names[case.joint])
    pin.computeJointJacobians(pm, pd, q_true[k])
    o = pd.oMi[jid].translation
    J = pin.getJointJacobian(pm, pd, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    tau_true = (J[:3] - pin.skew(point[k] - o) @ J[3:]).T @ force[k]
    strict = copy.copy(localizer)
    strict.tolerance *= OBSERVABILITY_MARGIN
    strict.relative_tolerance *= OBSERVABILITY_MARGIN
    truth = strict.localize(q_true[k], tau_true)
    observable = truth.kind == 'point'
    isolated = isolated_joint(tau_hat[k], threshold)
    est = None if isolated is None else localizer.localize(q[k], tau_hat[k], isolated)
    link_right = (est is not None and est.kind != 'none' and est.link == case.link and
                  (est.kind == 'point' or set(est.links or [est.link]) == {case.link}))
    perr = (float(np.linalg.norm(est.point - point[k])) if est is not None and
            est.point is not None else float('nan'))
    ferr = float('nan')
    if est is not None and est.force is not None and mag[k] > 0:
        touching = np.flatnonzero(mag > 0)
        window = range(int(touching[0]), min(len(mag), int(touching[-1]) + 50))
        peak = max(float(np.linalg.norm(localizer.force_at(
            q[i], tau_hat[i], est.joint, est.local_point, est.local_normal)[0]))
            for i in window)
        ferr = (peak - float(mag[k])) / float(mag[k])
    return CaseResult(case, observable, isolated is not None, est, point[k], force[k], speed,
                      link_right, perr, ferr)


def summary(results: Sequence[CaseResult]) -> dict:
    """Return the study's figures (the issue's Done-when criteria).

    Keys: contacts, observable, observable_point (of those, reported as a point),
    link_right (share of the observable ones, %), point_median / point_p95 [m] (observable
    ones with a point), force_within_10 (share of the observable ones with |F| within 10 %,
    %), unobservable, unobservable_as_point (reported as a point although the pose does not
    determine it with the doubled margins), wrong_points (points, observable or not, more
    than :data:`WRONG_POINT` from the truth), wrong_links (contacts, observable or not, whose
    estimate does not list the true link), ambiguous (observable / all: the true link
    listed with others), link_right_all (share of all detected contacts, %), detected.
    """
    obs = [r for r in results if r.observable]
    pts = np.array([r.point_error for r in obs if np.isfinite(r.point_error)])
    fe = np.array([abs(r.force_error) for r in obs if np.isfinite(r.force_error)])
    unobs = [r for r in results if not r.observable]
    detected = [r for r in results if r.detected]

    def share(count: int, total: int) -> float:
        return 100.0 * count / total if total else float('nan')

    return {
        'contacts': len(results), 'observable': len(obs),
        'observable_point': sum(1 for r in obs if r.estimate is not None and
                                r.estimate.kind == 'point'),
        'link_right': share(sum(r.link_right for r in obs), len(obs)),
        'point_median': float(np.median(pts)) if len(pts) else float('nan'),
        'point_p95': float(np.percentile(pts, 95)) if len(pts) else float('nan'),
        'force_within_10': share(int(np.sum(fe <= 0.1)), len(obs)),
        'unobservable': len(unobs),
        'unobservable_as_point': sum(1 for r in unobs if r.estimate is not None and
                                     r.estimate.kind == 'point'),
        'wrong_points': sum(1 for r in results if r.point_error > WRONG_POINT),
        'wrong_links': sum(1 for r in results if r.link_wrong),
        'ambiguous_observable': sum(1 for r in obs if r.ambiguous),
        'ambiguous': sum(1 for r in results if r.ambiguous),
        'link_right_all': share(sum(r.link_right for r in detected), len(detected)),
        'detected': len(detected),
    }
