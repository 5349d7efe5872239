// Motion states x (canonical frame of the previous step) and interaction states g.
#include "grammar/state.h"

#include <algorithm>
#include <cmath>

#include "grammar/errors.h"

namespace grammar {

CanonicalFrame canonical_frame(const Mat3& root_orientation, const Vec3& trans) {
  // The rest pose faces +y, so the body's forward direction is the root's y axis.
  const Vec3 forward = root_orientation.col(1);
  const double yaw = std::atan2(-forward.x(), forward.y());
  CanonicalFrame c;
  c.yaw = Eigen::AngleAxisd(yaw, Vec3::UnitZ()).toRotationMatrix();
  c.origin = Vec3(trans.x(), trans.y(), 0.0);
  return c;
}

namespace {

Mat3 root_matrix(const MotionClip& clip, int t) { return exp_so3(clip.rotations.block<1, 3>(t, 0).transpose()); }

// World angular velocity of the root at frame t (rad/s), central differences.
Vec3 root_angular_velocity(const MotionClip& clip, int t) {
  const int T = clip.num_frames();
  if (T < 2) return Vec3::Zero();
  const int a = std::max(t - 1, 0), b = std::min(t + 1, T - 1);
  return log_so3(root_matrix(clip, b) * root_matrix(clip, a).transpose()) * (clip.fps / (b - a));
}

template <typename Row>
void put_matrix(Row&& row, int at, const Mat3& m) {
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) row(at + 3 * r + c) = m(r, c);
}

// x_t in canonical frame c; vel and trans_vel are the clip's velocities.
void fill_state(const MotionClip& clip, const RowMatrix& vel, const RowMatrix& trans_vel, int t,
                const CanonicalFrame& c, Eigen::Ref<Eigen::RowVectorXd> x) {
  const Mat3 to_canon = c.yaw.transpose();
  int at = 0;
  x.segment<3>(at) = (to_canon * (clip.trans.row(t).transpose() - c.origin)).transpose(), at += 3;
  x.segment<3>(at) = (to_canon * trans_vel.row(t).transpose()).transpose(), at += 3;
  put_matrix(x, at, to_canon * root_matrix(clip, t)), at += 9;
  x.segment<3>(at) = (to_canon * root_angular_velocity(clip, t)).transpose(), at += 3;
  for (int j = 1; j < kNumJoints; ++j, at += 9) put_matrix(x, at, exp_so3(clip.rotations.block<1, 3>(t, 3 * j).transpose()));
  for (int j = 0; j < kNumJoints; ++j, at += 3)
    x.segment<3>(at) = (to_canon * (clip.joints.block<1, 3>(t, 3 * j).transpose() - c.origin)).transpose();
  for (int j = 0; j < kNumJoints; ++j, at += 3)
    x.segment<3>(at) = (to_canon * vel.block<1, 3>(t, 3 * j).transpose()).transpose();
  GRAMMAR_ASSERT(at == kMotionStateSize);
}

RowMatrix trans_velocities(const MotionClip& clip) {
  MotionClip root_only;  // joint_velocities takes the frame count from trans
  root_only.fps = clip.fps;
  root_only.trans = clip.trans;
  root_only.joints = clip.trans;
  return joint_velocities(root_only);
}

}  // namespace

RowMatrix motion_states(const MotionClip& clip, int shift) {
  const int T = clip.num_frames();
  const RowMatrix vel = joint_velocities(clip), tvel = trans_velocities(clip);
  RowMatrix x(T, kMotionStateSize);
#pragma omp parallel for schedule(static)
  for (int t = 0; t < T; ++t) {
    const int r = std::clamp(t + shift, 0, T - 1);
    fill_state(clip, vel, tvel, t, canonical_frame(root_matrix(clip, r), clip.trans.row(r).transpose()), x.row(t));
  }
  return x;
}

void transition_states(const MotionClip& clip, RowMatrix* prev, RowMatrix* next) {
  const int T = clip.num_frames();
  if (T < 2) throw InvalidArgument("a transition needs at least 2 frames, got " + std::to_string(T));
  const RowMatrix vel = joint_velocities(clip), tvel = trans_velocities(clip);
  prev->resize(T - 1, kMotionStateSize);
  next->resize(T - 1, kMotionStateSize);
#pragma omp parallel for schedule(static)
  for (int t = 0; t < T - 1; ++t) {
    const CanonicalFrame c = canonical_frame(root_matrix(clip, t), clip.trans.row(t).transpose());
    fill_state(clip, vel, tvel, t, c, prev->row(t));
    fill_state(clip, vel, tvel, t + 1, c, next->row(t));
  }
}

RowMatrix interaction_states(const MotionClip& clip, const Plane& ground) {
  const Vec3 n = ground.head<3>();
  if (!(std::abs(n.norm() - 1.0) <= 1e-6))  // also rejects NaN
    throw InvalidArgument("ground normal must have unit length, got length " + std::to_string(n.norm()));
  const RowMatrix vel = joint_velocities(clip);
  const int T = clip.num_frames();
  RowMatrix g(T, kInteractionStateSize);
  for (int t = 0; t < T; ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      g(t, 2 * j) = n.dot(clip.joints.block<1, 3>(t, 3 * j).transpose()) + ground(3);
      g(t, 2 * j + 1) = n.dot(vel.block<1, 3>(t, 3 * j).transpose());
    }
  return g;
}

}  // namespace grammar
