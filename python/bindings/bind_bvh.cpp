// Bindings for grammar/bvh.h: read a BVH file, inspect its rig, run its forward kinematics.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "grammar/bvh.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;

namespace {

const char* channel_name(BvhChannel c) {
  static const char* names[] = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"};
  return names[static_cast<int>(c)];
}

}  // namespace

void wrap_bvh(py::module_& m) {
  py::class_<BvhMotion>(m, "BvhMotion", "A parsed BVH file: rig, frame time and channel values.")
      .def_readonly("source", &BvhMotion::source)
      .def_readonly("frame_time", &BvhMotion::frame_time)
      .def_property_readonly("num_frames", &BvhMotion::num_frames)
      .def_property_readonly("joint_names", [](const BvhMotion& b) {
        std::vector<std::string> n;
        for (const auto& j : b.joints) n.push_back(j.name);
        return n;
      })
      .def_property_readonly("parents", [](const BvhMotion& b) {
        std::vector<int> p;
        for (const auto& j : b.joints) p.push_back(j.parent);
        return p;
      })
      .def_property_readonly("offsets", [](const BvhMotion& b) {
        Eigen::MatrixXd o(b.joints.size(), 3);
        for (size_t i = 0; i < b.joints.size(); ++i) o.row(i) = b.joints[i].offset.transpose();
        return o;
      })
      .def_property_readonly("channels", [](const BvhMotion& b) {
        std::vector<std::vector<std::string>> c;
        for (const auto& j : b.joints) {
          c.emplace_back();
          for (BvhChannel ch : j.channels) c.back().push_back(channel_name(ch));
        }
        return c;
      })
      .def_property_readonly("frames", [](const BvhMotion& b) { return Eigen::MatrixXd(b.frames); },
                             "Channel values, frames x channels (degrees and file units).")
      .def("find", &BvhMotion::find, py::arg("name"), "Index of a joint by name, or -1.");

  m.def("read_bvh", &read_bvh, py::arg("path"), py::call_guard<py::gil_scoped_release>(),
        "Reads a BVH file. Raises FileFormatError naming the file and line for malformed input.");
  m.def("parse_bvh", &parse_bvh, py::arg("text"), py::arg("source") = "<string>",
        "Parses BVH text; errors name `source`.");
  m.def(
      "bvh_forward_kinematics",
      [](const BvhMotion& b) {
        BvhPoses poses;
        {
          py::gil_scoped_release release;
          poses = bvh_forward_kinematics(b);
        }
        Array pos(std::vector<py::ssize_t>{poses.num_frames, poses.num_joints, 3});
        Array rot(std::vector<py::ssize_t>{poses.num_frames, poses.num_joints, 3, 3});
        for (size_t i = 0; i < poses.positions.size(); ++i) {
          Eigen::Map<Eigen::Vector3d>(pos.mutable_data() + 3 * i) = poses.positions[i];
          Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(rot.mutable_data() + 9 * i) = poses.rotations[i];
        }
        return py::make_tuple(pos, rot);
      },
      py::arg("motion"),
      "World positions (F x J x 3, file units and axes) and rotations (F x J x 3 x 3) of every joint.");
}
