// The compiled per-sample kernel of the momentum observers: model terms, friction interval
// mean, GMO (eq. (5)-(9)), momentum FTO (eq. (24)-(25)) with its implicit finite-time step,
// the two-level collision detector, and batch loops over recordings.
//
// This file is a transcription of the Python reference (almega_fto_ros/core): every formula
// keeps the Python's order of floating-point operations, so both paths agree to roundoff
// (test/core/test_kernel.py). The equations and the reasons for each scheme are documented once,
// in the Python modules named in each section; read them there.

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace py = pybind11;
using Vec = Eigen::VectorXd;
using Mat = Eigen::MatrixXd;
using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;

namespace {

constexpr double kShortStep = 1e-3;          // friction._SHORT_STEP
constexpr double kStribeckReach = 6.0;       // friction._STRIBECK_REACH
constexpr int kStribeckMaxPieces = 128;      // friction._STRIBECK_MAX_PIECES
constexpr double kRtol = 1e-14;              // implicit.RTOL
constexpr int kMaxIter = 200;                // implicit.MAX_ITER
constexpr double kPolishAbove = 30.0;        // implicit._POLISH_ABOVE
constexpr double kTimeEps = 1e-9;            // collision.TIME_EPS
const double kLn2 = std::log(2.0);
const double kEps4 = 4.0 * std::numeric_limits<double>::epsilon();
const double kLogTiny = std::log(std::nextafter(0.0, 1.0));
const double kNaN = std::numeric_limits<double>::quiet_NaN();

// --- inputs ----------------------------------------------------------------------------------

const double* data_of(const Array& a, py::ssize_t n, const char* name) {
  if (a.ndim() != 1 || a.shape(0) != n) {
    throw std::invalid_argument(std::string(name) + ": expected a vector of length " +
                                std::to_string(n));
  }
  return a.data();
}

// The data of a C-contiguous float64 vector of length n, or nullptr (anything else: the
// caller then takes the Python path, which converts or raises).
const double* vector_ptr(py::handle h, int n) {
  if (!py::isinstance<py::array_t<double>>(h)) return nullptr;
  auto a = py::reinterpret_borrow<py::array>(h);
  if (a.ndim() != 1 || a.shape(0) != n || !(a.flags() & py::array::c_style)) return nullptr;
  if (!a.dtype().is(py::dtype::of<double>())) return nullptr;
  return static_cast<const double*>(a.data());
}

py::array_t<double> to_array(const Vec& x) {
  py::array_t<double> a(x.size());
  std::copy(x.data(), x.data() + x.size(), a.mutable_data());
  return a;
}

bool all_finite(const double* x, int n) {
  for (int i = 0; i < n; ++i) {
    if (!std::isfinite(x[i])) return false;
  }
  return true;
}

// --- friction (core/dynamics/friction.py) ------------------------------------------------------------

double tanh_mean_scalar(double a, double b) {
  const double d = b - a;
  if (std::fabs(d) < kShortStep) {
    const double t = std::tanh(0.5 * (a + b));
    return t + -2.0 * t * (1.0 - t * t) * d * d / 24.0;
  }
  const double fa = std::fabs(a), fb = std::fabs(b);
  return ((fb + std::log1p(std::exp(-2.0 * fb)) - kLn2) -
          (fa + std::log1p(std::exp(-2.0 * fa)) - kLn2)) / d;
}

double logistic(double x) { return 0.5 * (1.0 + std::tanh(0.5 * x)); }

double softplus(double x) { return std::max(x, 0.0) + std::log1p(std::exp(-std::fabs(x))); }

double logistic_curvature(double x) {
  const double s = logistic(x);
  return s * (1.0 - s) * (1.0 - 2.0 * s);
}

// friction._mean_of for the logistic function, one element.
double logistic_mean(double x0, double x1) {
  const double d = x1 - x0;
  const double mid = 0.5 * (x0 + x1);
  if (std::fabs(d) < kShortStep) return logistic(mid) + logistic_curvature(mid) * d * d / 24.0;
  return (softplus(x1) - softplus(x0)) / d;
}

struct Friction {
  int model = 0;  // 0 coulomb_viscous, 1 stribeck, 2 sigmoid (friction.FRICTION_MODELS)
  double eps = 0.01;
  Vec coulomb, viscous, stat, vs, phi1, phi2, phi3, offset, sigmoid0;
  bool has_offset = false;
  std::vector<double> gauss_x, gauss_w;  // 4-point Gauss-Legendre on [-1, 1]

  // Friction.interval_mean: the mean of tau_f along the velocity path v0 -> v1 [N·m].
  void mean(const double* v0, const double* v1, double* out, int n) const {
    if (model == 0) {
      for (int i = 0; i < n; ++i) out[i] = coulomb[i] * tanh_mean(v0[i] / eps, v1[i] / eps);
    } else if (model == 1) {
      stribeck(v0, v1, out, n);
    } else {
      for (int i = 0; i < n; ++i) {
        const double a = phi2[i];
        out[i] = phi1[i] * logistic_mean(a * (v0[i] + phi3[i]), a * (v1[i] + phi3[i])) -
                 sigmoid0[i];
      }
    }
    for (int i = 0; i < n; ++i) {
      out[i] = out[i] + viscous[i] * 0.5 * (v0[i] + v1[i]);
      if (has_offset) out[i] = out[i] + offset[i];
    }
  }

  // friction._tanh_mean: for more than _SCALAR_MAX joints the reference takes the numpy
  // form of the same two formulas (friction._mean_of with tanh and ln cosh).
  static double tanh_mean(double a, double b) { return tanh_mean_scalar(a, b); }

  void stribeck(const double* v0, const double* v1, double* out, int n) const {
    std::vector<double> d(n), lo(n), hi(n);
    double inside_max = 0.0, vs_min = vs.minCoeff();
    for (int i = 0; i < n; ++i) {
      d[i] = v1[i] - v0[i];
      const bool moving = d[i] != 0.0;
      const double step = moving ? d[i] : 1.0;
      const double reach = kStribeckReach * vs[i];
      const double ta = (-reach - v0[i]) / step, tb = (reach - v0[i]) / step;
      lo[i] = moving ? std::clamp(std::min(ta, tb), 0.0, 1.0) : 0.0;
      hi[i] = moving ? std::clamp(std::max(ta, tb), 0.0, 1.0) : 1.0;
      const double inside = std::fabs(d[i]) * (hi[i] - lo[i]);
      if (i == 0 || inside > inside_max) inside_max = inside;
    }
    double raw = std::ceil(inside_max / (0.5 * std::min(eps, vs_min)));
    const int pieces = static_cast<int>(std::clamp(raw, 1.0, double(kStribeckMaxPieces)));
    for (int i = 0; i < n; ++i) {
      double bump = 0.0;
      for (int p = 0; p < pieces; ++p) {
        for (int g = 0; g < 4; ++g) {
          const double x = (p + 0.5 * (gauss_x[g] + 1.0)) / pieces;
          const double w = gauss_w[g] / (2.0 * pieces);
          const double t = lo[i] + (hi[i] - lo[i]) * x;
          const double v = v0[i] + d[i] * t;
          const double r = v / vs[i];
          bump += w * (std::exp(-(r * r)) * std::tanh(v / eps));
        }
      }
      bump = bump * (hi[i] - lo[i]);
      out[i] = coulomb[i] * tanh_mean(v0[i] / eps, v1[i] / eps) + (stat[i] - coulomb[i]) * bump;
    }
  }
};

// --- model terms (core/dynamics/model.py RobotModel.sample_terms) ------------------------------------

class Dynamics {
 public:
  explicit Dynamics(const std::string& text) {
    model_.loadFromString(text);
    data_ = std::make_unique<pinocchio::Data>(model_);
    n_ = model_.nv;
    M_.resize(n_, n_);
  }

  int n() const { return n_; }

  void set_gravity(const Array& g) {
    const double* x = data_of(g, 3, "gravity");
    model_.gravity.linear() = Eigen::Vector3d(x[0], x[1], x[2]);
  }

  // p = M(q) q_dot [N·m·s] and rigid = C^T(q, q_dot) q_dot - G(q) [N·m] at one state.
  void terms(const double* q, const double* v, double* p, double* rigid) {
    Eigen::Map<const Vec> qv(q, n_), vv(v, n_);
    pinocchio::crba(model_, *data_, qv);
    for (int j = 0; j < n_; ++j) {
      for (int i = 0; i < n_; ++i) M_(i, j) = i <= j ? data_->M(i, j) : data_->M(j, i);
    }
    const Mat& C = pinocchio::computeCoriolisMatrix(model_, *data_, qv, vv);
    const Vec& G = pinocchio::computeGeneralizedGravity(model_, *data_, qv);
    for (int i = 0; i < n_; ++i) {
      double ct = 0.0, mv = 0.0;
      for (int j = 0; j < n_; ++j) {
        ct += C(j, i) * v[j];
        mv += M_(i, j) * v[j];
      }
      rigid[i] = ct - G[i];
      p[i] = mv;
    }
  }

 private:
  pinocchio::Model model_;
  std::unique_ptr<pinocchio::Data> data_;
  int n_ = 0;
  Mat M_;
};

// --- implicit step (core/estimation/observers/implicit.py SignedPowerSum, _solve_one) -------------------

struct Term {
  double b, a, ab, ab2;
};
struct Bound {
  double log_a, inv_b, log_m_inv_b;
};

struct Element {
  double scale = 1.0;
  std::vector<Term> terms;
  std::vector<Bound> bounds;
  double log_m = 0.0;
  double cubic_tol = 0.0;
};

class SignedPowerSum {
 public:
  // x + a1 ⌊x⌋^b1 + a2 ⌊x⌋^b2 = c per element, as SignedPowerSum((a1, a2), (b1, b2), (n,)).
  void build(const Vec& a1, const Vec& a2, const Vec& b1, const Vec& b2) {
    const int n = static_cast<int>(a1.size());
    elements_.assign(n, Element());
    linear_ = true;
    for (int j = 0; j < n; ++j) {
      const double A[2] = {a1[j], a2[j]}, B[2] = {b1[j], b2[j]};
      double merged = 0.0;
      merged = (B[0] == 1.0 ? A[0] : 0.0) + (B[1] == 1.0 ? A[1] : 0.0);
      Element& e = elements_[j];
      e.scale = 1.0 + merged;
      std::vector<std::pair<double, double>> active;
      for (int k = 0; k < 2; ++k) {
        const double a = (B[k] == 1.0 ? 0.0 : A[k]) / e.scale;
        if (a > 0) active.emplace_back(a, B[k]);
      }
      if (!active.empty()) linear_ = false;
      e.log_m = std::log(double(active.size() + 1));
      double b_max = 1.0;
      for (auto& ab : active) {
        const double a = ab.first, b = ab.second;
        e.terms.push_back({b, a, a * b, a * b * b});
        e.bounds.push_back({std::log(a), 1.0 / b, e.log_m / b});
        b_max = std::max(b_max, b);
      }
      e.cubic_tol = std::pow(kRtol / (b_max * b_max), 1.0 / 3.0);
    }
  }

  void solve(const double* c, double* x, int n) const {
    if (linear_) {
      for (int j = 0; j < n; ++j) x[j] = c[j] / elements_[j].scale;
      return;
    }
    for (int j = 0; j < n; ++j) x[j] = solve_one(c[j], elements_[j]);
  }

 private:
  static double solve_one(double c, const Element& el) {
    const double t = std::fabs(c) / el.scale;
    if (el.terms.empty() || !(0.0 < t && t < INFINITY)) return t == 0.0 ? 0.0 : c / el.scale;
    const double log_t = std::log(t);
    double u_hi = log_t, u_lo = log_t - el.log_m;
    for (const Bound& bd : el.bounds) {
      double u_term = (log_t - bd.log_a) * bd.inv_b;
      if (u_term < u_hi) u_hi = u_term;
      u_term -= bd.log_m_inv_b;
      if (u_term < u_lo) u_lo = u_term;
    }
    if (u_hi < kLogTiny) return 0.0;
    if (u_lo < kLogTiny) u_lo = kLogTiny;
    const double tol = kRtol + kEps4 * (u_hi > -u_lo ? u_hi : -u_lo);
    double u = u_hi;
    for (int it = 0; it < kMaxIter; ++it) {
      const double y = std::exp(u);
      double g = y - t, d1 = y, d2 = y;
      for (const Term& tm : el.terms) {
        const double w = std::exp(tm.b * u);
        g += tm.a * w;
        d1 += tm.ab * w;
        d2 += tm.ab2 * w;
      }
      if (g > 0.0) {
        u_hi = u;
      } else if (g < 0.0) {
        u_lo = u;
      } else {
        break;
      }
      const double den = d1 * d1 - 0.5 * g * d2;
      double u_new = den > 0.0 ? u - g * d1 / den : kNaN;
      const bool halley = u_lo <= u_new && u_new <= u_hi;
      if (!halley) {
        u_new = u - g / d1;
        if (!(u_lo <= u_new && u_new <= u_hi)) u_new = 0.5 * (u_lo + u_hi);
      }
      const double du = u_new > u ? u_new - u : u - u_new;
      u = u_new;
      if (du <= tol || (halley && du <= el.cubic_tol)) break;
    }
    double y = std::exp(u);
    if (u > kPolishAbove || u < -kPolishAbove) {
      double f = y - t, df = 0.0;
      bool ok = true;
      for (const Term& tm : el.terms) {
        const double yb = std::pow(y, tm.b);
        if (!std::isfinite(yb)) ok = false;
        f += tm.a * yb;
        df += tm.ab * yb;
      }
      if (ok) {
        const double y_pol = y - f / (1.0 + df / y);
        if (0.0 < y_pol && y_pol < INFINITY) y = y_pol;
      }
    }
    return c > 0.0 ? y : -y;
  }

  std::vector<Element> elements_;
  bool linear_ = true;
};

// --- observers (core/estimation/observers/gmo.py, fto_momentum.py, base.PhiIntegral) ---------------------

class MomentumObserver {
 public:
  // kind 0: GMO (gains K0, theta); kind 1: momentum FTO (K1, K2, alpha, theta).
  MomentumObserver(std::shared_ptr<Dynamics> dyn, int kind)
      : dyn_(std::move(dyn)), kind_(kind), n_(dyn_->n()) {
    for (Vec* x : {&a_, &b_, &c_, &d_, &rigid_prev_, &v_prev_, &q_prev_, &p_, &rigid_,
                   &tau_hat_, &work_, &fmean_, &e_}) {
      x->setZero(n_);
    }
  }

  int n() const { return n_; }
  int kind() const { return kind_; }
  std::shared_ptr<Dynamics> dynamics() const { return dyn_; }
  Friction& friction() { return friction_; }

  // GMO: set_gains(K0, theta) keeping the estimate continuous (GMO._gains_changed).
  void set_gmo_gains(const Array& K0, const Array& theta) {
    Vec k0 = Eigen::Map<const Vec>(data_of(K0, n_, "K0"), n_);
    Vec th = Eigen::Map<const Vec>(data_of(theta, n_, "theta"), n_);
    if (initialized_ && kind_ == 0) {
      for (int i = 0; i < n_; ++i) a_[i] = a_[i] + b_[i] / k0_used_[i] - b_[i] / k0[i];
    }
    k0_used_ = k0;
    g1_ = k0;
    theta_ = th;
    h_cached_ = -1.0;
  }

  // FTO: set_gains(K1, K2, alpha, theta).
  void set_fto_gains(const Array& K1, const Array& K2, const Array& alpha, const Array& theta) {
    g1_ = Eigen::Map<const Vec>(data_of(K1, n_, "K1"), n_);
    g2_ = Eigen::Map<const Vec>(data_of(K2, n_, "K2"), n_);
    alpha1_ = Eigen::Map<const Vec>(data_of(alpha, n_, "alpha"), n_);
    theta_ = Eigen::Map<const Vec>(data_of(theta, n_, "theta"), n_);
    alpha2_.resize(n_);
    linear_ = true;
    for (int i = 0; i < n_; ++i) {
      alpha2_[i] = 2.0 * alpha1_[i] - 1.0;
      if (alpha1_[i] != 1.0) linear_ = false;
    }
    h_cached_ = -1.0;
  }

  // Observer._reset with its model terms: the state from (q, q_dot) and tau_d0.
  void reset_from(const double* q, const double* v, const double* tau_d0) {
    dyn_->terms(q, v, p_.data(), rigid_prev_.data());
    for (int i = 0; i < n_; ++i) {
      v_prev_[i] = v[i];
      q_prev_[i] = q[i];
    }
    if (kind_ == 0) {  // r = tau_d0, p_hat = p - tau_d0 / K0
      for (int i = 0; i < n_; ++i) {
        b_[i] = tau_d0[i];
        a_[i] = p_[i] - tau_d0[i] / g1_[i];
      }
    } else {  // z1 = p, z2 = tau_d0
      for (int i = 0; i < n_; ++i) {
        a_[i] = p_[i];
        b_[i] = tau_d0[i];
      }
    }
    tau_hat_ = b_;
    initialized_ = true;
  }

  // One interval of length h ending at (q, v) with the held torque tau.
  void step(const double* q, const double* v, const double* tau, double h) {
    dyn_->terms(q, v, p_.data(), rigid_.data());
    step_terms(p_.data(), rigid_.data(), v, tau, h);
    remember_q(q);
  }

  // The position of the last sample (step_terms has none; run_batch gives it here).
  void remember_q(const double* q) {
    for (int i = 0; i < n_; ++i) q_prev_[i] = q[i];
  }

  // A new model (a payload changed, Observer.set_payload): re-anchor the state at the last
  // sample, as GMO._rebase / MomentumFTO._rebase: p_hat or z1 shifted by the change of
  // p = M q_dot there (the estimate is kept), the integral restarted there with the new
  // model's C^T q_dot - G. From the next sample on the new model alone is used.
  void rebase(std::shared_ptr<Dynamics> dyn) {
    if (dyn->n() != n_) throw std::invalid_argument("rebase: the new model has another n");
    if (initialized_) {
      Vec p_old(n_), r_old(n_), p_new(n_);
      dyn_->terms(q_prev_.data(), v_prev_.data(), p_old.data(), r_old.data());
      dyn->terms(q_prev_.data(), v_prev_.data(), p_new.data(), rigid_prev_.data());
      for (int i = 0; i < n_; ++i) a_[i] = a_[i] + (p_new[i] - p_old[i]);
    }
    dyn_ = std::move(dyn);
  }

  // The same from precomputed terms p, rigid of the sample.
  void step_terms(const double* p, const double* rigid, const double* v, const double* tau,
                  double h) {
    coefficients(h);
    friction_.mean(v_prev_.data(), v, fmean_.data(), n_);
    double* phi = work_.data();
    for (int i = 0; i < n_; ++i) {
      phi[i] = 0.5 * h * (rigid_prev_[i] + rigid[i]) - h * fmean_[i];
      rigid_prev_[i] = rigid[i];
      v_prev_[i] = v[i];
    }
    if (kind_ == 0) {
      for (int i = 0; i < n_; ++i) {  // GMO: a = p_hat, b = r; c_ = h_lag, d_ = h_theta
        const double predicted = a_[i] + h * tau[i] + phi[i] + c_[i] * b_[i];
        const double r = g1_[i] * (p[i] - predicted) / den_[i];
        a_[i] = predicted + d_[i] * r;
        b_[i] = r;
      }
    } else {
      for (int i = 0; i < n_; ++i) {  // FTO: a = z1, b = z2; c_ = h K2
        work_[i] = p[i] - a_[i] - h * tau[i] - phi[i] - h * b_[i];
      }
      solver_.solve(work_.data(), e_.data(), n_);
      for (int i = 0; i < n_; ++i) {
        const double e = e_[i];
        const double s = linear_ ? e : std::copysign(std::pow(std::fabs(e), alpha2_[i]), e);
        b_[i] = b_[i] + c_[i] * s;
        a_[i] = p[i] - e;
      }
    }
    tau_hat_ = b_;
  }

  const Vec& tau_hat() const { return tau_hat_; }
  const Vec& state_a() const { return a_; }
  const Vec& state_b() const { return b_; }
  bool initialized() const { return initialized_; }

 private:
  void coefficients(double h) {
    if (h == h_cached_) return;
    h_cached_ = h;
    if (kind_ == 0) {
      den_.resize(n_);
      for (int i = 0; i < n_; ++i) {
        c_[i] = h * (1.0 - theta_[i]);
        d_[i] = h * theta_[i];
        den_[i] = 1.0 + theta_[i] * g1_[i] * h;
      }
    } else {
      Vec a1(n_), a2(n_);
      for (int i = 0; i < n_; ++i) {
        c_[i] = h * g2_[i];
        a1[i] = h * g1_[i];
        a2[i] = theta_[i] * h * h * g2_[i];
      }
      solver_.build(a1, a2, alpha1_, alpha2_);
    }
  }

  std::shared_ptr<Dynamics> dyn_;
  int kind_;
  int n_;
  Friction friction_;
  Vec g1_, g2_, theta_, alpha1_, alpha2_, k0_used_;
  bool linear_ = true;
  double h_cached_ = -1.0;
  Vec c_, d_, den_;
  SignedPowerSum solver_;
  Vec a_, b_;                 // GMO: p_hat, r; FTO: z1, z2
  Vec rigid_prev_, v_prev_, q_prev_;   // PhiIntegral's memory of the previous sample
  Vec p_, rigid_, tau_hat_, work_, fmean_, e_;
  bool initialized_ = false;
};

// --- collision detector (core/estimation/collision.py) ---------------------------------------------------

class Detector {
 public:
  explicit Detector(int n) : n_(n) { reset(); }

  void set_thresholds(const Array& contact, const Array& collision, double ratio,
                      double min_duration) {
    contact_thr_ = Eigen::Map<const Vec>(data_of(contact, n_, "contact"), n_);
    collision_thr_ = Eigen::Map<const Vec>(data_of(collision, n_, "collision"), n_);
    ratio_ = ratio;
    min_duration_ = min_duration;
  }

  // CollisionDetector.reset: clear the latch, both levels, the timers and the last time.
  void reset() {
    c_since_.assign(n_, kNaN);
    k_since_.assign(n_, kNaN);
    c_active_.assign(n_, 0);
    k_active_.assign(n_, 0);
    latched_.assign(n_, 0);
    has_last_ = false;
    last_t_ = 0.0;
    quiet_ = true;
    contact_ = collision_ = false;
    contact_joints_.clear();
    collision_joints_.clear();
    isolated_ = -1;
    first_time_ = collision_time_ = kNaN;
    ++version_;
  }

  // CollisionDetector.new_stream: the levels' timers and the time restart; the latch stays.
  void new_stream() {
    c_since_.assign(n_, kNaN);
    k_since_.assign(n_, kNaN);
    c_active_.assign(n_, 0);
    k_active_.assign(n_, 0);
    has_last_ = false;
    quiet_ = true;
    update_state(0.0, false);
  }

  // Returns 0, or 1 for a time before the last one, 2 for a non-finite input.
  int update(double t, const double* tau) {
    if (!std::isfinite(t)) return 2;
    if (has_last_ && t < last_t_) return 1;
    if (!all_finite(tau, n_)) return 2;
    bool below = true;
    for (int i = 0; i < n_; ++i) {
      if (!(std::fabs(tau[i]) <= contact_thr_[i])) {
        below = false;
        break;
      }
    }
    if (quiet_ && below) {
      last_t_ = t;
      has_last_ = true;
      return 0;
    }
    bool any_since = false, any_active = false;
    for (int i = 0; i < n_; ++i) {
      const double mag = std::fabs(tau[i]);
      level(t, mag, contact_thr_[i], c_since_[i], c_active_[i]);
      level(t, mag, collision_thr_[i], k_since_[i], k_active_[i]);
      if (k_active_[i]) latched_[i] = 1;
      any_active = any_active || c_active_[i] || k_active_[i];
      any_since = any_since || !std::isnan(c_since_[i]) || !std::isnan(k_since_[i]);
    }
    last_t_ = t;
    has_last_ = true;
    quiet_ = !any_active && !any_since;
    update_state(t, true);
    return 0;
  }

  bool contact() const { return contact_; }
  bool collision() const { return collision_; }
  std::uint64_t version() const { return version_; }

  py::tuple state() const {
    py::object iso = isolated_ < 0 ? py::object(py::none()) : py::object(py::int_(isolated_));
    auto opt = [](double x) {
      return std::isnan(x) ? py::object(py::none()) : py::object(py::float_(x));
    };
    return py::make_tuple(contact_, collision_, contact_joints_, collision_joints_, iso,
                          opt(first_time_), opt(collision_time_));
  }

  // The Python detector's internals, for the reference-equality test.
  py::tuple internals() const {
    auto flags = [](const std::vector<char>& x) { return std::vector<bool>(x.begin(), x.end()); };
    return py::make_tuple(c_since_, k_since_, flags(c_active_), flags(k_active_), flags(latched_),
                          quiet_,
                          has_last_ ? py::object(py::float_(last_t_)) : py::object(py::none()));
  }

 private:
  void level(double t, double mag, double thr, double& since, char& active) const {
    const bool above = mag > thr;
    since = above ? (std::isnan(since) ? t : since) : kNaN;
    const bool confirmed = above && (t - since >= min_duration_ - kTimeEps);
    const bool released = mag < ratio_ * thr;
    active = (active || confirmed) && !released;
  }

  void update_state(double t, bool stamp_times) {
    std::vector<int> cj, kj;
    for (int i = 0; i < n_; ++i) {
      if (c_active_[i]) cj.push_back(i);
      if (latched_[i]) kj.push_back(i);
    }
    const bool contact = !cj.empty(), collision = !kj.empty();
    const int isolated = collision ? kj.back() : (contact ? cj.back() : -1);
    double first = first_time_, coll_t = collision_time_;
    if (stamp_times && std::isnan(first) && (contact || collision)) first = t;
    if (stamp_times && std::isnan(coll_t) && collision) coll_t = t;
    // Python builds a new CollisionState on every update outside the fast path.
    contact_ = contact;
    collision_ = collision;
    contact_joints_ = cj;
    collision_joints_ = kj;
    isolated_ = isolated;
    first_time_ = first;
    collision_time_ = coll_t;
    ++version_;
  }

  int n_;
  Vec contact_thr_, collision_thr_;
  double ratio_ = 0.8, min_duration_ = 0.002;
  std::vector<double> c_since_, k_since_;
  std::vector<char> c_active_, k_active_, latched_;  // bool, addressable
  bool has_last_ = false, quiet_ = true;
  double last_t_ = 0.0;
  bool contact_ = false, collision_ = false;
  std::vector<int> contact_joints_, collision_joints_;
  int isolated_ = -1;
  double first_time_ = kNaN, collision_time_ = kNaN;
  std::uint64_t version_ = 0;
};

// --- Python-facing helpers -------------------------------------------------------------------

void set_friction(MomentumObserver& obs, int model, double eps, const Array& coulomb,
                  const Array& viscous, const Array& stat, const Array& vs, const Array& phi1,
                  const Array& phi2, const Array& phi3, const Array& offset,
                  const Array& sigmoid0, bool has_offset, const Array& gauss_x,
                  const Array& gauss_w) {
  const int n = obs.n();
  Friction& f = obs.friction();
  auto vec = [n](const Array& a, const char* name) {
    return Vec(Eigen::Map<const Vec>(data_of(a, n, name), n));
  };
  f.model = model;
  f.eps = eps;
  f.coulomb = vec(coulomb, "coulomb");
  f.viscous = vec(viscous, "viscous");
  f.stat = vec(stat, "static");
  f.vs = vec(vs, "stribeck_velocity");
  f.phi1 = vec(phi1, "phi1");
  f.phi2 = vec(phi2, "phi2");
  f.phi3 = vec(phi3, "phi3");
  f.offset = vec(offset, "offset");
  f.sigmoid0 = vec(sigmoid0, "sigmoid0");
  f.has_offset = has_offset;
  const double* gx = data_of(gauss_x, 4, "gauss_x");
  const double* gw = data_of(gauss_w, 4, "gauss_w");
  f.gauss_x.assign(gx, gx + 4);
  f.gauss_w.assign(gw, gw + 4);
}

// One sample from Python objects: the estimate as a new array, or None when an input is not
// a finite float64 vector of length n or h is not a finite float > 0 (nothing changed).
// With a detector, also its update at time t; then (estimate, code) with code 0, 2 (time
// before the last) or 3 (non-finite estimate; the observer has stepped, as in Python).
py::object update_py(MomentumObserver& obs, Detector* det, py::handle q, py::handle v,
                     py::handle tau, py::handle h_obj, double t) {
  const int n = obs.n();
  const double* qp = vector_ptr(q, n);
  const double* vp = vector_ptr(v, n);
  const double* tp = vector_ptr(tau, n);
  if (qp == nullptr || vp == nullptr || tp == nullptr || !PyFloat_Check(h_obj.ptr())) {
    return py::none();
  }
  const double h = PyFloat_AS_DOUBLE(h_obj.ptr());
  if (!(0.0 < h && h < INFINITY) || !all_finite(qp, n) || !all_finite(vp, n) ||
      !all_finite(tp, n)) {
    return py::none();
  }
  if (!obs.initialized()) {
    std::vector<double> zero(n, 0.0);
    obs.reset_from(qp, vp, zero.data());
  } else {
    obs.step(qp, vp, tp, h);
  }
  py::array_t<double> out(n);
  const Vec& th = obs.tau_hat();
  std::copy(th.data(), th.data() + n, out.mutable_data());
  if (det == nullptr) return std::move(out);
  const int code = det->update(t, th.data());
  return py::make_tuple(out, code == 0 ? 0 : (code == 1 ? 2 : 3));
}

// Stream actions of a batch (estimation.run_stream): per state 0 skip, 1 (re)initialise the
// observer, 2 step; a detector flag per state: 1 new stream (restart), 2 reset (unlatch).
py::tuple run_batch(MomentumObserver& obs, Detector& det, const Array& P, const Array& R,
                    const Array& Q, const Array& V, const Array& TAU,
                    const py::array_t<std::int8_t>& action,
                    const py::array_t<std::int8_t>& det_flag, const Array& H, const Array& T,
                    bool precomputed) {
  const int n = obs.n();
  const py::ssize_t N = action.shape(0);
  auto check2 = [N, n](const Array& a, const char* name) {
    if (a.ndim() != 2 || a.shape(0) != N || a.shape(1) != n) {
      throw std::invalid_argument(std::string(name) + ": expected shape (N, n)");
    }
    return a.data();
  };
  const double* q = check2(Q, "q");
  const double* v = check2(V, "v");
  const double* tau = check2(TAU, "tau");
  const double* p = precomputed ? check2(P, "p") : nullptr;
  const double* r = precomputed ? check2(R, "rigid") : nullptr;
  if (H.shape(0) != N || T.shape(0) != N || det_flag.shape(0) != N) {
    throw std::invalid_argument("h, t, det_flag: expected length N");
  }
  const double* h = H.data();
  const double* t = T.data();
  const std::int8_t* act = action.data();
  const std::int8_t* dflag = det_flag.data();
  py::array_t<double> tau_hat({N, static_cast<py::ssize_t>(n)});
  py::array_t<bool> contact(N), collision(N);
  double* th = tau_hat.mutable_data();
  bool* con = contact.mutable_data();
  bool* col = collision.mutable_data();
  std::vector<double> zero(n, 0.0);
  py::ssize_t k = 0;
  int error = 0;
  {
    py::gil_scoped_release release;
    for (; k < N; ++k) {
      const py::ssize_t o = k * n;
      if (dflag[k] == 2) det.reset();
      if (dflag[k] == 1) det.new_stream();
      if (act[k] == 0) {
        for (int i = 0; i < n; ++i) th[o + i] = kNaN;
      } else {
        if (act[k] == 1) {
          obs.reset_from(q + o, v + o, zero.data());
        } else if (precomputed) {
          obs.step_terms(p + o, r + o, v + o, tau + o, h[k]);
          obs.remember_q(q + o);
        } else {
          obs.step(q + o, v + o, tau + o, h[k]);
        }
        const Vec& est = obs.tau_hat();
        for (int i = 0; i < n; ++i) th[o + i] = est[i];
        const int code = det.update(t[k], est.data());
        if (code != 0) {
          error = code;
          break;
        }
      }
      con[k] = det.contact();
      col[k] = det.collision();
    }
  }
  return py::make_tuple(tau_hat, contact, collision, k, error);
}

// p and rigid of every state of a recording (the terms the observers share).
py::tuple terms_batch(Dynamics& dyn, const Array& Q, const Array& V) {
  const int n = dyn.n();
  if (Q.ndim() != 2 || Q.shape(1) != n || V.ndim() != 2 || V.shape(0) != Q.shape(0) ||
      V.shape(1) != n) {
    throw std::invalid_argument("q, v: expected shape (N, n)");
  }
  const py::ssize_t N = Q.shape(0);
  py::array_t<double> P({N, static_cast<py::ssize_t>(n)}), R({N, static_cast<py::ssize_t>(n)});
  const double* q = Q.data();
  const double* v = V.data();
  double* p = P.mutable_data();
  double* r = R.mutable_data();
  {
    py::gil_scoped_release release;
    for (py::ssize_t k = 0; k < N; ++k) dyn.terms(q + k * n, v + k * n, p + k * n, r + k * n);
  }
  return py::make_tuple(P, R);
}

}  // namespace

PYBIND11_MODULE(_kernel, m) {
  m.doc() = "Compiled per-sample kernel of the momentum observers (see core/estimation/kernel/__init__.py)";
  py::class_<Dynamics, std::shared_ptr<Dynamics>>(m, "Dynamics")
      .def(py::init<const std::string&>())
      .def_property_readonly("n", &Dynamics::n)
      .def("set_gravity", &Dynamics::set_gravity)
      .def("terms", [](Dynamics& d, const Array& q, const Array& v) {
        const int n = d.n();
        py::array_t<double> p(n), r(n);
        d.terms(data_of(q, n, "q"), data_of(v, n, "v"), p.mutable_data(), r.mutable_data());
        return py::make_tuple(p, r);
      })
      // A copy shares the model (immutable here) and its workspace: the terms are computed
      // afresh on every call, so sharing is safe within one thread.
      .def("__copy__", [](std::shared_ptr<Dynamics> d) { return d; })
      .def("__deepcopy__", [](std::shared_ptr<Dynamics> d, py::dict) { return d; });
  py::class_<MomentumObserver>(m, "MomentumObserver")
      .def(py::init<std::shared_ptr<Dynamics>, int>())
      .def_property_readonly("n", &MomentumObserver::n)
      .def_property_readonly("initialized", &MomentumObserver::initialized)
      .def("set_gmo_gains", &MomentumObserver::set_gmo_gains)
      .def("set_fto_gains", &MomentumObserver::set_fto_gains)
      .def("set_friction", &set_friction)
      .def("rebase", &MomentumObserver::rebase)
      .def("reset", [](MomentumObserver& o, const Array& q, const Array& v, const Array& tau_d0) {
        const int n = o.n();
        o.reset_from(data_of(q, n, "q"), data_of(v, n, "v"), data_of(tau_d0, n, "tau_d0"));
      })
      .def("tau_hat", [](const MomentumObserver& o) { return to_array(o.tau_hat()); })
      .def("state", [](const MomentumObserver& o) {
        return py::make_tuple(to_array(o.state_a()), to_array(o.state_b()));
      })
      .def("__copy__", [](const MomentumObserver& o) { return MomentumObserver(o); })
      .def("__deepcopy__", [](const MomentumObserver& o, py::dict) {
        return MomentumObserver(o);
      });
  py::class_<Detector>(m, "Detector")
      .def(py::init<int>())
      .def("set_thresholds", &Detector::set_thresholds)
      .def("reset", &Detector::reset)
      .def("new_stream", &Detector::new_stream)
      .def("update", [](Detector& d, double t, const Array& tau) {
        return d.update(t, tau.data());
      })
      .def_property_readonly("version", &Detector::version)
      .def("state", &Detector::state)
      .def("internals", &Detector::internals)
      .def("__copy__", [](const Detector& d) { return Detector(d); })
      .def("__deepcopy__", [](const Detector& d, py::dict) { return Detector(d); });
  m.def("update", &update_py, py::arg("observer"), py::arg("detector").none(true),
        py::arg("q"), py::arg("v"), py::arg("tau"), py::arg("h"), py::arg("t") = 0.0);
  m.def("run_batch", &run_batch);
  m.def("terms_batch", &terms_batch);
}
