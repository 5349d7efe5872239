// Bindings for grammar/weights.h: weight files read as and written from dicts of float32 arrays.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "convert.h"
#include "grammar/weights.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;

namespace {

std::string type_name(const py::handle& h) { return py::str(py::type::handle_of(h).attr("__name__")); }

// A dict key or value that must be str, as a UTF-8 std::string.
std::string text(const py::handle& h, const std::string& what) {
  if (!py::isinstance<py::str>(h)) throw InvalidArgument(what + " must be str, got " + type_name(h));
  return h.cast<std::string>();
}

py::dict to_python(const WeightFile& f) {
  py::dict metadata;
  for (const auto& [key, value] : f.metadata) metadata[py::str(key)] = py::str(value);
  py::dict tensors;
  for (const auto& [name, m] : f.tensors) {
    FloatArray a(std::vector<py::ssize_t>{static_cast<py::ssize_t>(m.rows()), static_cast<py::ssize_t>(m.cols())});
    Eigen::Map<RowMatrixXf>(a.mutable_data(), m.rows(), m.cols()) = m;
    tensors[py::str(name)] = a;
  }
  py::dict out;
  out["kind"] = py::str(f.kind);
  out["metadata"] = metadata;
  out["tensors"] = tensors;
  return out;
}

WeightFile from_python(const std::string& kind, const py::dict& metadata, const py::dict& tensors) {
  WeightFile f;
  f.kind = kind;
  for (const auto& [key, value] : metadata) {
    std::string k = text(key, "a metadata key");
    std::string v = text(value, "the value of metadata key '" + k + "'");
    f.metadata.emplace_back(std::move(k), std::move(v));
  }
  for (const auto& [key, value] : tensors) {
    std::string name = text(key, "a tensor name");
    FloatArray a = FloatArray::ensure(value);
    if (!a) throw InvalidArgument("tensor '" + name + "': cannot be converted to a float32 array (got " +
                                  type_name(value) + ")");
    if (a.ndim() != 2)
      throw InvalidArgument("tensor '" + name + "': expected a 2-D array (rows x cols), got " + shape_string(a));
    Eigen::MatrixXf m = Eigen::Map<const RowMatrixXf>(a.data(), a.shape(0), a.shape(1));
    f.tensors.emplace_back(std::move(name), std::move(m));
  }
  return f;
}

}  // namespace

void wrap_weights(py::module_& m) {
  m.attr("WEIGHT_FILE_VERSION") = kWeightFileVersion;
  m.def(
      "read_weight_file",
      [](const std::string& path) {
        WeightFile f;
        {
          py::gil_scoped_release release;
          f = read_weight_file(path);
        }
        return to_python(f);
      },
      py::arg("path"),
      "Reads a GraMMaR weight file as dict(kind=str, metadata=dict[str, str], tensors=dict[str, ndarray]),\n"
      "metadata and tensors in file order, each tensor a 2-D float32 array (rows x cols).\n"
      "Raises FileFormatError naming the file and what is wrong with it: not a weight file, a newer\n"
      "version, truncated, corrupt (checksum mismatch), trailing bytes, and the like.");
  m.def(
      "write_weight_file",
      [](const std::string& path, const std::string& kind, const py::dict& metadata, const py::dict& tensors) {
        const WeightFile f = from_python(kind, metadata, tensors);
        py::gil_scoped_release release;
        write_weight_file(path, f);
      },
      py::arg("path"), py::arg("kind"), py::arg("metadata"), py::arg("tensors"),
      "Writes a GraMMaR weight file atomically (to path + '.tmp', then renamed over path).\n"
      "kind: what the weights are for, e.g. 'grammar-cvae' (non-empty). metadata: dict[str, str].\n"
      "tensors: dict[str, 2-D array-like], stored as float32 in dict order. Raises ValueError for an\n"
      "empty kind or name, non-str metadata, a tensor that is not 2-D, or NaN or infinite values\n"
      "(float64 values beyond the float32 range become infinite); FileFormatError when the file\n"
      "cannot be written.");
}
