"""Stage 6 of the identification: the friction search (columns, variable projection, BIC).

The package docstring has the method: per joint and per model of
:data:`..dynamics.friction.FRICTION_MODELS`, the nonlinear parameters (eps; eps and v_s; phi2
and phi3) are searched (:func:`_search`: a log-spaced grid, then a bounded scalar search or
Nelder-Mead) for the least weighted RSS of the whole linear least squares
(:class:`Projection`, variable projection: every rigid-body base parameter and friction
coefficient eliminated); models compare by BIC and :func:`choose_friction` picks the
robot-wide model (:class:`~..dynamics.friction.Friction` holds one for all joints).
:func:`friction_columns` is the regressor of one joint (velocities [rad/s], torques [N·m]).
"""

import math
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..dynamics.friction import Friction
from .least_squares import NormalEquations
from .samples import Prepared

#: Linear coefficients of each friction model, in basis-column order.
LINEAR_COEFFICIENTS = {
    'coulomb_viscous': ('coulomb', 'viscous', 'offset'),
    'stribeck': ('coulomb', 'static', 'viscous', 'offset'),
    'sigmoid': ('phi1', 'viscous', 'offset'),
}
#: Nonlinear parameters of each friction model.
NONLINEAR_PARAMETERS = {
    'coulomb_viscous': ('epsilon',),
    'stribeck': ('epsilon', 'stribeck_velocity'),
    'sigmoid': ('phi2', 'phi3'),
}
#: Search range of the smooth-sign velocity scale eps [rad/s].
EPSILON_RANGE = (1e-4, 1.0)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    """Return 1 / (1 + exp(-x)) without overflow warnings."""
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def friction_columns(model_name: str, v: np.ndarray, params: Sequence[float]) -> np.ndarray:
    """Return the friction regressor of one joint: tau_f = columns @ linear coefficients.

    Args:
        model_name: One of :data:`..dynamics.friction.FRICTION_MODELS`.
        v: Joint velocity [rad/s], (L,).
        params: The nonlinear parameters (:data:`NONLINEAR_PARAMETERS` order).

    Returns:
        (L, k) columns in the order of :data:`LINEAR_COEFFICIENTS`.
    """
    one = np.ones_like(v)
    if model_name == 'coulomb_viscous':
        return np.stack([np.tanh(v / params[0]), v, one], axis=-1)
    if model_name == 'stribeck':
        sign = np.tanh(v / params[0])
        e = np.exp(-(v / params[1]) ** 2)
        return np.stack([sign * (1.0 - e), sign * e, v, one], axis=-1)
    phi2, phi3 = params
    return np.stack([_sigmoid(phi2 * (v + phi3)) - _sigmoid(phi2 * phi3), v, one], axis=-1)


def lower_bounds(model_name: str) -> np.ndarray:
    """Return the lower bounds of a model's linear coefficients (the offset is free)."""
    return np.array([-np.inf if c == 'offset' else 0.0
                     for c in LINEAR_COEFFICIENTS[model_name]])


@dataclass
class FrictionFit:
    """One friction model fitted to one joint.

    Attributes:
        model: The friction model name.
        linear: Linear coefficients (:data:`LINEAR_COEFFICIENTS` order).
        nonlinear: Nonlinear parameters (:data:`NONLINEAR_PARAMETERS` order).
        rss: The joint's residual sum of squares over the fit rows [N²·m²].
        bic: Bayesian information criterion (package docstring, stage 6).
    """

    model: str
    linear: np.ndarray
    nonlinear: np.ndarray
    rss: float
    bic: float


def _parameter_count(model_name: str) -> int:
    """Return the number of friction parameters of a model (linear and nonlinear)."""
    return len(LINEAR_COEFFICIENTS[model_name]) + len(NONLINEAR_PARAMETERS[model_name])


def _bic(rss: float, n_eff: float, k: int) -> float:
    """Return n_eff ln(rss / n_eff) + k ln(n_eff)."""
    return n_eff * math.log(max(rss, 1e-300) / n_eff) + k * math.log(n_eff)


class FrictionData:
    """One joint's friction data: its velocity per segment, filtered fixed columns."""

    def __init__(self, prepared: Prepared, joint: int) -> None:
        self.prepared = prepared
        self.joint = joint
        # The v column does not depend on the nonlinear parameters (the constant column is
        # its own zero-phase filtered version: unit DC gain, odd padding).
        self.v = prepared.filtered(lambda v: v[:, joint])
        self.ones = np.ones(prepared.rows)

    def columns(self, model_name: str, params: Sequence[float]) -> np.ndarray:
        """Return the filtered friction columns at the rows, (M, k)."""
        j = self.joint
        if model_name == 'stribeck':
            varying = self.prepared.filtered(
                lambda v: friction_columns(model_name, v[:, j], params)[:, :2])
            return np.column_stack([varying, self.v, self.ones])
        first = self.prepared.filtered(
            lambda v: friction_columns(model_name, v[:, j], params)[:, 0])
        return np.column_stack([first, self.v, self.ones])


class Projection:
    """Variable projection: the weighted RSS of the whole linear least squares.

    For given friction blocks (one per joint), the rigid-body base parameters and every
    friction coefficient are eliminated by the weighted least squares (unconstrained), so a
    joint's nonlinear friction parameters are searched against the full model, not against a
    residual that earlier iterations biased.
    """

    def __init__(self, normal: NormalEquations, sigma: np.ndarray,
                 blocks: List[np.ndarray]) -> None:
        self.normal = normal
        self.w2 = 1.0 / sigma ** 2
        self.NWW = np.einsum('i,ipq->pq', self.w2, normal.WW)
        self.gW = self.w2 @ normal.Wy
        self.bb = float(self.w2 @ normal.yy)
        self.blocks = list(blocks)
        self.parts = [self._part(i, B) for i, B in enumerate(blocks)]

    def _part(self, i: int, B: np.ndarray):
        """Return joint i's weighted products (B^T B, B^T W_i, B^T y_i)."""
        w = self.w2[i]
        return (w * (B.T @ B), w * (B.T @ self.normal.W[:, i]),
                w * (B.T @ self.normal.tau[:, i]))

    def set(self, i: int, B: np.ndarray) -> None:
        """Make B joint i's friction block."""
        self.blocks[i] = B
        self.parts[i] = self._part(i, B)

    def solve(self, parts=None) -> Tuple[float, np.ndarray]:
        """Return (weighted RSS, x = [c; theta_b]) for the blocks' products ``parts``."""
        parts = self.parts if parts is None else parts
        widths = [p[0].shape[0] for p in parts]
        m_c, p = sum(widths), self.NWW.shape[0]
        N = np.zeros((m_c + p, m_c + p))
        g = np.zeros(m_c + p)
        col = 0
        for (BB, BW, By), k in zip(parts, widths):
            sl = slice(col, col + k)
            N[sl, sl] = BB
            N[sl, m_c:] = BW
            N[m_c:, sl] = BW.T
            g[sl] = By
            col += k
        N[m_c:, m_c:] = self.NWW
        g[m_c:] = self.gW
        d = 1.0 / np.sqrt(np.maximum(np.diag(N), 1e-300))
        Ns = N * d[:, None] * d[None, :]
        try:
            from scipy.linalg import cho_factor, cho_solve
            x = d * cho_solve(cho_factor(Ns), d * g)
        except np.linalg.LinAlgError:
            x = d * np.linalg.lstsq(Ns, d * g, rcond=1e-13)[0]
        return max(self.bb - float(g @ x), 0.0), x

    def trial(self, i: int, B: np.ndarray) -> Tuple[float, np.ndarray]:
        """Return :meth:`solve` with joint i's block replaced by B (not kept)."""
        parts = list(self.parts)
        parts[i] = self._part(i, B)
        return self.solve(parts)

    def joint_fit(self, i: int, B: np.ndarray, x: np.ndarray) -> Tuple[np.ndarray, float]:
        """Return joint i's coefficients and unweighted RSS in solution x (block B at i)."""
        widths = [b.shape[1] for b in self.blocks]
        widths[i] = B.shape[1]
        start = sum(widths[:i])
        c = x[start:start + B.shape[1]]
        theta = x[sum(widths):]
        r = self.normal.tau[:, i] - self.normal.W[:, i] @ theta - B @ c
        return c.copy(), float(r @ r)


def _search(cost: Callable[[Tuple[float, ...]], float], model_name: str,
            start: Optional[Tuple[float, ...]]) -> Tuple[float, ...]:
    """Return the nonlinear parameters of least cost: grid then Nelder-Mead, or local.

    Without ``start``: a log-spaced grid (eps or phi2 over the range of
    :data:`EPSILON_RANGE`, v_s from 0.01 to 2 rad/s, phi3 in {-0.05, 0, 0.05} rad/s), then a
    bounded scalar search (eps) or Nelder-Mead (two parameters, in log coordinates and phi3 /
    0.1 rad/s). With ``start`` (a previous iteration's): the local search only.
    """
    from scipy.optimize import minimize, minimize_scalar
    lo_eps, hi_eps = (math.log(e) for e in EPSILON_RANGE)
    if model_name == 'coulomb_viscous':
        if start is None:
            grid = [(e,) for e in np.exp(np.linspace(lo_eps, hi_eps, 9))]
            start, width = min(grid, key=cost), 0.6
        else:
            width = 0.3
        le = math.log(start[0])
        res = minimize_scalar(lambda x: cost((math.exp(x),)), method='bounded',
                              bounds=(max(lo_eps, le - width), min(hi_eps, le + width)),
                              options={'xatol': 0.02})
        return min([start, (math.exp(res.x),)], key=cost)
    if model_name == 'stribeck':
        def to_params(x):
            return (math.exp(min(max(x[0], lo_eps), hi_eps)), math.exp(x[1]))

        def to_x(params):
            return [math.log(params[0]), math.log(params[1])]
        grid = [(e, s) for e in np.exp(np.linspace(lo_eps, hi_eps, 5))
                for s in np.exp(np.linspace(math.log(0.01), math.log(2.0), 6))]
        steps = (0.5, 0.5)
    else:
        def to_params(x):
            return (math.exp(x[0]), x[1] * 0.1)

        def to_x(params):
            return [math.log(params[0]), params[1] / 0.1]
        phi2_grid = np.exp(np.linspace(0.0, math.log(2.0 / EPSILON_RANGE[0]), 8))
        grid = [(p2, p3) for p2 in phi2_grid for p3 in (-0.05, 0.0, 0.05)]
        steps = (0.5, 0.2)
    if start is None:
        start, maxfev = min(grid, key=cost), 80
    else:
        start, maxfev, steps = tuple(start), 30, (0.2, 0.1)
    x0 = to_x(start)
    simplex = [x0, [x0[0] + steps[0], x0[1]], [x0[0], x0[1] + steps[1]]]
    res = minimize(lambda x: cost(to_params(x)), x0, method='Nelder-Mead',
                   options={'maxfev': maxfev, 'xatol': 0.01, 'fatol': 1e-9,
                            'initial_simplex': simplex})
    return min([start, to_params(res.x)], key=cost)


def _fit_joint(projection: Projection, data: FrictionData, model_name: str, n_eff: float,
               start: Optional[Sequence[float]] = None) -> FrictionFit:
    """Fit one friction model at one joint against the whole linear model (variable proj.)."""
    i = data.joint
    cache: Dict[Tuple[float, ...], float] = {}

    def cost(params: Tuple[float, ...]) -> float:
        key = tuple(float(p) for p in params)
        if key not in cache:
            cache[key] = projection.trial(i, data.columns(model_name, key))[0]
        return cache[key]

    best = _search(cost, model_name, None if start is None else tuple(start))
    B = data.columns(model_name, best)
    _, x = projection.trial(i, B)
    c, rss = projection.joint_fit(i, B, x)
    return FrictionFit(model_name, c, np.array(best, dtype=float), rss,
                       _bic(rss, n_eff, _parameter_count(model_name)))


@dataclass
class _JointFriction:
    """The friction used at one joint: its fit and the robot-wide model it is written in."""

    fit: FrictionFit
    used_as: str


def robot_friction(choices: List[_JointFriction], model_name: str) -> Friction:
    """Build the robot's :class:`Friction` (one model) from the per-joint fits."""
    n = len(choices)
    values = {k: np.zeros(n) for k in ('coulomb', 'viscous', 'static', 'phi1', 'phi3',
                                       'offset')}
    values['stribeck_velocity'] = np.full(n, 0.1)
    values['phi2'] = np.ones(n)
    epsilon = None
    for i, choice in enumerate(choices):
        fit = choice.fit
        lin = dict(zip(LINEAR_COEFFICIENTS[fit.model], fit.linear))
        non = dict(zip(NONLINEAR_PARAMETERS[fit.model], fit.nonlinear))
        values['viscous'][i] = lin['viscous']
        values['offset'][i] = lin['offset']
        if model_name == 'sigmoid':
            if fit.model == 'sigmoid':
                values['phi1'][i], values['phi2'][i] = lin['phi1'], non['phi2']
                values['phi3'][i] = non['phi3']
            else:                           # F_c tanh(v / eps), exactly
                values['phi1'][i] = 2.0 * lin['coulomb']
                values['phi2'][i] = 2.0 / non['epsilon']
        else:
            epsilon = non['epsilon']
            values['coulomb'][i] = lin['coulomb']
            if model_name == 'stribeck':
                values['static'][i] = lin['static']
                values['stribeck_velocity'][i] = non['stribeck_velocity']
    return Friction(values['coulomb'], values['viscous'],
                    float(epsilon) if epsilon is not None else 0.01, model_name,
                    static=values['static'], stribeck_velocity=values['stribeck_velocity'],
                    phi1=values['phi1'], phi2=values['phi2'], phi3=values['phi3'],
                    offset=values['offset'])


def _configuration(projection: Projection, datas: List[FrictionData],
                   fits: List[FrictionFit], n_eff: float) -> List[FrictionFit]:
    """Set every joint's block to ``fits`` and return them refitted together."""
    blocks = [d.columns(f.model, f.nonlinear) for d, f in zip(datas, fits)]
    for i, B in enumerate(blocks):
        projection.set(i, B)
    _, x = projection.solve()
    out = []
    for i, (B, f) in enumerate(zip(blocks, fits)):
        c, rss = projection.joint_fit(i, B, x)
        out.append(FrictionFit(f.model, c, f.nonlinear.copy(), rss,
                               _bic(rss, n_eff, _parameter_count(f.model))))
    return out


def _common_epsilon(projection: Projection, datas: List[FrictionData], model_name: str,
                    fits: List[FrictionFit], n_eff: float) -> List[FrictionFit]:
    """Return the joints' fits of a tanh model with ONE eps for all (Friction holds one).

    The joints' v_s (Stribeck) are kept; eps minimizes the total weighted RSS.
    """
    from scipy.optimize import minimize_scalar

    def at(eps: float) -> List[FrictionFit]:
        return [FrictionFit(model_name, f.linear, np.array((eps,) + tuple(f.nonlinear[1:])),
                            f.rss, f.bic) for f in fits]

    cache: Dict[float, float] = {}

    def total(log_eps: float) -> float:
        if log_eps not in cache:
            blocks = [d.columns(f.model, f.nonlinear)
                      for d, f in zip(datas, at(math.exp(log_eps)))]
            parts = [projection._part(i, B) for i, B in enumerate(blocks)]
            cache[log_eps] = projection.solve(parts)[0]
        return cache[log_eps]

    logs = [math.log(f.nonlinear[0]) for f in fits]
    best = min(sorted(set(logs)), key=total)
    lo, hi = (math.log(e) for e in EPSILON_RANGE)
    res = minimize_scalar(total, method='bounded', bounds=(max(lo, min(logs) - 0.3),
                                                           min(hi, max(logs) + 0.3)),
                          options={'xatol': 0.02})
    if total(res.x) < total(best):
        best = res.x
    return _configuration(projection, datas, at(math.exp(best)), n_eff)


def choose_friction(projection: Projection, datas: List[FrictionData],
                    models: Sequence[str], n_eff: float,
                    previous: Optional[List[Dict[str, FrictionFit]]] = None
                    ) -> Tuple[str, List[_JointFriction], List[Dict[str, FrictionFit]]]:
    """Fit every model at every joint and choose the robot's model (package docstring, stage 6).

    Joints are fitted one after the other, each against the whole linear model with the
    joints before it at their best fit so far; then each robot-wide model is evaluated with
    every joint at its best representation in it, and the least total BIC wins.

    Args:
        projection: The weighted least squares (its blocks are left at the chosen ones).
        datas: Per joint, its friction data.
        models: The candidate models.
        n_eff: Effective number of independent rows.
        previous: The previous iteration's fits (local searches from them).

    Returns:
        (robot-wide model, per-joint representation, per joint every model's fit).
    """
    fits: List[Dict[str, FrictionFit]] = []
    for i, data in enumerate(datas):
        per = {}
        for m in models:
            start = previous[i][m].nonlinear if previous is not None else None
            per[m] = _fit_joint(projection, data, m, n_eff, start)
        fits.append(per)
        best = min(per.values(), key=lambda f: f.bic)
        projection.set(i, data.columns(best.model, best.nonlinear))
    candidates = {}
    for m in models:
        if m == 'sigmoid':
            chosen = [min([f for f in per.values() if f.model in ('sigmoid', 'coulomb_viscous')],
                          key=lambda f: f.bic) for per in fits]
            chosen = _configuration(projection, datas, chosen, n_eff)
        else:
            chosen = _common_epsilon(projection, datas, m, [per[m] for per in fits], n_eff)
        candidates[m] = chosen
    robot = min(models, key=lambda m: sum(f.bic for f in candidates[m]))
    chosen = _configuration(projection, datas, candidates[robot], n_eff)
    return robot, [_JointFriction(f, robot) for f in chosen], fits


__all__ = ['EPSILON_RANGE', 'FrictionFit', 'LINEAR_COEFFICIENTS', 'NONLINEAR_PARAMETERS',
           'friction_columns']
