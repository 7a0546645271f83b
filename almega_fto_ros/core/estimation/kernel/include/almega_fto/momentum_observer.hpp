// The momentum observers' sample: the GMO (core/estimation/observers/gmo.py, eq. (5)-(9)) and
// the momentum FTO (fto_momentum.py, eq. (24)-(25)) with the interval integral of phi
// (base.PhiIntegral). The schemes and their reasons are documented in those modules.

#pragma once

#include <Eigen/Core>

#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>

#include "constants.hpp"
#include "dynamics.hpp"
#include "friction.hpp"
#include "signed_power_sum.hpp"

namespace almega_fto {

enum class ObserverKind { kGMO, kMomentumFTO };

class MomentumObserver {
 public:
  MomentumObserver(std::shared_ptr<Dynamics> dyn, ObserverKind kind, const Constants& k)
      : dyn_(std::move(dyn)), kind_(kind), n_(dyn_->n()), k_(k) {
    for (Eigen::VectorXd* x : {&a_, &b_, &c_, &d_, &rigid_prev_, &v_prev_, &q_prev_, &p_,
                               &rigid_,
                               &tau_hat_, &work_, &fmean_, &e_, &g1_, &g2_, &theta_, &alpha1_,
                               &alpha2_, &k0_used_}) {
      x->setZero(n_);
    }
    for (Eigen::VectorXd* x : {&friction_.coulomb, &friction_.viscous, &friction_.stat,
                               &friction_.phi1, &friction_.phi3, &friction_.offset,
                               &friction_.sigmoid_at_zero}) {
      x->setZero(n_);
    }
    friction_.vs.setConstant(n_, 0.1);
    friction_.phi2.setOnes(n_);
    friction_.k = k;
  }

  int n() const { return n_; }
  ObserverKind kind() const { return kind_; }
  const std::shared_ptr<Dynamics>& dynamics() const { return dyn_; }
  bool initialized() const { return initialized_; }

  // The model's friction (its constants are the observer's).
  void set_friction(Friction f) {
    for (const auto& x : {std::make_pair(&f.coulomb, "coulomb"), {&f.viscous, "viscous"},
                          {&f.stat, "static"}, {&f.vs, "stribeck_velocity"}, {&f.phi1, "phi1"},
                          {&f.phi2, "phi2"}, {&f.phi3, "phi3"}, {&f.offset, "offset"},
                          {&f.sigmoid_at_zero, "sigmoid_at_zero"}}) {
      check(*x.first, x.second);
    }
    f.k = k_;
    friction_ = std::move(f);
  }

  // GMO gains K0 [1/s], theta [-], keeping the estimate continuous (GMO._gains_changed).
  void set_gmo_gains(const Eigen::VectorXd& K0, const Eigen::VectorXd& theta) {
    require(ObserverKind::kGMO, "set_gmo_gains");
    check(K0, "K0");
    check(theta, "theta");
    if (initialized_) {
      for (int i = 0; i < n_; ++i) a_[i] = a_[i] + b_[i] / k0_used_[i] - b_[i] / K0[i];
    }
    k0_used_ = K0;
    g1_ = K0;
    theta_ = theta;
    h_cached_ = -1.0;
  }

  // Momentum FTO gains K1, K2, alpha, theta (MomentumFTO.set_gains).
  void set_fto_gains(const Eigen::VectorXd& K1, const Eigen::VectorXd& K2,
                     const Eigen::VectorXd& alpha, const Eigen::VectorXd& theta) {
    require(ObserverKind::kMomentumFTO, "set_fto_gains");
    check(K1, "K1");
    check(K2, "K2");
    check(alpha, "alpha");
    check(theta, "theta");
    g1_ = K1;
    g2_ = K2;
    alpha1_ = alpha;
    theta_ = theta;
    linear_ = true;
    for (int i = 0; i < n_; ++i) {
      alpha2_[i] = 2.0 * alpha1_[i] - 1.0;
      if (alpha1_[i] != 1.0) linear_ = false;
    }
    h_cached_ = -1.0;
  }

  // Observer.reset with its model terms: the state from (q, q_dot) and tau_d0.
  void reset(const double* q, const double* v, const double* tau_d0) {
    dyn_->terms(q, v, p_.data(), rigid_prev_.data());
    for (int i = 0; i < n_; ++i) {
      v_prev_[i] = v[i];
      q_prev_[i] = q[i];
    }
    if (kind_ == ObserverKind::kGMO) {  // r = tau_d0, p_hat = p - tau_d0 / K0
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
      Eigen::VectorXd p_old(n_), r_old(n_), p_new(n_);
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
    if (kind_ == ObserverKind::kGMO) {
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

  // The estimate tau_hat_d [N·m].
  const Eigen::VectorXd& tau_hat() const { return tau_hat_; }
  // GMO: p_hat [N·m·s]; FTO: z1 [N·m·s].
  const Eigen::VectorXd& state_a() const { return a_; }
  // GMO: r [N·m]; FTO: z2 [N·m].
  const Eigen::VectorXd& state_b() const { return b_; }

 private:
  void check(const Eigen::VectorXd& x, const char* name) const {
    if (x.size() != n_) {
      throw std::invalid_argument(std::string(name) + ": expected a vector of length " +
                                  std::to_string(n_));
    }
  }

  void require(ObserverKind kind, const char* what) const {
    if (kind != kind_) throw std::invalid_argument(std::string(what) + ": another observer kind");
  }

  void coefficients(double h) {
    if (h == h_cached_) return;
    h_cached_ = h;
    if (kind_ == ObserverKind::kGMO) {
      den_.resize(n_);
      for (int i = 0; i < n_; ++i) {
        c_[i] = h * (1.0 - theta_[i]);
        d_[i] = h * theta_[i];
        den_[i] = 1.0 + theta_[i] * g1_[i] * h;
      }
    } else {
      Eigen::VectorXd a1(n_), a2(n_);
      for (int i = 0; i < n_; ++i) {
        c_[i] = h * g2_[i];
        a1[i] = h * g1_[i];
        a2[i] = theta_[i] * h * h * g2_[i];
      }
      solver_.build(a1, a2, alpha1_, alpha2_, k_);
    }
  }

  std::shared_ptr<Dynamics> dyn_;
  ObserverKind kind_;
  int n_;
  Constants k_;
  Friction friction_;
  Eigen::VectorXd g1_, g2_, theta_, alpha1_, alpha2_, k0_used_;
  bool linear_ = true;
  double h_cached_ = -1.0;
  Eigen::VectorXd c_, d_, den_;
  SignedPowerSum solver_;
  Eigen::VectorXd a_, b_;                 // GMO: p_hat, r; FTO: z1, z2
  Eigen::VectorXd rigid_prev_, v_prev_, q_prev_;  // PhiIntegral's memory of the last sample
  Eigen::VectorXd p_, rigid_, tau_hat_, work_, fmean_, e_;
  bool initialized_ = false;
};

}  // namespace almega_fto
