// Tests for skeleton.h: topology, the template body, forward kinematics and its backward pass.
//
// Everything is double. Tolerances: 0.0 for copies and exact identities; 1e-15 for a few double
// ulps (2.2e-16) of metre-sized positions after a chain of up to 8 rotations; 1e-7 and 1e-6 (with
// an absolute floor of 1e-3 row by row) for central differences of step 1e-6 (test_util.h):
// truncation h^2 |f'''| / 6 ~ 1e-12, rounding 1e-16 |L| / h ~ 1e-9 for the O(10) losses here.
// The template body's bounds are anatomical: an adult's T-pose, pelvis-to-head height 1.4 to
// 1.7 m, toes more than 5 cm ahead of the ankles, wrists within 5 cm of shoulder height and more
// than 1.2 m apart, the ankle within 6 cm of the header's example.
#include "grammar/skeleton.h"

#include <cctype>
#include <random>
#include <set>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "grammar/errors.h"
#include "test_util.h"

namespace grammar {
namespace {

using test::matrices_near;

constexpr double kPi = 3.14159265358979323846;

// The mirror image across the sagittal plane x = 0.
Vec3 mirror(const Vec3& v) { return Vec3(-v.x(), v.y(), v.z()); }

// Each left joint with its right counterpart.
std::vector<std::pair<int, int>> left_right_pairs() {
  std::vector<std::pair<int, int>> pairs;
  for (int j = 0; j < kNumJoints; ++j) {
    const std::string name = kJointNames[j];
    if (name.rfind("left_", 0) == 0) pairs.emplace_back(j, joint_index("right_" + name.substr(5)));
  }
  return pairs;
}

TEST(Skeleton, Parents) {
  const std::array<int, kNumJoints> expected = {-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7,
                                                8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19};
  EXPECT_EQ(kParents, expected);
  for (int j = 1; j < kNumJoints; ++j) {
    EXPECT_GE(kParents[j], 0);
    EXPECT_LT(kParents[j], j) << kJointNames[j];
  }
}

TEST(Skeleton, NamesAreUniqueAndIndexed) {
  std::set<std::string> names;
  for (int j = 0; j < kNumJoints; ++j) {
    const std::string name = kJointNames[j];
    names.insert(name);
    EXPECT_EQ(joint_index(name), j);
    for (unsigned char c : name) EXPECT_TRUE(std::islower(c) || std::isdigit(c) || c == '_') << name;
  }
  EXPECT_EQ(names.size(), static_cast<size_t>(kNumJoints));
  EXPECT_EQ(joint_index("pelvis"), kPelvis);
  EXPECT_EQ(joint_index("left_wrist"), kLeftWrist);
  EXPECT_EQ(joint_index("right_shoulder"), kRightShoulder);
  EXPECT_EQ(joint_index("spine3"), kSpine3);
  EXPECT_EQ(joint_index("nose"), -1);
  EXPECT_EQ(joint_index(""), -1);
  EXPECT_EQ(left_right_pairs().size(), 8u);  // hip, knee, ankle, foot, collar, shoulder, elbow, wrist
}

TEST(Skeleton, ContactJoints) {
  const std::array<int, kNumContactJoints> expected = {kPelvis,   kLeftKnee,  kRightKnee,  kLeftAnkle, kRightAnkle,
                                                       kLeftFoot, kRightFoot, kLeftWrist, kRightWrist};
  EXPECT_EQ(kContactJoints, expected);
}

TEST(Skeleton, TemplateIsUprightFacingPlusY) {
  const Offsets bones = template_offsets();
  EXPECT_TRUE(matrices_near(bones.row(0), Vec3::Zero().transpose(), 0.0));
  const FkResult fk = forward_kinematics(Vec3(0, 0, 0.95), JointRotations::Zero(), bones);
  const auto z = [&](int j) { return fk.positions(j, 2); };
  const auto y = [&](int j) { return fk.positions(j, 1); };
  EXPECT_GT(z(kHead), z(kNeck));
  EXPECT_GT(z(kNeck), z(kSpine3));
  EXPECT_GT(z(kSpine3), z(kPelvis));
  EXPECT_GT(z(kPelvis), z(kLeftKnee));
  EXPECT_GT(z(kLeftKnee), z(kLeftAnkle));
  EXPECT_GT(z(kRightKnee), z(kRightAnkle));
  EXPECT_GT(y(kLeftFoot), y(kLeftAnkle) + 0.05);   // toes ahead of the ankles
  EXPECT_GT(y(kRightFoot), y(kRightAnkle) + 0.05);
  const double height = z(kHead) - std::min(z(kLeftFoot), z(kLeftAnkle));
  EXPECT_GT(height, 1.4);
  EXPECT_LT(height, 1.7);
  // The header's example: the left ankle at about (-0.09, 0, 0.06).
  EXPECT_LT((fk.positions.row(kLeftAnkle) - Eigen::RowVector3d(-0.09, 0.0, 0.06)).norm(), 0.06);
  // Arms out to the sides in a T: wrists at shoulder height, far apart.
  EXPECT_NEAR(z(kLeftWrist), z(kLeftShoulder), 0.05);
  EXPECT_GT(fk.positions(kRightWrist, 0) - fk.positions(kLeftWrist, 0), 1.2);
}

TEST(Skeleton, TemplateLeftIsNegativeXAndSymmetric) {
  const Offsets bones = template_offsets();
  const FkResult fk = forward_kinematics(Vec3::Zero(), JointRotations::Zero(), bones);
  for (const auto& [l, r] : left_right_pairs()) {
    EXPECT_LT(fk.positions(l, 0), 0.0) << kJointNames[l];
    EXPECT_GT(fk.positions(r, 0), 0.0) << kJointNames[r];
    EXPECT_EQ(mirror(bones.row(l).transpose()), Vec3(bones.row(r).transpose())) << kJointNames[l];
    EXPECT_EQ(mirror(fk.positions.row(l).transpose()), Vec3(fk.positions.row(r).transpose()));
  }
  for (int j : {kPelvis, kSpine1, kSpine2, kSpine3, kNeck, kHead}) EXPECT_EQ(fk.positions(j, 0), 0.0);
}

TEST(Skeleton, RestPoseIsSumOfOffsets) {
  const Offsets bones = template_offsets();
  const Vec3 trans(0.3, -1.0, 0.9);
  const FkResult fk = forward_kinematics(trans, JointRotations::Zero(), bones);
  for (int j = 0; j < kNumJoints; ++j) {
    Vec3 expected = trans;
    for (int k = j; k > 0; k = kParents[k]) expected += bones.row(k).transpose();
    EXPECT_TRUE(matrices_near(fk.positions.row(j).transpose(), expected, 1e-15));
    EXPECT_TRUE(matrices_near(fk.globals[j], Mat3::Identity(), 0.0));
  }
}

TEST(Skeleton, RotatingTheLeftElbowMovesOnlyTheWrist) {
  const Offsets bones = template_offsets();
  JointRotations aa = JointRotations::Zero();
  aa.row(kLeftElbow) << 0.0, 0.0, kPi / 2;  // 90 degrees about +z
  const FkResult rest = forward_kinematics(Vec3::Zero(), JointRotations::Zero(), bones);
  const FkResult fk = forward_kinematics(Vec3::Zero(), aa, bones);
  // Rz(90) takes (x, y, z) to (-y, x, z).
  const Vec3 o = bones.row(kLeftWrist).transpose();
  const Vec3 expected = rest.positions.row(kLeftElbow).transpose() + Vec3(-o.y(), o.x(), o.z());
  EXPECT_TRUE(matrices_near(fk.positions.row(kLeftWrist).transpose(), expected, 1e-15));
  // The left forearm points towards -x, so after the turn the wrist is behind the elbow (-y).
  EXPECT_LT(fk.positions(kLeftWrist, 1), fk.positions(kLeftElbow, 1) - 0.2);
  for (int j = 0; j < kNumJoints; ++j) {
    if (j == kLeftWrist) continue;
    EXPECT_TRUE(matrices_near(fk.positions.row(j), rest.positions.row(j), 0.0)) << kJointNames[j];
  }
  EXPECT_TRUE(matrices_near(fk.globals[kLeftWrist], exp_so3(Vec3(0, 0, kPi / 2)), 1e-15));
}

TEST(Skeleton, RootRotationRotatesTheWholeBody) {
  const Offsets bones = template_offsets();
  const Vec3 trans(0.1, 0.2, 0.9);
  const Vec3 w0(0.3, -0.4, 1.2);
  JointRotations aa = JointRotations::Zero();
  aa.row(0) = w0.transpose();
  const FkResult rest = forward_kinematics(trans, JointRotations::Zero(), bones);
  const FkResult fk = forward_kinematics(trans, aa, bones);
  const Mat3 R0 = exp_so3(w0);
  for (int j = 0; j < kNumJoints; ++j) {
    const Vec3 expected = trans + R0 * (rest.positions.row(j).transpose() - trans);
    EXPECT_TRUE(matrices_near(fk.positions.row(j).transpose(), expected, 1e-15));
    EXPECT_TRUE(matrices_near(fk.globals[j], R0, 1e-15));
  }
}

TEST(Skeleton, MatrixOverloadAgreesWithAxisAngle) {
  std::mt19937 rng(2);
  const JointRotations aa = test::random_matrix(rng, kNumJoints, 3, 1.5);
  const Vec3 trans(0.5, 0.1, 1.0);
  std::array<Mat3, kNumJoints> locals;
  for (int j = 0; j < kNumJoints; ++j) locals[j] = exp_so3(aa.row(j).transpose());
  const FkResult a = forward_kinematics(trans, aa, template_offsets());
  const FkResult b = forward_kinematics(trans, locals, template_offsets());
  EXPECT_TRUE(matrices_near(a.positions, b.positions, 0.0));
  EXPECT_TRUE(matrices_near(a.globals[0], locals[0], 0.0));
  for (int j = 0; j < kNumJoints; ++j) {
    EXPECT_TRUE(matrices_near(a.locals[j], locals[j], 0.0));
    EXPECT_TRUE(matrices_near(b.locals[j], locals[j], 0.0));
    EXPECT_TRUE(matrices_near(a.globals[j], b.globals[j], 0.0));
  }
  for (int j = 1; j < kNumJoints; ++j) {
    EXPECT_TRUE(matrices_near(a.globals[j], a.globals[kParents[j]] * locals[j], 1e-15));
  }
}

TEST(Skeleton, OffsetsWithLengths) {
  const Offsets bones = template_offsets();
  Eigen::Matrix<double, kNumJoints, 1> lengths;
  for (int j = 0; j < kNumJoints; ++j) lengths[j] = 0.1 + 0.01 * j;
  const Offsets scaled = offsets_with_lengths(bones, lengths);  // row 0 of the template is zero: ignored
  EXPECT_TRUE(matrices_near(scaled.row(0), bones.row(0), 0.0));
  for (int j = 1; j < kNumJoints; ++j) {
    EXPECT_NEAR(scaled.row(j).norm(), lengths[j], 1e-15);
    EXPECT_TRUE(matrices_near(scaled.row(j).normalized(), bones.row(j).normalized(), 1e-15));
  }
  Offsets zero_bone = bones;
  zero_bone.row(kLeftKnee).setZero();
  EXPECT_THROW(offsets_with_lengths(zero_bone, lengths), InvalidArgument);
  lengths[kHead] = -0.1;
  EXPECT_THROW(offsets_with_lengths(bones, lengths), InvalidArgument);
}

// A random linear loss L = sum(A .* positions) + sum_j sum(B_j .* G_j).
struct LinearLoss {
  JointPositions A;
  std::array<Mat3, kNumJoints> B;

  explicit LinearLoss(std::mt19937& rng) {
    A = test::random_matrix(rng, kNumJoints, 3);
    for (Mat3& b : B) b = test::random_matrix(rng, 3, 3);
  }
  double operator()(const FkResult& fk) const {
    double l = A.cwiseProduct(fk.positions).sum();
    for (int j = 0; j < kNumJoints; ++j) l += B[j].cwiseProduct(fk.globals[j]).sum();
    return l;
  }
};

// Poses for the gradient checks: rest, near identity, random, and near pi at every joint.
std::vector<JointRotations> gradient_test_poses() {
  std::mt19937 rng(17);
  std::vector<JointRotations> poses = {JointRotations::Zero()};
  JointRotations tiny, near_pi;
  for (int j = 0; j < kNumJoints; ++j) {
    tiny.row(j) = test::random_axis_angle(rng, 1e-6).transpose();
    near_pi.row(j) = test::random_axis_angle(rng, kPi - 1e-3).transpose();
  }
  poses.push_back(tiny);
  for (int i = 0; i < 3; ++i) poses.push_back(test::random_matrix(rng, kNumJoints, 3, 1.2));
  poses.push_back(near_pi);
  return poses;
}

TEST(Skeleton, BackwardMatchesFiniteDifferences) {
  std::mt19937 rng(23);
  for (const JointRotations& aa : gradient_test_poses()) {
    const LinearLoss loss(rng);
    const Vec3 trans = test::random_matrix(rng, 3, 1);
    Offsets bones = template_offsets() + Offsets(test::random_matrix(rng, kNumJoints, 3, 0.02));
    bones.row(0).setZero();

    const FkResult fk = forward_kinematics(trans, aa, bones);
    const FkGradient g = forward_kinematics_backward(aa, bones, fk, loss.A, &loss.B);

    // Plain central differences in every coordinate: trans, axis-angle rows, offset rows.
    const auto L_trans = [&](const Eigen::VectorXd& t) { return loss(forward_kinematics(Vec3(t), aa, bones)); };
    const auto L_rot = [&](const Eigen::VectorXd& x) {
      const JointRotations r = Eigen::Map<const JointRotations>(x.data());
      return loss(forward_kinematics(trans, r, bones));
    };
    const auto L_off = [&](const Eigen::VectorXd& x) {
      const Offsets o = Eigen::Map<const Offsets>(x.data());
      return loss(forward_kinematics(trans, aa, o));
    };
    const Eigen::VectorXd fd_trans = test::numeric_gradient(L_trans, trans);
    const Eigen::VectorXd fd_rot =
        test::numeric_gradient(L_rot, Eigen::Map<const Eigen::VectorXd>(aa.data(), aa.size()));
    const Eigen::VectorXd fd_off =
        test::numeric_gradient(L_off, Eigen::Map<const Eigen::VectorXd>(bones.data(), bones.size()));

    EXPECT_TRUE(matrices_near(g.trans, fd_trans, 1e-7));
    EXPECT_TRUE(matrices_near(Eigen::Map<const Eigen::VectorXd>(g.rotations.data(), g.rotations.size()), fd_rot, 1e-7));
    EXPECT_TRUE(matrices_near(Eigen::Map<const Eigen::VectorXd>(g.offsets.data(), g.offsets.size()), fd_off, 1e-7));
    EXPECT_TRUE(matrices_near(g.offsets.row(0), Eigen::RowVector3d::Zero(), 0.0));  // row 0 is unused
    for (int j = 0; j < kNumJoints; ++j) {  // and row by row, so no small row hides behind a big one
      EXPECT_TRUE(matrices_near(g.rotations.row(j), Eigen::RowVector3d(fd_rot.segment<3>(3 * j)), 1e-6, 1e-3))
          << kJointNames[j];
      EXPECT_TRUE(matrices_near(g.offsets.row(j), Eigen::RowVector3d(fd_off.segment<3>(3 * j)), 1e-6, 1e-3))
          << kJointNames[j];
    }
  }
}

TEST(Skeleton, BackwardMatchesTangentSpaceDifferences) {
  // Perturb each local rotation as R_j exp(eps e_k): that gives the tangent gradient g_t, and the
  // axis-angle gradient must be J_r(w_j)^T g_t.
  std::mt19937 rng(29);
  for (const JointRotations& aa : gradient_test_poses()) {
    const LinearLoss loss(rng);
    const Vec3 trans = test::random_matrix(rng, 3, 1);
    const Offsets bones = template_offsets();
    std::array<Mat3, kNumJoints> locals;
    for (int j = 0; j < kNumJoints; ++j) locals[j] = exp_so3(aa.row(j).transpose());
    const FkGradient g = forward_kinematics_backward(aa, bones, forward_kinematics(trans, aa, bones), loss.A, &loss.B);
    for (int j = 0; j < kNumJoints; ++j) {
      const auto f = [&](const Mat3& R) {
        std::array<Mat3, kNumJoints> l = locals;
        l[j] = R;
        return Eigen::VectorXd::Constant(1, loss(forward_kinematics(trans, l, bones)));
      };
      const Eigen::RowVector3d tangent = test::tangent_jacobian(f, locals[j]);
      const Vec3 w = aa.row(j).transpose();
      EXPECT_TRUE(matrices_near(g.rotations.row(j), tangent * right_jacobian_so3(w), 1e-6, 1e-3)) << kJointNames[j];
    }
  }
}

TEST(Skeleton, BackwardWithoutGlobalGradients) {
  std::mt19937 rng(31);
  const JointRotations aa = test::random_matrix(rng, kNumJoints, 3, 1.0);
  const JointPositions A = test::random_matrix(rng, kNumJoints, 3);
  const Offsets bones = template_offsets();
  const FkResult fk = forward_kinematics(Vec3(0, 0, 1), aa, bones);
  std::array<Mat3, kNumJoints> zeros;
  for (Mat3& z : zeros) z.setZero();
  const FkGradient a = forward_kinematics_backward(aa, bones, fk, A);
  const FkGradient b = forward_kinematics_backward(aa, bones, fk, A, &zeros);
  EXPECT_TRUE(matrices_near(a.trans, b.trans, 0.0));
  EXPECT_TRUE(matrices_near(a.rotations, b.rotations, 0.0));
  EXPECT_TRUE(matrices_near(a.offsets, b.offsets, 0.0));
  // Positions do not depend on the leaves' own rotations (wrists, toes, head).
  for (int j : {kLeftWrist, kRightWrist, kLeftFoot, kRightFoot, kHead}) {
    EXPECT_TRUE(matrices_near(a.rotations.row(j), Eigen::RowVector3d::Zero(), 0.0)) << kJointNames[j];
  }
}

// Finite-difference tolerance 1e-6 (central differences, step 1e-6, test_util.h) of a double-only
// pass: truncation h^2 |f'''| / 6 ~ 1e-12, rounding 1e-16 |L| / h ~ 1e-9 for O(10) losses, so
// 1e-6 leaves 1000x.
TEST(ForwardKinematics, MatrixBackwardMatchesFiniteDifferences) {
  std::mt19937 rng(5);
  JointRotations aa;
  for (int j = 0; j < kNumJoints; ++j) aa.row(j) = test::random_axis_angle(rng, 0.8).transpose();
  const Offsets offsets = template_offsets();
  const Vec3 trans(0.1, -0.2, 0.9);
  const Eigen::MatrixXd weights = test::random_matrix(rng, kNumJoints, 3);
  std::array<Mat3, kNumJoints> locals;
  for (int j = 0; j < kNumJoints; ++j) locals[j] = exp_so3(aa.row(j).transpose());
  // Every input as one vector: trans 3, 22 matrices 198 (row-major), offsets 66.
  Eigen::VectorXd v(3 + 9 * kNumJoints + 66);
  v.head<3>() = trans;
  for (int j = 0; j < kNumJoints; ++j)
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) v(3 + 9 * j + 3 * r + c) = locals[j](r, c);
  for (int j = 0; j < kNumJoints; ++j) v.segment<3>(3 + 9 * kNumJoints + 3 * j) = offsets.row(j).transpose();
  auto unpack = [&](const Eigen::VectorXd& u, std::array<Mat3, kNumJoints>* R, Offsets* o) {
    for (int j = 0; j < kNumJoints; ++j)
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) (*R)[j](r, c) = u(3 + 9 * j + 3 * r + c);
    for (int j = 0; j < kNumJoints; ++j) o->row(j) = u.segment<3>(3 + 9 * kNumJoints + 3 * j).transpose();
  };
  auto loss = [&](const Eigen::VectorXd& u) {
    std::array<Mat3, kNumJoints> R;
    Offsets o;
    unpack(u, &R, &o);
    const FkResult fk = forward_kinematics(Vec3(u.head<3>()), R, o);
    return Eigen::VectorXd::Constant(1, (fk.positions.array() * weights.array()).sum());
  };
  const FkResult fk = forward_kinematics(trans, locals, offsets);
  JointPositions dp = weights;
  Vec3 dtrans;
  std::array<Mat3, kNumJoints> dlocals;
  Offsets doff;
  forward_kinematics_backward_matrices(fk, offsets, dp, nullptr, &dtrans, &dlocals, &doff);
  Eigen::VectorXd analytic(v.size());
  analytic.head<3>() = dtrans;
  for (int j = 0; j < kNumJoints; ++j)
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) analytic(3 + 9 * j + 3 * r + c) = dlocals[j](r, c);
  doff.row(0).setZero();  // the pelvis row is unused
  for (int j = 0; j < kNumJoints; ++j) analytic.segment<3>(3 + 9 * kNumJoints + 3 * j) = doff.row(j).transpose();
  const Eigen::MatrixXd numeric = test::numeric_jacobian(loss, v);
  EXPECT_TRUE(matrices_near(analytic, Eigen::VectorXd(numeric.row(0).transpose()), 1e-6));
}

}  // namespace
}  // namespace grammar
