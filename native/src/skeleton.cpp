// The SMPL-22 skeleton: names, topology, the template body, forward kinematics and its backward pass.
#include "grammar/skeleton.h"

#include <algorithm>

#include <cmath>

#include "grammar/errors.h"

namespace grammar {

const std::array<const char*, kNumJoints> kJointNames = {
    "pelvis",       "left_hip",      "right_hip",      "spine1",     "left_knee",   "right_knee",
    "spine2",       "left_ankle",    "right_ankle",    "spine3",     "left_foot",   "right_foot",
    "neck",         "left_collar",   "right_collar",   "head",       "left_shoulder", "right_shoulder",
    "left_elbow",   "right_elbow",   "left_wrist",     "right_wrist"};

const std::array<int, kNumJoints> kParents = {-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7,
                                              8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19};

const std::array<int, kNumContactJoints> kContactJoints = {
    kPelvis, kLeftKnee, kRightKnee, kLeftAnkle, kRightAnkle, kLeftFoot, kRightFoot, kLeftWrist, kRightWrist};

int joint_index(const std::string& name) {
  for (int j = 0; j < kNumJoints; ++j) {
    if (name == kJointNames[j]) return j;
  }
  return -1;
}

Offsets template_offsets() {
  // Approximate SMPL neutral rest joints in SMPL's frame (y up, facing +z, left at +x), metres.
  static const double kSmplJoints[kNumJoints][3] = {
      {-0.0018, -0.2233, 0.0282}, {0.0695, -0.3184, 0.0213},  {-0.0678, -0.3147, 0.0196},
      {-0.0025, -0.1095, -0.0030}, {0.1040, -0.6945, 0.0304},  {-0.1075, -0.6994, 0.0262},
      {0.0053, 0.0243, 0.0289},   {0.0890, -1.1069, -0.0147}, {-0.0874, -1.1152, -0.0191},
      {0.0042, 0.0758, 0.0318},   {0.1224, -1.1613, 0.1017},  {-0.1192, -1.1657, 0.1094},
      {-0.0132, 0.2927, -0.0130}, {0.0749, 0.2038, -0.0018},  {-0.0836, 0.2006, -0.0063},
      {0.0106, 0.3612, 0.0426},   {0.1808, 0.2394, -0.0192},  {-0.1912, 0.2385, -0.0156},
      {0.4363, 0.2238, -0.0501},  {-0.4422, 0.2237, -0.0492}, {0.6909, 0.2300, -0.0577},
      {-0.6907, 0.2314, -0.0509}};

  // Ours: z up, facing +y, right at +x, so (x, y, z) = (-x_smpl, z_smpl, y_smpl).
  JointPositions p;
  for (int j = 0; j < kNumJoints; ++j) {
    p.row(j) << -kSmplJoints[j][0], kSmplJoints[j][2], kSmplJoints[j][1];
  }

  // Symmetrise: centre joints on x = 0, each left/right pair the mirror image of its average.
  for (int j = 0; j < kNumJoints; ++j) {
    const std::string name = kJointNames[j];
    if (name.rfind("left_", 0) == 0) {
      const int r = joint_index("right_" + name.substr(5));
      const Vec3 mirrored_right(-p(r, 0), p(r, 1), p(r, 2));
      const Vec3 left = 0.5 * (p.row(j).transpose() + mirrored_right);
      p.row(j) = left.transpose();
      p.row(r) << -left.x(), left.y(), left.z();
    } else if (name.rfind("right_", 0) != 0) {
      p(j, 0) = 0.0;
    }
  }

  Offsets offsets = Offsets::Zero();
  for (int j = 1; j < kNumJoints; ++j) offsets.row(j) = p.row(j) - p.row(kParents[j]);
  return offsets;
}

Offsets offsets_with_lengths(const Offsets& directions, const Eigen::Matrix<double, kNumJoints, 1>& lengths) {
  Offsets result = directions;
  for (int j = 1; j < kNumJoints; ++j) {
    const double n = directions.row(j).norm();
    if (!(n > 0.0) || !std::isfinite(n)) {
      throw InvalidArgument(std::string("offsets_with_lengths: expected a finite non-zero direction for ") +
                            kJointNames[j] + ", got norm " + std::to_string(n));
    }
    if (!(lengths[j] >= 0.0) || !std::isfinite(lengths[j])) {
      throw InvalidArgument(std::string("offsets_with_lengths: expected a finite length >= 0 for ") +
                            kJointNames[j] + ", got " + std::to_string(lengths[j]));
    }
    result.row(j) = directions.row(j) * (lengths[j] / n);
  }
  return result;
}

FkResult forward_kinematics(const Vec3& trans, const JointRotations& rotations, const Offsets& offsets) {
  std::array<Mat3, kNumJoints> locals;
  for (int j = 0; j < kNumJoints; ++j) locals[j] = exp_so3(rotations.row(j).transpose());
  return forward_kinematics(trans, locals, offsets);
}

FkResult forward_kinematics(const Vec3& trans, const std::array<Mat3, kNumJoints>& locals,
                            const Offsets& offsets) {
  FkResult fk;
  fk.locals = locals;
  fk.globals[0] = locals[0];
  fk.positions.row(0) = trans.transpose();
  for (int j = 1; j < kNumJoints; ++j) {
    const int p = kParents[j];
    fk.globals[j] = fk.globals[p] * locals[j];
    fk.positions.row(j) = fk.positions.row(p) + (fk.globals[p] * offsets.row(j).transpose()).transpose();
  }
  return fk;
}

void forward_kinematics_backward_matrices(const FkResult& fk, const Offsets& offsets,
                                          const JointPositions& grad_positions,
                                          const std::array<Mat3, kNumJoints>* grad_globals, Vec3* dtrans,
                                          std::array<Mat3, kNumJoints>* dlocals, Offsets* doffsets) {
  // Adjoints, accumulated from the leaves up; parents precede children, so by the time joint j
  // is visited every child has added its share.
  JointPositions gp = grad_positions;
  std::array<Mat3, kNumJoints> gG;
  for (int j = 0; j < kNumJoints; ++j) gG[j] = grad_globals ? (*grad_globals)[j] : Mat3::Zero();
  doffsets->setZero();
  for (int j = kNumJoints - 1; j >= 1; --j) {
    const int p = kParents[j];
    const Vec3 gpj = gp.row(j).transpose();
    // p_j = p_p + G_p o_j
    gp.row(p) += gp.row(j);
    gG[p] += gpj * offsets.row(j);
    doffsets->row(j) = (fk.globals[p].transpose() * gpj).transpose();
    // G_j = G_p R_j
    gG[p] += gG[j] * fk.locals[j].transpose();
    (*dlocals)[j] = fk.globals[p].transpose() * gG[j];
  }
  *dtrans = gp.row(0).transpose();
  (*dlocals)[0] = gG[0];
}

FkGradient forward_kinematics_backward(const JointRotations& rotations, const Offsets& offsets,
                                       const FkResult& fk, const JointPositions& grad_positions,
                                       const std::array<Mat3, kNumJoints>* grad_globals) {
  FkGradient grad;
  std::array<Mat3, kNumJoints> g_local;  // Euclidean dL/dR_j
  forward_kinematics_backward_matrices(fk, offsets, grad_positions, grad_globals, &grad.trans, &g_local,
                                       &grad.offsets);
  for (int j = 0; j < kNumJoints; ++j)
    grad.rotations.row(j) = axis_angle_gradient(rotations.row(j).transpose(), fk.locals[j], g_local[j]).transpose();
  return grad;
}

double skeleton_height(const Offsets& offsets) {
  const JointPositions p = forward_kinematics(Vec3::Zero(), JointRotations::Zero(), offsets).positions;
  return p(kHead, 2) - std::min(p(kLeftFoot, 2), p(kRightFoot, 2)) + kCrownAndToeClearance;
}

double leg_length(const Offsets& offsets) {
  const JointPositions p = forward_kinematics(Vec3::Zero(), JointRotations::Zero(), offsets).positions;
  return p(kPelvis, 2) - std::min({p(kLeftAnkle, 2), p(kRightAnkle, 2), p(kLeftFoot, 2), p(kRightFoot, 2)});
}

}  // namespace grammar
