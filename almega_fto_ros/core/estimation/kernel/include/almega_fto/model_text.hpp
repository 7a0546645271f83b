// A Pinocchio model from its serialized text (Model.saveToString on the Python side). Declared
// here and compiled once (model_text.cpp): Boost.Serialization's templates for the whole joint
// variant are the costliest part of the kernel's build, and the observers' and the plant's
// files need only this one function of them.

#pragma once

#include <pinocchio/multibody/model.hpp>

#include <string>

namespace almega_fto {

// The model the text describes, gravity included; throws on a text that is not one.
pinocchio::Model model_from_text(const std::string& text);

}  // namespace almega_fto
