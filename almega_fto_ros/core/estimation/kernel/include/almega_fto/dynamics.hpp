// The model terms of a sample through Pinocchio (core/dynamics/model.py,
// RobotModel.sample_terms): p = M(q) q_dot and C^T(q, q_dot) q_dot - G(q).

#pragma once

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>

#include <memory>
#include <string>

#include "model_text.hpp"

namespace almega_fto {

class Dynamics {
 public:
  // From the text of a pinocchio::Model (model_text.hpp), gravity included.
  explicit Dynamics(const std::string& text) : model_(model_from_text(text)) {
    data_ = std::make_unique<pinocchio::Data>(model_);
    n_ = model_.nv;
    M_.resize(n_, n_);
  }

  Dynamics(const Dynamics&) = delete;
  Dynamics& operator=(const Dynamics&) = delete;

  int n() const { return n_; }

  // p = M(q) q_dot [N·m·s] and rigid = C^T(q, q_dot) q_dot - G(q) [N·m] at one state.
  // The workspace is shared: one thread at a time.
  void terms(const double* q, const double* v, double* p, double* rigid) {
    Eigen::Map<const Eigen::VectorXd> qv(q, n_), vv(v, n_);
    // Eigen::Ref arguments: the instantiation the pinocchio_default library compiles (an
    // explicit instantiation, as Pinocchio's Python bindings call), not a new one in this file
    using Ref = Eigen::Ref<const Eigen::VectorXd>;
    pinocchio::crba(model_, *data_, Ref(qv));
    for (int j = 0; j < n_; ++j) {
      for (int i = 0; i < n_; ++i) M_(i, j) = i <= j ? data_->M(i, j) : data_->M(j, i);
    }
    const Eigen::MatrixXd& C = pinocchio::computeCoriolisMatrix(model_, *data_, Ref(qv), Ref(vv));
    const Eigen::VectorXd& G = pinocchio::computeGeneralizedGravity(model_, *data_, Ref(qv));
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
  Eigen::MatrixXd M_;
};

}  // namespace almega_fto
