// The friction models and their exact mean over a sample interval
// (core/dynamics/friction.py, Friction.interval_mean), in the Python's order of operations.

#pragma once

#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <vector>

#include "constants.hpp"

namespace almega_fto {

// friction.FRICTION_MODELS, by name in the bindings.
enum class FrictionModel { kCoulombViscous, kStribeck, kSigmoid };

namespace detail {

inline const double kLn2 = std::log(2.0);

inline double tanh_mean(double a, double b, double short_step) {
  const double d = b - a;
  if (std::fabs(d) < short_step) {
    const double t = std::tanh(0.5 * (a + b));
    return t + -2.0 * t * (1.0 - t * t) * d * d / 24.0;
  }
  const double fa = std::fabs(a), fb = std::fabs(b);
  return ((fb + std::log1p(std::exp(-2.0 * fb)) - kLn2) -
          (fa + std::log1p(std::exp(-2.0 * fa)) - kLn2)) / d;
}

inline double logistic(double x) { return 0.5 * (1.0 + std::tanh(0.5 * x)); }

inline double softplus(double x) { return std::max(x, 0.0) + std::log1p(std::exp(-std::fabs(x))); }

inline double logistic_curvature(double x) {
  const double s = logistic(x);
  return s * (1.0 - s) * (1.0 - 2.0 * s);
}

// friction._mean_of for the logistic function, one element.
inline double logistic_mean(double x0, double x1, double short_step) {
  const double d = x1 - x0;
  const double mid = 0.5 * (x0 + x1);
  if (std::fabs(d) < short_step) return logistic(mid) + logistic_curvature(mid) * d * d / 24.0;
  return (softplus(x1) - softplus(x0)) / d;
}

}  // namespace detail

struct Friction {
  FrictionModel model = FrictionModel::kCoulombViscous;
  double eps = 0.01;
  Eigen::VectorXd coulomb, viscous, stat, vs, phi1, phi2, phi3, offset;
  Eigen::VectorXd sigmoid_at_zero;  // Friction.sigmoid_at_zero
  bool has_offset = false;
  Constants k;

  // Friction.torque: tau_f(q_dot) [N·m] at joint velocities v [rad/s] (the plant's friction).
  void torque(const double* v, double* out, int n) const {
    if (model == FrictionModel::kCoulombViscous) {
      for (int i = 0; i < n; ++i) out[i] = coulomb[i] * std::tanh(v[i] / eps) + viscous[i] * v[i];
    } else if (model == FrictionModel::kStribeck) {
      for (int i = 0; i < n; ++i) {
        const double r = v[i] / vs[i];
        const double level = coulomb[i] + (stat[i] - coulomb[i]) * std::exp(-(r * r));
        out[i] = level * std::tanh(v[i] / eps) + viscous[i] * v[i];
      }
    } else {
      for (int i = 0; i < n; ++i) {
        out[i] = phi1[i] / (1.0 + std::exp(-phi2[i] * (v[i] + phi3[i]))) - sigmoid_at_zero[i] +
                 viscous[i] * v[i];
      }
    }
    if (has_offset) {
      for (int i = 0; i < n; ++i) out[i] = out[i] + offset[i];
    }
  }

  // Friction.interval_mean: the mean of tau_f along the velocity path v0 -> v1 [N·m].
  void mean(const double* v0, const double* v1, double* out, int n) const {
    if (model == FrictionModel::kCoulombViscous) {
      for (int i = 0; i < n; ++i) {
        out[i] = coulomb[i] * detail::tanh_mean(v0[i] / eps, v1[i] / eps, k.short_step);
      }
    } else if (model == FrictionModel::kStribeck) {
      stribeck(v0, v1, out, n);
    } else {
      for (int i = 0; i < n; ++i) {
        const double a = phi2[i];
        out[i] = phi1[i] * detail::logistic_mean(a * (v0[i] + phi3[i]), a * (v1[i] + phi3[i]),
                                                 k.short_step) -
                 sigmoid_at_zero[i];
      }
    }
    for (int i = 0; i < n; ++i) {
      out[i] = out[i] + viscous[i] * 0.5 * (v0[i] + v1[i]);
      if (has_offset) out[i] = out[i] + offset[i];
    }
  }

 private:
  void stribeck(const double* v0, const double* v1, double* out, int n) const {
    std::vector<double> d(n), lo(n), hi(n);
    double inside_max = 0.0, vs_min = vs.minCoeff();
    for (int i = 0; i < n; ++i) {
      d[i] = v1[i] - v0[i];
      const bool moving = d[i] != 0.0;
      const double step = moving ? d[i] : 1.0;
      const double reach = k.stribeck_reach * vs[i];
      const double ta = (-reach - v0[i]) / step, tb = (reach - v0[i]) / step;
      lo[i] = moving ? std::clamp(std::min(ta, tb), 0.0, 1.0) : 0.0;
      hi[i] = moving ? std::clamp(std::max(ta, tb), 0.0, 1.0) : 1.0;
      const double inside = std::fabs(d[i]) * (hi[i] - lo[i]);
      if (i == 0 || inside > inside_max) inside_max = inside;
    }
    double raw = std::ceil(inside_max / (0.5 * std::min(eps, vs_min)));
    const int pieces = static_cast<int>(std::clamp(raw, 1.0, double(k.stribeck_max_pieces)));
    for (int i = 0; i < n; ++i) {
      double bump = 0.0;
      for (int p = 0; p < pieces; ++p) {
        for (int g = 0; g < 4; ++g) {
          const double x = (p + 0.5 * (k.gauss_x[g] + 1.0)) / pieces;
          const double w = k.gauss_w[g] / (2.0 * pieces);
          const double t = lo[i] + (hi[i] - lo[i]) * x;
          const double v = v0[i] + d[i] * t;
          const double r = v / vs[i];
          bump += w * (std::exp(-(r * r)) * std::tanh(v / eps));
        }
      }
      bump = bump * (hi[i] - lo[i]);
      out[i] = coulomb[i] * detail::tanh_mean(v0[i] / eps, v1[i] / eps, k.short_step) +
               (stat[i] - coulomb[i]) * bump;
    }
  }
};

}  // namespace almega_fto
