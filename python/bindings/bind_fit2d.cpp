// Bindings for grammar/fit2d.h: the fit of 2D keypoints with the ground unknown, and its first
// ground estimate. Keypoints are T x 22 x 2 pixel arrays (NaN where none) with T x 22 confidences.
#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "fit_options.h"
#include "grammar/fit2d.h"
#include "init2d_options.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;

namespace {

// Fit2DOptions from a dict: FitOptions' fields (weights laid over keypoint_fit_weights()), plus
// "init2d" (Init2DOptions' fields), "optimise_ground" and "lifted_weight".
Fit2DOptions fit2d_options_from(const py::dict& given) {
  Fit2DOptions o;
  py::dict d;  // given less the keys handled here (a copy: the caller's dict stays as it is)
  for (auto item : given) {
    const std::string key = py::str(item.first);
    if (key == "init2d") o.init = init2d_from(option_dict(item.second, "fit option", key));
    else if (key == "optimise_ground") o.optimise_ground = option_bool(item.second, "fit option", key);
    else if (key == "lifted_weight")
      o.lifted_weight = option_number(item.second, kNonNegative, false, "fit option", key);
    else d[item.first] = item.second;
  }
  o.fit = fit_options_from(d, o.fit);
  return o;
}

Eigen::Vector4d plane_array(const Plane& p) { return Eigen::Vector4d(p(0), p(1), p(2), p(3)); }

}  // namespace

void wrap_fit2d(py::module_& m) {
  m.def("keypoint_fit_weights", []() { return weights_dict(keypoint_fit_weights()); },
        "The rollout fit's default weights for 2D keypoints (DESIGN.md's), as a dict.");

  m.def(
      "estimate_ground_2d",
      [](const MotionClip& clip, const py::object& lifted) {
        const std::optional<LiftedTrack> l = lifted_from(lifted, clip.num_frames());
        return plane_array(estimate_ground_2d(clip, l ? &*l : nullptr));
      },
      py::arg("clip"), py::arg("lifted") = py::none(),
      "The first ground estimate under a motion fitted in a camera's frame: (nx, ny, nz, d), n up; with the\n"
      "lifter's track of its frames (grammar.lifter.lift), from the lifter's up and contacts.");

  m.def(
      "fit_keypoints2d",
      [](MotionModel* model, const PosePrior& prior, const Array& points, const Array& confidence,
         const Eigen::VectorXd& weights, const Mat3& K, const py::dict& options, const py::object& callback,
         const py::object& lifted) {
        RowMatrix p, c;
        keypoints_arguments(points, confidence, "fit_keypoints2d", &p, &c);
        const Fit2DOptions o = fit2d_options_from(options);
        const std::optional<LiftedTrack> l = lifted_from(lifted, static_cast<int>(p.rows()));
        PythonProgress progress(callback);
        const Fit2DResult r = progress.run([&] {
          return fit_keypoints2d(model, prior, p, c, weights, K, o,
                                 [&](const FitReport& report) { return progress(report, report_dict); },
                                 l ? &*l : nullptr);
        });
        py::dict d = fit_result_dict(r.fit);
        d["camera_K"] = r.camera.K;
        d["camera_R"] = r.camera.R;
        d["camera_t"] = Eigen::Vector3d(r.camera.t);
        d["ground_camera"] = plane_array(r.ground_camera);
        d["initial_ground_camera"] = plane_array(r.initial_ground_camera);
        return d;
      },
      py::arg("model").none(true), py::arg("prior"), py::arg("points"), py::arg("confidence"), py::arg("weights"),
      py::arg("K"), py::arg("options") = py::dict(), py::arg("callback") = py::none(), py::arg("lifted") = py::none(),
      "The whole fit of 2D keypoints at 30 Hz with the ground unknown (grammar.fit_keypoints2d is the\n"
      "friendly front end). options: FitOptions' fields (weights over keypoint_fit_weights()), init2d={...},\n"
      "optimise_ground, lifted_weight (the lifted pose in the rollout, Fit2DOptions). Returns dict(clip,\n"
      "contacts, init_clip (world, ground z = 0), timings, cancelled, windows, fallbacks, window_kept,\n"
      "window_reason, window_error_ratio, camera_K, camera_R, camera_t (world to camera), ground_camera,\n"
      "initial_ground_camera). callback as fit_joints3d's. lifted: the lifter's track of the keypoints\n"
      "(grammar.lifter.lift) for the initialiser, the first ground and the rollout, or None. Raises\n"
      "ValueError for a model that fails check_rollout. Releases the GIL.");
}
