"""The identification pipeline: :func:`identify` (stages 1-7 of the package docstring).

Inputs are arrays (t, q, q_dot, tau) of a contact-free recording; the result
(:class:`Identification`) holds the identified model, its URDF and the before/after residuals.
"""

import math
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ...errors import IdentificationError, ParameterError
from ..estimation.stream import DEFAULT_MAX_GAP
from ..dynamics.friction import Friction, FRICTION_MODELS
from ..dynamics.inertia import log_cholesky_to_parameters, parameters_to_log_cholesky
from ..dynamics.model import RobotModel
from ..dynamics.regressor import (condition_number, joint_torque_regressor, model_parameters,
                                  parameter_names, set_model_parameters)
from ..dynamics.payload import Payload
from ..dynamics.urdf_io import body_inertias, urdf_with_inertials
from .excitation import structural_base
from .friction_search import (choose_friction, FrictionData, FrictionFit, LINEAR_COEFFICIENTS,
                              lower_bounds, Projection, robot_friction)
from .least_squares import (block_columns, excitation_names, NormalEquations, solve_upper,
                            stride_of)
from .physical_fit import physical_fit, PHYSICAL_MAX_NFEV, regularization_matrix
from .samples import check_arrays, prepare, Prepared


@dataclass
class Identification:
    """Result of :func:`identify`.

    Attributes:
        model: The identified model (own Pinocchio model; its friction identified; its
            ``urdf_xml`` the written URDF).
        urdf_xml: The URDF text with the identified inertials (:mod:`..dynamics.urdf_io`).
        theta: Identified dynamic parameters (10 n,) (:mod:`..dynamics.regressor` order).
        theta_nominal: The nominal model's parameters (10 n,).
        base_names: Names of the base parameters.
        base_theta: Identified base parameters.
        rank: Number of base parameters (structural, from random states).
        condition: Condition number of the column-scaled base regressor of the fit rows.
        condition_with_friction: The same with the friction columns.
        friction_model: The model the identified Friction uses (one for all joints).
        friction_per_joint: Per joint, the best model by BIC among the candidates.
        friction_fits: Per joint, every candidate's :class:`FrictionFit`.
        rms_fit: Inverse-dynamics residual RMS per joint on the fit rows [N·m].
        rms_holdout: The same on the holdout rows [N·m] (NaN without holdout).
        rms_fit_nominal: The nominal model's residual RMS on the fit rows [N·m].
        rms_holdout_nominal: The nominal model's on the holdout rows [N·m].
        rms_fit_unconstrained: Residual RMS of the unconstrained (not physically consistent)
            least squares on the fit rows [N·m].
        sigma: Per-joint weights used (1 / sigma) [N·m].
        t_split: Time where the holdout part starts [s].
        fit: The prepared fit rows.
        holdout: The prepared holdout rows (None without holdout).
        warnings: Notes on the fit (projection, regularization, friction choice, samples).
        seconds: Wall time per stage [s].
    """

    model: RobotModel
    urdf_xml: str
    theta: np.ndarray
    theta_nominal: np.ndarray
    base_names: List[str]
    base_theta: np.ndarray
    rank: int
    condition: float
    condition_with_friction: float
    friction_model: str
    friction_per_joint: List[str]
    friction_fits: List[Dict[str, FrictionFit]]
    rms_fit: np.ndarray
    rms_holdout: np.ndarray
    rms_fit_nominal: np.ndarray
    rms_holdout_nominal: np.ndarray
    rms_fit_unconstrained: np.ndarray
    sigma: np.ndarray
    t_split: float
    fit: Prepared = field(repr=False)
    holdout: Optional[Prepared] = field(repr=False, default=None)
    warnings: List[str] = field(default_factory=list)
    seconds: Dict[str, float] = field(default_factory=dict)

    def summary(self) -> str:
        """Return a human-readable report (several lines)."""
        names = self.model.joint_names
        lines = [f'base parameters: {self.rank}, condition number {self.condition:.4g} '
                 f'(with friction {self.condition_with_friction:.4g})',
                 f'friction model: {self.friction_model} (per joint best: '
                 + ', '.join(f'{j} {m}' for j, m in zip(names, self.friction_per_joint)) + ')',
                 'inverse-dynamics residual RMS [N·m]   nominal fit / holdout   identified '
                 'fit / holdout']
        for i, j in enumerate(names):
            lines.append(f'  {j:24s} {self.rms_fit_nominal[i]:10.4g} '
                         f'{self.rms_holdout_nominal[i]:10.4g}   {self.rms_fit[i]:10.4g} '
                         f'{self.rms_holdout[i]:10.4g}')
        lines += [f'warning: {w}' for w in self.warnings]
        return '\n'.join(lines)


def _structural_base(model: RobotModel):
    """Return the structural base parameters of the model (random states)."""
    return structural_base(model, samples=max(30 * model.n + 60, 100), seed=12345)[0]


def identify(model: RobotModel, t, q, v, tau, *, holdout: float = 0.3,
             friction_models: Sequence[str] = FRICTION_MODELS, cutoff: float = 20.0,
             max_gap: float = DEFAULT_MAX_GAP, stamps: str = 'auto',
             torque_lag: Optional[float] = None, min_duration: float = 5.0,
             max_condition: float = 1e4, regularization: float = 1.0,
             iterations: int = 2, max_projection: float = 1.5,
             urdf_xml: Optional[str] = None) -> Identification:
    """Identify the inertial parameters and the friction of ``model`` from a recording.

    See the package docstring for the pipeline.

    Args:
        model: The nominal model (its URDF inertias are the start and the regularization's
            reference; its friction is the nominal one for the "before" figures).
        t: Sample stamps [s], (N,).
        q: Joint positions [rad], (N, n).
        v: Measured joint velocities [rad/s], (N, n).
        tau: Joint torques [N·m], (N, n) (zero-order hold over the interval before each).
        holdout: Fraction of the recording's duration kept out of the fit, at its end,
            in [0, 0.9].
        friction_models: Candidate friction models (:data:`..dynamics.friction.FRICTION_MODELS`).
        cutoff: Filter cut-off fc [Hz].
        max_gap: Longest gap bridged [s].
        stamps: ``'auto'``, ``'grid'`` or ``'exact'`` (:func:`prepare`).
        torque_lag: Delay of the torque samples [s] (default half a period).
        min_duration: Shortest fit part accepted [s].
        max_condition: Largest accepted condition number of the column-scaled base regressor
            with the friction columns.
        regularization: gamma, the weight of the pull toward the URDF values (package
            docstring, 7), > 0.
        iterations: Alternations of the friction and the rigid-body fits, >= 1.
        max_projection: Largest accepted ratio of the physically consistent fit's weighted
            residual RMS to the unconstrained one (beyond: no feasible fit).
        urdf_xml: The nominal URDF text (default ``model.urdf_xml``).

    Returns:
        The :class:`Identification`.

    Raises:
        ParameterError: On malformed arrays or options.
        IdentificationError: If the recording is too short, does not excite the parameters,
            or admits no physically consistent fit (one-line reason).
    """
    clock = time.perf_counter()
    seconds: Dict[str, float] = {}
    t, q, v, tau = check_arrays(t, q, v, tau)
    n = model.n
    if q.shape[1] != n:
        raise ParameterError('q', q.shape, f'{n} columns (the model\'s joints)')
    models = _check_options(holdout, friction_models, max_condition, max_projection,
                            min_duration, regularization, iterations)
    urdf_xml = model.urdf_xml if urdf_xml is None else urdf_xml

    # 1-3: split and prepare.
    options = dict(cutoff=cutoff, max_gap=max_gap, stamps=stamps, torque_lag=torque_lag)
    t_split, fit, hold = _split(t, q, v, tau, holdout, options)
    seconds['prepare'] = time.perf_counter() - clock

    # 4: excitation.
    clock = time.perf_counter()
    ex = _excitation(model, fit, min_duration, max_condition)
    seconds['regressor'] = time.perf_counter() - clock

    # 5-6: alternate friction and weighted least squares (unconstrained).
    clock = time.perf_counter()
    normal = NormalEquations(ex.W_fit, fit.tau)
    n_eff = max(fit.rows * min(1.0, 2.0 * fit.cutoff * fit.period * stride_of(fit)), 10.0)
    blocks = ex.blocks
    sigma = normal.joint_rms(blocks, normal.solve(blocks, np.ones(n)))
    fits = None
    for _ in range(int(iterations)):
        projection = Projection(normal, sigma, blocks)
        robot_model, choices, fits = choose_friction(projection, ex.datas, models, n_eff, fits)
        blocks = list(projection.blocks)
        sigma = normal.joint_rms(blocks, normal.solve(blocks, sigma))
    seconds['friction'] = time.perf_counter() - clock

    # 7: physically consistent fit.
    clock = time.perf_counter()
    theta0 = model_parameters(model)
    theta, c, free, slow = _physical(normal, blocks, sigma, choices, ex.base, theta0,
                                     regularization, n)
    seconds['physical'] = time.perf_counter() - clock

    clock = time.perf_counter()
    x_ols = normal.solve(blocks, sigma, free)
    warnings = _fit_warnings(normal, blocks, sigma, np.concatenate([c, ex.base.base(theta)]),
                             x_ols, max_projection, slow, free, model.joint_names, choices)

    # The identified model and its URDF.
    col = 0
    for choice in choices:
        k = len(choice.fit.linear)
        choice.fit.linear = c[col:col + k].copy()
        col += k
    friction = robot_friction(choices, robot_model)
    identified = set_model_parameters(model, theta)
    identified.friction = friction
    # A declared payload (payload.*, a tool) stays a parameter: the URDF gets the bodies
    # without it, and the URDF with the same payload.* is the identified model again.
    bare = identified
    if not identified.payload.is_zero:
        bare = identified.copy()
        bare.set_payload(Payload.zero())
    text = urdf_with_inertials(urdf_xml, bare, body_inertias(bare))
    identified.urdf_xml = text

    # Figures: inverse-dynamics residuals of the nominal and the identified model.
    base = ex.base

    def id_rms(prep: Optional[Prepared], W: Optional[np.ndarray], th: np.ndarray,
               fr: Friction) -> np.ndarray:
        if prep is None or prep.rows == 0:
            return np.full(n, np.nan)
        pred = (W @ base.base(th)).reshape(prep.rows, n) + prep.filtered(fr.torque)
        return np.sqrt(np.mean((prep.tau - pred) ** 2, axis=0))

    W_hold = (base.regressor(joint_torque_regressor(model, hold.q, hold.v, hold.a))
              if hold is not None and hold.rows else None)
    result = Identification(
        model=identified, urdf_xml=text, theta=theta, theta_nominal=theta0,
        base_names=ex.base_names, base_theta=base.base(theta), rank=base.rank,
        condition=ex.condition, condition_with_friction=ex.cond_all,
        friction_model=robot_model,
        friction_per_joint=[min(f.values(), key=lambda ff: ff.bic).model for f in fits],
        friction_fits=fits, rms_fit=id_rms(fit, ex.W_fit, theta, friction),
        rms_holdout=id_rms(hold, W_hold, theta, friction),
        rms_fit_nominal=id_rms(fit, ex.W_fit, theta0, model.friction),
        rms_holdout_nominal=id_rms(hold, W_hold, theta0, model.friction),
        rms_fit_unconstrained=normal.joint_rms(blocks, x_ols), sigma=sigma, t_split=t_split,
        fit=fit, holdout=hold, warnings=warnings, seconds=seconds)
    unseen = 10 * n - base.rank
    warnings.append(f'{unseen} of the {10 * n} inertial parameter directions do not act on '
                    'the joint torques; they stay at the URDF values (regularization)')
    warnings += friction_notes(model.joint_names, result.friction_per_joint,
                               [choice.fit.model for choice in choices], robot_model)
    warnings += _sample_notes(fit, hold, stamps)
    seconds['report'] = time.perf_counter() - clock
    return result


def _check_options(holdout: float, friction_models: Sequence[str], max_condition: float,
                   max_projection: float, min_duration: float, regularization: float,
                   iterations: int) -> List[str]:
    """Validate :func:`identify`'s options; return the candidate friction models."""
    if not (math.isfinite(holdout) and 0 <= holdout <= 0.9):
        raise ParameterError('holdout', holdout, 'a fraction in [0, 0.9]')
    models = list(friction_models)
    if not models or any(m not in FRICTION_MODELS for m in models) or \
            len(set(models)) != len(models):
        raise ParameterError('friction_models', friction_models,
                             f'distinct names among {list(FRICTION_MODELS)}')
    for name, value, low in (('max_condition', max_condition, 1.0),
                             ('max_projection', max_projection, 1.0),
                             ('min_duration', min_duration, 0.0)):
        if not (math.isfinite(value) and value >= low):
            raise ParameterError(name, value, f'a number >= {low:g}')
    if not (math.isfinite(regularization) and regularization > 0):
        raise ParameterError('regularization', regularization, 'a weight > 0')
    if isinstance(iterations, bool) or int(iterations) != iterations or iterations < 1:
        raise ParameterError('iterations', iterations, 'an integer >= 1')
    return models


def _split(t: np.ndarray, q: np.ndarray, v: np.ndarray, tau: np.ndarray, holdout: float,
           options: dict) -> Tuple[float, Prepared, Optional[Prepared]]:
    """Stages 1-3: return (t_split [s], the prepared fit part, the prepared holdout part)."""
    t_split = float(t[0] + (1.0 - holdout) * (t[-1] - t[0]))
    fit_mask = t < t_split if holdout > 0 else np.ones(t.size, dtype=bool)
    if np.count_nonzero(fit_mask) < 4:
        raise IdentificationError(f'recording too short: {t.size} samples over '
                                  f'{t[-1] - t[0]:.3g} s')
    fit = prepare(t[fit_mask], q[fit_mask], v[fit_mask], tau[fit_mask], **options)
    hold = None
    if holdout > 0 and np.count_nonzero(~fit_mask) >= 4:
        hold = prepare(t[~fit_mask], q[~fit_mask], v[~fit_mask], tau[~fit_mask], **options)
    return t_split, fit, hold


@dataclass
class _Excitation:
    """What stage 4 finds: the base parameters, the fit rows' regressor, the friction data."""

    base: object
    base_names: List[str]
    W_fit: np.ndarray
    datas: List[FrictionData]
    blocks: List[np.ndarray]
    condition: float
    cond_all: float


def _excitation(model: RobotModel, fit: Prepared, min_duration: float,
                max_condition: float) -> _Excitation:
    """Stage 4: refuse a recording too short or not exciting; return the fit's regressor."""
    n = model.n
    base = _structural_base(model)
    base_names = base.names(parameter_names(model))
    friction_names = [f'{j}.{c}' for j in model.joint_names
                      for c in LINEAR_COEFFICIENTS['coulomb_viscous']]
    p_friction = 3 * n
    needed = 5 * (base.rank + p_friction)
    if fit.rows * n < needed or fit.duration < min_duration:
        raise IdentificationError(
            f'recording too short: the fit part has {fit.duration:.3g} s of usable samples '
            f'({fit.rows} rows after filtering and decimation); need {min_duration:g} s and '
            f'{int(math.ceil(needed / n))} rows for {base.rank} base and {p_friction} '
            'friction parameters')
    W_fit = base.regressor(joint_torque_regressor(model, fit.q, fit.v, fit.a))
    datas = [FrictionData(fit, i) for i in range(n)]
    blocks = [d.columns('coulomb_viscous', (0.01,)) for d in datas]
    A0 = np.hstack([W_fit, block_columns(blocks, fit.rows, n)])
    cond_all, weak = excitation_names(A0, base_names + friction_names, max_condition)
    del A0
    if not cond_all <= max_condition:
        what = 'does not excite' if not math.isfinite(cond_all) else 'excites too weakly'
        shown = [w.split(' ')[0] + (' (regrouped)' if ' ' in w else '') for w in weak[:8]]
        raise IdentificationError(
            f'the recording {what} the parameters (condition number {cond_all:.3g} > '
            f'{max_condition:g}); least excited: {", ".join(shown)}'
            + (f' and {len(weak) - len(shown)} more' if len(weak) > len(shown) else ''))
    return _Excitation(base, base_names, W_fit, datas, blocks, condition_number(W_fit),
                       cond_all)


def _physical(normal: NormalEquations, blocks: List[np.ndarray], sigma: np.ndarray,
              choices: list, base, theta0: np.ndarray, regularization: float,
              n: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Stage 7 with an active set on the friction bounds; return (theta, c, free, slow).

    The bounded coefficients are >= 0: one that would go negative is held at 0 (``free``
    False), its column dropped, and the fit repeated. ``slow``: the last fit stopped at its
    evaluation limit still improving.
    """
    T = np.zeros((base.rank, 10 * n))
    T[np.arange(base.rank), base.independent] = 1.0
    T[:, base.dependent] = base.K
    psi = parameters_to_log_cholesky(theta0.reshape(n, 10)).ravel()
    G = regularization_matrix(theta0, T, regularization)
    bounded = np.isfinite(np.concatenate([lower_bounds(c.fit.model) for c in choices]))
    free = np.ones(bounded.size, dtype=bool)
    slow = False
    for _ in range(bounded.size + 1):
        R11, R12, R22, z1, z2, rest = normal.factor(blocks, sigma, free)
        psi, status, message = physical_fit(R22 @ T, z2, psi, theta0, G, regularization, n)
        if status < 0:
            raise IdentificationError(f'no physically consistent fit: {message}')
        slow = status == 0
        theta = log_cholesky_to_parameters(psi.reshape(n, 10))[0].ravel()
        c = np.zeros(free.size)
        c[free] = solve_upper(R11, z1 - R12 @ (T @ theta))
        negative = bounded & free & (c < 0)
        if not negative.any():
            break
        free &= ~negative
    c[~free] = 0.0
    return theta, c, free, slow


def _fit_warnings(normal: NormalEquations, blocks: List[np.ndarray], sigma: np.ndarray,
                  x_phys: np.ndarray, x_ols: np.ndarray, max_projection: float, slow: bool,
                  free: np.ndarray, joints: Sequence[str], choices: list) -> List[str]:
    """Refuse a physical fit far from the unconstrained one; return the notes on the fit."""
    data_rss = normal.weighted_rss(blocks, sigma, x_phys)
    ols_rss = normal.weighted_rss(blocks, sigma, x_ols)
    ratio = math.sqrt(data_rss / max(ols_rss, 1e-300))
    warnings: List[str] = []
    if ratio > max_projection:
        raise IdentificationError(
            f'no physically consistent fit: its weighted residual is {ratio:.3g} x that of '
            'the unconstrained least squares (contact in the recording, or a wrong model '
            'structure?)')
    if ratio > 1.01:
        warnings.append(f'the physically consistent fit has a weighted residual RMS '
                        f'{100 * (ratio - 1):.3g} % above the unconstrained least squares: '
                        'the data pull some base parameters outside the physical set '
                        '(projected)')
    if slow:
        warnings.append(f'the physically consistent fit stopped at its evaluation limit '
                        f'({PHYSICAL_MAX_NFEV}) still improving: an optimum near the boundary of '
                        'the physical set (a nearly degenerate body), approached slowly. The '
                        'model written is physically consistent: use it if its holdout '
                        'residual above beats the nominal one; else record a longer or richer '
                        'excitation (excite --period, --harmonics) and identify again')
    if not free.all():
        names = [f'{j}.{k}' for j, ch in zip(joints, choices)
                 for k in LINEAR_COEFFICIENTS[ch.fit.model]]
        warnings.append('friction coefficients held at their bound 0: '
                        + ', '.join(nm for nm, f in zip(names, free) if not f))
    return warnings


def _sample_notes(fit: Prepared, hold: Optional[Prepared], stamps: str) -> List[str]:
    """Return the notes on how the stamps were read and what gaps the parts had."""
    notes = []
    if fit.stamp_mode == 'exact' and stamps == 'auto':
        notes.append('the stamps are not a regular clock\'s ticks (one is h/2 or more off '
                     'the fitted grid): read as the exact sample times')
    elif fit.stamp_mode == 'grid' and fit.stamp_error > 0.01 * fit.period:
        notes.append(f'the stamps jitter by {fit.stamp_error * 1e3:.3g} ms RMS around a '
                     f'regular {fit.period * 1e3:.6g} ms clock: read as its ticks')
    for prep, label in ((fit, 'fit'), (hold, 'holdout')):
        if prep is not None and (prep.gaps or prep.splits or prep.discarded):
            notes.append(f'{label} part: {prep.gaps} gaps bridged ({prep.missing} grid '
                         f'points filled), {prep.splits} longer gaps split it, '
                         f'{prep.discarded} samples in too short segments unused')
    return notes


def friction_notes(joints: Sequence[str], best: Sequence[str], fitted: Sequence[str],
                   robot_model: str) -> List[str]:
    """Return the notes on joints whose best friction model is not the one written.

    The params file has one friction model for every joint (``robot_model``). A joint's own fit
    (``fitted``) is written in that model's form: a Coulomb-viscous fit in a sigmoid model as
    phi1 = 2 F_c, phi2 = 2 / epsilon, phi3 = 0 (the same curve, Gaz et al. 2019's sigmoid
    reducing to F_c tanh(q_dot / epsilon) + F_v q_dot). ``best`` is each joint's best model by
    BIC on its own.
    """
    notes = []
    for joint, own, used in zip(joints, best, fitted):
        if own == robot_model:
            continue
        form = ('' if used == robot_model else
                f'; its {used} fit is written in {robot_model} form (the same curve)')
        notes.append(f'{joint}: {own} fits this joint best on its own, but the params file '
                     f'has one friction model for every joint: {robot_model}{form}')
    return notes
