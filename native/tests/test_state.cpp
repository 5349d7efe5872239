// Tests of state.h: the canonical frame, the 339-number motion state and its layout, training
// transitions (and their invariance to where the clip is on the floor and which way it faces),
// and interaction states with a tilted ground plane.
//
// Everything is double. Tolerances: 0.0 for values copied through; 1e-14 .. 1e-12 for double
// rounding (2.2e-16) after a few rotations of metre-sized positions and an atan2 for the yaw;
// 1e-9 for velocities, which are central differences of positions times the frame rate (up to
// 120 Hz here), so their rounding is up to 1e3 times larger; the thresholds a difference must
// exceed (0.01 .. 0.1 m, m/s) are the offsets the tests apply themselves, far above rounding.
#include "grammar/state.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "grammar/errors.h"
#include "test_clips.h"
#include "test_util.h"
#include "test_walk.h"

namespace grammar {
namespace {

using test::kPi;
using test::make_clip;
using test::matrices_near;



// Row-major 3x3 at `at` of a state row.
Mat3 matrix_at(const Eigen::Ref<const Eigen::RowVectorXd>& x, int at) {
  Mat3 m;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) m(r, c) = x(at + 3 * r + c);
  return m;
}
Vec3 vec_at(const Eigen::Ref<const Eigen::RowVectorXd>& x, int at) { return Vec3(x(at), x(at + 1), x(at + 2)); }


// A varied motion: the body walks along a curve, turning (yaw over more than pi), leaning and
// bobbing, with every joint moving by its own smooth random rotation.
MotionClip varied_clip(int frames = 30, double fps = 30.0) {
  std::mt19937 rng(42);
  std::array<Vec3, kNumJoints> axis_a, axis_b;
  for (int j = 0; j < kNumJoints; ++j) axis_a[j] = test::random_axis_angle(rng, 0.4), axis_b[j] = test::random_axis_angle(rng, 0.3);
  return make_clip(
      frames, fps,
      [](double s) { return Vec3(1.5 * std::cos(s) - 0.4, 0.8 * std::sin(1.3 * s) + 2.0, 0.9 + 0.03 * std::sin(6 * s)); },
      [=](int j, double s) {
        const Mat3 local = exp_so3(axis_a[j] * std::sin(2.1 * s + j)) * exp_so3(axis_b[j] * std::cos(1.4 * s));
        if (j == kPelvis) return Mat3(rot_z(0.5 + 3.5 * s) * rot_x(0.2 * std::sin(3 * s)) * rot_y(0.1));
        return local;
      });
}

// The clip moved rigidly: rotated by `yaw` about the world z axis, then translated by d.
MotionClip moved(const MotionClip& clip, const Mat3& rotation, const Vec3& d) {
  MotionClip out = clip;
  for (int t = 0; t < clip.num_frames(); ++t) {
    out.trans.row(t) = (rotation * clip.trans.row(t).transpose() + d).transpose();
    out.rotations.block<1, 3>(t, 0) =
        log_so3(rotation * exp_so3(clip.rotations.block<1, 3>(t, 0).transpose())).transpose();
  }
  update_joints(out);
  return out;
}

double max_abs_diff(const RowMatrix& a, const RowMatrix& b) { return (a - b).cwiseAbs().maxCoeff(); }

// ---------------------------------------------------------------------------------------------
// canonical_frame

TEST(CanonicalFrame, YawedBodyFacesPlusY) {
  const double yaw = 30.0 * kPi / 180.0;
  const Mat3 R = rot_z(yaw);
  const Vec3 trans(1.5, -2.0, 0.93);
  const CanonicalFrame c = canonical_frame(R, trans);
  EXPECT_TRUE(matrices_near(c.yaw, R, 1e-12));
  EXPECT_TRUE(matrices_near(c.origin, Vec3(1.5, -2.0, 0.0), 0.0));
  // Root forward (the rest pose faces +y) becomes +y, the pelvis is above the origin, height kept.
  EXPECT_TRUE(matrices_near(Vec3(c.yaw.transpose() * R.col(1)), Vec3::UnitY(), 1e-12));
  EXPECT_TRUE(matrices_near(Vec3(c.yaw.transpose() * (trans - c.origin)), Vec3(0, 0, 0.93), 1e-12));
  EXPECT_TRUE(matrices_near(Mat3(c.yaw.transpose() * R), Mat3::Identity(), 1e-12));

  // The whole body: in the canonical frame it stands at x = y = 0, right side at +x, facing +y.
  JointRotations aa = JointRotations::Zero();
  aa.row(0) = log_so3(R).transpose();
  const FkResult body = forward_kinematics(trans, aa, template_offsets());
  const FkResult rest_body = forward_kinematics(Vec3(0, 0, 0.93), JointRotations::Zero(), template_offsets());
  for (int j = 0; j < kNumJoints; ++j) {
    const Vec3 p = c.yaw.transpose() * (body.positions.row(j).transpose() - c.origin);
    EXPECT_LT((p - rest_body.positions.row(j).transpose()).norm(), 1e-12) << kJointNames[j];
  }
  EXPECT_LT(rest_body.positions(kLeftHip, 0), 0.0);
  EXPECT_GT(rest_body.positions(kRightHip, 0), 0.0);
  EXPECT_GT(rest_body.positions(kLeftFoot, 1), rest_body.positions(kLeftAnkle, 1));
}

TEST(CanonicalFrame, OnlyYawIsRemoved) {
  // Leaning and rolling bodies at any heading: the yaw is a rotation about z and the canonical
  // forward direction has no sideways component; pitch and roll remain.
  for (double yaw : {-3.1, -2.0, -0.5, 0.0, 0.7, 1.6, 3.0, kPi}) {
    for (double pitch : {-0.6, 0.0, 0.4}) {
      const Mat3 R = rot_z(yaw) * rot_x(pitch) * rot_y(0.25);
      const CanonicalFrame c = canonical_frame(R, Vec3(-0.3, 4.0, 1.1));
      EXPECT_TRUE(matrices_near(Vec3(c.yaw.col(2)), Vec3::UnitZ(), 1e-12));
      EXPECT_TRUE(matrices_near(Mat3(c.yaw.transpose() * c.yaw), Mat3::Identity(), 1e-12));
      EXPECT_NEAR(c.yaw.determinant(), 1.0, 1e-12);
      const Mat3 canon = c.yaw.transpose() * R;
      EXPECT_NEAR(canon.col(1).x(), 0.0, 1e-12) << yaw << " " << pitch;
      EXPECT_GT(canon.col(1).y(), 0.0) << yaw << " " << pitch;
      EXPECT_TRUE(matrices_near(canon, Mat3(rot_x(pitch) * rot_y(0.25)), 1e-12)) << yaw << " " << pitch;
      EXPECT_TRUE(matrices_near(c.origin, Vec3(-0.3, 4.0, 0.0), 0.0));
    }
  }
}

// ---------------------------------------------------------------------------------------------
// motion_states

TEST(MotionState, SizesAndLayout) {
  EXPECT_EQ(kMotionStateSize, 339);
  EXPECT_EQ(kInteractionStateSize, 44);
  // HuMoR's layout, which the shipped weights' normalisation statistics are in.
  EXPECT_EQ(kXRoot, 6);
  EXPECT_EQ(kXRootAngVel, 15);
  EXPECT_EQ(kXJoints, 207);
  EXPECT_EQ(kXJointVel, 273);
  EXPECT_EQ(x_rotation(1), 18);
  EXPECT_EQ(x_rotation(kNumBodyJoints) + 9, kXJoints);

  const MotionClip clip = varied_clip();
  const RowMatrix x = motion_states(clip);
  ASSERT_EQ(x.rows(), clip.num_frames());
  ASSERT_EQ(x.cols(), kMotionStateSize);
  ASSERT_TRUE(x.allFinite());
  for (int t = 0; t < clip.num_frames(); ++t) {
    const Mat3 root = exp_so3(clip.rotations.block<1, 3>(t, 0).transpose());
    const Vec3 trans = clip.trans.row(t).transpose();
    const CanonicalFrame c = canonical_frame(root, trans);
    // Root translation: the pelvis above the origin at its height.
    EXPECT_TRUE(matrices_near(vec_at(x.row(t), kXTrans), Vec3(0, 0, trans.z()), 1e-12)) << t;
    // Root orientation: a rotation, yaw removed.
    const Mat3 R = matrix_at(x.row(t), kXRoot);
    EXPECT_TRUE(matrices_near(Mat3(R.transpose() * R), Mat3::Identity(), 1e-12)) << t;
    EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
    EXPECT_TRUE(matrices_near(R, Mat3(c.yaw.transpose() * root), 1e-12)) << t;
    EXPECT_NEAR(R(0, 1), 0.0, 1e-12);  // forward has no x component
    // Local joint rotations, unchanged by the frame.
    for (int j = 1; j < kNumJoints; ++j) {
      const Mat3 local = exp_so3(clip.rotations.block<1, 3>(t, 3 * j).transpose());
      EXPECT_TRUE(matrices_near(matrix_at(x.row(t), kXLocals + 9 * (j - 1)), local, 1e-12)) << t << " " << j;
    }
    // Joints: the canonical transform of the clip's joints.
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 p = c.yaw.transpose() * (clip.joints.block<1, 3>(t, 3 * j).transpose() - c.origin);
      EXPECT_TRUE(matrices_near(vec_at(x.row(t), kXJoints + 3 * j), p, 1e-12)) << t << " " << j;
    }
    EXPECT_TRUE(matrices_near(vec_at(x.row(t), kXJoints), vec_at(x.row(t), kXTrans), 1e-12));
  }
}

TEST(MotionState, ConstantVelocity) {
  // The body translates at v with a fixed pose, yawed by 30 degrees: every velocity block is
  // yaw^T v, ends included, and the angular velocity is zero.
  const Vec3 v(0.6, -0.8, 0.1);
  const Mat3 heading = rot_z(30.0 * kPi / 180.0);
  std::mt19937 rng(9);
  std::array<Vec3, kNumJoints> pose;
  for (Vec3& w : pose) w = test::random_axis_angle(rng, 0.5);
  const MotionClip clip = make_clip(
      8, 30.0, [&](double s) { return Vec3(Vec3(2.0, 1.0, 0.9) + v * s); },
      [&](int j, double) { return j == kPelvis ? heading : exp_so3(pose[j]); });
  const RowMatrix x = motion_states(clip);
  const Vec3 v_canon = heading.transpose() * v;
  for (int t = 0; t < clip.num_frames(); ++t) {
    EXPECT_TRUE(matrices_near(vec_at(x.row(t), kXTransVel), v_canon, 1e-9)) << t;
    EXPECT_LT(vec_at(x.row(t), kXRootAngVel).norm(), 1e-9) << t;
    for (int j = 0; j < kNumJoints; ++j)
      EXPECT_TRUE(matrices_near(vec_at(x.row(t), kXJointVel + 3 * j), v_canon, 1e-9)) << t << " " << j;
  }
  EXPECT_NEAR(v_canon.norm(), v.norm(), 1e-12);
  EXPECT_GT(std::abs(v_canon.x() - v.x()), 0.1);  // the frame really rotates the velocity
}

TEST(MotionState, ConstantAngularVelocity) {
  // Turning at omega about z while leaning: the angular velocity block is (0, 0, omega) in rad/s.
  const double omega = 0.8, fps = 60.0;
  const MotionClip clip = make_clip(
      10, fps, [](double) { return Vec3(0.5, 0.5, 0.9); },
      [&](int j, double s) { return j == kPelvis ? Mat3(rot_z(0.2 + omega * s) * rot_x(0.3)) : Mat3::Identity(); });
  const RowMatrix x = motion_states(clip);
  for (int t = 0; t < clip.num_frames(); ++t) {
    EXPECT_TRUE(matrices_near(vec_at(x.row(t), kXRootAngVel), Vec3(0, 0, omega), 1e-9)) << t;
    EXPECT_LT(vec_at(x.row(t), kXTransVel).norm(), 1e-12);
  }
}

TEST(MotionState, VelocitiesAreCentralDifferences) {
  // The velocity blocks of a general motion are central differences of the world positions,
  // rotated into the frame.
  const MotionClip clip = varied_clip(12, 30.0);
  const RowMatrix x = motion_states(clip);
  for (int t = 1; t + 1 < clip.num_frames(); ++t) {
    const CanonicalFrame c =
        canonical_frame(exp_so3(clip.rotations.block<1, 3>(t, 0).transpose()), clip.trans.row(t).transpose());
    const Vec3 tv = (clip.trans.row(t + 1) - clip.trans.row(t - 1)).transpose() * (clip.fps / 2);
    EXPECT_TRUE(matrices_near(vec_at(x.row(t), kXTransVel), Vec3(c.yaw.transpose() * tv), 1e-12)) << t;
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 jv = (clip.joints.block<1, 3>(t + 1, 3 * j) - clip.joints.block<1, 3>(t - 1, 3 * j)).transpose() *
                      (clip.fps / 2);
      EXPECT_TRUE(matrices_near(vec_at(x.row(t), kXJointVel + 3 * j), Vec3(c.yaw.transpose() * jv), 1e-12));
    }
  }
}

TEST(MotionState, ShiftPicksTheFrame) {
  const MotionClip clip = varied_clip(10, 30.0);
  const RowMatrix x0 = motion_states(clip), x1 = motion_states(clip, 1);
  const int T = clip.num_frames();
  for (int t = 0; t < T; ++t) {
    const int r = std::min(t + 1, T - 1);
    const CanonicalFrame c =
        canonical_frame(exp_so3(clip.rotations.block<1, 3>(r, 0).transpose()), clip.trans.row(r).transpose());
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 p = c.yaw.transpose() * (clip.joints.block<1, 3>(t, 3 * j).transpose() - c.origin);
      EXPECT_TRUE(matrices_near(vec_at(x1.row(t), kXJoints + 3 * j), p, 1e-12)) << t << " " << j;
    }
  }
  EXPECT_TRUE(matrices_near(RowMatrix(x1.row(T - 1)), RowMatrix(x0.row(T - 1)), 1e-14));  // clamped
  EXPECT_GT(max_abs_diff(x1.topRows(T - 1), x0.topRows(T - 1)), 0.01);
}

// ---------------------------------------------------------------------------------------------
// transition_states

TEST(TransitionStates, PairsAreConsecutiveStatesInTheFirstFrame) {
  const MotionClip clip = varied_clip(15, 30.0);
  RowMatrix prev, next;
  transition_states(clip, &prev, &next);
  const int T = clip.num_frames();
  ASSERT_EQ(prev.rows(), T - 1);
  ASSERT_EQ(next.rows(), T - 1);
  ASSERT_EQ(prev.cols(), kMotionStateSize);
  ASSERT_EQ(next.cols(), kMotionStateSize);
  const RowMatrix x0 = motion_states(clip), x_before = motion_states(clip, -1);
  for (int t = 0; t + 1 < T; ++t) {
    EXPECT_TRUE(matrices_near(RowMatrix(prev.row(t)), RowMatrix(x0.row(t)), 1e-14)) << t;
    EXPECT_TRUE(matrices_near(RowMatrix(next.row(t)), RowMatrix(x_before.row(t + 1)), 1e-14)) << t;
    // x_{t+1} is in frame t, not its own: the pelvis is off the origin by one step of motion.
    const Vec3 step = vec_at(next.row(t), kXTrans) - vec_at(prev.row(t), kXTrans);
    const Vec3 world_step = (clip.trans.row(t + 1) - clip.trans.row(t)).transpose();
    EXPECT_NEAR(step.norm(), world_step.norm(), 1e-12) << t;
  }
}

TEST(TransitionStates, InvariantToRigidMotionAboutZ) {
  const MotionClip clip = varied_clip(30, 30.0);
  RowMatrix prev, next;
  transition_states(clip, &prev, &next);
  for (double yaw : {0.3, -1.2, 2.9, kPi}) {
    for (const Vec3& d : {Vec3(0, 0, 0), Vec3(3.0, -2.0, 0.0), Vec3(-50.0, 120.0, 0.0)}) {
      const MotionClip other = moved(clip, rot_z(yaw), d);
      ASSERT_GT(max_abs_diff(other.joints, clip.joints), 0.1);
      RowMatrix prev2, next2;
      transition_states(other, &prev2, &next2);
      EXPECT_LT(max_abs_diff(prev2, prev), 1e-9) << yaw << " " << d.transpose();
      EXPECT_LT(max_abs_diff(next2, next), 1e-9) << yaw << " " << d.transpose();
    }
  }
}

TEST(TransitionStates, HeightAndTiltAreKept) {
  // What the canonical frame must not remove: moving the clip up, or tilting it, changes the states.
  const MotionClip clip = varied_clip(20, 30.0);
  RowMatrix prev, next;
  transition_states(clip, &prev, &next);
  RowMatrix prev_up, next_up;
  transition_states(moved(clip, Mat3::Identity(), Vec3(0, 0, 0.1)), &prev_up, &next_up);
  for (int t = 0; t < prev.rows(); ++t) {
    EXPECT_NEAR(prev_up(t, kXTrans + 2) - prev(t, kXTrans + 2), 0.1, 1e-12);
    EXPECT_NEAR(next_up(t, kXJoints + 3 * kHead + 2) - next(t, kXJoints + 3 * kHead + 2), 0.1, 1e-12);
  }
  RowMatrix prev_tilt, next_tilt;
  transition_states(moved(clip, rot_x(0.2), Vec3::Zero()), &prev_tilt, &next_tilt);
  EXPECT_GT(max_abs_diff(prev_tilt, prev), 0.05);
  // motion_states, each frame in its own canonical frame, is invariant to a turn as well.
  const RowMatrix own = motion_states(clip), own_turned = motion_states(moved(clip, rot_z(1.0), Vec3(1, 2, 0)));
  EXPECT_LT(max_abs_diff(own, own_turned), 1e-9);
}

TEST(TransitionStates, NeedTwoFrames) {
  const MotionClip one = varied_clip(1, 30.0);
  RowMatrix prev, next;
  EXPECT_THROW(transition_states(one, &prev, &next), InvalidArgument);
  const MotionClip two = varied_clip(2, 30.0);
  transition_states(two, &prev, &next);
  EXPECT_EQ(prev.rows(), 1);
  EXPECT_EQ(next.rows(), 1);
}

// ---------------------------------------------------------------------------------------------
// interaction_states

TEST(InteractionStates, TiltedPlane) {
  // The body moves at constant velocity v over a plane tilted about x and y.
  const Vec3 v(0.4, 0.3, -0.2);
  const Vec3 n = Vec3(0.3, -0.2, 1.0).normalized();
  const Plane plane(n.x(), n.y(), n.z(), -0.07);
  const MotionClip clip = make_clip(
      9, 30.0, [&](double s) { return Vec3(Vec3(0.1, -0.2, 0.95) + v * s); },
      [](int j, double) { return j == kPelvis ? rot_z(0.4) : (j == kLeftKnee ? rot_x(0.5) : Mat3::Identity()); });
  const RowMatrix g = interaction_states(clip, plane);
  ASSERT_EQ(g.rows(), clip.num_frames());
  ASSERT_EQ(g.cols(), kInteractionStateSize);
  for (int t = 0; t < clip.num_frames(); ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const Vec3 p = clip.joints.block<1, 3>(t, 3 * j).transpose();
      EXPECT_NEAR(g(t, 2 * j), n.dot(p) - 0.07, 1e-12) << t << " " << j;
      EXPECT_NEAR(g(t, 2 * j + 1), n.dot(v), 1e-9) << t << " " << j;
    }
  // Distance is signed: a point below the plane is negative.
  EXPECT_GT(g(0, 2 * kHead), 1.0);
  MotionClip sunk = clip;
  shift_vertically(sunk, -3.0);
  EXPECT_LT(interaction_states(sunk, plane)(0, 2 * kHead), 0.0);
}

TEST(InteractionStates, DefaultPlaneIsTheFloor) {
  const MotionClip clip = varied_clip(10, 30.0);
  const RowMatrix g = interaction_states(clip);
  const RowMatrix vel = joint_velocities(clip);
  for (int t = 0; t < clip.num_frames(); ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      EXPECT_DOUBLE_EQ(g(t, 2 * j), clip.joints(t, 3 * j + 2));
      EXPECT_NEAR(g(t, 2 * j + 1), vel(t, 3 * j + 2), 1e-12);
    }
}

TEST(InteractionStates, NonUnitNormalThrows) {
  const MotionClip clip = varied_clip(3, 30.0);
  EXPECT_THROW(interaction_states(clip, Plane(0, 0, 2, 0)), InvalidArgument);
  EXPECT_THROW(interaction_states(clip, Plane(0.1, 0, 0.9, 0)), InvalidArgument);
  EXPECT_THROW(interaction_states(clip, Plane(0, 0, 0, 0)), InvalidArgument);
  EXPECT_THROW(interaction_states(clip, Plane(0, 0, std::nan(""), 0)), InvalidArgument);
  EXPECT_NO_THROW(interaction_states(clip, Plane(0, 0, -1, 0.5)));
  try {
    interaction_states(clip, Plane(0, 0, 2, 0));
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("unit"), std::string::npos) << e.what();
  }
}

// Finite-difference tolerance 1e-6 (central differences, step 1e-6, test_util.h) of a double-only
// pass: truncation h^2 |f'''| / 6 ~ 1e-12, rounding 1e-16 |L| / h ~ 1e-9 for O(10) losses, so
// 1e-6 leaves 1000x.
TEST(Canonicalize, BackwardMatchesFiniteDifferences) {
  REQUIRE_WALK();
  const RowMatrix states = motion_states(test::walk()->clip, 1);  // frame t in frame t+1's canonical frame
  std::mt19937 rng(3);
  for (int t : {10, 200}) {
    const Eigen::VectorXd x_hat = states.row(t).transpose();
    const Eigen::VectorXd wx = test::random_matrix(rng, kMotionStateSize, 1);
    const double wpsi = 0.7;
    const Vec3 wo(0.3, -0.5, 0.9);
    auto loss = [&](const Eigen::VectorXd& v) {
      Eigen::VectorXd x(kMotionStateSize);
      double psi;
      Vec3 o;
      canonicalize_state(v.data(), x.data(), &psi, &o);
      return Eigen::VectorXd::Constant(1, wx.dot(x) + wpsi * psi + wo.dot(o));
    };
    Eigen::VectorXd analytic = Eigen::VectorXd::Zero(kMotionStateSize);
    double psi;
    Vec3 o;
    Eigen::VectorXd x(kMotionStateSize);
    canonicalize_state(x_hat.data(), x.data(), &psi, &o);
    canonicalize_state_backward(x_hat.data(), psi, wx.data(), wpsi, wo, analytic.data());
    const Eigen::MatrixXd numeric = test::numeric_jacobian(loss, x_hat);
    EXPECT_TRUE(matrices_near(analytic, Eigen::VectorXd(numeric.row(0).transpose()), 1e-6));
  }
}

}  // namespace
}  // namespace grammar
