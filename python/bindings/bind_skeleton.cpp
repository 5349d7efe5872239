// Bindings for grammar/skeleton.h: names, topology, template bones, batched FK and its gradient.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "convert.h"
#include "grammar/skeleton.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;

namespace {

Offsets to_offsets(const Array& offsets) {
  expect_shape(offsets, {kNumJoints, 3}, "offsets", "22 x 3");
  expect_finite(offsets, "offsets");
  return Eigen::Map<const Offsets>(offsets.data());
}

// trans T x 3, rotations T x 22 x 3 (or one frame: 3 and 22 x 3) -> joints, globals.
py::tuple fk_batch(const Array& trans, const Array& rotations, const Array& offsets) {
  const bool single = trans.ndim() == 1;
  if (single) {
    expect_shape(trans, {3}, "trans", "3 or T x 3");
    expect_shape(rotations, {kNumJoints, 3}, "rotations", "22 x 3 for one frame");
  } else {
    expect_shape(trans, {-1, 3}, "trans", "T x 3");
    expect_shape(rotations, {trans.shape(0), kNumJoints, 3}, "rotations",
                 ("T x 22 x 3 with T = " + std::to_string(trans.shape(0))).c_str());
  }
  expect_finite(trans, "trans");
  expect_finite(rotations, "rotations");
  const Offsets bones = to_offsets(offsets);
  const py::ssize_t T = single ? 1 : trans.shape(0);
  Array joints(std::vector<py::ssize_t>{T, kNumJoints, 3}), globals(std::vector<py::ssize_t>{T, kNumJoints, 3, 3});
  const double* tr = trans.data();
  const double* rot = rotations.data();
  double* jo = joints.mutable_data();
  double* gl = globals.mutable_data();
  {
    py::gil_scoped_release release;
    for (py::ssize_t t = 0; t < T; ++t) {
      const FkResult fk = forward_kinematics(Vec3(tr + 3 * t), Eigen::Map<const JointRotations>(rot + 66 * t), bones);
      Eigen::Map<JointPositions>(jo + 66 * t) = fk.positions;
      for (int j = 0; j < kNumJoints; ++j)
        Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(gl + 9 * (t * kNumJoints + j)) = fk.globals[j];
    }
  }
  if (single) return py::make_tuple(joints[py::int_(0)], globals[py::int_(0)]);
  return py::make_tuple(joints, globals);
}

py::tuple fk_backward(const Array& trans, const Array& rotations, const Array& offsets, const Array& grad_joints) {
  expect_shape(trans, {3}, "trans", "3");
  expect_shape(rotations, {kNumJoints, 3}, "rotations", "22 x 3");
  expect_shape(grad_joints, {kNumJoints, 3}, "grad_joints", "22 x 3");
  expect_finite(trans, "trans");
  expect_finite(rotations, "rotations");
  expect_finite(grad_joints, "grad_joints");
  const Offsets bones = to_offsets(offsets);
  const JointRotations rot = Eigen::Map<const JointRotations>(rotations.data());
  const FkResult fk = forward_kinematics(Vec3(trans.data()), rot, bones);
  const FkGradient g = forward_kinematics_backward(rot, bones, fk, Eigen::Map<const JointPositions>(grad_joints.data()));
  return py::make_tuple(Vec3(g.trans), Eigen::MatrixXd(g.rotations), Eigen::MatrixXd(g.offsets));
}

}  // namespace

void wrap_skeleton(py::module_& m) {
  std::vector<std::string> names(kJointNames.begin(), kJointNames.end());
  m.attr("JOINT_NAMES") = py::tuple(py::cast(names));
  m.attr("PARENTS") = py::tuple(py::cast(std::vector<int>(kParents.begin(), kParents.end())));
  m.attr("CONTACT_JOINTS") = py::tuple(py::cast(std::vector<int>(kContactJoints.begin(), kContactJoints.end())));
  m.def("template_offsets", [] { return Eigen::MatrixXd(template_offsets()); },
        "Bone offsets (22 x 3, metres) of an SMPL-like neutral body, z up, facing +y.");
  m.def("forward_kinematics", &fk_batch, py::arg("trans"), py::arg("rotations"), py::arg("offsets"),
        "Joint positions (T x 22 x 3) and global rotations (T x 22 x 3 x 3) from pelvis positions (T x 3),\n"
        "axis-angle rotations (T x 22 x 3, root first) and bone offsets (22 x 3). One frame: drop T.");
  m.def("forward_kinematics_backward", &fk_backward, py::arg("trans"), py::arg("rotations"), py::arg("offsets"),
        py::arg("grad_joints"),
        "Gradients (trans, rotations, offsets) of a loss whose gradient with respect to the joints is grad_joints.");
}
