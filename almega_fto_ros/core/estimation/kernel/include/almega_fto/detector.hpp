// The two-level collision detector with hysteresis, minimum duration and latch
// (core/estimation/collision.py, CollisionDetector), sample by sample.

#pragma once

#include <Eigen/Core>

#include <cmath>
#include <cstdint>
#include <limits>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "constants.hpp"

namespace almega_fto {

// collision.CollisionState: NaN times and -1 for "None".
struct DetectorState {
  bool contact = false;
  bool collision = false;
  std::vector<int> contact_joints, collision_joints;
  int isolated_link = -1;
  double first_detection_time = std::numeric_limits<double>::quiet_NaN();
  double collision_time = std::numeric_limits<double>::quiet_NaN();
};

// What an update did with its sample.
enum class DetectorResult { kAccepted, kEarlierTime, kNonFinite };

class Detector {
 public:
  Detector(int n, const Constants& k) : n_(n), k_(k) {
    contact_thr_.setZero(n_);
    collision_thr_.setZero(n_);
    reset();
  }

  int n() const { return n_; }

  // CollisionDetector.set_thresholds (validated by the Python class).
  void set_thresholds(const Eigen::VectorXd& contact, const Eigen::VectorXd& collision,
                      double hysteresis_ratio, double min_duration) {
    if (contact.size() != n_ || collision.size() != n_) {
      throw std::invalid_argument("contact, collision: expected vectors of length " +
                                  std::to_string(n_));
    }
    contact_thr_ = contact;
    collision_thr_ = collision;
    ratio_ = hysteresis_ratio;
    min_duration_ = min_duration;
  }

  // CollisionDetector.reset: clear the latch, both levels, the timers and the last time.
  void reset() {
    restart_levels();
    latched_.assign(n_, 0);
    state_ = DetectorState();
    ++version_;
  }

  // CollisionDetector.new_stream: the levels' timers and the time restart; the latch stays.
  void new_stream() {
    restart_levels();
    update_state(0.0, false);
  }

  // One sample at time t [s] of tau_hat (n values) [N·m]; nothing changes unless accepted.
  DetectorResult update(double t, const double* tau) {
    if (!std::isfinite(t)) return DetectorResult::kNonFinite;
    if (has_last_ && t < last_t_) return DetectorResult::kEarlierTime;
    for (int i = 0; i < n_; ++i) {
      if (!std::isfinite(tau[i])) return DetectorResult::kNonFinite;
    }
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
      return DetectorResult::kAccepted;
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
    return DetectorResult::kAccepted;
  }

  const DetectorState& state() const { return state_; }
  // Incremented whenever state() changes.
  std::uint64_t version() const { return version_; }
  // The last accepted sample's time [s], if any since the last reset or new stream.
  std::optional<double> last_time() const {
    return has_last_ ? std::optional<double>(last_t_) : std::nullopt;
  }

 private:
  void restart_levels() {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    c_since_.assign(n_, nan);
    k_since_.assign(n_, nan);
    c_active_.assign(n_, 0);
    k_active_.assign(n_, 0);
    has_last_ = false;
    last_t_ = 0.0;
    quiet_ = true;
  }

  void level(double t, double mag, double thr, double& since, char& active) const {
    const bool above = mag > thr;
    since = above ? (std::isnan(since) ? t : since) : std::numeric_limits<double>::quiet_NaN();
    const bool confirmed = above && (t - since >= min_duration_ - k_.time_eps);
    const bool released = mag < ratio_ * thr;
    active = (active || confirmed) && !released;
  }

  void update_state(double t, bool stamp_times) {
    DetectorState s;
    for (int i = 0; i < n_; ++i) {
      if (c_active_[i]) s.contact_joints.push_back(i);
      if (latched_[i]) s.collision_joints.push_back(i);
    }
    s.contact = !s.contact_joints.empty();
    s.collision = !s.collision_joints.empty();
    s.isolated_link = s.collision ? s.collision_joints.back()
                                  : (s.contact ? s.contact_joints.back() : -1);
    s.first_detection_time = state_.first_detection_time;
    s.collision_time = state_.collision_time;
    if (stamp_times && std::isnan(s.first_detection_time) && (s.contact || s.collision)) {
      s.first_detection_time = t;
    }
    if (stamp_times && std::isnan(s.collision_time) && s.collision) s.collision_time = t;
    state_ = std::move(s);
    ++version_;
  }

  int n_;
  Constants k_;
  Eigen::VectorXd contact_thr_, collision_thr_;
  double ratio_ = 0.8, min_duration_ = 0.002;
  std::vector<double> c_since_, k_since_;
  std::vector<char> c_active_, k_active_, latched_;  // bool, addressable
  bool has_last_ = false, quiet_ = true;
  double last_t_ = 0.0;
  DetectorState state_;
  std::uint64_t version_ = 0;
};

}  // namespace almega_fto
