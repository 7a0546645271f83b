// The one translation unit with Pinocchio's serialization (include/almega_fto/model_text.hpp).

#include "include/almega_fto/model_text.hpp"

#include <pinocchio/serialization.hpp>

namespace almega_fto {

pinocchio::Model model_from_text(const std::string& text) {
  pinocchio::Model model;
  model.loadFromString(text);
  return model;
}

}  // namespace almega_fto
