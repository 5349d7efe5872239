#include "grammar/fit2d.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numeric>
#include <string>
#include <vector>

#include "grammar/errors.h"
#include "fit_windows.h"

namespace grammar {

FitWeights keypoint_fit_weights() {
  FitWeights w;
  w.data = 1e-3;
  w.motion_prior = 0.075;
  w.initial_prior = 0.075;
  w.joint_consistency = 100.0;
  w.bone_length = 2000.0;
  w.contact_velocity = 100.0;
  w.contact_height = 10.0;
  w.prior_consistency = 100.0;  // like joint consistency: both compare decoded and FK quantities
  return w;
}

namespace {

Vec3 joint(const MotionClip& c, int t, int j) { return c.joints.block<1, 3>(t, 3 * j).transpose(); }

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

// A unit vector perpendicular to n.
Vec3 perpendicular(const Vec3& n) {
  const Vec3 a = std::abs(n.x()) < 0.9 ? Vec3::UnitX() : Vec3::UnitY();
  return n.cross(a).normalized();
}

}  // namespace

Plane estimate_ground_2d(const MotionClip& clip, const LiftedTrack* lifted) {
  const int T = clip.num_frames();
  if (T < 1) throw InvalidArgument("ground estimate: the motion has no frames");
  if (lifted) lifted->validate(T);
  const MotionClip s = smooth_motion(clip, 3.0);
  // Up: the lifter's, else the mean direction from the ankles' midpoint to the pelvis (legs stay
  // nearer the vertical than the spine does: bowing, leaning, carrying).
  Vec3 up = Vec3::Zero();
  if (lifted) {
    up = lifted_up(*lifted);
  } else {
    for (int t = 0; t < T; ++t)
      up += (joint(s, t, kPelvis) - 0.5 * (joint(s, t, kLeftAnkle) + joint(s, t, kRightAnkle))).normalized();
    up.normalize();
  }

  // Resting toes: per frame the lower toe, kept where it moves slower than most of them do.
  std::vector<Vec3> toes;
  std::vector<double> speeds;
  for (int t = 0; t < T; ++t) {
    const int j = up.dot(joint(s, t, kLeftFoot)) < up.dot(joint(s, t, kRightFoot)) ? kLeftFoot : kRightFoot;
    const int a = std::max(0, t - 1), b = std::min(T - 1, t + 1);
    toes.push_back(joint(s, t, j));
    speeds.push_back(b > a ? (joint(s, b, j) - joint(s, a, j)).norm() / (b - a) : 0.0);
  }
  std::vector<double> sorted = speeds;
  std::sort(sorted.begin(), sorted.end());
  const double slow = sorted[std::min<size_t>(sorted.size() - 1, sorted.size() * 4 / 10)];
  std::vector<Vec3> rest;
  for (int t = 0; t < T; ++t)
    if (speeds[t] <= slow) rest.push_back(toes[t]);
  if (lifted) {  // the toes the lifter sees resting, where there are enough of them
    std::vector<Vec3> touching;
    for (int t = 0; t < T; ++t)
      for (const auto& [joint_index, contact] : {std::pair{kLeftFoot, 5}, std::pair{kRightFoot, 6}})
        if (lifted->contacts(t, contact) > 0.5) touching.push_back(joint(s, t, joint_index));
    if (touching.size() >= 3) rest = std::move(touching);
  }

  // n = normalise(up + alpha e1 + beta e2) and n.p + d = 0 through the resting toes by least
  // squares with a ridge on (alpha, beta). The lifter's up is worth 5 degrees against 3 cm of
  // RMS scatter in the toes, however many there are: the toes' depths come from the initialiser,
  // whose errors grow with distance and so tilt the plane. The legs' direction, a weaker guess, is
  // worth that against the toes' sum. Three reweighted passes drop toes more than 3 MADs (at least
  // 3 cm) off.
  const Vec3 e1 = perpendicular(up), e2 = up.cross(e1);
  const double ridge = std::pow(0.03 / (5.0 * M_PI / 180.0), 2);
  std::vector<double> weight(rest.size(), 1.0);
  Vec3 n = up;
  double d = rest.empty() ? 0.0 : -up.dot(rest[0]);
  for (int pass = 0; pass < 3 && rest.size() >= 3; ++pass) {
    Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
    Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
    for (size_t i = 0; i < rest.size(); ++i) {
      const Eigen::Vector3d row(e1.dot(rest[i]), e2.dot(rest[i]), 1.0);
      A += weight[i] * row * row.transpose();
      rhs -= weight[i] * row * up.dot(rest[i]);
    }
    const double up_weight = lifted ? ridge * std::accumulate(weight.begin(), weight.end(), 0.0) : ridge;
    A(0, 0) += up_weight;
    A(1, 1) += up_weight;
    const Eigen::Vector3d x = A.ldlt().solve(rhs);
    const double length = (up + x(0) * e1 + x(1) * e2).norm();
    n = (up + x(0) * e1 + x(1) * e2) / length;
    d = x(2) / length;
    std::vector<double> residuals;
    for (const Vec3& p : rest) residuals.push_back(std::abs(n.dot(p) + d));
    const double cut = std::max(0.03, 3.0 * 1.4826 * median(residuals));
    for (size_t i = 0; i < rest.size(); ++i) weight[i] = residuals[i] <= cut ? 1.0 : 0.0;
  }
  if (rest.size() < 3) {
    double lowest = std::numeric_limits<double>::infinity();
    for (const Vec3& p : toes) lowest = std::min(lowest, up.dot(p));
    d = -lowest;
  }
  // The toe joints rest 2 cm above the floor.
  return Plane(n.x(), n.y(), n.z(), d + ContactCleanupOptions().toe_height);
}

namespace {

using Clock = std::chrono::steady_clock;

// The world for a motion seen in a camera's frame above a ground plane (in that frame): the
// plane is z = 0, the camera looks along +y (its optical axis's horizontal part), and the
// person's first root position is above the origin. Returns camera-to-world.
Eigen::Isometry3d ground_world(const Plane& ground, const Vec3& first_root) {
  Eigen::Isometry3d A = plane_frame(ground);
  const Vec3 forward = A.linear() * Vec3::UnitZ();
  const double yaw = M_PI / 2 - std::atan2(forward.y(), forward.x());
  const Eigen::Isometry3d turn(Eigen::AngleAxisd(std::hypot(forward.x(), forward.y()) > 1e-9 ? yaw : 0.0, Vec3::UnitZ()));
  A = turn * A;
  const Vec3 root = A * first_root;
  A.pretranslate(Vec3(-root.x(), -root.y(), 0.0));
  return A;
}

// The lifted pose as the rollout's term (LiftedOffsets, data_term.h), one window of the whole track:
// scaled to the mean skeleton the fit runs on, turned from the camera's frame into the world by the
// camera the fit starts from (world to camera: o R for row vectors o), in pixels per metre at the
// depth of the initialiser's pelvis (init: in the camera's frame).
LiftedOffsets lifted_offsets(const LiftedTrack& lifted, const MotionClip& init, const PosePrior& prior,
                             const Camera& camera, const Fit2DOptions& options) {
  const int T = lifted.frames();
  LiftedOffsets out;
  out.offsets.push_back(lifted_scale(lifted, mean_skeleton(prior)) * lifted.joints);
  RowMatrix& offsets = out.offsets[0];
  for (int j = 0; j < kNumJoints; ++j) offsets.middleCols<3>(3 * j) = offsets.middleCols<3>(3 * j) * camera.R;
  out.per_metre.push_back(Eigen::VectorXd(T));
  for (int t = 0; t < T; ++t) out.per_metre[0](t) = lifted_pixels_per_metre(camera.K, init.joints(t, 2));
  out.weight = options.lifted_weight;
  out.sigma = options.init.lifted_sigma;
  return out;
}

Camera camera_of(const Eigen::Isometry3d& camera_to_world, const Mat3& K) {
  Camera c;
  c.K = K;
  c.R = camera_to_world.linear().transpose();
  c.t = -c.R * camera_to_world.translation();
  return c;
}

Plane ground_in_camera(const Camera& c) {
  const Vec3 n = c.R * Vec3::UnitZ();
  return Plane(n.x(), n.y(), n.z(), -n.dot(c.t));
}

}  // namespace

Fit2DResult fit_keypoints2d(const MotionModel* model, const PosePrior& prior, const RowMatrix& points,
                            const RowMatrix& confidence, const Eigen::VectorXd& weights, const Mat3& K,
                            const Fit2DOptions& options, const FitCallback& callback, const LiftedTrack* lifted) {
  const auto start = Clock::now();
  options.fit.validate();
  if (!(options.lifted_weight >= 0 && options.lifted_weight < 1e12))
    throw InvalidArgument("2D fit options: lifted_weight must be in [0, 1e12), got " +
                          std::to_string(options.lifted_weight));
  fit_internal::check_model(model, prior);
  Fit2DResult out;
  FitResult& result = out.fit;
  Init2DOptions init_options = options.init;
  init_options.height = 0.0;  // the mean skeleton; the result is scaled at the end
  result.init = fit_initial_2d(points, confidence, weights, K, 30.0, prior, init_options, [&](int solve, int solves) {
    FitReport report;  // stage 0: the initialiser, its solves counted as batches
    report.batch = solve;
    report.batches = solves;
    return !callback || callback(report);
  }, lifted);
  result.timings.initialiser = std::chrono::duration<double>(Clock::now() - start).count();
  result.cancelled = result.init.cancelled;
  const int T = static_cast<int>(points.rows());

  out.initial_ground_camera = estimate_ground_2d(result.init.clip, lifted);
  const Eigen::Isometry3d to_world =
      ground_world(out.initial_ground_camera, result.init.clip.trans.row(0).transpose());
  fit_internal::WindowData data;
  data.camera = camera_of(to_world, K);
  data.joints = RowMatrix::Constant(T, 3 * kNumJoints, std::nan(""));
  data.points = RowMatrix::Zero(T, 2 * kNumJoints);
  data.weights = RowMatrix::Zero(T, kNumJoints);
  for (int t = 0; t < T; ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const double w = confidence(t, j) * weights(j);
      if (!(w > 0) || !std::isfinite(w) || !points.block<1, 2>(t, 2 * j).allFinite()) continue;
      data.points.block<1, 2>(t, 2 * j) = points.block<1, 2>(t, 2 * j);
      data.weights(t, j) = w;
    }
  data.pixel_sigma = options.init.pixel_sigma;
  data.optimise_camera = options.optimise_ground;
  if (lifted && options.lifted_weight > 0)
    data.lifted = lifted_offsets(*lifted, result.init.clip, prior, data.camera, options);
  result.init.clip = fit_internal::moved(result.init.clip, to_world);
  fit_internal::fit_windows(model, prior, &data, &result.init.clip, options.fit, callback, &result);
  out.camera = data.camera;
  if (options.init.height > 0) {
    const double s = options.init.height / skeleton_height(mean_skeleton(prior));
    for (MotionClip* c : {&result.clip, &result.init.clip}) fit_internal::scale_motion(c, s);
    out.camera.t *= s;
    out.initial_ground_camera(3) *= s;
  }
  out.ground_camera = ground_in_camera(out.camera);
  result.timings.total = std::chrono::duration<double>(Clock::now() - start).count();
  return out;
}

}  // namespace grammar
