// Rotation helpers: SO(3) exp/log and Jacobians, the 6D representation, quaternions, projection.
#include "grammar/rotation.h"

#include <cmath>

#include <Eigen/SVD>

#include "grammar/errors.h"

namespace grammar {
namespace {

// Below this angle (radians) the closed forms lose precision and Taylor series take over.
constexpr double kSmallAngle = 1e-4;

// sin(t) / t
double sinc(double t) {
  if (t < kSmallAngle) return 1.0 - t * t / 6.0 + t * t * t * t / 120.0;
  return std::sin(t) / t;
}

// (1 - cos(t)) / t^2, written with the half angle to avoid cancellation.
double one_minus_cos_over_t2(double t) {
  if (t < kSmallAngle) return 0.5 - t * t / 24.0 + t * t * t * t / 720.0;
  const double s = std::sin(0.5 * t);
  return 2.0 * s * s / (t * t);
}

// (t - sin(t)) / t^3
double t_minus_sin_over_t3(double t) {
  if (t < kSmallAngle) return 1.0 / 6.0 - t * t / 120.0 + t * t * t * t / 5040.0;
  return (t - std::sin(t)) / (t * t * t);
}

}  // namespace

Mat3 hat(const Vec3& a) {
  Mat3 K;
  K << 0.0, -a.z(), a.y(),
       a.z(), 0.0, -a.x(),
       -a.y(), a.x(), 0.0;
  return K;
}

Mat3 exp_so3(const Vec3& w) {
  const double t = w.norm();
  const Mat3 K = hat(w);
  return Mat3::Identity() + sinc(t) * K + one_minus_cos_over_t2(t) * K * K;
}

Vec3 log_so3(const Mat3& R) {
  // Through the quaternion: its extraction picks the best-conditioned component, so this is
  // accurate at 0 and at pi alike.
  return quaternion_to_axis_angle(matrix_to_quaternion(R));
}

Mat3 right_jacobian_so3(const Vec3& w) {
  const double t = w.norm();
  const Mat3 K = hat(w);
  return Mat3::Identity() - one_minus_cos_over_t2(t) * K + t_minus_sin_over_t3(t) * K * K;
}

Mat3 right_jacobian_inverse_so3(const Vec3& w) {
  const double t = w.norm();
  const Mat3 K = hat(w);
  // c = (1 - (t/2) cot(t/2)) / t^2; singular only at t = 2 pi.
  double c;
  if (t < kSmallAngle) {
    c = 1.0 / 12.0 + t * t / 720.0 + t * t * t * t / 30240.0;
  } else {
    const double h = 0.5 * t;
    c = (1.0 - h * std::cos(h) / std::sin(h)) / (t * t);
  }
  return Mat3::Identity() + 0.5 * K + c * K * K;
}

Mat3 rotate_derivative(const Vec3& w, const Vec3& v) {
  return -exp_so3(w) * hat(v) * right_jacobian_so3(w);
}

Vec6 matrix_to_rot6d(const Mat3& R) {
  Vec6 r;
  r << R.col(0), R.col(1);
  return r;
}

Mat3 rot6d_to_matrix(const Vec6& r, Eigen::Matrix<double, 9, 6>* jacobian) {
  const Vec3 a1 = r.head<3>();
  const Vec3 a2 = r.tail<3>();
  const double n1 = a1.norm();
  if (!(n1 > 1e-12) || !std::isfinite(n1)) {
    throw InvalidArgument("rot6d_to_matrix: expected a finite, non-zero first column, got norm " +
                          std::to_string(n1));
  }
  const Vec3 b1 = a1 / n1;
  const Vec3 u2 = a2 - b1.dot(a2) * b1;
  const double n2 = u2.norm();
  if (!(n2 > 1e-12) || !std::isfinite(n2)) {
    throw InvalidArgument("rot6d_to_matrix: expected a second column independent of the first");
  }
  const Vec3 b2 = u2 / n2;
  const Vec3 b3 = b1.cross(b2);
  Mat3 R;
  R << b1, b2, b3;

  if (jacobian) {
    const Mat3 I = Mat3::Identity();
    const Mat3 db1_da1 = (I - b1 * b1.transpose()) / n1;
    const Mat3 du2_db1 = -b1.dot(a2) * I - b1 * a2.transpose();
    const Mat3 du2_da2 = I - b1 * b1.transpose();
    const Mat3 db2_du2 = (I - b2 * b2.transpose()) / n2;
    const Mat3 db2_da1 = db2_du2 * du2_db1 * db1_da1;
    const Mat3 db2_da2 = db2_du2 * du2_da2;
    // b3 = b1 x b2, so d b3 = -hat(b2) d b1 + hat(b1) d b2.
    const Mat3 db3_da1 = -hat(b2) * db1_da1 + hat(b1) * db2_da1;
    const Mat3 db3_da2 = hat(b1) * db2_da2;
    jacobian->setZero();
    jacobian->block<3, 3>(0, 0) = db1_da1;
    jacobian->block<3, 3>(3, 0) = db2_da1;
    jacobian->block<3, 3>(3, 3) = db2_da2;
    jacobian->block<3, 3>(6, 0) = db3_da1;
    jacobian->block<3, 3>(6, 3) = db3_da2;
  }
  return R;
}

Vec4 axis_angle_to_quaternion(const Vec3& w) {
  const double t = w.norm();
  // sin(t/2) / t = sinc(t/2) / 2
  const Vec3 v = 0.5 * sinc(0.5 * t) * w;
  return Vec4(std::cos(0.5 * t), v.x(), v.y(), v.z());
}

Vec3 quaternion_to_axis_angle(const Vec4& q) {
  const double n = q.norm();
  if (!(n > 0.0) || !std::isfinite(n)) {
    throw InvalidArgument("quaternion_to_axis_angle: expected a finite, non-zero quaternion");
  }
  Vec4 u = q / n;
  if (u[0] < 0.0) u = -u;  // the same rotation with angle <= pi
  const Vec3 v = u.tail<3>();
  const double s = v.norm();  // sin(t/2)
  const double c = u[0];      // cos(t/2) >= 0
  // w = v * t / sin(t/2) with t = 2 atan2(s, c).
  double factor;
  if (s < kSmallAngle) {
    // 2 atan(s/c) / s = (2/c) (1 - (s/c)^2 / 3 + (s/c)^4 / 5); here c ~ 1.
    const double x2 = (s / c) * (s / c);
    factor = 2.0 / c * (1.0 - x2 / 3.0 + x2 * x2 / 5.0);
  } else {
    factor = 2.0 * std::atan2(s, c) / s;
  }
  return factor * v;
}

Mat3 quaternion_to_matrix(const Vec4& q) {
  const double n = q.norm();
  if (!(n > 0.0) || !std::isfinite(n)) {
    throw InvalidArgument("quaternion_to_matrix: expected a finite, non-zero quaternion");
  }
  return Eigen::Quaterniond(q[0] / n, q[1] / n, q[2] / n, q[3] / n).toRotationMatrix();
}

Vec4 matrix_to_quaternion(const Mat3& R) {
  // Eigen picks the largest of w, x, y, z to divide by (Shepperd's method).
  Eigen::Quaterniond e(R);
  e.normalize();
  Vec4 q(e.w(), e.x(), e.y(), e.z());
  if (q[0] < 0.0) q = -q;
  return q;
}

Mat3 project_to_rotation(const Mat3& M) {
  const Eigen::JacobiSVD<Mat3> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Mat3 U = svd.matrixU();
  const Mat3 V = svd.matrixV();
  Mat3 D = Mat3::Identity();
  D(2, 2) = (U * V.transpose()).determinant() < 0.0 ? -1.0 : 1.0;
  return U * D * V.transpose();
}

Mat3 rot_x(double a) { return Eigen::AngleAxisd(a, Vec3::UnitX()).toRotationMatrix(); }
Mat3 rot_y(double a) { return Eigen::AngleAxisd(a, Vec3::UnitY()).toRotationMatrix(); }
Mat3 rot_z(double a) {
  Mat3 R;
  R << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
  return R;
}
Mat3 rot_x_derivative(double a) {
  Mat3 d;
  d << 0, 0, 0, 0, -std::sin(a), -std::cos(a), 0, std::cos(a), -std::sin(a);
  return d;
}
Mat3 rot_y_derivative(double a) {
  Mat3 d;
  d << -std::sin(a), 0, std::cos(a), 0, 0, 0, -std::cos(a), 0, -std::sin(a);
  return d;
}
Mat3 rot_z_derivative(double a) {
  Mat3 d;
  d << -std::sin(a), -std::cos(a), 0, std::cos(a), -std::sin(a), 0, 0, 0, 0;
  return d;
}

Vec3 axis_angle_gradient(const Vec3& w, const Mat3& R, const Mat3& dR) {
  const Mat3 M = R.transpose() * dR;
  const Vec3 u(M(2, 1) - M(1, 2), M(0, 2) - M(2, 0), M(1, 0) - M(0, 1));
  return right_jacobian_so3(w).transpose() * u;
}

}  // namespace grammar
