// The rollout's data terms (data_term.h): observed 3D joints, and 2D keypoints with their camera.
#include "grammar/data_term.h"

#include <cmath>
#include <string>
#include <utility>

#include "grammar/errors.h"
#include "grammar/robust_loss.h"

namespace grammar {
namespace {

Vec3 camera_centre(const Camera& c) { return -c.R.transpose() * c.t; }

}  // namespace

double DataTerm::frame_value(int b, int t, const JointPositions& world) const {
  double v = 0.0;
  for (int j = 0; j < kNumJoints; ++j) v += value(b, t, j, world.row(j).transpose());
  return v;
}

double DataTerm::frame_gradient(int b, int t, const JointPositions& world, double scale, JointPositions* dworld) {
  double v = 0.0;
  dworld->setZero();
  for (int j = 0; j < kNumJoints; ++j) {
    Vec3 g;
    const double vj = gradient(b, t, j, world.row(j).transpose(), scale, &g);
    if (vj != 0.0) dworld->row(j) = g.transpose(), v += vj;
  }
  return v;
}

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
                                 const Camera& camera, double pixel_sigma, bool optimise_camera, LiftedOffsets lifted)
    : points_(points), weights_(weights), camera_(camera), camera0_(camera), centre_(camera_centre(camera)),
      pixel_sigma_(pixel_sigma), optimise_camera_(optimise_camera), lifted_(std::move(lifted)) {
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
  if (!lifted_.offsets.empty()) {
    if (lifted_.offsets.size() != points.size() || lifted_.per_metre.size() != points.size())
      throw InvalidArgument("keypoints: expected lifted offsets and pixels per metre for each of the " +
                            std::to_string(points.size()) + " windows, got " + std::to_string(lifted_.offsets.size()) +
                            " and " + std::to_string(lifted_.per_metre.size()));
    for (size_t b = 0; b < points.size(); ++b)
      if (lifted_.offsets[b].rows() != frames_ || lifted_.offsets[b].cols() != 3 * kNumJoints ||
          lifted_.per_metre[b].size() != frames_ || !lifted_.offsets[b].allFinite() ||
          !(lifted_.per_metre[b].array() > 0).all())
        throw InvalidArgument("keypoints: window " + std::to_string(b) + "'s lifted offsets must be " +
                              std::to_string(frames_) + " x 66 and finite, with " + std::to_string(frames_) +
                              " positive pixels per metre");
    if (!(lifted_.weight >= 0 && lifted_.sigma > 0))
      throw InvalidArgument("keypoints: lifted weight must be >= 0 and sigma > 0, got " +
                            std::to_string(lifted_.weight) + " and " + std::to_string(lifted_.sigma));
  }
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

double Keypoints2DTerm::lifted_term(int b, int t, const JointPositions& world, JointPositions* dworld) const {
  if (lifted_.empty()) return 0.0;
  const double m = lifted_.per_metre[b](t), sigma = lifted_.sigma * m;
  const Vec3 pelvis = world.row(kPelvis).transpose();
  double v = 0.0;
  for (int j = 0; j < kNumJoints; ++j) {
    if (j == kPelvis) continue;
    const Vec3 e = m * (world.row(j).transpose() - pelvis - lifted_.offsets[b].block<1, 3>(t, 3 * j).transpose());
    double rho[3];
    geman_mcclure(e.squaredNorm(), sigma * sigma, lifted_.weight, rho);
    v += rho[0];
    if (!dworld) continue;
    const Vec3 de = 2.0 * rho[1] * m * e;  // d rho / d(p_j - p_pelvis)
    dworld->row(j) += de.transpose();
    dworld->row(kPelvis) -= de.transpose();
  }
  return v;
}

double Keypoints2DTerm::frame_value(int b, int t, const JointPositions& world) const {
  return DataTerm::frame_value(b, t, world) + lifted_term(b, t, world, nullptr);
}

double Keypoints2DTerm::frame_gradient(int b, int t, const JointPositions& world, double scale,
                                       JointPositions* dworld) {
  const double v = DataTerm::frame_gradient(b, t, world, scale, dworld);
  return v + lifted_term(b, t, world, dworld);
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
