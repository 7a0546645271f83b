"""The interface shared by the disturbance observers, and its validation of gains and samples.

Every observer estimates the joint disturbance torque tau_d of eq. (1),
``tau + tau_d = M q_ddot + C q_dot + G + tau_f``, from sampled joint states and the applied
actuator torque. One call of :meth:`Observer.update` processes one sample ``k``:

- ``q_k`` [rad], ``v_k`` [rad/s]: the state measured at ``t_k``, the END of the interval;
- ``tau_k`` [N·m]: the actuator torque applied with a zero-order hold over the interval
  ``(t_{k-1}, t_k]`` that ended at this sample (the ``effort`` of a ``/joint_states``
  message, see docs/ROS.md), not including the disturbance;
- ``dt`` [s]: the length ``h = t_k - t_{k-1}`` of that interval.

It returns ``tau_hat_d`` at ``t_k`` [N·m]. Each observer computes M, C, G and tau_f once per
sample (:meth:`RobotModel.sample_terms`) and keeps what the next interval's integration needs
(the state-dependent terms at ``t_{k-1}``), so a sample costs one evaluation of the model.

:meth:`Observer.update` runs at the sample rate (1 kHz and more), on vectors of 3-6 joints,
where each numpy call costs about as much as the arithmetic of a whole sample: the checks of a
sample are done with a handful of cheap tests (the full validation only runs to name what is
wrong), and everything that depends only on the gains and the step ``h`` is computed once per
``h`` (:meth:`Observer._for_step`), with the same floating-point operations as per sample.

The model can change under a running observer: a tool mounted or a part picked or placed
(:meth:`Observer.set_payload`). The observer is then carried across the change so that its
estimate stays continuous (a change of the model never steps the estimate, so it never raises
a flag by itself): the state is re-anchored at the last sample, with the model terms there
evaluated again with the new model (each form's :meth:`Observer._rebase`); from the next
sample on the new model alone is used. Whatever disturbance the old model showed (a part
held but not declared) then decays at the observer's own bandwidth.

Tuning parameters ("gains") are given per joint; a scalar broadcasts to all joints. Each
observer declares its parameters in :attr:`Observer.GAINS` with a default and a description;
:meth:`Observer.set_gains` validates all the given values before it changes any.
"""

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar, Dict, NamedTuple, Tuple

import numpy as np

from ....errors import ParameterError
from ...dynamics.friction import Friction
from ...dynamics.model import as_vector, DynamicsTerms, RobotModel

#: The dtype of a sample vector that needs no conversion.
_FLOAT = np.dtype(float)
#: Number of step lengths whose derived coefficients are kept (see ``Observer._for_step``).
_STEP_CACHE_SIZE = 8


class GainSpec(NamedTuple):
    """Declaration of one tuning parameter of an observer.

    Attributes:
        default: Default value (a scalar, broadcast to every joint).
        description: What it is, with its unit.
        low: Lower bound of the allowed range.
        high: Upper bound of the allowed range (``inf`` if none).
        low_open: Whether ``low`` itself is excluded.
        high_open: Whether ``high`` itself is excluded.
        expected: Human-readable statement of the range, for error messages.
    """

    default: float
    description: str
    low: float = 0.0
    high: float = np.inf
    low_open: bool = True
    high_open: bool = True
    expected: str = 'every element > 0 (one value per joint, or one for all)'


def positive_gain(default: float, description: str) -> GainSpec:
    """Return the spec of a per-joint gain that must be > 0."""
    return GainSpec(float(default), description)


def theta_spec(default: float) -> GainSpec:
    """Return the spec of the theta-method weight (see the observer modules' docstrings)."""
    return GainSpec(float(default),
                    'weight of the new sample in the integral of the observer\'s own estimate '
                    '(0.5 trapezoid, 1.0 backward Euler) [-]',
                    low=0.5, high=1.0, low_open=False, high_open=False,
                    expected='0.5 <= theta <= 1 (one value per joint, or one for all)')


def alpha_spec(low: float, expected: str) -> GainSpec:
    """Return the spec of the FTO exponent alpha, ``low < alpha <= 1`` (default 1, Table 1)."""
    return GainSpec(1.0, 'exponent alpha of the finite-time corrections (1: linear) [-]',
                    low=low, high=1.0, low_open=True, high_open=False,
                    expected=f'{expected} (one value per joint, or one for all)')


#: Default theta of the FTO forms (see ``fto_momentum``'s docstring for the measurement).
FTO_THETA_DEFAULT = 0.6


def check_dt(dt) -> float:
    """Return ``dt`` as a float after checking it is a finite number > 0.

    Raises:
        ParameterError: If ``dt`` is not a finite number > 0 [s].
    """
    try:
        h = float(dt)
    except (TypeError, ValueError):
        raise ParameterError('dt', dt, 'a finite sample interval > 0 [s]') from None
    if not 0.0 < h < math.inf:          # also refuses NaN
        raise ParameterError('dt', dt, 'a finite sample interval > 0 [s]')
    return h


def check_sample(n: int, q, v, tau) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``q``, ``v``, ``tau`` as finite float vectors of length ``n``.

    Float arrays of the right shape whose values are all finite are returned as they are (not
    copied: the observers never modify or keep their inputs). Their finiteness is checked on
    the sum of all values in Python floats: it is finite when every value is, and NaN or
    infinite when one is not (or on overflow, for values near 1e308; then the full check
    below decides). Anything else goes through :func:`as_vector`, which converts it or raises.

    Raises:
        ParameterError: Naming ``q``, ``v`` or ``tau`` (the first that is not a finite vector
            of length n).
    """
    if (type(q) is np.ndarray and type(v) is np.ndarray and type(tau) is np.ndarray
            and q.dtype is _FLOAT and v.dtype is _FLOAT and tau.dtype is _FLOAT
            and q.shape == v.shape == tau.shape == (n,)
            and math.isfinite(sum(q.tolist()) + sum(v.tolist()) + sum(tau.tolist()))):
        return q, v, tau
    return as_vector('q', q, n), as_vector('v', v, n), as_vector('tau', tau, n)


def check_recording(n: int, stamp_ns, q, v, effort) -> Tuple[np.ndarray, ...]:
    """Return a recording's ``stamp_ns`` (N,) int64 and ``q``, ``v``, ``effort`` (N, n) float
    arrays, converted once from any layout or nested lists (views are not copied).

    Raises:
        ParameterError: Naming the first argument that is not numeric or not of its shape.
    """
    try:
        stamps = np.asarray(stamp_ns, dtype=np.int64)
    except (TypeError, ValueError):
        raise ParameterError('stamp_ns', stamp_ns, 'integer stamps [ns]') from None
    if stamps.ndim != 1:
        raise ParameterError('stamp_ns', stamps.shape, 'a vector of stamps [ns]')
    out = [stamps]
    for name, x in (('q', q), ('v', v), ('effort', effort)):
        try:
            arr = np.asarray(x, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError(name, x, f'numbers, shape ({len(stamps)}, {n})') from None
        if arr.shape != (len(stamps), n):
            raise ParameterError(name, arr.shape, f'shape ({len(stamps)}, {n}): one row per '
                                 'stamp, one column per joint')
        out.append(arr)
    return tuple(out)


class Observer(ABC):
    """Abstract joint-disturbance observer (GMO or FTO), one sample per :meth:`update` call.

    Subclasses set :attr:`name` and :attr:`GAINS` and implement :meth:`_reset`, :meth:`_step`
    and :meth:`state`.

    Attributes:
        name: Registry name of the observer (``'gmo'``, ``'fto_full'``, ...).
        GAINS: Tuning parameters: name -> :class:`GainSpec`.
        model: The robot model the observer uses (give it its own :class:`RobotModel`).
        n: Number of joints.
    """

    name: ClassVar[str] = ''
    GAINS: ClassVar[Dict[str, GainSpec]] = {}
    #: Whether the form needs M^-1(q) (the velocity forms, eq. (13)-(21)).
    USES_INVERSE: ClassVar[bool] = False

    model: RobotModel
    n: int

    def __init__(self, model: RobotModel, **gains) -> None:
        """Create the observer; it starts uninitialised (see :meth:`update`).

        Args:
            model: Robot model (M, C, G, tau_f of eq. (1)-(2)).
            **gains: Tuning parameters by name (see :attr:`GAINS`); omitted ones take their
                defaults. Scalars broadcast to all joints.

        Raises:
            ParameterError: On an unknown name or an invalid value (see :meth:`set_gains`).
        """
        self.model = model
        self.n = model.n
        self._gains: Dict[str, np.ndarray] = {}
        self._per_step: Dict[float, Any] = {}
        defaults = {key: spec.default for key, spec in self.GAINS.items()}
        defaults.update(gains)
        self.set_gains(**defaults)
        self._initialized = False
        self._tau_d_hat = np.zeros(self.n)
        self._last = None

    # --- parameters --------------------------------------------------------------------

    @property
    def gains(self) -> Dict[str, np.ndarray]:
        """Return a copy of the current tuning parameters, each of shape (n,)."""
        return {key: value.copy() for key, value in self._gains.items()}

    def check_gains(self, **gains) -> Dict[str, np.ndarray]:
        """Return the given tuning parameters validated, each of shape (n,); nothing changes
        (:meth:`set_gains` applies them; a node validates a whole run-time request first).

        Args:
            **gains: Parameter name -> scalar or length-n sequence (see :attr:`GAINS`).

        Raises:
            ParameterError: On an unknown name, a wrong length, a non-finite value or a value
                outside the parameter's range (e.g. a gain <= 0 or alpha outside the form's
                range); the message names the parameter, the value and the expectation.
        """
        checked = {}
        for key, value in gains.items():
            spec = self.GAINS.get(key)
            if spec is None:
                raise ParameterError(key, value,
                                     f'a parameter of observer {self.name!r}: one of '
                                     f'{sorted(self.GAINS)}')
            arr = as_vector(key, value, self.n)
            below = arr <= spec.low if spec.low_open else arr < spec.low
            above = arr >= spec.high if spec.high_open else arr > spec.high
            if np.any(below | above):
                raise ParameterError(key, value, spec.expected)
            checked[key] = arr
        return checked

    def set_gains(self, **gains) -> None:
        """Change tuning parameters, e.g. at run time; the observer's state is kept.

        All given values are validated (:meth:`check_gains`) before any is applied, so a
        refused call changes nothing.

        Args:
            **gains: Parameter name -> scalar or length-n sequence (see :attr:`GAINS`).

        Raises:
            ParameterError: See :meth:`check_gains`.
        """
        self._gains.update(self.check_gains(**gains))
        self._per_step.clear()
        self._gains_changed()

    def _gains_changed(self) -> None:
        """Recompute quantities derived from the gains (hook for subclasses)."""

    def _for_step(self, h: float) -> Any:
        """Return :meth:`_step_coefficients` of step ``h``, computed once per ``h`` and gains.

        A few step lengths are kept, so that an occasional longer interval (a dropped sample)
        does not evict the nominal one.
        """
        coefficients = self._per_step.get(h)
        if coefficients is None:
            if len(self._per_step) >= _STEP_CACHE_SIZE:
                self._per_step.clear()
            coefficients = self._per_step[h] = self._step_coefficients(h)
        return coefficients

    def _step_coefficients(self, h: float) -> Any:
        """Return what :meth:`_step` derives from the gains and ``h`` alone (hook)."""
        return None

    # --- samples -----------------------------------------------------------------------

    @property
    def initialized(self) -> bool:
        """Whether the observer has been reset (explicitly or by its first sample)."""
        return self._initialized

    @property
    def tau_d_hat(self) -> np.ndarray:
        """Return a copy of the estimate tau_hat_d [N·m], shape (n,) (zero before reset)."""
        return self._tau_d_hat.copy()

    def reset(self, q, v, tau_d0=None) -> None:
        """Initialise the observer's state from a measured state.

        The estimate starts at ``tau_d0`` (or zero) with a zero estimation error: the state
        estimates (z1, ... or p_hat) equal their measured counterparts.

        Args:
            q: Joint positions [rad], shape (n,).
            v: Joint velocities [rad/s], shape (n,).
            tau_d0: Initial disturbance estimate [N·m], shape (n,) or a scalar; zero if None.

        Raises:
            ParameterError: If ``q``, ``v`` or ``tau_d0`` is not a finite vector of length n.
        """
        q = as_vector('q', q, self.n)
        v = as_vector('v', v, self.n)
        tau_d0 = np.zeros(self.n) if tau_d0 is None else as_vector('tau_d0', tau_d0, self.n)
        self._reset(q, v, tau_d0, self.model.sample_terms(q, v, self.USES_INVERSE))
        self._last = (q, v)
        self._initialized = True

    def update(self, q, v, tau, dt) -> np.ndarray:
        """Process one sample and return the disturbance estimate at its time.

        If the observer has not been reset, this first sample only initialises it (as
        :meth:`reset` with ``tau_d0 = 0``: no interval has been observed yet) and the returned
        estimate is zero.

        Args:
            q: Joint positions q_k [rad] measured at the end of the interval, shape (n,).
            v: Joint velocities v_k [rad/s] measured at the end of the interval, shape (n,).
            tau: Actuator torque tau_k [N·m] applied (zero-order hold) over the interval that
                ended at this sample, shape (n,).
            dt: Length of that interval h [s], finite and > 0.

        Returns:
            tau_hat_d at t_k [N·m], shape (n,) (a copy).

        Raises:
            ParameterError: If ``dt`` is not finite and > 0, or ``q``, ``v``, ``tau`` is not a
                finite vector of length n.
        """
        h = check_dt(dt)
        q, v, tau = check_sample(self.n, q, v, tau)
        terms = self.model.sample_terms(q, v, self.USES_INVERSE)
        if not self._initialized:
            self._reset(q, v, np.zeros(self.n), terms)
            self._initialized = True
        else:
            self._step(q, v, tau, h, terms)
        self._last = (q.copy(), v.copy())
        return self._tau_d_hat.copy()

    # --- the model -----------------------------------------------------------------------

    def set_payload(self, payload) -> None:
        """Change the payload of the observer's model, from the next sample on.

        The state is re-anchored at the last sample (module docstring): the estimate is
        continuous across the change, the next interval is integrated with the new model.

        Args:
            payload: The new :class:`~almega_fto_ros.core.dynamics.payload.Payload`.

        Raises:
            ParameterError: If it is not a Payload (see :meth:`RobotModel.set_payload`).
        """
        if not self._initialized or self._last is None:
            self.model.set_payload(payload)
            return
        q, v = self._last
        before = self.model.sample_terms(q, v, self.USES_INVERSE)
        self.model.set_payload(payload)
        self._rebase(q, v, before, self.model.sample_terms(q, v, self.USES_INVERSE))

    def _rebase(self, q: np.ndarray, v: np.ndarray, before: DynamicsTerms,
                after: DynamicsTerms) -> None:
        """Re-anchor the state at the last sample (q, v) from the old model's terms there
        (``before``) to the new one's (``after``), keeping the estimate (hook)."""

    @abstractmethod
    def state(self) -> Dict[str, np.ndarray]:
        """Return copies of the observer's own state variables, named as in the paper."""

    @abstractmethod
    def _reset(self, q: np.ndarray, v: np.ndarray, tau_d0: np.ndarray,
               terms: DynamicsTerms) -> None:
        """Set the state from a validated measured state and the model terms there."""

    @abstractmethod
    def _step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float,
              terms: DynamicsTerms) -> None:
        """Advance the state over one interval of length ``h`` and set ``_tau_d_hat``."""


class PhiIntegral:
    """The integral of ``phi = C^T q_dot - G - tau_f`` (eq. (23)) over a sample interval.

    The rigid-body part ``C^T q_dot - G`` by the trapezoid rule on the two samples; the
    friction exactly for a velocity linear in time between them
    (:meth:`~almega_fto_ros.core.dynamics.friction.Friction.interval_mean`): near a velocity
    reversal the trapezoid of ``F_c tanh(q_dot / eps)`` misses most of the Coulomb swing when the
    velocity crosses zero within one interval. With friction smooth on the scale of
    one sample's velocity change both agree to second order.

    Args:
        friction: The nominal model's friction.
    """

    def __init__(self, friction: Friction) -> None:
        self.friction = friction
        self._rigid = None
        self._v = None

    def start(self, v: np.ndarray, terms: DynamicsTerms) -> np.ndarray:
        """Remember the sample that opens the first interval; return its ``p`` [N·m·s]."""
        self._rigid = terms.C.T.dot(v) - terms.G
        self._v = v.copy()
        return terms.M.dot(v)

    def step(self, v: np.ndarray, terms: DynamicsTerms,
             h: float) -> Tuple[np.ndarray, np.ndarray]:
        """Return ``(p_k [N·m·s], int phi dt [N·m·s])`` over the interval ending at this sample.

        Args:
            v: q_dot_k [rad/s]. terms: The model terms at sample k. h: The interval [s].
        """
        rigid = terms.C.T.dot(v) - terms.G
        integral = (0.5 * h * (self._rigid + rigid)
                    - h * self.friction.interval_mean(self._v, v))
        self._rigid = rigid
        self._v = v.copy()
        return terms.M.dot(v), integral


def acceleration_terms(v: np.ndarray, terms: DynamicsTerms) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``M^-1(q)`` and ``b = C q_dot + G + tau_f``, so that ``M^-1 tau_a = M^-1 (tau - b)``.

    ``tau_a = tau - C q_dot - G - tau_f`` is the known torque of eq. (21). M^-1 is the one
    the terms carry (``RobotModel.sample_terms(..., inverse=True)``), else
    ``np.linalg.inv(M)``.

    Returns:
        ``(M^-1 [1/(kg·m²)] shape (n, n), b [N·m] shape (n,))``.
    """
    M_inv = getattr(terms, 'M_inv', None)
    if M_inv is None:
        M_inv = np.linalg.inv(terms.M)
    return M_inv, terms.C.dot(v) + terms.G + terms.tau_f
