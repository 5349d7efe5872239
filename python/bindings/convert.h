// Shared numpy <-> Eigen conversions for the binding files: shape checks with clear messages.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "grammar/errors.h"
#include "grammar/motion.h"

namespace grammar::py_convert {

namespace py = pybind11;
using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;
using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;
using RowMatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

inline std::string shape_string(const py::array& a) {
  std::string s;
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? " x " : "") + std::to_string(a.shape(i));
  return a.ndim() == 0 ? "a scalar" : s;
}

// Checks that `a` has the given trailing shape (dims) after any number of leading dims = lead.
inline void expect_shape(const Array& a, const std::vector<py::ssize_t>& dims, const char* what, const char* expected) {
  bool ok = a.ndim() == static_cast<py::ssize_t>(dims.size());
  for (size_t i = 0; ok && i < dims.size(); ++i) ok = dims[i] < 0 || a.shape(i) == dims[i];
  if (!ok) throw InvalidArgument(std::string(what) + ": expected " + expected + ", got " + shape_string(a));
}

inline void expect_finite(const Array& a, const char* what) {
  const double* p = a.data();
  for (py::ssize_t i = 0; i < a.size(); ++i)
    if (!std::isfinite(p[i])) throw InvalidArgument(std::string(what) + " holds NaN or infinite values");
}

// A T x (J*D) row-major matrix from a T x J x D array.
inline RowMatrix to_rows(const Array& a) {
  const py::ssize_t T = a.shape(0);
  const py::ssize_t width = T ? a.size() / T : 0;
  return Eigen::Map<const RowMatrix>(a.data(), T, width);
}

// A new array of the given shape holding the matrix's data.
inline Array from_rows(const RowMatrix& m, std::vector<py::ssize_t> shape) {
  Array out(shape);
  std::copy(m.data(), m.data() + m.size(), out.mutable_data());
  return out;
}

}  // namespace grammar::py_convert
