// Tests for rotation.h: exp/log, Jacobians against finite differences, 6D, quaternions, projection.
//
// Everything is double and none of it depends on the CPU beyond the last bits. Tolerances:
// - 0.0: copies and exact identities (a column read back, hat's antisymmetry).
// - 1e-15 .. 1e-13: a few to a few hundred double ulps (2.2e-16) of O(1) values: one or two
//   products of 3 x 3 matrices, or the two sides of a series switch that agree to O(theta^4).
// - 1e-12: log, acos and atan2 lose up to 1e4 ulps near 0 and near pi.
// - 1e-7 on angles of 1e-9 (absolute floor 0): the same loss, relative to the tiny angle.
// - 1e-8 and 1e-7: central differences of step h = 1e-6 (test_util.h): truncation h^2 |f'''| / 6
//   ~ 1e-13, rounding 1e-16 / h = 1e-10, amplified up to 100x by log near pi (J_r^{-1} grows as
//   1 / (pi - theta), hence its 1e-7).
// - 3e-3: the projection of a rotation plus noise of 1e-3 per entry (Frobenius ~3e-3) moves it by
//   at most the noise.
#include "grammar/rotation.h"

#include <cmath>
#include <random>
#include <utility>
#include <vector>

#include <Eigen/Geometry>
#include <gtest/gtest.h>

#include "grammar/errors.h"
#include "test_util.h"

namespace grammar {
namespace {

using test::matrices_near;
using test::numeric_jacobian;
using test::random_axis_angle;

constexpr double kPi = 3.14159265358979323846;

Eigen::VectorXd vec(const Mat3& R) { return Eigen::Map<const Eigen::VectorXd>(R.data(), 9); }

// Axis-angle vectors covering the regimes that matter: zero, tiny (Taylor branch), either side of
// the Taylor threshold, generic, and close to pi.
std::vector<Vec3> test_rotations(double pi_margin = 1e-3) {
  std::mt19937 rng(7);
  std::vector<Vec3> ws = {Vec3::Zero(), Vec3(1e-6, -2e-6, 0.5e-6), random_axis_angle(rng, 1e-6),
                          random_axis_angle(rng, 0.99e-4), random_axis_angle(rng, 1.01e-4)};
  for (double angle : {0.1, 0.7, 1.5, 2.3, 3.0}) ws.push_back(random_axis_angle(rng, angle));
  for (int i = 0; i < 3; ++i) ws.push_back(random_axis_angle(rng, kPi - pi_margin));
  return ws;
}

TEST(Rotation, HatIsCrossProduct) {
  const Vec3 a(0.3, -1.2, 2.0), b(-0.7, 0.4, 1.1);
  EXPECT_TRUE(matrices_near(hat(a) * b, a.cross(b), 1e-15));
  EXPECT_TRUE(matrices_near(hat(a).transpose(), -hat(a), 0.0));
}

TEST(Rotation, ExpMatchesAngleAxis) {
  for (const Vec3& w : test_rotations()) {
    const Mat3 R = exp_so3(w);
    const double t = w.norm();
    const Mat3 expected = t > 0 ? Mat3(Eigen::AngleAxisd(t, w / t)) : Mat3::Identity();
    EXPECT_TRUE(matrices_near(R, expected, 1e-14)) << "w = " << w.transpose();
    EXPECT_TRUE(matrices_near(R.transpose() * R, Mat3::Identity(), 1e-14));
    EXPECT_NEAR(R.determinant(), 1.0, 1e-14);
  }
}

TEST(Rotation, ExpIsSmoothAcrossTaylorThreshold) {
  // Angles a hair either side of the 1e-4 switch to Taylor series give the same values.
  const Vec3 axis = Vec3(1, 2, -2).normalized();
  const Vec3 below = axis * (1e-4 * (1 - 1e-12));
  const Vec3 above = axis * (1e-4 * (1 + 1e-12));
  EXPECT_TRUE(matrices_near(exp_so3(below), exp_so3(above), 1e-15));
  EXPECT_TRUE(matrices_near(right_jacobian_so3(below), right_jacobian_so3(above), 1e-15));
  EXPECT_TRUE(matrices_near(right_jacobian_inverse_so3(below), right_jacobian_inverse_so3(above), 1e-15));
  EXPECT_TRUE(matrices_near(axis_angle_to_quaternion(2 * below), axis_angle_to_quaternion(2 * above), 1e-15));
  EXPECT_TRUE(matrices_near(log_so3(exp_so3(below)), below, 1e-12, 0.0));
  EXPECT_TRUE(matrices_near(log_so3(exp_so3(above)), above, 1e-12, 0.0));
  EXPECT_TRUE(matrices_near(log_so3(exp_so3(2 * below)), 2 * below, 1e-12, 0.0));  // quaternion's switch
  EXPECT_TRUE(matrices_near(log_so3(exp_so3(2 * above)), 2 * above, 1e-12, 0.0));
}

TEST(Rotation, LogInvertsExp) {
  for (const Vec3& w : test_rotations(1e-7)) {
    EXPECT_TRUE(matrices_near(log_so3(exp_so3(w)), w, 1e-12, 1e-12)) << "w = " << w.transpose();
  }
}

TEST(Rotation, LogOfTinyRotationIsRelativelyAccurate) {
  const Vec3 w(3e-9, -1e-9, 2e-9);
  EXPECT_TRUE(matrices_near(log_so3(exp_so3(w)), w, 1e-7, 0.0));
}

TEST(Rotation, LogAtAndBeyondPi) {
  const Vec3 axis = Vec3(0.2, -0.5, 0.8).normalized();
  // Exactly pi: either sign of the axis is right.
  const Vec3 w = log_so3(exp_so3(kPi * axis));
  EXPECT_NEAR(w.norm(), kPi, 1e-12);
  EXPECT_TRUE(matrices_near(exp_so3(w), exp_so3(kPi * axis), 1e-14));
  // Beyond pi: the same rotation with angle 2 pi - t about the opposite axis.
  const Vec3 w2 = log_so3(exp_so3(4.0 * axis));
  EXPECT_TRUE(matrices_near(w2, -(2 * kPi - 4.0) * axis, 1e-12));
  // Coordinate axes at pi hit every branch of the quaternion extraction.
  for (int k = 0; k < 3; ++k) {
    const Vec3 e = Vec3::Unit(k) * kPi;
    EXPECT_TRUE(matrices_near(exp_so3(log_so3(exp_so3(e))), exp_so3(e), 1e-14));
  }
}

TEST(Rotation, RightJacobianMatchesFiniteDifferences) {
  // exp(w + dw) = exp(w) exp(J_r dw): differentiate log(exp(w)^T exp(w + dw)) at dw = 0.
  for (const Vec3& w : test_rotations()) {
    const Mat3 Rt = exp_so3(w).transpose();
    const auto f = [&](const Eigen::VectorXd& x) -> Eigen::VectorXd {
      return log_so3(Rt * exp_so3(w + Vec3(x)));
    };
    const Eigen::MatrixXd fd = numeric_jacobian(f, Eigen::VectorXd::Zero(3));
    EXPECT_TRUE(matrices_near(right_jacobian_so3(w), fd, 1e-8)) << "w = " << w.transpose();
  }
}

TEST(Rotation, RightJacobianInverseMatchesFiniteDifferences) {
  // log(exp(w) exp(e)) = w + J_r^{-1} e: differentiate with respect to e at 0.
  for (const Vec3& w : test_rotations()) {
    const Mat3 R = exp_so3(w);
    const auto f = [&](const Eigen::VectorXd& e) -> Eigen::VectorXd { return log_so3(R * exp_so3(Vec3(e))); };
    const Eigen::MatrixXd fd = numeric_jacobian(f, Eigen::VectorXd::Zero(3));
    EXPECT_TRUE(matrices_near(right_jacobian_inverse_so3(w), fd, 1e-7)) << "w = " << w.transpose();
    EXPECT_TRUE(matrices_near(right_jacobian_so3(w) * right_jacobian_inverse_so3(w), Mat3::Identity(), 1e-13));
  }
}

TEST(Rotation, RotateDerivativeMatchesFiniteDifferences) {
  const Vec3 v(0.4, -1.3, 0.8);
  for (const Vec3& w : test_rotations()) {
    // Plain central differences in axis-angle coordinates.
    const auto f = [&](const Eigen::VectorXd& x) -> Eigen::VectorXd { return exp_so3(Vec3(x)) * v; };
    const Eigen::MatrixXd fd = numeric_jacobian(f, w);
    EXPECT_TRUE(matrices_near(rotate_derivative(w, v), fd, 1e-8)) << "w = " << w.transpose();
    // On the tangent space: d(R exp(e) v)/de = -R hat(v), and the axis-angle derivative is that
    // times J_r.
    const auto g = [&](const Mat3& R) -> Eigen::VectorXd { return R * v; };
    const Eigen::MatrixXd tangent = test::tangent_jacobian(g, exp_so3(w));
    EXPECT_TRUE(matrices_near(rotate_derivative(w, v), tangent * right_jacobian_so3(w), 1e-8));
  }
}

TEST(Rotation, Rot6dRoundTrip) {
  for (const Vec3& w : test_rotations()) {
    const Mat3 R = exp_so3(w);
    const Vec6 r = matrix_to_rot6d(R);
    EXPECT_TRUE(matrices_near(r.head<3>(), R.col(0), 0.0));
    EXPECT_TRUE(matrices_near(r.tail<3>(), R.col(1), 0.0));
    EXPECT_TRUE(matrices_near(rot6d_to_matrix(r), R, 1e-14));
  }
}

TEST(Rotation, Rot6dOfArbitraryInputIsRotation) {
  std::mt19937 rng(3);
  for (int i = 0; i < 10; ++i) {
    const Vec6 r = test::random_matrix(rng, 6, 1, 2.0);
    const Mat3 R = rot6d_to_matrix(r);
    EXPECT_TRUE(matrices_near(R.transpose() * R, Mat3::Identity(), 1e-14));
    EXPECT_NEAR(R.determinant(), 1.0, 1e-14);
    EXPECT_NEAR(R.col(0).dot(r.head<3>()), r.head<3>().norm(), 1e-14);  // first column keeps its direction
  }
}

TEST(Rotation, Rot6dJacobianMatchesFiniteDifferences) {
  std::mt19937 rng(11);
  std::vector<Vec6> inputs = {matrix_to_rot6d(Mat3::Identity()), matrix_to_rot6d(exp_so3(Vec3(0.3, 2.0, -1.0)))};
  for (int i = 0; i < 8; ++i) inputs.push_back(test::random_matrix(rng, 6, 1, 1.5));
  for (const Vec6& r : inputs) {
    Eigen::Matrix<double, 9, 6> J;
    rot6d_to_matrix(r, &J);
    const auto f = [](const Eigen::VectorXd& x) -> Eigen::VectorXd { return vec(rot6d_to_matrix(Vec6(x))); };
    const Eigen::MatrixXd fd = numeric_jacobian(f, r);
    EXPECT_TRUE(matrices_near(J, fd, 1e-8)) << "r = " << r.transpose();
  }
}

TEST(Rotation, Rot6dRejectsDegenerateInput) {
  Vec6 zero_first;
  zero_first << 0, 0, 0, 0, 1, 0;
  Vec6 parallel;
  parallel << 1, 2, 3, 2, 4, 6;
  EXPECT_THROW(rot6d_to_matrix(zero_first), InvalidArgument);
  EXPECT_THROW(rot6d_to_matrix(parallel), InvalidArgument);
}

TEST(Rotation, QuaternionMatchesExp) {
  for (const Vec3& w : test_rotations(1e-7)) {
    const Vec4 q = axis_angle_to_quaternion(w);
    EXPECT_NEAR(q.norm(), 1.0, 1e-15);
    EXPECT_GE(q[0], 0.0);
    EXPECT_TRUE(matrices_near(quaternion_to_matrix(q), exp_so3(w), 1e-14)) << "w = " << w.transpose();
    EXPECT_TRUE(matrices_near(matrix_to_quaternion(exp_so3(w)), q, 1e-12)) << "w = " << w.transpose();
    // Eigen's (w, x, y, z) agrees.
    const Eigen::Quaterniond e(exp_so3(w));
    EXPECT_NEAR(std::abs(e.coeffs().dot(Vec4(q[1], q[2], q[3], q[0]))), 1.0, 1e-12);
  }
}

TEST(Rotation, QuaternionRoundTrip) {
  for (const Vec3& w : test_rotations(1e-7)) {
    const Vec4 q = axis_angle_to_quaternion(w);
    EXPECT_TRUE(matrices_near(quaternion_to_axis_angle(q), w, 1e-12, 1e-12)) << "w = " << w.transpose();
    EXPECT_TRUE(matrices_near(quaternion_to_axis_angle(-q), w, 1e-12, 1e-12));  // the same rotation
    EXPECT_TRUE(matrices_near(quaternion_to_axis_angle(3.0 * q), w, 1e-12, 1e-12));  // normalised first
  }
  const Vec3 w(2e-9, 1e-9, -4e-9);
  EXPECT_TRUE(matrices_near(quaternion_to_axis_angle(axis_angle_to_quaternion(w)), w, 1e-7, 0.0));
}

TEST(Rotation, QuaternionBeyondPiGivesShortestRotation) {
  const Vec3 axis = Vec3(1, -1, 2).normalized();
  const Vec4 q = axis_angle_to_quaternion(5.0 * axis);  // w < 0
  EXPECT_LT(q[0], 0.0);
  const Vec3 w = quaternion_to_axis_angle(q);
  EXPECT_LE(w.norm(), kPi);
  EXPECT_TRUE(matrices_near(exp_so3(w), exp_so3(5.0 * axis), 1e-14));
  EXPECT_GE(matrix_to_quaternion(exp_so3(5.0 * axis))[0], 0.0);
}

TEST(Rotation, QuaternionRejectsZero) {
  EXPECT_THROW(quaternion_to_axis_angle(Vec4::Zero()), InvalidArgument);
  EXPECT_THROW(quaternion_to_matrix(Vec4::Zero()), InvalidArgument);
}

TEST(Rotation, ProjectToRotation) {
  std::mt19937 rng(5);
  for (const Vec3& w : test_rotations()) {
    const Mat3 R = exp_so3(w);
    EXPECT_TRUE(matrices_near(project_to_rotation(R), R, 1e-14));
    const Mat3 noisy = R + Mat3(test::random_matrix(rng, 3, 3, 1e-3));
    const Mat3 P = project_to_rotation(noisy);
    EXPECT_TRUE(matrices_near(P.transpose() * P, Mat3::Identity(), 1e-14));
    EXPECT_NEAR(P.determinant(), 1.0, 1e-14);
    EXPECT_LT((P - R).norm(), 3e-3);
    EXPECT_LE((P - noisy).norm(), (R - noisy).norm() + 1e-15);  // closest rotation
  }
  // A reflection still projects to a proper rotation.
  const Mat3 P = project_to_rotation(Eigen::DiagonalMatrix<double, 3>(1.0, 1.0, -1.0).toDenseMatrix());
  EXPECT_NEAR(P.determinant(), 1.0, 1e-14);
}

// Finite-difference tolerance 1e-6 (central differences, step 1e-6, test_util.h) of a double-only
// pass: truncation h^2 |f'''| / 6 ~ 1e-12, rounding 1e-16 |L| / h ~ 1e-9 for O(10) losses, so
// 1e-6 leaves 1000x.
TEST(AxisAngle, GradientFromMatrixGradientMatchesFiniteDifferences) {
  std::mt19937 rng(7);
  for (double angle : {1e-4, 0.5, 2.5}) {
    const Vec3 w = random_axis_angle(rng, angle);
    const Mat3 G = test::random_matrix(rng, 3, 3);
    auto loss = [&](const Eigen::VectorXd& u) {
      return Eigen::VectorXd::Constant(1, (exp_so3(Vec3(u)).array() * G.array()).sum());
    };
    const Eigen::MatrixXd numeric = numeric_jacobian(loss, Eigen::VectorXd(w));
    EXPECT_TRUE(matrices_near(axis_angle_gradient(w, G), Vec3(numeric.row(0).transpose()), 1e-6)) << angle;
  }
}

TEST(AxisRotations, DerivativesMatchFiniteDifferences) {
  const std::pair<Mat3 (*)(double), Mat3 (*)(double)> axes[] = {
      {rot_x, rot_x_derivative}, {rot_y, rot_y_derivative}, {rot_z, rot_z_derivative}};
  for (const auto& [rot, derivative] : axes)
    for (double a : {-2.0, 0.0, 0.7}) {
      const Mat3 numeric = (rot(a + 1e-6) - rot(a - 1e-6)) / 2e-6;
      EXPECT_TRUE(matrices_near(derivative(a), numeric, 1e-6)) << a;
    }
  // rot_z turns +x to +y, as exp_so3 about +z does (1e-12: double rounding of unit entries).
  EXPECT_TRUE(matrices_near(rot_z(0.3), exp_so3(Vec3(0, 0, 0.3)), 1e-12));
}

}  // namespace
}  // namespace grammar
