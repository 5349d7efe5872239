// The rollout's data terms (data_term.h): observed 3D joints, and 2D keypoints with their camera.
#include "grammar/data_term.h"

#include <cmath>
#include <string>

#include "grammar/errors.h"
#include "grammar/robust_loss.h"

namespace grammar {
namespace {

Vec3 camera_centre(const Camera& c) { return -c.R.transpose() * c.t; }

}  // namespace

// ---- observed joints ----

Joints3DTerm::Joints3DTerm(const std::vector<RowMatrix>& windows) : observed_(windows) {
  if (windows.empty()) throw InvalidArgument("rollout objective: no windows");
  frames_ = static_cast<int>(windows[0].rows());
  for (RowMatrix& w : observed_) {
    if (w.rows() != frames_ || w.cols() != 3 * kNumJoints)
      throw InvalidArgument("rollout objective: every window must be " + std::to_string(frames_) + " x 66");
    // A joint with any NaN coordinate is missing (value tests the first coordinate).
    for (int t = 0; t < frames_; ++t)
      for (int j = 0; j < kNumJoints; ++j)
        if (w.block<1, 3>(t, 3 * j).array().isNaN().any()) w.block<1, 3>(t, 3 * j).setConstant(std::nan(""));
        else if (!w.block<1, 3>(t, 3 * j).allFinite()) throw InvalidArgument("rollout objective: infinite joint");
  }
}

double Joints3DTerm::value(int b, int t, int j, const Vec3& p) const {
  const Vec3 o = observed_[b].block<1, 3>(t, 3 * j).transpose();
  if (std::isnan(o(0))) return 0.0;
  return (p - o).squaredNorm();
}

double Joints3DTerm::gradient(int b, int t, int j, const Vec3& p, double /*scale*/, Vec3* dp) {
  const Vec3 o = observed_[b].block<1, 3>(t, 3 * j).transpose();
  if (std::isnan(o(0))) return 0.0;
  *dp = 2.0 * (p - o);
  return (p - o).squaredNorm();
}

// ---- 2D keypoints ----

Keypoints2DTerm::Keypoints2DTerm(const std::vector<RowMatrix>& points, const std::vector<RowMatrix>& weights,
                                 const Camera& camera, double pixel_sigma, bool optimise_camera)
    : points_(points), weights_(weights), camera_(camera), camera0_(camera), centre_(camera_centre(camera)),
      pixel_sigma_(pixel_sigma), optimise_camera_(optimise_camera) {
  if (points.empty() || points.size() != weights.size())
    throw InvalidArgument("keypoints: expected as many windows of weights as of points (" +
                          std::to_string(points.size()) + ", at least 1), got " + std::to_string(weights.size()));
  frames_ = static_cast<int>(points[0].rows());
  for (size_t b = 0; b < points.size(); ++b)
    if (points[b].rows() != frames_ || points[b].cols() != 2 * kNumJoints || weights[b].rows() != frames_ ||
        weights[b].cols() != kNumJoints)
      throw InvalidArgument("keypoints: window " + std::to_string(b) + " must be " + std::to_string(frames_) +
                            " x 44 points and " + std::to_string(frames_) + " x 22 weights");
  if (!(pixel_sigma > 0)) throw InvalidArgument("keypoints: pixel_sigma must be positive");
  clear_gradient();
}

Camera Keypoints2DTerm::camera(const double* q) const {
  if (!optimise_camera_) return camera0_;
  Camera c = camera0_;
  c.R = camera0_.R * rot_x(q[0]) * rot_y(q[1]);
  Vec3 centre = camera_centre(camera0_);
  centre.z() = q[2];
  c.t = -c.R * centre;
  return c;
}

void Keypoints2DTerm::initial_parameters(double* q) const {
  if (!optimise_camera_) return;
  q[0] = q[1] = 0.0;
  q[2] = camera_centre(camera0_).z();
}

void Keypoints2DTerm::set_parameters(const double* q) {
  if (!optimise_camera_) return;
  camera_ = camera(q);
  centre_ = camera_centre(camera_);
}

double Keypoints2DTerm::evaluate(int b, int t, int j, const Vec3& p, Vec3* gradient, Vec3* camera_gradient) const {
  const double w = weights_[b](t, j);
  if (!(w > 0)) return 0.0;
  const Vec3 c = camera_.R * p + camera_.t;
  const bool clamped = c(2) < 0.05;  // behind the lens: held at 5 cm, no gradient through depth
  const double z = clamped ? 0.05 : c(2);
  const Mat3& K = camera_.K;
  const Eigen::Vector2d e(K(0, 0) * c(0) / z + K(0, 2) - points_[b](t, 2 * j),
                          K(1, 1) * c(1) / z + K(1, 2) - points_[b](t, 2 * j + 1));
  double rho[3];
  geman_mcclure(e.squaredNorm(), pixel_sigma_ * pixel_sigma_, w, rho);
  if (gradient) {
    const Eigen::Vector2d de = 2.0 * rho[1] * e;  // d rho / de
    const Vec3 dc(de(0) * K(0, 0) / z, de(1) * K(1, 1) / z,
                  clamped ? 0.0 : -(de(0) * K(0, 0) * c(0) + de(1) * K(1, 1) * c(1)) / (z * z));
    *gradient = camera_.R.transpose() * dc;
    *camera_gradient = dc;
  }
  return rho[0];
}

double Keypoints2DTerm::value(int b, int t, int j, const Vec3& p) const { return evaluate(b, t, j, p, nullptr, nullptr); }

double Keypoints2DTerm::gradient(int b, int t, int j, const Vec3& p, double scale, Vec3* dp) {
  Vec3 dc;
  const double v = evaluate(b, t, j, p, dp, &dc);
  if (v != 0.0 && optimise_camera_) {
    rotation_share_[b] += scale * dc * (p - centre_).transpose();
    centre_share_[b] -= scale * *dp;
  }
  return v;
}

void Keypoints2DTerm::clear_gradient() {
  rotation_share_.assign(points_.size(), Mat3::Zero());
  centre_share_.assign(points_.size(), Vec3::Zero());
}

void Keypoints2DTerm::parameter_gradient(const double* q, double* dq) const {
  if (!optimise_camera_) return;
  Mat3 dR = Mat3::Zero();
  Vec3 dc = Vec3::Zero();
  for (size_t b = 0; b < points_.size(); ++b) dR += rotation_share_[b], dc += centre_share_[b];
  const double a = q[0], c = q[1];
  dq[0] = (dR.array() * (camera0_.R * rot_x_derivative(a) * rot_y(c)).array()).sum();
  dq[1] = (dR.array() * (camera0_.R * rot_x(a) * rot_y_derivative(c)).array()).sum();
  dq[2] = dc.z();
}

double Keypoints2DTerm::parameter_prior(const double* q) const {
  return optimise_camera_ ? q[0] * q[0] + q[1] * q[1] : 0.0;
}

void Keypoints2DTerm::parameter_prior_gradient(const double* q, double scale, double* dq) const {
  if (!optimise_camera_) return;
  dq[0] += 2.0 * scale * q[0];
  dq[1] += 2.0 * scale * q[1];
}

}  // namespace grammar
