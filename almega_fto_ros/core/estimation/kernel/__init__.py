"""The compiled kernel of the momentum observers, and the switch between it and Python.

One C++ call per sample does what a sample of the GMO (eq. (5)-(9)) or the momentum FTO
(eq. (24)-(25)) needs. The algorithms are plain C++ headers (``include/almega_fto/``: no
Python types), ``bindings.cpp`` the one thin layer that exposes them (named arguments,
docstrings, enums); ``pip install`` and ``colcon build`` compile it against Pinocchio's C++
library:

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
arithmetic of a sample. They use only public names of the other modules, and the numerical
constants both sides share are defined once, in the Python modules, and given to the C++
objects (:data:`CONSTANTS`). Any input a numpy user passes (strided, Fortran-ordered, integer,
read-only, lists) is converted once, or refused with the Python classes' error.
``test/core/test_kernel.py`` and ``test_kernel_inputs.py`` run both on the same streams and
inputs. The C++ follows the Python's order of floating-point operations, so both agree to
roundoff (the matrix-vector products are summed in another order than numpy's BLAS, and
numpy's vectorized ``tanh`` and power may differ from the C library's in the last bit).

The reduced and full FTO (eq. (13)-(20)) need M^-1 and do not share this kernel; they stay
Python.

Which path runs: the compiled one when the extension is built and ``ALMEGA_FTO_KERNEL`` is
not ``python``; :func:`describe` says which (the observer node logs it at start).
"""

import os
import weakref
from dataclasses import fields
from typing import Dict, Optional, Tuple

import numpy as np

from ....errors import MessageError
from ..collision import CollisionDetector, CollisionState, TIME_EPS
from ...dynamics import friction as _friction
from ...dynamics.model import RobotModel
from ..observers import implicit as _implicit
from ..observers.base import check_dt, check_recording, check_sample
from ..observers.fto_momentum import MomentumFTO
from ..observers.gmo import GMO
from ...validation import as_vector
from .model_text import model_text

try:
    from . import _kernel
    _IMPORT_ERROR = ''
except ImportError as exc:          # not built (no compiler, no headers): the Python path
    _kernel = None
    _IMPORT_ERROR = str(exc)

#: Environment variable that selects the path: ``python`` forces the Python reference.
ENV = 'ALMEGA_FTO_KERNEL'
_FLOAT = np.dtype(float)


def _constants():
    """The numerical constants of the Python reference, for the C++ objects."""
    k = _kernel.Constants()
    k.short_step = _friction.SHORT_STEP
    k.stribeck_reach = _friction.STRIBECK_REACH
    k.stribeck_max_pieces = _friction.STRIBECK_MAX_PIECES
    k.gauss_x = [float(x) for x in _friction.GAUSS_X]
    k.gauss_w = [float(x) for x in _friction.GAUSS_W]
    k.rtol = _implicit.RTOL
    k.max_iter = _implicit.MAX_ITER
    k.polish_above = _implicit.POLISH_ABOVE
    k.eps4 = _implicit.EPS4
    k.log_tiny = _implicit.LOG_TINY
    k.time_eps = TIME_EPS
    return k


#: The constants given to every C++ object (None without the kernel).
CONSTANTS = _constants() if _kernel is not None else None
if _kernel is not None:
    _update = _kernel.update
    _FRICTION_MODELS = {name: _kernel.FrictionModel.__members__[name]
                        for name in _friction.FRICTION_MODELS}


def available() -> bool:
    """Whether the compiled kernel is built and selected (see the module docstring)."""
    return _kernel is not None and os.environ.get(ENV, '').lower() != 'python'


def built() -> bool:
    """Whether the compiled kernel is built (selected or not)."""
    return _kernel is not None


def extension():
    """Return the compiled extension module when :func:`available`, else None (its ``bag``
    submodule is the compiled bag read of :mod:`almega_fto_ros.recording.columns`)."""
    return _kernel if available() else None


def describe() -> str:
    """Return one line saying which implementation of the observers' sample runs."""
    if available():
        return 'compiled kernel (C++, Pinocchio) for gmo and fto_momentum'
    if _kernel is not None:
        return f'Python reference ({ENV}=python)'
    return f'Python reference (compiled kernel not built: {_IMPORT_ERROR})'


# --- the model on the C++ side ---------------------------------------------------------------

#: The C++ model of each RobotModel in use: id -> (serialized Pinocchio model, Dynamics).
_DYNAMICS: Dict[int, Tuple[str, object]] = {}


def dynamics_of(model: RobotModel):
    """Return the C++ model of ``model`` (built from its Pinocchio model, gravity included).

    Built again whenever the Pinocchio model changed (new inertias, a payload, gravity): the
    check is the model's text (:func:`.model_text.model_text`), done when an observer
    (re)starts. One per model object (its workspace is used by one thread at a time);
    forgotten with the model.
    """
    text = model_text(model.pin_model)
    key = id(model)
    cached = _DYNAMICS.get(key)
    if cached is not None and cached[0] == text:
        return cached[1]
    if cached is None:
        weakref.finalize(model, _DYNAMICS.pop, key, None)
    dyn = _kernel.Dynamics(text)
    _DYNAMICS[key] = (text, dyn)
    return dyn


def _push_friction(k, friction) -> None:
    """Give the C++ observer the model's friction (:class:`Friction`, all three models)."""
    k.set_friction(model=_FRICTION_MODELS[friction.model], epsilon=float(friction.epsilon),
                   coulomb=friction.coulomb, viscous=friction.viscous, static=friction.static,
                   stribeck_velocity=friction.stribeck_velocity, phi1=friction.phi1,
                   phi2=friction.phi2, phi3=friction.phi3, offset=friction.offset,
                   sigmoid_at_zero=friction.sigmoid_at_zero, has_offset=friction.has_offset)


# --- observers -----------------------------------------------------------------------------

class _Compiled:
    """The compiled sample of a momentum observer (mixed into GMO and MomentumFTO).

    The Python class validates gains and samples and keeps its interface; the state lives in
    the C++ object ``_k``.
    """

    def __init__(self, model: RobotModel, **gains) -> None:
        self._dyn = dynamics_of(model)
        self._k = self._new_kernel(self._dyn)
        #: Whether the C++ side is in sync with the model since the last (re)start (a Python
        #: flag: one attribute read per sample instead of a call into the extension).
        self._synced = False
        super().__init__(model, **gains)

    def _new_kernel(self, dyn):
        return _kernel.MomentumObserver(dyn, _kernel.ObserverKind.__members__[self.name],
                                        CONSTANTS)

    def _sync(self) -> None:
        """Bring the C++ side up to the model (rebuilt if it changed) and its friction."""
        dyn = dynamics_of(self.model)
        if dyn is not self._dyn:
            self._dyn = dyn
            self._k = self._new_kernel(dyn)
            self._push_gains()
        _push_friction(self._k, self.model.friction)
        self._synced = True

    def _push_gains(self) -> None:
        raise NotImplementedError

    def set_gains(self, **gains) -> None:
        """Change tuning parameters (see :meth:`Observer.set_gains`), on both sides."""
        super().set_gains(**gains)
        self._push_gains()

    @property
    def initialized(self) -> bool:
        """Whether the observer has been reset (explicitly or by its first sample)."""
        return self._k.initialized

    def set_payload(self, payload) -> None:
        """Change the payload of the model from the next sample on (see
        :meth:`Observer.set_payload`): the C++ model is rebuilt from the new Pinocchio model
        and the C++ state re-anchored at the last sample, as the Python reference does."""
        self.model.set_payload(payload)
        dyn = dynamics_of(self.model)
        if dyn is not self._dyn:
            self._k.rebase(dynamics=dyn)
            self._dyn = dyn

    def reset(self, q, v, tau_d0=None) -> None:
        """Initialise the state from a measured state (see :meth:`Observer.reset`)."""
        q = as_vector('q', q, self.n)
        v = as_vector('v', v, self.n)
        tau_d0 = np.zeros(self.n) if tau_d0 is None else as_vector('tau_d0', tau_d0, self.n)
        self._sync()
        self._k.reset(q, v, tau_d0)

    def update(self, q, v, tau, dt) -> np.ndarray:
        """Process one sample (see :meth:`Observer.update`): one call of the kernel."""
        if not self._synced:        # the first sample after construction: the model now
            self._sync()
        out = _update(self._k, q, v, tau, dt)
        if out is None:             # not finite float vectors (or dt): convert once, or raise
            out = _update(self._k, *self._converted(q, v, tau, dt))
            if out is None:
                raise RuntimeError('compiled kernel: a checked sample was refused')
        return out

    def _converted(self, q, v, tau, dt) -> tuple:
        """Return ``(q, v, tau, h)`` as C-contiguous finite float vectors of length n and a
        float, converted once (integer, lists, ...), or raise the
        :class:`~almega_fto_ros.errors.ParameterError` of the Python class."""
        h = check_dt(dt)
        return (*(np.ascontiguousarray(x) for x in check_sample(self.n, q, v, tau)), h)

    def update_detect(self, detector: 'CompiledDetector', q, v, tau, dt,
                      t: float) -> Tuple[np.ndarray, CollisionState]:
        """The observer's update and the detector's at time t [s] in one kernel call (the
        EstimationStream's step); returns ``(tau_hat, the detector's state)``."""
        res = _update(self._k, q, v, tau, dt, detector._k, t)
        if res is None:
            res = _update(self._k, *self._converted(q, v, tau, dt), detector._k, t)
            if res is None:
                raise RuntimeError('compiled kernel: a checked sample was refused')
        out, accepted = res
        if not accepted:
            detector.refuse(t, out)
        return out, detector.state

    @property
    def tau_d_hat(self) -> np.ndarray:
        """Return a copy of the estimate tau_hat_d [N·m], shape (n,)."""
        return self._k.tau_hat if self._k.initialized else np.zeros(self.n)


class CompiledGMO(_Compiled, GMO):
    """:class:`GMO` with the compiled sample (same gains, state and results)."""

    def _push_gains(self) -> None:
        """Give the gains to the C++ side (it keeps the estimate continuous, as GMO does)."""
        g = self.gains
        self._k.set_gmo_gains(K0=g['K0'], theta=g['theta'])

    def state(self) -> dict:
        """Return ``{'p_hat': p_hat [N·m·s], 'r': r = tau_hat_d [N·m]}`` of eq. (5)-(6)."""
        return {'p_hat': self._k.momentum, 'r': self._k.tau_hat}


class CompiledMomentumFTO(_Compiled, MomentumFTO):
    """:class:`MomentumFTO` with the compiled sample (same gains, state and results)."""

    def _push_gains(self) -> None:
        g = self.gains
        self._k.set_fto_gains(K1=g['K1'], K2=g['K2'], alpha=g['alpha'], theta=g['theta'])

    def state(self) -> dict:
        """Return ``{'z1': p_hat [N·m·s], 'z2': tau_hat_d [N·m]}`` of eq. (24)-(25)."""
        return {'z1': self._k.momentum, 'z2': self._k.tau_hat}


#: The compiled classes by observer name.
COMPILED = {'gmo': CompiledGMO, 'fto_momentum': CompiledMomentumFTO}


def observer_class(name: str, cls: type) -> type:
    """Return the class that runs observer ``name``: compiled when available, else ``cls``."""
    return COMPILED.get(name, cls) if available() else cls


# --- detector ------------------------------------------------------------------------------

_STATE_FIELDS = tuple(f.name for f in fields(CollisionState))


class CompiledDetector(CollisionDetector):
    """:class:`CollisionDetector` with the compiled update (same rules, state and errors)."""

    def reset(self) -> None:
        """Clear the latch, both levels, the timers and the last sample time."""
        if not hasattr(self, '_k'):
            self._k = _kernel.Detector(self.n, CONSTANTS)
            self._push()
        self._k.reset()
        self._version = -1

    def _push(self) -> None:
        self._k.set_thresholds(contact=self.contact_threshold,
                               collision=self.collision_threshold,
                               hysteresis_ratio=float(self.hysteresis_ratio),
                               min_duration=float(self.min_duration))

    def set_thresholds(self, contact=None, collision=None, hysteresis_ratio=None,
                       min_duration=None) -> None:
        """Change thresholds at run time (see :meth:`CollisionDetector.set_thresholds`)."""
        super().set_thresholds(contact, collision, hysteresis_ratio, min_duration)
        self._push()

    def new_stream(self) -> None:
        """Start a new stream of samples; the latch stays (see the Python class)."""
        self._k.new_stream()

    @property
    def last_time(self) -> Optional[float]:
        """The time of the last accepted sample [s], or None (see the Python class)."""
        return self._k.last_time

    @property
    def state(self) -> CollisionState:
        """The state after the last :meth:`update` (all clear after construction or reset)."""
        version = self._k.version
        if version != self._version:
            self._version = version
            s = self._k.state
            self._cached = CollisionState(**{name: getattr(s, name) for name in _STATE_FIELDS})
        return self._cached

    def update(self, t: float, tau_hat) -> CollisionState:
        """Process one sample (see :meth:`CollisionDetector.update`)."""
        if not (type(t) is float and type(tau_hat) is np.ndarray and tau_hat.dtype is _FLOAT
                and tau_hat.shape == (self.n,)):
            t, tau_hat = self.check_sample(t, tau_hat)
        if not self._k.update(t, tau_hat):
            self.refuse(t, tau_hat)
        return self.state

    def refuse(self, t, tau_hat) -> None:
        """Raise the :class:`MessageError` the Python class raises for a sample the kernel
        refused (a non-finite value, a time before the last one)."""
        self.check_sample(t, tau_hat)
        raise MessageError(f'collision detector: cannot use sample {t} s')


def detector_class() -> type:
    """Return the detector class: compiled when available, else the Python one."""
    return CompiledDetector if available() else CollisionDetector


def fuses(observer, detector) -> bool:
    """Whether the observer and the detector are compiled: one kernel call does both
    (:meth:`_Compiled.update_detect`)."""
    return isinstance(observer, _Compiled) and isinstance(detector, CompiledDetector)


# --- recordings ----------------------------------------------------------------------------

def run_batch(stream, stamp_ns, q, v, effort, convert: bool,
              terms: Optional[Tuple[np.ndarray, np.ndarray]] = None, final: bool = True):
    """Run a whole recording through a compiled stream in one kernel call.

    Args:
        stream: An :class:`~almega_fto_ros.core.estimation.stream.EstimationStream` whose observer
            and detector are compiled (else None is returned: the caller goes state by state).
        stamp_ns, q, v, effort, convert: As :func:`~..stream.run_stream` (any layout).
        terms: ``(p, rigid)`` of every state from :func:`recording_terms` of the same model
            and states (shared by the candidates of a tuning grid), or None.
        final: The recording ends here (see :meth:`EstimationStream.plan`); else a last
            state whose stamp jumps stays held for the stream's next :meth:`push`.

    Returns:
        ``(tau_hat, used, contact, collision, rejected)`` or None (see ``stream``; also when
        an input is not finite, where the state-by-state path raises its error).

    Raises:
        ParameterError: Naming an argument that is not numeric or not of its shape.
    """
    if not stream.fused or stream.holding:
        return None
    stamps, q, v, effort = check_recording(stream.observer.n, stamp_ns, q, v, effort)
    q, v = np.ascontiguousarray(q), np.ascontiguousarray(v)
    tau = np.ascontiguousarray(stream.torque(effort) if convert else effort)
    if not (np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(tau).all()):
        return None
    plan = stream.plan(stamps.tolist(), final)
    observer, detector = stream.observer, stream.detector
    observer._sync()
    p, rigid = (None, None) if terms is None else terms
    tau_hat, contact, collision, done, refused = _kernel.run_batch(
        observer._k, detector._k, q=q, v=v, tau=tau, initialise=plan.initialises,
        step=plan.updates, new_stream=plan.new_streams, h=plan.h, t=stamps / 1e9, p=p,
        rigid=rigid)
    if refused:
        raise MessageError(f'collision detector: non-finite estimate at state {done}')
    if plan.held is not None:
        k = plan.held
        stream.hold(int(stamps[k]), q[k], v[k], effort[k], convert)
    return tau_hat, plan.action > 0, contact, collision, plan.rejected


def recording_terms(model: RobotModel, q: np.ndarray, v: np.ndarray):
    """Return ``(p, rigid)`` of every state, (N, n) each, for :func:`run_batch` (None when the
    kernel is not available)."""
    if not available():
        return None
    return _kernel.terms_batch(dynamics_of(model), np.ascontiguousarray(q, dtype=float),
                               np.ascontiguousarray(v, dtype=float))
