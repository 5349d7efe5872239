// Motion clips: FK over frames, trimming, anti-aliased resampling, floor, contacts, velocities.
#include "grammar/motion.h"

#include <algorithm>
#include <array>
#include <cmath>

#include "grammar/errors.h"

namespace grammar {

JointRotations MotionClip::rotation(int t) const {
  return Eigen::Map<const JointRotations>(rotations.row(t).data());
}

JointPositions MotionClip::joint_positions(int t) const {
  return Eigen::Map<const JointPositions>(joints.row(t).data());
}

void update_joints(MotionClip& clip) {
  const int T = clip.num_frames();
  clip.joints.resize(T, 3 * kNumJoints);
#pragma omp parallel for schedule(static)
  for (int t = 0; t < T; ++t) {
    const FkResult fk = forward_kinematics(clip.trans.row(t).transpose(), clip.rotation(t), clip.offsets);
    Eigen::Map<JointPositions>(clip.joints.row(t).data()) = fk.positions;
  }
}

int first_motion_frame(const RowMatrix& joints, double max_jump_m) {
  const int T = static_cast<int>(joints.rows());
  auto relative = [&](int t, int j) -> Vec3 {
    return (joints.block<1, 3>(t, 3 * j) - joints.block<1, 3>(t, 0)).transpose();
  };
  int begin = 0;
  for (int t = 0; t + 1 < T && t < 10; ++t) {
    double jump = 0;
    for (int j = 1; j < kNumJoints; ++j) jump += (relative(t + 1, j) - relative(t, j)).norm();
    if (jump / (kNumJoints - 1) > max_jump_m) begin = t + 1;
  }
  return begin < T ? begin : 0;
}

Eigen::VectorXi glitch_frames(const RowMatrix& joints, double fps, double max_speed) {
  const int T = static_cast<int>(joints.rows());
  Eigen::VectorXi glitch = Eigen::VectorXi::Zero(T);
  const double max_step = max_speed / fps;
  for (int t = 1; t < T; ++t)
    for (int j = 1; j < kNumJoints && !glitch(t); ++j) {
      const auto now = joints.block<1, 3>(t, 3 * j) - joints.block<1, 3>(t, 0);
      const auto before = joints.block<1, 3>(t - 1, 3 * j) - joints.block<1, 3>(t - 1, 0);
      glitch(t) = (now - before).norm() > max_step;
    }
  return glitch;
}

MotionClip slice(const MotionClip& clip, int begin, int end) {
  if (begin < 0 || end > clip.num_frames() || begin >= end)
    throw InvalidArgument("slice [" + std::to_string(begin) + ", " + std::to_string(end) +
                          ") is outside a clip of " + std::to_string(clip.num_frames()) + " frames");
  MotionClip out = clip;
  out.trans = clip.trans.middleRows(begin, end - begin);
  out.rotations = clip.rotations.middleRows(begin, end - begin);
  out.joints = clip.joints.middleRows(begin, end - begin);
  return out;
}

RowMatrix gaussian_filter(const RowMatrix& x, double sigma) {
  if (sigma < 0.3) return x;
  const int T = static_cast<int>(x.rows());
  const int radius = static_cast<int>(std::ceil(3 * sigma));
  std::vector<double> kernel(2 * radius + 1);
  for (int k = -radius; k <= radius; ++k) kernel[k + radius] = std::exp(-0.5 * k * k / (sigma * sigma));
  RowMatrix y(T, x.cols());
#pragma omp parallel for schedule(static)
  for (int t = 0; t < T; ++t) {
    Eigen::RowVectorXd acc = Eigen::RowVectorXd::Zero(x.cols());
    double norm = 0;
    for (int k = std::max(-radius, -t); k <= std::min(radius, T - 1 - t); ++k) {
      acc += kernel[k + radius] * x.row(t + k);
      norm += kernel[k + radius];
    }
    y.row(t) = acc / norm;
  }
  return y;
}

namespace {

// Linear interpolation of rows at fractional input frames.
RowMatrix interpolate(const RowMatrix& x, const std::vector<double>& at) {
  RowMatrix y(static_cast<int>(at.size()), x.cols());
  const int T = static_cast<int>(x.rows());
  for (size_t k = 0; k < at.size(); ++k) {
    const int i = std::min(static_cast<int>(std::floor(at[k])), T - 1);
    const double a = at[k] - i;
    y.row(k) = (i + 1 < T && a > 0) ? RowMatrix((1 - a) * x.row(i) + a * x.row(i + 1)) : RowMatrix(x.row(i));
  }
  return y;
}

std::vector<double> sample_times(int frames_in, double fps_in, double fps_out) {
  const double duration = (frames_in - 1) / fps_in;
  const int n = static_cast<int>(std::floor(duration * fps_out + 1e-9)) + 1;
  std::vector<double> at(n);
  for (int k = 0; k < n; ++k) at[k] = std::min(k * fps_in / fps_out, frames_in - 1.0);
  return at;
}

void check_rates(int frames, double fps_in, double fps_out) {
  if (!(fps_in > 0) || !(fps_out > 0) || !std::isfinite(fps_in) || !std::isfinite(fps_out))
    throw InvalidArgument("frame rates must be positive and finite, got " + std::to_string(fps_in) + " and " +
                          std::to_string(fps_out));
  if (frames < 1) throw InvalidArgument("cannot resample an empty clip");
}

}  // namespace

RowMatrix resample_signal(const RowMatrix& signal, double fps_in, double fps_out, const ResampleOptions& options) {
  check_rates(static_cast<int>(signal.rows()), fps_in, fps_out);
  const double sigma = fps_out < fps_in ? options.sigma_factor * fps_in / fps_out : 0.0;
  return interpolate(gaussian_filter(signal, sigma), sample_times(static_cast<int>(signal.rows()), fps_in, fps_out));
}

MotionClip resample(const MotionClip& clip, double fps, const ResampleOptions& options) {
  const int T = clip.num_frames();
  check_rates(T, clip.fps, fps);
  MotionClip out;
  out.fps = fps;
  out.offsets = clip.offsets;
  out.trans = resample_signal(clip.trans, clip.fps, fps, options);

  // Rotations as quaternions, each sign-aligned with the frame before so that averaging is sane.
  RowMatrix quats(T, 4 * kNumJoints);
  for (int j = 0; j < kNumJoints; ++j) {
    Vec4 prev = Vec4::Zero();
    for (int t = 0; t < T; ++t) {
      Vec4 q = axis_angle_to_quaternion(clip.rotations.block<1, 3>(t, 3 * j).transpose());
      if (q.dot(prev) < 0) q = -q;
      quats.block<1, 4>(t, 4 * j) = q.transpose();
      prev = q;
    }
  }
  const RowMatrix q_out = resample_signal(quats, clip.fps, fps, options);
  out.rotations.resize(q_out.rows(), 3 * kNumJoints);
  for (int t = 0; t < q_out.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j)
      out.rotations.block<1, 3>(t, 3 * j) =
          quaternion_to_axis_angle(q_out.block<1, 4>(t, 4 * j).transpose().normalized()).transpose();
  update_joints(out);
  return out;
}

RowMatrix joint_velocities(const RowMatrix& joints, double fps) {
  const int T = static_cast<int>(joints.rows());
  RowMatrix v = RowMatrix::Zero(T, joints.cols());
  if (T < 2) return v;
  for (int t = 0; t < T; ++t) {
    const int a = std::max(t - 1, 0), b = std::min(t + 1, T - 1);
    v.row(t) = (joints.row(b) - joints.row(a)) * (fps / (b - a));
  }
  return v;
}

RowMatrix joint_velocities(const MotionClip& clip) { return joint_velocities(clip.joints, clip.fps); }

double estimate_floor(const MotionClip& clip, const FloorOptions& options) {
  const int T = clip.num_frames();
  if (T < 1) throw InvalidArgument("cannot find the floor of an empty clip");
  const RowMatrix vel = joint_velocities(clip);
  std::vector<double> resting, all;
  for (int t = 0; t < T; ++t)
    for (int toe : {kLeftFoot, kRightFoot}) {
      const double z = clip.joints(t, 3 * toe + 2);
      all.push_back(z);
      if (vel.block<1, 3>(t, 3 * toe).norm() < options.static_speed) resting.push_back(z);
    }
  if (resting.empty()) return *std::min_element(all.begin(), all.end()) - options.toe_clearance;
  std::sort(resting.begin(), resting.end());
  const size_t need = std::max<size_t>(1, static_cast<size_t>(options.min_share * resting.size()));
  size_t start = 0;
  for (size_t i = 1; i <= resting.size(); ++i) {
    if (i == resting.size() || resting[i] - resting[i - 1] > options.cluster_gap) {
      if (i - start >= need) return resting[(start + i) / 2] - options.toe_clearance;
      start = i;
    }
  }
  return resting[resting.size() / 2] - options.toe_clearance;
}

void shift_vertically(MotionClip& clip, double dz) {
  clip.trans.col(2).array() += dz;
  for (int j = 0; j < kNumJoints; ++j) clip.joints.col(3 * j + 2).array() += dz;
}

ContactLabels contact_labels(const MotionClip& clip, const ContactOptions& options) {
  return contact_labels(clip.joints, clip.fps, options);
}

ContactLabels contact_labels(const RowMatrix& joints, double fps, const ContactOptions& options) {
  if (joints.cols() != 3 * kNumJoints)
    throw InvalidArgument("contact_labels: expected T x 66 joints, got " + std::to_string(joints.cols()) + " columns");
  const int T = static_cast<int>(joints.rows());
  const RowMatrix vel = joint_velocities(joints, fps);
  Eigen::Matrix<double, Eigen::Dynamic, kNumContactJoints, Eigen::RowMajor> labels(T, kNumContactJoints);
  for (int c = 0; c < kNumContactJoints; ++c) {
    const int j = kContactJoints[c];
    const double height = j == kPelvis ? options.pelvis_height
                          : (j == kLeftFoot || j == kRightFoot) ? options.toe_height
                                                                 : options.other_height;
    for (int t = 0; t < T; ++t)
      labels(t, c) = (joints(t, 3 * j + 2) < height && vel.block<1, 3>(t, 3 * j).norm() < options.max_speed) ? 1.0 : 0.0;
  }
  return labels;
}

MotionClip smooth_motion(const MotionClip& clip, double sigma) {
  const int T = clip.num_frames();
  if (!(sigma > 0) || T < 2) return clip;
  const int radius = static_cast<int>(std::ceil(3 * sigma));
  MotionClip out = clip;
  for (int t = 0; t < T; ++t) {
    double total = 0;
    Vec3 trans = Vec3::Zero();
    std::array<Vec4, kNumJoints> q;
    for (auto& v : q) v.setZero();
    for (int k = -radius; k <= radius; ++k) {
      const int u = std::clamp(t + k, 0, T - 1);
      const double w = std::exp(-0.5 * k * k / (sigma * sigma));
      total += w;
      trans += w * clip.trans.row(u).transpose();
      for (int j = 0; j < kNumJoints; ++j) {
        Vec4 r = axis_angle_to_quaternion(clip.rotations.block<1, 3>(u, 3 * j).transpose());
        const Vec4 centre = axis_angle_to_quaternion(clip.rotations.block<1, 3>(t, 3 * j).transpose());
        if (r.dot(centre) < 0) r = -r;
        q[j] += w * r;
      }
    }
    out.trans.row(t) = (trans / total).transpose();
    for (int j = 0; j < kNumJoints; ++j)
      out.rotations.block<1, 3>(t, 3 * j) = quaternion_to_axis_angle(q[j].normalized()).transpose();
  }
  update_joints(out);
  return out;
}

}  // namespace grammar
