#include "grammar/lifted.h"

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include <Eigen/SVD>

#include "grammar/errors.h"

namespace grammar {

namespace {

Vec3 lifted_joint(const LiftedTrack& l, int t, int j) { return l.joints.block<1, 3>(t, 3 * j).transpose(); }

double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

constexpr int kTorso[] = {kLeftHip,    kRightHip,    kSpine1, kSpine2,       kSpine3,        kNeck,
                          kLeftCollar, kRightCollar, kHead,   kLeftShoulder, kRightShoulder};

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

Mat3 lifted_root_rotation(const LiftedTrack& lifted, int t, const Offsets& offsets) {
  const JointPositions rest = forward_kinematics(Vec3::Zero(), JointRotations::Zero(), offsets).positions;
  Mat3 H = Mat3::Zero();  // sum of lifted q^T: R maps rest onto lifted
  for (int j : kTorso) H += lifted_joint(lifted, t, j) * rest.row(j);
  Eigen::JacobiSVD<Mat3> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Mat3 D = Mat3::Identity();
  D(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1 : 1;
  return svd.matrixU() * D * svd.matrixV().transpose();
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
