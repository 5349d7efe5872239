#include "grammar/init2d.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <string>

#include "grammar/camera.h"
#include "grammar/errors.h"
#include "grammar/robust_loss.h"
#include "init_terms.h"
#include "joint_costs.h"
#include "pose_prior_rows.h"

namespace grammar {

namespace {

using namespace init_terms;

// robust_loss.h's Geman-McClure as a Ceres loss (its weight comes from a ScaledLoss around it).
class GemanMcClure : public ceres::LossFunction {
 public:
  explicit GemanMcClure(double sigma) : s2_(sigma * sigma) {}
  void Evaluate(double s, double rho[3]) const override { geman_mcclure(s, s2_, 1.0, rho); }

 private:
  double s2_;
};

bool seen(const RowMatrix& confidence, int t, int j) { return confidence(t, j) > 0; }

Eigen::Vector2d pixel(const RowMatrix& points, int t, int j) { return points.block<1, 2>(t, 2 * j).transpose(); }

// Upright in the camera (up is -y), facing it (forward -z, the person's left towards +x), or
// facing away from it.
Mat3 upright(bool facing_camera) {
  Mat3 R;
  R << -1, 0, 0, 0, 0, -1, 0, -1, 0;
  if (!facing_camera) R = Eigen::Vector3d(-1, 1, -1).asDiagonal() * R;
  return R;
}

std::vector<FramePose> starting_poses_2d(const RowMatrix& points, const RowMatrix& confidence, const Mat3& K,
                                         const Offsets& offsets, const LiftedTrack* lifted) {
  const int T = static_cast<int>(points.rows());
  const JointPositions rest = forward_kinematics(Vec3::Zero(), JointRotations::Zero(), offsets).positions;
  const double torso = (0.5 * (rest.row(kLeftShoulder) + rest.row(kRightShoulder)) -
                        0.5 * (rest.row(kLeftHip) + rest.row(kRightHip))).norm();
  std::vector<FramePose> poses(T);
  std::vector<bool> known(T, false);
  for (int t = 0; t < T; ++t) {
    FramePose& f = poses[t];
    std::fill(std::begin(f.body), std::end(f.body), 0.0);
    const bool shoulders = seen(confidence, t, kLeftShoulder) && seen(confidence, t, kRightShoulder);
    const bool hips = seen(confidence, t, kLeftHip) && seen(confidence, t, kRightHip);
    if (!shoulders || !(hips || seen(confidence, t, kPelvis))) continue;
    const Eigen::Vector2d top = 0.5 * (pixel(points, t, kLeftShoulder) + pixel(points, t, kRightShoulder));
    const Eigen::Vector2d bottom = hips ? Eigen::Vector2d(0.5 * (pixel(points, t, kLeftHip) + pixel(points, t, kRightHip)))
                                        : pixel(points, t, kPelvis);
    const Eigen::Vector2d root = seen(confidence, t, kPelvis) ? pixel(points, t, kPelvis) : bottom;
    const double length = (top - bottom).norm();
    if (length < 1.0) continue;
    const double z = 0.5 * (K(0, 0) + K(1, 1)) * torso / length;
    f.trans[0] = (root(0) - K(0, 2)) * z / K(0, 0);
    f.trans[1] = (root(1) - K(1, 2)) * z / K(1, 1);
    f.trans[2] = z;
    const bool facing = pixel(points, t, kLeftShoulder)(0) > pixel(points, t, kRightShoulder)(0);
    const Vec3 aa = log_so3(upright(facing));  // with a lifted track, replaced below
    for (int k = 0; k < 3; ++k) f.root[k] = aa(k);
    known[t] = true;
  }
  const auto first = std::find(known.begin(), known.end(), true);
  if (first == known.end())
    throw InvalidArgument("2D keypoints: no frame shows both shoulders and the hips (or pelvis)");
  int last = -1;
  for (int t = 0; t < T; ++t)
    if (known[t]) last = t;
    else if (last >= 0) poses[t] = poses[last];
  for (int t = 0; t < first - known.begin(); ++t) poses[t] = poses[first - known.begin()];
  if (lifted)  // the lifter gives every frame its pose (and so its orientation), seen or not
    for (int t = 0; t < T; ++t) {
      const JointRotations aa = lifted_rotations(*lifted, t, offsets);
      for (int k = 0; k < 3; ++k) poses[t].root[k] = aa(kPelvis, k);
      for (int k = 0; k < 3 * kNumBodyJoints; ++k) poses[t].body[k] = aa(1 + k / 3, k % 3);
    }
  return poses;
}

// Each frame's root (translation and orientation) fitted to the torso keypoints with the body
// in the rest pose, from four headings a quarter-turn apart. This finds which way the person
// faces (monocular 2D cannot rotate far from a bad start) and how far away they are, given the
// skeleton's size. Of each frame's four fits, the track keeps the sequence with the lowest
// reprojection cost plus a cost on turning and moving between frames (dynamic programming), so
// that the root follows the person instead of flipping between mirror-image fits; the root's
// axis-angle vectors are then made a continuous path.
// What the roots are fitted to: the keypoints, their confidences and joint weights, the
// intrinsics and the skeleton's bones.
struct RootData {
  const RowMatrix& points;
  const RowMatrix& confidence;
  const Eigen::VectorXd& weights;
  const Mat3& K;
  const double* bones;
  double pixel_sigma;
  const LiftedTrack* lifted = nullptr;  // with its scale to the skeleton, weight and sigma (m)
  double lifted_scale = 1.0, lifted_weight = 0.0, lifted_sigma = 0.15;
};

// Frame t's keypoint of joint j as a reprojection term.
Reprojection reprojection(const RootData& d, int t, int j) {
  return {d.K(0, 0), d.K(1, 1), d.K(0, 2), d.K(1, 2), d.points(t, 2 * j), d.points(t, 2 * j + 1)};
}

// The lifted pose's terms on frame t's joints (none without a lifted track): each joint's offset
// from the pelvis toward the lifted one scaled to the skeleton, Geman-McClure of lifted_sigma,
// pixel-equivalent at the frame's depth.
void add_lifted_terms(ceres::Problem* problem, const RootData& d, int t, const std::vector<int>& joints,
                      FramePose* f) {
  if (!d.lifted || !(d.lifted_weight > 0)) return;
  const double per_metre = lifted_pixels_per_metre(d.K, f->trans[2]);
  for (int j : joints) {
    if (j == kPelvis) continue;
    const std::vector<int> chain = ancestors(j);
    const Vec3 target = d.lifted_scale * d.lifted->joints.block<1, 3>(t, 3 * j).transpose();
    problem->AddResidualBlock(
        new JointCost<PelvisOffset>(PelvisOffset{target, per_metre}, j, chain, d.bones),
        new ceres::ScaledLoss(new GemanMcClure(d.lifted_sigma * per_metre), d.lifted_weight, ceres::TAKE_OWNERSHIP),
        chain_blocks(*f, chain));
  }
}

// Frame t's root (trans and orientation) fitted to its torso keypoints from f, the body held.
// False, with f unchanged, when fewer than 4 torso keypoints are usable.
bool fit_torso(const RootData& d, int t, FramePose* f, double* cost) {
  static const int torso[] = {kPelvis, kLeftHip, kRightHip, kSpine1, kSpine2, kSpine3, kNeck,
                              kLeftCollar, kRightCollar, kLeftShoulder, kRightShoulder, kHead};
  ceres::Problem problem;
  int terms = 0;
  for (int j : torso) {
    const double w = d.confidence(t, j) * d.weights(j);
    if (!(w > 0)) continue;
    const std::vector<int> chain = ancestors(j);
    problem.AddResidualBlock(
        new JointCost<Reprojection>(reprojection(d, t, j), j, chain, d.bones),
        new ceres::ScaledLoss(new GemanMcClure(d.pixel_sigma), w, ceres::TAKE_OWNERSHIP), chain_blocks(*f, chain));
    ++terms;
  }
  if (terms < 4) return false;
  add_lifted_terms(&problem, d, t, std::vector<int>(std::begin(torso), std::end(torso)), f);
  for (int b = 0; b < kNumBodyJoints; ++b)
    if (problem.HasParameterBlock(f->body + 3 * b)) problem.SetParameterBlockConstant(f->body + 3 * b);
  ceres::Solver::Options options;
  options.max_num_iterations = 20;
  options.logging_type = ceres::SILENT;
  ceres::Solver::Summary summary;
  solve_serially(options, &problem, &summary);
  *cost = summary.final_cost;
  return true;
}

// Viterbi over candidate fits per frame: the index of each frame's fit on the path of least
// fit cost plus transition cost.
std::vector<int> cheapest_path(const std::vector<std::vector<FramePose>>& fits,
                               const std::vector<std::vector<double>>& costs,
                               const std::function<double(const FramePose&, const FramePose&)>& transition) {
  const int T = static_cast<int>(fits.size());
  std::vector<std::vector<double>> total(T);
  std::vector<std::vector<int>> from(T);
  total[0] = costs[0];
  from[0].assign(fits[0].size(), -1);
  for (int t = 1; t < T; ++t) {
    for (size_t b = 0; b < fits[t].size(); ++b) {
      double best = std::numeric_limits<double>::infinity();
      int arg = 0;
      for (size_t a = 0; a < fits[t - 1].size(); ++a) {
        const double c = total[t - 1][a] + transition(fits[t - 1][a], fits[t][b]);
        if (c < best) best = c, arg = static_cast<int>(a);
      }
      total[t].push_back(best + costs[t][b]);
      from[t].push_back(arg);
    }
  }
  std::vector<int> path(T);
  int k = static_cast<int>(std::min_element(total[T - 1].begin(), total[T - 1].end()) - total[T - 1].begin());
  for (int t = T - 1; t >= 0; --t) {
    path[t] = k;
    k = from[t][k];
  }
  return path;
}

void fit_roots(const RootData& data, std::vector<FramePose>* poses) {
  // With a lifted track the heading is the lifter's, which starting_poses_2d put in: one start.
  const int kHeadings = data.lifted ? 1 : 4;
  constexpr double kTurnCost = 500.0;  // per rad^2 between frames (a half-turn: about 5000 px^2)
  constexpr double kMoveCost = 500.0;  // per m^2 between frames
  const int T = static_cast<int>(poses->size());
  std::vector<std::vector<FramePose>> fits(T);
  std::vector<std::vector<double>> costs(T);
  for (int t = 0; t < T; ++t) {
    // The four headings, and the last frame's best fit carried on (the root's usual case).
    const int starts = t > 0 ? kHeadings + 1 : kHeadings;
    for (int start = 0; start < starts; ++start) {
      FramePose f = (*poses)[t];
      if (start == kHeadings) {
        const size_t best = std::min_element(costs[t - 1].begin(), costs[t - 1].end()) - costs[t - 1].begin();
        f = fits[t - 1][best];
        std::copy(std::begin((*poses)[t].body), std::end((*poses)[t].body), f.body);
      } else if (!data.lifted) {
        const Vec3 aa = log_so3(exp_so3(Vec3(0.0, -0.5 * M_PI * start, 0.0)) * upright(true));
        for (int k = 0; k < 3; ++k) f.root[k] = aa(k);
      }
      double cost = 0.0;
      if (!fit_torso(data, t, &f, &cost)) break;  // too little to say: the frame keeps its starting pose
      if (f.trans[2] > 0) {
        fits[t].push_back(f);
        costs[t].push_back(cost);
      }
    }
    if (fits[t].empty()) {
      fits[t].push_back((*poses)[t]);
      costs[t].push_back(0.0);
    }
  }
  auto transition = [&](const FramePose& a, const FramePose& b) {
    const Mat3 Ra = exp_so3(Eigen::Map<const Vec3>(a.root)), Rb = exp_so3(Eigen::Map<const Vec3>(b.root));
    const double turn = log_so3(Ra.transpose() * Rb).squaredNorm();
    const double move = (Eigen::Map<const Vec3>(a.trans) - Eigen::Map<const Vec3>(b.trans)).squaredNorm();
    return kTurnCost * turn + kMoveCost * move;
  };
  const std::vector<int> path = cheapest_path(fits, costs, transition);
  for (int t = 0; t < T; ++t) (*poses)[t] = fits[t][path[t]];
  for (int t = 1; t < T; ++t) {
    const Vec3 previous = Eigen::Map<const Vec3>((*poses)[t - 1].root);
    Eigen::Map<Vec3> root((*poses)[t].root);
    root = nearest_axis_angle(root, previous);
  }
}

void check_input_2d(const RowMatrix& points, const RowMatrix& confidence, const Eigen::VectorXd& weights,
                    const Mat3& K, double fps, const Init2DOptions& o) {
  const int T = static_cast<int>(points.rows());
  if (points.cols() != 2 * kNumJoints)
    throw InvalidArgument("2D keypoints: expected T x 44 (22 joints x 2), got " + std::to_string(points.cols()) + " columns");
  if (T < 1) throw InvalidArgument("2D keypoints: no frames");
  if (confidence.rows() != T || confidence.cols() != kNumJoints)
    throw InvalidArgument("2D keypoints: confidence must be " + std::to_string(T) + " x 22, got " +
                          std::to_string(confidence.rows()) + " x " + std::to_string(confidence.cols()));
  if (weights.size() != kNumJoints) throw InvalidArgument("2D keypoints: expected 22 joint weights");
  if (!(K(0, 0) > 0 && K(1, 1) > 0 && K(2, 2) == 1 && K(2, 0) == 0 && K(2, 1) == 0 && K.allFinite()))
    throw InvalidArgument("camera: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with positive focal lengths");
  if (!(fps > 0) || !std::isfinite(fps)) throw InvalidArgument("frame rate must be positive, got " + std::to_string(fps));
  if (!(o.pixel_sigma > 0 && o.refine_sigma >= 0 && o.translation_smoothness > 0 && o.rotation_smoothness > 0 && o.chunk_frames >= 3 &&
        o.height >= 0))
    throw InvalidArgument("2D initialiser options: sigmas must be positive, the height not negative, chunks >= 3");
  if (!(o.lifted_weight >= 0 && o.lifted_sigma > 0))
    throw InvalidArgument("2D initialiser options: lifted_weight must be >= 0 and lifted_sigma > 0, got " +
                          std::to_string(o.lifted_weight) + " and " + std::to_string(o.lifted_sigma));
  if (o.max_iterations < 0 || o.lifted_iterations < 0)
    throw InvalidArgument("2D initialiser options: max_iterations and lifted_iterations must be >= 0, got " +
                          std::to_string(o.max_iterations) + " and " + std::to_string(o.lifted_iterations));
}

// The confidences, zero where they are not finite and non-negative or the point is not finite.
RowMatrix usable_confidence(const RowMatrix& points, const RowMatrix& confidence) {
  RowMatrix conf = confidence;
  for (int t = 0; t < conf.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      const bool finite = points.block<1, 2>(t, 2 * j).allFinite();
      if (!(std::isfinite(conf(t, j)) && conf(t, j) >= 0) || !finite) conf(t, j) = 0.0;
    }
  return conf;
}

// One chunk's whole-body fit, frames [begin, end), at one robust scale: reprojection, the pose
// prior and smoothness, with up to two frames before it held as anchors. Adds its iterations and
// cost to *result; false when the callback cancelled.
bool solve_chunk(const RootData& d, const PosePrior& prior, const Init2DOptions& o, int begin, int end, int chunks,
                 const InitCallback& callback, std::vector<FramePose>* poses, InitResult* result) {
  const int anchor = std::min(begin, 2);
  FramePosePriors priors(prior, o.pose_prior_weight);
  ceres::Problem problem(priors.problem_options());
  for (int t = begin; t < end; ++t) {
    for (int j = 0; j < kNumJoints; ++j) {
      const double w = d.confidence(t, j) * d.weights(j);
      if (!(w > 0)) continue;
      const std::vector<int> chain = ancestors(j);
      problem.AddResidualBlock(new JointCost<Reprojection>(reprojection(d, t, j), j, chain, d.bones),
                               new ceres::ScaledLoss(new GemanMcClure(d.pixel_sigma), w, ceres::TAKE_OWNERSHIP),
                               chain_blocks((*poses)[t], chain));
    }
    static const std::vector<int> all = [] {
      std::vector<int> j(kNumJoints);
      for (int k = 0; k < kNumJoints; ++k) j[k] = k;
      return j;
    }();
    add_lifted_terms(&problem, d, t, all, &(*poses)[t]);
    if (o.pose_prior_weight > 0) priors.add(&problem, (*poses)[t].body);
    for (double* b : frame_blocks((*poses)[t]))
      if (!problem.HasParameterBlock(b)) problem.AddParameterBlock(b, 3);
  }
  add_smoothness(&problem, poses, begin - anchor, end, o.translation_smoothness, o.rotation_smoothness);
  for (int t = begin - anchor; t < begin; ++t)
    for (double* b : frame_blocks((*poses)[t]))
      if (problem.HasParameterBlock(b)) problem.SetParameterBlockConstant(b);
  ceres::Solver::Options options;
  options.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
  options.max_num_iterations = d.lifted ? o.lifted_iterations : o.max_iterations;
  options.logging_type = ceres::SILENT;
  Progress progress;
  progress.callback = &callback;
  progress.index = begin / o.chunk_frames;
  progress.count = chunks;
  options.callbacks.push_back(&progress);
  ceres::Solver::Summary summary;
  solve_serially(options, &problem, &summary);
  result->iterations += static_cast<int>(summary.iterations.size());
  result->final_cost += summary.final_cost;
  return !progress.cancelled;
}

}  // namespace

InitResult fit_initial_2d(const RowMatrix& points, const RowMatrix& confidence, const Eigen::VectorXd& weights,
                          const Mat3& K, double fps, const PosePrior& prior, const Init2DOptions& o,
                          const InitCallback& callback, const LiftedTrack* lifted) {
  check_input_2d(points, confidence, weights, K, fps, o);
  if (lifted) lifted->validate(static_cast<int>(points.rows()));
  const int T = static_cast<int>(points.rows());
  const RowMatrix conf = usable_confidence(points, confidence);
  Offsets offsets = mean_skeleton(prior);
  if (o.height > 0) offsets *= o.height / skeleton_height(offsets);
  double bones[kBones];
  to_bones(offsets, bones);
  std::vector<FramePose> poses = starting_poses_2d(points, conf, K, offsets, lifted);
  // The lifted pose, scaled to the skeleton, joins every solve.
  auto data = [&](double sigma) {
    RootData d{points, conf, weights, K, bones, sigma};
    if (lifted) {
      d.lifted = lifted;
      d.lifted_scale = lifted_scale(*lifted, offsets);
      d.lifted_weight = o.lifted_weight;
      d.lifted_sigma = o.lifted_sigma;
    }
    return d;
  };
  fit_roots(data(o.pixel_sigma), &poses);

  InitResult result;
  const int chunks = (T + o.chunk_frames - 1) / o.chunk_frames;
  // Graduated robustness: the first pass at pixel_sigma, where the rest-pose start is far off;
  // the second at refine_sigma, where detector outliers stop pulling.
  std::vector<double> sigmas = {o.pixel_sigma};
  if (o.refine_sigma > 0 && o.refine_sigma < o.pixel_sigma) sigmas.push_back(o.refine_sigma);
  for (int begin = 0; begin < T && !result.cancelled; begin += o.chunk_frames)
    for (const double sigma : sigmas) {
      if (!solve_chunk(data(sigma), prior, o, begin, std::min(T, begin + o.chunk_frames), chunks, callback, &poses, &result)) {
        result.cancelled = true;
        break;
      }
    }
  result.clip = clip_from_poses(poses, offsets, fps);
  return result;
}

}  // namespace grammar
