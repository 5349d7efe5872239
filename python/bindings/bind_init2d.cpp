// Bindings for grammar/camera.h and grammar/init2d.h: default intrinsics and the 2D initialiser.
// Keypoints are T x 22 x 2 pixel arrays (NaN where none) with T x 22 confidences.
#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "grammar/camera.h"
#include "grammar/init2d.h"
#include "fit_options.h"
#include "init2d_options.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;
using namespace pybind11::literals;

Init2DOptions py_convert::init2d_from(const py::dict& d) {
  using O = Init2DOptions;
  return options_from_dict<O>(d,
                              {{"pixel_sigma", &O::pixel_sigma, kPositive},
                               {"refine_sigma", &O::refine_sigma, kNonNegative},
                               {"pose_prior_weight", &O::pose_prior_weight, kNonNegative},
                               {"translation_smoothness", &O::translation_smoothness, kPositive},
                               {"rotation_smoothness", &O::rotation_smoothness, kPositive},
                               {"height", &O::height, {0.0, 3.0}},
                               {"lifted_weight", &O::lifted_weight, kNonNegative},
                               {"lifted_sigma", &O::lifted_sigma, kPositive}},
                              {{"max_iterations", &O::max_iterations, kIterations},
                               {"lifted_iterations", &O::lifted_iterations, kIterations},
                               {"chunk_frames", &O::chunk_frames, kChunk}},
                              "2D initialiser option");
}

void py_convert::keypoints_arguments(const Array& points, const Array& confidence, const char* what, RowMatrix* p,
                                     RowMatrix* c) {
  if (points.ndim() != 3 || points.shape(1) != kNumJoints || points.shape(2) != 2)
    throw InvalidArgument(std::string(what) + ": expected T x 22 x 2 keypoints, got " + shape_string(points));
  expect_shape(confidence, {points.shape(0), kNumJoints}, (std::string(what) + ": confidence").c_str(), "T x 22");
  *p = to_rows(points);
  *c = to_rows(confidence);
}

std::optional<LiftedTrack> py_convert::lifted_from(const py::object& lifted, int T) {
  if (lifted.is_none()) return std::nullopt;
  const py::dict d = option_dict(lifted, "lifted", "lifted");
  auto field = [&](const char* key) {
    if (!d.contains(key)) throw InvalidArgument(std::string("lifted: missing '") + key + "' (joints, depth, up, contacts)");
    Array a = Array::ensure(d[key]);
    if (!a) {
      PyErr_Clear();
      throw InvalidArgument(std::string("lifted '") + key + "': cannot be read as an array of numbers");
    }
    return a;
  };
  LiftedTrack l;
  const Array joints = field("joints"), depth = field("depth"), up = field("up"), contacts = field("contacts");
  expect_shape(joints, {T, kNumJoints, 3}, "lifted joints", "T x 22 x 3 (the keypoints' frames)");
  expect_shape(depth, {T}, "lifted depth", "T");
  expect_shape(up, {T, 3}, "lifted up", "T x 3");
  expect_shape(contacts, {T, kNumContactJoints}, "lifted contacts", "T x 9");
  l.joints = to_rows(joints);
  l.depth = Eigen::Map<const Eigen::VectorXd>(depth.data(), T);
  l.up = to_rows(up);
  l.contacts = to_rows(contacts);
  l.validate(T);
  return l;
}

void wrap_init2d(py::module_& m) {
  m.def("default_intrinsics", [](int width, int height) { return Camera::from_image_size(width, height).K; },
        py::arg("width"), py::arg("height"),
        "K for an image of width x height pixels: focal length the larger side, principal point the centre.");
  m.def("mean_skeleton", [](const PosePrior& prior) { return Eigen::MatrixXd(mean_skeleton(prior)); },
        py::arg("prior"), "The training data's mean skeleton (22 x 3 rest offsets) the 2D fits start from.");
  m.def("skeleton_height", [](const Offsets& offsets) { return skeleton_height(offsets); }, py::arg("offsets"),
        "The standing height (m) a skeleton's rest offsets (22 x 3) stand for.");
  m.def(
      "fit_initial_2d",
      [](const Array& points, const Array& confidence, const Eigen::VectorXd& weights, const Mat3& K, double fps,
         const PosePrior& prior, const py::dict& options, const py::object& callback, const py::object& lifted) {
        RowMatrix p, c;
        keypoints_arguments(points, confidence, "fit_initial_2d", &p, &c);
        const Init2DOptions o = init2d_from(options);
        const std::optional<LiftedTrack> l = lifted_from(lifted, static_cast<int>(p.rows()));
        PythonProgress progress(callback);
        const InitResult r = progress.run([&] {
          return fit_initial_2d(p, c, weights, K, fps, prior, o, [&](int solve, int solves) {
            return progress(std::make_pair(solve, solves), [](const std::pair<int, int>& s) {
              return py::dict("stage"_a = 0, "batch"_a = s.first, "batches"_a = s.second, "iteration"_a = 0,
                              "cost"_a = 0.0);
            });
          }, l ? &*l : nullptr);
        });
        return init_result_dict(r);
      },
      py::arg("points"), py::arg("confidence"), py::arg("weights"), py::arg("K"), py::arg("fps"), py::arg("prior"),
      py::arg("options") = py::dict(), py::arg("callback") = py::none(), py::arg("lifted") = py::none(),
      "The 2D initialiser: the body fitted to keypoints (T x 22 x 2 pixels) seen by a camera with\n"
      "intrinsics K, in the camera's frame (x right, y down, z forward). Returns dict(clip, iterations,\n"
      "final_cost, cancelled). callback(dict) after every iteration; False cancels. lifted: the lifter's track\n"
      "(grammar.lifter.lift) of these keypoints, or None. Releases the GIL.");
}
