// Bindings for grammar/retarget.h: BVH rigs onto SMPL-22.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "grammar/retarget.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;

void wrap_retarget(py::module_& m) {
  py::class_<RetargetResult>(m, "RetargetResult")
      .def_readonly("clip", &RetargetResult::clip, "The SMPL-22 motion at the file's rate.")
      .def_property_readonly("source_joints",
                             [](const RetargetResult& r) {
                               return from_rows(r.source_joints, {r.source_joints.rows(), kNumJoints, 3});
                             },
                             "The source rig's points each SMPL joint was mapped to (T x 22 x 3, m, z up).")
      .def_property_readonly("rig", [](const RetargetResult& r) { return std::string(rig_name(r.rig)); })
      .def_readonly("unit", &RetargetResult::unit)
      .def_readonly("trimmed_frames", &RetargetResult::trimmed_frames);

  m.def("detect_rig", [](const BvhMotion& b) { return std::string(rig_name(detect_rig(b))); }, py::arg("motion"));
  m.def(
      "retarget_bvh",
      [](const BvhMotion& b, double unit, double fps, bool trim_tpose) {
        RetargetOptions o;
        o.unit = unit;
        o.fps = fps;
        o.trim_tpose = trim_tpose;
        return retarget_bvh(b, o);
      },
      py::arg("motion"), py::arg("unit") = 0.0, py::arg("fps") = 0.0, py::arg("trim_tpose") = true,
      py::call_guard<py::gil_scoped_release>(),
      "Retargets a BVH motion onto SMPL-22 (metres, z up). unit: metres per file unit (0: detect);\n"
      "fps: frame rate to assume instead of the header's (0: header).");
}
