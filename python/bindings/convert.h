// Shared numpy <-> Eigen conversions for the binding files: shape checks with clear messages.
#pragma once

#include <exception>
#include <initializer_list>
#include <utility>

#include <cmath>
#include <cstdio>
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

// A dict of a struct's fields through its (name, member) table (kFitWeightFields and the like).
template <class S, class M, size_t N>
py::dict fields_dict(const S& s, const std::pair<const char*, M S::*> (&table)[N]) {
  py::dict d;
  for (const auto& [name, field] : table) d[name] = s.*field;
  return d;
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

// Bridges a native progress callback to Python while the native work runs with the GIL released:
// each call takes the GIL, stops the work on Ctrl-C, else calls `callback(to_dict(report))` (None:
// just continue); a Python exception stops the work too. After the work, finish() rethrows that
// exception or raises KeyboardInterrupt.
class PythonProgress {
 public:
  explicit PythonProgress(py::object callback) : callback_(std::move(callback)) {}
  template <class Report, class ToDict>
  bool operator()(const Report& report, ToDict to_dict) {
    py::gil_scoped_acquire acquire;
    if (PyErr_CheckSignals() != 0) {
      PyErr_Clear();
      interrupted_ = true;
      return false;
    }
    if (callback_.is_none()) return true;
    try {
      return callback_(to_dict(report)).template cast<bool>();
    } catch (...) {
      error_ = std::current_exception();
      return false;
    }
  }
  // Runs fit() with the GIL released (it reports through this object), then finish().
  template <class Fit>
  auto run(Fit&& fit) {
    decltype(fit()) result;
    {
      py::gil_scoped_release release;
      result = fit();
    }
    finish();
    return result;
  }
  void finish() const {
    if (error_) std::rethrow_exception(error_);
    if (interrupted_) {
      PyErr_SetNone(PyExc_KeyboardInterrupt);
      throw py::error_already_set();
    }
  }

 private:
  py::object callback_;
  std::exception_ptr error_;
  bool interrupted_ = false;
};

// The values an option may take: [lo, hi], or (lo, hi] where open_below. Every field of every
// options dict has one, so a bad value is refused at the front door, naming the field, the value
// and the range, instead of reaching Ceres or the fitter.
struct Range {
  double lo, hi;
  bool open_below = false;
  bool contains(double v) const { return std::isfinite(v) && (open_below ? v > lo : v >= lo) && v <= hi; }
  std::string describe() const;
};
constexpr double kHuge = 1e6;
inline constexpr Range kPositive{0.0, kHuge, true};   // sigmas, smoothness scales (0, 1e6]
inline constexpr Range kNonNegative{0.0, kHuge};      // weights, heights [0, 1e6]
inline constexpr Range kIterations{0.0, 100000.0};    // optimiser iterations [0, 100000]
inline constexpr Range kChunk{3.0, 1000000.0};        // frames per solved chunk

inline std::string format_number(double v) {
  char text[32];
  std::snprintf(text, sizeof text, "%.6g", v);
  return text;
}

inline std::string Range::describe() const {
  return (open_below ? "(" : "[") + format_number(lo) + ", " + format_number(hi) + "]";
}

// An options struct from a dict of its fields: each key names a double field in `doubles`, an int
// field in `ints` (each with its Range), or is taken by `other(options, key, value)` (for nested
// and odd fields); any other key throws "unknown <what> '<key>'", a value of the wrong type or
// outside its range "<what> '<key>': expected ..., got ...". Fields not in the dict keep their
// defaults.
template <class T>
struct DoubleField {
  const char* name;
  double T::*field;
  Range range;
};
template <class T>
struct IntField {
  const char* name;
  int T::*field;
  Range range;
};
template <class T>
using DoubleFields = std::initializer_list<DoubleField<T>>;
template <class T>
using IntFields = std::initializer_list<IntField<T>>;

inline std::string shown_value(py::handle value) {
  std::string s = py::repr(value);
  return s.size() > 40 ? s.substr(0, 40) + "..." : s;
}

// A number of an options dict, checked: a real number (an integer for ints) within its range.
inline double option_number(py::handle value, const Range& range, bool integer, const std::string& what,
                            const std::string& key) {
  const bool is_bool = PyBool_Check(value.ptr());
  const bool ok_type = !is_bool && (integer ? PyIndex_Check(value.ptr()) != 0
                                            : PyNumber_Check(value.ptr()) && !PyComplex_Check(value.ptr()));
  double v = std::nan("");
  if (ok_type) {
    try {
      v = integer ? static_cast<double>(value.cast<long long>()) : value.cast<double>();
    } catch (const py::cast_error&) {
      v = std::nan("");
    }
  }
  if (!ok_type || !range.contains(v))
    throw InvalidArgument(what + " '" + key + "': expected " + (integer ? "an integer" : "a number") + " in " +
                          range.describe() + ", got " + shown_value(value));
  return v;
}

// A nested options dict (the value of key), checked.
inline py::dict option_dict(py::handle value, const std::string& what, const std::string& key) {
  if (!py::isinstance<py::dict>(value))
    throw InvalidArgument(what + " '" + key + "': expected a dict of options, got " + shown_value(value));
  return py::reinterpret_borrow<py::dict>(value);
}

// A yes/no option (the value of key), checked.
inline bool option_bool(py::handle value, const std::string& what, const std::string& key) {
  if (!PyBool_Check(value.ptr()))
    throw InvalidArgument(what + " '" + key + "': expected True or False, got " + shown_value(value));
  return value.ptr() == Py_True;
}

// The fields named in d laid over o (the others keep o's values).
template <class T, class Other>
T options_over(T o, const py::dict& d, DoubleFields<T> doubles, IntFields<T> ints, const char* what, Other other) {
  for (auto item : d) {
    if (!py::isinstance<py::str>(item.first))
      throw InvalidArgument(std::string(what) + " names must be text, got " + shown_value(item.first));
    const std::string key = py::str(item.first);
    bool known = other(o, key, item.second);
    for (const auto& f : doubles)
      if (key == f.name) o.*(f.field) = option_number(item.second, f.range, false, what, key), known = true;
    for (const auto& f : ints)
      if (key == f.name)
        o.*(f.field) = static_cast<int>(option_number(item.second, f.range, true, what, key)), known = true;
    if (!known) throw InvalidArgument(std::string("unknown ") + what + " '" + key + "'");
  }
  return o;
}

template <class T, class Other>
T options_from_dict(const py::dict& d, DoubleFields<T> doubles, IntFields<T> ints, const char* what, Other other) {
  return options_over<T>(T(), d, doubles, ints, what, other);
}

template <class T>
T options_from_dict(const py::dict& d, DoubleFields<T> doubles, IntFields<T> ints, const char* what) {
  return options_from_dict<T>(d, doubles, ints, what, [](T&, const std::string&, py::handle) { return false; });
}

}  // namespace grammar::py_convert
