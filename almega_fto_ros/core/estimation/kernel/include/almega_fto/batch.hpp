// A whole recording in one call: the observer and the detector over the states the stream
// rules decided (core/estimation/stream.py, EstimationStream.plan), and the model terms of
// every state (shared by the candidates of a tuning grid).

#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include "detector.hpp"
#include "dynamics.hpp"
#include "momentum_observer.hpp"

namespace almega_fto {

// Row-major (N, n) tables and (N,) columns of a recording, and where the outputs go.
struct BatchInputs {
  std::ptrdiff_t N = 0;
  const double* q = nullptr;       // [rad]
  const double* v = nullptr;       // [rad/s]
  const double* tau = nullptr;     // [N·m]
  const double* p = nullptr;       // precomputed M q_dot [N·m·s], or nullptr
  const double* rigid = nullptr;   // precomputed C^T q_dot - G [N·m], or nullptr
  const bool* initialise = nullptr;  // the state (re)starts the observer
  const bool* step = nullptr;        // the state updates it over h
  const bool* new_stream = nullptr;  // the detector starts a new stream first
  const double* h = nullptr;       // the observer's step [s]
  const double* t = nullptr;       // the detector's time [s]
};

struct BatchOutputs {
  double* tau_hat = nullptr;  // (N, n) [N·m], NaN where the state is not used
  bool* contact = nullptr;    // (N,)
  bool* collision = nullptr;  // (N,)
};

// Returns the number of states done: N, or the index of the state whose estimate the
// detector refused (not finite), which is then the last one written.
inline std::ptrdiff_t run_batch(MomentumObserver& obs, Detector& det, const BatchInputs& in,
                                const BatchOutputs& out, DetectorResult* refused) {
  const int n = obs.n();
  const std::vector<double> zero(n, 0.0);
  *refused = DetectorResult::kAccepted;
  for (std::ptrdiff_t k = 0; k < in.N; ++k) {
    const std::ptrdiff_t o = k * n;
    if (in.new_stream[k]) det.new_stream();
    if (!in.initialise[k] && !in.step[k]) {
      for (int i = 0; i < n; ++i) out.tau_hat[o + i] = std::numeric_limits<double>::quiet_NaN();
    } else {
      if (in.initialise[k]) {
        obs.reset(in.q + o, in.v + o, zero.data());
      } else if (in.p != nullptr) {
        obs.step_terms(in.p + o, in.rigid + o, in.v + o, in.tau + o, in.h[k]);
        obs.remember_q(in.q + o);
      } else {
        obs.step(in.q + o, in.v + o, in.tau + o, in.h[k]);
      }
      const Eigen::VectorXd& est = obs.tau_hat();
      for (int i = 0; i < n; ++i) out.tau_hat[o + i] = est[i];
      const DetectorResult r = det.update(in.t[k], est.data());
      if (r != DetectorResult::kAccepted) {
        *refused = r;
        return k;
      }
    }
    out.contact[k] = det.state().contact;
    out.collision[k] = det.state().collision;
  }
  return in.N;
}

// p and rigid of N states (row-major (N, n) tables).
inline void terms_batch(Dynamics& dyn, std::ptrdiff_t N, const double* q, const double* v,
                        double* p, double* rigid) {
  const int n = dyn.n();
  for (std::ptrdiff_t k = 0; k < N; ++k) dyn.terms(q + k * n, v + k * n, p + k * n, rigid + k * n);
}

}  // namespace almega_fto
