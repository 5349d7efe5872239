// Bindings for grammar/rotation.h: single rotations as numpy arrays.
#include <pybind11/eigen.h>

#include "convert.h"
#include "grammar/rotation.h"

namespace py = pybind11;
using namespace grammar;

void wrap_rotation(py::module_& m) {
  m.def("exp_so3", &exp_so3, py::arg("axis_angle"), "Rotation matrix of an axis-angle vector.");
  m.def("log_so3", &log_so3, py::arg("matrix"), "Axis-angle vector (|w| <= pi) of a rotation matrix.");
  m.def("axis_angle_to_quaternion", &axis_angle_to_quaternion, py::arg("axis_angle"), "Unit quaternion (w, x, y, z).");
  m.def("quaternion_to_axis_angle", &quaternion_to_axis_angle, py::arg("quaternion"));
  m.def("matrix_to_rot6d", &matrix_to_rot6d, py::arg("matrix"), "First two columns, stacked.");
  m.def("rot6d_to_matrix", [](const Vec6& r) { return rot6d_to_matrix(r); }, py::arg("rot6d"));
}
