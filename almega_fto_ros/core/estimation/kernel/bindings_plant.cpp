// Python bindings of the simulator's plant (include/almega_fto/plant.hpp): conversions, names,
// docstrings. No algorithm lives here; core/estimation/kernel/plant.py builds a Plant from a
// Simulator's configuration. Called from the module definition in bindings.cpp.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <string>
#include <utility>

#include "bindings_common.hpp"
#include "include/almega_fto/friction.hpp"
#include "include/almega_fto/plant.hpp"

namespace py = pybind11;
using namespace py::literals;
using almega_fto::ContactBody;
using almega_fto::ContactShape;
using almega_fto::ContactState;
using almega_fto::Integrator;
using almega_fto::Plant;
using almega_fto::Profile;
using almega_fto::ProfileKind;

using almega_fto_bindings::Array;
using almega_fto_bindings::def_set_friction;
using almega_fto_bindings::to_vec;
using almega_fto_bindings::vector_data;

namespace {

py::array_t<double> array_of(const double* x, py::ssize_t n) {
  py::array_t<double> a(n);
  std::copy(x, x + n, a.mutable_data());
  return a;
}

int frame_index(const Plant& p, int frame) {
  if (frame < 0 || frame >= p.nframes()) {
    throw py::value_error("frame: expected a frame index of the model, in [0, " +
                          std::to_string(p.nframes()) + ")");
  }
  return frame;
}

void add_vector_profile(Plant& p, ProfileKind kind, const Array& value, double t_start,
                        double duration) {
  Profile f;
  f.kind = kind;
  f.value = to_vec(value, p.n(), "value");
  f.t_start = t_start;
  f.duration = duration;
  p.add_profile(std::move(f));
}

py::object contact_tuple(const ContactState& s) {
  return py::make_tuple(array_of(s.force.data(), 3), array_of(s.point.data(), 3),
                        s.penetration, s.rate);
}

}  // namespace

void bind_plant(py::module_& m) {
  py::enum_<Integrator>(m, "Integrator", "simulator.INTEGRATORS, by the same names.")
      .value("rk4", Integrator::kRK4, "classical fourth-order Runge-Kutta")
      .value("euler", Integrator::kEuler, "semi-implicit (symplectic) Euler");

  py::enum_<ContactShape>(m, "ContactShape", "contact.SHAPES, by the same names.")
      .value("plane", ContactShape::kPlane)
      .value("sphere", ContactShape::kSphere);

  py::class_<Plant> plant(m, "Plant",
                          "The simulator's plant: one control interval of eq. (1) under a held "
                          "torque (Simulator.step), with the friction, the disturbance "
                          "profiles, the joint stops and the contact body.");
  def_set_friction(plant, "The plant's friction (the fields of dynamics.friction.Friction).");
  plant
      .def(py::init<const std::string&, double, int, Integrator>(), "model"_a, "dt"_a,
           "substeps"_a, "integrator"_a,
           "From the text of a pinocchio.Model (kernel.model_text.model_text), gravity "
           "included; dt the control interval [s], substeps the integrator steps in it.")
      .def_property_readonly("n", &Plant::n, "Number of joints.")
      .def("set_model", &Plant::set_model, "model"_a,
           "A new model text of the same joints (a payload picked or placed).")
      .def(
          "set_effort_limit",
          [](Plant& p, const Array& limit) { p.set_effort_limit(to_vec(limit, p.n(), "limit")); },
          "limit"_a, "The actuators' torque limits [N·m] the command is clipped at.")
      .def("clear_profiles", &Plant::clear_profiles, "Remove every disturbance profile.")
      .def(
          "add_sinusoid",
          [](Plant& p, const Array& amplitude, double omega, double phase, const Array& offset) {
            Profile f;
            f.kind = ProfileKind::kSinusoid;
            f.value = to_vec(amplitude, p.n(), "amplitude");
            f.offset = to_vec(offset, p.n(), "offset");
            f.omega = omega;
            f.phase = phase;
            p.add_profile(std::move(f));
          },
          "amplitude"_a, "omega"_a, "phase"_a, "offset"_a,
          "Add offset + amplitude sin(omega t + phase) [N·m] (Sinusoid; omega [rad/s], "
          "phase [rad]).")
      .def(
          "add_constant",
          [](Plant& p, const Array& value) {
            add_vector_profile(p, ProfileKind::kConstant, value, 0.0, 0.0);
          },
          "value"_a, "Add a constant torque [N·m] (Constant).")
      .def(
          "add_step",
          [](Plant& p, const Array& value, double t_start) {
            add_vector_profile(p, ProfileKind::kStep, value, t_start, 0.0);
          },
          "value"_a, "t_start"_a, "Add a torque step [N·m] from t_start [s] on (Step).")
      .def(
          "add_pulse",
          [](Plant& p, const Array& value, double t_start, double duration) {
            add_vector_profile(p, ProfileKind::kPulse, value, t_start, duration);
          },
          "value"_a, "t_start"_a, "duration"_a,
          "Add a torque pulse [N·m] on [t_start, t_start + duration) [s] (Pulse).")
      .def(
          "add_tool_force",
          [](Plant& p, int frame, const Array& force, const Array& moment, double t_start,
             double duration) {
            Profile f;
            f.kind = ProfileKind::kToolForce;
            f.frame = frame_index(p, frame);
            const double* F = vector_data(force, 3, "force");
            const double* T = vector_data(moment, 3, "moment");
            f.wrench << F[0], F[1], F[2], T[0], T[1], T[2];
            f.t_start = t_start;
            f.duration = duration;
            p.add_profile(std::move(f));
          },
          "frame"_a, "force"_a, "moment"_a, "t_start"_a, "duration"_a,
          "Add J(q)^T [F; T] of the tool frame (its index) on [t_start, t_start + duration) "
          "[s]: force [N] and moment [N·m] in base axes (ToolForce).")
      .def(
          "add_tool_weight",
          [](Plant& p, int frame, const Array& weight, double t_start) {
            Profile f;
            f.kind = ProfileKind::kToolWeight;
            f.frame = frame_index(p, frame);
            const double* W = vector_data(weight, 3, "weight");
            f.wrench << W[0], W[1], W[2], 0.0, 0.0, 0.0;
            f.t_start = t_start;
            p.add_profile(std::move(f));
          },
          "frame"_a, "weight"_a, "t_start"_a,
          "Add J_v(q)^T W of the tool frame (its index) from t_start [s] on: the weight W "
          "[N] in base axes (ToolWeight).")
      .def(
          "add_callback",
          [](Plant& p, py::function torque) {
            const int n = p.n();
            Profile f;
            f.kind = ProfileKind::kCallback;
            f.callback = [torque, n](double t, const Eigen::VectorXd& q, const Eigen::VectorXd& v,
                                     double* out) {
              Array tau = torque(t, array_of(q.data(), n), array_of(v.data(), n));
              const double* x = vector_data(tau, n, "the callback's torque");
              std::copy(x, x + n, out);
            };
            p.add_profile(std::move(f));
          },
          "torque"_a,
          "Add a profile computed in Python: torque(t [s], q [rad], q_dot [rad/s]) returns "
          "tau_d [N·m], n values (a Disturbance the C++ does not implement).")
      .def(
          "set_stops",
          [](Plant& p, const Array& lower, const Array& upper, double stiffness,
             double damping) {
            almega_fto::JointStops s;
            s.enabled = true;
            s.lower = to_vec(lower, p.n(), "lower");
            s.upper = to_vec(upper, p.n(), "upper");
            s.stiffness = stiffness;
            s.damping = damping;
            p.set_stops(std::move(s));
          },
          "lower"_a, "upper"_a, "stiffness"_a, "damping"_a,
          "Model the joint stops beyond the limits lower, upper [rad] (JointStops: stiffness "
          "[N·m/rad], damping [N·m·s/rad]).")
      .def(
          "set_contact",
          [](Plant& p, ContactShape shape, const Array& position, const Array& normal,
             double radius, double stiffness, double damping, int frame, const Array& offset) {
            ContactBody c;
            c.shape = shape;
            c.position = Eigen::Map<const Eigen::Vector3d>(vector_data(position, 3, "position"));
            c.normal = Eigen::Map<const Eigen::Vector3d>(vector_data(normal, 3, "normal"));
            c.offset = Eigen::Map<const Eigen::Vector3d>(vector_data(offset, 3, "offset"));
            c.radius = radius;
            c.stiffness = stiffness;
            c.damping = damping;
            c.frame = frame_index(p, frame);
            p.set_contact(c);
          },
          "shape"_a, "position"_a, "normal"_a, "radius"_a, "stiffness"_a, "damping"_a,
          "frame"_a, "offset"_a,
          "The contact body (ContactBody): position [m], unit normal (plane), radius [m] "
          "(sphere), stiffness [N/m], damping [N·s/m]; the contact point at offset [m] in the "
          "frame of that index.")
      .def(
          "external_torque",
          [](Plant& p, double t, const Array& q, const Array& v) {
            const int n = p.n();
            const Eigen::VectorXd qv = to_vec(q, n, "q"), vv = to_vec(v, n, "v");
            py::array_t<double> out(n);
            p.external_torque(t, qv, vv, out.mutable_data());
            return out;
          },
          "t"_a, "q"_a, "v"_a,
          "The true tau_d [N·m] at t [s], q [rad], q_dot [rad/s]: the profiles, the stops and "
          "the contact (Simulator.external_torque).")
      .def(
          "step",
          [](Plant& p, const Array& q, const Array& v, const Array& tau_cmd, double t0,
             double t_sample) {
            const int n = p.n();
            py::array_t<double> q_out(n), v_out(n), tau(n), tau_d(n);
            py::array_t<bool> saturated(n);
            ContactState s;
            p.step(vector_data(q, n, "q"), vector_data(v, n, "v"),
                   vector_data(tau_cmd, n, "tau_cmd"), t0, t_sample, q_out.mutable_data(),
                   v_out.mutable_data(), tau.mutable_data(), saturated.mutable_data(),
                   tau_d.mutable_data(), &s);
            py::object contact = p.has_contact() ? contact_tuple(s) : py::none();
            return py::make_tuple(q_out, v_out, tau, saturated, tau_d, contact);
          },
          "q"_a, "v"_a, "tau_cmd"_a, "t0"_a, "t_sample"_a,
          "One control interval from q [rad], q_dot [rad/s] at t0 [s] under the command "
          "tau_cmd [N·m], clipped at the effort limits and held. Returns (q, q_dot, tau [N·m] "
          "applied, saturated (the clipped joints), tau_d [N·m] at t_sample [s], contact): "
          "contact None without a contact body, else (force [N], point [m], penetration [m], "
          "penetration rate [m/s]) at the new state.");
}
