// The SMPL-22 body skeleton: joint names and topology, per-subject bone offsets, and forward
// kinematics with its analytic backward pass (gradients with respect to every input).
//
// Conventions: metres, z up. In the rest pose (every rotation the identity) the body stands
// upright facing +y with its right side towards +x. offsets(j) is joint j's position relative to
// its parent in the rest pose; row 0 is unused (the pelvis sits at `trans`). Rotations are local:
// rotation 0 is the root's orientation in the world, rotation j > 0 is joint j relative to its
// parent, so G_j = G_parent(j) R_j and p_j = p_parent(j) + G_parent(j) offsets(j).
//
//   Offsets bones = template_offsets();
//   JointRotations aa = JointRotations::Zero();             // the rest pose
//   FkResult fk = forward_kinematics(Vec3(0, 0, 0.95), aa, bones);
//   fk.positions.row(kLeftAnkle)                            // about (-0.09, 0, 0.06)
#pragma once

#include <array>
#include <string>

#include "grammar/rotation.h"

namespace grammar {

constexpr int kNumJoints = 22;
constexpr int kNumBodyJoints = 21;  // every joint but the pelvis

enum Joint : int {
  kPelvis, kLeftHip, kRightHip, kSpine1, kLeftKnee, kRightKnee, kSpine2, kLeftAnkle, kRightAnkle,
  kSpine3, kLeftFoot, kRightFoot, kNeck, kLeftCollar, kRightCollar, kHead, kLeftShoulder,
  kRightShoulder, kLeftElbow, kRightElbow, kLeftWrist, kRightWrist
};

extern const std::array<const char*, kNumJoints> kJointNames;
extern const std::array<int, kNumJoints> kParents;  // kParents[0] == -1; parents precede children

// The joints that get contact labels: pelvis, knees, ankles, toes (SMPL's "foot"), wrists.
constexpr int kNumContactJoints = 9;
extern const std::array<int, kNumContactJoints> kContactJoints;

// Index of a joint by name, or -1.
int joint_index(const std::string& name);

using Offsets = Eigen::Matrix<double, kNumJoints, 3, Eigen::RowMajor>;
using JointPositions = Eigen::Matrix<double, kNumJoints, 3, Eigen::RowMajor>;
using JointRotations = Eigen::Matrix<double, kNumJoints, 3, Eigen::RowMajor>;  // axis-angle rows

// An SMPL-like neutral body about 1.7 m tall, in the conventions above.
Offsets template_offsets();

// The height a skeleton stands for: its head joint's height above the toe joints in the rest
// pose, plus 0.17 m for the crown above the head joint and the toe joint's height above the floor.
double skeleton_height(const Offsets& offsets);
constexpr double kCrownAndToeClearance = 0.17;  // m: skeleton_height less the head joint's height above the toes

// Leg length: the pelvis's height above the lowest ankle or toe joint in the rest pose. The motion
// model knows bodies of its training data's leg length (FitOptions::normalise_size).
double leg_length(const Offsets& offsets);

// Scales every bone of `offsets` to the given lengths (row 0 ignored).
Offsets offsets_with_lengths(const Offsets& directions, const Eigen::Matrix<double, kNumJoints, 1>& lengths);

struct FkResult {
  JointPositions positions;                   // p_j in the world
  std::array<Mat3, kNumJoints> globals;       // G_j in the world
  std::array<Mat3, kNumJoints> locals;        // R_j = exp(aa_j)
};

// Forward kinematics from root translation, 22 axis-angle rotations (root first) and offsets.
FkResult forward_kinematics(const Vec3& trans, const JointRotations& rotations, const Offsets& offsets);
// The same from rotation matrices (locals[0] is the root orientation); result.locals = locals.
FkResult forward_kinematics(const Vec3& trans, const std::array<Mat3, kNumJoints>& locals,
                            const Offsets& offsets);

struct FkGradient {
  Vec3 trans = Vec3::Zero();
  JointRotations rotations = JointRotations::Zero();  // d L / d axis-angle
  Offsets offsets = Offsets::Zero();
};

// Backward pass of forward_kinematics: given dL/dp_j (rows of grad_positions) and optionally
// dL/dG_j (Euclidean gradients of the 3x3 global matrices; null for none), the gradient with
// respect to trans, the axis-angle rotations and the offsets. `fk` is the forward result.
FkGradient forward_kinematics_backward(const JointRotations& rotations, const Offsets& offsets,
                                       const FkResult& fk, const JointPositions& grad_positions,
                                       const std::array<Mat3, kNumJoints>* grad_globals = nullptr);

// The same pass up to the local rotation matrices: fills the Euclidean gradients dL/dR_j
// (dlocals, R_0 the root's), dL/dtrans and dL/doffsets, for callers whose rotations are not
// axis-angles (the fit's decoded states). forward_kinematics_backward is this, then
// axis_angle_gradient (rotation.h) of each.
void forward_kinematics_backward_matrices(const FkResult& fk, const Offsets& offsets,
                                          const JointPositions& grad_positions,
                                          const std::array<Mat3, kNumJoints>* grad_globals, Vec3* dtrans,
                                          std::array<Mat3, kNumJoints>* dlocals, Offsets* doffsets);

}  // namespace grammar
