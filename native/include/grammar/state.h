// The states the motion model works on: the motion state x (HuMoR's layout, 339 numbers) in the
// canonical frame of the previous step, and the interaction state g = [distance, velocity] of all
// 22 joints to the ground plane (GraMMaR).
//
// Motion state layout: root translation 3, its velocity 3, root orientation matrix 9 (row-major),
// root angular velocity 3, 21 local joint rotation matrices 189 (row-major), 22 joint positions
// 66, their velocities 66. Canonical frame of a step: yaw removed so the body faces +y, the
// pelvis above the origin, height kept. Velocities are central differences in m/s and rad/s.
//
//   RowMatrix prev, next;
//   transition_states(clip, &prev, &next);   // row t: x_t and x_{t+1} in the frame of step t
#pragma once

#include "grammar/motion.h"

namespace grammar {

constexpr int kMotionStateSize = 339;
constexpr int kInteractionStateSize = 2 * kNumJoints;

// Rotation about z taking the world into the canonical frame of a root orientation and position.
struct CanonicalFrame {
  Mat3 yaw = Mat3::Identity();      // world-from-canonical rotation about z
  Vec3 origin = Vec3::Zero();       // (pelvis x, pelvis y, 0)
};
CanonicalFrame canonical_frame(const Mat3& root_orientation, const Vec3& trans);

// Per-frame motion states of a clip, each expressed in the canonical frame of frame t + shift
// (clamped to the clip), T x 339.
RowMatrix motion_states(const MotionClip& clip, int shift = 0);

// Training pairs: row t of prev is x_t, row t of next is x_{t+1}, both in the canonical frame of
// step t; (T - 1) x 339 each.
void transition_states(const MotionClip& clip, RowMatrix* prev, RowMatrix* next);

// Ground plane n.p + d = 0 with |n| = 1 as (n_x, n_y, n_z, d).
using Plane = Eigen::Vector4d;

// Interaction states, T x 44: for joint j, column 2j the signed distance n.p_j + d and column
// 2j + 1 its rate of change n.v_j. Throws InvalidArgument for a plane whose normal is not unit.
RowMatrix interaction_states(const MotionClip& clip, const Plane& ground = Plane(0, 0, 1, 0));

}  // namespace grammar
