// The implicit finite-time step's scalar equation per joint
// (core/estimation/observers/implicit.py, SignedPowerSum and _solve_one):
// x + a1 ⌊x⌋^b1 + a2 ⌊x⌋^b2 = c, solved by safeguarded Halley in u = ln |x|.

#pragma once

#include <Eigen/Core>

#include <cmath>
#include <limits>
#include <utility>
#include <vector>

#include "constants.hpp"

namespace almega_fto {

class SignedPowerSum {
 public:
  // As SignedPowerSum((a1, a2), (b1, b2), (n,)).
  void build(const Eigen::VectorXd& a1, const Eigen::VectorXd& a2, const Eigen::VectorXd& b1,
             const Eigen::VectorXd& b2, const Constants& k) {
    k_ = k;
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
      for (int i = 0; i < 2; ++i) {
        const double a = (B[i] == 1.0 ? 0.0 : A[i]) / e.scale;
        if (a > 0) active.emplace_back(a, B[i]);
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
      e.cubic_tol = std::pow(k_.rtol / (b_max * b_max), 1.0 / 3.0);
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

  double solve_one(double c, const Element& el) const {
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
    if (u_hi < k_.log_tiny) return 0.0;
    if (u_lo < k_.log_tiny) u_lo = k_.log_tiny;
    const double tol = k_.rtol + k_.eps4 * (u_hi > -u_lo ? u_hi : -u_lo);
    double u = u_hi;
    for (int it = 0; it < k_.max_iter; ++it) {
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
      double u_new = den > 0.0 ? u - g * d1 / den : std::numeric_limits<double>::quiet_NaN();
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
    if (u > k_.polish_above || u < -k_.polish_above) {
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
  Constants k_;
};

}  // namespace almega_fto
