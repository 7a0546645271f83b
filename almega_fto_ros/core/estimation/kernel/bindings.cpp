// Python bindings of the kernel (include/almega_fto/*.hpp): conversions, names, docstrings.
// No algorithm lives here; core/estimation/kernel/__init__.py wraps these in the observer and
// detector classes.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "bindings_common.hpp"
#include "include/almega_fto/batch.hpp"
#include "include/almega_fto/constants.hpp"
#include "include/almega_fto/detector.hpp"
#include "include/almega_fto/dynamics.hpp"
#include "include/almega_fto/friction.hpp"
#include "include/almega_fto/momentum_observer.hpp"

namespace py = pybind11;
using namespace py::literals;
using almega_fto::Constants;
using almega_fto::Detector;
using almega_fto::DetectorResult;
using almega_fto::DetectorState;
using almega_fto::Dynamics;
using almega_fto::FrictionModel;
using almega_fto::MomentumObserver;
using almega_fto::ObserverKind;
using Vec = Eigen::VectorXd;
using almega_fto_bindings::Array;
using almega_fto_bindings::def_set_friction;
using almega_fto_bindings::to_vec;
using almega_fto_bindings::vector_data;
using Flags = py::array_t<bool, py::array::c_style | py::array::forcecast>;

// bindings_bag.cpp: the bag read (the submodule _kernel.bag).
void register_bag(py::module_& m);
void bind_plant(py::module_& m);  // bindings_plant.cpp: the simulator's plant

namespace {

const double* table_data(const Array& a, py::ssize_t N, int n, const char* name) {
  if (a.ndim() != 2 || a.shape(0) != N || a.shape(1) != n) {
    throw py::value_error(std::string(name) + ": expected shape (" + std::to_string(N) + ", " +
                          std::to_string(n) + ")");
  }
  return a.data();
}

template <typename T>
const T* column_data(const py::array_t<T, py::array::c_style | py::array::forcecast>& a,
                     py::ssize_t N, const char* name) {
  if (a.ndim() != 1 || a.shape(0) != N) {
    throw py::value_error(std::string(name) + ": expected length " + std::to_string(N));
  }
  return a.data();
}

py::array_t<double> to_array(const Vec& x) {
  py::array_t<double> a(x.size());
  std::copy(x.data(), x.data() + x.size(), a.mutable_data());
  return a;
}

// A finite float64 vector of length n, any strides: its data (copied into buf when strided),
// else nullptr (the caller converts with the Python reference's checks and errors).
const double* sample_data(py::handle h, int n, std::vector<double>& buf) {
  if (!py::isinstance<py::array_t<double>>(h)) return nullptr;
  auto a = py::reinterpret_borrow<py::array>(h);
  if (a.ndim() != 1 || a.shape(0) != n || !a.dtype().is(py::dtype::of<double>())) return nullptr;
  const double* x = static_cast<const double*>(a.data());
  if (!(a.flags() & py::array::c_style)) {
    const py::ssize_t stride = a.strides(0);
    const char* base = static_cast<const char*>(a.data());
    buf.resize(n);
    for (int i = 0; i < n; ++i) buf[i] = *reinterpret_cast<const double*>(base + i * stride);
    x = buf.data();
  }
  for (int i = 0; i < n; ++i) {
    if (!std::isfinite(x[i])) return nullptr;
  }
  return x;
}

py::object optional_time(double x) {
  return std::isnan(x) ? py::object(py::none()) : py::object(py::float_(x));
}

// One sample: see the docstring of "update" below.
py::object update(MomentumObserver& obs, py::handle q, py::handle v, py::handle tau,
                  py::handle h_obj, Detector* det, double t) {
  const int n = obs.n();
  std::vector<double> bq, bv, bt;
  const double* qp = sample_data(q, n, bq);
  const double* vp = sample_data(v, n, bv);
  const double* tp = sample_data(tau, n, bt);
  if (qp == nullptr || vp == nullptr || tp == nullptr || !PyFloat_Check(h_obj.ptr())) {
    return py::none();
  }
  const double h = PyFloat_AS_DOUBLE(h_obj.ptr());
  if (!(0.0 < h && h < INFINITY)) return py::none();
  if (!obs.initialized()) {
    const std::vector<double> zero(n, 0.0);
    obs.reset(qp, vp, zero.data());
  } else {
    obs.step(qp, vp, tp, h);
  }
  py::array_t<double> out = to_array(obs.tau_hat());
  if (det == nullptr) return std::move(out);
  const bool accepted = det->update(t, obs.tau_hat().data()) == DetectorResult::kAccepted;
  return py::make_tuple(out, accepted);
}

py::tuple run_batch(MomentumObserver& obs, Detector& det, const Array& q, const Array& v,
                    const Array& tau, const Flags& initialise, const Flags& step,
                    const Flags& new_stream, const Array& h, const Array& t,
                    std::optional<Array> p, std::optional<Array> rigid) {
  const int n = obs.n();
  const py::ssize_t N = initialise.ndim() == 1 ? initialise.shape(0) : -1;
  almega_fto::BatchInputs in;
  in.N = N;
  in.initialise = column_data(initialise, N, "initialise");
  in.step = column_data(step, N, "step");
  in.new_stream = column_data(new_stream, N, "new_stream");
  in.h = column_data(h, N, "h");
  in.t = column_data(t, N, "t");
  in.q = table_data(q, N, n, "q");
  in.v = table_data(v, N, n, "v");
  in.tau = table_data(tau, N, n, "tau");
  if (p.has_value() != rigid.has_value()) throw py::value_error("p, rigid: give both or neither");
  if (p) {
    in.p = table_data(*p, N, n, "p");
    in.rigid = table_data(*rigid, N, n, "rigid");
  }
  py::array_t<double> tau_hat({N, static_cast<py::ssize_t>(n)});
  py::array_t<bool> contact(N), collision(N);
  almega_fto::BatchOutputs out{tau_hat.mutable_data(), contact.mutable_data(),
                               collision.mutable_data()};
  DetectorResult refused;
  py::ssize_t done;
  {
    py::gil_scoped_release release;
    done = almega_fto::run_batch(obs, det, in, out, &refused);
  }
  return py::make_tuple(tau_hat, contact, collision, done, refused != DetectorResult::kAccepted);
}

py::tuple terms_batch(Dynamics& dyn, const Array& q, const Array& v) {
  const int n = dyn.n();
  const py::ssize_t N = q.ndim() == 2 ? q.shape(0) : -1;
  const double* qp = table_data(q, N, n, "q");
  const double* vp = table_data(v, N, n, "v");
  py::array_t<double> p({N, static_cast<py::ssize_t>(n)}), rigid({N, static_cast<py::ssize_t>(n)});
  double* pp = p.mutable_data();
  double* rp = rigid.mutable_data();
  {
    py::gil_scoped_release release;
    almega_fto::terms_batch(dyn, N, qp, vp, pp, rp);
  }
  return py::make_tuple(p, rigid);
}

}  // namespace

PYBIND11_MODULE(_kernel, m) {
  m.doc() = "The compiled sample of the momentum observers and the collision detector "
            "(C++ headers include/almega_fto/*.hpp; Python side: "
            "almega_fto_ros.core.estimation.kernel).";
  register_bag(m);

  py::class_<Constants>(m, "Constants",
                        "The numerical constants shared with the Python reference (defined in "
                        "its modules, given here once at import).")
      .def(py::init<>())
      .def_readwrite("short_step", &Constants::short_step, "friction.SHORT_STEP")
      .def_readwrite("stribeck_reach", &Constants::stribeck_reach, "friction.STRIBECK_REACH")
      .def_readwrite("stribeck_max_pieces", &Constants::stribeck_max_pieces,
                     "friction.STRIBECK_MAX_PIECES")
      .def_readwrite("gauss_x", &Constants::gauss_x, "friction.GAUSS_X (4 nodes on [-1, 1])")
      .def_readwrite("gauss_w", &Constants::gauss_w, "friction.GAUSS_W (their 4 weights)")
      .def_readwrite("rtol", &Constants::rtol, "implicit.RTOL")
      .def_readwrite("max_iter", &Constants::max_iter, "implicit.MAX_ITER")
      .def_readwrite("polish_above", &Constants::polish_above, "implicit.POLISH_ABOVE")
      .def_readwrite("eps4", &Constants::eps4, "implicit.EPS4")
      .def_readwrite("log_tiny", &Constants::log_tiny, "implicit.LOG_TINY")
      .def_readwrite("time_eps", &Constants::time_eps, "collision.TIME_EPS [s]");

  py::enum_<FrictionModel>(m, "FrictionModel", "friction.FRICTION_MODELS, by the same names.")
      .value("coulomb_viscous", FrictionModel::kCoulombViscous)
      .value("stribeck", FrictionModel::kStribeck)
      .value("sigmoid", FrictionModel::kSigmoid);

  py::enum_<ObserverKind>(m, "ObserverKind", "The observers of the kernel, by registry name.")
      .value("gmo", ObserverKind::kGMO, "GMO, eq. (5)-(9)")
      .value("fto_momentum", ObserverKind::kMomentumFTO, "momentum FTO, eq. (24)-(25)");

  py::class_<Dynamics, std::shared_ptr<Dynamics>>(
      m, "Dynamics", "The model terms of a sample through Pinocchio (RobotModel.sample_terms).")
      .def(py::init<const std::string&>(), "text"_a,
           "Build from the text of a pinocchio.Model (kernel.model_text.model_text), its "
           "gravity included.")
      .def_property_readonly("n", &Dynamics::n, "Number of joints.")
      .def(
          "terms",
          [](Dynamics& d, const Array& q, const Array& v) {
            const int n = d.n();
            py::array_t<double> p(n), rigid(n);
            d.terms(vector_data(q, n, "q"), vector_data(v, n, "v"), p.mutable_data(),
                    rigid.mutable_data());
            return py::make_tuple(p, rigid);
          },
          "q"_a, "v"_a,
          "Return (p = M(q) q_dot [N·m·s], C^T(q, q_dot) q_dot - G(q) [N·m]) at q [rad], "
          "q_dot [rad/s].")
      // A copy shares the model (immutable) and its workspace (one thread at a time).
      .def("__copy__", [](std::shared_ptr<Dynamics> d) { return d; })
      .def("__deepcopy__", [](std::shared_ptr<Dynamics> d, py::dict) { return d; }, "memo"_a);

  py::class_<MomentumObserver> observer(m, "MomentumObserver",
                                        "The state and the sample of a GMO or a momentum FTO.");
  def_set_friction(observer, "The model's friction (the fields of dynamics.friction.Friction).");
  observer
      .def(py::init<std::shared_ptr<Dynamics>, ObserverKind, const Constants&>(), "dynamics"_a,
           "kind"_a, "constants"_a)
      .def_property_readonly("n", &MomentumObserver::n, "Number of joints.")
      .def_property_readonly("kind", &MomentumObserver::kind, "The ObserverKind.")
      .def_property_readonly("initialized", &MomentumObserver::initialized,
                             "Whether the state has been set (reset or a first update).")
      .def(
          "set_gmo_gains",
          [](MomentumObserver& o, const Array& K0, const Array& theta) {
            o.set_gmo_gains(to_vec(K0, o.n(), "K0"), to_vec(theta, o.n(), "theta"));
          },
          "K0"_a, "theta"_a,
          "GMO gains K0 [1/s] and theta [-], per joint; the estimate stays continuous.")
      .def(
          "set_fto_gains",
          [](MomentumObserver& o, const Array& K1, const Array& K2, const Array& alpha,
             const Array& theta) {
            const int n = o.n();
            o.set_fto_gains(to_vec(K1, n, "K1"), to_vec(K2, n, "K2"), to_vec(alpha, n, "alpha"),
                            to_vec(theta, n, "theta"));
          },
          "K1"_a, "K2"_a, "alpha"_a, "theta"_a,
          "Momentum FTO gains K1, K2, alpha (1/2 < alpha <= 1) and theta [-], per joint.")

      .def("rebase", &MomentumObserver::rebase, "dynamics"_a,
           "Use a new model (a changed payload) from the next sample on: the state is "
           "re-anchored at the last sample, the estimate kept (Observer.set_payload).")
      .def(
          "reset",
          [](MomentumObserver& o, const Array& q, const Array& v, const Array& tau_d0) {
            const int n = o.n();
            o.reset(vector_data(q, n, "q"), vector_data(v, n, "v"),
                    vector_data(tau_d0, n, "tau_d0"));
          },
          "q"_a, "v"_a, "tau_d0"_a,
          "Set the state at q [rad], q_dot [rad/s] with the estimate tau_d0 [N·m].")
      .def_property_readonly(
          "tau_hat", [](const MomentumObserver& o) { return to_array(o.tau_hat()); },
          "A copy of the estimate tau_hat_d [N·m].")
      .def_property_readonly(
          "momentum", [](const MomentumObserver& o) { return to_array(o.state_a()); },
          "A copy of the momentum estimate (GMO: p_hat, FTO: z1) [N·m·s].")
      .def("__copy__", [](const MomentumObserver& o) { return MomentumObserver(o); })
      .def("__deepcopy__", [](const MomentumObserver& o, py::dict) { return MomentumObserver(o); },
           "memo"_a);

  py::class_<DetectorState>(m, "DetectorState",
                            "collision.CollisionState's fields (None where it has None).")
      .def_readonly("contact", &DetectorState::contact)
      .def_readonly("collision", &DetectorState::collision)
      .def_readonly("contact_joints", &DetectorState::contact_joints)
      .def_readonly("collision_joints", &DetectorState::collision_joints)
      .def_property_readonly("isolated_link",
                             [](const DetectorState& s) {
                               return s.isolated_link < 0 ? py::object(py::none())
                                                          : py::object(py::int_(s.isolated_link));
                             })
      .def_property_readonly("first_detection_time", [](const DetectorState& s) {
        return optional_time(s.first_detection_time);
      })
      .def_property_readonly("collision_time",
                             [](const DetectorState& s) { return optional_time(s.collision_time); });

  py::class_<Detector>(m, "Detector", "The two-level collision detector (CollisionDetector).")
      .def(py::init<int, const Constants&>(), "n"_a, "constants"_a)
      .def_property_readonly("n", &Detector::n, "Number of joints.")
      .def(
          "set_thresholds",
          [](Detector& d, const Array& contact, const Array& collision, double hysteresis_ratio,
             double min_duration) {
            d.set_thresholds(to_vec(contact, d.n(), "contact"),
                             to_vec(collision, d.n(), "collision"), hysteresis_ratio,
                             min_duration);
          },
          "contact"_a, "collision"_a, "hysteresis_ratio"_a, "min_duration"_a,
          "Thresholds per joint [N·m], the exit ratio (0, 1] and the minimum duration [s].")
      .def("reset", &Detector::reset, "Clear the latch, both levels, the timers and the time.")
      .def("new_stream", &Detector::new_stream,
           "Restart the levels, their timers and the time; the latch stays.")
      .def(
          "update",
          [](Detector& d, double t, const Array& tau_hat) {
            return d.update(t, vector_data(tau_hat, d.n(), "tau_hat")) ==
                   DetectorResult::kAccepted;
          },
          "t"_a, "tau_hat"_a,
          "One sample at t [s] of tau_hat [N·m]; False (nothing changed) for a non-finite "
          "value or a time before the last one.")
      .def_property_readonly("version", &Detector::version,
                             "A counter that changes whenever the state changes.")
      .def_property_readonly("last_time", &Detector::last_time,
                             "The last accepted sample's time [s], or None.")
      .def_property_readonly("state", &Detector::state, "The DetectorState after the last update.")
      .def("__copy__", [](const Detector& d) { return Detector(d); })
      .def("__deepcopy__", [](const Detector& d, py::dict) { return Detector(d); }, "memo"_a);

  m.def("update", &update, "observer"_a, "q"_a, "v"_a, "tau"_a, "h"_a,
        "detector"_a = py::none(), "t"_a = 0.0,
        "One sample of the observer: q [rad], q_dot [rad/s] at its end, the held torque tau "
        "[N·m] over its interval h [s] (the first sample only sets the state). Returns the "
        "estimate [N·m]; with a detector, (estimate, accepted) after the detector's update at "
        "t [s]. Returns None, changing nothing, unless q, v, tau are finite float64 vectors "
        "of length n and h a finite float > 0: the caller then converts them or raises.");
  m.def("run_batch", &run_batch, "observer"_a, "detector"_a, "q"_a, "v"_a, "tau"_a,
        "initialise"_a, "step"_a, "new_stream"_a, "h"_a, "t"_a, "p"_a = py::none(),
        "rigid"_a = py::none(),
        "A recording of N states, (N, n) tables q [rad], v [rad/s], tau [N·m]; per state: "
        "initialise (the observer restarts there), step (it updates over h [s]), new_stream "
        "(the detector's, first), t [s] for the detector; p, rigid: the states' terms from "
        "terms_batch, or None. Returns (tau_hat (N, n) with NaN where not used, contact (N,), "
        "collision (N,), states done, refused): refused when the detector refused the "
        "estimate of the last state done.");
  m.def("terms_batch", &terms_batch, "dynamics"_a, "q"_a, "v"_a,
        "(p, rigid) of every state of (N, n) tables q [rad], v [rad/s], as Dynamics.terms.");
  bind_plant(m);
}
