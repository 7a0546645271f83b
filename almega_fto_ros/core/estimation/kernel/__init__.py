"""The compiled kernel of the momentum observers, and the switch between it and Python.

One C++ call per sample (``kernel.cpp``, built by ``pip install`` / ``colcon build`` against
the Pinocchio C++ library the ``pin`` wheel ships) does what a sample of the GMO (eq. (5)-(9))
or the momentum FTO (eq. (24)-(25)) needs:

- the model terms ``p = M(q) q_dot`` and ``C^T(q, q_dot) q_dot - G(q)`` (CRBA, the
  Christoffel Coriolis matrix and the gravity torque, as :meth:`RobotModel.sample_terms`);
- the friction's exact mean over the interval for the three models
  (:meth:`~almega_fto_ros.core.dynamics.friction.Friction.interval_mean`);
- the observer's step (``gmo``, ``fto_momentum``: the implicit finite-time step of
  :mod:`~almega_fto_ros.core.estimation.observers.implicit`);
- the two-level collision detector (:mod:`~almega_fto_ros.core.estimation.collision`).

A recording runs in one call (:func:`run_batch`): the stream rules decide every state first
(:meth:`EstimationStream.plan`), then the observer and the detector run over all states.

The Python modules stay the reference: the compiled classes below are subclasses of the
Python ones that keep their validation, parameters and interface and replace only the
arithmetic of a sample; ``test/core/test_kernel.py`` runs both on the same streams. The C++ follows
the Python's order of floating-point operations, so both agree to roundoff (the matrix-vector
products are summed in another order than numpy's BLAS, and numpy's vectorized ``tanh`` and
power may differ from the C library's in the last bit).

The reduced and full FTO (eq. (13)-(20)) need M^-1 and do not share this kernel; they stay
Python.

Which path runs: the compiled one when the extension is built and ``ALMEGA_FTO_KERNEL`` is
not ``python``; :func:`describe` says which (the observer node logs it at start).
"""

import os
from typing import Optional, Tuple

import numpy as np

from ....errors import MessageError
from ..collision import CollisionDetector, CollisionState
from ...dynamics.friction import _GAUSS_W, _GAUSS_X, FRICTION_MODELS
from ...dynamics.model import RobotModel
from ..observers.base import check_dt, check_sample
from ..observers.fto_momentum import MomentumFTO
from ..observers.gmo import GMO
from ...validation import as_vector

try:
    from . import _kernel
    _IMPORT_ERROR = ''
except ImportError as exc:          # not built (no compiler, no headers): the Python path
    _kernel = None
    _IMPORT_ERROR = str(exc)

_update = _kernel.update if _kernel is not None else None
#: Environment variable that selects the path: ``python`` forces the Python reference.
ENV = 'ALMEGA_FTO_KERNEL'
_FLOAT = np.dtype(float)


def available() -> bool:
    """Whether the compiled kernel is built and selected (see the module docstring)."""
    return _kernel is not None and os.environ.get(ENV, '').lower() != 'python'


def describe() -> str:
    """Return one line saying which implementation of the observers' sample runs."""
    if available():
        return 'compiled kernel (C++, Pinocchio) for gmo and fto_momentum'
    if _kernel is not None:
        return f'Python reference ({ENV}=python)'
    return f'Python reference (compiled kernel not built: {_IMPORT_ERROR})'


# --- the model on the C++ side ---------------------------------------------------------------

def dynamics_of(model: RobotModel):
    """Return the C++ model of ``model`` (built from its Pinocchio model, gravity included).

    Built again whenever the Pinocchio model changed (new inertias or gravity): the check is
    the serialized text, about 0.3 ms, done when an observer (re)starts.
    """
    text = model.pin_model.saveToString()
    cached = getattr(model, '_kernel_dynamics', None)
    if cached is not None and cached[0] == text:
        return cached[1]
    dyn = _kernel.Dynamics(text)
    model._kernel_dynamics = (text, dyn)
    return dyn


def _push_friction(k, friction) -> None:
    """Give the C++ observer the model's friction (:class:`Friction`, all three models)."""
    k.set_friction(FRICTION_MODELS.index(friction.model), float(friction.epsilon),
                   friction.coulomb, friction.viscous, friction.static,
                   friction.stribeck_velocity, friction.phi1, friction.phi2, friction.phi3,
                   friction.offset, friction._sigmoid0, bool(friction._has_offset),
                   _GAUSS_X, _GAUSS_W)


# --- observers -----------------------------------------------------------------------------

class _Compiled:
    """The compiled sample of a momentum observer (mixed into GMO and MomentumFTO).

    The Python class validates gains and samples and keeps its interface; the state lives in
    the C++ object ``_k``.
    """

    KIND = 0

    def __init__(self, model: RobotModel, **gains) -> None:
        self._dyn = dynamics_of(model)
        self._k = _kernel.MomentumObserver(self._dyn, self.KIND)
        super().__init__(model, **gains)

    def _sync(self) -> None:
        """Bring the C++ side up to the model (rebuilt if it changed) and its friction."""
        dyn = dynamics_of(self.model)
        if dyn is not self._dyn:
            self._dyn = dyn
            self._k = _kernel.MomentumObserver(dyn, self.KIND)
            self._push_gains()
        _push_friction(self._k, self.model.friction)

    def _push_gains(self) -> None:
        raise NotImplementedError

    def set_payload(self, payload) -> None:
        """Change the payload of the model from the next sample on (see
        :meth:`Observer.set_payload`): the C++ model is rebuilt from the new Pinocchio model
        and the C++ state re-anchored at the last sample, as the Python reference does."""
        self.model.set_payload(payload)
        dyn = dynamics_of(self.model)
        if dyn is not self._dyn:
            self._k.rebase(dyn)
            self._dyn = dyn

    def reset(self, q, v, tau_d0=None) -> None:
        """Initialise the state from a measured state (see :meth:`Observer.reset`)."""
        q = as_vector('q', q, self.n)
        v = as_vector('v', v, self.n)
        tau_d0 = np.zeros(self.n) if tau_d0 is None else as_vector('tau_d0', tau_d0, self.n)
        self._sync()
        self._k.reset(q, v, tau_d0)
        self._initialized = True

    def update(self, q, v, tau, dt) -> np.ndarray:
        """Process one sample (see :meth:`Observer.update`): one call of the kernel."""
        if not self._initialized:
            self._sync()
        out = _update(self._k, None, q, v, tau, dt)
        if out is None:             # not C-ordered finite float vectors (or dt): convert
            out = _update(self._k, None, *self._converted(q, v, tau, dt))
            if out is None:
                raise RuntimeError('compiled kernel: a checked sample was refused')
        self._initialized = True
        return out

    def _converted(self, q, v, tau, dt) -> tuple:
        """Return ``(q, v, tau, h)`` as C-contiguous finite float vectors of length n and a
        float, converted once (strided, Fortran-ordered, integer, read-only or lists), or raise
        the :class:`~almega_fto_ros.errors.ParameterError` of the Python class."""
        h = check_dt(dt)
        return (*(np.ascontiguousarray(x) for x in check_sample(self.n, q, v, tau)), h)

    def update_detect(self, detector: 'CompiledDetector', q, v, tau, dt,
                      t: float) -> Tuple[np.ndarray, CollisionState]:
        """The observer's update and the detector's at time t [s] in one kernel call (the
        EstimationStream's step); returns ``(tau_hat, the detector's state)``."""
        res = _update(self._k, detector._k, q, v, tau, dt, t)
        if res is None:
            res = _update(self._k, detector._k, *self._converted(q, v, tau, dt), t)
            if res is None:
                raise RuntimeError('compiled kernel: a checked sample was refused')
        out, code = res
        if code:
            detector._raise(t, out)
        self._initialized = True
        return out, detector.state

    @property
    def tau_d_hat(self) -> np.ndarray:
        """Return a copy of the estimate tau_hat_d [N·m], shape (n,)."""
        return self._k.tau_hat() if self._initialized else np.zeros(self.n)


class CompiledGMO(_Compiled, GMO):
    """:class:`GMO` with the compiled sample (same gains, state and results)."""

    KIND = 0

    def _gains_changed(self) -> None:
        """Give the gains to the C++ side (it keeps the estimate continuous, as GMO does)."""
        self._push_gains()

    def _push_gains(self) -> None:
        self._k.set_gmo_gains(self._gains['K0'], self._gains['theta'])

    def state(self) -> dict:
        """Return ``{'p_hat': p_hat [N·m·s], 'r': r = tau_hat_d [N·m]}`` of eq. (5)-(6)."""
        p_hat, r = self._k.state()
        return {'p_hat': p_hat, 'r': r}


class CompiledMomentumFTO(_Compiled, MomentumFTO):
    """:class:`MomentumFTO` with the compiled sample (same gains, state and results)."""

    KIND = 1

    def _gains_changed(self) -> None:
        """Derive the exponents (as the Python class) and give the gains to the C++ side."""
        MomentumFTO._gains_changed(self)
        self._push_gains()

    def _push_gains(self) -> None:
        g = self._gains
        self._k.set_fto_gains(g['K1'], g['K2'], g['alpha'], g['theta'])

    def state(self) -> dict:
        """Return ``{'z1': p_hat [N·m·s], 'z2': tau_hat_d [N·m]}`` of eq. (24)-(25)."""
        z1, z2 = self._k.state()
        return {'z1': z1, 'z2': z2}


#: The compiled classes by observer name.
COMPILED = {'gmo': CompiledGMO, 'fto_momentum': CompiledMomentumFTO}


def observer_class(name: str, cls: type) -> type:
    """Return the class that runs observer ``name``: compiled when available, else ``cls``."""
    return COMPILED.get(name, cls) if available() else cls


# --- detector ------------------------------------------------------------------------------

class CompiledDetector(CollisionDetector):
    """:class:`CollisionDetector` with the compiled update (same rules, state and errors)."""

    def reset(self) -> None:
        """Clear the latch, both levels, the timers and the last sample time."""
        if not hasattr(self, '_k'):
            self._k = _kernel.Detector(self.n)
        self._push()
        self._k.reset()
        self._version = -1

    def _push(self) -> None:
        self._k.set_thresholds(self.contact_threshold, self.collision_threshold,
                               float(self.hysteresis_ratio), float(self.min_duration))

    def set_thresholds(self, contact=None, collision=None, hysteresis_ratio=None,
                       min_duration=None) -> None:
        """Change thresholds at run time (see :meth:`CollisionDetector.set_thresholds`)."""
        super().set_thresholds(contact, collision, hysteresis_ratio, min_duration)
        self._push()

    def new_stream(self) -> None:
        """Start a new stream of samples; the latch stays (see the Python class)."""
        self._k.new_stream()

    @property
    def state(self) -> CollisionState:
        """The state after the last :meth:`update` (all clear after construction or reset)."""
        version = self._k.version
        if version != self._version:
            self._version = version
            self._cached = CollisionState(*self._k.state())
        return self._cached

    def update(self, t: float, tau_hat) -> CollisionState:
        """Process one sample (see :meth:`CollisionDetector.update`)."""
        if not (type(t) is float and type(tau_hat) is np.ndarray and tau_hat.dtype is _FLOAT
                and tau_hat.shape == (self.n,)):
            t, tau_hat = self._sync_checked(t, tau_hat)
        if self._k.update(t, tau_hat):
            self._raise(t, tau_hat)
        return self.state

    def _sync_checked(self, t, tau_hat) -> tuple:
        self._last_t = self._k.internals()[6]
        return self._checked(t, tau_hat)

    def _raise(self, t, tau_hat) -> None:
        self._sync_checked(t, tau_hat)
        raise MessageError(f'collision detector: cannot use sample {t} s')  # not reached


def detector_class() -> type:
    """Return the detector class: compiled when available, else the Python one."""
    return CompiledDetector if available() else CollisionDetector


def fuses(observer, detector) -> bool:
    """Whether the observer and the detector are compiled: one kernel call does both
    (:meth:`_Compiled.update_detect`)."""
    return isinstance(observer, _Compiled) and isinstance(detector, CompiledDetector)


# --- recordings ----------------------------------------------------------------------------

def run_batch(stream, stamp_ns: np.ndarray, q: np.ndarray, v: np.ndarray, effort: np.ndarray,
              convert: bool, terms: Optional[Tuple[np.ndarray, np.ndarray]] = None,
              final: bool = True):
    """Run a whole recording through a compiled stream in one kernel call.

    Args:
        stream: An :class:`~almega_fto_ros.core.estimation.stream.EstimationStream` whose observer
            and detector are compiled (else None is returned: the caller goes state by state).
        stamp_ns, q, v, effort, convert: As :func:`~..stream.run_stream`.
        terms: ``(p, rigid)`` of every state from :func:`recording_terms` of the same model
            and states (shared by the candidates of a tuning grid), or None.
        final: The recording ends here (see :meth:`EstimationStream.plan`); else a last
            state whose stamp jumps stays held for the stream's next :meth:`push`.

    Returns:
        ``(tau_hat, used, contact, collision, rejected)`` or None (see ``stream``; also when
        an input is not finite, where the state-by-state path raises its error).
    """
    if not stream._fused or stream._held is not None:
        return None
    q = np.ascontiguousarray(q, dtype=float)
    v = np.ascontiguousarray(v, dtype=float)
    tau = np.asarray(effort, dtype=float)
    tau = np.ascontiguousarray(stream.torque(tau) if convert else tau)
    if not (np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(tau).all()):
        return None
    plan = stream.plan([int(x) for x in stamp_ns], final)
    observer, detector = stream.observer, stream.detector
    observer._sync()
    if terms is None:
        p = rigid = q
    else:
        p, rigid = (np.ascontiguousarray(x, dtype=float) for x in terms)
    tau_hat, contact, collision, done, error = _kernel.run_batch(
        observer._k, detector._k, p, rigid, q, v, tau, plan.action, plan.detector, plan.h,
        np.asarray(stamp_ns, dtype=np.int64) / 1e9, terms is not None)
    if error:
        raise MessageError(f'collision detector: non-finite estimate at state {done}')
    if (plan.action > 0).any():
        observer._initialized = True
    if plan.held is not None:
        k = plan.held
        stream._held = (int(stamp_ns[k]), q[k].copy(), v[k].copy(), np.array(effort[k], float),
                        convert)
    return tau_hat, plan.action > 0, contact, collision, plan.rejected


def recording_terms(model: RobotModel, q: np.ndarray, v: np.ndarray):
    """Return ``(p, rigid)`` of every state, (N, n) each, for :func:`run_batch` (None when the
    kernel is not available)."""
    if not available():
        return None
    return _kernel.terms_batch(dynamics_of(model), np.ascontiguousarray(q, dtype=float),
                               np.ascontiguousarray(v, dtype=float))
