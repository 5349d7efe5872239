// Init2DOptions from a dict of its fields, shared by bind_init2d.cpp and bind_fit2d.cpp.
#pragma once

#include <pybind11/pybind11.h>

#include "grammar/init2d.h"

namespace grammar::py_convert {

Init2DOptions init2d_from(const pybind11::dict& d);

}  // namespace grammar::py_convert
