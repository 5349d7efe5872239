// Motion states x (canonical frame of the previous step) and interaction states g.
#include "grammar/state.h"

#include <algorithm>
#include <cmath>

#include "grammar/errors.h"

namespace grammar {

CanonicalFrame canonical_frame(const Mat3& root_orientation, const Vec3& trans) {
  // The rest pose faces +y, so the body's forward direction is the root's y axis.
  const Vec3 forward = root_orientation.col(1);
  CanonicalFrame c;
  c.angle = std::atan2(-forward.x(), forward.y());
  c.yaw = rot_z(c.angle);
  c.origin = Vec3(trans.x(), trans.y(), 0.0);
  return c;
}

void state_in_frame(const double* x_in, const CanonicalFrame& c, double* x) {
  const Mat3 to_frame = c.yaw.transpose();
  std::copy(x_in, x_in + kMotionStateSize, x);
  auto point = [&](int at) { Eigen::Map<Vec3>(x + at) = to_frame * (read3(x_in + at) - c.origin); };
  auto vector = [&](int at) { Eigen::Map<Vec3>(x + at) = to_frame * read3(x_in + at); };
  point(kXTrans);
  vector(kXTransVel);
  write_matrix(to_frame * read_matrix(x_in + kXRoot), x + kXRoot);
  vector(kXRootAngVel);
  for (int j = 0; j < kNumJoints; ++j) {
    point(kXJoints + 3 * j);
    vector(kXJointVel + 3 * j);
  }
}

void canonicalize_state(const double* x_hat, double* x, double* psi, Vec3* origin) {
  const CanonicalFrame c = canonical_frame(read_matrix(x_hat + kXRoot), read3(x_hat + kXTrans));
  state_in_frame(x_hat, c, x);
  *psi = c.angle;
  *origin = c.origin;
}

void canonicalize_state_backward(const double* x_hat, double psi, const double* dx, double dpsi,
                                 const Vec3& dorigin, double* dx_hat) {
  const Mat3 R = read_matrix(x_hat + kXRoot);
  const Vec3 o(x_hat[0], x_hat[1], 0.0);
  const Mat3 Y = rot_z(psi);
  const Mat3 dYt = -rot_z_derivative(-psi);  // d(Y^T)/dpsi, Y^T = rot_z(-psi)
  Vec3 d_origin = dorigin;
  for (int k = kXLocals; k < kXJoints; ++k) dx_hat[k] += dx[k];  // local rotations pass through
  auto point = [&](int at) {
    const Vec3 g = read3(dx + at), a = read3(x_hat + at) - o;
    Eigen::Map<Vec3>(dx_hat + at) += Y * g;
    d_origin -= Y * g;
    dpsi += g.dot(dYt * a);
  };
  auto vector = [&](int at) {
    const Vec3 g = read3(dx + at);
    Eigen::Map<Vec3>(dx_hat + at) += Y * g;
    dpsi += g.dot(dYt * read3(x_hat + at));
  };
  point(kXTrans);
  vector(kXTransVel);
  vector(kXRootAngVel);
  for (int j = 0; j < kNumJoints; ++j) {
    point(kXJoints + 3 * j);
    vector(kXJointVel + 3 * j);
  }
  const Mat3 dRp = read_matrix(dx + kXRoot);  // dL/d(Y^T R)
  Mat3 dR = Y * dRp;
  dpsi += (dRp.cwiseProduct(dYt * R)).sum();
  // psi = atan2(a, b) with a = -R01, b = R11.
  const double a = -R(0, 1), b = R(1, 1), n = a * a + b * b;
  if (n > 0) {
    dR(0, 1) += dpsi * (-b / n);
    dR(1, 1) += dpsi * (-a / n);
  }
  Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(dx_hat + kXRoot) += dR;
  dx_hat[kXTrans] += d_origin.x();
  dx_hat[kXTrans + 1] += d_origin.y();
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

// x_t in canonical frame c; vel and trans_vel are the clip's velocities.
void fill_state(const MotionClip& clip, const RowMatrix& vel, const RowMatrix& trans_vel, int t,
                const CanonicalFrame& c, Eigen::Ref<Eigen::RowVectorXd> x) {
  double world[kMotionStateSize];
  Eigen::Map<Vec3>(world + kXTrans) = clip.trans.row(t).transpose();
  Eigen::Map<Vec3>(world + kXTransVel) = trans_vel.row(t).transpose();
  write_matrix(root_matrix(clip, t), world + kXRoot);
  Eigen::Map<Vec3>(world + kXRootAngVel) = root_angular_velocity(clip, t);
  for (int j = 1; j < kNumJoints; ++j)
    write_matrix(exp_so3(clip.rotations.block<1, 3>(t, 3 * j).transpose()), world + x_rotation(j));
  for (int j = 0; j < kNumJoints; ++j) {
    Eigen::Map<Vec3>(world + kXJoints + 3 * j) = clip.joints.block<1, 3>(t, 3 * j).transpose();
    Eigen::Map<Vec3>(world + kXJointVel + 3 * j) = vel.block<1, 3>(t, 3 * j).transpose();
  }
  double in_frame[kMotionStateSize];
  state_in_frame(world, c, in_frame);
  x = Eigen::Map<const Eigen::RowVectorXd>(in_frame, kMotionStateSize);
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

Eigen::Isometry3d plane_frame(const Plane& ground) {
  const Vec3 n = ground.head<3>();
  if (!(std::abs(n.norm() - 1.0) <= 1e-6))
    throw InvalidArgument("ground normal must have unit length, got length " + std::to_string(n.norm()));
  if (!std::isfinite(ground(3))) throw InvalidArgument("ground offset must be finite");
  // The shortest rotation taking n to +z, then the plane's point nearest the origin to z = 0.
  const Mat3 R = Eigen::Quaterniond::FromTwoVectors(n, Vec3::UnitZ()).toRotationMatrix();
  Eigen::Isometry3d to_plane = Eigen::Isometry3d::Identity();
  to_plane.linear() = R;
  to_plane.translation() = Vec3(0, 0, ground(3));  // n.p + d = 0  <=>  z' = n.p + d = 0
  return to_plane;
}

}  // namespace grammar
