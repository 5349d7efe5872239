// Init2DOptions from a dict of its fields and the keypoint arguments' checks, shared by
// bind_init2d.cpp and bind_fit2d.cpp.
#pragma once

#include <pybind11/pybind11.h>

#include "convert.h"
#include "grammar/init2d.h"

namespace grammar::py_convert {

Init2DOptions init2d_from(const pybind11::dict& d);

// points (T x 22 x 2) and confidence (T x 22) as rows, checked; `what` names the caller in errors.
void keypoints_arguments(const Array& points, const Array& confidence, const char* what, RowMatrix* p,
                         RowMatrix* c);

}  // namespace grammar::py_convert
