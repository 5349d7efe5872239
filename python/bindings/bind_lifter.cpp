// Bindings for grammar/lifter.h. Python sees a track as rows (T x 90 inputs, T x 22 x 3 joints) and
// a training batch as S x F x D arrays (S sequences of F frames); the native side keeps frames as
// columns.
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "grammar/lifter.h"
#include "init2d_options.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;
using namespace pybind11::literals;

namespace {

using Metadata = std::vector<std::pair<std::string, std::string>>;

// An N x width or S x F x width float array as width x (S * F) columns; frames = F (N for 2D).
nn::Matrix columns(const FloatArray& a, int width, const char* what, int* frames = nullptr) {
  const bool batch = a.ndim() == 3;
  if ((a.ndim() != 2 && !batch) || a.shape(a.ndim() - 1) != width || a.size() == 0)
    throw InvalidArgument(std::string(what) + ": expected " + (frames ? "S x F x " : "T x ") + std::to_string(width) +
                          " with frames, got " + shape_string(a));
  const float* p = a.data();
  for (py::ssize_t i = 0; i < a.size(); ++i)
    if (!std::isfinite(p[i])) throw InvalidArgument(std::string(what) + " holds NaN or infinite values");
  if (frames) *frames = static_cast<int>(a.shape(a.ndim() - 2));
  return Eigen::Map<const RowMatrixXf>(p, a.size() / width, width).transpose().cast<nn::Scalar>();
}

FloatArray frame_rows(const nn::Matrix& m) {
  FloatArray a(std::vector<py::ssize_t>{static_cast<py::ssize_t>(m.cols()), static_cast<py::ssize_t>(m.rows())});
  Eigen::Map<RowMatrixXf>(a.mutable_data(), m.cols(), m.rows()) = m.transpose().cast<float>();
  return a;
}

py::dict loss_dict(const LifterLoss& l) {
  return py::dict("total"_a = l.total, "joints"_a = l.joints, "depth"_a = l.depth, "up"_a = l.up,
                  "contacts"_a = l.contacts, "joint_error"_a = l.joint_error);
}

Metadata metadata_from(const py::dict& d) {
  Metadata m;
  for (auto item : d) m.emplace_back(py::str(item.first), py::str(item.second));
  return m;
}

LifterTrainOptions train_options(double learning_rate, double clip_norm, const py::dict& weights) {
  LifterTrainOptions o;
  o.learning_rate = static_cast<float>(learning_rate);
  o.clip_norm = static_cast<float>(clip_norm);
  for (auto item : weights) {
    const std::string key = py::str(item.first);
    double* field = key == "joints" ? &o.weights.joints : key == "depth" ? &o.weights.depth
                    : key == "up" ? &o.weights.up : key == "contacts" ? &o.weights.contacts : nullptr;
    if (!field) throw InvalidArgument("lifter loss weight: unknown key '" + key + "' (joints, depth, up, contacts)");
    *field = item.second.cast<double>();
    if (!(*field >= 0)) throw InvalidArgument("lifter loss weight '" + key + "': expected >= 0");
  }
  return o;
}

}  // namespace

void wrap_lifter(py::module_& m) {
  m.attr("LIFTER_INPUT_SIZE") = kLifterInputSize;
  m.attr("LIFTER_OUTPUT_SIZE") = kLifterOutputSize;
  m.attr("LIFTER_FILE_KIND") = kLifterFileKind;
  m.def(
      "lifter_input",
      [](const Array& points, const Array& confidence, const Mat3& K) {
        RowMatrix p, c;
        keypoints_arguments(points, confidence, "lifter_input", &p, &c);
        return frame_rows(lifter_input(p, c, K));
      },
      "points"_a, "confidence"_a, "K"_a,
      "The lifter's input (T x 90 float32) for T x 22 x 2 pixel keypoints (NaN where none), T x 22 "
      "confidences and the 3 x 3 intrinsics.");

  py::class_<Lifter>(m, "Lifter", "The 2D-to-3D lifter (grammar/lifter.h).")
      .def(py::init([](int channels, int blocks) { return Lifter(LifterConfig{channels, blocks}); }),
           "channels"_a = 256, "blocks"_a = 3)
      .def("init", &Lifter::init, "seed"_a, "He initialisation from a seed.")
      .def_static(
          "load", [](const std::string& path) { return Lifter::from_weight_file(read_weight_file(path), path); },
          "path"_a, py::call_guard<py::gil_scoped_release>(), "A lifter from its weight file.")
      .def(
          "save",
          [](const Lifter& l, const std::string& path, const py::dict& metadata) {
            write_weight_file(path, l.to_weight_file(metadata_from(metadata)));
          },
          "path"_a, "metadata"_a = py::dict(), "Writes the weight file (atomically), with text metadata.")
      .def(
          "lift",
          [](const Lifter& l, const FloatArray& input) {
            if (input.ndim() != 2) throw InvalidArgument("Lifter.lift: expected one track, T x 90, got " + shape_string(input));
            const nn::Matrix x = columns(input, kLifterInputSize, "Lifter.lift: input");
            LiftedTrack t;
            {
              py::gil_scoped_release release;
              t = l.lift(x);
            }
            const py::ssize_t T = t.joints.rows();
            return py::dict("joints"_a = from_rows(t.joints, {T, kNumJoints, 3}), "depth"_a = t.depth,
                            "up"_a = from_rows(t.up, {T, 3}), "contacts"_a = from_rows(t.contacts, {T, kNumContactJoints}));
          },
          "input"_a,
          "A track's lifter_input (T x 90) lifted: joints T x 22 x 3 root-relative in the camera, depth T (m), "
          "up T x 3 (unit, camera), contacts T x 9 (probabilities).")
      .def(
          "forward",
          [](const Lifter& l, const FloatArray& input) {
            if (input.ndim() != 3) throw InvalidArgument("Lifter.forward: expected S x F x 90, got " + shape_string(input));
            int frames = 0;
            const nn::Matrix x = columns(input, kLifterInputSize, "Lifter.forward: input", &frames);
            nn::Matrix y;
            {
              py::gil_scoped_release release;
              y = l.forward(x, frames, nullptr);
            }
            FloatArray out = frame_rows(y);
            return out.reshape({input.shape(0), input.shape(1), static_cast<py::ssize_t>(kLifterOutputSize)});
          },
          "input"_a, "The raw outputs (S x F x 76) of S sequences of F frames (S x F x 90).")
      .def_property_readonly("receptive_field", &Lifter::receptive_field)
      .def_property_readonly("parameter_count",
                             [](Lifter& l) { return nn::count_parameters(l.parameters()); })
      .def_property_readonly("architecture", [](const Lifter& l) { return l.config().describe(); });

  py::class_<LifterTrainer>(m, "LifterTrainer", "Adam on a lifter, one batch at a time (grammar/lifter.h).")
      .def(py::init([](const Lifter& lifter, double learning_rate, double clip_norm, const py::dict& weights) {
             return std::make_unique<LifterTrainer>(lifter, train_options(learning_rate, clip_norm, weights));
           }),
           "lifter"_a, "learning_rate"_a = 1e-3, "clip_norm"_a = 10.0, "weights"_a = py::dict())
      .def(
          "step",
          [](LifterTrainer& t, const FloatArray& input, const FloatArray& target) {
            int frames = 0, target_frames = 0;
            const nn::Matrix x = columns(input, kLifterInputSize, "LifterTrainer.step: input", &frames);
            const nn::Matrix y = columns(target, kLifterOutputSize, "LifterTrainer.step: target", &target_frames);
            if (x.cols() != y.cols() || frames != target_frames)
              throw InvalidArgument("LifterTrainer.step: input " + shape_string(input) + " and target " +
                                    shape_string(target) + " hold different sequences");
            py::gil_scoped_release release;
            return t.step(x, y, frames);
          },
          "input"_a, "target"_a, "One update on S x F x 90 inputs and S x F x 76 targets; returns the loss before it.")
      .def(
          "evaluate",
          [](const LifterTrainer& t, const FloatArray& input, const FloatArray& target) {
            int frames = 0, target_frames = 0;
            const nn::Matrix x = columns(input, kLifterInputSize, "LifterTrainer.evaluate: input", &frames);
            const nn::Matrix y = columns(target, kLifterOutputSize, "LifterTrainer.evaluate: target", &target_frames);
            if (x.cols() != y.cols() || frames != target_frames)
              throw InvalidArgument("LifterTrainer.evaluate: input and target hold different sequences");
            py::gil_scoped_release release;
            return t.evaluate(x, y, frames);
          },
          "input"_a, "target"_a, "The loss without an update.")
      .def("set_learning_rate", &LifterTrainer::set_learning_rate, "learning_rate"_a)
      .def_property_readonly("steps", &LifterTrainer::steps)
      .def_property_readonly("lifter", [](const LifterTrainer& t) { return t.lifter(); }, "A copy of the weights.")
      .def(
          "save_checkpoint",
          [](LifterTrainer& t, const std::string& path, const py::dict& metadata) {
            t.save_checkpoint(path, metadata_from(metadata));
          },
          "path"_a, "metadata"_a = py::dict())
      .def(
          "resume",
          [](LifterTrainer& t, const std::string& path) {
            py::dict d;
            for (const auto& [k, v] : t.resume(path)) d[py::str(k)] = v;
            return d;
          },
          "path"_a, "Restores weights and Adam's moments; returns the checkpoint's metadata.");

  py::class_<LifterLoss>(m, "LifterLoss")
      .def_readonly("total", &LifterLoss::total)
      .def_readonly("joints", &LifterLoss::joints)
      .def_readonly("depth", &LifterLoss::depth)
      .def_readonly("up", &LifterLoss::up)
      .def_readonly("contacts", &LifterLoss::contacts)
      .def_readonly("joint_error", &LifterLoss::joint_error)
      .def("as_dict", &loss_dict);
}
