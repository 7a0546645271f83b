// A Pinocchio model from a plain text of its chain (../../model_text.py writes it from the
// Python side's pinocchio.Model): the gravity, every joint (its type, parent, placement,
// inertia and armature) and every frame, each number as Python's repr writes a float, so the
// model read is the one written, bit for bit. The arms' joints only: revolute and prismatic,
// about an axis of the joint frame or any other. Compiled once (model_text.cpp); it replaced
// Pinocchio's Boost.Serialization text, whose templates for the whole joint variant took 13 s
// of the kernel's 80 s of compile.

#pragma once

#include <pinocchio/multibody/model.hpp>

#include <string>

namespace almega_fto {

// The version line's word and number: a text of another version is refused.
inline constexpr const char* kModelTextMagic = "almega_fto_model";
inline constexpr int kModelTextVersion = 1;

// The model the text describes, gravity included; throws std::invalid_argument on a text that
// is not one (naming the line) or a joint type it does not know.
pinocchio::Model model_from_text(const std::string& text);

}  // namespace almega_fto
