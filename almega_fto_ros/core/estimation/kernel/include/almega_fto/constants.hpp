// The numerical constants the kernel shares with the Python reference.
//
// They are defined once, in the Python modules named beside each field, and given to the
// kernel when a C++ object is built (bindings: ``Constants``); the C++ has no copy of them.

#pragma once

#include <array>

namespace almega_fto {

struct Constants {
  // core/dynamics/friction.py
  double short_step = 0.0;         // SHORT_STEP: shorter scaled steps take the midpoint rule
  double stribeck_reach = 0.0;     // STRIBECK_REACH: |q_dot| < reach v_s is integrated
  int stribeck_max_pieces = 1;     // STRIBECK_MAX_PIECES
  std::array<double, 4> gauss_x{};  // GAUSS_X, GAUSS_W: 4-point Gauss-Legendre on [-1, 1]
  std::array<double, 4> gauss_w{};
  // core/estimation/observers/implicit.py
  double rtol = 0.0;               // RTOL: relative tolerance of the implicit solve
  int max_iter = 1;                // MAX_ITER
  double polish_above = 0.0;       // POLISH_ABOVE: |ln y| beyond which a polish step is taken
  double eps4 = 0.0;               // EPS4: four units of roundoff
  double log_tiny = 0.0;           // LOG_TINY: log of the smallest positive double
  // core/estimation/collision.py
  double time_eps = 0.0;           // TIME_EPS: tolerance of the min_duration comparison [s]
};

}  // namespace almega_fto
