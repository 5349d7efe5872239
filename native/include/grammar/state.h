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

// Where each part of a motion state starts: the one definition of the layout above.
constexpr int kXTrans = 0, kXTransVel = 3, kXRoot = 6, kXRootAngVel = 15, kXLocals = 18;
constexpr int kXJoints = kXLocals + 9 * (kNumJoints - 1), kXJointVel = kXJoints + 3 * kNumJoints;
static_assert(kXJointVel + 3 * kNumJoints == kMotionStateSize, "the motion state layout adds up to 339");
// Where rotation k of a state lives (9 numbers, row-major): 0 the root, k >= 1 joint k's local one.
constexpr int x_rotation(int k) { return k == 0 ? kXRoot : kXLocals + 9 * (k - 1); }

// A state's parts, read from and written to the 339 numbers at x.
inline Vec3 read3(const double* x) { return Vec3(x[0], x[1], x[2]); }
inline Mat3 read_matrix(const double* x) { return Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(x); }
inline void write_matrix(const Mat3& R, double* x) {
  Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> m(x);
  m = R;
}

// Rotation about z taking the world into the canonical frame of a root orientation and position.
struct CanonicalFrame {
  double angle = 0.0;               // the yaw, radians about z
  Mat3 yaw = Mat3::Identity();      // world-from-canonical rotation about z: rot_z(angle)
  Vec3 origin = Vec3::Zero();       // (pelvis x, pelvis y, 0)
};
CanonicalFrame canonical_frame(const Mat3& root_orientation, const Vec3& trans);

// A motion state (339 numbers at x_in) expressed in frame c instead: points moved to the
// origin and turned by yaw^T, velocities turned, the root orientation turned; local rotations kept.
void state_in_frame(const double* x_in, const CanonicalFrame& c, double* x);

// Re-canonicalisation: a state x_hat (in the previous step's frame) moved into its own canonical
// frame; fills x and returns that frame's yaw psi and origin in the previous one. Its backward
// pass adds to dx_hat the gradient from dL/dx, dL/dpsi and dL/dorigin.
void canonicalize_state(const double* x_hat, double* x, double* psi, Vec3* origin);
void canonicalize_state_backward(const double* x_hat, double psi, const double* dx, double dpsi,
                                 const Vec3& dorigin, double* dx_hat);

// Per-frame motion states of a clip, each expressed in the canonical frame of frame t + shift
// (clamped to the clip), T x 339.
RowMatrix motion_states(const MotionClip& clip, int shift = 0);

// Training pairs: row t of prev is x_t, row t of next is x_{t+1}, both in the canonical frame of
// step t; (T - 1) x 339 each.
void transition_states(const MotionClip& clip, RowMatrix* prev, RowMatrix* next);

// Ground plane n.p + d = 0 with |n| = 1 as (n_x, n_y, n_z, d).
using Plane = Eigen::Vector4d;

// Rigid motion taking the world to the frame of a plane (the plane becomes z = 0, its normal +z)
// and back; `to_plane * p` for points. Throws InvalidArgument for a normal that is not unit.
Eigen::Isometry3d plane_frame(const Plane& ground);

// Interaction states, T x 44: for joint j, column 2j the signed distance n.p_j + d and column
// 2j + 1 its rate of change n.v_j. Throws InvalidArgument for a plane whose normal is not unit.
RowMatrix interaction_states(const MotionClip& clip, const Plane& ground = Plane(0, 0, 1, 0));

}  // namespace grammar
