// What the binding files share (bindings.cpp, bindings_plant.cpp): the array type of every
// vector argument, its checked conversion, and the friction setter both bound classes have.
// Binding code only (Python types); the algorithms stay in include/almega_fto/.

#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Core>

#include <string>
#include <utility>

#include "include/almega_fto/friction.hpp"

namespace almega_fto_bindings {

namespace py = pybind11;
using namespace py::literals;

// A float64 array argument, converted (C order) if it is not one.
using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;

// The data of a vector argument of length n, or a ValueError naming the argument.
inline const double* vector_data(const Array& a, py::ssize_t n, const char* name) {
  if (a.ndim() != 1 || a.shape(0) != n) {
    throw py::value_error(std::string(name) + ": expected a vector of length " +
                          std::to_string(n));
  }
  return a.data();
}

// A vector argument of length n as an Eigen vector (copied).
inline Eigen::VectorXd to_vec(const Array& a, py::ssize_t n, const char* name) {
  return Eigen::Map<const Eigen::VectorXd>(vector_data(a, n, name), n);
}

// Bind set_friction (the fields of dynamics.friction.Friction, named as there) on a class
// with n() and set_friction(almega_fto::Friction); doc says whose friction it is.
template <typename Class, typename... Options>
void def_set_friction(py::class_<Class, Options...>& cls, const char* doc) {
  cls.def(
      "set_friction",
      [](Class& target, almega_fto::FrictionModel model, double epsilon, const Array& coulomb,
         const Array& viscous, const Array& stat, const Array& stribeck_velocity,
         const Array& phi1, const Array& phi2, const Array& phi3, const Array& offset,
         const Array& sigmoid_at_zero, bool has_offset) {
        const int n = target.n();
        almega_fto::Friction f;
        f.model = model;
        f.eps = epsilon;
        f.coulomb = to_vec(coulomb, n, "coulomb");
        f.viscous = to_vec(viscous, n, "viscous");
        f.stat = to_vec(stat, n, "static");
        f.vs = to_vec(stribeck_velocity, n, "stribeck_velocity");
        f.phi1 = to_vec(phi1, n, "phi1");
        f.phi2 = to_vec(phi2, n, "phi2");
        f.phi3 = to_vec(phi3, n, "phi3");
        f.offset = to_vec(offset, n, "offset");
        f.sigmoid_at_zero = to_vec(sigmoid_at_zero, n, "sigmoid_at_zero");
        f.has_offset = has_offset;
        target.set_friction(std::move(f));
      },
      "model"_a, "epsilon"_a, "coulomb"_a, "viscous"_a, "static"_a, "stribeck_velocity"_a,
      "phi1"_a, "phi2"_a, "phi3"_a, "offset"_a, "sigmoid_at_zero"_a, "has_offset"_a, doc);
}

}  // namespace almega_fto_bindings
