"""Dynamic identification from contact-free joint recordings: inertias and friction.

The observers (GMO, FTO) see the model error of eq. (1) as a "phantom" disturbance torque; on a
real arm the URDF inertias are CAD guesses and the friction is unknown. :func:`identify` fits, from
a recording of (t, q, q_dot, tau) without contact, the inertial parameters of every moving body and
a friction model per joint, physically consistent, and returns the identified
:class:`~..dynamics.model.RobotModel` and its URDF. :func:`observer_residual` measures the phantom
torque an observer produces on such a recording (before: nominal model; after: identified model).

Pipeline (arrays in, no ROS; the observers themselves never use q_ddot, only this does):

1. **Samples** (:func:`prepare`). The stamps may jitter and samples may be missing. With
   ``stamps='grid'`` (the default when it fits, ``'auto'``) each stamp is taken as a regular
   clock tick ``t0 + k h`` plus a stamp error (a drive samples on its own clock; the logger's
   stamp jitters): the ticks k are assigned by tracking the clock phase, then t0 and h fitted
   by least squares over (k, t); ``'auto'`` falls back to ``'exact'`` (the stamps are the
   true sample times) if a stamp is h/2 or more off the fitted grid. A step longer than
   ``max_gap`` (50 ms, as :mod:`..estimation.stream`) splits the recording into segments; shorter
   gaps are bridged: q by a cubic spline, q_dot and tau linearly, onto the uniform grid of step h.
   Grid points inside a gap (no sample within h/2) are filled for the filter but not used as data
   rows. The measured torque of sample k is the zero-order-hold torque of the interval ``(t_{k-1},
   t_k]`` (:mod:`..estimation.observers.base`); it is placed at the middle of that interval,
   ``torque_lag = h/2`` earlier than the state. 2. **Filter** (parallel filtering, Gautier 1997).
   Per segment, a Butterworth low-pass of
   order 4 and cut-off ``cutoff`` (default 20 Hz) applied forward and backward
   (``scipy.signal.sosfiltfilt``): zero phase, so NO lag; magnitude ``1 / (1 + (f/fc)^8)``
   (order 8 overall), -6 dB at fc. q_dot and q_ddot are the central differences of the
   filtered q (zero phase too); the SAME filter is applied to the torque and to every
   friction regressor column (evaluated on the measured q_dot before filtering), so that the
   regression ``F(tau) = W(F q, D F q, D^2 F q) theta + F(Phi(q_dot)) c`` stays consistent
   (the rigid-body part to the degree the motion is slow against fc; the friction part
   exactly). The first and last ``5 / fc`` seconds of each segment (filter transients) are
   dropped, and the rows are decimated to about ``10 fc`` per second (the filtered data carry
   no more). The torque noise left after the filter is about ``sigma sqrt(2 fc h)`` (0.1 N·m
   for 0.5 N·m at 1 kHz and 20 Hz): the floor of the inverse-dynamics residual.
3. **Split.** The first ``1 - holdout`` of the recording's duration is the fit part, the rest
   the holdout part; each is prepared separately (no filter leaks across the split).
4. **Excitation.** The structural base parameters come from random states
   (:func:`.excitation.structural_base`, QR with pivoting); the recording is refused
   (:class:`IdentificationError`) if it is too short or if the column-scaled base regressor,
   with the Coulomb + viscous + offset columns of every joint, is rank deficient or worse
   conditioned than ``max_condition``; the message names the least excited parameters.
5. **Weighted least squares** of ``F(tau) = W_b theta_b + Phi c``: the rows of joint i are
   weighted by 1 / sigma_i (its residual RMS in an unconstrained fit), and the problem is
   solved through its normal equations (the per-joint Gram matrices of W_b are formed once;
   columns scaled to unit diagonal, condition number of the scaled regressor squared: about
   1e4-1e6, far from double precision's limit), i.e. compressed to a system of the size of
   the unknowns, ``||A x - b||^2 = ||R x - z||^2 + const`` with R the Cholesky factor.
6. **Friction** per joint, by variable projection: for each model of ``friction_models``
   (:mod:`..dynamics.friction`) and each joint, the nonlinear parameters (eps; eps and v_s; phi2
   and phi3) are searched (a log-spaced grid, then Nelder-Mead) for the least weighted RSS of the
   WHOLE linear least squares, every rigid-body base parameter and friction coefficient (F_c, F_s,
   F_v, phi1, offset) eliminated; joints are fitted one after the other, the earlier ones at their
   best fit, twice (``iterations``). Per joint the models compare by BIC = N_eff ln(RSS / N_eff) +
   k ln N_eff (N_eff: the rows' independent count, 2 fc per second).
   :class:`~..dynamics.friction.Friction` holds one model for all joints: the robot's model is the
   one of least total BIC, where the sigmoid model also represents a joint's Coulomb + viscous fit
   exactly (``phi1 = 2 F_c``, ``phi2 = 2 / eps``, ``phi3 = 0``) and the tanh models share one eps
   (refitted).
7. **Physical consistency** (Rucker and Wensing, "Smooth parameterization of rigid-body
   inertia", IEEE RA-L 7(2), 2022). Per body, 10 log-Cholesky coordinates
   ``psi = (alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3)``::

       U = e^alpha [[e^d1, s12, s13, t1], [0, e^d2, s23, t2], [0, 0, e^d3, t3], [0, 0, 0, 1]]
       J = U U^T = [[Sigma, h], [h^T, m]],   Sigma = 1/2 tr(I) 1 - I,  h = m c

   J (the pseudo-inertia, Wensing, Kim, Slotine, IEEE RA-L 3(1), 2018) is positive definite
   for every psi, which is exactly a physical body: m > 0, I positive definite and the
   triangle inequalities. With the friction coefficients eliminated (their block of R),
   ``scipy.optimize.least_squares`` (trust region, analytic Jacobian) solves from the URDF's
   psi_0::

       min  ||R22 T theta(psi) - z2||^2 + gamma ||N^T (theta(psi) - theta_0) / s||^2
            + 1e-4 gamma ||(theta(psi) - theta_0) / s||^2 + gamma ||d - d_0||^2

   T maps the full parameters to the base ones; N is an orthonormal basis of the null space
   of T (scaled by s: per body m, m L, m L^2 with m the larger of the URDF mass and the mean
   body mass, L >= 0.05 m): the parameter directions the torques do not see stay at the
   URDF values (exactly, when that is physically possible) while the excited ones are left
   to the data; the last two terms (faint Tikhonov, the log-Cholesky diagonal d pulled to
   the URDF's) keep the optimum strictly inside the physical set. ``regularization`` is
   gamma (1: one whitened measurement per unit). A friction coefficient bounded below by 0
   (F_c, F_s, F_v, phi1) that comes out negative is held at 0 (active set) and the fit
   repeated.

What limits the accuracy: the torque noise (its filtered RMS is the floor of the fit
residual); the friction model's structure (a friction the three models cannot represent shows
as residual); the filter approximation of the rigid-body part near fc; and, for the observers,
the velocity noise: the GMO's residual carries K0 M(q) delta_q_dot whatever the model.
"""


from ...errors import IdentificationError
from .friction_search import FrictionFit, friction_columns, LINEAR_COEFFICIENTS
from .pipeline import friction_notes, Identification, identify
from .residual import observer_residual, ObserverResidual
from .samples import prepare, Prepared, Segment, STAMP_MODES

__all__ = ['friction_columns', 'friction_notes', 'FrictionFit', 'Identification',
           'IdentificationError', 'identify', 'LINEAR_COEFFICIENTS', 'observer_residual',
           'ObserverResidual', 'prepare', 'Prepared', 'Segment', 'STAMP_MODES']
