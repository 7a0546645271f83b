// A Pinocchio model from its chain's text (include/almega_fto/model_text.hpp).

#include "include/almega_fto/model_text.hpp"

#include <cstddef>
#include <sstream>
#include <stdexcept>
#include <string>

namespace almega_fto {

namespace {

using pinocchio::SE3;

// Reads the numbers and words of one line; says which line failed.
class Line {
 public:
  Line(const std::string& line, std::size_t number) : in_(line), number_(number) {}

  double real() {
    double x = 0.0;
    if (!(in_ >> x)) fail("a number");
    return x;
  }
  long integer() {
    long i = 0;
    if (!(in_ >> i)) fail("an integer");
    return i;
  }
  std::string word() {
    std::string w;
    if (!(in_ >> w)) fail("a word");
    return w;
  }
  // The rest of the line, one space after the last field (a name may hold spaces).
  std::string rest() {
    std::string r;
    std::getline(in_ >> std::ws, r);
    if (r.empty()) fail("a name");
    return r;
  }
  Eigen::Vector3d vec3() {
    const double x = real(), y = real(), z = real();
    return Eigen::Vector3d(x, y, z);
  }
  // Rotation row by row, then translation.
  SE3 placement() {
    Eigen::Matrix3d r;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) r(i, j) = real();
    const Eigen::Vector3d t = vec3();
    return SE3(r, t);
  }
  // Mass, centre of mass (3), then the rotational inertia about it: xx xy yy xz yz zz.
  pinocchio::Inertia inertia() {
    const double mass = real();
    const Eigen::Vector3d lever = vec3();
    double s[6];
    for (double& x : s) x = real();
    return pinocchio::Inertia(mass, lever, pinocchio::Symmetric3(s[0], s[1], s[2], s[3], s[4],
                                                                 s[5]));
  }
  [[noreturn]] void fail(const std::string& what) const {
    throw std::invalid_argument("model text, line " + std::to_string(number_) + ": expected " +
                                what);
  }

 private:
  std::istringstream in_;
  std::size_t number_;
};

pinocchio::JointModel joint_model(const std::string& type, const Eigen::Vector3d& axis,
                                  Line& line) {
  using namespace pinocchio;
  if (type == "JointModelRX") return JointModelRX();
  if (type == "JointModelRY") return JointModelRY();
  if (type == "JointModelRZ") return JointModelRZ();
  if (type == "JointModelPX") return JointModelPX();
  if (type == "JointModelPY") return JointModelPY();
  if (type == "JointModelPZ") return JointModelPZ();
  if (type == "JointModelRevoluteUnaligned") return JointModelRevoluteUnaligned(axis);
  if (type == "JointModelPrismaticUnaligned") return JointModelPrismaticUnaligned(axis);
  line.fail("a revolute or prismatic joint type, not '" + type + "'");
}

}  // namespace

pinocchio::Model model_from_text(const std::string& text) {
  std::istringstream in(text);
  std::string raw;
  std::size_t number = 0;
  auto next = [&]() {
    if (!std::getline(in, raw)) {
      throw std::invalid_argument("model text ends at line " + std::to_string(number));
    }
    return Line(raw, ++number);
  };
  {
    Line head = next();
    if (head.word() != kModelTextMagic || head.integer() != kModelTextVersion) {
      head.fail(std::string(kModelTextMagic) + " " + std::to_string(kModelTextVersion));
    }
  }
  pinocchio::Model model;
  // the next line, which must start with `word`
  auto entry = [&](const char* word) {
    Line line = next();
    if (line.word() != word) line.fail(word);
    return line;
  };
  {
    Line g = entry("gravity");
    const Eigen::Vector3d linear = g.vec3();
    const Eigen::Vector3d angular = g.vec3();
    model.gravity = pinocchio::Motion(linear, angular);
  }
  const long joints = entry("joints").integer();
  for (long k = 0; k < joints; ++k) {
    // joint TYPE PARENT AXIS(3) PLACEMENT(12) INERTIA(10) ARMATURE NAME
    Line j = entry("joint");
    const std::string type = j.word();
    const long parent = j.integer();
    if (parent < 0 || parent >= static_cast<long>(model.njoints)) j.fail("a parent joint");
    const Eigen::Vector3d axis = j.vec3();
    const SE3 placement = j.placement();
    const pinocchio::Inertia inertia = j.inertia();
    const double armature = j.real();
    const std::string name = j.rest();
    const pinocchio::JointIndex id = model.addJoint(
        static_cast<pinocchio::JointIndex>(parent), joint_model(type, axis, j), placement, name);
    model.inertias[id] = inertia;
    model.armature[model.idx_vs[id]] = armature;
  }
  const long frames = entry("frames").integer();
  for (long k = 0; k < frames; ++k) {
    // frame TYPE PARENT_JOINT PARENT_FRAME PLACEMENT(12) INERTIA(10) NAME
    Line f = entry("frame");
    const auto type = static_cast<pinocchio::FrameType>(f.integer());
    const long joint = f.integer();
    const long parent = f.integer();
    if (joint < 0 || joint >= static_cast<long>(model.njoints)) f.fail("a parent joint");
    // a frame before it, or itself: a joint that buildReducedModel locked becomes a fixed
    // frame whose parent frame is its own index
    if (parent < 0 || parent > static_cast<long>(model.nframes)) f.fail("a parent frame");
    const SE3 placement = f.placement();
    const pinocchio::Inertia inertia = f.inertia();
    const std::string name = f.rest();
    model.addFrame(pinocchio::Frame(name, static_cast<pinocchio::JointIndex>(joint),
                                    static_cast<pinocchio::FrameIndex>(parent), placement, type,
                                    inertia),
                   false);
  }
  return model;
}

}  // namespace almega_fto
