// The sanity check of a motion model's rollouts run before every fit (check_rollout in fit.h):
// a model whose weights are garbage is refused instead of every window silently falling back.
#include <algorithm>
#include <cmath>
#include <cstdio>

#include "grammar/errors.h"
#include "grammar/fit.h"
#include "grammar/init2d.h"
#include "fit_windows.h"

namespace grammar {
namespace {

// A third of a second: the closed-loop encoding costs about 1 ms a step on one core, and the
// broken models tried (output layers scaled by 10 to 1e30, layers negated, a layer scaled by 1e30
// before its norm, which then overflows) leave the bounds within it. A layer scaled by less
// before its norm changes next to nothing (the norm takes the scale out) and passes.
constexpr int kFrames = 10;
// A body standing still: the shipped models move a joint by at most 0.09 m and 0.6 m/s here.
// Those broken models: from 0.57 m or 2.8 m/s (an encoder layer negated) to infinity.
constexpr double kDistanceLimit = 0.5;  // m
constexpr double kSpeedLimit = 3.0;     // m/s

// The prior's mean skeleton in its rest pose, still for `frames` frames at 30 Hz, its lower toe
// at the floor's toe clearance.
MotionClip standing_still(const PosePrior& prior, int frames) {
  MotionClip clip;
  clip.fps = 30.0;
  clip.offsets = mean_skeleton(prior);
  clip.trans = RowMatrix::Zero(frames, 3);
  clip.rotations = RowMatrix::Zero(frames, 3 * kNumJoints);
  update_joints(clip);
  const double toe = std::min(clip.joints(0, 3 * kLeftFoot + 2), clip.joints(0, 3 * kRightFoot + 2));
  clip.trans.col(2).setConstant(ContactCleanupOptions().toe_height - toe);
  update_joints(clip);
  return clip;
}

std::string number(double v) {
  char text[32];
  std::snprintf(text, sizeof text, "%.3g", v);
  return text;
}

}  // namespace

RolloutCheck check_rollout(const MotionModel* model, const PosePrior& prior) {
  if (!model) throw InvalidArgument("check_rollout: no model");
  const fit_internal::ScopedThreads threads(1);  // one short window: more threads only wait
  const MotionClip still = standing_still(prior, kFrames);
  RolloutObjective objective(model, prior, {still.joints}, FitWeights());
  const Eigen::VectorXd params = objective.initial_parameters({still});
  const double cost = objective.evaluate(params.data(), nullptr);
  std::vector<MotionClip> clips;
  std::vector<RowMatrix> contacts;
  objective.motions(params.data(), &clips, &contacts);
  const RowMatrix& joints = clips[0].joints;

  RolloutCheck check;
  check.frames = kFrames;
  check.distance_limit = kDistanceLimit;
  check.speed_limit = kSpeedLimit;
  const std::string what = "its rollout from a body standing still (" + std::to_string(kFrames) +
                           " steps at the encoders' latents) ";
  if (!std::isfinite(cost) || !joints.allFinite() || !contacts[0].allFinite()) {
    check.max_distance = check.max_speed = std::numeric_limits<double>::infinity();
    check.problem = what + "is not finite (NaN or infinite numbers): the weights are broken";
    return check;
  }
  for (int t = 0; t < joints.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const auto p = joints.block<1, 3>(t, 3 * j);
      check.max_distance = std::max(check.max_distance, (p - still.joints.block<1, 3>(0, 3 * j)).norm());
      if (t > 0) check.max_speed = std::max(check.max_speed, (p - joints.block<1, 3>(t - 1, 3 * j)).norm() * still.fps);
    }
  if (check.max_distance > kDistanceLimit)
    check.problem = what + "moves a joint " + number(check.max_distance) + " m away (a sound model: under " +
                    number(kDistanceLimit) + " m): the weights are broken";
  else if (check.max_speed > kSpeedLimit)
    check.problem = what + "moves a joint at " + number(check.max_speed) + " m/s (a sound model: under " +
                    number(kSpeedLimit) + " m/s): the weights are broken";
  return check;
}

namespace fit_internal {

void check_model(const MotionModel* model, const PosePrior& prior) {
  if (!model) return;
  const RolloutCheck check = check_rollout(model, prior);
  if (!check.ok()) throw InvalidArgument("motion model refused: " + check.problem);
}

}  // namespace fit_internal
}  // namespace grammar
