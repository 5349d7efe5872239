#include "grammar/lifted.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Geometry>

#include "grammar/errors.h"
#include "grammar/rotation.h"

namespace grammar {

namespace {

Vec3 lifted_joint(const LiftedTrack& l, int t, int j) { return l.joints.block<1, 3>(t, 3 * j).transpose(); }

double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

}  // namespace

void LiftedTrack::validate(int T) const {
  auto check = [&](const char* field, Eigen::Index rows, Eigen::Index cols, Eigen::Index want, bool valid,
                   const char* values) {
    if (rows != T || cols != want)
      throw InvalidArgument(std::string("lifted track: ") + field + " must be " + std::to_string(T) + " x " +
                            std::to_string(want) + ", got " + std::to_string(rows) + " x " + std::to_string(cols));
    if (!valid) throw InvalidArgument(std::string("lifted track: ") + field + " must hold " + values);
  };
  check("joints", joints.rows(), joints.cols(), 3 * kNumJoints, joints.allFinite(), "finite numbers");
  check("depth", depth.rows(), 1, 1, depth.allFinite() && (depth.array() > 0).all(), "positive numbers (m)");
  check("up", up.rows(), up.cols(), 3, up.allFinite(), "finite numbers");
  check("contacts", contacts.rows(), contacts.cols(), kNumContactJoints, contacts.allFinite(), "finite numbers");
}

double lifted_scale(const LiftedTrack& lifted, const Offsets& offsets) {
  static const int limbs[] = {kLeftKnee, kRightKnee, kLeftAnkle, kRightAnkle, kLeftElbow, kRightElbow,
                              kLeftWrist, kRightWrist, kLeftShoulder, kRightShoulder, kLeftHip, kRightHip};
  std::vector<double> ratios;
  for (int t = 0; t < lifted.frames(); ++t)
    for (int j : limbs) {
      const double length = (lifted_joint(lifted, t, j) - lifted_joint(lifted, t, kParents[j])).norm();
      if (length > 1e-3) ratios.push_back(offsets.row(j).norm() / length);
    }
  return ratios.empty() ? 1.0 : median(ratios);
}

namespace {

// The rotation that best turns the unit directions `from` onto `to` (Kabsch; the shortest turn for
// one pair). Zero-length targets are left out; the identity when none is left.
Mat3 best_turn(const std::vector<Vec3>& from, const std::vector<Vec3>& to) {
  std::vector<std::pair<Vec3, Vec3>> pairs;
  for (size_t k = 0; k < from.size(); ++k)
    if (to[k].norm() > 1e-6 && from[k].norm() > 1e-6) pairs.emplace_back(from[k].normalized(), to[k].normalized());
  if (pairs.empty()) return Mat3::Identity();
  if (pairs.size() == 1) return Eigen::Quaterniond::FromTwoVectors(pairs[0].first, pairs[0].second).toRotationMatrix();
  Mat3 H = Mat3::Zero();
  for (const auto& [a, b] : pairs) H += b * a.transpose();
  return project_to_rotation(H);
}

}  // namespace

JointRotations lifted_rotations(const LiftedTrack& lifted, int t, const Offsets& offsets) {
  JointRotations rotations;
  std::array<Mat3, kNumJoints> global;
  for (int j = 0; j < kNumJoints; ++j) {
    const Mat3 parent = j == kPelvis ? Mat3::Identity() : global[kParents[j]];
    std::vector<Vec3> rest, seen;  // j's children's bones: at rest, and lifted in the parent's frame
    for (int c = j + 1; c < kNumJoints; ++c)
      if (kParents[c] == j) {
        rest.push_back(offsets.row(c).transpose());
        seen.push_back(parent.transpose() * (lifted_joint(lifted, t, c) - lifted_joint(lifted, t, j)));
      }
    const Mat3 local = best_turn(rest, seen);
    global[j] = parent * local;
    rotations.row(j) = log_so3(local).transpose();
  }
  return rotations;
}

Vec3 lifted_up(const LiftedTrack& lifted) {
  const int T = lifted.frames();
  if (T < 1) throw InvalidArgument("lifted track: no frames");
  Vec3 up = lifted.up.colwise().sum().transpose().normalized();
  std::vector<double> angles(T);
  for (int t = 0; t < T; ++t) angles[t] = std::acos(std::clamp(up.dot(lifted.up.row(t).transpose().normalized()), -1.0, 1.0));
  const double cut = std::max(2.0 * M_PI / 180.0, 3.0 * 1.4826 * median(angles));
  Vec3 kept = Vec3::Zero();
  for (int t = 0; t < T; ++t)
    if (angles[t] <= cut) kept += lifted.up.row(t).transpose().normalized();
  return kept.norm() > 0 ? kept.normalized() : up;
}

}  // namespace grammar
