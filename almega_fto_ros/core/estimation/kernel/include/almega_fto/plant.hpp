// The simulator's plant (core/sim/simulator.py, Simulator.step): one control interval of
// eq. (1) under a held torque, integrated by RK4 or semi-implicit Euler with Pinocchio's ABA,
// the plant's friction, the disturbance profiles (core/sim/disturbances.py), the joint stops
// (JointStops) and the contact body (core/sim/contact.py), in the Python's order of
// floating-point operations. A profile the C++ lacks is a callback (plain std::function).

#pragma once

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/multibody.hpp>

#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "friction.hpp"
#include "model_text.hpp"

namespace almega_fto {

// simulator.INTEGRATORS, by name in the bindings.
enum class Integrator { kRK4, kEuler };

// The profile types of disturbances.DISTURBANCE_TYPES, and a callback for any other.
enum class ProfileKind { kSinusoid, kConstant, kStep, kPulse, kToolForce, kToolWeight, kCallback };

// contact.SHAPES.
enum class ContactShape { kPlane, kSphere };

// tau_d [N·m] of a profile the C++ does not implement, at time t [s] and state (q, q_dot):
// writes n values to out.
using ProfileCallback =
    std::function<void(double t, const Eigen::VectorXd& q, const Eigen::VectorXd& v, double* out)>;

// One disturbance profile (the fields its kind uses; disturbances.py names them).
struct Profile {
  ProfileKind kind = ProfileKind::kConstant;
  Eigen::VectorXd value;        // sin: amplitude; constant, step, pulse: value [N·m]
  Eigen::VectorXd offset;       // sin: offset [N·m]
  double omega = 1.0;           // sin [rad/s]
  double phase = 0.0;           // sin [rad]
  double t_start = 0.0;         // step, pulse, tool force, tool weight [s]
  double duration = 0.0;        // pulse, tool force [s]
  Eigen::Matrix<double, 6, 1> wrench = Eigen::Matrix<double, 6, 1>::Zero();
  // tool force: [F; T] [N, N·m]; tool weight: the weight [0, 0, -m g] [N] in the first three
  int frame = 0;                // tool force, tool weight: the tool frame's index
  ProfileCallback callback;     // callback
};

// ContactBody's geometry and spring-damper (contact.py).
struct ContactBody {
  ContactShape shape = ContactShape::kPlane;
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // [m]
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();   // unit [-]
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();    // in the frame's coordinates [m]
  double radius = 0.1;     // [m]
  double stiffness = 0.0;  // [N/m]
  double damping = 0.0;    // [N·s/m]
  int frame = 0;           // the frame the contact point is fixed in
};

// contact.ContactState.
struct ContactState {
  Eigen::Vector3d force = Eigen::Vector3d::Zero();  // [N], base axes
  Eigen::Vector3d point = Eigen::Vector3d::Zero();  // [m], base frame
  double penetration = 0.0;                          // delta [m]
  double rate = 0.0;                                 // delta_dot [m/s]
};

// JointStops with the model's position limits.
struct JointStops {
  bool enabled = false;
  Eigen::VectorXd lower, upper;  // [rad]
  double stiffness = 0.0;        // [N·m/rad]
  double damping = 0.0;          // [N·m·s/rad]
};

class Plant {
  // Pinocchio's algorithms take Eigen::Ref arguments here: the instantiations the
  // pinocchio_default library compiles (explicit instantiations, as Pinocchio's Python
  // bindings call), not new ones in this file
  using Ref = Eigen::Ref<const Eigen::VectorXd>;

 public:
  // From the text of a pinocchio::Model (model_text.hpp), gravity included;
  // dt the control interval [s], substeps the integrator steps within it.
  Plant(const std::string& model_text, double dt, int substeps, Integrator integrator)
      : dt_(dt), substeps_(substeps), integrator_(integrator) {
    if (!(dt > 0.0) || substeps < 1) throw std::invalid_argument("dt > 0 and substeps >= 1");
    set_model(model_text);
  }

  Plant(const Plant&) = delete;
  Plant& operator=(const Plant&) = delete;

  int n() const { return n_; }
  int nframes() const { return static_cast<int>(model_.nframes); }

  // A new Pinocchio model of the same joints (a payload picked or placed).
  void set_model(const std::string& text) {
    pinocchio::Model model = model_from_text(text);
    if (n_ != 0 && model.nv != n_) throw std::invalid_argument("the model's joints changed");
    model_ = std::move(model);
    data_ = std::make_unique<pinocchio::Data>(model_);
    n_ = model_.nv;
    J_.setZero(6, n_);
    jv_.setZero(3, n_);
    for (Eigen::VectorXd* x : {&ext_, &fric_, &total_, &a1_, &a2_, &a3_, &a4_, &q2_, &v2_, &q3_,
                               &v3_, &q4_, &v4_, &part_}) {
      x->setZero(n_);
    }
    if (limit_.size() != n_) limit_.setConstant(n_, std::numeric_limits<double>::infinity());
  }

  void set_friction(Friction f) { friction_ = std::move(f); }
  // The actuators' torque limits [N·m] (Simulator.saturate; infinite until set).
  void set_effort_limit(Eigen::VectorXd limit) { limit_ = std::move(limit); }
  void clear_profiles() { profiles_.clear(); }
  void add_profile(Profile p) { profiles_.push_back(std::move(p)); }
  void set_stops(JointStops s) { stops_ = std::move(s); }
  void set_contact(ContactBody c) {
    contact_ = c;
    has_contact_ = true;
  }
  void clear_contact() { has_contact_ = false; }
  bool has_contact() const { return has_contact_; }

  // Simulator.external_torque: the profiles, the stops and the contact at (t, q, q_dot) [N·m].
  void external_torque(double t, const Eigen::VectorXd& q, const Eigen::VectorXd& v,
                       double* out) {
    for (int i = 0; i < n_; ++i) out[i] = 0.0;
    for (const Profile& p : profiles_) {
      profile(p, t, q, v, part_.data());
      for (int i = 0; i < n_; ++i) out[i] = out[i] + part_[i];
    }
    if (stops_.enabled) stop_torque(q, v, out);
    if (has_contact_) {
      ContactState s;
      contact(q, v, &s, part_.data());
      for (int i = 0; i < n_; ++i) out[i] = out[i] + part_[i];
    }
  }

  // ContactBody.evaluate: the contact's state and its joint torque J_v^T F [N·m].
  void contact(const Eigen::VectorXd& q, const Eigen::VectorXd& v, ContactState* s,
               double* tau) {
    const ContactBody& c = contact_;
    pinocchio::computeJointJacobians(model_, *data_, Ref(q));
    pinocchio::updateFramePlacement(model_, *data_, c.frame);
    J_.setZero();
    pinocchio::getFrameJacobian(model_, *data_, c.frame, pinocchio::LOCAL_WORLD_ALIGNED, J_);
    const pinocchio::SE3& placement = data_->oMf[c.frame];
    Eigen::Vector3d p;
    if (!(c.offset.array() != 0.0).any()) {
      p = placement.translation();
      jv_ = J_.topRows<3>();
    } else {
      const Eigen::Matrix3d& R = placement.rotation();
      Eigen::Vector3d r;
      for (int i = 0; i < 3; ++i) r[i] = R(i, 0) * c.offset[0] + R(i, 1) * c.offset[1] +
                                         R(i, 2) * c.offset[2];
      p = placement.translation() + r;
      for (int j = 0; j < n_; ++j) {   // J_v,f - [r]_x J_w,f
        const double w0 = J_(3, j), w1 = J_(4, j), w2 = J_(5, j);
        jv_(0, j) = J_(0, j) - ((0.0 * w0 + -r[2] * w1) + r[1] * w2);
        jv_(1, j) = J_(1, j) - ((r[2] * w0 + 0.0 * w1) + -r[0] * w2);
        jv_(2, j) = J_(2, j) - ((-r[1] * w0 + r[0] * w1) + 0.0 * w2);
      }
    }
    Eigen::Vector3d u, d = p - c.position;
    double delta;
    if (c.shape == ContactShape::kPlane) {
      u = c.normal;
      delta = -dot3(u, d);
    } else {
      const double dist = std::sqrt(dot3(d, d));
      u = dist > 0.0 ? Eigen::Vector3d(d / dist) : Eigen::Vector3d::UnitZ();
      delta = c.radius - dist;
    }
    Eigen::Vector3d jvv;
    for (int i = 0; i < 3; ++i) {
      double x = 0.0;
      for (int j = 0; j < n_; ++j) x += jv_(i, j) * v[j];
      jvv[i] = x;
    }
    const double rate = -dot3(u, jvv);
    const double magnitude = delta > 0.0 ? c.stiffness * delta + c.damping * rate : 0.0;
    const Eigen::Vector3d force = std::max(magnitude, 0.0) * u;
    for (int j = 0; j < n_; ++j) {
      tau[j] = (jv_(0, j) * force[0] + jv_(1, j) * force[1]) + jv_(2, j) * force[2];
    }
    s->force = force;
    s->point = p;
    s->penetration = delta;
    s->rate = rate;
  }

  // One control interval (Simulator.step): the command tau_cmd [N·m] clipped at the effort
  // limits (the torque applied to tau, the clipped joints to saturated), held from (q, q_dot)
  // [rad, rad/s] at t0 [s] to the state written to q_out, v_out; the true tau_d [N·m] at
  // t_sample [s] and that state to tau_d, and the contact's state there to contact_out (when
  // the plant has a contact body).
  void step(const double* q, const double* v, const double* tau_cmd, double t0, double t_sample,
            double* q_out, double* v_out, double* tau, bool* saturated, double* tau_d,
            ContactState* contact_out) {
    for (int i = 0; i < n_; ++i) {
      tau[i] = std::min(std::max(tau_cmd[i], -limit_[i]), limit_[i]);
      saturated[i] = tau[i] != tau_cmd[i];
    }
    Eigen::Map<const Eigen::VectorXd> tau_v(tau, n_);
    Eigen::VectorXd qc = Eigen::Map<const Eigen::VectorXd>(q, n_);
    Eigen::VectorXd vc = Eigen::Map<const Eigen::VectorXd>(v, n_);
    const double h = dt_ / substeps_;
    for (int s = 0; s < substeps_; ++s) {
      const double t = t0 + s * h;
      if (integrator_ == Integrator::kRK4) {
        const double half = 0.5 * h, sixth = h / 6.0;
        accel(t, qc, vc, tau_v, a1_);
        for (int i = 0; i < n_; ++i) {
          q2_[i] = qc[i] + half * vc[i];
          v2_[i] = vc[i] + half * a1_[i];
        }
        accel(t + half, q2_, v2_, tau_v, a2_);
        for (int i = 0; i < n_; ++i) {
          q3_[i] = qc[i] + half * v2_[i];
          v3_[i] = vc[i] + half * a2_[i];
        }
        accel(t + half, q3_, v3_, tau_v, a3_);
        for (int i = 0; i < n_; ++i) {
          q4_[i] = qc[i] + h * v3_[i];
          v4_[i] = vc[i] + h * a3_[i];
        }
        accel(t + h, q4_, v4_, tau_v, a4_);
        for (int i = 0; i < n_; ++i) {
          qc[i] = qc[i] + sixth * (((vc[i] + 2.0 * v2_[i]) + 2.0 * v3_[i]) + v4_[i]);
          vc[i] = vc[i] + sixth * (((a1_[i] + 2.0 * a2_[i]) + 2.0 * a3_[i]) + a4_[i]);
        }
      } else {
        accel(t, qc, vc, tau_v, a1_);
        for (int i = 0; i < n_; ++i) vc[i] = vc[i] + h * a1_[i];
        for (int i = 0; i < n_; ++i) qc[i] = qc[i] + h * vc[i];
      }
    }
    std::copy(qc.data(), qc.data() + n_, q_out);
    std::copy(vc.data(), vc.data() + n_, v_out);
    external_torque(t_sample, qc, vc, tau_d);
    if (has_contact_ && contact_out != nullptr) contact(qc, vc, contact_out, part_.data());
  }

 private:
  static double dot3(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
    return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2];
  }

  // Simulator._accel: q_ddot of eq. (1) under tau plus the true disturbance at t.
  void accel(double t, const Eigen::VectorXd& q, const Eigen::VectorXd& v,
             const Eigen::Map<const Eigen::VectorXd>& tau, Eigen::VectorXd& a) {
    external_torque(t, q, v, ext_.data());
    friction_.torque(v.data(), fric_.data(), n_);
    for (int i = 0; i < n_; ++i) total_[i] = (tau[i] + ext_[i]) - fric_[i];
    a = pinocchio::aba(model_, *data_, Ref(q), Ref(v), Ref(total_));
  }

  // Disturbance.torque of one profile.
  void profile(const Profile& p, double t, const Eigen::VectorXd& q, const Eigen::VectorXd& v,
               double* out) {
    switch (p.kind) {
      case ProfileKind::kSinusoid: {
        const double s = std::sin(p.omega * t + p.phase);
        for (int i = 0; i < n_; ++i) out[i] = p.offset[i] + p.value[i] * s;
        return;
      }
      case ProfileKind::kConstant:
        for (int i = 0; i < n_; ++i) out[i] = p.value[i];
        return;
      case ProfileKind::kStep:
        for (int i = 0; i < n_; ++i) out[i] = t >= p.t_start ? p.value[i] : 0.0;
        return;
      case ProfileKind::kPulse: {
        const bool inside = p.t_start <= t && t < p.t_start + p.duration;
        for (int i = 0; i < n_; ++i) out[i] = inside ? p.value[i] : 0.0;
        return;
      }
      case ProfileKind::kToolForce:
      case ProfileKind::kToolWeight: {
        const bool tool_force = p.kind == ProfileKind::kToolForce;
        const bool on = tool_force ? (p.t_start <= t && t < p.t_start + p.duration)
                                   : !(t < p.t_start);
        if (!on) {
          for (int i = 0; i < n_; ++i) out[i] = 0.0;
          return;
        }
        // computeFrameJacobian's result (the Python reference's call) through three calls
        // pinocchio_default compiles: computeFrameJacobian itself cost this file 15 s of
        // template work, for a call into the same library
        pinocchio::computeJointJacobians(model_, *data_, Ref(q));
        pinocchio::updateFramePlacement(model_, *data_, p.frame);
        J_.setZero();
        pinocchio::getFrameJacobian(model_, *data_, p.frame, pinocchio::LOCAL_WORLD_ALIGNED, J_);
        const int rows = tool_force ? 6 : 3;
        for (int j = 0; j < n_; ++j) {
          double x = 0.0;
          for (int k = 0; k < rows; ++k) x += J_(k, j) * p.wrench[k];
          out[j] = x;
        }
        return;
      }
      case ProfileKind::kCallback:
        p.callback(t, q, v, out);
        return;
    }
  }

  // JointStops.torque: -k (q - q_lim) - d q_dot beyond a limit, else zero [N·m].
  void stop_torque(const Eigen::VectorXd& q, const Eigen::VectorXd& v, double* out) const {
    bool inside = true;
    for (int i = 0; i < n_; ++i) inside = inside && stops_.lower[i] <= q[i] && q[i] <= stops_.upper[i];
    if (inside) return;   // adds zeros
    for (int i = 0; i < n_; ++i) {
      const double over = std::max(q[i] - stops_.upper[i], 0.0);
      const double under = std::min(q[i] - stops_.lower[i], 0.0);
      const double outside = (over > 0.0 || under < 0.0) ? 1.0 : 0.0;
      out[i] = out[i] + (-stops_.stiffness * (over + under) - stops_.damping * v[i] * outside);
    }
  }

  pinocchio::Model model_;
  std::unique_ptr<pinocchio::Data> data_;
  int n_ = 0;
  double dt_;
  int substeps_;
  Integrator integrator_;
  Friction friction_;
  Eigen::VectorXd limit_;
  std::vector<Profile> profiles_;
  JointStops stops_;
  ContactBody contact_;
  bool has_contact_ = false;
  Eigen::Matrix<double, 6, Eigen::Dynamic> J_;
  Eigen::Matrix<double, 3, Eigen::Dynamic> jv_;
  Eigen::VectorXd ext_, fric_, total_, a1_, a2_, a3_, a4_, q2_, v2_, q3_, v3_, q4_, v4_, part_;
};

}  // namespace almega_fto
