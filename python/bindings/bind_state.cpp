// Bindings for grammar/state.h: motion states x and interaction states g.
#include <pybind11/eigen.h>

#include "convert.h"
#include "grammar/state.h"

namespace py = pybind11;
using namespace grammar;
using namespace grammar::py_convert;

void wrap_state(py::module_& m) {
  m.attr("MOTION_STATE_SIZE") = kMotionStateSize;
  m.attr("INTERACTION_STATE_SIZE") = kInteractionStateSize;
  // state.h's layout, as Python slices of a motion state: x[..., STATE_LAYOUT["joints"]].
  py::dict layout;
  auto part = [&](const char* name, int start, int size) { layout[name] = py::slice(start, start + size, 1); };
  part("trans", kXTrans, 3);
  part("trans_velocity", kXTransVel, 3);
  part("root", kXRoot, 9);
  part("root_angular_velocity", kXRootAngVel, 3);
  part("local_rotations", kXLocals, 9 * kNumBodyJoints);
  part("joints", kXJoints, 3 * kNumJoints);
  part("joint_velocities", kXJointVel, 3 * kNumJoints);
  m.attr("STATE_LAYOUT") = layout;
  m.def("motion_states", [](const MotionClip& c, int shift) { return Eigen::MatrixXd(motion_states(c, shift)); },
        py::arg("clip"), py::arg("shift") = 0, "T x 339 motion states, each in the canonical frame of frame t + shift.");
  m.def(
      "transition_states",
      [](const MotionClip& c) {
        RowMatrix prev, next;
        transition_states(c, &prev, &next);
        return py::make_tuple(Eigen::MatrixXd(prev), Eigen::MatrixXd(next));
      },
      py::arg("clip"), "(x_t, x_{t+1}) pairs, (T-1) x 339 each, in the canonical frame of step t.");
  m.def(
      "interaction_states",
      [](const MotionClip& c, const Eigen::Vector4d& ground) {
        return from_rows(interaction_states(c, ground), {c.num_frames(), kNumJoints, 2});
      },
      py::arg("clip"), py::arg("ground") = Eigen::Vector4d(0, 0, 1, 0),
      "T x 22 x 2: signed distance to the plane n.p + d = 0 and its rate of change, per joint.");
  m.def(
      "plane_frame", [](const Eigen::Vector4d& ground) { return Eigen::Matrix4d(plane_frame(ground).matrix()); },
      py::arg("ground"),
      "4 x 4 rigid motion taking the world to the plane's frame (the plane n.p + d = 0, |n| = 1, at z = 0, its "
      "normal +z), as the fits use it.");
}
