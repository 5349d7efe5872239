// The grammar._native module: it only registers errors and calls each binding file's wrap_*().
#include <pybind11/pybind11.h>

#include "grammar/errors.h"

namespace py = pybind11;

void wrap_rotation(py::module_& m);
void wrap_skeleton(py::module_& m);
void wrap_bvh(py::module_& m);
void wrap_motion(py::module_& m);
void wrap_retarget(py::module_& m);
void wrap_state(py::module_& m);
void wrap_weights(py::module_& m);
void wrap_model(py::module_& m);
void wrap_augment(py::module_& m);
void wrap_fit(py::module_& m);
void wrap_init2d(py::module_& m);
void wrap_fit2d(py::module_& m);
void wrap_lifter(py::module_& m);

PYBIND11_MODULE(_native, m) {
  m.doc() = "Native core of GraMMaR for Blender (see the grammar package for documentation).";
  py::register_exception<grammar::FileError>(m, "FileFormatError", PyExc_ValueError);
  // grammar::InvalidArgument derives from std::invalid_argument, which pybind11 maps to ValueError.
  wrap_rotation(m);
  wrap_skeleton(m);
  wrap_bvh(m);
  wrap_motion(m);
  wrap_retarget(m);
  wrap_state(m);
  wrap_weights(m);
  wrap_model(m);
  wrap_augment(m);
  wrap_fit(m);
  wrap_init2d(m);
  wrap_fit2d(m);
  wrap_lifter(m);
}
