// Bindings for grammar/motion.h: the MotionClip type and the clean-up steps for capture data.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "grammar/motion.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;

namespace {

MotionClip make_clip(double fps, const Array& offsets, const Array& trans, const Array& rotations) {
  if (!(fps > 0)) throw InvalidArgument("fps must be positive, got " + std::to_string(fps));
  expect_shape(offsets, {kNumJoints, 3}, "offsets", "22 x 3");
  expect_shape(trans, {-1, 3}, "trans", "T x 3");
  expect_shape(rotations, {trans.shape(0), kNumJoints, 3}, "rotations", "T x 22 x 3 (T as in trans)");
  expect_finite(offsets, "offsets");
  expect_finite(trans, "trans");
  expect_finite(rotations, "rotations");
  MotionClip clip;
  clip.fps = fps;
  clip.offsets = Eigen::Map<const Offsets>(offsets.data());
  clip.trans = to_rows(trans);
  clip.rotations = to_rows(rotations);
  update_joints(clip);
  return clip;
}

}  // namespace

void wrap_motion(py::module_& m) {
  py::class_<MotionClip>(m, "MotionClip",
                         "SMPL-22 motion: fps, offsets (22 x 3), trans (T x 3, pelvis), rotations (T x 22 x 3\n"
                         "axis-angle, root first), joints (T x 22 x 3, FK of the rest).")
      .def(py::init(&make_clip), py::arg("fps"), py::arg("offsets"), py::arg("trans"), py::arg("rotations"))
      .def_readonly("fps", &MotionClip::fps)
      .def_property_readonly("num_frames", &MotionClip::num_frames)
      .def_property_readonly("offsets", [](const MotionClip& c) { return Eigen::MatrixXd(c.offsets); })
      .def_property_readonly("trans", [](const MotionClip& c) { return from_rows(c.trans, {c.num_frames(), 3}); })
      .def_property_readonly("rotations",
                             [](const MotionClip& c) { return from_rows(c.rotations, {c.num_frames(), kNumJoints, 3}); })
      .def_property_readonly("joints",
                             [](const MotionClip& c) { return from_rows(c.joints, {c.num_frames(), kNumJoints, 3}); })
      .def("__len__", &MotionClip::num_frames);

  m.def("resample", [](const MotionClip& c, double fps) { return resample(c, fps); }, py::arg("clip"), py::arg("fps"),
        py::call_guard<py::gil_scoped_release>(),
        "Resamples to `fps` with a Gaussian anti-alias filter when the rate goes down.");
  m.def(
      "resample_signal",
      [](const Array& signal, double fps_in, double fps_out) {
        expect_shape(signal, {-1, -1}, "signal", "T x D");
        const RowMatrix out = resample_signal(to_rows(signal), fps_in, fps_out);
        return from_rows(out, {static_cast<py::ssize_t>(out.rows()), static_cast<py::ssize_t>(out.cols())});
      },
      py::arg("signal"), py::arg("fps_in"), py::arg("fps_out"));
  m.def(
      "glitch_frames",
      [](const Array& joints, double fps, double max_speed) {
        expect_shape(joints, {-1, kNumJoints, 3}, "joints", "T x 22 x 3");
        return Eigen::VectorXi(glitch_frames(to_rows(joints), fps, max_speed));
      },
      py::arg("joints"), py::arg("fps"), py::arg("max_speed") = 20.0,
      "1 for frames entered by a joint moving faster than max_speed (m/s) relative to the pelvis.");
  m.def("slice", &slice, py::arg("clip"), py::arg("begin"), py::arg("end"));
  m.def("estimate_floor", [](const MotionClip& c) { return estimate_floor(c); }, py::arg("clip"),
        "Floor height: the lowest well-populated cluster of resting toe heights, less the toe clearance.");
  m.def(
      "shift_vertically", [](MotionClip c, double dz) { shift_vertically(c, dz); return c; }, py::arg("clip"),
      py::arg("dz"), "A copy of the clip moved up by dz metres.");
  m.def("contact_labels", [](const MotionClip& c) { return Eigen::MatrixXd(contact_labels(c)); }, py::arg("clip"),
        "Contact labels (T x 9) for the contact joints, floor at z = 0, at the clip's own rate.");
  {
    const ContactOptions c;  // contact_labels' rule, for metrics that must use the same thresholds
    py::dict d;
    d["max_speed"] = c.max_speed;
    d["toe_height"] = c.toe_height;
    d["other_height"] = c.other_height;
    d["pelvis_height"] = c.pelvis_height;
    m.attr("CONTACT_OPTIONS") = d;
  }
  m.def("joint_contact_labels", [](const Array& joints, double fps) {
    if (joints.ndim() != 3 || joints.shape(1) != kNumJoints || joints.shape(2) != 3)
      throw InvalidArgument("joint_contact_labels: expected T x 22 x 3 joints, got " + shape_string(joints));
    return Eigen::MatrixXd(contact_labels(to_rows(joints), fps));
  }, py::arg("joints"), py::arg("fps"),
        "contact_labels' rule on joints alone (T x 22 x 3, need not lie on a skeleton), floor at z = 0.");
  m.def("joint_velocities",
        [](const MotionClip& c) { return from_rows(joint_velocities(c), {c.num_frames(), kNumJoints, 3}); },
        py::arg("clip"), "Joint velocities (T x 22 x 3, m/s), central differences.");
}
