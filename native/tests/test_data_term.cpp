// The rollout's data terms (data_term.h) and the robust loss they share (robust_loss.h): each
// gradient beside its value, checked by central differences, and the refusals.
#include <cmath>
#include <limits>

#include <gtest/gtest.h>

#include "grammar/data_term.h"
#include "grammar/errors.h"
#include "grammar/robust_loss.h"

namespace grammar {
namespace {

TEST(GemanMcClure, DerivativesMatchCentralDifferencesAndOutliersAreBounded) {
  const double sigma2 = 100.0 * 100.0, w = 0.7, h = 1e-3;
  for (const double s : {0.0, 25.0, 1e4, 3e6}) {
    double rho[3], plus[3], minus[3];
    geman_mcclure(s, sigma2, w, rho);
    geman_mcclure(s + h, sigma2, w, plus);
    geman_mcclure(std::max(0.0, s - h), sigma2, w, minus);
    const double step = s + h - std::max(0.0, s - h);
    EXPECT_NEAR(rho[1], (plus[0] - minus[0]) / step, 1e-6 * std::max(1.0, rho[1])) << "s = " << s;
    EXPECT_NEAR(rho[2], (plus[1] - minus[1]) / step, 1e-6 * std::max(1e-6, std::abs(rho[2]))) << "s = " << s;
    EXPECT_LE(rho[0], w * sigma2);
  }
  double rho[3];
  geman_mcclure(1.0, sigma2, w, rho);
  EXPECT_NEAR(rho[0], w * 1.0, 1e-3);  // about w s for small errors
}

// Two windows of three frames seen by a camera 3 m away, looking along +y.
struct TwoWindows {
  std::vector<RowMatrix> points, weights;
  Camera camera;
  TwoWindows() {
    camera = Camera::from_image_size(1280, 720);
    camera.R << 1, 0, 0, 0, 0, -1, 0, 1, 0;  // world z up -> camera -y
    camera.t = -camera.R * Vec3(0.0, -3.0, 1.2);
    for (int b = 0; b < 2; ++b) {
      RowMatrix uv = RowMatrix::Constant(3, 2 * kNumJoints, 600.0 + 20 * b);
      RowMatrix w = RowMatrix::Ones(3, kNumJoints);
      w(1, 4) = 0.0;
      points.push_back(uv);
      weights.push_back(w);
    }
  }
};

// Central differences of value() in p and, through set_parameters, in the term's own parameters.
// With h = 1e-6 on values near 1e4, rounding contributes about 1e-16 * 1e4 / 1e-6 = 1e-6 and the
// truncation h^2 less, so 1e-4 relative holds on any IEEE double CPU, with or without FMA.
void expect_gradients_match(Keypoints2DTerm* term, const double* q0) {
  const double h = 1e-6, scale = 1.7;
  term->set_parameters(q0);
  term->clear_gradient();
  const Vec3 p(0.1, 0.3, 1.0);
  Vec3 dp;
  const double v = term->gradient(1, 2, 7, p, scale, &dp);
  EXPECT_DOUBLE_EQ(v, term->value(1, 2, 7, p));
  EXPECT_GT(v, 0.0);
  for (int k = 0; k < 3; ++k) {
    Vec3 a = p, b = p;
    a(k) += h, b(k) -= h;
    EXPECT_NEAR(dp(k), (term->value(1, 2, 7, a) - term->value(1, 2, 7, b)) / (2 * h), 1e-4 * std::max(1.0, std::abs(dp(k))));
  }
  double dq[3];
  term->parameter_gradient(q0, dq);
  for (int k = 0; k < term->num_parameters(); ++k) {
    double qa[3] = {q0[0], q0[1], q0[2]}, qb[3] = {q0[0], q0[1], q0[2]};
    qa[k] += h, qb[k] -= h;
    term->set_parameters(qa);
    const double va = term->value(1, 2, 7, p);
    term->set_parameters(qb);
    const double vb = term->value(1, 2, 7, p);
    EXPECT_NEAR(dq[k], scale * (va - vb) / (2 * h), 1e-4 * std::max(1.0, std::abs(dq[k]))) << "camera parameter " << k;
  }
}

TEST(Keypoints2DTerm, GradientsInThePointAndTheCameraMatchCentralDifferences) {
  TwoWindows d;
  Keypoints2DTerm term(d.points, d.weights, d.camera, 100.0, true);
  ASSERT_EQ(term.num_parameters(), 3);
  double q[3];
  term.initial_parameters(q);
  EXPECT_DOUBLE_EQ(q[2], 1.2);  // the camera's height
  expect_gradients_match(&term, q);
  const double tilted[3] = {0.05, -0.03, 1.4};
  expect_gradients_match(&term, tilted);
}

// A frame of joints in front of TwoWindows' camera, and lifted offsets near their p_j - p_0.
struct LiftedFrame {
  JointPositions world;
  LiftedOffsets lifted;
  LiftedFrame() {
    for (int j = 0; j < kNumJoints; ++j) world.row(j) << 0.03 * j - 0.3, 0.05 * (j % 5), 0.5 + 0.07 * j;
    RowMatrix offsets(3, 3 * kNumJoints);
    for (int t = 0; t < 3; ++t)
      for (int j = 0; j < kNumJoints; ++j) {
        const Vec3 d = (world.row(j) - world.row(0)).transpose();
        offsets.block<1, 3>(t, 3 * j) = (d + Vec3(0.02 * std::sin(j), 0.3 * (j == 9), -0.01 * t)).transpose();
      }
    lifted.offsets = {offsets, offsets};
    lifted.per_metre = {Eigen::Vector3d(400, 500, 600), Eigen::Vector3d(450, 550, 650)};
    lifted.weight = 0.8;
    lifted.sigma = 0.15;
  }
};

// The lifted pose's frame term: the gradient in every joint against central differences (values
// near 1e5 here, so rounding contributes about 1e-5 against gradients mostly far above 1: the 1e-4
// tolerance holds with a few times to spare), the keypoints' terms still inside it, and nothing of
// it in the camera's parameters, which it does not read.
TEST(Keypoints2DTerm, LiftedPoseGradientsMatchCentralDifferences) {
  TwoWindows d;
  LiftedFrame f;
  Keypoints2DTerm term(d.points, d.weights, d.camera, 100.0, true, f.lifted);
  Keypoints2DTerm keypoints_only(d.points, d.weights, d.camera, 100.0, true);
  const double q[3] = {0.04, -0.02, 1.3}, tilted[3] = {-0.1, 0.2, 1.0}, h = 1e-6, scale = 1.7;
  for (Keypoints2DTerm* k : {&term, &keypoints_only}) k->set_parameters(q), k->clear_gradient();
  JointPositions dworld, dkeypoints;
  const double v = term.frame_gradient(1, 2, f.world, scale, &dworld);
  keypoints_only.frame_gradient(1, 2, f.world, scale, &dkeypoints);
  EXPECT_DOUBLE_EQ(v, term.frame_value(1, 2, f.world));
  const double lifted = v - keypoints_only.frame_value(1, 2, f.world);
  EXPECT_GT(lifted, 0.0);
  EXPECT_LT(lifted, 0.8 * std::pow(0.15 * 650, 2) * (kNumJoints - 1));  // Geman-McClure's bound at frame 2
  EXPECT_GT((dworld - dkeypoints).norm(), 1.0);
  for (int j = 0; j < kNumJoints; ++j)
    for (int k = 0; k < 3; ++k) {
      JointPositions a = f.world, b = f.world;
      a(j, k) += h, b(j, k) -= h;
      const double numeric = (term.frame_value(1, 2, a) - term.frame_value(1, 2, b)) / (2 * h);
      EXPECT_NEAR(dworld(j, k), numeric, 1e-4 * std::max(1.0, std::abs(numeric))) << "joint " << j << " axis " << k;
    }
  double dq[3], dq_keypoints[3];
  term.parameter_gradient(q, dq);
  keypoints_only.parameter_gradient(q, dq_keypoints);
  for (int k = 0; k < 3; ++k) EXPECT_EQ(dq[k], dq_keypoints[k]) << "camera parameter " << k;
  term.set_parameters(tilted);
  keypoints_only.set_parameters(tilted);
  EXPECT_NEAR(term.frame_value(1, 2, f.world) - keypoints_only.frame_value(1, 2, f.world), lifted, 1e-9 * lifted);
}

// A body whose offsets from the pelvis are the lifted ones costs nothing wherever it stands; one
// joint 10 cm off costs Geman-McClure of that distance in pixels at the frame's depth; turning the
// body away from them (a lean) costs.
TEST(Keypoints2DTerm, LiftedPoseIsBlindToTranslationAndSeesRotation) {
  TwoWindows d;
  LiftedFrame f;
  for (int j = 0; j < kNumJoints; ++j) f.lifted.offsets[0].block<1, 3>(0, 3 * j) = f.world.row(j) - f.world.row(0);
  std::vector<RowMatrix> no_weights(2, RowMatrix::Zero(3, kNumJoints));
  Keypoints2DTerm term(d.points, no_weights, d.camera, 100.0, false, f.lifted);
  // Zero up to the rounding of p_j - p_pelvis (1e-16 m, times 400 px/m, squared: about 1e-27).
  EXPECT_NEAR(term.frame_value(0, 0, f.world), 0.0, 1e-18);
  JointPositions one_off = f.world;
  one_off(9, 1) += 0.1;
  const double s = std::pow(0.1 * 400, 2), sigma2 = std::pow(0.15 * 400, 2);  // per_metre 400 at frame 0
  EXPECT_NEAR(term.frame_value(0, 0, one_off), 0.8 * s * sigma2 / (s + sigma2), 1e-9);  // a value near 900
  JointPositions moved = f.world;
  moved.rowwise() += Eigen::RowVector3d(0.4, -0.2, 0.1);
  EXPECT_NEAR(term.frame_value(0, 0, moved), 0.0, 1e-18);
  JointPositions turned = f.world;
  const Mat3 lean = rot_x(0.2);
  for (int j = 0; j < kNumJoints; ++j)
    turned.row(j) = (f.world.row(0).transpose() + lean * (f.world.row(j) - f.world.row(0)).transpose()).transpose();
  EXPECT_GT(term.frame_value(0, 0, turned), 1.0);
  LiftedOffsets unweighted = f.lifted;
  unweighted.weight = 0.0;
  EXPECT_EQ(Keypoints2DTerm(d.points, no_weights, d.camera, 100.0, false, unweighted).frame_value(0, 0, turned), 0.0);
}

TEST(Keypoints2DTerm, ZeroWeightAndHeldCameraAddNothing) {
  TwoWindows d;
  Keypoints2DTerm term(d.points, d.weights, d.camera, 100.0, false);
  EXPECT_EQ(term.num_parameters(), 0);
  EXPECT_EQ(term.value(0, 1, 4, Vec3(0.1, 0.3, 1.0)), 0.0);  // weight 0
  const double q[3] = {0.3, 0.3, 5.0};
  EXPECT_TRUE(term.camera(q).R.isApprox(d.camera.R));  // not optimised: the given camera
  Vec3 dp = Vec3::Constant(7.0);
  EXPECT_EQ(term.gradient(0, 1, 4, Vec3(0.1, 0.3, 1.0), 1.0, &dp), 0.0);  // weight 0: no term at all
  EXPECT_GT(term.gradient(0, 1, 5, Vec3(0.1, 0.3, 1.0), 1.0, &dp), 0.0);
  double dq[3] = {-1.0, -1.0, -1.0};
  term.parameter_gradient(q, dq);  // a held camera has no parameters: nothing is written
  EXPECT_EQ(dq[0], -1.0);
  EXPECT_EQ(dq[2], -1.0);
}

TEST(Keypoints2DTerm, RefusesMismatchedSizes) {
  TwoWindows d;
  std::vector<RowMatrix> one_weight(1, d.weights[0]);
  EXPECT_THROW(Keypoints2DTerm(d.points, one_weight, d.camera, 100.0), InvalidArgument);
  std::vector<RowMatrix> short_points = d.points;
  short_points[1] = short_points[1].topRows(2);
  EXPECT_THROW(Keypoints2DTerm(short_points, d.weights, d.camera, 100.0), InvalidArgument);
  EXPECT_THROW(Keypoints2DTerm(d.points, d.weights, d.camera, 0.0), InvalidArgument);
  LiftedFrame f;
  LiftedOffsets one_window = f.lifted;
  one_window.offsets.pop_back();
  EXPECT_THROW(Keypoints2DTerm(d.points, d.weights, d.camera, 100.0, false, one_window), InvalidArgument);
  LiftedOffsets nan_offset = f.lifted;
  nan_offset.offsets[1](2, 5) = std::nan("");
  EXPECT_THROW(Keypoints2DTerm(d.points, d.weights, d.camera, 100.0, false, nan_offset), InvalidArgument);
  LiftedOffsets no_depth = f.lifted;
  no_depth.per_metre[0](1) = 0.0;
  EXPECT_THROW(Keypoints2DTerm(d.points, d.weights, d.camera, 100.0, false, no_depth), InvalidArgument);
  LiftedOffsets no_sigma = f.lifted;
  no_sigma.sigma = 0.0;
  EXPECT_THROW(Keypoints2DTerm(d.points, d.weights, d.camera, 100.0, false, no_sigma), InvalidArgument);
}

TEST(Joints3DTerm, SquaredDistanceWithItsGradientAndMissingJoints) {
  RowMatrix w = RowMatrix::Zero(2, 3 * kNumJoints);
  w(1, 3 * 5) = std::numeric_limits<double>::quiet_NaN();
  Joints3DTerm term({w});
  Vec3 dp;
  const Vec3 p(0.1, -0.2, 0.3);
  EXPECT_DOUBLE_EQ(term.gradient(0, 0, 5, p, 1.0, &dp), p.squaredNorm());
  EXPECT_TRUE(dp.isApprox(2.0 * p));
  EXPECT_EQ(term.value(0, 1, 5, p), 0.0);  // missing
  RowMatrix bad = w;
  bad(0, 0) = std::numeric_limits<double>::infinity();
  EXPECT_THROW(Joints3DTerm({bad}), InvalidArgument);
  EXPECT_THROW(Joints3DTerm({w, w.topRows(1)}), InvalidArgument);
}

}  // namespace
}  // namespace grammar
