// Init2DOptions from a dict of its fields and the keypoint arguments' checks, shared by
// bind_init2d.cpp and bind_fit2d.cpp.
#pragma once

#include <optional>

#include <pybind11/pybind11.h>

#include "convert.h"
#include "grammar/init2d.h"

namespace grammar::py_convert {

Init2DOptions init2d_from(const pybind11::dict& d);

// points (T x 22 x 2) and confidence (T x 22) as rows, checked; `what` names the caller in errors.
void keypoints_arguments(const Array& points, const Array& confidence, const char* what, RowMatrix* p,
                         RowMatrix* c);

// A lifted track from the dict grammar.lifter.lift returns (joints T x 22 x 3, depth T, up T x 3,
// contacts T x 9), or nothing for None; checked against T frames.
std::optional<LiftedTrack> lifted_from(const pybind11::object& lifted, int T);

}  // namespace grammar::py_convert
